"""The longitudinal point-mass platoon: N vehicles on one road, each with an actuator lag.

Each vehicle i is a point mass whose acceleration follows the commanded acceleration u_i through
a first-order lag τ (the drive/brake actuator):

    ẋ_i = v_i,   v̇_i = a_i,   ȧ_i = (u_i − a_i) / τ,

with x_i the position of its front bumper along the road [m]. The command is held over each
control period T_c (zero-order hold), so one control step is the exact discretisation
z(k+1) = Φ z(k) + Γ u(k), z = [x, v, a] (:func:`point_mass_matrices`). Vehicle 0 leads; the gap
of vehicle i ≥ 1 is x_{i−1} − x_i − L (L the vehicles' length), which its radar measures on
board. A gap ≤ 0 is a collision: :class:`PointMassPlatoon` records the first one and the loop
ends the run there (the collision event), nothing raises.

The platoon is one object for all N vehicles (one road), stepped once per control step with
every vehicle's applied command; it is not a :class:`testbed.plant.base.Plant`, whose state is
the lateral path-frame state of one vehicle (docs/platoon.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

__all__ = ["LONGITUDINAL_STATES", "PlatoonGaps", "PointMassPlatoon", "point_mass_matrices"]

LONGITUDINAL_STATES = ("x", "v", "a")


def point_mass_matrices(time_constant: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(Φ (3, 3), Γ (3,)): the point mass with actuator lag τ, ZOH-discretised at ``dt``.

    Args:
        time_constant: τ, the actuator lag [s] (> 0).
        dt: the control period T_c [s] (> 0).

    Raises:
        ValueError: τ or T_c not a finite number > 0.
    """
    for name, value in (("time_constant", time_constant), ("dt", dt)):
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name}: must be a finite number > 0 [s], got {value!r}")
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0 / time_constant]])
    b = np.array([0.0, 0.0, 1.0 / time_constant])
    # The exact ZOH discretisation: expm of the augmented matrix [[A, B], [0, 0]] · T_c.
    m = np.zeros((4, 4))
    m[:3, :3], m[:3, 3] = a, b
    e = expm(m * dt)
    phi, gamma = e[:3, :3].copy(), e[:3, 3].copy()
    phi.setflags(write=False)
    gamma.setflags(write=False)
    return phi, gamma


class PlatoonGaps:
    """The gaps of vehicles one behind the other, from their ``z`` [x, v, a] and ``length``."""

    z: np.ndarray
    length: float

    def gaps(self) -> np.ndarray:
        """(N − 1,) the followers' gaps x_{i−1} − x_i − L [m]."""
        x = self.z[:, 0]
        return x[:-1] - x[1:] - self.length

    def gap_rates(self) -> np.ndarray:
        """(N − 1,) the followers' closing rates v_{i−1} − v_i [m/s]."""
        v = self.z[:, 1]
        return v[:-1] - v[1:]


@dataclass
class PointMassPlatoon(PlatoonGaps):
    """N point masses with actuator lag on one road (the module docstring).

    Args:
        positions: (N,) initial front-bumper positions [m], leader first, decreasing.
        speeds: (N,) initial speeds [m/s].
        time_constant: τ, the actuator lag [s].
        dt: the control period T_c [s].
        length: L, every vehicle's length [m] (gap = x_{i−1} − x_i − L).

    Attributes:
        z: (N, 3) the true [x, v, a] of every vehicle.
        u: (N,) the commands applied over the last period [m/s^2].
        collision: (step, follower index) of the first gap ≤ 0, None while there is none.
    """

    positions: np.ndarray
    speeds: np.ndarray
    time_constant: float
    dt: float
    length: float = 4.0

    def __post_init__(self) -> None:
        x0 = np.array(self.positions, dtype=float).reshape(-1)
        v0 = np.array(self.speeds, dtype=float).reshape(-1)
        if x0.size < 1 or v0.shape != x0.shape:
            raise ValueError(f"speeds: need one per vehicle ({x0.size}), got {v0.size}")
        if not (np.all(np.isfinite(x0)) and np.all(np.isfinite(v0))):
            raise ValueError("positions, speeds: must be finite")
        if not (math.isfinite(self.length) and self.length >= 0):
            raise ValueError(f"length: must be a finite number >= 0 [m], got {self.length!r}")
        self._x0, self._v0 = x0, v0
        self.phi, self.gamma = point_mass_matrices(self.time_constant, self.dt)
        self._phi_t = np.ascontiguousarray(self.phi.T)
        self.reset()

    @property
    def size(self) -> int:
        """Number of vehicles N (leader included)."""
        return self._x0.size

    def reset(self) -> None:
        """Back to the initial positions and speeds, at rest in acceleration."""
        n = self.size
        self.z = np.zeros((n, 3))
        self.z[:, 0], self.z[:, 1] = self._x0, self._v0
        self.u = np.zeros(n)
        self.collision: tuple[int, int] | None = None
        self._k = 0
        self._check(0)

    def step(self, u: np.ndarray, steering: np.ndarray | None = None) -> None:
        """Advance one control period with every vehicle's applied command ``u`` (N,) [m/s^2].

        Raises:
            ValueError: ``steering`` given (a point mass has none).
        """
        if steering is not None:
            raise ValueError("steering: a point mass is not steered")
        u = np.asarray(u, dtype=float)
        self.u = u.copy()
        self.z = self.z @ self._phi_t + np.outer(u, self.gamma)
        self._k += 1
        self._check(self._k)

    def measure_lateral(self) -> np.ndarray:
        """A point mass has no lateral state.

        Raises:
            ValueError: always.
        """
        raise ValueError("a point mass has no lateral state")

    def curvature_ahead(self, distance: np.ndarray) -> np.ndarray:
        """(N, len(distance)) zeros: a point mass's road is straight."""
        return np.zeros((self.size, len(distance)))

    def fault(self, index: int) -> str | None:
        """Why vehicle ``index`` cannot go on: never (a point mass keeps to its road)."""
        return None

    def warnings(self) -> list[str]:
        """Numerical trouble of the plant itself: none (a finite state is checked by the loop)."""
        return []

    def events(self) -> list[dict[str, object]]:
        """The collision event, as a fleet's: ``{"kind", "vehicles": [i − 1, i], "step", "t"}``.

        ``step`` is the control step in which the gap closed, ``t`` [s] the end of its period.
        """
        if self.collision is None:
            return []
        at, who = self.collision
        return [
            {"kind": "collision", "vehicles": [who - 1, who], "step": at - 1, "t": at * self.dt}
        ]

    def columns(self, n: int) -> dict[str, np.ndarray]:
        """Per-step columns beyond [x, v, a] (none for a point mass)."""
        return {}

    def _check(self, k: int) -> None:
        if self.collision is None and self.size > 1:
            hit = np.flatnonzero(self.gaps() <= 0.0)
            if hit.size:
                self.collision = (k, int(hit[0]) + 1)
