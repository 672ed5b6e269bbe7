"""The code the documentation shows runs as shown."""

from __future__ import annotations

import contextlib
import io
import math
import re
from pathlib import Path

import pytest

from testbed.contracts import check_controller
from testbed.sim.sweep import run_sweep

ROOT = Path(__file__).resolve().parents[1]


def _python_blocks(doc: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", doc.read_text(), re.S)


def test_the_readmes_closed_loop_example_runs_and_tracks():
    (block,) = _python_blocks(ROOT / "README.md")
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(block, "README.md", "exec"), {"__name__": "readme"})
    mean_abs_y, diverged = out.getvalue().split()
    assert math.isfinite(float(mean_abs_y)) and 0 < float(mean_abs_y) < 0.5
    assert diverged == "False"


def _example(name: str, tmp_path: Path) -> Path:
    """The guide's example file ``name``: the python block whose first line is ``# name``."""
    (block,) = [
        b for b in _python_blocks(ROOT / "docs/extending.md") if b.startswith(f"# {name}\n")
    ]
    module = tmp_path / name
    module.write_text(block)
    return module


@pytest.mark.parametrize(
    ("name", "cls"), [("preview_pd.py", "PreviewPD"), ("pure_pursuit.py", "PurePursuit")]
)
def test_the_extending_guides_controllers_pass_the_contract_checks(tmp_path, name, cls):
    module = _example(name, tmp_path)
    report = check_controller(f"{module}:{cls}", duration=4.0)
    assert report.ok, report
    assert "tracks" in str(report)


def test_the_extending_guides_pd_tracks_paper_sim_no_worse_than_mpc(tmp_path):
    """The guide's claim: 10 seeds, none diverged, median mean |y_L| at most mpc's."""
    module = _example("preview_pd.py", tmp_path)
    summary = run_sweep(
        ["paper-sim"],
        [f"{module}:PreviewPD", "mpc"],
        10,
        tmp_path / "sweep",
        workers=1,
        progress=False,
    )
    by = summary.groupby("controller")
    assert not by.get_group("PreviewPD")["diverged"].any()
    pd_median = by.get_group("PreviewPD")["mean_abs_y_L"].median()
    assert pd_median <= by.get_group("mpc")["mean_abs_y_L"].median()
    assert pd_median < 0.2  # the guide says 0.119 m
