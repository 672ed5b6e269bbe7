"""The MuJoCo plant: the SUV with Magic Formula tyres, its actuator and sensors.

:class:`MujocoPlant` is loaded on first use: the actuator models (imported by the scenario
schema) must not import MuJoCo, which reads ``MUJOCO_GL`` once, when it is first imported
(``testbed run --video`` sets it before that).
"""

from typing import TYPE_CHECKING, Any

from testbed.plant.mujoco.actuators import SpeedHold, SteeringActuator, Timing

if TYPE_CHECKING:
    from testbed.plant.mujoco.plant import MujocoPlant

__all__ = ["MujocoPlant", "SpeedHold", "SteeringActuator", "Timing"]


def __getattr__(name: str) -> Any:
    if name == "MujocoPlant":
        from testbed.plant.mujoco.plant import MujocoPlant

        return MujocoPlant
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
