"""Benchmark of the platoon (``testbed bench --only platoon``, docs/platoon.md).

* The point-mass platoon: a leader and four CACC followers (five vehicles), 30 s at
  T_c = 0.05 s, 2 steps of constant delay each way, the leader's speed a 1 m/s sine of period
  12 s (the shipped ``platoon-sine`` with ``duration = 30``): the closed loop's wall time
  (:func:`testbed.sim.platoon.run_platoon`, build included, nothing written) and its real-time
  factor. No goal.
* The MuJoCo platoon, with its goal: five CS55 SUVs (``platoon-suv`` with
  ``duration = 30``), the closed loop's wall time against five times one vehicle's, the one
  vehicle being the same scenario without its ``[platoon]``: the same SUV on the same road and
  network, steered by ``lqr`` from the cloud, its speed held on board (build excluded from
  both). Goal: ≤ 1.3.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from testbed.bench.core import BenchRow
from testbed.sim.platoon import run_platoon

__all__ = ["SCENARIO", "SUV_SCENARIO", "mujoco_ratio", "rows"]

# The shipped scenarios the rows run, for 30 s each.
SCENARIO, SUV_SCENARIO = "platoon-sine", "platoon-suv"


def _shipped(name: str, duration: float) -> Any:
    from testbed.config import load_scenario

    return load_scenario(name).with_overrides(duration=duration)


def _one_vehicle_loop(scenario: Any, seed: int) -> float:
    """The closed-loop wall time [s] of the scenario's SUV alone, ``lqr`` from the cloud."""
    from testbed.sim import build
    from testbed.sim.loop import build_vehicle, run_vehicles

    plant = build.plant(scenario)
    controller = build.controller(scenario, "lqr")
    net = scenario.network
    vehicle = build_vehicle(plant, controller, net.uplink, net.downlink, scenario.n_steps, seed)
    t0 = time.perf_counter()
    (log,) = run_vehicles([vehicle], scenario.n_steps)
    loop = time.perf_counter() - t0
    if len(log.frame) != scenario.n_steps or log.meta.get("diverged"):
        raise RuntimeError("the timed vehicle did not run to its end")
    return loop


def mujoco_ratio(duration: float = 30.0, repeats: int = 3) -> BenchRow:
    """The 5-SUV platoon's closed loop against 5 × one SUV's (best of ``repeats`` each)."""
    platoon = _shipped(SUV_SCENARIO, duration)
    alone = dataclasses.replace(platoon, platoon=None)  # the same car, road and network
    run_platoon(platoon.with_overrides(duration=1.0))  # compiled kernels, first calls
    _one_vehicle_loop(alone.with_overrides(duration=1.0), 0)
    # The one SUV's loop is short (≈ 0.1 s): more repeats, so that its best is not a spike's.
    t_one = min(_one_vehicle_loop(alone, seed) for seed in range(3 * repeats))
    results = [run_platoon(platoon, seed) for seed in range(repeats)]
    if any(r.n_steps != platoon.n_steps for r in results):
        raise RuntimeError("the timed platoon did not run to its end")
    loop = min(r.loop_seconds for r in results)
    n = platoon.platoon.followers + 1 if platoon.platoon else 0
    ratio = loop / (n * t_one)
    return BenchRow(
        f"MuJoCo platoon, {n} SUVs, {duration:g} s: loop / ({n} x one SUV's)",
        ratio,
        "x",
        "<= 1.3 x",
        ratio <= 1.3,
        f"platoon-suv, run_platoon's closed loop against the same SUV, road and "
        f"network alone (lqr from the cloud, run_vehicles), build excluded, best of {repeats} "
        f"(one SUV: of {3 * repeats}): platoon {loop:.2f} s, one SUV {t_one:.3f} s",
    )


def rows(quick: bool = False) -> list[BenchRow]:
    """The point-mass platoon's wall time and real-time factor, the MuJoCo platoon's ratio."""
    scenario = _shipped(SCENARIO, 30.0)
    runs = 3 if quick else 11
    run_platoon(scenario)  # warm-up: imports and first-call costs
    times = []
    for seed in range(runs):
        t0 = time.perf_counter()
        run_platoon(scenario, seed)
        times.append(time.perf_counter() - t0)
    wall = float(np.median(times))
    n = scenario.platoon.followers + 1 if scenario.platoon else 0
    how = (
        f"median of {runs} runs of run_platoon: {n} point-mass vehicles (leader + "
        f"{n - 1} CACC followers), {scenario.duration:g} s at T_c = "
        f"{scenario.network.control_period:g} s, 2 + 2 steps constant delay, the leader's "
        "speed a 1 m/s sine of 12 s (no goal: the goal is the MuJoCo platoon's, below)"
    )
    return [
        BenchRow("platoon: 5 point-mass vehicles, 30 s, wall time", wall * 1e3, "ms", how=how),
        BenchRow(
            "platoon: 5 point-mass vehicles, 30 s, real-time factor",
            scenario.duration / wall,
            "x",
            how="simulated time / the wall time above",
        ),
        mujoco_ratio(5.0 if quick else 30.0, 1 if quick else 3),
    ]
