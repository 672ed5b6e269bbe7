"""A shared cell: one rate-limited link with a drop-tail queue, carrying many vehicles' packets.

Per direction, the packets of every vehicle of a fleet (and optional background traffic) pass
one bottleneck of ``rate`` bit/s, first come first served. A packet that arrives at the cell at
time t waits for the packets ahead of it, then takes ``8 · size / rate`` seconds to transmit:

    start_i  = max(t_i, finish_{i−1})          (Lindley's recursion)
    finish_i = start_i + 8 · size_i / rate
    delay_i  = propagation_i + (start_i − t_i) + 8 · size_i / rate

so its delay depends on the load, which is the point of a fleet. The queue is drop-tail, as
netem's ``limit``: a packet that arrives while the cell holds ``limit_packets`` packets (the
one in transmission counted), or whose bytes would take the held bytes past ``limit_bytes``,
is dropped. Packets that arrive at the same instant are taken in an order the caller gives (a
per-step permutation drawn from the run's seed, so ties are fair and reproducible).

Background load is Poisson (exponential gaps) or on/off (exponential on and off periods, Poisson
within "on"), in bit/s of fixed-size packets, drawn from its own generator: adding vehicles
does not move the background's draws.

The propagation part is any delay model of :mod:`testbed.network.delays`, drawn by the caller
per packet and added to what the cell returns; the cell itself is the queue.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

from testbed.errors import BadInput

__all__ = [
    "BACKGROUND_KINDS",
    "Background",
    "BackgroundKind",
    "CellConfig",
    "CellStats",
    "SharedCell",
]

BackgroundKind = Literal["poisson", "on-off"]
BACKGROUND_KINDS: tuple[str, ...] = get_args(BackgroundKind)


def _positive(value: object, name: str, allow_inf: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise BadInput(f"{name}: must be a number, got {value!r}")
    value = float(value)
    if not value > 0 or (math.isinf(value) and not allow_inf) or math.isnan(value):
        extra = " (inf for none)" if allow_inf else ""
        raise BadInput(f"{name}: must be > 0{extra}, got {value!r}")
    return value


@dataclass(frozen=True)
class Background:
    """Background traffic on a cell: packets of other users, competing for the rate.

    Attributes:
        rate: mean offered load [bit/s] (while "on", for ``on-off``).
        packet_bytes: size of each background packet [byte].
        kind: ``poisson`` (exponential gaps) or ``on-off`` (exponential on and off periods,
            Poisson within "on").
        mean_on: mean "on" period [s] (``on-off`` only).
        mean_off: mean "off" period [s] (``on-off`` only).
    """

    rate: float
    packet_bytes: int = 1200
    kind: BackgroundKind = "poisson"
    mean_on: float = 1.0
    mean_off: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in BACKGROUND_KINDS:
            raise BadInput(f"kind: got {self.kind!r}; allowed: {', '.join(BACKGROUND_KINDS)}")
        object.__setattr__(self, "rate", _positive(self.rate, "rate"))
        size = self.packet_bytes
        if isinstance(size, bool) or not isinstance(size, int) or size < 1:
            raise BadInput(f"packet_bytes: must be an integer >= 1, got {size!r}")
        for name in ("mean_on", "mean_off"):
            object.__setattr__(self, name, _positive(getattr(self, name), name))

    @property
    def packets_per_second(self) -> float:
        """λ while on [1/s]."""
        return self.rate / (8.0 * self.packet_bytes)


@dataclass(frozen=True)
class CellConfig:
    """One direction of a shared cell.

    Attributes:
        rate: the bottleneck's rate [bit/s]; ``inf`` for no queueing at all.
        limit_packets: drop-tail limit in packets held (the one in transmission counted); None
            for no limit.
        limit_bytes: drop-tail limit in bytes held; None for no limit.
        background: background traffic, or None.
    """

    rate: float
    limit_packets: int | None = None
    limit_bytes: int | None = None
    background: Background | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "rate", _positive(self.rate, "rate", allow_inf=True))
        for name in ("limit_packets", "limit_bytes"):
            value = getattr(self, name)
            if value is not None and (
                isinstance(value, bool) or not isinstance(value, int) or value < 1
            ):
                raise BadInput(f"{name}: must be an integer >= 1 (or absent), got {value!r}")
        if self.background is not None and not isinstance(self.background, Background):
            raise BadInput("background: must be a Background")

    def check_packet(self, size: int, where: str = "packet_bytes") -> None:
        """Refuse a packet size the queue could never hold (a limit below one packet)."""
        if self.limit_bytes is not None and size > self.limit_bytes:
            raise BadInput(
                f"limit_bytes: {self.limit_bytes} is below one packet ({where} = {size}); "
                f"allowed: at least {size}"
            )


@dataclass
class CellStats:
    """What a cell did, counted since its reset.

    Attributes:
        sent: packets offered (fleet and background).
        dropped: packets dropped by the drop-tail limit.
        busy_time: time spent transmitting [s].
        queue_samples: the number of packets held, seen by each arriving packet (PASTA: for
            Poisson arrivals, the time-average queue).
        background_sent: background packets offered.
        background_wait: total waiting time of the background packets that were sent [s].
    """

    sent: int = 0
    dropped: int = 0
    busy_time: float = 0.0
    queue_samples: list[int] | None = None
    background_sent: int = 0
    background_wait: float = 0.0


class SharedCell:
    """The queue of one direction of a cell, advanced window by window.

    Each call of :meth:`transmit` hands the cell the packets that reach it in a window of time
    (a control period): the cell merges them with the background packets of that window, serves
    them all in arrival order and returns when each of the caller's packets leaves the cell (NaN
    for a dropped one). Windows must come in increasing time.

    Args:
        config: the cell's rate, limits and background.
        rng: the background traffic's own generator (its draws depend on nothing else).
        keep_queue_samples: record the queue length each arriving packet sees (for p50/p99).
    """

    def __init__(
        self,
        config: CellConfig,
        rng: np.random.Generator | None = None,
        keep_queue_samples: bool = False,
    ) -> None:
        self.config = config
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self._keep = keep_queue_samples
        self.reset(self._rng)

    def reset(self, rng: np.random.Generator) -> None:
        """Empty the queue and restart the background from ``rng``."""
        self._rng = rng
        self._finish = -math.inf  # when the last packet accepted leaves [s]
        self._held: deque[tuple[float, int]] = deque()  # (finish time, size) of held packets
        self._held_bytes = 0
        self.stats = CellStats(queue_samples=[] if self._keep else None)
        bg = self.config.background
        self._bg_next = math.inf
        self._bg_on = True
        self._bg_switch = math.inf
        # Gaps and on/off periods from streams of their own, the gaps drawn in blocks.
        self._gap_rng, self._switch_rng = rng.spawn(2)
        self._gaps = np.zeros(0)
        self._gap_i = 0
        if bg is not None:
            self._bg_next = self._gap()
            if bg.kind == "on-off":
                self._bg_switch = float(self._switch_rng.exponential(bg.mean_on))

    def _gap(self) -> float:
        """The next exponential gap between background packets [s]."""
        if self._gap_i == len(self._gaps):
            bg = self.config.background
            assert bg is not None
            self._gaps = self._gap_rng.exponential(1.0 / bg.packets_per_second, 4096).tolist()
            self._gap_i = 0
        self._gap_i += 1
        return self._gaps[self._gap_i - 1]

    def _background_until(self, end: float) -> list[float]:
        """The background packets' arrival times before ``end`` [s]."""
        bg = self.config.background
        out: list[float] = []
        if bg is None:
            return out
        while True:
            if bg.kind == "on-off" and self._bg_switch <= min(self._bg_next, end):
                # The source switches before its next packet: memoryless, so draw afresh.
                t = self._bg_switch
                self._bg_on = not self._bg_on
                mean = bg.mean_on if self._bg_on else bg.mean_off
                self._bg_switch = t + float(self._switch_rng.exponential(mean))
                self._bg_next = t + self._gap() if self._bg_on else math.inf
                continue
            if self._bg_next >= end:
                return out
            out.append(self._bg_next)
            self._bg_next += self._gap()

    def transmit(self, arrivals: np.ndarray, sizes: np.ndarray, end: float) -> np.ndarray:
        """Serve one window's packets.

        Args:
            arrivals: (m,) when each packet reaches the cell [s], in the order ties are to be
                served (sorted by time, ties in the caller's order); all before ``end``.
            sizes: (m,) their sizes [byte].
            end: the window's end [s]; the background is drawn up to it.

        Returns:
            (m,) when each packet has left the cell [s] (waiting and transmission included,
            propagation not), NaN for a packet dropped by the limit.
        """
        cfg = self.config
        bg = cfg.background
        out = [math.nan] * len(arrivals)
        background = self._background_until(end)
        bg_size = bg.packet_bytes if bg is not None else 0
        # Merge the window's background packets in: by time; a background packet at exactly
        # a fleet packet's time goes after it (measure zero for Poisson arrivals).
        times = np.asarray(arrivals, dtype=float).tolist()
        events: list[tuple[float, int, int]] = [
            (t, int(s), i)
            for i, (t, s) in enumerate(zip(times, np.asarray(sizes).tolist(), strict=True))
        ]
        if background:
            events.extend((t, bg_size, -1) for t in background)
            events.sort(key=lambda e: e[0])  # stable: ties keep the caller's order
        rate = cfg.rate
        limit_p, limit_b = cfg.limit_packets, cfg.limit_bytes
        held, stats, samples = self._held, self.stats, self.stats.queue_samples
        finish, held_bytes = self._finish, self._held_bytes
        for t, size, index in events:
            while held and held[0][0] <= t:  # packets that have left by t
                held_bytes -= held.popleft()[1]
            stats.sent += 1
            if samples is not None:
                samples.append(len(held))
            if index < 0:
                stats.background_sent += 1
            if (limit_p is not None and len(held) >= limit_p) or (
                limit_b is not None and held_bytes + size > limit_b
            ):
                stats.dropped += 1
                continue
            start = t if t > finish else finish
            service = 8.0 * size / rate
            finish = start + service
            stats.busy_time += service
            held.append((finish, size))
            held_bytes += size
            if index >= 0:
                out[index] = finish
            else:
                stats.background_wait += start - t
        self._finish, self._held_bytes = finish, held_bytes
        return np.array(out, dtype=float)
