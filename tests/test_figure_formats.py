"""``--format``: every command that draws a figure takes it, with the same values, and writes it.

The commands: ``sweep`` (box plot, trajectories, grid), ``reproduce`` (its figures and the
sweep's), ``certify --map`` (the delay map), ``identify`` (fit, prediction) and
``platoon-boundary`` (the boundary figure). Each test runs the command with a vector format
and reads the file back: an SVG is parsed as XML and carries the figure's labels (matplotlib
writes each text as a comment beside its glyphs); a PDF has its header, its pages and its
end-of-file marker.
"""

from __future__ import annotations

import argparse
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from testbed.cli import build_parser, main
from testbed.outputs import FIGURE_FORMATS

DRAWING_COMMANDS = ("sweep", "reproduce", "certify", "identify", "platoon-boundary")


def _format_action(command: str) -> argparse.Action:
    parser = build_parser(command)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return next(a for a in sub.choices[command]._actions if "--format" in a.option_strings)


@pytest.mark.parametrize("command", DRAWING_COMMANDS)
def test_every_command_that_draws_takes_the_same_format_option(command: str) -> None:
    action = _format_action(command)
    assert tuple(action.choices) == FIGURE_FORMATS == ("png", "pdf", "svg")
    assert action.default == "png"


@pytest.mark.parametrize("command", DRAWING_COMMANDS)
def test_an_unknown_format_exits_2_naming_the_allowed_ones(command: str, capsys) -> None:
    argv = {
        "sweep": ["linear-sim"],
        "certify": ["paper-sim", "--map", "1", "1"],
        "platoon-boundary": ["linear-sim"],
    }.get(command, [])
    assert main([command, *argv, "--format", "jpg"]) == 2
    err = capsys.readouterr().err
    assert "--format" in err and "'png', 'pdf', 'svg'" in err and "Traceback" not in err


def _svg_text(path: Path) -> str:
    """The file's text, after checking that it parses as an SVG document of some size."""
    text = path.read_text()
    root = ET.fromstring(text)
    assert root.tag == "{http://www.w3.org/2000/svg}svg", path
    assert float(re.sub(r"[a-z]+$", "", root.attrib["width"])) > 100, path
    return text


def _pdf_pages(path: Path) -> int:
    """The number of pages of a PDF written by matplotlib, after checking its frame."""
    data = path.read_bytes()
    assert data.startswith(b"%PDF-1.") and data.rstrip().endswith(b"%%EOF"), path
    return len(re.findall(rb"/Type /Page\b", data))


def test_certify_map_writes_svg(tmp_path: Path) -> None:
    out = tmp_path / "map"
    argv = ["certify", "paper-sim", "--map", "1", "2", "--seeds", "1", "--steps", "40"]
    assert main([*argv, "--format", "svg", "--out", str(out)]) in (0, 1)
    text = _svg_text(out / "delay_map.svg")
    assert "largest input delay" in text and "simulated share of diverged seeds" in text
    assert not (out / "delay_map.png").exists()
    assert len((out / "delay_map.csv").read_text().splitlines()) == 1 + 2


def test_identify_writes_pdf(tmp_path: Path) -> None:
    from testbed.analysis.identification.data import write_log
    from tests.test_identify import synthetic_log

    log = write_log(synthetic_log("cs55", 12.0, duration=15.0), tmp_path / "drive.csv")
    out = tmp_path / "out"
    assert main(["identify", "--log", str(log), "--out", str(out), "--format", "pdf"]) == 0
    assert _pdf_pages(out / "fit.pdf") == 1
    assert _pdf_pages(out / "prediction.pdf") == 1
    assert not list(out.glob("*.png"))


def test_sweep_grid_writes_pdf(tmp_path: Path) -> None:
    out = tmp_path / "grid"
    argv = ["sweep", "linear-sim", "--controllers", "proposed", "--seeds", "1", "--duration"]
    argv += ["0.5", "--grid", "network.uplink.delay.high=5,6", "--no-rerun", "--no-progress"]
    assert main([*argv, "--workers", "1", "--format", "pdf", "--out", str(out)]) == 0
    for name in ("grid", "boxplot", "trajectories"):
        assert _pdf_pages(out / f"{name}.pdf") == 1, name
    assert not list(out.glob("*.png"))


def test_reproduce_writes_svg_and_its_report_links_them(tmp_path: Path) -> None:
    out, docs = tmp_path / "rep", tmp_path / "docs"
    argv = ["reproduce", "--out", str(out), "--docs", str(docs), "--seeds", "1", "--duration"]
    argv += ["0.5", "--plant", "linear", "--workers", "1", "--no-progress", "--rerun", "none"]
    assert main([*argv, "--format", "svg"]) == 0
    md = (out / "reproduction.md").read_text()
    linked = re.findall(r"\]\((figures/[^)]+)\)", md)
    assert linked and all(link.endswith(".svg") for link in linked)
    assert "--format svg" in md
    for link in linked:
        assert "Fig." in _svg_text(out / link)
        assert (docs / link).read_bytes() == (out / link).read_bytes()
    _svg_text(out / "boxplot.svg")
    assert not list(out.rglob("*.png")) and not list(docs.rglob("*.png"))
