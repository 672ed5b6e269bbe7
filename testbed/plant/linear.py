"""The linear plant: the paper's discrete model driven by the path's curvature."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from testbed.plant.base import InitialCondition, SensorNoise
from testbed.plant.lateral_model import LateralModel
from testbed.plant.road import ReferencePath

__all__ = ["LinearPlant"]


@dataclass
class LinearPlant:
    """The paper's discrete model as the plant, with the path's curvature as disturbance.

    The curvature input at step k is the path's curvature at the nominal station
    ``initial.s + speed · k · dt``, the same profile the controllers are given, so with a
    matching model the controllers' predictions can be exact. With a 3-state model the
    side-slip β is reported as 0.

    Args:
        model: the discrete model (3 or 4 states) that plays the plant.
        path: the reference path.
        noise: sensor noise.
        initial: initial offset and heading.
        preview_distance: l_s [m], to place the CG from y_L in the world pose.
    """

    model: LateralModel
    path: ReferencePath
    noise: SensorNoise = field(default_factory=SensorNoise)
    initial: InitialCondition = field(default_factory=InitialCondition)
    preview_distance: float = 0.0

    def __post_init__(self) -> None:
        self.dt = self.model.dt
        self.speed = self.model.v
        self._idx = np.array(self.model.state_indices)
        self._std = np.asarray(self.noise.std)
        self._x = np.zeros(self.model.n_states)
        self._full = np.zeros(4)
        self._k = 0
        self._u = 0.0
        self._rng = np.random.default_rng(0)
        self._warning: str | None = None
        self._A, self._B, self._P = self.model.A, self.model.B, self.model.P
        self._rho = np.zeros(0)  # the path's curvature at each step's station, filled ahead
        self.reset(0)

    def reset(self, seed: int) -> None:
        """Return to the initial condition; reseed the sensor noise with ``seed``."""
        self._rng = np.random.default_rng(seed)
        self._k = 0
        self._u = 0.0
        self._warning = None
        full = np.zeros(4)
        full[2] = self.initial.heading
        # The preview point sits l_s ahead: its offset grows with the heading error.
        full[3] = self.initial.offset + self.preview_distance * np.sin(self.initial.heading)
        self._x = full[self._idx].copy()

    def state(self) -> np.ndarray:
        """True [β, r, ψ_L, y_L] (4,)."""
        self._full[self._idx] = self._x
        return self._full.copy()

    def measure(self) -> np.ndarray:
        """Noisy [β, r, ψ_L, y_L] (4,)."""
        return self.state() + self._std * self._rng.standard_normal(4)

    def station(self) -> float:
        """Nominal arc length [m]: the linear model has no longitudinal dynamics."""
        return self.initial.s + self.speed * self._k * self.dt

    def pose(self) -> tuple[float, float, float]:
        """World pose of the CG, placed from the path-frame state."""
        x = self.state()
        s = self.station()
        lateral = x[3] - self.preview_distance * np.sin(x[2])
        px, py, heading = self.path.pose_at(s, lateral)
        return px, py, heading + x[2]

    def step(self, steering: float) -> None:
        """Advance one control period; steering is applied as it is (no actuator lag)."""
        k = self._k
        if k >= len(self._rho):
            self._curvature_ahead(k)
        u = float(steering)
        self._u = u
        x = self._A @ self._x  # the same operations in the same order as A x + B u + P ρ
        x += self._B * u
        x += self._P * self._rho[k]
        self._x = x
        self._k = k + 1
        # The sum of four numbers is finite exactly when each is (or it overflows: then the
        # full check decides).
        if self._warning is None and not math.isfinite(x.sum()) and not np.isfinite(x).all():
            self._warning = f"non-finite state at step {self._k}"

    substeps = 1  # one zero-order-hold command per control period

    def step_commands(self, commands: np.ndarray) -> None:
        """Advance one control period with the demand of its one (sub)step (``commands[0]``)."""
        self.step(float(commands[0]))

    def _curvature_ahead(self, k: int) -> None:
        """The curvature at the stations of steps up to twice ``k`` (at least 512 steps)."""
        n = max(512, 2 * k)
        # Each station as station() computes it: s + (v · k) · dt, element by element.
        stations = self.initial.s + self.speed * np.arange(n, dtype=float) * self.dt
        self._rho = np.asarray(self.path.curvature_at(stations), dtype=float)

    @property
    def steering_applied(self) -> float:
        """Steering applied over the last period [rad]."""
        return self._u

    @property
    def warning(self) -> str | None:
        """Numerical trouble since reset, else None."""
        return self._warning

    @property
    def failed(self) -> bool:
        """Always False: the linear plant's state is never reset behind the loop's back."""
        return False
