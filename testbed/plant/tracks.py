"""A user's own road: waypoints from a CSV file, or a chain of straight / arc / clothoid pieces.

* :func:`path_from_waypoints` — ``x``, ``y`` waypoints [m] (a CSV with those columns, read by
  :func:`read_waypoints`) → a smoothing spline through them (``scipy``'s
  ``make_smoothing_spline`` of x and y over the chord length, its smoothing chosen by
  generalised cross-validation) sampled every ``ds`` metres; heading and curvature are the
  spline's. A closed path — its last waypoint equal to its first, or ``closed=True`` — is a
  circuit: a *periodic* cubic smoothing spline (:func:`periodic_smoothing_spline`, its
  smoothing chosen by generalised cross-validation too), so that position, heading and
  curvature are continuous across the seam, sampled lap after lap for as long as a run needs
  (:attr:`testbed.plant.road.ReferencePath.lap_length` is one lap's arc length).
* :func:`path_from_segments` — pieces by length and curvature: ``straight`` (length),
  ``arc`` (length, curvature), ``clothoid`` (length, curvature at its end; the curvature ramps
  linearly from the previous piece's end). The path starts at the origin heading along +x.

An open path is continued straight along its last heading when a run needs more length than it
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
    "CLOSURE_TOLERANCE",
    "MAX_CIRCUIT_WAYPOINTS",
    "MIN_WAYPOINTS",
    "SEGMENT_KINDS",
    "is_closed",
    "path_from_segments",
    "path_from_waypoints",
    "periodic_smoothing_spline",
    "read_segments",
    "read_waypoints",
]

MIN_WAYPOINTS = 5
SEGMENT_KINDS = ("straight", "arc", "clothoid")
CLOSURE_TOLERANCE = 1e-6  # [m] a last waypoint this close to the first closes the path
# The periodic fit's cross-validation is a dense n x n eigenproblem, O(n³): about 1 s at
# this size on one core.
MAX_CIRCUIT_WAYPOINTS = 1000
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


def is_closed(x: np.ndarray, y: np.ndarray) -> bool:
    """Whether the last waypoint is the first (within :data:`CLOSURE_TOLERANCE`)."""
    return bool(math.hypot(x[-1] - x[0], y[-1] - y[0]) <= CLOSURE_TOLERANCE)


def periodic_smoothing_spline(t: np.ndarray, values: np.ndarray, period: float) -> Any:
    """The periodic cubic smoothing spline of ``values`` at sites ``t``, λ by GCV per column.

    It minimises Σ (vᵢ − f(tᵢ))² + λ ∫ f''² over periodic cubic splines with knots at the
    sites (Reinsch's form: with R the cyclic tridiagonal matrix of the knot spacings and Qᵀ
    the cyclic second difference, the penalty is fᵀ K f with K = Q R⁻¹ Qᵀ, so the fitted
    values are (I + λK)⁻¹ v); λ minimises Wahba's generalised cross-validation score, which
    the eigenvectors of K give in closed form for every λ (one eigendecomposition, O(n³),
    serves every column). The spline itself is the periodic cubic interpolant of the fitted
    values.

    Args:
        t: (n,) strictly increasing sites, ``t[0] = 0``, ``t[-1] < period``.
        values: (n,) or (n, m) data at the sites (each column fitted with its own λ).
        period: the period, > ``t[-1]``.

    Returns:
        a :class:`scipy.interpolate.CubicSpline` (periodic, extrapolated periodically; its
        values have the shape of a row of ``values``).
    """
    from scipy.interpolate import CubicSpline
    from scipy.linalg import solve
    from scipy.optimize import minimize_scalar

    values = np.asarray(values, dtype=float)
    columns = values.reshape(len(t), -1)
    n = len(t)
    h = np.diff(np.append(t, period))  # h[i] = t[i+1] - t[i], cyclic
    h_prev = np.roll(h, 1)
    rows = np.arange(n)
    R = np.zeros((n, n))
    R[rows, rows] = (h_prev + h) / 3.0
    R[rows, (rows + 1) % n] += h / 6.0
    R[rows, (rows - 1) % n] += h_prev / 6.0
    Qt = np.zeros((n, n))  # (Qᵀ f)_i = (f_{i+1} − f_i)/h_i − (f_i − f_{i−1})/h_{i−1}
    Qt[rows, (rows + 1) % n] += 1.0 / h
    Qt[rows, rows] -= 1.0 / h + 1.0 / h_prev
    Qt[rows, (rows - 1) % n] += 1.0 / h_prev
    K = Qt.T @ solve(R, Qt, assume_a="pos")
    eig, vectors = np.linalg.eigh(0.5 * (K + K.T))
    eig = np.clip(eig, 0.0, None)
    scale = float(np.median(eig[eig > 0])) if np.any(eig > 0) else 1.0
    projected = vectors.T @ columns
    fitted = np.empty_like(columns)
    for c in range(columns.shape[1]):
        z2 = projected[:, c] ** 2

        def gcv(log_lam: float, z2: np.ndarray = z2) -> float:
            shrink = (10.0**log_lam / scale) * eig
            damp = shrink / (1.0 + shrink)  # the eigenvalues of I − A(λ)
            return n * float(np.sum(damp**2 * z2)) / float(np.sum(damp)) ** 2

        grid = np.linspace(-8.0, 8.0, 33)
        best = grid[int(np.argmin([gcv(g) for g in grid]))]
        found = minimize_scalar(gcv, bounds=(best - 0.5, best + 0.5), method="bounded")
        lam = 10.0**found.x / scale
        fitted[:, c] = vectors @ (projected[:, c] / (1.0 + lam * eig))
    fitted = fitted.reshape(values.shape)
    return CubicSpline(
        np.append(t, period),
        np.concatenate([fitted, fitted[:1]]),
        bc_type="periodic",
        extrapolate="periodic",
    )


def _circuit(x: np.ndarray, y: np.ndarray, total: float, ds: float) -> tuple[np.ndarray, ...]:
    """Dense samples of the periodic spline through a closed loop of waypoints, lap after lap.

    Args:
        x: (n,) waypoint x [m], the loop's closing waypoint (the first again) left out.
        y: (n,) waypoint y [m].
        total: arc length [m] the samples must cover at least.
        ds: sample spacing [m].

    Returns:
        (x, y, samples per lap): ``(laps · per_lap + 1,)`` each, sample ``k · per_lap`` at the
        seam. One lap's samples repeated exactly (so a search for the nearest sample finds the
        first lap's first), for one lap more than ``total`` needs (so that the road ahead of
        any station the run reaches holds a whole lap).
    """
    step = np.hypot(np.diff(x, append=x[0]), np.diff(y, append=y[0]))
    chord = np.concatenate([[0.0], np.cumsum(step[:-1])])
    period = float(np.sum(step))
    spline = periodic_smoothing_spline(chord, np.column_stack([x, y]), period)
    per_lap = max(round(period / ds), 8)
    lap_x, lap_y = spline(np.arange(per_lap) * (period / per_lap)).T
    lap_length = float(
        np.sum(np.hypot(np.diff(lap_x, append=lap_x[0]), np.diff(lap_y, append=lap_y[0])))
    )
    laps = max(math.ceil(total / lap_length), 1) + 1
    return (
        np.append(np.tile(lap_x, laps), lap_x[0]),
        np.append(np.tile(lap_y, laps), lap_y[0]),
        per_lap,
    )


def path_from_waypoints(
    x: np.ndarray,
    y: np.ndarray,
    name: str = "waypoints",
    total: float = 0.0,
    ds: float = _DS,
    closed: bool | None = None,
) -> ReferencePath:
    """A smooth path through waypoints: open, or a circuit.

    Args:
        x: (N,) waypoint x [m], N >= :data:`MIN_WAYPOINTS`.
        y: (N,) waypoint y [m].
        name: the path's label.
        total: arc length [m] the path must have at least (an open path is continued straight
            past the last waypoint, a circuit drives more laps); 0 for one pass.
        ds: sample spacing [m].
        closed: True: a circuit (the last waypoint joins the first); False: open even when the
            last waypoint is the first; None: a circuit when it is (:func:`is_closed`).

    Raises:
        ValueError: a circuit of more than :data:`MAX_CIRCUIT_WAYPOINTS` waypoints.
    """
    from scipy.interpolate import make_smoothing_spline

    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if closed is None:
        closed = is_closed(x, y)
    if closed:
        if is_closed(x, y):
            x, y = x[:-1], y[:-1]
        if len(x) > MAX_CIRCUIT_WAYPOINTS:
            raise ValueError(
                f"a circuit of {len(x)} waypoints; at most {MAX_CIRCUIT_WAYPOINTS} "
                "(thin them: the spline is smooth between them)"
            )
        px, py, per_lap = _circuit(x, y, total, ds)
        return ReferencePath(px, py, name=name, markings="follow", lap_samples=per_lap)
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


def read_segments(value: Any, where: str, _context: Any = None) -> tuple[dict[str, Any], ...]:
    """The ``segments`` key as written: a non-empty list of tables (each checked when built).

    Raises:
        BadInput: not a list, or an empty one (``segments = []`` is no road, never the
            default one).
    """
    if not isinstance(value, list) or not value:
        raise BadInput(
            f"{where}: must be a non-empty list of pieces (straight, arc, clothoid), "
            f"got {value!r}; leave the key out for the default road"
        )
    for i, piece in enumerate(value):
        if not isinstance(piece, Mapping):
            raise BadInput(
                f'{where}[{i}]: must be a table, e.g. {{ kind = "arc", length = 20, ... }}'
            )
    return tuple(dict(piece) for piece in value)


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
