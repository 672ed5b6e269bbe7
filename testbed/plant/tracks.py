"""A user's own road: waypoints from a CSV file, or a chain of straight / arc / clothoid pieces.

* :func:`path_from_waypoints` — ``x``, ``y`` waypoints [m] (a CSV with those columns, read by
  :func:`read_waypoints`) → a smoothing spline through them (``scipy``'s
  ``make_smoothing_spline`` of x and y over the chord length, its smoothing chosen by
  generalised cross-validation) sampled every ``ds`` metres; heading and curvature are the
  spline's.
* :func:`path_from_segments` — pieces by length and curvature: ``straight`` (length),
  ``arc`` (length, curvature), ``clothoid`` (length, curvature at its end; the curvature ramps
  linearly from the previous piece's end). The path starts at the origin heading along +x.

Either path is continued straight along its last heading when a run needs more length than it
has. Its lane markings follow the path (it is the centre of its lane); see
:meth:`testbed.plant.road.ReferencePath.lane_markings`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from testbed.errors import BadInput
from testbed.plant.road import ReferencePath

__all__ = [
    "MIN_WAYPOINTS",
    "SEGMENT_KINDS",
    "path_from_segments",
    "path_from_waypoints",
    "read_waypoints",
]

MIN_WAYPOINTS = 5
SEGMENT_KINDS = ("straight", "arc", "clothoid")
_DS = 0.05  # [m] sample spacing of the dense path


def read_waypoints(file: Path | str) -> tuple[np.ndarray, np.ndarray]:
    """The ``x``, ``y`` columns [m] of a waypoint CSV, checked.

    Raises:
        BadInput: a missing file or column, a cell that is not a finite number, fewer than
            :data:`MIN_WAYPOINTS` points, or the same point twice in a row.
    """
    import pandas as pd

    file = Path(file)
    if not file.is_file():
        raise BadInput(f"{file}: waypoint file not found")
    try:
        frame = pd.read_csv(file)
    except (ValueError, OSError) as exc:
        raise BadInput(f"{file}: not a readable CSV ({' '.join(str(exc).split())})") from None
    for column in ("x", "y"):
        if column not in frame.columns:
            raise BadInput(
                f"{file}: missing column {column!r}; a path CSV needs columns x, y [m] "
                f"(it has {', '.join(map(str, frame.columns)) or 'none'})"
            )
    values = {}
    for column in ("x", "y"):
        numbers = pd.to_numeric(frame[column], errors="coerce").to_numpy(dtype=float)
        bad = np.flatnonzero(~np.isfinite(numbers))
        if bad.size:
            raise BadInput(
                f"{file}: row {bad[0] + 1} (after the header), column {column}: "
                f"{str(frame[column].iloc[bad[0]])!r} is not a finite number"
            )
        values[column] = numbers
    x, y = values["x"], values["y"]
    if len(x) < MIN_WAYPOINTS:
        raise BadInput(f"{file}: {len(x)} waypoints; a path needs at least {MIN_WAYPOINTS}")
    same = np.flatnonzero((np.diff(x) == 0) & (np.diff(y) == 0))
    if same.size:
        raise BadInput(
            f"{file}: rows {same[0] + 1} and {same[0] + 2} (after the header) are the same point "
            f"({x[same[0]]:g}, {y[same[0]]:g}); waypoints must be distinct in a row"
        )
    return x, y


def _extended(x: np.ndarray, y: np.ndarray, total: float, ds: float) -> tuple[np.ndarray, ...]:
    """The samples continued straight along the last heading up to arc length ``total``."""
    length = float(np.sum(np.hypot(np.diff(x), np.diff(y))))
    if total <= length + ds:
        return x, y
    heading = math.atan2(y[-1] - y[-2], x[-1] - x[-2])
    extra = np.arange(ds, total - length + ds, ds)
    return (
        np.concatenate([x, x[-1] + extra * math.cos(heading)]),
        np.concatenate([y, y[-1] + extra * math.sin(heading)]),
    )


def path_from_waypoints(
    x: np.ndarray, y: np.ndarray, name: str = "waypoints", total: float = 0.0, ds: float = _DS
) -> ReferencePath:
    """A smooth path through waypoints.

    Args:
        x: (N,) waypoint x [m], N >= :data:`MIN_WAYPOINTS`.
        y: (N,) waypoint y [m].
        name: the path's label.
        total: arc length [m] the path must have at least (continued straight past the last
            waypoint); 0 for the waypoints' own.
        ds: sample spacing [m].
    """
    from scipy.interpolate import make_smoothing_spline

    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    chord = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    sx = make_smoothing_spline(chord, x)
    sy = make_smoothing_spline(chord, y)
    u = np.linspace(0.0, chord[-1], max(round(chord[-1] / ds) + 1, 3))
    px, py = sx(u), sy(u)
    px, py = _extended(px, py, total, ds)
    return ReferencePath(px, py, name=name, markings="follow")


def _segment(piece: Mapping[str, Any], where: str, kappa_in: float) -> tuple[str, float, float]:
    """(kind, length, end curvature) of one piece, checked."""
    if not isinstance(piece, Mapping):
        raise BadInput(f'{where}: must be a table, e.g. {{ kind = "arc", length = 20, ... }}')
    kind = piece.get("kind")
    if kind not in SEGMENT_KINDS:
        raise BadInput(f"{where}.kind: got {kind!r}; allowed: {', '.join(SEGMENT_KINDS)}")
    allowed = {"kind", "length"} | ({"curvature"} if kind != "straight" else set())
    unknown = sorted(set(piece) - allowed)
    if unknown:
        raise BadInput(
            f"{where}.{unknown[0]}: unknown key for a {kind}; allowed keys are "
            f"{', '.join(sorted(allowed))}"
        )
    length = piece.get("length")
    if isinstance(length, bool) or not isinstance(length, int | float) or not 0 < length < 1e5:
        raise BadInput(f"{where}.length: must be a number of metres > 0, got {length!r}")
    if kind == "straight":
        return kind, float(length), 0.0
    if "curvature" not in piece:
        raise BadInput(f"{where}.curvature: missing (1/m, positive to the left)")
    kappa = piece["curvature"]
    if isinstance(kappa, bool) or not isinstance(kappa, int | float) or not math.isfinite(kappa):
        raise BadInput(f"{where}.curvature: must be a finite number [1/m], got {kappa!r}")
    return kind, float(length), float(kappa)


def path_from_segments(
    segments: Sequence[Mapping[str, Any]],
    name: str = "segments",
    total: float = 0.0,
    ds: float = _DS,
    where: str = "road.segments",
) -> ReferencePath:
    """A path chained from straight, arc and clothoid pieces, from the origin along +x.

    Args:
        segments: tables ``{kind, length [m], curvature [1/m]}`` (no curvature for a straight;
            a clothoid's is the one at its end).
        name: the path's label.
        total: arc length [m] the path must have at least (continued straight).
        ds: sample spacing [m].
        where: the key, for messages.

    Raises:
        BadInput: an empty list, or a piece with an unknown kind or key, or a bad length or
            curvature.
    """
    if not isinstance(segments, Sequence) or isinstance(segments, str) or not segments:
        raise BadInput(f"{where}: must be a non-empty list of pieces (straight, arc, clothoid)")
    s_parts, k_parts = [np.zeros(1)], [np.zeros(1)]
    s0, kappa0 = 0.0, 0.0
    for i, piece in enumerate(segments):
        kind, length, kappa1 = _segment(piece, f"{where}[{i}]", kappa0)
        n = max(math.ceil(length / ds), 1)
        t = np.arange(1, n + 1) / n
        if kind == "clothoid":
            k = kappa0 + (kappa1 - kappa0) * t
        else:
            k = np.full(n, kappa1)
        s_parts.append(s0 + length * t)
        k_parts.append(k)
        s0, kappa0 = s0 + length, kappa1
    s = np.concatenate(s_parts)
    kappa = np.concatenate(k_parts)
    kappa[0] = kappa[1]
    step = np.diff(s)
    heading = np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * step)])
    # The midpoint heading of each step keeps the position second-order accurate.
    mid = 0.5 * (heading[1:] + heading[:-1])
    x = np.concatenate([[0.0], np.cumsum(np.cos(mid) * step)])
    y = np.concatenate([[0.0], np.cumsum(np.sin(mid) * step)])
    x, y = _extended(x, y, total, ds)
    return ReferencePath(x, y, name=name, markings="follow")
