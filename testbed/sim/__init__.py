"""Simulation: the closed loop, one experiment, metrics, sweeps."""

from testbed.sim.loop import RunLog, run_closed_loop

__all__ = ["RunLog", "run_closed_loop"]
