"""The MuJoCo plant: the SUV with Magic Formula tyres, its actuator and sensors."""

from testbed.plant.mujoco.plant import MujocoPlant, SpeedHold, SteeringActuator

__all__ = ["MujocoPlant", "SpeedHold", "SteeringActuator"]
