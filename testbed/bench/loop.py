"""The closed loop's own cost per control step (``testbed bench --only loop``).

With a plant and a controller that do nothing, what is left of a control step is the loop's:
the two channels, the recorder's stores, the divergence checks. The figure is the slope of the
run's CPU time (the thread's, so that other processes on a shared machine count less) in the
number of steps (runs of ``n`` and ``2 n`` steps, best of several each), so the set-up and the
frame built at the end do not count. Beside it, the same slope with the linear
plant and ``proposed``: a whole control step as the paper's linear runs pay it.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from controllers import ControllerSetup, DelayBounds, GainMatrices, LinearModelData
from controllers.base import Controller
from controllers.registry import build_controller
from testbed.bench.core import BenchRow
from testbed.network.channel import ChannelConfig
from testbed.network.delays import Uniform
from testbed.params import load_gains, load_vehicle
from testbed.plant.base import InitialCondition, SensorNoise
from testbed.plant.lateral_model import LateralModel
from testbed.plant.linear import LinearPlant
from testbed.plant.road import ReferencePath, lane_change
from testbed.sim.loop import run_closed_loop

__all__ = ["LOOP_TARGET_US", "NullController", "NullPlant", "rows", "step_cost"]

LOOP_TARGET_US = 10.0  # issue 21: the loop's own cost per control step


class NullController(Controller):
    """A controller that steers straight and predicts nothing."""

    name = "null"

    def __init__(self, n_states: int = 4) -> None:
        super().__init__(n_states)

    def step(self, k: int, y: np.ndarray, stamp: int) -> float:
        """0 [rad], whatever arrived."""
        return 0.0


class NullPlant:
    """A plant that stays on the path: the state is zero, stepping only counts (Plant protocol)."""

    dt = 0.05
    speed = 10.0
    steering_applied = 0.0
    warning = None
    failed = False

    def __init__(self, path: ReferencePath | None = None) -> None:
        self.path = path if path is not None else lane_change()
        self._x = np.zeros(4)
        self._k = 0

    def reset(self, seed: int) -> None:
        """Back to step 0."""
        self._k = 0

    def state(self) -> np.ndarray:
        """(4,) zeros."""
        return self._x.copy()

    def measure(self) -> np.ndarray:
        """(4,) zeros (no noise)."""
        return self._x.copy()

    def pose(self) -> tuple[float, float, float]:
        """The origin, heading along x."""
        return (0.0, 0.0, 0.0)

    def station(self) -> float:
        """0 m: the null plant does not move along the path."""
        return 0.0

    def step(self, steering: float) -> None:
        """Count one control period."""
        self._k += 1


def _channels() -> tuple[ChannelConfig, ChannelConfig]:
    return (
        ChannelConfig(Uniform(4, 7, unit="steps"), rule="delay-line"),
        ChannelConfig(Uniform(3, 5, unit="steps"), rule="delay-line"),
    )


def step_cost(make: Callable[[], tuple[object, Controller]], n: int, repeat: int) -> float:
    """Slope of the run time in steps [s per step]: best of ``repeat`` at ``n`` and ``2 n``."""
    up, down = _channels()

    def best(steps: int) -> float:
        times = []
        for seed in range(repeat):
            plant, controller = make()
            t0 = time.thread_time()
            run_closed_loop(plant, controller, up, down, steps, seed=seed)  # type: ignore[arg-type]
            times.append(time.thread_time() - t0)
        return min(times)

    return max(best(2 * n) - best(n), 0.0) / n


def _linear() -> tuple[object, Controller]:
    p = load_vehicle("hatchback").lateral
    g = load_gains("paper-sim")
    model = LateralModel.from_params(p)
    plant = LinearPlant(model, lane_change(), SensorNoise(), InitialCondition(1.0), p.l_s)
    setup = ControllerSetup(
        LinearModelData.of(model), 0.05, DelayBounds(4, 7), DelayBounds(3, 5),
        GainMatrices(g.K_lqr, g.K, g.L),
    )  # fmt: skip
    return plant, build_controller("proposed", setup)


def rows(quick: bool = False) -> list[BenchRow]:
    """The loop's own cost per step, and a whole linear-plant step of ``proposed``."""
    n, repeat = (1000, 3) if quick else (2000, 7)
    null = step_cost(lambda: (NullPlant(), NullController()), n, repeat) * 1e6
    linear = step_cost(_linear, 400 if quick else 800, repeat) * 1e6
    how = f"slope of run_closed_loop's thread CPU time, {n} vs {2 * n} steps, best of {repeat}"
    return [
        BenchRow(
            "loop's own cost per control step (null plant, null controller)",
            null,
            "us",
            f"<= {LOOP_TARGET_US:g} us",
            null <= LOOP_TARGET_US,
            how + "; delay-line channels, d^O in [4,7], d^I in [3,5]",
        ),
        BenchRow(
            "control step, linear plant + proposed",
            linear,
            "us",
            "",
            None,
            "the same slope, hatchback Table 2, lane change, sensor noise",
        ),
    ]
