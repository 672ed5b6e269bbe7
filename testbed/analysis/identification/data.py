"""The identification log: columns, units, loading and validation.

A log is one manoeuvre of a car driving along a straight reference line (a lane, or the line of
its initial heading), sampled at increasing times. Columns (names are case-sensitive):

======== ======== ========= ==============================================================
column   unit     required  meaning
======== ======== ========= ==============================================================
t        s        yes       sample time, strictly increasing
v        m/s      yes       longitudinal speed, > 0
delta    rad      yes       front road-wheel steering angle (not the hand-wheel), + left
r        rad/s    yes       yaw rate, + left (counter-clockwise seen from above)
beta     rad      no        side-slip angle at the CG, + when the velocity points left
psi      rad      no        heading relative to the reference line, + left
y        m        no        lateral offset of the CG from the reference line, + left
ay       m/s^2    no        lateral acceleration at the CG, + left
rho      1/m      no        curvature of the reference line, + left (0 when absent)
======== ======== ========= ==============================================================

Other columns are ignored. Errors are :class:`ValueError` naming the file and the column or the
problem.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from testbed.errors import BadInput
from testbed.outputs import write_file

__all__ = [
    "MIN_DURATION",
    "MIN_SAMPLES",
    "OPTIONAL_COLUMNS",
    "REQUIRED_COLUMNS",
    "UNITS",
    "DriveLog",
    "load_log",
    "write_log",
]

REQUIRED_COLUMNS = ("t", "v", "delta", "r")
OPTIONAL_COLUMNS = ("beta", "psi", "y", "ay", "rho")
UNITS = {
    "t": "s",
    "v": "m/s",
    "delta": "rad",
    "r": "rad/s",
    "beta": "rad",
    "psi": "rad",
    "y": "m",
    "ay": "m/s^2",
    "rho": "1/m",
}
# Below this many samples, or this duration, a 2–5 parameter fit with its intervals means little.
MIN_SAMPLES = 50
MIN_DURATION = 2.0  # [s]


@dataclass(frozen=True)
class DriveLog:
    """One manoeuvre's samples; every array has shape (N,).

    Attributes:
        t: time [s], strictly increasing.
        v: longitudinal speed [m/s].
        delta: front road-wheel steering angle [rad].
        r: yaw rate [rad/s].
        beta: side-slip angle [rad], or None.
        psi: heading relative to the reference line [rad], or None.
        y: lateral offset of the CG from the reference line [m], or None.
        ay: lateral acceleration [m/s^2], or None.
        rho: reference-line curvature [1/m], or None (straight).
        source: where the log came from, for messages.
    """

    t: np.ndarray
    v: np.ndarray
    delta: np.ndarray
    r: np.ndarray
    beta: np.ndarray | None = None
    psi: np.ndarray | None = None
    y: np.ndarray | None = None
    ay: np.ndarray | None = None
    rho: np.ndarray | None = None
    source: str = "<log>"

    def __post_init__(self) -> None:
        where = self.source
        n = None
        for f in fields(self):
            if f.name == "source":
                continue
            value = getattr(self, f.name)
            if value is None:
                if f.name in REQUIRED_COLUMNS:
                    raise BadInput(f"{where}: column {f.name!r}: missing required column")
                continue
            arr = np.asarray(value, dtype=float)
            if arr.ndim != 1:
                raise BadInput(f"{where}: column {f.name!r}: must be 1-D, got {arr.shape}")
            if n is None:
                n = len(arr)
            elif len(arr) != n:
                raise BadInput(
                    f"{where}: column {f.name!r}: has {len(arr)} samples, column 't' has {n}"
                )
            bad = ~np.isfinite(arr)
            if bad.any():
                i = int(np.argmax(bad))
                raise BadInput(
                    f"{where}: column {f.name!r}: {int(bad.sum())} non-finite value(s) "
                    f"(NaN or inf), first at data row {i + 1}; allowed: finite numbers"
                )
            arr = arr.copy()
            arr.setflags(write=False)
            object.__setattr__(self, f.name, arr)
        dt = np.diff(self.t)
        if np.any(dt <= 0):
            i = int(np.argmax(dt <= 0))
            raise BadInput(
                f"{where}: column 't': time not strictly increasing at data row {i + 2} "
                f"(t = {self.t[i]} then {self.t[i + 1]})"
            )
        if np.any(self.v <= 0):
            i = int(np.argmax(self.v <= 0))
            raise BadInput(
                f"{where}: column 'v': speed must be > 0 m/s (the linear model divides by it); "
                f"data row {i + 1} has {self.v[i]}"
            )
        if len(self.t) < MIN_SAMPLES or self.duration < MIN_DURATION:
            raise BadInput(
                f"{where}: too short to identify: {len(self.t)} samples over "
                f"{self.duration:.3g} s; need at least {MIN_SAMPLES} samples and "
                f"{MIN_DURATION} s"
            )
        if np.ptp(self.delta) == 0:
            raise BadInput(
                f"{where}: column 'delta': constant steering, nothing to identify from; "
                "the log needs steering excitation (steps, sweeps, random steering)"
            )

    @property
    def n(self) -> int:
        """Number of samples N."""
        return len(self.t)

    @property
    def duration(self) -> float:
        """t[-1] − t[0] [s]."""
        return float(self.t[-1] - self.t[0])

    @property
    def columns(self) -> tuple[str, ...]:
        """Names of the columns present."""
        return tuple(
            f.name for f in fields(self) if f.name != "source" and getattr(self, f.name) is not None
        )

    def slice(self, start: int, stop: int, source: str | None = None) -> DriveLog:
        """Rows [start, stop) as a new log (time kept as it is)."""
        kw = {c: getattr(self, c)[start:stop] for c in self.columns}
        return DriveLog(**kw, source=source or f"{self.source}[{start}:{stop}]")

    def to_frame(self):
        """The log as a pandas DataFrame with the documented column names."""
        import pandas as pd

        return pd.DataFrame({c: getattr(self, c) for c in self.columns})


def load_log(path: str | Path) -> DriveLog:
    """Read a log from CSV (``.csv``, ``.csv.gz``) or Parquet (``.parquet``, ``.pq``).

    Args:
        path: the file; its columns are documented in this module.

    Raises:
        ValueError: naming the file and the missing / bad column or the problem.
    """
    import pandas as pd

    path = Path(path)
    if not path.exists():
        raise BadInput(f"{path}: file not found")
    if path.is_dir():
        raise BadInput(f"{path}: is a directory; allowed: a CSV or Parquet log file")
    name = path.name.lower()
    try:
        if name.endswith((".parquet", ".pq")):
            frame = pd.read_parquet(path)
        elif name.endswith((".csv", ".csv.gz", ".txt")):
            frame = pd.read_csv(path, comment="#")
        else:
            raise BadInput(f"{path}: unknown log format; allowed: .csv, .csv.gz, .parquet, .pq")
    except UnicodeDecodeError:
        raise BadInput(f"{path}: not a text file (not UTF-8); allowed: a CSV log") from None
    except (OSError, ValueError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        # pyarrow's ArrowInvalid (not a Parquet file) is a ValueError
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise BadInput(f"{path}: cannot read the log: {first}") from None
    if len(frame) == 0:
        raise BadInput(f"{path}: no data rows (a header only); the log needs samples")
    frame.columns = [str(c).strip() for c in frame.columns]
    for col in REQUIRED_COLUMNS:
        if col not in frame.columns:
            raise BadInput(
                f"{path}: column {col!r}: missing required column; required: "
                f"{', '.join(REQUIRED_COLUMNS)}; optional: {', '.join(OPTIONAL_COLUMNS)}"
            )
    kw = {}
    for col in REQUIRED_COLUMNS + OPTIONAL_COLUMNS:
        if col in frame.columns:
            values = pd.to_numeric(frame[col], errors="coerce").to_numpy(dtype=float)
            text = np.isnan(values) & frame[col].notna().to_numpy()
            if text.any():
                i = int(np.argmax(text))
                raise BadInput(
                    f"{path}: column {col!r}: not a number: {frame[col].iloc[i]!r} at data row "
                    f"{i + 1} (1 = the first row after the header); allowed: numbers"
                )
            kw[col] = values
    return DriveLog(**kw, source=str(path))


def write_log(log: DriveLog, path: str | Path) -> Path:
    """Write a log as CSV or Parquet (by suffix), with the documented column names, atomically."""
    path = Path(path)
    frame = log.to_frame()
    if path.suffix.lower() in (".parquet", ".pq"):
        return write_file(path, lambda tmp: frame.to_parquet(tmp, index=False))
    return write_file(path, lambda tmp: frame.to_csv(tmp, index=False, float_format="%.9g"))
