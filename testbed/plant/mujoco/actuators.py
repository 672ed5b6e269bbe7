"""What the MuJoCo plant is made of besides the SUV: steering, speed hold, drive/brake, timing."""

from __future__ import annotations

import math
from dataclasses import dataclass

from testbed.params import BodyParams
from testbed.tables import check_fields, key

__all__ = ["DriveBrake", "SpeedHold", "SteeringActuator", "Timing"]


@dataclass(frozen=True)
class SteeringActuator:
    """An electric power steering seen from the road wheels.

    Command → dead time → rate limit → first-order lag (all three time-invariant, so the order of
    the dead time among them does not matter).

    Attributes:
        rate_limit: largest road-wheel steering rate [rad/s].
        time_constant: first-order lag [s]; 0 for none.
        dead_time: pure delay [s]; rounded to whole physics steps.
        max_angle: largest road-wheel angle of the bicycle model [rad].
    """

    rate_limit: float = 1.0
    time_constant: float = 0.05
    dead_time: float = 0.0
    max_angle: float = 0.6

    def __post_init__(self) -> None:
        for name in ("rate_limit", "max_angle"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"steering.{name}: must be a finite number > 0, got {value!r}")
        for name in ("time_constant", "dead_time"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"steering.{name}: must be a finite number >= 0, got {value!r}")

    @classmethod
    def from_body(cls, body: BodyParams) -> SteeringActuator:
        """The actuator documented in a parameter set's body table."""
        return cls(
            body.steer_rate_max, body.steer_time_constant, body.steer_dead_time, body.steer_max
        )


@dataclass(frozen=True)
class SpeedHold:
    """PI drive-torque controller holding the longitudinal speed; torque split to four wheels.

    The force demand is m (k_p e + k_i ∫e) with e the speed error, limited to μ m g.

    Attributes:
        kp: proportional gain [1/s].
        ki: integral gain [1/s^2].
    """

    kp: float = 2.0
    ki: float = 1.0

    def __post_init__(self) -> None:
        for name in ("kp", "ki"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"speed_hold.{name}: must be a finite number >= 0, got {value!r}")


@dataclass(frozen=True)
class DriveBrake:
    """Drive and brake seen from the wheels, following an acceleration demand.

    The demand a [m/s^2] is limited to [-max_decel, max_accel], turned into the force m a and
    passed through a first-order lag (engine and brake-pressure build-up), then applied as equal
    torques on the four wheel spins. A brake force opposes the motion and is never more than
    that of a stiff damper reaching the largest brake force at ``hold_speed``: the car comes to
    rest and is held there instead of being pushed backwards. Used in place of the
    plant's speed hold when the speed is controlled from the cloud.

    Attributes:
        max_accel: largest drive acceleration [m/s^2].
        max_decel: largest brake deceleration [m/s^2] (a positive number).
        time_constant: first-order lag of the force [s]; 0 for none.
        hold_speed: speed at which the standstill damper reaches the largest brake force [m/s].
    """

    max_accel: float = key(3.0, unit="m/s^2", range="(0, inf)", doc="largest drive acceleration")
    max_decel: float = key(
        6.0, unit="m/s^2", range="(0, inf)", doc="largest brake deceleration (a positive number)"
    )
    time_constant: float = key(
        0.2, unit="s", range="[0, inf)", doc="first-order lag of the force; 0 for none"
    )
    hold_speed: float = key(
        0.2, unit="m/s", range="(0, inf)", doc="the standstill damper's full brake force here"
    )

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class Timing:
    """Physics step and control period, the second an integer multiple of the first.

    Attributes:
        control_period: T_c [s].
        physics_step: MuJoCo time step [s].
    """

    control_period: float = 0.05
    physics_step: float = 0.002

    def __post_init__(self) -> None:
        for name in ("control_period", "physics_step"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a finite number > 0 s, got {value!r}")
        ratio = self.control_period / self.physics_step
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise ValueError(
                f"control_period: {self.control_period} s must be an integer multiple of "
                f"physics_step {self.physics_step} s"
            )

    @property
    def substeps(self) -> int:
        """Physics steps per control period."""
        return round(self.control_period / self.physics_step)
