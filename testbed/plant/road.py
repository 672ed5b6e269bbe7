"""Reference paths: a lane change on a twin four-lane road, the ISO 3888-1 and 3888-2 tracks.

A path is a dense polyline in the world's x-y plane (x forward along the road, y to the left),
with arc length ``s`` [m], heading [rad] and curvature [1/m] at every sample. Curvature is
positive for a left turn. Projecting a pose onto the path gives the paper's path-frame errors
ψ_L (heading relative to the path) and y_L (lateral offset of the preview point, positive left).

The lane change of the paper (Fig. 5 / Fig. 10) is drawn here as a raised-cosine shift of one
lane width between two lanes of one carriageway: straight ``x_start`` metres, then the shift over
``length`` metres, then straight. Its curvature is continuous at both ends of the shift except
for a step to ±(W/2)(π/L)², which a real lane-change plan also has.

The shipped paths change lanes on a straight road: their markings are the twin carriageway's,
straight along x. A user's path (:mod:`testbed.plant.tracks`: waypoints or segments) is the
centre of its lane, and its markings follow it (``markings="follow"``).

A circuit is sampled lap after lap: its stations run on across the seam (the arc length driven
since the start), :meth:`ReferencePath.wrap` gives the station within the lap and
:meth:`ReferencePath.lap_of` the laps completed; :func:`lap_metrics` counts a run's laps.

The shipped paths are the built-ins of :data:`ROADS`, the registry of roads (entry-point group
``testbed.roads``); a road of one's own is a function ``road(total=length) -> ReferencePath``
named by ``[road] path = "package.module:function"`` or ``"file.py:function"`` or its entry
point (docs/extending.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from testbed.errors import BadInput
from testbed.registry import Registry

__all__ = [
    "LANES_PER_CARRIAGEWAY",
    "LANE_WIDTH",
    "MEDIAN_WIDTH",
    "PATHS",
    "ROADS",
    "PathProjection",
    "ReferencePath",
    "iso_double_lane_change",
    "iso_obstacle_avoidance",
    "lane_change",
    "lap_metrics",
    "make_path",
    "parallel_path",
    "road_of",
    "straight",
]

# The roads: a name (``[road] path``) -> a function of the length the run needs, ``total`` [m].
ROADS = Registry("road", "testbed.roads", key=("path",), home=__name__)

LANE_WIDTH = 3.75  # [m] a Chinese expressway lane, the paper's test site
LANES_PER_CARRIAGEWAY = 4
MEDIAN_WIDTH = 2.0  # [m] between the two carriageways


@dataclass(frozen=True)
class PathProjection:
    """A point's projection onto a path.

    Attributes:
        index: sample index of the closest path point.
        s: arc length of the projection [m].
        offset: signed lateral offset of the point from the path, positive left [m].
        heading: path heading at the projection [rad].
        curvature: path curvature at the projection [1/m].
    """

    index: int
    s: float
    offset: float
    heading: float
    curvature: float


class ReferencePath:
    """A dense reference polyline with heading and curvature.

    Args:
        x: (N,) sample x [m], strictly increasing arc length along the samples.
        y: (N,) sample y [m].
        name: label for reports.
        markings: ``road`` — the path runs on a straight twin four-lane road along x (it
            changes lanes on it); ``follow`` — the path is the centre of its lane and the
            markings of its carriageway follow it.
        lap_samples: for a circuit, the samples of one lap: sample ``k · lap_samples`` is the
            seam of lap k (the samples repeat lap after lap); None for an open path.
    """

    def __init__(
        self,
        x: np.ndarray,
        y: np.ndarray,
        name: str = "path",
        markings: str = "road",
        lap_samples: int | None = None,
    ) -> None:
        if markings not in ("road", "follow"):
            raise ValueError(f"markings: got {markings!r}; allowed: road, follow")
        self.markings = markings
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        if x.shape != y.shape or x.ndim != 1 or len(x) < 3:
            raise ValueError("x, y: must be 1-D arrays of equal length >= 3")
        if lap_samples is not None:
            laps, rest = divmod(len(x) - 1, lap_samples) if lap_samples >= 3 else (0, 1)
            lap = slice(0, lap_samples)
            if laps < 1 or rest or np.any(np.tile(x[lap], laps) != x[:-1]) or x[-1] != x[0]:
                raise ValueError(
                    "lap_samples: a circuit's samples are one lap of at least 3 repeated, then "
                    "its first sample again"
                )
            if np.any(np.tile(y[lap], laps) != y[:-1]) or y[-1] != y[0]:
                raise ValueError("lap_samples: y does not repeat lap after lap")
            dx, dy = _periodic_gradient(x), _periodic_gradient(y)
            ddx, ddy = _periodic_gradient(dx), _periodic_gradient(dy)
        else:
            dx, dy = np.gradient(x), np.gradient(y)
            ddx, ddy = np.gradient(dx), np.gradient(dy)
        seg = np.hypot(np.diff(x), np.diff(y))
        if np.any(seg <= 0):
            raise ValueError("x, y: consecutive samples must be distinct")
        self.name = name
        self.x = x
        self.y = y
        self.s = np.concatenate([[0.0], np.cumsum(seg)])
        self.heading = np.unwrap(np.arctan2(dy, dx))
        with np.errstate(divide="ignore", invalid="ignore"):  # a standstill: NaN, see sharpest
            self.curvature = (dx * ddy - dy * ddx) / np.power(dx * dx + dy * dy, 1.5)
        self._ds = float(np.mean(seg))
        self.lap_samples = lap_samples
        self.lap_length = None if lap_samples is None else float(self.s[lap_samples])

    @property
    def length(self) -> float:
        """Total arc length [m]."""
        return float(self.s[-1])

    @property
    def closed(self) -> bool:
        """Whether the path is a circuit."""
        return self.lap_length is not None

    def wrap(self, s: np.ndarray | float) -> np.ndarray | float:
        """Station(s) ``s`` [m] within the lap, in [0, lap length); ``s`` itself if open."""
        return s if self.lap_length is None else np.mod(s, self.lap_length)

    def lap_of(self, s: np.ndarray | float) -> np.ndarray | int:
        """Laps completed at station(s) ``s`` [m] (0 on the first lap; 0 if open)."""
        if self.lap_length is None:
            return np.zeros_like(s, dtype=int) if np.ndim(s) else 0
        laps = np.floor_divide(s, self.lap_length).astype(int)
        return laps if np.ndim(s) else int(laps)

    def sharpest(self) -> tuple[int, float]:
        """(sample index, curvature [1/m]) of the sharpest turn, for a drivability check.

        The curvature of a sample, or the turn of the heading between two samples over their
        spacing where that is sharper: a path that turns back on itself has a heading step of
        about π there (its formula's curvature may be 0 or NaN). A non-finite curvature counts
        as infinitely sharp (NaN is never within a limit).
        """
        kappa = np.abs(self.curvature)
        kappa = np.where(np.isfinite(kappa), kappa, np.inf)
        turn = np.abs(np.diff(self.heading)) / np.diff(self.s)
        turn = np.where(np.isfinite(turn), turn, np.inf)
        i, j = int(np.argmax(kappa)), int(np.argmax(turn))
        if turn[j] > kappa[i]:
            return j, float(np.copysign(turn[j], self.heading[j + 1] - self.heading[j]))
        return i, float(self.curvature[i]) if np.isfinite(kappa[i]) else float("inf")

    def curvature_at(self, s: np.ndarray | float) -> np.ndarray:
        """Curvature [1/m] at arc length(s) ``s`` (held at the ends)."""
        return np.interp(s, self.s, self.curvature)

    def pose_at(self, s: float, offset: float = 0.0) -> tuple[float, float, float]:
        """World (x, y, heading) of the point ``offset`` metres left of the path at ``s``."""
        heading = float(np.interp(s, self.s, self.heading))
        px = float(np.interp(s, self.s, self.x)) - offset * np.sin(heading)
        py = float(np.interp(s, self.s, self.y)) + offset * np.cos(heading)
        return px, py, heading

    def project(self, px: float, py: float, hint: int | None = None) -> PathProjection:
        """Project a world point onto the path.

        Args:
            px: the point's x [m].
            py: the point's y [m].
            hint: sample index to search around (the previous projection); the whole path is
                searched when None (a circuit's first lap: its station is within that lap).
        """
        if hint is None:
            lo, hi = 0, len(self.x) if self.lap_samples is None else self.lap_samples + 1
        else:
            # A window of ±10 m around the hint is plenty for one control period.
            w = int(10.0 / self._ds) + 2
            lo, hi = max(hint - w, 0), min(hint + w, len(self.x))
        d2 = (self.x[lo:hi] - px) ** 2 + (self.y[lo:hi] - py) ** 2
        i = lo + int(np.argmin(d2))
        # Refine along the local tangent so that s and the offset are continuous in the point.
        h = self.heading[i]
        cos_h, sin_h = np.cos(h), np.sin(h)
        ex, ey = px - self.x[i], py - self.y[i]
        along = ex * cos_h + ey * sin_h
        offset = -ex * sin_h + ey * cos_h
        s = float(np.clip(self.s[i] + along, 0.0, self.s[-1]))
        return PathProjection(
            index=i,
            s=s,
            offset=float(offset),
            heading=float(np.interp(s, self.s, self.heading)),
            curvature=float(np.interp(s, self.s, self.curvature)),
        )

    def track_stations(self, pos_x: np.ndarray, pos_y: np.ndarray) -> np.ndarray:
        """(n,) stations [m] of a track's points, each projection searched near the last.

        So a circuit's stations run on across the seam lap after lap (the first point's is
        within the first lap). NaN from the first point that is not finite on.

        Args:
            pos_x: (n,) world x of the points, in driving order [m].
            pos_y: (n,) world y [m].
        """
        out = np.full(len(pos_x), np.nan)
        hint = None
        for k, (px, py) in enumerate(zip(pos_x, pos_y, strict=True)):
            if not (np.isfinite(px) and np.isfinite(py)):
                break
            projection = self.project(float(px), float(py), hint)
            hint, out[k] = projection.index, projection.s
        return out

    def lane_markings(self) -> dict[str, np.ndarray]:
        """Polylines (M, 2) of the road's markings, for drawing.

        The path starts in the second lane from the left edge of the right-hand carriageway of
        a twin four-lane road. With ``markings="road"`` the road is straight along x; with
        ``"follow"`` the markings of the path's own carriageway are offset along its normal
        (keys ``right/edge_0``, ``right/lane_1`` … ``right/edge_4``, as for the straight road).
        """
        if self.markings == "follow":
            return self._following_markings()
        x0 = np.linspace(self.x[0] - 20.0, self.x[-1] + 20.0, 200)
        y_ref0 = float(self.y[0])
        # Lane centre of the start lane at y_ref0; markings at half-lane offsets.
        lines: dict[str, np.ndarray] = {}
        first_edge = y_ref0 + 1.5 * LANE_WIDTH
        for carriageway, base in (("right", first_edge), ("left", first_edge + MEDIAN_WIDTH)):
            for j in range(LANES_PER_CARRIAGEWAY + 1):
                if carriageway == "right":
                    yj = base - j * LANE_WIDTH
                else:
                    yj = base + j * LANE_WIDTH
                kind = "edge" if j in (0, LANES_PER_CARRIAGEWAY) else "lane"
                lines[f"{carriageway}/{kind}_{j}"] = np.column_stack([x0, np.full_like(x0, yj)])
        return lines

    def _following_markings(self) -> dict[str, np.ndarray]:
        step = max(round(1.0 / self._ds), 1)  # a vertex about every metre
        last = len(self.x) - 1 if self.lap_samples is None else self.lap_samples  # one lap
        idx = np.unique(np.concatenate([np.arange(0, last, step), [last]]))
        x, y, h = self.x[idx], self.y[idx], self.heading[idx]
        normal = np.column_stack([-np.sin(h), np.cos(h)])
        lines: dict[str, np.ndarray] = {}
        for j in range(LANES_PER_CARRIAGEWAY + 1):
            offset = 1.5 * LANE_WIDTH - j * LANE_WIDTH  # left of the path, the start lane's centre
            kind = "edge" if j in (0, LANES_PER_CARRIAGEWAY) else "lane"
            lines[f"right/{kind}_{j}"] = np.column_stack([x, y]) + offset * normal
        return lines


def parallel_path(path: ReferencePath, offset: float) -> ReferencePath:
    """The path ``offset`` metres to the left of ``path`` (to its right when negative).

    Each sample moves along the path's normal, (x − o·sin h, y + o·cos h); the new path's
    arc length, heading and curvature (κ / (1 − o·κ)) are its own. A circuit stays a circuit
    (one lap is offset, then repeated).

    Raises:
        ValueError: where ``1 − o·κ ≤ 0`` (the offset reaches past the centre of a bend): the
            parallel path would turn back on itself.
    """
    if offset == 0.0:
        return path
    last = len(path.x) if path.lap_samples is None else path.lap_samples
    h, k = path.heading[:last], path.curvature[:last]
    shrink = 1.0 - offset * k
    if not np.all(shrink > 0):  # NaN (a standstill) included
        i = int(np.argmin(np.where(np.isnan(shrink), -np.inf, shrink)))
        raise ValueError(
            f"an offset of {offset:g} m reaches past the centre of the bend at s = "
            f"{path.s[i]:.1f} m (curvature {k[i]:.3g} 1/m, radius {1 / abs(k[i]):.3g} m)"
        )
    x = path.x[:last] - offset * np.sin(h)
    y = path.y[:last] + offset * np.cos(h)
    if path.lap_samples is not None:
        laps = (len(path.x) - 1) // path.lap_samples
        x = np.concatenate([np.tile(x, laps), x[:1]])
        y = np.concatenate([np.tile(y, laps), y[:1]])
    return ReferencePath(
        x, y, name=f"{path.name}+{offset:g}m", markings=path.markings,
        lap_samples=path.lap_samples,
    )  # fmt: skip


def _periodic_gradient(v: np.ndarray) -> np.ndarray:
    """Central differences of samples whose last is their first, across that seam too."""
    core = v[:-1]
    d = 0.5 * (np.roll(core, -1) - np.roll(core, 1))
    return np.append(d, d[0])


def lap_metrics(path: ReferencePath, pos_x: np.ndarray, pos_y: np.ndarray) -> dict[str, Any]:
    """A run's laps on a circuit, from its CG track.

    Args:
        path: a circuit (:attr:`ReferencePath.closed`).
        pos_x: (n,) the CG's world x per control step [m].
        pos_y: (n,) its y [m].

    Returns:
        ``laps``: the seams the CG crossed (an int; a start on the seam is not a crossing);
        ``lap_length`` [m]; ``lap_station``: the CG's last station within its lap [m] (None
        when no position is finite).
    """
    if not path.closed:
        raise ValueError("lap_metrics: the path is not a circuit")
    stations = path.track_stations(pos_x, pos_y)
    stations = stations[np.isfinite(stations)]
    if stations.size == 0:
        return {"laps": 0, "lap_length": path.lap_length, "lap_station": None}
    laps = int(path.lap_of(stations[-1])) - int(path.lap_of(stations[0]))
    return {
        "laps": laps,
        "lap_length": path.lap_length,
        "lap_station": float(path.wrap(stations[-1])),
    }


@ROADS.register("lane-change")
def lane_change(
    length: float = 30.0,
    shift: float = LANE_WIDTH,
    x_start: float = 25.0,
    total: float = 200.0,
    ds: float = 0.05,
) -> ReferencePath:
    """The paper's single lane change: straight, a raised-cosine shift, straight.

    Args:
        length: longitudinal length of the shift [m].
        shift: lateral shift, one lane width to the left by default [m].
        x_start: straight run before the shift [m].
        total: total path length along x [m]; long enough for the run.
        ds: sample spacing [m].
    """
    if not (length > 0 and total > x_start + length and ds > 0):
        raise ValueError("lane_change: need length > 0, total > x_start + length, ds > 0")
    x = np.arange(0.0, total + ds, ds)
    xi = np.clip((x - x_start) / length, 0.0, 1.0)
    y = 0.5 * shift * (1.0 - np.cos(np.pi * xi))
    return ReferencePath(x, y, name="lane-change")


def _raised_cosines(
    segments: list[tuple[float, float]], total: float, ds: float
) -> tuple[np.ndarray, np.ndarray]:
    """A centre line y(x) from 0, moving to each segment's y over its length by a raised cosine.

    Args:
        segments: (length [m], y at its end [m]) in order; y stays at the last after them.
        total: total path length along x [m].
        ds: sample spacing [m].
    """
    x = np.arange(0.0, total + ds, ds)
    y = np.zeros_like(x)
    x0 = y0 = 0.0
    for seg_len, y1 in segments:
        xi = np.clip((x - x0) / seg_len, 0.0, 1.0)
        mask = x >= x0
        y[mask] = (y0 + 0.5 * (y1 - y0) * (1.0 - np.cos(np.pi * xi)))[mask]
        x0 += seg_len
        y0 = y1
    return x, y


@ROADS.register("iso-dlc")
def iso_double_lane_change(total: float = 250.0, ds: float = 0.05) -> ReferencePath:
    """The ISO 3888-1 double lane change as a smooth centre line.

    Sections (ISO 3888-1:2018): entry lane 15 m, lateral offset section 30 m, side lane 25 m,
    offset back 25 m, exit lane 15 m; the side lane is offset by 1 m + the vehicle width
    (3.5 m is used, the lane centre of a 1.85 m wide vehicle set at 1.2·w + 0.25 m = 2.47 m
    lane and the offset at its centre). Transitions are raised cosines.

    Args:
        total: total path length along x [m].
        ds: sample spacing [m].
    """
    x_entry = 40.0  # straight run-up before the entry lane's end
    offset = 3.5
    segments = [(x_entry, 0.0), (30.0, offset), (25.0, offset), (25.0, 0.0)]
    x, y = _raised_cosines(segments, total, ds)
    return ReferencePath(x, y, name="iso-dlc")


@ROADS.register("iso-3888-2")
def iso_obstacle_avoidance(
    total: float = 250.0, ds: float = 0.05, vehicle_width: float = 1.85
) -> ReferencePath:
    """The ISO 3888-2 obstacle avoidance (severe lane change) as a smooth centre line.

    Sections (ISO 3888-2:2011): entry lane 12 m (width 1.1·w + 0.25 m), lateral offset
    13.5 m, side lane 11 m (width w + 1 m, its near edge 1 m beyond the entry lane's far edge),
    offset back 12.5 m, exit lane 12 m. The centre line moves between the lanes' centres,
    ½(1.1·w + 0.25) + 1 + ½(w + 1) = 3.57 m for w = 1.85 m, with raised-cosine transitions,
    after a straight run-up of 40 m.

    Args:
        total: total path length along x [m].
        ds: sample spacing [m].
        vehicle_width: the vehicle width w the lanes are set for [m].
    """
    offset = 0.5 * (1.1 * vehicle_width + 0.25) + 1.0 + 0.5 * (vehicle_width + 1.0)
    run_up = 40.0 + 12.0  # straight run-up, then the entry lane
    segments = [(run_up, 0.0), (13.5, offset), (11.0, offset), (12.5, 0.0)]
    x, y = _raised_cosines(segments, total, ds)
    return ReferencePath(x, y, name="iso-3888-2")


@ROADS.register("straight")
def straight(total: float = 200.0, ds: float = 0.05) -> ReferencePath:
    """A straight path along +x."""
    x = np.arange(0.0, total + ds, ds)
    return ReferencePath(x, np.zeros_like(x), name="straight")


# The shipped paths by name (the registry's built-ins).
PATHS = {kind: ROADS.member(kind) for kind in ROADS.builtins}


def make_path(name: str, **kwargs: float) -> ReferencePath:
    """A shipped path by name (:data:`PATHS`), its keyword arguments passed on."""
    if name not in PATHS:
        raise ValueError(f"path: unknown path {name!r}; allowed: {', '.join(PATHS)}")
    return PATHS[name](**kwargs)


def road_of(name: str, total: float, base: Path | None = None) -> ReferencePath:
    """The road ``name`` names, built for a run that needs ``total`` metres of it.

    Every road is made this way, the shipped ones as well as a user's: the function
    :data:`ROADS` resolves ``name`` to (a shipped name, ``package.module:function``,
    ``file.py:function`` or an entry point of ``testbed.roads``) is called as
    ``function(total=total)`` and must return a :class:`ReferencePath` at least ``total`` long
    (a circuit: any length, it is driven lap after lap).

    Args:
        name: the ``[road] path``.
        total: the length the run needs [m] (its distance, the start station and a margin).
        base: the directory a relative ``file.py`` is taken from (default: the working
            directory).

    Raises:
        BadInput: at key ``path``: a name that resolves to nothing callable, a function that
            raises, returns something else or a path too short.
    """
    make = ROADS.resolve(name, base)
    what = f"{getattr(make, '__qualname__', make)!s}(total={total:g})"
    try:
        path = make(total=total)
    except BadInput:
        raise
    except Exception as exc:
        text = " ".join(str(exc).split())
        raise BadInput(
            f"{name!r}: {what} raised {type(exc).__name__}" + (f": {text}" if text else ""),
            key=("path",),
        ) from None
    if not isinstance(path, ReferencePath):
        raise BadInput(
            f"{name!r}: {what} returned a {type(path).__name__}, not a "
            "testbed.plant.road.ReferencePath (docs/extending.md)",
            key=("path",),
        )
    if not path.closed and path.length < total * (1 - 1e-9):
        raise BadInput(
            f"{name!r}: {what} returned a path {path.length:.6g} m long; the run needs {total:g} m",
            key=("path",),
        )
    return path
