"""Benchmark of the point-mass platoon (``testbed bench --only platoon``, docs/platoon.md).

A leader and four CACC followers (five vehicles) on the point-mass plant, 30 s at
T_c = 0.05 s, 2 steps of constant delay each way, the leader's speed a 1 m/s sine of period 12 s
(``examples/platoon/sine.toml`` with ``duration = 30``): the closed loop's wall time
(:func:`testbed.sim.platoon.run_platoon`, build included, nothing written) and its real-time
factor. The issue's performance goal (≤ 1.3 × 5 × one vehicle's wall time) is for the MuJoCo
platoon, which is not built; this row has no goal.
"""

from __future__ import annotations

import time

import numpy as np

from testbed.bench.core import BenchRow
from testbed.config import scenario_from_dict
from testbed.sim.platoon import run_platoon

__all__ = ["SCENARIO", "rows"]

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


def rows(quick: bool = False) -> list[BenchRow]:
    """The 5-vehicle point-mass platoon's wall time and real-time factor."""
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
        "speed a 1 m/s sine of 12 s; the issue's goal (<= 1.3 x 5 x one vehicle) is the MuJoCo "
        "platoon's, not built, so this row has none"
    )
    return [
        BenchRow("platoon: 5 point-mass vehicles, 30 s, wall time", wall * 1e3, "ms", how=how),
        BenchRow(
            "platoon: 5 point-mass vehicles, 30 s, real-time factor",
            scenario.duration / wall,
            "x",
            how="simulated time / the wall time above",
        ),
    ]
