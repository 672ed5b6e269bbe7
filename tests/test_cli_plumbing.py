"""The command line's plumbing: exit codes, shared options and their bounds, output paths.

Every case here is bad input that a hostile user tried: it must end with exit code 2 and a
one-line message naming the option or file, before any work, with nothing written and no
traceback; a failure of the testbed itself is exit 1 with a short message and the traceback in a
log file.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from testbed.cli import main
from testbed.errors import BadInput


def _err(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


def test_version(capsys):
    assert main(["--version"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("testbed ") and out.split()[1][0].isdigit()


def test_a_failure_is_exit_1_with_the_traceback_in_a_log(tmp_path, capsys, monkeypatch):
    import testbed.sim.experiment as experiment

    def broken(*args, **kwargs):
        return {}["no such key"]  # a bug, not bad input

    monkeypatch.setattr(experiment, "run_scenario", broken)
    monkeypatch.chdir(tmp_path)
    assert main(["run", "linear-sim", "--duration", "1"]) == 1
    err = _err(capsys)
    assert "failed: KeyError" in err and len(err.strip().splitlines()) == 1
    log = next((tmp_path / "runs" / "errors").glob("*-run.log"))
    assert "Traceback" in log.read_text() and "broken" in log.read_text()


def test_a_value_error_of_a_bug_is_not_bad_input(tmp_path, capsys, monkeypatch):
    import testbed.sim.experiment as experiment

    def broken(*args, **kwargs):
        raise ValueError("operands could not be broadcast together")  # as numpy would

    monkeypatch.setattr(experiment, "run_scenario", broken)
    monkeypatch.chdir(tmp_path)
    assert main(["run", "linear-sim", "--duration", "1"]) == 1
    assert "failed: ValueError" in _err(capsys)


def test_bad_input_is_the_projects_own_error_type():
    from testbed.config import load_scenario

    with pytest.raises(BadInput, match="no such scenario"):
        load_scenario("no-such-scenario")


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["sweep", "linear-sim", "--seeds", "100000000"], "--seeds"),
        (["reproduce", "--seeds", "100000000"], "--seeds"),
        (["sweep", "linear-sim", "--workers", "0"], "--workers"),
        (["reproduce", "--workers", "0"], "--workers"),
        (["run", "linear-sim", "--duration", "1e9"], "--duration"),
        (["sweep", "linear-sim", "--duration", "-1"], "--duration"),
        (["reproduce", "--duration", "nan"], "--duration"),
        (["run", "linear-sim", "--seed", str(10**30)], "--seed"),
        (["sweep", "linear-sim", "--controllers", ","], "--controllers"),
        (["identify", "--speed", "1000"], "--speed"),
        (
            ["certify", "paper-sim", "--output-delay", "1", "10000", "--input-delay", "1", "2"],
            "delay",
        ),
        (["certify", "paper-sim", "--map", "2", "2", "--steps", "-5"], "--steps"),
        (["certify", "paper-sim", "--map", "2", "2", "--steps", "0"], "--steps"),
        (["identify", "--validation", "v.csv"], "--validation"),
    ],
)
def test_options_are_bounded_as_in_scenario_files(argv, named, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    assert named in _err(capsys)
    assert not (tmp_path / "runs").exists()  # refused before any work


def test_shared_options_read_the_same_in_run_sweep_and_reproduce(capsys):
    helps = {}
    for cmd in ("run", "sweep", "reproduce"):
        assert main([cmd, "--help"]) == 0
        helps[cmd] = " ".join(capsys.readouterr().out.split())
    for text in (
        "--duration S override the runs' duration, (0, 3600] s",
        "--rerun {all,first,none}",
    ):
        assert all(text in h for h in helps.values()), text
    for text in ("--workers N local worker processes, >= 1 (default: all cores)", "--no-progress"):
        assert text in helps["sweep"] and text in helps["reproduce"], text


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "linear-sim", "--out", "{file}/x"],
        ["sweep", "linear-sim", "--out", "{file}/x"],
        ["reproduce", "--out", "{file}/x"],
        ["reproduce", "--docs", "{file}/x"],
        ["certify", "paper-sim", "--out", "{file}/x"],
        ["design", "paper-sim", "--out", "{file}/x"],
        ["identify", "--out", "{file}/x"],
        ["bench", "--only", "plant", "--json", "{file}/x.json"],
    ],
)
def test_an_output_path_that_cannot_be_made_is_refused_before_work(argv, tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    argv = [a.replace("{file}", str(blocker)) for a in argv]
    assert main(argv) == 2
    assert "is a file, not a directory" in _err(capsys)
    assert capsys.readouterr().out == ""  # nothing ran


def test_sweep_refuses_a_directory_of_unrelated_files(tmp_path, capsys):
    precious = tmp_path / "thesis"
    precious.mkdir()
    (precious / "thesis.tex").write_text("x")
    argv = ["sweep", "linear-sim", "--seeds", "1", "--duration", "1", "--out", str(precious)]
    assert main(argv) == 2
    assert "not a sweep directory" in _err(capsys)
    assert sorted(p.name for p in precious.iterdir()) == ["thesis.tex"]


def test_run_refuses_the_current_directory(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "linear-sim", "--duration", "1", "--out", "."]) == 2
    assert "--out ." in _err(capsys)
    assert list(tmp_path.iterdir()) == []


def test_a_long_scenario_name_is_refused_by_the_schema(tmp_path, capsys):
    f = tmp_path / "long.toml"
    f.write_text(f'name = "{"n" * 300}"\nduration = 1.0\n[plant]\nkind = "linear"\n')
    assert main(["run", str(f), "--out", str(tmp_path / "o")]) == 2
    assert "name: must be at most 100" in _err(capsys)


def test_a_huge_mpc_horizon_is_refused_by_the_schema(tmp_path, capsys):
    f = tmp_path / "mpc.toml"
    f.write_text(
        'name = "big"\nduration = 1.0\n[plant]\nkind = "linear"\n'
        "[controller.mpc]\nprediction_horizon = 100000\n"
    )
    assert main(["run", str(f), "-c", "mpc", "--out", str(tmp_path / "o")]) == 2
    assert "mpc.prediction_horizon: must be in [1, 200]" in _err(capsys)


@pytest.mark.parametrize("kind", ["scenario", "gains", "vehicle", "log"])
def test_binary_garbage_names_the_file(kind, tmp_path, capsys):
    garbage = tmp_path / ("garbage.csv" if kind == "log" else "garbage.toml")
    garbage.write_bytes(bytes(range(128, 256)) * 3)
    argv = {
        "scenario": ["run", str(garbage)],
        "gains": ["certify", "--vehicle", "hatchback", "--gains", str(garbage)],
        "vehicle": ["certify", "--gains", "paper-sim", "--vehicle", str(garbage)],
        "log": ["identify", "--log", str(garbage)],
    }[kind]
    argv += ["--out", str(tmp_path / "o")]
    if kind in ("gains", "vehicle"):
        argv += ["--output-delay", "1", "2", "--input-delay", "1", "2"]
    assert main(argv) == 2
    err = _err(capsys)
    assert str(garbage) in err and "not a text file" in err


def test_a_directory_as_gain_file_and_a_header_only_log(tmp_path, capsys):
    argv = ["certify", "--vehicle", "hatchback", "--gains", str(tmp_path)]
    argv += ["--output-delay", "1", "2", "--input-delay", "1", "2"]
    assert main(argv) == 2
    assert f"{tmp_path}: is a directory" in _err(capsys)
    log = tmp_path / "header.csv"
    log.write_text("t,v,delta,r\n")
    assert main(["identify", "--log", str(log)]) == 2
    assert "no data rows" in _err(capsys)


def test_an_empty_scenario_file_is_refused(tmp_path, capsys):
    f = tmp_path / "empty.toml"
    f.write_text("")
    assert main(["run", str(f), "--out", str(tmp_path / "o")]) == 2
    assert "empty scenario file" in _err(capsys)
    assert not (tmp_path / "o").exists()


def test_a_low_speed_that_makes_the_model_singular_names_the_speed(tmp_path, capsys):
    assert main(["certify", "paper-sim", "--speed", "0.05", "--out", str(tmp_path / "c")]) == 2
    assert "speed: at 0.05 m/s" in _err(capsys)


def test_identify_gives_a_verdict_on_a_log_in_the_wrong_units(tmp_path, capsys):
    from testbed.analysis.identification.data import load_log

    good = tmp_path / "good"
    assert main(["identify", "--vehicle", "cs55", "--speed", "10", "--out", str(good)]) == 0
    assert "verdict: identified" in capsys.readouterr().out
    assert "verdict: identified" in (good / "identified.toml").read_text()
    log = load_log(good / "estimation.csv").to_frame()
    log["delta"] = np.degrees(log["delta"])  # steering in degrees
    log["r"] = np.degrees(log["r"])  # yaw rate in deg/s
    log["v"] = log["v"] * 3.6  # speed in km/h
    bad_log = tmp_path / "degrees.csv"
    log.to_csv(bad_log, index=False)
    out = tmp_path / "bad"
    assert main(["identify", "--vehicle", "cs55", "--log", str(bad_log), "--out", str(out)]) == 1
    err = _err(capsys)
    assert "verdict: AT A BOUND" in err or "verdict: NOT IDENTIFIABLE" in err
    assert "units: column 'delta'" in err and "do not use this set" in err
    assert "do not use this set" in (out / "identified.toml").read_text()
    assert (
        json.loads((out / "identification.json").read_text())["verdict"]["status"] != "identified"
    )
