"""The numbers every shipped scenario gives: record them, or compare a build against them.

Every shipped scenario, each of its controllers, seeds 0 and 1, run in-process without writing
anything. What is kept of each run: every key of its metrics and every timeseries column, except
the wall-clock ones (``controller_us``, ``controller_step_us_*``, ``wall_time_s``), which measure
the machine, not the loop.

Usage::

    python tests/baseline/shipped_numbers.py record   # write tests/baseline/baseline.npz
    python tests/baseline/shipped_numbers.py check    # compare exactly (on the recording machine)
    python tests/baseline/shipped_numbers.py check --rtol 1e-12

A check compares the baseline's keys and columns; one a newer build adds is new output, not
a moved number, and is not a difference.

``tests/test_baseline.py`` runs the check within 1e-12 relative, so that another CPU's last bit
does not fail the suite.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

BASELINE = Path(__file__).with_name("baseline.npz")
SEEDS = (0, 1)
WALL_CLOCK_COLUMNS = ("controller_us",)
WALL_CLOCK_KEYS = ("controller_step_us_median", "controller_step_us_p99", "wall_time_s")


def cases() -> list[tuple[str, str, int]]:
    """(scenario, controller, seed) of every shipped single-vehicle scenario, each controller.

    A fleet scenario (``[fleet]``) is a run of many vehicles, not one ``run_scenario``: its
    vehicles' numbers are checked by tests/test_fleet.py (a fleet of 1 against the vehicle
    alone), not recorded here.
    """
    from testbed.config import load_scenario
    from testbed.config.io import shipped_scenarios

    out = []
    for name in shipped_scenarios():
        scenario = load_scenario(name)
        if scenario.fleet is not None or scenario.platoon is not None:
            continue  # not one run (their numbers are checked by their own tests)
        for controller in scenario.controllers:
            out.extend((name, controller, seed) for seed in SEEDS)
    return out


def key(case: tuple[str, str, int]) -> str:
    return "{}/{}/s{}".format(*case)


def run_case(case: tuple[str, str, int]) -> tuple[str, dict, dict[str, np.ndarray]]:
    """One run: its metrics (JSON-able, wall clock removed) and its numeric columns."""
    from testbed.sim.experiment import run_scenario

    scenario, controller, seed = case
    result = run_scenario(scenario, controller, seed=seed, write=False, rerun=False)
    metrics = {k: v for k, v in result.metrics.items() if k not in WALL_CLOCK_KEYS}
    frame = result.runlog.frame
    columns = {}
    for name in frame.columns:
        if name in WALL_CLOCK_COLUMNS or name.startswith("controller_step_us"):
            continue
        values = frame[name].to_numpy()
        if values.dtype == object:
            values = values.astype(str)
        columns[name] = values
    return key(case), metrics, columns


def run_all(jobs: int | None = None) -> list[tuple[str, dict, dict[str, np.ndarray]]]:
    todo = cases()
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(run_case, todo, chunksize=1))


def record(path: Path = BASELINE) -> None:
    arrays: dict[str, np.ndarray] = {}
    metrics: dict[str, dict] = {}
    for name, m, columns in run_all():
        metrics[name] = m
        for col, values in columns.items():
            arrays[f"{name}::{col}"] = values
    arrays["__metrics__"] = np.array(json.dumps(metrics, sort_keys=True))
    np.savez_compressed(path, **arrays)
    print(f"{len(metrics)} runs recorded in {path}")


def _close(a, b, rtol: float) -> bool:
    if isinstance(a, bool) or isinstance(b, bool) or not isinstance(a, (int, float)):
        return a == b
    if not isinstance(b, (int, float)):
        return False
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return a == b or abs(a - b) <= rtol * max(abs(a), abs(b))


def _compare_value(a, b, rtol: float) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_compare_value(a[k], b[k], rtol) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        pairs = zip(a, b, strict=False)
        return len(a) == len(b) and all(_compare_value(x, y, rtol) for x, y in pairs)
    return _close(a, b, rtol)


def compare(results, rtol: float = 0.0, path: Path = BASELINE) -> list[str]:
    """What differs from the baseline: one line per metric key or column that moved."""
    stored = np.load(path, allow_pickle=False)
    want_metrics = json.loads(str(stored["__metrics__"]))
    want_columns: dict[str, dict[str, np.ndarray]] = {}
    for k in stored.files:
        if k != "__metrics__":
            run, col = k.split("::")
            want_columns.setdefault(run, {})[col] = stored[k]
    problems = []
    seen = set()
    for name, metrics, columns in results:
        seen.add(name)
        if name not in want_metrics:
            problems.append(f"{name}: not in the baseline")
            continue
        want = want_metrics[name]
        # A metric or column the build adds is new output, not a moved number: only the
        # baseline's own must be there and equal.
        for k in sorted(want):
            if k not in metrics:
                problems.append(f"{name}: metric {k} only in the baseline")
            elif not _compare_value(metrics[k], want[k], rtol):
                problems.append(f"{name}: metric {k} = {metrics[k]!r}, baseline {want[k]!r}")
        wcols = want_columns.get(name, {})
        for col in sorted(wcols):
            if col not in columns:
                problems.append(f"{name}: column {col} only in the baseline")
                continue
            a, b = columns[col], wcols[col]
            if a.shape != b.shape:
                problems.append(
                    f"{name}: column {col} has {a.shape[0]} rows, baseline {b.shape[0]}"
                )
            elif a.dtype.kind in "fiub" and b.dtype.kind in "fiub":
                a64, b64 = a.astype(float), b.astype(float)
                same = (a64 == b64) | (np.isnan(a64) & np.isnan(b64))
                if rtol:
                    scale = np.maximum(np.abs(a64), np.abs(b64))
                    same |= np.abs(a64 - b64) <= rtol * scale
                if not same.all():
                    i = int(np.flatnonzero(~same)[0])
                    problems.append(
                        f"{name}: column {col} row {i} = {a64[i]!r}, baseline {b64[i]!r}"
                        f" ({int((~same).sum())} rows differ)"
                    )
            elif not np.array_equal(a.astype(str), b.astype(str)):
                problems.append(f"{name}: column {col} differs (text)")
    for name in sorted(set(want_metrics) - seen):
        problems.append(f"{name}: in the baseline but not run")
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=["record", "check"])
    parser.add_argument("--rtol", type=float, default=0.0, help="relative tolerance (check)")
    parser.add_argument("--jobs", type=int, default=None, help="worker processes")
    args = parser.parse_args(argv)
    if args.what == "record":
        record()
        return 0
    problems = compare(run_all(args.jobs), args.rtol)
    for line in problems:
        print(line)
    n = len(cases())
    print(
        f"{n} runs checked against {BASELINE}: "
        + ("all equal" if not problems else f"{len(problems)} differences")
    )
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
