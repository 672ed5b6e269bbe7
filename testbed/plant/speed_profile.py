"""Speed profiles: the reference speed along a run, and the plan made from it.

A profile is a list of points ``[x, v]``, piecewise linear in ``x``, where ``x`` is the time
since the start [s] (``basis = "time"``) or the distance travelled [m] (``basis = "distance"``);
before the first point the speed is the first point's, after the last the last point's. Its
segments must stay within the acceleration limits: a time segment's slope Δv/Δt, a distance
segment's largest v dv/ds, against ``accel_max`` and ``decel_max``.

The *plan* (:meth:`SpeedProfile.plan`) turns a profile into what the cloud knows in advance, one
value per control step: the planned time, distance, speed and acceleration. The corners of a
piecewise-linear speed are steps of acceleration; the plan smooths them with a moving average of
the speed over the window w = max |Δa| / ``jerk_max``, which makes the acceleration piecewise
linear with slopes of at most ``jerk_max``. A moving average of non-negative speeds stays
non-negative, so a profile that stops, stops. A distance profile is first turned into a time
profile by integrating ds/dt = v(s); its speed must be > 0 except at its last point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

from testbed.tables import check_fields, is_number, key

__all__ = ["BASES", "SpeedPlan", "SpeedProfile"]

Basis = Literal["time", "distance"]
BASES: tuple[str, ...] = get_args(Basis)
_FINE = 10  # plan sub-steps per control step


@dataclass(frozen=True)
class SpeedPlan:
    """The planned longitudinal motion, one entry per control step k (time k T_c).

    Attributes:
        t: (n,) time [s].
        s: (n,) distance travelled since the start [m].
        v: (n,) speed [m/s].
        a: (n,) acceleration [m/s^2].
    """

    t: np.ndarray
    s: np.ndarray
    v: np.ndarray
    a: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.t)
        for name in ("t", "s", "v", "a"):
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != (n,) or not np.all(np.isfinite(arr)):
                raise ValueError(f"{name}: must be {n} finite values, got shape {arr.shape}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def n_steps(self) -> int:
        """Number of control steps planned."""
        return len(self.t)

    @classmethod
    def constant(cls, speed: float, dt: float, n_steps: int) -> SpeedPlan:
        """Constant ``speed`` [m/s] over ``n_steps`` steps of ``dt`` [s]."""
        t = dt * np.arange(n_steps)
        return cls(t, speed * t, np.full(n_steps, float(speed)), np.zeros(n_steps))


@dataclass(frozen=True)
class SpeedProfile:
    """A reference speed, piecewise linear in time or distance, with its limits.

    Attributes:
        points: ((x, v), ...) with x strictly increasing (time [s] or distance [m]) and
            v >= 0 [m/s].
        basis: ``time`` or ``distance``.
        accel_max: largest planned acceleration [m/s^2].
        decel_max: largest planned deceleration [m/s^2] (a positive number).
        jerk_max: largest planned jerk [m/s^3].
    """

    points: tuple[tuple[float, float], ...] = key(
        doc="[[x, v], ...]: x time [s] or distance [m], strictly increasing; v [m/s] in [0, 60]"
    )
    basis: Basis = key("time", doc="what x of the profile is")
    accel_max: float = key(
        2.0, unit="m/s^2", range="(0, inf)", doc="planned limit (within the drive's own)"
    )
    decel_max: float = key(3.0, unit="m/s^2", range="(0, inf)", doc="planned limit, positive")
    jerk_max: float = key(2.0, unit="m/s^3", range="(0, inf)", doc="planned limit")

    def __post_init__(self) -> None:
        check_fields(self)
        pts = tuple(self.points)
        if len(pts) < 1:
            raise ValueError("profile: needs at least one point [x, v]")
        clean: list[tuple[float, float]] = []
        unit = "s" if self.basis == "time" else "m"
        for i, p in enumerate(pts):
            if len(p) != 2 or not all(is_number(q) and math.isfinite(q) for q in p):
                raise ValueError(f"profile[{i}]: must be two finite numbers [x, v], got {p!r}")
            x, v = float(p[0]), float(p[1])
            if v < 0:
                raise ValueError(f"profile[{i}]: speed must be >= 0 m/s, got {v}")
            if v > 60.0:
                raise ValueError(f"profile[{i}]: speed must be <= 60 m/s, got {v}")
            if x < 0:
                raise ValueError(f"profile[{i}]: {self.basis} must be >= 0 {unit}, got {x}")
            if clean and x <= clean[-1][0]:
                raise ValueError(
                    f"profile[{i}]: {self.basis} must increase strictly, got {x} {unit} after "
                    f"{clean[-1][0]} {unit}"
                )
            clean.append((x, v))
        object.__setattr__(self, "points", tuple(clean))
        if self.basis == "distance" and any(v <= 0 for _, v in clean[:-1]):
            i = next(i for i, (_, v) in enumerate(clean[:-1]) if v <= 0)
            raise ValueError(
                f"profile[{i}]: a distance profile can only stop at its last point (the car "
                "would never get past a standstill); use basis = 'time' for stop-and-go"
            )
        for i in range(1, len(clean)):
            a = self._segment_accel(clean[i - 1], clean[i])
            if a > self.accel_max * (1 + 1e-9):
                raise ValueError(
                    f"profile[{i}]: the segment from profile[{i - 1}] needs {a:.3g} m/s^2, more "
                    f"than accel_max = {self.accel_max:g} m/s^2"
                )
            if -a > self.decel_max * (1 + 1e-9):
                raise ValueError(
                    f"profile[{i}]: the segment from profile[{i - 1}] needs {-a:.3g} m/s^2 of "
                    f"braking, more than decel_max = {self.decel_max:g} m/s^2"
                )

    def _segment_accel(self, p0: tuple[float, float], p1: tuple[float, float]) -> float:
        """The segment's acceleration of largest magnitude [m/s^2] (signed)."""
        (x0, v0), (x1, v1) = p0, p1
        if self.basis == "time":
            return (v1 - v0) / (x1 - x0)
        # v dv/ds along a speed linear in s is largest at the faster end.
        return max(v0, v1) * (v1 - v0) / (x1 - x0)

    @property
    def speeds(self) -> np.ndarray:
        """(m,) the points' speeds [m/s]."""
        return np.array([v for _, v in self.points])

    def speed_at(self, x: np.ndarray | float) -> np.ndarray:
        """The profile's speed [m/s] at time or distance ``x`` (held flat beyond its ends)."""
        xs = np.array([p[0] for p in self.points])
        return np.interp(x, xs, self.speeds)

    def plan(self, dt: float, n_steps: int) -> SpeedPlan:
        """The jerk-limited plan, one entry per control step (see the module docstring).

        Args:
            dt: control period T_c [s].
            n_steps: number of control steps.
        """
        h = dt / _FINE
        n_fine = n_steps * _FINE + 1
        t = h * np.arange(n_fine)
        if self.basis == "time":
            v_nom = self.speed_at(t)
        else:
            v_nom = np.empty(n_fine)
            s = 0.0
            for i in range(n_fine):  # ds/dt = v(s), midpoint rule
                v_nom[i] = float(self.speed_at(s))
                s += h * float(self.speed_at(s + 0.5 * h * v_nom[i]))
        # Steps of acceleration at the corners → the window of the moving average.
        # A corner between two fine samples splits its step over two differences: span three.
        a_nom = np.diff(v_nom) / h
        jumps = np.abs(a_nom[3:] - a_nom[:-3])
        jump = float(jumps.max()) if jumps.size else 0.0
        width = max(1, math.ceil(jump / self.jerk_max / h))
        if width > 1:
            pad = np.concatenate([np.full(width, v_nom[0]), v_nom, np.full(width, v_nom[-1])])
            kernel = np.ones(width) / width
            smooth = np.convolve(pad, kernel, mode="same")[width : width + n_fine]
        else:
            smooth = v_nom
        smooth = np.maximum(smooth, 0.0)
        s_fine = np.concatenate([[0.0], np.cumsum(0.5 * h * (smooth[1:] + smooth[:-1]))])
        a_fine = np.gradient(smooth, h)
        idx = _FINE * np.arange(n_steps)
        return SpeedPlan(t[idx], s_fine[idx], smooth[idx], a_fine[idx])
