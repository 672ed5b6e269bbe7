"""Sweep figures for ``testbed bench``: parallel speed-up and the parent's memory over a sweep.

* A 40-run sweep (``linear-sim``: lqr, mpc, gonzalez, proposed × 10 seeds, on the linear plant)
  with all cores against the same sweep with one worker process: the speed-up ratio. Both go
  through the same process pool, so the ratio is the gain from parallelism alone; the time of
  a plain in-process loop over the same runs is reported beside it, as the cost of the pool.
* A 200-run sweep: the parent process's resident memory after the 20th run and after the last
  (results travel back as small dicts; nothing else is kept per run).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from testbed.bench.core import BenchRow

__all__ = ["CONTROLLERS", "SPEEDUP_TARGET", "rows"]

CONTROLLERS = ("lqr", "mpc", "gonzalez", "proposed")
SPEEDUP_TARGET = 1.8


def _rss_mb() -> float:
    """Resident set size of this process [MB] (Linux /proc; 0 where unavailable)."""
    try:
        with open("/proc/self/statm") as fh:
            pages = int(fh.read().split()[1])
    except (OSError, ValueError, IndexError):
        return 0.0
    return pages * os.sysconf("SC_PAGE_SIZE") / 1e6


def _timed_sweep(scenario, seeds: int, workers: int, root: Path, tag: str) -> float:
    from testbed.sim.sweep import run_sweep

    t0 = time.perf_counter()
    summary = run_sweep([scenario], list(CONTROLLERS), seeds, root / tag, workers, progress=False)
    wall = time.perf_counter() - t0
    if (summary["status"] == "error").any():
        raise RuntimeError(f"bench sweep {tag}: a run failed: {summary['error'].iloc[0]}")
    return wall


def rows(quick: bool = False) -> list[BenchRow]:
    """The sweep figures (``quick``: shorter runs, a 100-run memory sweep)."""
    from testbed.config import load_scenario
    from testbed.sim.experiment import run_scenario

    duration = 20.0 if quick else 60.0
    repeats = 1 if quick else 3
    scenario = load_scenario("linear-sim").with_overrides(duration=duration)
    cores = os.cpu_count() or 1
    out: list[BenchRow] = []
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        root = Path(tmp)
        # The plain loop first, in a process that has not started any pool yet.
        run_scenario(scenario, "mpc", 0, root / "loop-warm", rerun=False)
        t0 = time.perf_counter()
        for c in CONTROLLERS:
            for seed in range(10):
                run_scenario(scenario, c, seed, root / "loop" / c / str(seed), rerun=False)
        loop = time.perf_counter() - t0
        # Start the worker machinery once, so neither timed sweep pays for it.
        _timed_sweep(scenario.with_overrides(duration=1.0), 1, cores, root, "warm")
        # Best of a few, interleaved: other load on the machine only ever slows a sweep down.
        serial = parallel = float("inf")
        for i in range(repeats):
            serial = min(serial, _timed_sweep(scenario, 10, 1, root, f"serial-{i}"))
            parallel = min(parallel, _timed_sweep(scenario, 10, cores, root, f"parallel-{i}"))
        how = (
            f"testbed.sim.sweep.run_sweep(linear-sim {duration:g} s, {len(CONTROLLERS)}x10 runs), "
            f"best of {repeats}"
        )
        ratio = serial / parallel
        out.append(
            BenchRow(
                f"40-run sweep speed-up, {cores} workers vs 1",
                ratio,
                "x",
                f">= {SPEEDUP_TARGET} on 2 cores",
                ratio >= SPEEDUP_TARGET if cores >= 2 else None,
                how,
            )
        )
        out.append(BenchRow("40-run sweep, 1 worker", serial, "s", how=how))
        out.append(BenchRow(f"40-run sweep, {cores} workers", parallel, "s", how=how))
        out.append(
            BenchRow(
                "40 runs in a plain in-process loop", loop, "s", how="run_scenario() x 40, serial"
            )
        )

        n_mem = 100 if quick else 200
        seeds = n_mem // len(CONTROLLERS)
        samples: list[float] = []

        def sample(_row: dict) -> None:
            samples.append(_rss_mb())

        from testbed.sim.sweep import run_sweep

        run_sweep(
            [scenario.with_overrides(duration=5.0)],
            list(CONTROLLERS),
            seeds,
            root / "memory",
            cores,
            progress=False,
            callback=sample,
        )
        growth = samples[-1] - samples[19]
        mem_how = f"parent RSS after run 20 and run {len(samples)} of a {n_mem}-run sweep"
        out.append(
            BenchRow(f"parent RSS after {len(samples)} runs", samples[-1], "MB", how=mem_how)
        )
        out.append(
            BenchRow(
                f"parent RSS growth, run 20 → {len(samples)}",
                growth,
                "MB",
                "<= 10 MB",
                growth <= 10.0,
                mem_how,
            )
        )
    return out


if __name__ == "__main__":
    for r in rows():
        print(f"{r.name}: {r.value:.4g} {r.unit} {r.target} {r.ok} ({r.how})")
