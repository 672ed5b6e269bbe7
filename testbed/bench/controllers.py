"""Benchmarks of the controllers' steps and of a linear-plant run (``testbed bench``)."""

from __future__ import annotations

import time

import numpy as np

from controllers import ControllerSetup, DelayBounds, GainMatrices, LinearModelData
from controllers.mpc import MPCController
from controllers.registry import build_controller
from testbed.bench.core import BenchRow, median_time
from testbed.network.channel import ChannelConfig
from testbed.network.delays import Uniform
from testbed.params import load_gains, load_vehicle
from testbed.plant.base import InitialCondition, SensorNoise
from testbed.plant.lateral_model import LateralModel
from testbed.plant.linear import LinearPlant
from testbed.plant.road import lane_change
from testbed.sim.loop import run_closed_loop

__all__ = ["TARGETS_US", "rows"]

# Goals of the linear-plant issue, in microseconds.
TARGETS_US = {
    "proposed": 20.0,
    "gonzalez": 20.0,
    "lqr": 5.0,
    "mpc": 1500.0,
    "mpc (cvxpy backend)": 1500.0,
}


def _controller_step_time(
    name: str,
    repeat: int,
    output_bounds: tuple[int, int] = (4, 7),
    input_bounds: tuple[int, int] = (3, 5),
    formulation: str = "state",
) -> float:
    p = load_vehicle("hatchback").lateral
    g = load_gains("paper-sim")
    model = LinearModelData.of(LateralModel.from_params(p))
    n_steps = repeat + 200
    if name == "mpc (cvxpy backend)":
        c = MPCController.from_model(model, backend="cvxpy")
    else:
        setup = ControllerSetup(
            model, 0.05, DelayBounds(*output_bounds), DelayBounds(*input_bounds),
            GainMatrices(g.K_lqr, g.K, g.L),
        )  # fmt: skip
        options = {"formulation": formulation} if name in ("proposed", "gonzalez") else {}
        c = build_controller(name, setup, options)
    c.reset(n_steps, np.linspace(0.0, 0.02, n_steps))
    if c.needs_oracle:
        c.attach_oracle(np.linspace(-0.01, 0.01, n_steps))
    rng = np.random.default_rng(0)
    ys = rng.normal(0.0, [0.01, 0.01, 0.02, 0.3], size=(n_steps, 4))
    delays = rng.integers(output_bounds[0], output_bounds[1] + 1, size=n_steps)
    state = {"k": output_bounds[1] + 3}

    def one_step() -> None:
        k = state["k"]
        c.step(k, ys[k], k - delays[k])
        state["k"] = k + 1

    return median_time(one_step, repeat=repeat, warmup=20)


def _linear_run_time(repeat: int = 5) -> float:
    p = load_vehicle("hatchback").lateral
    g = load_gains("paper-sim")
    model = LateralModel.from_params(p)
    path = lane_change()
    times = []
    for seed in range(repeat):
        plant = LinearPlant(model, path, SensorNoise(), InitialCondition(1.0), p.l_s)
        setup = ControllerSetup(
            LinearModelData.of(model), 0.05, DelayBounds(4, 7), DelayBounds(3, 5),
            GainMatrices(g.K_lqr, g.K, g.L),
        )  # fmt: skip
        c = build_controller("proposed", setup)
        t0 = time.perf_counter()
        run_closed_loop(
            plant, c, ChannelConfig(Uniform(4, 7, unit="steps"), rule="delay-line"),
            ChannelConfig(Uniform(3, 5, unit="steps"), rule="delay-line"), 400, seed=seed,
        )  # fmt: skip
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _linear_plant_step_time(repeat: int = 30) -> tuple[float, float]:
    """Medians over runs of the linear plant's ``step`` [s], and of measure, step and pose."""
    p = load_vehicle("hatchback").lateral
    plant = LinearPlant(
        LateralModel.from_params(p), lane_change(), SensorNoise(), InitialCondition(1.0), p.l_s
    )
    step, whole = [], []
    for seed in range(repeat):
        plant.reset(seed)
        t0 = time.perf_counter()
        for _ in range(400):
            plant.step(0.01)
        step.append((time.perf_counter() - t0) / 400)
        plant.reset(seed)
        t0 = time.perf_counter()
        for _ in range(400):
            plant.measure()
            plant.step(0.01)
            plant.pose()
        whole.append((time.perf_counter() - t0) / 400)
    return float(np.median(step)), float(np.median(whole))


def rows(quick: bool = False) -> list[BenchRow]:
    """Median controller step per controller (paper-sim setting) and a 20 s linear run."""
    out = []
    for name in ("proposed", "gonzalez", "lqr", "mpc", "mpc-delay-aware", "mpc (cvxpy backend)"):
        repeat = 300 if name.startswith("mpc") else 3000
        if quick:
            repeat //= 10
        us = _controller_step_time(name, repeat) * 1e6
        target = TARGETS_US.get(name)
        out.append(
            BenchRow(
                f"controller step: {name}",
                us,
                "us",
                f"<= {target:g} us" if target else "",
                (us <= target) if target else None,
                f"median of {repeat} steps, hatchback Table 2, d^O in [4,7], d^I in [3,5]",
            )
        )
    for name in ("proposed", "gonzalez"):  # long delays: the formulation without A^{-h}
        repeat = 300 if quick else 3000
        us = _controller_step_time(name, repeat, (30, 40), (30, 40), "state") * 1e6
        out.append(
            BenchRow(
                f"controller step: {name} (state formulation, h2 = 40)",
                us,
                "us",
                "<= 20 us",
                us <= 20.0,
                f"median of {repeat} steps, hatchback Table 2, d^O in [30,40], d^I in [30,40]",
            )
        )
    step, whole = (t * 1e6 for t in _linear_plant_step_time(5 if quick else 30))
    out.append(
        BenchRow(
            "linear plant: step",
            step,
            "us",
            "<= 5 us",
            step <= 5.0,
            "median over runs of 400 steps, hatchback, lane change",
        )
    )
    out.append(
        BenchRow(
            "linear plant: measure + step + pose",
            whole,
            "us",
            "",
            None,
            "what the loop's sensor and plant stages call per step; the same runs",
        )
    )
    ms = _linear_run_time(2 if quick else 5) * 1e3
    out.append(
        BenchRow(
            "20 s linear-plant run (proposed)",
            ms,
            "ms",
            "<= 50 ms",
            ms <= 50.0,
            "median of 5 runs of run_closed_loop, 400 steps, lane change, sensor noise",
        )
    )
    return out
