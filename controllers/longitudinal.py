"""Speed control from the cloud: an acceleration demand sent over the same delayed downlink.

The cloud knows the planned speed v_ref(k) and acceleration a_ref(k) per control step in advance
(the speed part of the path's preview). The vehicle reports its speed v and acceleration a_x in
the same sensor packet as the lateral state, so the packet's stamp tells the output delay d^O;
the command travels with the steering command, so its input delay is bounded by [h1^I, h2^I].

- :class:`SpeedPI`: feed-forward of the planned acceleration at the moment the command will
  act, led by the actuator's lag (k + h̄^I + τ/T_c, h̄^I the mid-range input delay), plus a PI
  on the error *at the measurement's own time*, v_ref(stamp) − v(stamp): the delay makes the
  error old, not wrong, so a ramp does not look like a lag. Anti-windup: the integral stops
  growing while the demand is at a limit.
- :class:`SpeedMPC`: the measurement propagated through the demands already sent (a first-order
  actuator lag τ, each demand acting h̄^I steps after it was sent) to the moment the new demand
  acts, then a finite-horizon QP on the speed error, the demand's deviation from the planned
  acceleration and its rate of change, within the demand limits, solved by a persistent
  warm-started OSQP.

Nothing here imports the plant, MuJoCo or the network emulator.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np
from scipy import sparse

from controllers.base import DelayBounds

__all__ = ["LONGITUDINAL_NAMES", "SpeedController", "SpeedMPC", "SpeedPI", "make_speed_controller"]

LONGITUDINAL_NAMES = ("pi", "mpc")


class SpeedController(ABC):
    """A cloud speed controller: acceleration demand [m/s^2] from the delayed speed.

    Args:
        dt: control period [s].
        input_bounds: [h1^I, h2^I] of the downlink [steps].
        max_accel: largest demand [m/s^2].
        max_decel: largest braking demand [m/s^2] (positive).
    """

    name = "speed"

    def __init__(
        self, dt: float, input_bounds: DelayBounds, max_accel: float, max_decel: float
    ) -> None:
        for key, value in (("dt", dt), ("max_accel", max_accel), ("max_decel", max_decel)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{key}: must be a finite number > 0, got {value!r}")
        self.dt = float(dt)
        self.input_bounds = input_bounds
        self.max_accel = float(max_accel)
        self.max_decel = float(max_decel)
        self._v_ref = np.zeros(1)
        self._a_ref = np.zeros(1)

    def reset(self, n_steps: int, v_ref: np.ndarray, a_ref: np.ndarray) -> None:
        """Prepare a run with the planned speed and acceleration (n_steps,) [m/s, m/s^2]."""
        v_ref = np.asarray(v_ref, dtype=float)
        a_ref = np.asarray(a_ref, dtype=float)
        for key, arr in (("v_ref", v_ref), ("a_ref", a_ref)):
            if arr.shape != (n_steps,) or not np.all(np.isfinite(arr)):
                raise ValueError(f"{key}: must be {n_steps} finite values, got {arr.shape}")
        pad = self.input_bounds.high + 256
        self._v_ref = np.concatenate([v_ref, np.full(pad, v_ref[-1])])
        self._a_ref = np.concatenate([a_ref, np.zeros(pad)])
        self._n_steps = n_steps

    def _clip(self, a: float) -> float:
        return min(max(a, -self.max_decel), self.max_accel)

    @abstractmethod
    def step(self, k: int, v: float, a_x: float, stamp: int) -> float:
        """The demand at step k from the freshest packet's v [m/s] and a_x [m/s^2].

        Args:
            k: the current control step.
            v: measured speed of the packet (ignored when stamp < 0).
            a_x: measured acceleration of the packet.
            stamp: the step the packet was sampled at; -1 before the first packet.
        """


class SpeedPI(SpeedController):
    """Feed-forward of the planned acceleration plus a PI on the time-aligned speed error.

    a(k) = a_ref(k + h̄^I + τ/T_c) + k_p e + k_i ∫ e,   e = v_ref(stamp) − v(stamp).

    Args:
        dt, input_bounds, max_accel, max_decel: as :class:`SpeedController`.
        kp: proportional gain [1/s].
        ki: integral gain [1/s^2].
        time_constant: τ, the actuator lag the feed-forward leads by [s].
    """

    name = "pi"

    def __init__(
        self,
        dt: float,
        input_bounds: DelayBounds,
        max_accel: float,
        max_decel: float,
        kp: float = 0.8,
        ki: float = 0.2,
        time_constant: float = 0.2,
    ) -> None:
        super().__init__(dt, input_bounds, max_accel, max_decel)
        for key, value in (("kp", kp), ("ki", ki), ("time_constant", time_constant)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{key}: must be a finite number >= 0, got {value!r}")
        self.kp, self.ki = float(kp), float(ki)
        self.time_constant = float(time_constant)
        self._lead = input_bounds.mean + round(time_constant / dt)

    def reset(self, n_steps: int, v_ref: np.ndarray, a_ref: np.ndarray) -> None:
        """Clear the integral."""
        super().reset(n_steps, v_ref, a_ref)
        self._integral = 0.0
        self._last_stamp = -1

    def step(self, k: int, v: float, a_x: float, stamp: int) -> float:
        """The demand; see the class docstring."""
        ff = float(self._a_ref[k + self._lead])
        if stamp < 0:
            return self._clip(ff)
        err = float(self._v_ref[stamp]) - v
        raw = ff + self.kp * err + self.ki * self._integral
        a = self._clip(raw)
        # Integrate once per new packet, and not while the demand is held at a limit.
        if stamp != self._last_stamp and (a == raw or err * raw < 0):
            self._integral += err * self.dt * max(stamp - self._last_stamp, 1)
            self._last_stamp = stamp
        elif stamp != self._last_stamp:
            self._last_stamp = stamp
        return a


class SpeedMPC(SpeedController):
    """Model-predictive speed control over the delay (see the module docstring).

    Model per step: v(j+1) = v + T_c a(j),  a(j+1) = α a + (1 − α) u(j − h̄^I),
    α = exp(−T_c/τ); cost Σ_j q (v − v_ref)² + r (u − a_ref)² + r_Δ (Δu)² over ``horizon`` steps.

    Args:
        dt, input_bounds, max_accel, max_decel: as :class:`SpeedController`.
        time_constant: τ, the actuator lag the controller assumes [s].
        horizon: prediction steps.
        speed_weight, input_weight, rate_weight: q, r, r_Δ.
    """

    name = "mpc"

    def __init__(
        self,
        dt: float,
        input_bounds: DelayBounds,
        max_accel: float,
        max_decel: float,
        time_constant: float = 0.2,
        horizon: int = 20,
        speed_weight: float = 1.0,
        input_weight: float = 0.1,
        rate_weight: float = 2.0,
    ) -> None:
        super().__init__(dt, input_bounds, max_accel, max_decel)
        if not (math.isfinite(time_constant) and time_constant >= 0):
            raise ValueError(f"time_constant: must be a finite number >= 0, got {time_constant!r}")
        if isinstance(horizon, bool) or not isinstance(horizon, int) or not 2 <= horizon <= 200:
            raise ValueError(f"horizon: must be an integer in [2, 200], got {horizon!r}")
        for key, value in (
            ("speed_weight", speed_weight),
            ("input_weight", input_weight),
            ("rate_weight", rate_weight),
        ):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{key}: must be a finite number >= 0, got {value!r}")
        self.time_constant = float(time_constant)
        self.horizon = horizon
        self.alpha = math.exp(-dt / time_constant) if time_constant > 0 else 0.0
        n = horizon
        # State [v, a] at the start of the horizon → speeds over it: v = Φ x0 + Γ u.
        a_mat = np.array([[1.0, dt], [0.0, self.alpha]])
        b_vec = np.array([0.0, 1.0 - self.alpha])
        powers = [np.eye(2)]
        for _ in range(n):
            powers.append(a_mat @ powers[-1])
        phi = np.array([powers[j + 1][0] for j in range(n)])  # (n, 2)
        gamma = np.zeros((n, n))
        for j in range(n):
            for i in range(j + 1):
                gamma[j, i] = (powers[j - i] @ b_vec)[0]
        diff = np.eye(n) - np.eye(n, k=-1)
        q, r, rd = speed_weight, input_weight, rate_weight
        hess = 2.0 * (q * gamma.T @ gamma + r * np.eye(n) + rd * diff.T @ diff)
        self._phi, self._gamma, self._diff = phi, gamma, diff
        self._weights = (q, r, rd)
        self._a_mat, self._b_vec = a_mat, b_vec
        import osqp  # imported where it is used: loading a scenario needs no solver

        self._osqp = osqp.OSQP()
        self._osqp.setup(
            P=sparse.csc_matrix(np.triu(hess)),
            q=np.zeros(n),
            A=sparse.identity(n, format="csc"),
            l=np.full(n, -self.max_decel),
            u=np.full(n, self.max_accel),
            verbose=False,
            warm_starting=True,
            polishing=False,
            eps_abs=1e-6,
            eps_rel=1e-6,
        )

    def reset(self, n_steps: int, v_ref: np.ndarray, a_ref: np.ndarray) -> None:
        """Clear the demand history."""
        super().reset(n_steps, v_ref, a_ref)
        self._sent = np.zeros(n_steps + self.input_bounds.high + 1)
        self._last = 0.0

    def step(self, k: int, v: float, a_x: float, stamp: int) -> float:
        """The first demand of the optimal plan; the previous demand if the solve fails."""
        h = self.input_bounds.mean
        start = k + h
        if stamp < 0:
            a = self._clip(float(self._a_ref[start]))
            self._sent[k] = a
            return a
        # Propagate the measurement from its stamp to k + h̄^I with the demands already sent.
        x = np.array([v, a_x])
        for j in range(stamp, start):
            sent = j - h
            u = self._sent[sent] if sent >= 0 else 0.0
            x = self._a_mat @ x + self._b_vec * u
        n = self.horizon
        q, r, rd = self._weights
        v_ref = self._v_ref[start + 1 : start + 1 + n]
        a_ref = self._a_ref[start : start + n]
        free = self._phi @ x - v_ref
        prev = np.zeros(n)
        prev[0] = self._sent[k - 1] if k >= 1 else 0.0
        lin = 2.0 * (q * self._gamma.T @ free - r * a_ref - rd * self._diff.T @ prev)
        self._osqp.update(q=lin)
        result = self._osqp.solve(raise_error=False)
        plan = result.x if result.info.status_val in (1, 2) else None
        a = self._last if plan is None or not np.isfinite(plan[0]) else float(plan[0])
        a = self._clip(a)
        self._sent[k] = a
        self._last = a
        return a


def make_speed_controller(
    name: str,
    dt: float,
    input_bounds: DelayBounds,
    max_accel: float,
    max_decel: float,
    **options: float,
) -> SpeedController:
    """A speed controller by name (``pi`` or ``mpc``); ``options`` are its keyword arguments."""
    if name == "pi":
        return SpeedPI(dt, input_bounds, max_accel, max_decel, **options)
    if name == "mpc":
        return SpeedMPC(dt, input_bounds, max_accel, max_decel, **options)  # type: ignore[arg-type]
    raise ValueError(
        f"longitudinal: unknown speed controller {name!r}; allowed: {', '.join(LONGITUDINAL_NAMES)}"
    )
