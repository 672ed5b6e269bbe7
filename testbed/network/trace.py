"""Delay traces: measured per-packet delays read from CSV, and their replay in a channel.

A trace is a CSV file with a header and either the columns ``send_time`` and ``delay``, or
``send_time`` and ``receive_time``, all in seconds (other columns are ignored). An empty cell or
NaN in ``delay`` / ``receive_time`` marks a lost packet; send times must be finite and
non-decreasing; delays must be >= 0 and at most :data:`MAX_DELAY` (an hour: no control loop
is designed around more, and a larger value is a unit mistake). Lines starting with ``#`` are
comments (the shipped synthetic trace says so in its first line); text after a ``#`` is one.

Every row has as many fields as the header. The one exception is the spreadsheet export: a
trailing comma on every row (an empty last field beyond the header's) is read as written, the
empty column ignored. Any other ragged row is refused naming the file, the row and its line
(pandas would otherwise take the first column as the index and shift the columns).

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
from testbed.network.delays import DELAYS, Delay

__all__ = ["MAX_DELAY", "Trace", "TraceReplay", "load_trace", "read_csv_as_written"]

MAX_DELAY = 3600.0  # [s] the largest delay a trace may hold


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
        big = np.flatnonzero(d > MAX_DELAY)
        if big.size:
            raise BadInput(
                f"{where}: row {big[0] + 1}, column delay: {d[big[0]]:g} s is above the largest "
                f"delay a trace may hold, {MAX_DELAY:g} s; allowed: delays in [0, {MAX_DELAY:g}] s "
                "(in seconds, not milliseconds), empty for a lost packet"
            )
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


def _fields(raw: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """Per line the CSV reader keeps: (line number, field count, last field empty), and the header.

    The lines are those pandas reads with ``comment="#"``: text from a ``#`` on is dropped and
    lines left blank are skipped. The first kept line is the header (its text is returned); the
    arrays are of the data lines after it (line numbers from 1, counted in the file). Without a
    quote character the counting is vectorised; with one, each line is split by :mod:`csv`.
    """
    if b'"' in raw:
        import csv

        kept: list[tuple[int, int, bool]] = []
        header = ""
        for no, line in enumerate(raw.decode("utf-8", errors="replace").splitlines(), 1):
            line = line.split("#", 1)[0]
            if not line.strip():
                continue
            cells = next(csv.reader([line]))
            if not header:
                header = line
                continue
            kept.append((no, len(cells), not cells[-1].strip()))
        rows = np.array(kept, dtype=np.int64).reshape(-1, 3)
        return rows[:, 0], rows[:, 1], rows[:, 2].astype(bool), header
    if not raw.strip():
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, bool), ""
    a = np.frombuffer(raw, dtype=np.uint8)
    nl = np.flatnonzero(a == 10)
    starts = np.concatenate(([0], nl + 1))
    ends = np.concatenate((nl, [a.size]))
    ends[(ends > starts) & (a[np.maximum(ends - 1, 0)] == 13)] -= 1  # CRLF line ends
    hashes = np.flatnonzero(a == 35)
    if hashes.size:  # a line ends at its first '#'
        line_of = np.searchsorted(starts, hashes, side="right") - 1
        first = np.unique(line_of, return_index=True)
        ends[first[0]] = np.minimum(ends[first[0]], hashes[first[1]])
    commas = np.flatnonzero(a == 44)
    n = np.searchsorted(commas, ends) - np.searchsorted(commas, starts) + 1
    last = np.full(starts.size, 32, dtype=np.uint8)  # each line's last character, ' ' if none
    some = ends > starts
    last[some] = a[ends[some] - 1]
    # Lines ending in white space (or empty): their last character that is not, one by one.
    for i in np.flatnonzero(np.isin(last, (32, 9, 13))):
        text = raw[starts[i] : ends[i]].rstrip()
        last[i] = text[-1] if text else 0
    lines = np.flatnonzero(last != 0)
    if lines.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, bool), ""
    last_char = last[lines]
    h = lines[0]
    header = raw[starts[h] : ends[h]].decode("utf-8", errors="replace")
    return lines[1:] + 1, n[lines[1:]], last_char[1:] == 44, header


def _check_ragged(raw: bytes, where: str) -> bool:
    """Refuse ragged rows; True when every data row has one trailing empty field (see module)."""
    line, n, empty_last, header = _fields(raw)
    if n.size == 0:
        return False
    names = [c.strip().strip('"') for c in header.split(",")]
    width = len(names)
    trailing = bool(n[0] == width + 1 and empty_last[0])
    want = width + 1 if trailing else width
    bad = (n != want) | (~empty_last if trailing else False)
    if not np.any(bad):
        return trailing
    i = int(np.flatnonzero(bad)[0])
    got = f"row {i + 1} (line {line[i]}) has {n[i]} field{'s' if n[i] != 1 else ''}"
    if trailing:
        got += f" where the rows above it end in an empty one ({want} fields, a trailing comma)"
    else:
        got += f", the header has {width} ({', '.join(names)})"
    raise BadInput(
        f"{where}: {got}; allowed: every row with the header's fields, or all of them with one "
        "trailing comma (a spreadsheet export)"
    )


def read_csv_as_written(path: Path) -> Any:
    """A trace-like CSV as a DataFrame, its columns as its header names them (stripped).

    A trailing comma on every row is an empty column, not an index; any other ragged row is
    refused (see the module docstring).

    Raises:
        BadInput: an unreadable or empty file, or a ragged row, naming the file (and row).
    """
    import io
    import warnings

    import pandas as pd

    where = str(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise BadInput(f"{where}: cannot read: {exc.strerror or exc}") from None
    trailing = _check_ragged(raw, where)
    try:
        # index_col=False: a trailing comma on every row is an empty column, not an index.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", pd.errors.ParserWarning)
            frame = pd.read_csv(
                io.BytesIO(raw), engine="c", comment="#", index_col=False if trailing else None
            )
    except pd.errors.EmptyDataError:
        raise BadInput(
            f"{where}: the trace is empty (need a header and at least one row)"
        ) from None
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise BadInput(f"{where}: not a readable CSV ({exc})") from None
    frame.columns = [str(c).strip() for c in frame.columns]
    return frame


def load_trace(path: str | Path) -> Trace:
    """Read a trace CSV (see the module docstring).

    Raises:
        BadInput: a missing file or column, an empty trace, a ragged row, a text cell, a NaN,
            infinite or decreasing send time, a negative or too large delay — naming the file,
            row and column.
    """
    p = Path(path)
    where = str(p)
    if not p.is_file():
        raise BadInput(f"{where}: trace file not found")
    frame = read_csv_as_written(p)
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
        big = np.flatnonzero(delay > MAX_DELAY)
        if big.size:
            raise BadInput(
                f"{where}: row {big[0] + 1}, column receive_time: {delay[big[0]]:g} s after "
                f"send_time, above the largest delay a trace may hold, {MAX_DELAY:g} s; "
                f"allowed: receive_time - send_time in [0, {MAX_DELAY:g}] s"
            )
    return Trace(send, delay, where)


@DELAYS.register("trace")
@dataclass(frozen=True, eq=False)
class TraceReplay(Delay):
    """A measured delay trace (CSV) replayed in a channel, the delay model ``trace``.

    How a packet gets its delay is in the module docstring.

    Its table: ``file`` (relative to the scenario file), ``offset`` [s], ``loop``, and the
    ``floor`` and ``cap`` every model has; its unit is seconds.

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
        super().__post_init__()
        if self.unit != "s":
            raise BadInput(f"a trace is in seconds, got {self.unit!r}; allowed: s", key=("unit",))
        off = self.offset
        if isinstance(off, bool) or not isinstance(off, int | float) or not math.isfinite(off):
            raise BadInput(f"must be a finite number of seconds, got {off!r}", key=("offset",))
        if off < 0:
            raise BadInput(f"must be >= 0 s, got {off!r}", key=("offset",))
        if not isinstance(self.loop, bool):
            raise BadInput(f"must be true or false, got {self.loop!r}", key=("loop",))
        period = self.trace.span + self.trace.gap
        if self.loop and period <= 0:
            raise BadInput(f"{self.trace.source}: a trace of one instant cannot be looped")
        object.__setattr__(self, "offset", float(off))
        object.__setattr__(self, "_period", period)

    @classmethod
    def from_table(cls, table: dict[str, Any], reader: Any) -> TraceReplay:
        """``file`` (the trace CSV), ``offset``, ``loop``, ``floor``, ``cap``."""
        if "file" not in table:
            raise BadInput("missing required key (the trace CSV)", key=("file",))
        path = reader.path(table["file"], ("file",))
        rest = {k: v for k, v in table.items() if k != "file"}
        kwargs = reader.fields(cls, rest, required=False)
        return cls(load_trace(path), file=str(path.resolve()), **kwargs)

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

    def delays(self, rng: np.random.Generator, n: int, dt: float | None = None) -> np.ndarray:
        """The delays [s] of ``n`` packets sent every ``dt`` from the run's start (NaN = lost).

        ``rng`` is not used: a trace is the same every run.
        """
        if dt is None:
            raise ValueError("dt: a trace replay needs the packets' period")
        return self._clip(self.delays_at(np.arange(n) * dt))

    @property
    def support(self) -> tuple[float, float]:
        """Smallest and largest delay of the trace's received packets [s]."""
        r = self.trace.received
        return (float(r.min()), float(r.max())) if r.size else (0.0, 0.0)

    def to_dict(self) -> dict[str, Any]:
        """The TOML table."""
        d: dict[str, Any] = {"kind": "trace", "file": self.file or self.trace.source,
                             "offset": self.offset, "loop": self.loop}  # fmt: skip
        if self.floor > 0:
            d["floor"] = self.floor
        if math.isfinite(self.cap):
            d["cap"] = self.cap
        return d
