"""The MuJoCo plant: the SUV with Magic Formula tyres, its actuator and sensors."""

from testbed.plant.mujoco.actuators import SpeedHold, SteeringActuator, Timing
from testbed.plant.mujoco.plant import MujocoPlant

__all__ = ["MujocoPlant", "SpeedHold", "SteeringActuator", "Timing"]
