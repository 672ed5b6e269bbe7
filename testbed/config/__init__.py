"""Configuration: vehicle and gain parameter sets, scenario files."""

from testbed.config.params import GainSet, VehicleParams, load_gains, load_vehicle

__all__ = ["GainSet", "VehicleParams", "load_gains", "load_vehicle"]
