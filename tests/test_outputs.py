"""Atomic writes (testbed.outputs): a reader sees a file old or new, never half of one."""

from __future__ import annotations

import stat
from pathlib import Path

import pytest

from testbed.outputs import FILE_MODE, removed_if_left_empty, write_file, write_files


def test_files_written_together_are_renamed_together(tmp_path):
    a, b = tmp_path / "map.csv", tmp_path / "sub" / "map.png"
    seen = []

    def second(tmp):
        seen.append((a.exists(), tmp.suffix))  # the first is not in place yet
        tmp.write_bytes(b"png")

    assert write_files({a: lambda tmp: tmp.write_text("x,y\n"), b: second}) == [a, b]
    assert seen == [(False, ".png")]
    assert (a.read_text(), b.read_bytes()) == ("x,y\n", b"png")
    assert stat.S_IMODE(a.stat().st_mode) == FILE_MODE
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["map.csv", "map.png", "sub"]


def test_a_failing_writer_replaces_nothing_and_leaves_no_temporary_file(tmp_path):
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    a.write_text("old")

    def boom(tmp):
        tmp.write_text("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        write_files({a: lambda tmp: tmp.write_text("new"), b: boom})
    assert a.read_text() == "old" and not b.exists()
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]
    assert write_file(b, lambda tmp: tmp.write_text("one")) == b and b.read_text() == "one"


def test_a_failure_removes_only_the_empty_directories_it_made(tmp_path):
    target = tmp_path / "runs" / "sweep"
    with pytest.raises(KeyboardInterrupt), removed_if_left_empty(target):
        target.mkdir(parents=True)
        raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []  # the sweep directory and runs/ made for it
    with pytest.raises(ValueError), removed_if_left_empty(target):
        target.mkdir(parents=True)
        (target / "run").mkdir()
        raise ValueError
    assert (target / "run").is_dir()  # something was written: kept
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError), removed_if_left_empty(empty):
        raise ValueError
    assert empty.is_dir()  # it was there before


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs /proc (Linux)")
def test_a_default_output_directory_that_cannot_be_made_is_refused_naming_out(monkeypatch):
    from testbed.errors import BadInput
    from testbed.outputs import default_dir

    monkeypatch.chdir("/proc")  # nothing can be created there, not even by root
    with pytest.raises(BadInput, match=r"the default output directory runs/.*--out DIR"):
        default_dir("sweep", "x")
