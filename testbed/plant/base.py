"""The interface every plant shares, and what a plant's sensors and start are made of.

A plant advances one control period at a time with the steering command the actuator applies,
and reports its true state and a noisy measurement in the paper's path-frame coordinates
[β, r, ψ_L, y_L] [rad, rad/s, rad, m], plus its world pose. The closed loop
(:mod:`testbed.sim.loop`) only talks to this interface, so every controller runs on the linear
plant (:mod:`testbed.plant.linear`) and on the MuJoCo plant (:mod:`testbed.plant.mujoco`) alike.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol, get_args, runtime_checkable

import numpy as np

from testbed.plant.road import ReferencePath
from testbed.tables import key

__all__ = [
    "DEFAULT_NOISE_STD",
    "TYRE_MODES",
    "InitialCondition",
    "Plant",
    "SensorNoise",
    "SpeedPlant",
    "TyreMode",
]

# How the MuJoCo plant makes the tangential tyre forces: testbed.plant.tyre's Magic Formula, or
# MuJoCo's own contact friction (kept for comparison: its force does not depend on slip angle).
# Declared here, not in the tyre module, so that reading a scenario does not compile the tyre
# kernels.
TyreMode = Literal["magic-formula", "native"]
TYRE_MODES: tuple[str, ...] = get_args(TyreMode)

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

    std: tuple[float, float, float, float] = key(
        DEFAULT_NOISE_STD,
        unit="rad, rad/s, rad, m",
        doc="1σ of [β, r, ψ_L, y_L], each >= 0; zeros for a noiseless sensor",
    )

    def __post_init__(self) -> None:
        std = tuple(float(s) for s in self.std)
        if len(std) != 4 or not all(np.isfinite(s) and s >= 0 for s in std):
            raise ValueError(
                f"std: must be 4 finite numbers >= 0 for [beta, r, psi_L, y_L], got {self.std}"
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

    @property
    def substeps(self) -> int:
        """Integration steps per control period, each with a command of its own (1: one hold)."""
        ...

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

    def step_commands(self, commands: np.ndarray) -> None:
        """Advance one control period with a demand [rad] per substep, (substeps,).

        What a command arriving within the period does (``apply = "arrival"``).
        """
        ...

    @property
    def steering_applied(self) -> float:
        """Road-wheel steering angle after the steering actuator's dynamics [rad]."""
        ...

    @property
    def warning(self) -> str | None:
        """A description of numerical trouble since reset (NaN, solver warnings), else None."""
        ...

    @property
    def failed(self) -> bool:
        """Whether the simulation broke down since reset (MuJoCo reset the state): a void run.

        ``warning`` says when and why.
        """
        ...


@runtime_checkable
class SpeedPlant(Plant, Protocol):
    """A plant whose speed follows a plan (docs/speed.md): what the speed stages call."""

    def longitudinal(self) -> np.ndarray:
        """True [v [m/s], a_x [m/s^2]] (2,)."""
        ...

    def measure_longitudinal(self) -> np.ndarray:
        """Measured [v, a_x] (2,) as the sensor samples them now."""
        ...

    def set_speed_target(self, speed: float) -> None:
        """Move the on-board speed hold's target to ``speed`` [m/s]."""
        ...

    def step(self, steering: float, accel: float | None = None) -> None:
        """Advance one control period; ``accel`` [m/s^2] drives the drive/brake actuator."""
        ...
