"""The speed side of the closed loop: plan, speed control, and the fading of the steering.

A :class:`SpeedSetup` hands :func:`testbed.sim.loop.run_closed_loop` the planned speed (a
:class:`~testbed.plant.speed_profile.SpeedPlan`) and who holds it:

- ``controller = None``: the plant's own speed hold, on board, its target moved to the planned
  speed every control step (no network in that loop);
- a :class:`controllers.longitudinal.SpeedController`: the cloud computes an acceleration
  demand from the delayed [v, a_x] of the sensor packet; the demand travels in the same
  downlink packet as the steering command and drives the plant's drive/brake actuator.

Below ``fade[1]`` of measured speed the steering command is scaled down linearly, to 0 at
``fade[0]`` (:mod:`controllers.fade`). A controller that fades on its own (``fades_itself``, the
speed-scheduled ones, which keep the faded command in their input history) is left alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controllers.base import Controller
from controllers.fade import DEFAULT_FADE, check_fade, fade_factor
from controllers.longitudinal import SpeedController
from testbed.plant.base import SpeedPlant
from testbed.plant.speed_profile import SpeedPlan
from testbed.sim.failure import check_command
from testbed.sim.recorder import Recorder

__all__ = ["SpeedSetup"]


@dataclass(frozen=True)
class SpeedSetup:
    """The speed plan of a run and how it is followed.

    Attributes:
        plan: the planned motion, at least as many steps as the run.
        controller: the cloud speed controller; None for the plant's own speed hold.
        fade: (v_off, v_on) [m/s] of the steering fade, 0 <= v_off < v_on.
    """

    plan: SpeedPlan
    controller: SpeedController | None = None
    fade: tuple[float, float] = DEFAULT_FADE

    def __post_init__(self) -> None:
        object.__setattr__(self, "fade", check_fade(self.fade))

    def check(self, n_steps: int, dt: float) -> None:
        """ValueError unless the plan covers ``n_steps`` steps of ``dt``."""
        if self.plan.n_steps < n_steps:
            raise ValueError(f"speed plan: {self.plan.n_steps} steps, the run needs {n_steps}")
        if self.plan.n_steps > 1 and abs(self.plan.t[1] - self.plan.t[0] - dt) > 1e-9:
            raise ValueError(f"speed plan: step {self.plan.t[1] - self.plan.t[0]} s, not {dt} s")

    def start(self, controller: Controller, n_steps: int, plant: SpeedPlant) -> _SpeedRun:
        """Prepare one run's speed side (the lateral controller must be reset already)."""
        return _SpeedRun(self, controller, n_steps, plant)


class _SpeedRun:
    """One run's speed side: the cloud's half of a step, the actuation, the logged columns."""

    def __init__(self, setup: SpeedSetup, controller: Controller, n_steps: int, plant: SpeedPlant):
        self.setup, self.lateral, self.plant = setup, controller, plant
        plan = setup.plan
        self.v_ref = np.asarray(plan.v[:n_steps])
        self.a_ref = np.asarray(plan.a[:n_steps])
        self.scheduled = bool(getattr(controller, "speed_scheduled", False))
        self.fades_itself = bool(getattr(controller, "fades_itself", False))
        if self.scheduled:
            controller.set_speed_plan(self.v_ref)  # type: ignore[attr-defined]
        if setup.controller is not None:
            setup.controller.reset(n_steps, self.v_ref, self.a_ref)

    def record(self, rec: Recorder) -> None:
        """Keep the speed columns in ``rec`` (made with this run's ``v_ref``, ``a_ref``)."""
        self._lon, self._meas_v = rec.lon, rec.meas_v
        self._a_cmd, self._a_applied, self._fade = rec.a_cmd, rec.a_applied, rec.steer_fade

    def step(
        self, k: int, y: np.ndarray, lon: np.ndarray | None, stamp: int
    ) -> tuple[float, float]:
        """(steering [rad], acceleration demand [m/s^2]) of step k from the freshest packet."""
        v_meas = float(lon[0]) if lon is not None else float(self.v_ref[0])
        a_meas = float(lon[1]) if lon is not None else 0.0
        self._lon[k] = self.plant.longitudinal()
        if lon is not None:
            self._meas_v[k] = v_meas
        if self.scheduled:
            self.lateral.observe_speed(v_meas)  # type: ignore[attr-defined]
        u = self.lateral.step(k, y, stamp)
        if not isinstance(u, float):
            u = check_command(u, self.lateral, k)
        fade = 1.0 if self.fades_itself else fade_factor(v_meas, self.setup.fade)
        u *= fade
        speed = self.setup.controller
        accel = math.nan
        if speed is not None:
            accel = speed.step(k, v_meas, a_meas, stamp)
            if not isinstance(accel, float):
                accel = check_command(accel, speed, k, what="the acceleration demand [m/s^2]")
        self._a_cmd[k], self._fade[k] = accel, fade
        return u, accel

    def actuate(
        self, plant: SpeedPlant, k: int, steering: float, accel: float, _demand: float
    ) -> None:
        """Advance the plant one period with the applied commands."""
        if self.setup.controller is None:
            plant.set_speed_target(float(self.v_ref[min(k + 1, len(self.v_ref) - 1)]))
            plant.step(steering)
        else:
            self._a_applied[k] = accel
            plant.step(steering, accel)
