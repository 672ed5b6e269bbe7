"""Benchmarks of controllers by reference (``testbed bench``).

Two figures: what resolving a reference costs a run (a ``file.py:Class`` loaded cold, and a
name registered by entry point), and what an external controller costs per run against the
built-in it copies: ``controllers/lqr.py``'s source written to a file outside the package and
loaded through a ``file.py:Class`` reference, run beside the built-in ``lqr`` on the linear plant.
"""

from __future__ import annotations

import inspect
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import controllers.lqr
from controllers import registry
from controllers.registry import load_class, parse_reference
from testbed.bench.core import BenchRow
from testbed.config import Scenario, load_scenario
from testbed.sim import build
from testbed.sim.loop import run_closed_loop

__all__ = ["COPY_CLASS", "external_lqr_source", "rows"]

COPY_CLASS = "ExternalLQR"
_ADAPTER = f'''

class {COPY_CLASS}(LQRController):
    """The built-in LQR's code, loaded from a file, built by the construction contract."""

    name = "lqr-copy"
'''


def external_lqr_source() -> str:
    """The source of ``controllers/lqr.py`` with a subclass of its contract class appended."""
    return inspect.getsource(controllers.lqr) + _ADAPTER


def _resolve_cold(directory: Path, i: int) -> float:
    """Seconds to parse and load a ``file.py:Class`` reference never loaded before."""
    f = directory / f"lqr_copy_{i}.py"
    f.write_text(external_lqr_source())
    t0 = time.perf_counter()
    load_class(parse_reference(f"{f}:{COPY_CLASS}"))
    return time.perf_counter() - t0


def _resolve_entry_point(name: str) -> float:
    """Seconds to find and load a registered name, the entry-point scan included."""
    registry._entry_points.cache_clear()
    value = registry._entry_points().get(name)
    if value is not None:
        sys.modules.pop(value.module, None)
    registry._entry_points.cache_clear()
    t0 = time.perf_counter()
    load_class(parse_reference(name))
    return time.perf_counter() - t0


def _run_time(scenario: Scenario, ref: str) -> float:
    plant = build.plant(scenario)
    controller = build.controller(scenario, ref)
    net = scenario.network
    t0 = time.perf_counter()
    run_closed_loop(
        plant, controller, net.uplink, net.downlink, scenario.n_steps, seed=0,
        state_indices=build.controller_model(scenario).state_indices,
    )  # fmt: skip
    return time.perf_counter() - t0


def rows(quick: bool = False) -> list[BenchRow]:
    """Reference resolution [ms] and external-vs-built-in LQR run time ratio."""
    out = []
    repeat = 5 if quick else 20
    with tempfile.TemporaryDirectory(prefix="testbed-bench-") as tmp:
        ms = float(np.median([_resolve_cold(Path(tmp), i) for i in range(repeat)])) * 1e3
        out.append(
            BenchRow(
                "resolve a controller reference (file.py:Class, cold)",
                ms,
                "ms",
                "< 50 ms",
                ms < 50.0,
                f"median of {repeat}: parse_reference + load_class of a new file each time",
            )
        )
        registered = [r.name for r in registry.registered_controllers()]
        if registered:
            ms = float(np.median([_resolve_entry_point(registered[0]) for _ in range(repeat)]))
            ms *= 1e3
            out.append(
                BenchRow(
                    f"resolve a registered controller ({registered[0]}, cold)",
                    ms,
                    "ms",
                    "< 50 ms",
                    ms < 50.0,
                    f"median of {repeat}: entry-point scan + import of its module",
                )
            )
        copy = Path(tmp) / "lqr_copy.py"
        copy.write_text(external_lqr_source())
        ref = f"{copy}:{COPY_CLASS}"
        scenario = load_scenario("linear-sim")
        runs = 5 if quick else 15
        ratios = []
        for _ in range(runs):  # interleaved, so that load changes hit both alike
            builtin = _run_time(scenario, "lqr")
            external = _run_time(scenario, ref)
            ratios.append(external / builtin)
        ratio = float(np.median(ratios))
        out.append(
            BenchRow(
                "external copy of lqr / built-in lqr, linear-plant run",
                ratio,
                "x",
                "<= 1.1 x",
                ratio <= 1.1,
                f"median of {runs} interleaved pairs of 20 s linear-sim runs (400 steps)",
            )
        )
    return out
