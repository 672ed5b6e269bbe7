"""Cloud controllers: they see only what the network delivers, never the plant."""

from controllers.base import Controller, DelayBounds, LinearModelData
from controllers.factory import CONTROLLER_NAMES, make_controller

__all__ = [
    "CONTROLLER_NAMES",
    "Controller",
    "DelayBounds",
    "LinearModelData",
    "make_controller",
]
