"""Benchmarks of speed control and gain scheduling (``testbed bench``, docs/speed.md).

- the speed-scheduled proposed controller's step (designs at 5, 7.5, 10, 12.5, 15 m/s, the
  speed moving across the grid), goal < 30 us;
- the closed loop on the MuJoCo plant with the cloud speed PI and the drive/brake actuator
  against the same run with the plant's own speed hold following the plan, goal <= 1.10 x.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from testbed.bench.core import BenchRow, median_time
from testbed.config import load_scenario
from testbed.sim import build
from testbed.sim.loop import run_closed_loop
from testbed.sim.speed import SpeedSetup

__all__ = ["rows"]


def _scheduled_step_us(repeat: int) -> float:
    sc = load_scenario("speed-ramp-scheduled")
    c = build.controller(sc, "proposed")
    n_steps = repeat + 200
    c.reset(n_steps, np.linspace(0.0, 0.02, n_steps))
    speeds = np.linspace(5.0, 15.0, n_steps)
    c.set_speed_plan(speeds)  # type: ignore[attr-defined]
    rng = np.random.default_rng(0)
    ys = rng.normal(0.0, [0.01, 0.01, 0.02, 0.3], size=(n_steps, 4))
    delays = rng.integers(4, 8, size=n_steps)
    state = {"k": 10}

    def one_step() -> None:
        k = state["k"]
        c.observe_speed(speeds[k])  # type: ignore[attr-defined]
        c.step(k, ys[k], k - delays[k])
        state["k"] = k + 1

    return median_time(one_step, repeat=repeat, warmup=20) * 1e6


def _loop_times(scenarios: list, repeat: int) -> list[float]:
    """Median wall time of run_closed_loop per scenario; runs interleaved, plants built once."""
    setups = []
    for sc in scenarios:
        plan = build.speed_plan(sc)
        speed = SpeedSetup(plan, build.speed_controller(sc), sc.speed.fade)
        setups.append((sc, build.plant(sc), speed))
    times: list[list[float]] = [[] for _ in scenarios]
    for seed in range(repeat):
        for i, (sc, plant, speed) in enumerate(setups):
            controller = build.controller(sc, "proposed")
            t0 = time.perf_counter()
            run_closed_loop(
                plant, controller, sc.network.uplink, sc.network.downlink, sc.n_steps, seed=seed,
                state_indices=build.controller_model(sc).state_indices, speed=speed,
            )  # fmt: skip
            times[i].append(time.perf_counter() - t0)
    return [float(np.median(t)) for t in times]


def rows(quick: bool = False) -> list[BenchRow]:
    """The scheduled step and the cost of the loop with longitudinal control."""
    repeat = 300 if quick else 3000
    us = _scheduled_step_us(repeat)
    runs = 3 if quick else 9
    ramp = load_scenario("speed-ramp-scheduled")
    # The same run, controller and network; the speed held from the cloud or by the plant.
    on_board = dataclasses.replace(ramp, speed=dataclasses.replace(ramp.speed, control="vehicle"))
    with_lon, without = _loop_times([ramp, on_board], runs)
    ratio = with_lon / without
    return [
        BenchRow(
            "controller step: proposed, scheduled across speed",
            us,
            "us",
            "< 30 us",
            us < 30.0,
            f"median of {repeat} steps, 5 designs 5-15 m/s, speed sweeping the grid, "
            "d^O in [4,7], d^I in [3,5]",
        ),
        BenchRow(
            "closed loop with speed control / without",
            ratio,
            "x",
            "<= 1.10 x",
            ratio <= 1.10,
            f"median of {runs} interleaved 20 s MuJoCo runs of speed-ramp-scheduled, proposed: "
            f"cloud PI + drive/brake {with_lon * 1e3:.0f} ms, plant's speed hold on the plan "
            f"{without * 1e3:.0f} ms",
        ),
    ]
