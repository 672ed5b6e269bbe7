"""The network emulator: delay models and the two channels between vehicle and cloud.

Time is counted in control steps k (period T_c). Every packet is stamped with the step it was
sent at; the channel draws its delay d (in steps) when it is sent, and delivers it at step
k + d, before the receiver runs in that step (a delay of 0 means "within the same cycle").
Each packet may be lost with a fixed probability.

The receiver at either end keeps the *freshest* packet it holds (the largest stamp): a packet
that arrives after a newer one is stale and dropped. The effective delay at step k is therefore
``k - stamp(held)``, which for a bounded delay model without loss stays within the model's
bounds. The uplink carries sensor packets (the output delay d^O), the downlink carries commands
(the input delay d^I); the actuator holds the last command (zero-order hold).

Every packet is logged: send step, drawn delay, arrival step, lost, used (it became the freshest
held packet on arrival).

A second receiver rule, ``delay-line``, is the paper's own delay model (eqs. ``abs_sys_1`` and
``abs_sys_2``, and Simulink's variable transport delay it was simulated with): at each step k
the receiver reads the sample stamped k − d_k, with d_k drawn afresh per step. Successive reads
can then go back in time (the read at k+1 can be older than the one at k), which a packet
receiver that keeps the freshest packet never does; the effective delay is exactly the drawn
one. With loss, a read whose packet was lost repeats the previous read.

Time in seconds. A channel whose delay is a model in seconds (:mod:`testbed.network.delays`), a
trace (:mod:`testbed.network.trace`), or that has Gilbert–Elliott loss, duplication, a compute
time or ``apply = "arrival"``, runs on the time axis: the packet sent at t = k·T_c (plus the
controller's compute time, on the downlink) with delay d arrives at t + d, and the receiver
takes it at its first instant at or after the arrival: the next control tick
(``apply = "tick"``, the uplink and the paper's downlink), or the next physics step of the
plant (``apply = "arrival"``, a real actuator; :meth:`Channel.deliver_period`). An integer-step
model on this path gives exactly the integer-step numbers. Jitter reorders packets; the
freshest-packet rule drops the stale ones, and the packet log counts them (``stale``). A
duplicated packet (probability ``duplicate``, as netem's ``duplicate``) is a second copy with
its own delay and loss draw; whichever copy arrives first counts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np
import pandas as pd

from testbed.errors import BadInput
from testbed.network.delays import Delay
from testbed.network.loss import Bernoulli, Loss

__all__ = [
    "APPLY_MODES",
    "DELAY_MAX",
    "RULES",
    "ApplyMode",
    "Channel",
    "ChannelConfig",
    "ReceiverRule",
    "delay_bounds_steps",
]

ReceiverRule = Literal["freshest", "delay-line"]
ApplyMode = Literal["tick", "arrival"]
RULES: tuple[str, ...] = get_args(ReceiverRule)
APPLY_MODES: tuple[str, ...] = get_args(ApplyMode)
DELAY_MAX = 200  # [steps] largest delay of a channel, and of the bounds a controller is told
# An arrival given in seconds this close to a grid instant (in grid steps) counts as at it: a
# delay of 0.1 s sent at k·T_c must land on step k + 2 at T_c = 0.05 s. Delays in integer
# steps need no tolerance: they are delivered on integer steps.
_GRID_TOL = 1e-6
_NUMBER = (float, int)  # a payload written through the 1-D view


@dataclass(frozen=True)
class ChannelConfig:
    """One direction of the network.

    Attributes:
        delay: the delay model (:class:`testbed.network.delays.Delay`: in seconds, in steps,
            a trace, a plug-in). Per packet for ``freshest``, per read for ``delay-line``.
        loss: probability that a packet is lost, in [0, 1), or a loss model
            (:class:`testbed.network.loss.Loss`: Gilbert–Elliott, a plug-in).
        rule: ``freshest`` (a packet network: the receiver keeps the newest packet it holds)
            or ``delay-line`` (the paper's model: each step reads the sample d_k steps old).
        duplicate: probability that a packet is sent twice, in [0, 1] (``freshest`` only).
        apply: when the receiver takes a packet: ``tick`` (its next control tick) or
            ``arrival`` (the plant's next physics step; the downlink only).
        compute: the controller's compute time added to the downlink's delay: a model in
            seconds, ``"measured"`` (the controller's measured wall time of the step, which
            makes runs machine-dependent), or None.
    """

    delay: Delay
    loss: float | Loss = 0.0
    rule: ReceiverRule = "freshest"
    duplicate: float = 0.0
    apply: ApplyMode = "tick"
    compute: Delay | str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.delay, Delay):
            raise BadInput(
                f"must be a delay model (testbed.network.delays.Delay), got {self.delay!r}",
                key=("delay",),
            )
        if self.rule not in RULES:
            raise BadInput(f"got {self.rule!r}; allowed: {', '.join(RULES)}", key=("rule",))
        if isinstance(self.loss, Bernoulli):
            object.__setattr__(self, "loss", self.loss.rate)
        elif not isinstance(self.loss, Loss):
            if isinstance(self.loss, bool) or not isinstance(self.loss, int | float):
                raise BadInput(f"must be a probability in [0, 1), got {self.loss!r}", key=("loss",))
            if not (np.isfinite(self.loss) and 0.0 <= self.loss < 1.0):
                raise BadInput(f"must be a probability in [0, 1), got {self.loss!r}", key=("loss",))
        dup = self.duplicate
        if isinstance(dup, bool) or not isinstance(dup, int | float) or not 0 <= dup <= 1:
            raise BadInput(f"must be a probability in [0, 1], got {dup!r}", key=("duplicate",))
        if self.apply not in APPLY_MODES:
            raise BadInput(f"got {self.apply!r}; allowed: {', '.join(APPLY_MODES)}", key=("apply",))
        if isinstance(self.compute, str) and self.compute != "measured":
            raise BadInput(
                f"got {self.compute!r}; allowed: a delay model or 'measured'", key=("compute",)
            )
        if self.compute is not None and not isinstance(self.compute, str | Delay):
            raise BadInput(f"must be a delay model, got {self.compute!r}", key=("compute",))
        if self.rule == "delay-line" and (dup > 0 or self.apply != "tick"):
            raise BadInput(
                "'delay-line' reads one sample per tick; duplicate and apply = 'arrival' "
                "need rule = 'freshest'",
                key=("rule",),
            )

    @property
    def timed(self) -> bool:
        """Whether the channel runs on the time axis (anything beyond integer steps)."""
        return not (
            self.delay.exact
            and not isinstance(self.loss, Loss)
            and self.duplicate == 0
            and self.apply == "tick"
            and self.compute is None
        )

    @property
    def exact(self) -> bool:
        """Whether packets arrive on integer steps: the delay (and compute time) in steps."""
        c = self.compute
        return self.delay.exact and (c is None or (isinstance(c, Delay) and c.exact))

    def loss_model(self) -> Loss:
        """The loss as a model object."""
        return self.loss if isinstance(self.loss, Loss) else Bernoulli(self.loss)


def delay_bounds_steps(config: ChannelConfig, dt: float) -> tuple[int, float]:
    """(h1, h2) of the effective delay in control steps; h2 may be ``inf``.

    A packet taken at the first tick at or after its arrival has ceil(d / T_c) steps of delay;
    with ``apply = "arrival"`` the lower bound is floor(d / T_c) (it may act within a period).
    """
    model, compute = config.delay, config.compute
    if config.exact:
        lo_k, hi_k = model.step_bounds()
        if isinstance(compute, Delay):
            c_lo, c_hi = compute.step_bounds()
            lo_k, hi_k = lo_k + c_lo, hi_k + c_hi
        return int(lo_k), hi_k
    lo, hi = model.bounds_s(dt)
    if isinstance(compute, str):
        hi = math.inf
    elif compute is not None:
        c_lo, c_hi = compute.bounds_s(dt)
        lo, hi = lo + c_lo, hi + c_hi
    low = (
        math.floor(lo / dt + _GRID_TOL)
        if config.apply == "arrival"
        else math.ceil(lo / dt - _GRID_TOL)
    )
    return int(max(low, 0)), (math.ceil(hi / dt - _GRID_TOL) if math.isfinite(hi) else math.inf)


def _held_stamps(grid: np.ndarray, grid_len: int) -> np.ndarray:
    """The stamp held at each grid instant (grid_len,) int64, -1 before the first arrival.

    ``grid`` (copies, n) holds the grid instant each copy of stamps 0 … n-1 is taken at
    (``grid_len`` if never). The stamp held at j is the largest s taken at or before j, which
    is the number of stamps s with m_s <= j, less one, where m_s is the earliest instant any
    stamp >= s is taken (m is non-decreasing): a run-length expansion of m, one pass over the
    grid.
    """
    m = np.minimum.accumulate(grid.min(axis=0)[::-1])[::-1]
    m = m[m < grid_len]
    if m.size == 0:
        return np.full(grid_len, -1, dtype=np.int64)
    ends = np.flatnonzero(np.diff(m))  # the last stamp of each run of equal m
    starts = np.concatenate([m[:1], m[ends + 1]])
    held = np.concatenate([[-1], ends, [m.size - 1]]).astype(np.int64)
    return np.repeat(held, np.diff(np.concatenate([[0], starts, [grid_len]])))


class Channel:
    """A packet channel: delay, loss, duplication and the receiver's rule.

    All randomness is drawn up front for ``n_steps`` packets from ``rng``, so a channel is
    deterministic given its seed and independent of what is sent through it (a ``measured``
    compute time is the one thing known only when the packet is sent).

    Args:
        config: delay model, loss, rule, duplication, apply mode, compute time.
        n_steps: number of steps (one packet sent per step).
        rng: the channel's own generator.
        payload_size: length of each packet's payload vector.
        dt: control period T_c [s]; needed for a channel on the time axis
            (:attr:`ChannelConfig.timed`).
        substeps: physics steps per control period, the receiver's grid with
            ``apply = "arrival"`` (1 otherwise).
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
        if n_steps <= 0:
            raise ValueError(f"n_steps: must be > 0, got {n_steps}")
        self.config = config
        self.n_steps = n_steps
        self.payload = np.zeros((n_steps, payload_size))
        # A payload of one number is written through a 1-D view: a scalar store into a row of
        # a 2-D array costs several times more, and send() runs once per packet.
        self._slot = self.payload[:, 0] if payload_size == 1 else None
        self.rule = config.rule
        self.timed = config.timed
        self.held = -1  # stamp of the packet held, -1 before the first arrival
        self._sent = 0
        self._delivered = 0  # steps delivered so far
        self.used = np.zeros(n_steps, dtype=bool)
        # When everything is known up front: the stamp held at each grid instant, and the same
        # per tick as Python ints (sub = 1) or as rows of the grid and their last stamp (sub > 1),
        # so that deliver() and deliver_period() only look up.
        self._sub = 1
        self._held_grid: np.ndarray | None = None
        self._held_at: list[int] | None = None
        self._held_rows: np.ndarray | None = None
        self._held_last: list[int] = []
        self._send_timed = False  # send() buckets the packet (a measured compute time)
        if self.timed:
            if dt is None or not dt > 0:
                raise ValueError("dt: a channel on the time axis needs the control period")
            self._init_timed(rng, float(dt), substeps if config.apply == "arrival" else 1)
            return
        self.delay = config.delay.steps(rng, n_steps)
        self.lost = (
            rng.random(n_steps) < config.loss if config.loss > 0 else np.zeros(n_steps, bool)
        )
        self.arrival = np.arange(n_steps, dtype=np.int64) + self.delay
        self._init_rule()

    def _init_rule(self) -> None:
        n_steps = self.n_steps
        if self.rule == "freshest":
            # Packets bucketed by arrival step: at step k only the newest arrival can matter,
            # and the stamp held is the newest arrived so far.
            newest = np.full(n_steps, -1, dtype=np.int64)
            stamps = np.flatnonzero(~self.lost)
            inside = stamps[self.arrival[stamps] < n_steps]
            np.maximum.at(newest, self.arrival[inside], inside)
            self._held_grid = np.maximum.accumulate(newest)
            self._held_at = self._held_grid.tolist()
        else:
            # The delay belongs to the read at step k: it reads the sample stamped k - d_k.
            read = np.arange(n_steps, dtype=np.int64) - self.delay
            ok = read >= 0
            ok[ok] &= ~self.lost[read[ok]]
            self._read = np.where(ok, read, -1)
            self._read_at = self._read.tolist()
            self.arrival = np.full(n_steps, -1, dtype=np.int64)

    # -- the time axis -----------------------------------------------------------------------

    def _draw(self, rng: np.random.Generator, n: int, steps: np.ndarray) -> np.ndarray:
        """``n`` delays [s]; for a channel on integer steps, their steps go into ``steps``."""
        model = self.config.delay
        if self._exact:
            steps[:] = model.steps(rng, n)
            return steps * self._dt
        return np.asarray(model.delays(rng, n, self._dt), dtype=float)

    def _init_timed(self, rng: np.random.Generator, dt: float, substeps: int) -> None:
        cfg, n = self.config, self.n_steps
        self._dt, self._sub = dt, int(substeps)
        self._h = dt / self._sub
        loss = cfg.loss_model()
        copies = 2 if cfg.duplicate > 0 else 1
        # A channel on integer steps (delay and compute time in steps) keeps its draws as steps
        # and delivers on them: no floating-point grid.
        self._exact = cfg.exact
        steps = np.zeros((copies, n), dtype=np.int64)
        delay = np.full((copies, n), np.nan)
        lost = np.ones((copies, n), dtype=bool)
        delay[0] = self._draw(rng, n, steps[0])
        lost[0] = loss.draw(rng, n) | np.isnan(delay[0])
        self._dup = np.zeros(n, dtype=bool)
        if copies == 2:
            dup = self._dup = rng.random(n) < cfg.duplicate
            delay[1] = self._draw(rng, n, steps[1])
            lost[1] = loss.draw(rng, n) | np.isnan(delay[1]) | ~dup
        compute = np.zeros(n)
        # The tick each copy arrives at, on integer steps (unused otherwise).
        self._arrive_tick = np.arange(n, dtype=np.int64) + steps
        if isinstance(cfg.compute, Delay):
            if self._exact:
                c_steps = cfg.compute.steps(rng, n)
                self._arrive_tick += c_steps
                compute = c_steps * dt
            else:
                compute = np.asarray(cfg.compute.delays(rng, n, dt), dtype=float)
        self.compute = compute
        self.copy_delay, self.copy_lost = delay, lost
        self.send_time = np.arange(n) * dt + compute
        self.arrival_time = np.where(lost, np.nan, self.send_time + delay)
        self._grid_len = grid_len = n * self._sub
        self._grid = np.full((copies, n), grid_len, dtype=np.int64)
        self._used_at = np.full(n, -1, dtype=np.int64)
        # For the log: the delay of the packet's first copy (what was drawn for it).
        self.delay = delay[0]
        self.lost = lost.all(axis=0)
        self._measured = cfg.compute == "measured"
        if self._measured and self.rule == "freshest":
            # Bucketed as sent: the newest stamp arriving at each grid instant and per period.
            self._delay_at, self._lost_at = delay.tolist(), lost.tolist()
            self._newest = np.full(grid_len, -1, dtype=np.int64)
            self._tick_max = np.full(n, -1, dtype=np.int64)
            self._hold_row = np.full(self._sub, -1, dtype=np.int64)
            self._row = np.full(self._sub, -1, dtype=np.int64)
        if self.rule == "delay-line":
            if not self._exact:
                d = np.nan_to_num(delay[0], nan=0.0)
                steps[0] = np.ceil(d / dt - _GRID_TOL).astype(np.int64)
            steps = steps[0]
            self._steps = steps
            self.delay, self.lost = steps, lost[0]
            self.arrival = np.arange(n, dtype=np.int64) + steps
            self._init_rule()
            self.delay = delay[0]
            return
        self._send_timed = self._measured
        if not self._measured:
            # Everything is known up front: the stamp held at every grid instant, at once.
            self._held_grid = _held_stamps(self._place(np.arange(n)), grid_len)
            if self._sub == 1:
                self._held_at = self._held_grid.tolist()
            else:
                self._held_rows = self._held_grid.reshape(n, self._sub)
                self._held_last = self._held_rows[:, -1].tolist()

    def _place(self, stamps: np.ndarray) -> np.ndarray:
        """The grid instant each copy of the packets ``stamps`` is taken at (copies, m).

        Lost copies, and those arriving after the run, are at the grid's length.
        """
        a = self.arrival_time[:, stamps]
        ok = np.isfinite(a)
        g = np.full(a.shape, self._grid_len, dtype=np.int64)
        if self._exact:
            g[ok] = self._arrive_tick[:, stamps][ok] * self._sub
        else:
            g[ok] = np.ceil(a[ok] / self._h - _GRID_TOL).astype(np.int64)
        self._grid[:, stamps] = g
        return g

    def _take(self, k: int, send_time: float) -> None:
        """Put packet ``k``, sent at ``send_time`` [s], into the receiver's grid (one by one).

        The arithmetic is :meth:`_place`'s, on Python floats: the same instants.
        """
        end = self._grid_len
        for c in range(self.copy_delay.shape[0]):
            g = end
            if self._lost_at[c][k]:
                self.arrival_time[c, k] = math.nan
            else:
                a = send_time + self._delay_at[c][k]
                self.arrival_time[c, k] = a
                if math.isfinite(a):
                    g = math.ceil(a / self._h - _GRID_TOL)
            self._grid[c, k] = g
            if g < end:
                if k > self._newest[g]:
                    self._newest[g] = k
                # The newest stamp arriving in each control period (the fast path of
                # deliver_period).
                if k > self._tick_max[g // self._sub]:
                    self._tick_max[g // self._sub] = k

    # -- sending and receiving -----------------------------------------------------------------

    def send(self, k: int, payload: np.ndarray | float, extra_delay: float = 0.0) -> None:
        """Send the packet stamped ``k`` (packets must be sent in step order).

        Args:
            k: the stamp (the step it is sent at).
            payload: its content.
            extra_delay: the measured compute time [s] before it leaves (``compute =
                "measured"`` only; ignored otherwise).
        """
        if k != self._sent:
            raise ValueError(f"send: packets must be sent in order, expected step {self._sent}")
        slot = self._slot
        if slot is not None and isinstance(payload, _NUMBER):
            slot[k] = payload
        else:
            self.payload[k] = payload
        self._sent = k + 1
        if self._send_timed:
            self.compute[k] = extra_delay
            self.send_time[k] = send_time = float(k * self._dt + extra_delay)
            self._take(k, send_time)

    def deliver(self, k: int) -> int:
        """Deliver everything arriving by step ``k``'s tick; return the stamp held (-1 if none).

        Called once per step, after ``send(k, ...)``, so that a 0-step delay arrives at once.
        """
        held_at = self._held_at
        if held_at is not None:  # known up front
            self.held = held = held_at[k]
            self._delivered = k + 1
            return held
        if self.rule == "delay-line":
            read = self._read_at[k]
            if read >= 0:
                self.held = read
                if not self.used[read]:
                    self.used[read] = True
                    self.arrival[read] = k
            return self.held
        if self._sub != 1:
            return int(self.deliver_period(k)[0])
        newest = int(self._newest[k])
        if newest > self.held:
            self.held = newest
            self.used[newest] = True
            self._used_at[newest] = k
        return self.held

    def deliver_period(self, k: int) -> np.ndarray:
        """The stamps held at each of period ``k``'s physics steps (substeps,) int64.

        The receiver takes a packet at the first grid instant at or after its arrival (the
        grid is the physics steps with ``apply = "arrival"``, the ticks otherwise). The array
        returned may be reused by the next call: copy it to keep it.
        """
        rows = self._held_rows
        if rows is not None:  # known up front
            self.held = self._held_last[k]
            self._delivered = k + 1
            return rows[k]
        if not self.timed or self._sub == 1 or self.rule == "delay-line":
            return np.full(1, self.deliver(k), dtype=np.int64)
        if self._tick_max[k] <= self.held:  # nothing newer arrives in this period
            if self._hold_row[0] != self.held:
                self._hold_row.fill(self.held)
            return self._hold_row
        # A few physics steps: a running maximum over Python ints beats numpy's per-call cost.
        first = k * self._sub
        held, row = self.held, []
        for j, stamp in enumerate(self._newest[first : first + self._sub].tolist()):
            if stamp > held:
                held = stamp
                self.used[stamp] = True
                self._used_at[stamp] = first + j
            row.append(held)
        self.held = held
        self._row[:] = row
        return self._row

    def _mark_used(self) -> None:
        """``used`` (and the instant each stamp was taken), from the held stamps so far."""
        grid = self._held_grid[: self._delivered * self._sub]  # type: ignore[index]
        change = np.flatnonzero(np.diff(grid, prepend=-1) != 0)
        change = change[grid[change] >= 0]
        self.used[:] = False
        self.used[grid[change]] = True
        if self.timed:
            self._used_at[:] = -1
            self._used_at[grid[change]] = change

    def effective_delay(self, k: int) -> int:
        """``k - stamp(held)``, or -1 while nothing has arrived."""
        return k - self.held if self.held >= 0 else -1

    def log(self) -> pd.DataFrame:
        """The packet log: one row per packet sent (and per duplicate copy, if any).

        Integer-step channels: ``send_step``, ``delay`` [steps], ``arrival_step`` (-1 if lost),
        ``lost``, ``used`` (it became the freshest held packet on arrival). For ``delay-line``
        channels ``delay`` is the delay drawn for the read at that step and ``arrival_step`` the
        first step the packet was read (-1 if never).

        Channels on the time axis add ``duplicate`` (True for the second copy), ``send_time``,
        ``delay``, ``arrival_time`` [s] (NaN if lost), ``applied_time`` [s] (the receiver's
        grid instant at which it became the held packet, NaN if never) and ``stale`` (it
        arrived within the run after a newer packet: the freshest-packet rule dropped it).
        """
        n = self._sent
        if self._held_grid is not None:
            self._mark_used()
        if not self.timed or self.rule == "delay-line":
            return pd.DataFrame(
                {
                    "send_step": np.arange(n),
                    "delay": self.delay[:n],
                    "arrival_step": np.where(self.lost[:n], -1, self.arrival[:n]),
                    "lost": self.lost[:n],
                    "used": self.used[:n],
                }
            )
        copies = self.copy_delay.shape[0]
        frames = []
        end = self.n_steps * self._sub
        for c in range(copies):
            g = self._grid[c, :n]
            used_at = self._used_at[:n]
            taken = (used_at >= 0) & (g == used_at)
            arrived = g < min(end, self._sent * self._sub)
            frame = pd.DataFrame(
                {
                    "send_step": np.arange(n),
                    "duplicate": c == 1,
                    "send_time": self.send_time[:n],
                    "delay": self.copy_delay[c, :n],
                    "arrival_time": self.arrival_time[c, :n],
                    "arrival_step": np.where(g < end, g // self._sub, -1),
                    "applied_time": np.where(taken, used_at * self._h, np.nan),
                    "lost": self.copy_lost[c, :n],
                    "used": taken,
                    "stale": arrived & ~taken & ~self.copy_lost[c, :n],
                }
            )
            if c == 1:
                frame = frame[self._dup[:n]]
            frames.append(frame)
        return pd.concat(frames, ignore_index=True) if copies > 1 else frames[0]
