"""Plants: the interface every plant shares, and the linear plant.

A plant advances one control period at a time with the steering command the actuator applies,
and reports its true state and a noisy measurement in the paper's path-frame coordinates
[β, r, ψ_L, y_L] [rad, rad/s, rad, m], plus its world pose. The closed loop
(:mod:`testbed.loop`) only talks to this interface, so every controller runs on the linear plant
and on the MuJoCo plant (:mod:`testbed.mujoco_plant`) alike.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from testbed.lateral_model import LateralModel
from testbed.road import ReferencePath

# Sensor accuracy, 1σ, of a dual-antenna RTK-GNSS/INS as used on test vehicles: position
# 0.02 m, heading 0.1° (0.0017 rad), yaw rate 0.1°/s (0.0017 rad/s); side-slip from GNSS
# velocity ≈ 0.2° (0.0035 rad) at low speed.
DEFAULT_NOISE_STD = (0.0035, 0.0017, 0.0017, 0.02)


@dataclass(frozen=True)
class SensorNoise:
    """White Gaussian sensor noise, one standard deviation per state.

    Attributes:
        std: (4,) 1σ of [β, r, ψ_L, y_L] [rad, rad/s, rad, m]; zeros for a noiseless sensor.
    """

    std: tuple[float, float, float, float] = DEFAULT_NOISE_STD

    def __post_init__(self) -> None:
        std = tuple(float(s) for s in self.std)
        if len(std) != 4 or not all(np.isfinite(s) and s >= 0 for s in std):
            raise ValueError(
                "noise.std: must be 4 finite numbers >= 0 for [beta, r, psi_L, y_L], "
                f"got {self.std}"
            )
        object.__setattr__(self, "std", std)

    @classmethod
    def none(cls) -> SensorNoise:
        """A noiseless sensor."""
        return cls((0.0, 0.0, 0.0, 0.0))


@dataclass(frozen=True)
class InitialCondition:
    """Where the vehicle starts relative to the reference path.

    Attributes:
        offset: lateral offset of the CG from the path, positive left [m].
        heading: heading relative to the path [rad].
        s: arc length of the start along the path [m].
    """

    offset: float = 1.0
    heading: float = 0.0
    s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("offset", "heading", "s"):
            value = getattr(self, name)
            if not np.isfinite(value):
                raise ValueError(f"initial.{name}: must be finite, got {value!r}")
        if self.s < 0:
            raise ValueError(f"initial.s: must be >= 0 m, got {self.s}")


@runtime_checkable
class Plant(Protocol):
    """What the closed loop needs of a plant.

    Attributes:
        dt: control period T_c [s]; ``step`` advances exactly this much.
        speed: nominal longitudinal speed [m/s].
        path: the reference path the measurement is taken against.
    """

    dt: float
    speed: float
    path: ReferencePath

    def reset(self, seed: int) -> None:
        """Return to the initial condition; reseed the sensor noise."""
        ...

    def state(self) -> np.ndarray:
        """True [β, r, ψ_L, y_L] (4,) at the current instant."""
        ...

    def measure(self) -> np.ndarray:
        """Noisy [β, r, ψ_L, y_L] (4,) as the sensor samples it now."""
        ...

    def pose(self) -> tuple[float, float, float]:
        """World pose (x [m], y [m], yaw [rad]) of the CG."""
        ...

    def station(self) -> float:
        """Arc length of the CG's projection on the path [m]."""
        ...

    def step(self, steering: float) -> None:
        """Advance one control period with ``steering`` [rad] commanded at the actuator."""
        ...

    @property
    def steering_applied(self) -> float:
        """Road-wheel steering angle after the steering actuator's dynamics [rad]."""
        ...

    @property
    def warning(self) -> str | None:
        """A description of numerical trouble since reset (NaN, solver warnings), else None."""
        ...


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
        rho = float(self.path.curvature_at(self.station()))
        self._u = float(steering)
        self._x = self.model.A @ self._x + self.model.B * self._u + self.model.P * rho
        self._k += 1
        if self._warning is None and not np.all(np.isfinite(self._x)):
            self._warning = f"non-finite state at step {self._k}"

    @property
    def steering_applied(self) -> float:
        """Steering applied over the last period [rad]."""
        return self._u

    @property
    def warning(self) -> str | None:
        """Numerical trouble since reset, else None."""
        return self._warning
