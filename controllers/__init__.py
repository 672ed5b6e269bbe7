"""Cloud controllers: they see only what the network delivers, never the plant."""

from controllers.base import (
    Controller,
    ControllerSetup,
    DelayBounds,
    GainMatrices,
    LinearModelData,
    RoadPreview,
    SpeedData,
    VehicleData,
)
from controllers.registry import BUILTIN_CONTROLLERS, CONTROLLER_NAMES, build_controller

__all__ = [
    "BUILTIN_CONTROLLERS",
    "CONTROLLER_NAMES",
    "Controller",
    "ControllerSetup",
    "DelayBounds",
    "GainMatrices",
    "LinearModelData",
    "RoadPreview",
    "SpeedData",
    "VehicleData",
    "build_controller",
]
