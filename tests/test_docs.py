"""The code the documentation shows runs as shown."""

from __future__ import annotations

import contextlib
import io
import math
import re
from pathlib import Path

from testbed.contracts import check_controller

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


def test_the_extending_guides_controller_passes_the_contract_checks(tmp_path):
    (block,) = _python_blocks(ROOT / "docs/extending.md")
    module = tmp_path / "preview_pd.py"
    module.write_text(block)
    report = check_controller(f"{module}:PreviewPD", duration=4.0)
    assert report.ok, report
