"""Wall time of a MuJoCo fleet of N cars against N times one car (docs/fleet.md, Measured).

The fleet is ``iso-dlc`` with ``[fleet] size = N, spacing = 20`` (no cell, no server), driven by
``proposed`` for 5 s; one car is the same scenario as a fleet of one (which runs as the vehicle
alone, bit for bit). Build (the one model, settling, placing) and closed loop are timed apart,
best of 3 each::

    PYTHONPATH=. python examples/fleet_mujoco_timing.py 10 50
"""

from __future__ import annotations

import dataclasses
import sys
import time

from testbed.config import load_scenario
from testbed.config.fleet import FleetConfig
from testbed.config.overrides import parse_assignments
from testbed.sim.fleet import build_fleet
from testbed.sim.loop import run_vehicles

__all__ = ["timing"]


def timing(size: int, duration: float = 5.0, repeats: int = 3) -> tuple[float, float]:
    """(build, loop) wall time [s] of a fleet of ``size``, each the best of ``repeats``."""
    s = load_scenario("iso-dlc", parse_assignments([f"duration={duration}"], "--set"))
    fleet = dataclasses.replace(s, fleet=FleetConfig(size=size, spacing=20.0))
    builds, loops = [], []
    for seed in range(repeats):
        t0 = time.perf_counter()
        built = build_fleet(fleet, "proposed", seed)
        t1 = time.perf_counter()
        logs = run_vehicles(built.vehicles, s.n_steps)
        t2 = time.perf_counter()
        if built.physics is None or built.physics.events or len(logs[0].frame) != s.n_steps:
            raise RuntimeError("the timed fleet did not run to the end without a collision")
        builds.append(t1 - t0)
        loops.append(t2 - t1)
    return min(builds), min(loops)


def main(sizes: list[int]) -> None:
    """Print each size's build and loop time and its ratio to size × one car's."""
    timing(2, repeats=1)  # compiled kernels and caches warm
    b1, l1 = timing(1)
    print(f"one car: build {b1:.3f} s, loop {l1:.3f} s")
    for n in sizes:
        b, loop = timing(n)
        both = (b + loop) / (n * (b1 + l1))
        print(
            f"N = {n}: build {b:.3f} s, loop {loop:.3f} s; loop / (N · one car's) = "
            f"{loop / (n * l1):.3f}, build + loop / (N · one car's) = {both:.3f}"
        )


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [10])
