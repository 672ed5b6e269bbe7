"""Stages shared by a fleet: one cell per direction and one server for all the vehicles.

Each vehicle of a fleet runs the cycle of :mod:`testbed.sim.stages` with its own sensor,
controller and actuator, ticking at ``t_k = k·T_c + φ`` (its phase φ in [0, T_c)). What the
vehicles share takes the place of their per-vehicle stages, one object in every vehicle's list
(:func:`testbed.sim.stages.run_stages` runs it once per step):

* :class:`CellUplink` — every live vehicle's packet of step k enters one
  :class:`~testbed.network.cell.SharedCell` at its tick; packets at the same instant are taken
  in the order of a permutation of the fleet drawn afresh each step from the run's seed. A
  packet then travels its channel's propagation delay (the channel's own delay model and loss,
  drawn as the per-vehicle channel draws them), so it reaches the cloud at
  ``tick + waiting + transmission + propagation``; each vehicle's cloud takes the freshest
  packet arrived by its tick (rule ``freshest`` only) and its :class:`~testbed.sim.stages.Uplink`
  fills the vehicle's signals and record as it does alone.
* :class:`ServerCloud` — each vehicle's controller computes its command of step m as alone;
  that step is a *job* of one :class:`~testbed.sim.server.CloudServer`, released when the
  packet the controller takes reached the cloud (between two ticks; at the tick when it arrived
  at the tick itself or no fresher one came), due at the vehicle's next tick, its compute time
  drawn from the server's model (or the measured wall time, ``compute = "measured"``: then
  released at the tick). The command leaves when its job finishes: a late one is still sent,
  its lateness in d^I, and counted.
* :class:`CellDownlink` — each command leaves the cloud (at its tick plus the compute time, or
  when the server finished it), passes the downlink's cell (if any) and its channel's
  propagation delay; each vehicle's actuator applies the freshest command arrived, and its
  :class:`~testbed.sim.stages.Downlink` works as alone.

Time: a shared stage works in one absolute time axis, window by window (step k is
``[k·T_c, (k+1)·T_c)``); a vehicle's channel in its own (its ticks at ``k·T_c``), so that a vehicle
of phase 0 on a cell of infinite rate and an idle server has exactly the arithmetic of one
vehicle alone (the same timeseries, bit for bit). A command whose job or cell transmission
starts after the window's end is held over to the window it falls in: all that can arrive by a
vehicle's tick is known when that vehicle's delivery runs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from testbed.errors import BadInput
from testbed.network.cell import SharedCell
from testbed.network.channel import Channel, ChannelConfig
from testbed.sim.server import CloudServer, Job
from testbed.sim.stages import Cloud, Downlink, Signals, Stage, Uplink

__all__ = [
    "CellChannel",
    "CellDownlink",
    "CellUplink",
    "FleetMember",
    "ServerCloud",
]

# An arrival this close to a grid instant (in grid steps) counts as at it (as in Channel).
_GRID_TOL = 1e-6


class CellChannel:
    """A vehicle's channel whose packets leave through a shared stage (a cell, a server).

    The channel draws what a :class:`~testbed.network.channel.Channel` of the same
    configuration draws from the same generator (propagation delays, losses, duplicates, compute
    times), in the same order, and the receiver keeps the freshest packet; but a packet's
    departure is told to it by the shared stage (:meth:`place`), which adds the waiting and
    transmission in the cell, or the time the server took. Rule ``freshest`` only.

    Args:
        config: the channel's configuration (its delay model is the propagation part).
        n_steps: number of steps (one packet sent per step).
        rng: the channel's own generator.
        payload_size: length of each packet's payload vector.
        dt: the control period T_c [s].
        substeps: physics steps per control period, the receiver's grid with
            ``apply = "arrival"`` (1 otherwise).

    Raises:
        BadInput: a ``delay-line`` channel (a cell carries packets).
    """

    def __init__(
        self,
        config: ChannelConfig,
        n_steps: int,
        rng: np.random.Generator,
        payload_size: int = 1,
        dt: float | None = None,
        substeps: int = 1,
    ) -> None:
        if config.rule != "freshest":
            raise BadInput(
                f"rule: {config.rule!r} reads one sample per tick, a cell carries packets; "
                "allowed on a cell: 'freshest'"
            )
        if dt is None or not dt > 0:
            raise ValueError("dt: a cell's channel needs the control period")
        ref = Channel(config, n_steps, rng, payload_size=payload_size, dt=dt, substeps=substeps)
        self.config, self.n_steps, self.rule = config, n_steps, config.rule
        self.timed = True
        self._dt = float(dt)
        self._sub = int(substeps) if config.apply == "arrival" else 1
        self._h = self._dt / self._sub
        if ref.timed:
            self.copy_delay = ref.copy_delay
            self.copy_lost = ref.copy_lost
            self.compute = ref.compute
        else:  # integer steps: the same draws, as seconds
            self.copy_delay = (ref.delay * self._dt)[None, :]
            self.copy_lost = ref.lost[None, :].copy()
            self.compute = np.zeros(n_steps)
        self._dup_mask = ref._dup if ref.timed else np.zeros(n_steps, dtype=bool)
        self._measured = config.compute == "measured"
        self._delay_at, self._lost_at = self.copy_delay.tolist(), self.copy_lost.tolist()
        self._compute_at = self.compute.tolist()
        copies = self.copy_delay.shape[0]
        self.payload = np.zeros((n_steps, payload_size))
        self._slot = self.payload[:, 0] if payload_size == 1 else None
        self._grid_len = n_steps * self._sub
        self._grid = np.full((copies, n_steps), self._grid_len, dtype=np.int64)
        self.arrival_time = np.full((copies, n_steps), np.nan)
        self.depart_time = np.full(n_steps, np.nan)
        self.dropped = np.zeros(n_steps, dtype=bool)
        self._newest = [-1] * self._grid_len  # the freshest stamp arrived at each instant
        # Each packet's earliest copy's arrival [s] (NaN: none yet, lost or dropped), read
        # by the fleet's server every step: a list, as it is read and written one at a time.
        self.first_arrival = [math.nan] * n_steps
        self._copies = list(enumerate(zip(self._delay_at, self._lost_at, strict=True)))
        self._used_at = np.full(n_steps, -1, dtype=np.int64)
        self.used = np.zeros(n_steps, dtype=bool)
        self.held = -1
        self._sent = 0
        self._delivered = 0  # grid instants delivered so far

    def departure_offset(self, k: int, extra: float = 0.0) -> float:
        """When packet ``k`` leaves its sender, after its tick [s]: its compute time.

        The channel's compute model's draw, or ``extra`` with ``compute = "measured"``
        (0 without a compute time).
        """
        return extra if self._measured else self._compute_at[k]

    def place(self, k: int, offset: float) -> None:
        """Packet ``k`` left the shared stage ``offset`` seconds after its tick (NaN: dropped).

        Its copies then travel their propagation delays; the receiver takes each at the first
        instant of its grid at or after the arrival.
        """
        if k >= self.n_steps:
            return
        if offset != offset:  # NaN: dropped by the cell's limit
            self.dropped[k] = True
            return
        self.depart_time[k] = depart = k * self._dt + offset
        end, h, newest = self._grid_len, self._h, self._newest
        # Never in the past of the receiver (an arrival within rounding of a delivered tick),
        # nor before the step it is stamped with (a command computed ahead of its tick).
        earliest = max(self._delivered, k * self._sub)
        first = math.nan
        for c, (delays, lost) in self._copies:
            if lost[k]:
                continue
            a = depart + delays[k]
            self.arrival_time[c, k] = a
            if a < first or first != first:  # as numpy's fmin: NaN only when both are
                first = a
            if not math.isfinite(a):
                continue
            g = math.ceil(a / h - _GRID_TOL)
            if g < earliest:
                g = earliest
            self._grid[c, k] = g
            if g < end and k > newest[g]:
                newest[g] = k
        self.first_arrival[k] = first

    def send(self, k: int, payload: np.ndarray | float, extra_delay: float = 0.0) -> None:
        """Hand over packet ``k``'s content (its departure is :meth:`place`'s)."""
        if k != self._sent:
            raise ValueError(f"send: packets must be sent in order, expected step {self._sent}")
        slot = self._slot
        if slot is not None and isinstance(payload, float | int):
            slot[k] = payload
        else:
            self.payload[k] = payload
        self._sent = k + 1

    def _take(self, g: int) -> int:
        newest = self._newest[g]
        if newest > self.held:
            self.held = newest
            self.used[newest] = True
            self._used_at[newest] = g
        return self.held

    def deliver(self, k: int) -> int:
        """Take everything arrived by step ``k``'s tick; the stamp held (-1 if none)."""
        if self._sub != 1:
            return int(self.deliver_period(k)[0])
        self._delivered = k + 1
        return self._take(k)

    def deliver_period(self, k: int) -> np.ndarray:
        """The stamps held at each of period ``k``'s physics steps (substeps,) int64."""
        first = k * self._sub
        row = np.empty(self._sub, dtype=np.int64)
        for j in range(self._sub):
            self._delivered = first + j + 1
            row[j] = self._take(first + j)
        return row

    def effective_delay(self, k: int) -> int:
        """``k - stamp(held)``, or -1 while nothing has arrived."""
        return k - self.held if self.held >= 0 else -1

    def log(self) -> pd.DataFrame:
        """The packet log, one row per packet sent (and per duplicate copy).

        Columns as :meth:`testbed.network.channel.Channel.log` on the time axis, with
        ``send_time`` the tick, ``depart_time`` when the packet left the shared stage [s]
        (compute, server, cell waiting and transmission included; NaN if dropped or not yet
        left), ``delay`` its propagation [s], and ``dropped`` (by the cell's drop-tail limit).
        """
        n = self._sent
        end = self._grid_len
        frames = []
        for c in range(self.copy_delay.shape[0]):
            g = self._grid[c, :n]
            used_at = self._used_at[:n]
            taken = (used_at >= 0) & (g == used_at)
            arrived = g < min(end, self._delivered)
            lost = self.copy_lost[c, :n] | self.dropped[:n]
            frame = pd.DataFrame(
                {
                    "send_step": np.arange(n),
                    "duplicate": c == 1,
                    "send_time": np.arange(n) * self._dt,
                    "depart_time": self.depart_time[:n],
                    "delay": self.copy_delay[c, :n],
                    "arrival_time": self.arrival_time[c, :n],
                    "arrival_step": np.where(g < end, g // self._sub, -1),
                    "applied_time": np.where(taken, used_at * self._h, np.nan),
                    "lost": lost,
                    "dropped": self.dropped[:n],
                    "used": taken,
                    "stale": arrived & ~taken & ~lost,
                }
            )
            if c == 1:
                frame = frame[self._dup_mask[:n]]
            frames.append(frame)
        return pd.concat(frames, ignore_index=True) if len(frames) > 1 else frames[0]


@dataclass
class FleetMember:
    """What a shared stage knows of one vehicle.

    Attributes:
        phase: its tick's offset within the period [s], in [0, T_c).
        signals: its signals.
        uplink: its sensor → cloud channel.
        downlink: its cloud → actuator channel.
        up_stage: its own uplink stage (it fills its signals and record).
        cloud_stage: its own cloud stage (its controller).
        down_stage: its own downlink stage.
    """

    phase: float
    signals: Signals
    uplink: CellChannel | Channel
    downlink: CellChannel | Channel
    up_stage: Uplink
    cloud_stage: Cloud
    down_stage: Downlink


class _Shared(Stage):
    """A stage shared by the fleet: which vehicles are still running, their ticks."""

    def __init__(self, members: Sequence[FleetMember], dt: float) -> None:
        self.members, self.dt = list(members), float(dt)
        self.live = list(range(len(self.members)))

    def tick(self, i: int, k: int) -> float:
        """Vehicle ``i``'s tick of step ``k`` on the shared time axis [s]."""
        return k * self.dt + self.members[i].phase

    def vehicle_stopped(self, index: int, k: int) -> None:
        """Vehicle ``index`` no longer sends."""
        if index in self.live:
            self.live.remove(index)


def _order(times: list[float], vehicles: list[int], rank: np.ndarray) -> list[int]:
    """Positions of the packets in the order the cell takes them: by time, ties by ``rank``."""
    ranks = rank.tolist()
    return sorted(range(len(times)), key=lambda j: (times[j], ranks[vehicles[j]]))


class CellUplink(_Shared):
    """The fleet's uplink: every vehicle's packet through one shared cell, then propagation.

    Args:
        cell: the uplink's cell.
        members: the vehicles (their uplinks are :class:`CellChannel`).
        dt: the control period T_c [s].
        packet_bytes: each packet's size [byte].
        order_rng: the generator of the per-step permutation that orders simultaneous packets.
    """

    def __init__(
        self,
        cell: SharedCell,
        members: Sequence[FleetMember],
        dt: float,
        packet_bytes: int,
        order_rng: np.random.Generator,
    ) -> None:
        super().__init__(members, dt)
        self.cell, self.size, self.rng = cell, int(packet_bytes), order_rng
        self.waits: list[float] = []  # waiting + transmission of every fleet packet [s]

    def step(self, k: int) -> None:
        """Pass step k's packets through the cell, then deliver each vehicle's freshest."""
        live, members = self.live, self.members
        rank = self.rng.permutation(len(members))
        times = [self.tick(i, k) for i in live]
        order = _order(times, live, rank)
        arrivals = np.array([times[j] for j in order])
        left = self.cell.transmit(arrivals, np.full(len(order), self.size), (k + 1) * self.dt)
        left = left.tolist()
        for pos, j in enumerate(order):
            wait = left[pos] - times[j]
            if wait == wait:
                self.waits.append(wait)
            members[live[j]].uplink.place(k, wait)  # type: ignore[union-attr]
        for i in live:
            self.raising = i
            members[i].up_stage.step(k)
        self.raising = None


class ServerCloud(_Shared):
    """The fleet's cloud: each vehicle's controller, its step a job of one shared server.

    Vehicle i's step m is one job. It is released when the packet its controller takes at step
    m reached the cloud, if that packet is fresher than the one held at tick m−1 and arrived
    between the ticks (then it is due at tick m: the command can be applied at tick m); else
    (a packet arrived at the tick itself, or no fresher one arrived) at tick m, due at tick
    m+1. The command leaves when its job finishes, into the downlink; a command is never
    applied before its own step's tick (the channel holds it until then).

    A job of step m+1 can be released before the window of step m ends (its packet, sent at
    step m or before, arrived before the window's end): it is found from the uplink's arrivals
    and submitted a step ahead, so that the server's order up to the window's end is final when
    the downlink delivers. Its command's content is the controller's at step m+1. With measured
    compute times (known only once the controller has run) a job is released at its tick, due at
    the next, as a cloud stepping on its own timer.

    Args:
        server: the server (cores, compute-time model, policy).
        members: the vehicles (their downlinks are :class:`CellChannel`).
        dt: the control period T_c [s].
        measured: a job's compute time is its controller's measured wall time
            (``network.downlink.compute = "measured"``), not the server's model.

    Attributes:
        done: the jobs started so far, ``(vehicle, stamp, departure offset [s])`` each (the
            offset from the vehicle's tick of that stamp, negative for a command finished
            before it), not yet taken by the downlink.
        late: late commands per vehicle.
        lateness: how late each late command was [s].
        jobs: every job started, in start order.
    """

    def __init__(
        self,
        server: CloudServer,
        members: Sequence[FleetMember],
        dt: float,
        measured: bool = False,
    ) -> None:
        super().__init__(members, dt)
        self.server, self.measured = server, measured
        self.done: list[tuple[int, int, float]] = []
        self.late = [0] * len(self.members)
        self.lateness: list[float] = []
        self.jobs: list[Job] = []
        self._submitted = [-1] * len(self.members)  # the last step whose job is submitted
        self._arrival: list[float | None] = [None] * len(self.members)  # next step's release

    def arrival(self, i: int, m: int) -> float | None:
        """When the packet vehicle ``i`` takes at step ``m`` reached the cloud [s, shared time].

        Read after step m−1's delivery, from the packets sent before step m: the freshest that
        arrived by tick m, if it is fresher than the one held and arrived before tick m (an
        arrival within the grid's rounding of the tick counts as at it); None otherwise.
        """
        up = self.members[i].uplink
        times = getattr(up, "arrival_time", None)
        if times is None or not up.timed or m >= up.n_steps:
            return None
        lo = up.held + 1
        if lo >= m:
            return None
        arrivals = getattr(up, "first_arrival", None)
        if arrivals is not None:  # a cell's channel: the same test, one packet at a time
            dt = self.dt
            for j in range(m - 1, lo - 1, -1):
                a = arrivals[j]
                if a / dt - _GRID_TOL <= m:
                    if a / dt > m - _GRID_TOL:  # at the tick
                        return None
                    return a + self.members[i].phase
            return None
        first = times[0, lo:m] if times.shape[0] == 1 else np.fmin(times[0, lo:m], times[1, lo:m])
        by_tick = np.flatnonzero(first / self.dt - _GRID_TOL <= m)
        if len(by_tick) == 0:
            return None
        a = float(first[by_tick[-1]])
        if a / self.dt > m - _GRID_TOL:  # at the tick
            return None
        return a + self.members[i].phase

    def _submit(self, i: int, m: int, arrival: float | None, compute: float | None) -> None:
        if arrival is None:
            release, deadline = self.tick(i, m), self.tick(i, m + 1)
        else:
            release, deadline = arrival, self.tick(i, m)
        self.server.submit(i, release, deadline, tag=m, compute=compute)
        self._submitted[i] = m

    def step(self, k: int) -> None:
        """Compute each live vehicle's command; schedule the jobs up to the window's end."""
        server, members = self.server, self.members
        end = (k + 1) * self.dt
        for i in self.live:
            m = members[i]
            self.raising = i  # the vehicle whose controller raises, if one does
            m.cloud_stage.step(k)
            self.raising = None
            compute = m.signals.extra if self.measured else None
            m.signals.extra = 0.0  # the server's time is the command's compute time
            if self._submitted[i] < k:
                self._submit(i, k, self._arrival[i], compute)
        for i in self.live if not self.measured else ():
            self._arrival[i] = a = self.arrival(i, k + 1)
            if a is not None and a < end:
                self._submit(i, k + 1, a, None)  # released within this window
        for job in server.run_until(end):
            self.jobs.append(job)
            self.done.append((job.vehicle, job.tag, job.finish - self.tick(job.vehicle, job.tag)))
            if job.late:
                self.late[job.vehicle] += 1
                self.lateness.append(job.finish - job.deadline)

    def vehicle_stopped(self, index: int, k: int) -> None:
        """Vehicle ``index`` no longer sends; its jobs not started are dropped."""
        super().vehicle_stopped(index, k)
        self.server.withdraw(index)


class CellDownlink(_Shared):
    """The fleet's downlink: each command leaves the cloud, passes the cell (if any), propagates.

    Args:
        cell: the downlink's cell, or None (the commands go straight into their channels).
        members: the vehicles (their downlinks are :class:`CellChannel`).
        dt: the control period T_c [s].
        packet_bytes: each packet's size [byte].
        order_rng: the generator of the per-step permutation that orders simultaneous packets.
        server: the fleet's server stage, whose finished jobs say when commands leave (None:
            each command leaves at its tick plus its channel's compute time).
    """

    def __init__(
        self,
        cell: SharedCell | None,
        members: Sequence[FleetMember],
        dt: float,
        packet_bytes: int,
        order_rng: np.random.Generator,
        server: ServerCloud | None = None,
    ) -> None:
        super().__init__(members, dt)
        self.cell, self.size, self.rng, self.server = cell, int(packet_bytes), order_rng, server
        self.pending: list[tuple[float, int, int, float]] = []  # (entry, vehicle, stamp, offset)
        self.waits: list[float] = []

    def step(self, k: int) -> None:
        """Place the commands that leave by the window's end, then deliver each vehicle's."""
        members = self.members
        if self.server is not None:
            leaving, self.server.done = self.server.done, []
        else:
            leaving = [
                (i, k, members[i].downlink.departure_offset(k, members[i].signals.extra))  # type: ignore[union-attr]
                for i in self.live
            ]
        if self.cell is None:
            for i, stamp, offset in leaving:
                members[i].downlink.place(stamp, offset)  # type: ignore[union-attr]
        else:
            rank = self.rng.permutation(len(members))
            end = (k + 1) * self.dt
            for i, stamp, offset in leaving:
                self.pending.append((self.tick(i, stamp) + offset, i, stamp, offset))
            now = [p for p in self.pending if p[0] < end]
            self.pending = [p for p in self.pending if p[0] >= end]
            ranks = rank.tolist()
            now.sort(key=lambda p: (p[0], ranks[p[1]]))
            left = self.cell.transmit(
                np.array([p[0] for p in now]), np.full(len(now), self.size), end
            )
            for (entry, i, stamp, offset), out in zip(now, left.tolist(), strict=True):
                wait = out - entry
                if wait == wait:
                    self.waits.append(wait)
                members[i].downlink.place(stamp, offset + wait)  # type: ignore[union-attr]
        for i in self.live:
            self.raising = i
            members[i].down_stage.step(k)
        self.raising = None
