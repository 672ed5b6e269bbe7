"""Simulation: the closed loop, one experiment, metrics, sweeps."""

from testbed.sim.loop import RunLog, build_vehicle, run_closed_loop, run_vehicles

__all__ = ["RunLog", "build_vehicle", "run_closed_loop", "run_vehicles"]
