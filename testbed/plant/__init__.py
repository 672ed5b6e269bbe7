"""The plant side: the plant interface, the linear plant, the lateral model, roads, tyres, the SUV.

The MuJoCo plant is :class:`testbed.plant.mujoco.MujocoPlant` (imported on demand: it compiles
its physics kernel on first use).
"""

from testbed.plant.base import InitialCondition, Plant, SensorNoise
from testbed.plant.lateral_model import LateralModel
from testbed.plant.linear import LinearPlant
from testbed.plant.road import ReferencePath, lane_change, make_path

__all__ = [
    "InitialCondition",
    "LateralModel",
    "LinearPlant",
    "Plant",
    "ReferencePath",
    "SensorNoise",
    "lane_change",
    "make_path",
]
