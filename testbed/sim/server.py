"""The cloud's server: a number of cores computing the fleet's controllers, in a stated order.

Each vehicle's packet that reaches the cloud releases a *job*: compute that vehicle's command.
Its deadline is the vehicle's next tick. The server has ``cores`` identical cores and runs each
job to the end once started (a controller step is not preempted); a vehicle's controller runs
one step at a time (its job waits for its previous one to finish). When a core is free it takes,
among the jobs ready by then, the one its policy names:

* ``fifo`` — the earliest released (ties: the lower vehicle index);
* ``edf`` — the earliest deadline (ties: the earliest released, then the lower index);
* ``round-robin`` — the next vehicle after the one served last, cyclically.

A command finished after its deadline is still sent, late: its lateness shows in the input
delay d^I the vehicle sees, and is counted. A job's compute time comes from a delay model in
seconds (drawn from the server's own generator, so that it is deterministic) or is given per job
by the caller (measured from the controller: then the run is not deterministic).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field
from typing import get_args

import numpy as np

from testbed.config.fleet import Policy
from testbed.errors import BadInput
from testbed.network.delays import Constant, Delay

__all__ = ["POLICIES", "CloudServer", "Job", "Policy", "ServerConfig"]

POLICIES: tuple[str, ...] = get_args(Policy)


@dataclass(frozen=True)
class ServerConfig:
    """The cloud's compute.

    Attributes:
        cores: number of cores (>= 1).
        compute: the compute time of one controller step, a delay model in seconds.
        policy: ``fifo``, ``edf`` or ``round-robin``.
    """

    cores: int = 1
    compute: Delay = field(default_factory=lambda: Constant(0.0))
    policy: Policy = "fifo"

    def __post_init__(self) -> None:
        c = self.cores
        if isinstance(c, bool) or not isinstance(c, int) or c < 1:
            raise BadInput(f"cores: must be an integer >= 1, got {c!r}")
        if self.policy not in POLICIES:
            raise BadInput(f"policy: got {self.policy!r}; allowed: {', '.join(POLICIES)}")


@dataclass(frozen=True)
class Job:
    """One finished (or started) job.

    Attributes:
        vehicle: the vehicle's index.
        tag: what the caller attached (its packet's stamp, say).
        release: when the packet reached the cloud [s].
        deadline: the vehicle's next tick [s].
        start: when a core took it [s].
        finish: when its command left [s].
    """

    vehicle: int
    tag: int
    release: float
    deadline: float
    start: float
    finish: float

    @property
    def late(self) -> bool:
        """Finished after its deadline."""
        return self.finish > self.deadline


class CloudServer:
    """A non-preemptive multi-core scheduler advanced in time windows.

    :meth:`submit` the jobs a window's packets release, then :meth:`run_until` the window's end:
    it starts every job a core can take before that time and returns them (a job's finish may
    lie past the window: its command is sent then). Jobs not started wait for the next window,
    where a later job may go first if the policy says so.

    Args:
        config: cores, compute-time model and policy.
        n_vehicles: the fleet's size (for round-robin).
        rng: the compute times' own generator.
        dt: the control period [s], for a compute-time model given in steps.
    """

    def __init__(
        self,
        config: ServerConfig,
        n_vehicles: int,
        rng: np.random.Generator | None = None,
        dt: float | None = None,
    ) -> None:
        self.config = config
        self.n_vehicles = n_vehicles
        self._dt = dt  # the control period, for a compute model in steps
        self.reset(rng if rng is not None else np.random.default_rng(0))

    def reset(self, rng: np.random.Generator) -> None:
        """No job, every core free from time −∞; compute times restart from ``rng``."""
        self._rng = rng
        self._free = [-math.inf] * self.config.cores  # a heap of when each core is free [s]
        self._pending: list[tuple[float, float, int, int, float]] = []
        self._vehicle_free = [-math.inf] * self.n_vehicles  # its previous job's finish [s]
        self._last = self.n_vehicles - 1  # round-robin: so that vehicle 0 goes first
        self.late = 0
        self.busy_time = 0.0
        self.done = 0

    def submit(
        self,
        vehicle: int,
        release: float,
        deadline: float,
        tag: int = 0,
        compute: float | None = None,
    ) -> None:
        """Release a job at ``release`` [s] due at ``deadline`` [s].

        Args:
            vehicle: the vehicle's index.
            release: when its packet reached the cloud [s].
            deadline: the vehicle's next tick [s].
            tag: returned with the job.
            compute: its compute time [s]; None draws one from the model.
        """
        if compute is None:
            compute = float(self.config.compute.delays(self._rng, 1, self._dt)[0])
        self._pending.append((release, deadline, vehicle, tag, compute))

    def withdraw(self, vehicle: int) -> None:
        """Drop the jobs of ``vehicle`` not started yet (it left the run)."""
        self._pending = [p for p in self._pending if p[2] != vehicle]

    def _pick(self, ready: list[int]) -> int:
        """Which of the ready pending jobs (indices into ``_pending``) the policy takes."""
        pending, policy = self._pending, self.config.policy
        if policy == "fifo":
            return min(ready, key=lambda i: (pending[i][0], pending[i][2], i))
        if policy == "edf":
            return min(ready, key=lambda i: (pending[i][1], pending[i][0], pending[i][2], i))
        n = self.n_vehicles
        return min(ready, key=lambda i: ((pending[i][2] - self._last - 1) % n, pending[i][0], i))

    def run_until(self, end: float) -> list[Job]:
        """Start every job a core can take before ``end`` [s]; the started jobs, in start order.

        A job is ready once released and its vehicle's previous job has finished.
        """
        started: list[Job] = []
        free, vehicle_free, pending = self._free, self._vehicle_free, self._pending
        # Each pending job's ready time, kept beside it: only the jobs of the vehicle just
        # served change (its previous job's finish moved), so one pass per window suffices.
        ready_at = [max(p[0], vehicle_free[p[2]]) for p in pending]
        waiting = [0] * self.n_vehicles  # pending jobs per vehicle
        for p in pending:
            waiting[p[2]] += 1
        while pending:
            first = min(ready_at)
            t = max(free[0], first)  # the earliest free core, the first ready job
            if t >= end:
                break
            if t == first and ready_at.count(first) == 1:
                j = ready_at.index(first)  # the only job ready: every policy takes it
            else:
                j = self._pick([i for i, r in enumerate(ready_at) if r <= t])
            release, deadline, vehicle, tag, compute = pending.pop(j)
            del ready_at[j]
            finish = t + compute
            heapq.heapreplace(free, finish)
            vehicle_free[vehicle] = finish
            waiting[vehicle] -= 1
            if waiting[vehicle]:
                for i, p in enumerate(pending):
                    if p[2] == vehicle:
                        ready_at[i] = max(p[0], finish)
            self._last = vehicle
            job = Job(vehicle, tag, release, deadline, t, finish)
            self.busy_time += compute
            self.done += 1
            self.late += job.late
            started.append(job)
        return started
