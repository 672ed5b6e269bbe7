"""Delay traces: measured per-packet delays read from CSV, and their replay in a channel.

A trace is a CSV file with a header and either the columns ``send_time`` and ``delay``, or
``send_time`` and ``receive_time``, all in seconds (other columns are ignored). An empty cell or
NaN in ``delay`` / ``receive_time`` marks a lost packet; send times must be finite and
non-decreasing; delays must be >= 0. Lines starting with ``#`` are comments (the shipped
synthetic trace says so in its first line).

Replay (:class:`TraceReplay`): the packet a channel sends at time t (from the start of the run)
gets the delay of the trace's last packet sent at or before ``first + offset + t`` (the trace
held between its packets; a trace sampled at the control period gives every packet its own row),
and is lost when that row is. ``loop = true`` wraps around: the trace repeats with period
``span + gap`` (its duration plus its median packet spacing). ``loop = false`` requires the trace
to cover the whole run: a run that would go past its end is refused before it starts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from testbed.errors import BadInput

__all__ = ["Trace", "TraceReplay", "load_trace"]


@dataclass(frozen=True, eq=False)
class Trace:
    """A delay trace.

    Attributes:
        send_time: send instants [s] (n,), non-decreasing.
        delay: delays [s] (n,), NaN for a lost packet.
        source: the file it was read from ("" in code).
    """

    send_time: np.ndarray
    delay: np.ndarray
    source: str = ""

    def __post_init__(self) -> None:
        where = self.source or "trace"
        t = np.asarray(self.send_time, dtype=float)
        d = np.asarray(self.delay, dtype=float)
        if t.size == 0:
            raise BadInput(f"{where}: the trace has no rows")
        if t.shape != d.shape:
            raise BadInput(f"{where}: send_time and delay differ in length")
        bad = np.flatnonzero(~np.isfinite(t))
        if bad.size:
            raise BadInput(f"{where}: row {bad[0] + 1}, column send_time: must be a finite number")
        dec = np.flatnonzero(np.diff(t) < 0)
        if dec.size:
            raise BadInput(
                f"{where}: row {dec[0] + 2}, column send_time: decreases "
                f"({t[dec[0] + 1]:g} after {t[dec[0]]:g}); send times must be non-decreasing"
            )
        neg = np.flatnonzero(d < 0)
        if neg.size:
            raise BadInput(
                f"{where}: row {neg[0] + 1}, column delay: must be >= 0, got {d[neg[0]]:g}"
            )
        inf = np.flatnonzero(np.isinf(d))
        if inf.size:
            raise BadInput(f"{where}: row {inf[0] + 1}, column delay: must be finite or empty")
        object.__setattr__(self, "send_time", t)
        object.__setattr__(self, "delay", d)

    def __len__(self) -> int:
        return int(self.send_time.size)

    @property
    def lost(self) -> np.ndarray:
        """Lost flags (n,) bool."""
        return np.isnan(self.delay)

    @property
    def received(self) -> np.ndarray:
        """The delays of the packets that arrived [s] (m,)."""
        return self.delay[~np.isnan(self.delay)]

    @property
    def gap(self) -> float:
        """Median spacing of the send times [s] (0 for a single packet)."""
        return float(np.median(np.diff(self.send_time))) if len(self) > 1 else 0.0

    @property
    def span(self) -> float:
        """Last minus first send time [s]."""
        return float(self.send_time[-1] - self.send_time[0])


def _column(frame: Any, name: str, where: str) -> np.ndarray:
    import pandas as pd

    col = frame[name]
    values = pd.to_numeric(col, errors="coerce").to_numpy(dtype=float)
    text = col.notna().to_numpy() & np.isnan(values)
    if np.any(text):
        row = int(np.flatnonzero(text)[0])
        raise BadInput(
            f"{where}: row {row + 1}, column {name}: not a number ({col.iloc[row]!r}); "
            "empty or NaN marks a lost packet"
        )
    return values


def load_trace(path: str | Path) -> Trace:
    """Read a trace CSV (see the module docstring).

    Raises:
        BadInput: a missing file or column, an empty trace, a text cell, a NaN, infinite or
            decreasing send time, a negative delay — naming the file, row and column.
    """
    import pandas as pd

    p = Path(path)
    where = str(p)
    if not p.is_file():
        raise BadInput(f"{where}: trace file not found")
    try:
        frame = pd.read_csv(p, engine="c", comment="#")
    except pd.errors.EmptyDataError:
        raise BadInput(
            f"{where}: the trace is empty (need a header and at least one row)"
        ) from None
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise BadInput(f"{where}: not a readable CSV ({exc})") from None
    except OSError as exc:
        raise BadInput(f"{where}: cannot read: {exc.strerror or exc}") from None
    frame.columns = [str(c).strip() for c in frame.columns]
    if "send_time" not in frame.columns or not (
        "delay" in frame.columns or "receive_time" in frame.columns
    ):
        missing = "send_time" if "send_time" not in frame.columns else "delay"
        raise BadInput(
            f"{where}: missing column {missing!r}; a trace needs the columns send_time and "
            f"delay, or send_time and receive_time [s]; found {', '.join(frame.columns)}"
        )
    if len(frame) == 0:
        raise BadInput(f"{where}: the trace has no rows")
    send = _column(frame, "send_time", where)
    if "delay" in frame.columns:
        delay = _column(frame, "delay", where)
    else:
        delay = _column(frame, "receive_time", where) - send
        neg = np.flatnonzero(delay < 0)
        if neg.size:
            raise BadInput(
                f"{where}: row {neg[0] + 1}, column receive_time: before send_time "
                f"(a negative delay of {delay[neg[0]]:g} s)"
            )
    return Trace(send, delay, where)


@dataclass(frozen=True, eq=False)
class TraceReplay:
    """A trace replayed in a channel (see the module docstring).

    Attributes:
        trace: the trace.
        offset: where in the trace the run starts, after its first packet [s].
        loop: whether to wrap around at the end.
        file: the trace's file as written in the scenario (for :meth:`to_dict`).
    """

    trace: Trace
    offset: float = 0.0
    loop: bool = True
    file: str = ""
    _period: float = field(init=False, repr=False)

    def __post_init__(self) -> None:
        off = self.offset
        if isinstance(off, bool) or not isinstance(off, int | float) or not math.isfinite(off):
            raise BadInput(f"offset: must be a finite number of seconds, got {off!r}")
        if off < 0:
            raise BadInput(f"offset: must be >= 0 s, got {off!r}")
        if not isinstance(self.loop, bool):
            raise BadInput(f"loop: must be true or false, got {self.loop!r}")
        period = self.trace.span + self.trace.gap
        if self.loop and period <= 0:
            raise BadInput(f"{self.trace.source}: a trace of one instant cannot be looped")
        object.__setattr__(self, "offset", float(off))
        object.__setattr__(self, "_period", period)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, TraceReplay) and self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash((self.file, self.offset, self.loop))

    def check_covers(self, duration: float, where: str) -> None:
        """Refuse a run of ``duration`` [s] that would pass the end of an unlooped trace."""
        if self.loop:
            return
        end = self.trace.span + self.trace.gap
        if self.offset + duration > end + 1e-9:
            raise BadInput(
                f"{where}: the trace {self.trace.source} covers {end:g} s, the run needs "
                f"offset + duration = {self.offset + duration:g} s; allowed: a longer trace, a "
                "smaller offset, or loop = true"
            )

    def delays_at(self, times: np.ndarray) -> np.ndarray:
        """Delays [s] of packets sent at ``times`` [s] from the run's start (NaN = lost)."""
        tr = self.trace
        tau = self.offset + np.asarray(times, dtype=float)
        if self.loop:
            tau = np.mod(tau, self._period)
        # A small tolerance: a trace sampled at k·T must give row k for the packet sent at k·T.
        idx = np.searchsorted(tr.send_time - tr.send_time[0], tau + 1e-9, side="right") - 1
        return tr.delay[np.clip(idx, 0, len(tr) - 1)]

    @property
    def bounds(self) -> tuple[float, float]:
        """Smallest and largest delay of the trace's received packets [s]."""
        r = self.trace.received
        return (float(r.min()), float(r.max())) if r.size else (0.0, 0.0)

    def to_dict(self) -> dict[str, Any]:
        """The TOML table."""
        return {"kind": "trace", "file": self.file or self.trace.source, "offset": self.offset,
                "loop": self.loop}  # fmt: skip
