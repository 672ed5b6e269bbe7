"""Benchmark of ``testbed run --video``: rendering and encoding a run's MP4 (``testbed bench``)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from testbed.bench.core import BenchRow

__all__ = ["rows"]

# MuJoCo picks its OpenGL backend when first imported, so the video renders in a fresh process.
_SCRIPT = """
import json, sys, tempfile, time
from pathlib import Path
from testbed.review.video import gl_problem, render_video, select_gl
select_gl()
problem = gl_problem()
if problem:
    print(json.dumps({"problem": problem})); sys.exit(0)
from testbed.config import load_scenario
from testbed.sim.experiment import run_scenario
from testbed.sim import build
s = load_scenario("paper-sim").with_overrides(duration=float(sys.argv[1]))
r = run_scenario(s, "proposed", 0, write=False)
with tempfile.TemporaryDirectory() as tmp:
    stats = render_video(r.runlog, build.road(s), s.plant.vehicle, Path(tmp) / "run.mp4")
print(json.dumps({"seconds": stats.seconds, "frames": stats.frames}))
"""


def rows(quick: bool = False) -> list[BenchRow]:
    """Wall time of the video of a 20 s run (a 2 s run with ``quick``, scaled to 20 s)."""
    duration = 2.0 if quick else 20.0
    env = {**os.environ}
    env.setdefault("MUJOCO_GL", "egl")
    done = subprocess.run(
        [sys.executable, "-c", _SCRIPT, str(duration)], capture_output=True, text=True, env=env
    )
    lines = done.stdout.strip().splitlines()
    result = json.loads(lines[-1]) if done.returncode == 0 and lines else {"problem": done.stderr}
    if "problem" in result:
        reason = str(result["problem"]).strip().splitlines()[-1:] or ["failed"]
        return [BenchRow("video of a 20 s run", float("nan"), "s", "< 30 s", None, reason[0])]
    seconds = result["seconds"] * 20.0 / duration
    how = (
        f"render_video of paper-sim/proposed, {result['frames']} frames at 960x540, "
        f"MUJOCO_GL={env['MUJOCO_GL']}" + (" (2 s run, scaled to 20 s)" if quick else "")
    )
    return [BenchRow("video of a 20 s run", seconds, "s", "< 30 s", seconds < 30.0, how)]
