"""Benchmark of the platoon (``testbed bench --only platoon``, docs/platoon.md).

* The point-mass platoon: a leader and four CACC followers (five vehicles), 30 s at
  T_c = 0.05 s, 2 steps of constant delay each way, the leader's speed a 1 m/s sine of period
  12 s (``examples/platoon/sine.toml`` with ``duration = 30``): the closed loop's wall time
  (:func:`testbed.sim.platoon.run_platoon`, build included, nothing written) and its real-time
  factor. No goal.
* The MuJoCo platoon, the issue's goal: five CS55 SUVs (``examples/platoon/suv.toml`` with
  ``duration = 30``), the closed loop's wall time against five times one vehicle's, the one
  vehicle being the same scenario without its ``[platoon]``: the same SUV on the same road and
  network, steered by ``lqr`` from the cloud, its speed held on board (build excluded from
  both). Goal: ≤ 1.3.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from testbed.bench.core import BenchRow
from testbed.config import scenario_from_dict
from testbed.sim.platoon import run_platoon

__all__ = ["SCENARIO", "SUV_SCENARIO", "mujoco_ratio", "rows"]

# examples/platoon/sine.toml, 30 s (the package does not ship the examples directory).
SCENARIO = {
    "name": "bench-platoon",
    "duration": 30.0,
    "plant": {"kind": "point-mass", "speed": 20.0},
    "network": {
        "control_period": 0.05,
        "uplink": {"delay": {"kind": "constant", "value": 2, "unit": "steps"}},
        "downlink": {"delay": {"kind": "constant", "value": 2, "unit": "steps"}},
    },
    "platoon": {"followers": 4, "time_gap": 0.8, "sine_amplitude": 1.0, "sine_period": 12.0},
}

# examples/platoon/suv.toml, 30 s (tests/test_platoon_mujoco.py checks that they agree).
SUV_SCENARIO: dict[str, Any] = {
    "name": "bench-platoon-suv",
    "duration": 30.0,
    "plant": {"kind": "mujoco", "vehicle": "cs55", "speed": 10.0},
    "road": {
        "initial_offset": 0.0,
        "segments": [
            {"kind": "straight", "length": 150},
            {"kind": "clothoid", "length": 25, "curvature": 0.003},
            {"kind": "clothoid", "length": 25, "curvature": 0.0},
            {"kind": "clothoid", "length": 25, "curvature": -0.003},
            {"kind": "clothoid", "length": 25, "curvature": 0.0},
        ],
    },
    "noise": {"std": [0.0035, 0.0017, 0.0017, 0.02]},
    "network": SCENARIO["network"],
    "controller": {"model": "cs55", "n_states": 3, "gains": "iso-dlc-10mps"},
    "platoon": {"followers": 4, "time_gap": 0.8, "sine_amplitude": 1.0, "sine_period": 12.0},
}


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
    spec = {**SUV_SCENARIO, "duration": duration}
    platoon = scenario_from_dict(spec, "testbed.bench.platoon")
    alone = scenario_from_dict(
        {k: v for k, v in spec.items() if k != "platoon"}, "testbed.bench.platoon"
    )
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
        f"examples/platoon/suv.toml, run_platoon's closed loop against the same SUV, road and "
        f"network alone (lqr from the cloud, run_vehicles), build excluded, best of {repeats} "
        f"(one SUV: of {3 * repeats}): platoon {loop:.2f} s, one SUV {t_one:.3f} s",
    )


def rows(quick: bool = False) -> list[BenchRow]:
    """The point-mass platoon's wall time and real-time factor, the MuJoCo platoon's ratio."""
    scenario = scenario_from_dict(dict(SCENARIO), "testbed.bench.platoon")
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
        "speed a 1 m/s sine of 12 s (no goal: the issue's is the MuJoCo platoon's, below)"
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
