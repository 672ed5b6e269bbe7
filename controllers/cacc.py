"""Cooperative adaptive cruise control (CACC) of a platoon follower, computed in the cloud.

Ploeg et al.'s CACC with a one-vehicle look-ahead ("Design and experimental evaluation of
cooperative adaptive cruise control", ITSC 2011): constant time-gap spacing d_ref = r + h·v_i,
gap error e_i = d_i − r − h·v_i, and the dynamic controller

    h u̇_i = −u_i + k_p e_i + k_d ė_i + a_{i−1},     ė_i = v_{i−1} − v_i − h a_i,

whose input low-pass 1/(h s + 1) makes the predecessor's acceleration, fed forward from its
latest packet, the only path through which a disturbance travels down the string. Discretised
exactly at the control period (u(k) = α u(k−1) + (1 − α)(k_p e + k_d ė + a_{i−1}),
α = exp(−T_c/h)).

- :class:`CACC` uses the freshest packets as they are: with ``gap = "cloud"`` the gap is the
  difference of the predecessor's and its own delayed positions (each with its own delay); with
  ``gap = "radar"`` it is the gap the follower measured on board and sent with its own packet.
- :class:`PredictiveCACC` predicts both vehicles' states over the known delays to the moment
  the command acts (k + h̄^I, h̄^I the told mid-range input delay): its own through the
  point-mass model with the commands it sent (each acting h̄^I steps later), the predecessor's
  with the command its packet says it applied, held; a radar gap is moved on by the two
  predictions' displacements since it was measured.

Both follow the construction contract (``Class(setup, **options)``, :mod:`controllers.base`):
the setup's ``model`` is the point-mass model [x, v, a] with actuator lag sampled at T_c, its
``platoon`` the spacing policy and the gap source. Nothing here imports the plant, MuJoCo or
the network emulator.
"""

from __future__ import annotations

import math

import numpy as np

from controllers.base import PLATOON_PACKET, Controller, ControllerSetup

__all__ = ["CACC", "CACC_NAMES", "PredictiveCACC"]

_X, _V, _A, _U, _GAP, _RATE = range(len(PLATOON_PACKET))


class CACC(Controller):
    """Ploeg's CACC on the freshest delivered packets (the module docstring).

    Args:
        setup: the construction contract's setup; ``setup.platoon`` is required.
        kp: k_p [1/s^2].
        kd: k_d [1/s].
        u_min: the largest braking command, negative [m/s^2].
        u_max: the largest driving command [m/s^2].
    """

    name = "cacc"
    telemetry_names = ("gap_error", "feed_forward")

    def __init__(
        self,
        setup: ControllerSetup,
        kp: float = 0.2,
        kd: float = 0.7,
        u_min: float = -8.0,
        u_max: float = 4.0,
    ) -> None:
        if setup.platoon is None:
            raise ValueError("platoon: a CACC needs the follower's place in a platoon")
        for key, value in (("kp", kp), ("kd", kd)):
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{key}: must be a finite number >= 0, got {value!r}")
        if not (math.isfinite(u_min) and math.isfinite(u_max) and u_min < 0 < u_max):
            raise ValueError(f"u_min, u_max: need u_min < 0 < u_max, got {u_min!r}, {u_max!r}")
        super().__init__(setup.n_states)  # y is the packet; its first three: [x, v, a]
        p = setup.platoon
        self.kp, self.kd = float(kp), float(kd)
        self.u_min, self.u_max = float(u_min), float(u_max)
        self.h, self.r, self.length, self.gap = p.time_gap, p.standstill, p.length, p.gap
        self.dt = setup.control_period
        self.alpha = math.exp(-self.dt / self.h)
        self._setup = setup
        self._u = 0.0
        self._pre: np.ndarray | None = None
        self._pre_stamp = -1

    def reset(self, n_steps: int, curvature: np.ndarray | None = None) -> None:
        """Clear the controller's state (its filter, the predecessor's packet)."""
        super().reset(n_steps, curvature)
        self._u = 0.0
        self._pre, self._pre_stamp = None, -1

    def observe_predecessor(self, packet: np.ndarray | None, stamp: int) -> None:
        """Keep the predecessor's latest packet and its stamp for the next step."""
        self._pre, self._pre_stamp = packet, int(stamp)

    def terms(self, k: int, own: np.ndarray, stamp: int) -> tuple[float, float, float]:
        """(e, ė, a_{i−1}) at step k from the freshest packets as they are."""
        pre = self._pre
        assert pre is not None
        if self.gap == "radar":
            gap, rate = float(own[_GAP]), float(own[_RATE])
        else:
            gap = float(pre[_X] - own[_X]) - self.length
            rate = float(pre[_V] - own[_V])
        e = gap - self.r - self.h * float(own[_V])
        return e, rate - self.h * float(own[_A]), float(pre[_A])

    def step(self, k: int, y: np.ndarray, stamp: int) -> float:
        """u(k) [m/s^2]: hold 0 until both packets have come, then the filtered CACC law."""
        if stamp < 0 or self._pre is None or self._pre_stamp < 0:
            self.output_delay = -1
            return self._held(k, 0.0)
        self.output_delay = k - stamp
        e, e_dot, ff = self.terms(k, y, stamp)
        drive = self.kp * e + self.kd * e_dot + ff
        self._u = self.alpha * self._u + (1.0 - self.alpha) * drive
        self._u = min(max(self._u, self.u_min), self.u_max)
        self.telemetry["gap_error"], self.telemetry["feed_forward"] = e, ff
        return self._held(k, self._u)

    def _held(self, k: int, u: float) -> float:
        """Hook: the command of step k as sent (the predictive variant keeps its history)."""
        return float(u)


