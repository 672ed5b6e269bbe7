"""What a run costs before its first step (``testbed bench --only startup``).

Two figures: loading and building a shipped scenario in a warm process (the TOML read, the
checks, the plant, the channels and the controller, as ``testbed run`` makes them), and a whole
``testbed run linear-sim --duration 1 --no-rerun`` from process start to exit, which is what a
user waits for at the terminal (interpreter start, imports, the run, its directory).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from testbed.bench.core import BenchRow
from testbed.sim import build

__all__ = ["BUILD_TARGET_MS", "START_TARGET_S", "rows"]

BUILD_TARGET_MS = 50.0
START_TARGET_S = 1.0


def _load_and_build(name: str) -> float:
    """Seconds to load shipped scenario ``name`` and build its plant and first controller."""
    from testbed.config import load_scenario

    t0 = time.perf_counter()
    scenario = build.check(load_scenario(name))
    build.plant(scenario)
    build.controller(scenario, scenario.controllers[0])
    return time.perf_counter() - t0


def _run_from_start(out: Path) -> float:
    """Wall seconds of ``testbed run linear-sim --duration 1 --no-rerun`` in a new process."""
    command = [sys.executable, "-m", "testbed.cli", "run", "linear-sim", "--duration", "1",
               "--no-rerun", "--out", str(out)]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    t0 = time.perf_counter()
    subprocess.run(command, check=True, capture_output=True, env=env)
    return time.perf_counter() - t0


def rows(quick: bool = False) -> list[BenchRow]:
    """Loading and building a scenario warm; a short run from process start."""
    repeat = 3 if quick else 7
    _load_and_build("paper-sim")  # warm: imports and caches of the first load do not count
    builds = {
        name: min(_load_and_build(name) for _ in range(repeat)) * 1e3
        for name in ("linear-sim", "paper-sim")
    }
    with tempfile.TemporaryDirectory() as tmp:
        starts = [_run_from_start(Path(tmp) / f"run{i}") for i in range(repeat)]
    start = min(starts)
    result = [
        BenchRow(
            f"load and build {name} (warm process)",
            ms,
            "ms",
            f"<= {BUILD_TARGET_MS:g} ms",
            ms <= BUILD_TARGET_MS,
            f"load_scenario + build.check + build.plant + build.controller, best of {repeat}",
        )
        for name, ms in builds.items()
    ]
    result.append(
        BenchRow(
            "testbed run linear-sim --duration 1 --no-rerun, from process start",
            start,
            "s",
            f"<= {START_TARGET_S:g} s",
            start <= START_TARGET_S,
            f"a new interpreter each time, best of {repeat}",
        )
    )
    return result