class PredictiveCACC(CACC):
    """CACC on both vehicles' states predicted over the known delays (the module docstring).

    Args:
        setup: as :class:`CACC`; ``setup.model`` (A = Φ, B = Γ of [x, v, a]) is the model it
            predicts with, ``setup.input_bounds.mean`` the input delay it predicts over.
        **options: as :class:`CACC`.
    """

    name = "cacc-predictive"

    def __init__(self, setup: ControllerSetup, **options: float) -> None:
        super().__init__(setup, **options)
        if setup.model.n != 3:
            raise ValueError(f"model: must be the 3-state [x, v, a] model, got {setup.model.n}")
        self.phi, self.gamma = setup.model.A, setup.model.B
        self.phi_inv = np.linalg.inv(self.phi)
        self.lead = setup.input_bounds.mean
        self._sent = np.zeros(1)

    def reset(self, n_steps: int, curvature: np.ndarray | None = None) -> None:
        """Clear the state and the history of the commands sent."""
        super().reset(n_steps, curvature)
        self._sent = np.zeros(n_steps + 1)

    def _held(self, k: int, u: float) -> float:
        self._sent[k] = u
        return float(u)

    def _own(self, z: np.ndarray, start: int, end: int) -> np.ndarray:
        """Its own [x, v, a] from step ``start`` to ``end`` with the commands it sent."""
        for j in range(start, end):
            sent = j - self.lead
            z = self.phi @ z + self.gamma * (self._sent[sent] if sent >= 0 else 0.0)
        return z

    def _held_input(self, z: np.ndarray, u: float, n: int) -> np.ndarray:
        """[x, v, a] moved ``n`` steps (back when n < 0) with the command ``u`` held."""
        for _ in range(n):
            z = self.phi @ z + self.gamma * u
        for _ in range(-n):
            z = self.phi_inv @ (z - self.gamma * u)
        return z

    def terms(self, k: int, own: np.ndarray, stamp: int) -> tuple[float, float, float]:
        """(e, ė, a_{i−1}) predicted for the step the command acts at, k + h̄^I."""
        pre, s_pre, target = self._pre, self._pre_stamp, k + self.lead
        assert pre is not None
        z_own = self._own(np.array(own[:3], dtype=float), stamp, target)
        u_pre = float(pre[_U])
        z_pre = self._held_input(np.array(pre[:3], dtype=float), u_pre, target - s_pre)
        self.prediction = z_own
        if self.gap == "radar":
            # The gap measured at the own packet's stamp, moved on by both displacements since.
            z_pre_then = self._held_input(np.array(pre[:3], dtype=float), u_pre, stamp - s_pre)
            gap = float(own[_GAP]) + (z_pre[0] - z_pre_then[0]) - (z_own[0] - float(own[_X]))
            rate = float(own[_RATE]) + (z_pre[1] - z_pre_then[1]) - (z_own[1] - float(own[_V]))
        else:
            gap = float(z_pre[0] - z_own[0]) - self.length
            rate = float(z_pre[1] - z_own[1])
        e = gap - self.r - self.h * float(z_own[1])
        return e, rate - self.h * float(z_own[2]), float(z_pre[2])


# The platoon's built-in controllers by name (the [platoon] table's compensation picks one).
CACC_NAMES = {"cacc": CACC, "cacc-predictive": PredictiveCACC}
