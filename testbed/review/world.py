"""What the world view draws besides the car: the road over the driven range, states on the path.

* :func:`road_scene` — the carriageways' surfaces, the median and verges (grass), solid edge
  lines and dashed lane lines (6 m dash, 9 m gap, as on a Chinese expressway), all taken from
  the path's own lane markings (:meth:`testbed.plant.road.ReferencePath.lane_markings`, so they
  follow the path) and kept only where the car drove (plus a look-ahead).
* :func:`state_pose` — a path-frame state (ψ_L, y_L) at a station placed in the world, the way
  the linear plant places its CG: the ghost cars at the delayed and predicted states.
* :func:`preview_points` — the preview point l_s ahead of the CG and its foot on the path: the
  segment between them is y_L.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from testbed.plant.road import ReferencePath

__all__ = [
    "DASH",
    "GAP",
    "RoadScene",
    "preview_points",
    "project_stations",
    "road_scene",
    "state_pose",
    "stations",
]

DASH, GAP = 6.0, 9.0  # [m] lane-line dash and gap
VERGE_WIDTH = 6.0  # [m] grass beyond each edge line
LOOK_AHEAD = 40.0  # [m] road drawn ahead of the last position
MARGIN = 15.0  # [m] road drawn behind the first position
_STEP = 1.0  # [m] resampling of the markings


@dataclass(frozen=True)
class RoadScene:
    """Road geometry over the driven range, in world coordinates (z = 0 is the road).

    Attributes:
        surfaces: ribbons (left (m, 2), right (m, 2)) of asphalt, one per carriageway.
        grass: ribbons of the median and the verges.
        solid: polylines (m, 2) of the edge lines.
        dashes: polylines (2…, 2) of the lane lines' dashes.
    """

    surfaces: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    grass: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    solid: list[np.ndarray] = field(default_factory=list)
    dashes: list[np.ndarray] = field(default_factory=list)


def _resample(line: np.ndarray, step: float = _STEP) -> tuple[np.ndarray, np.ndarray]:
    """A polyline resampled every ``step`` metres; returns (points (m, 2), arc length (m,))."""
    seg = np.hypot(*np.diff(line, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    keep = np.concatenate([[True], seg > 1e-9])
    line, s = line[keep], s[keep]
    grid = np.arange(0.0, s[-1] + 1e-9, step)
    return np.column_stack([np.interp(grid, s, line[:, 0]), np.interp(grid, s, line[:, 1])]), grid


def _near(points: np.ndarray, anchors: np.ndarray, radius: float) -> np.ndarray:
    """(m,) whether each point is within ``radius`` of an anchor."""
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(anchors).query(points, distance_upper_bound=radius)
    return np.isfinite(dist)


# A path's samples do not change after it is made: its tree is built once per path.
_TREES: weakref.WeakKeyDictionary[ReferencePath, Any] = weakref.WeakKeyDictionary()


def _path_tree(path: ReferencePath) -> Any:
    """The k-d tree of the path's samples (``scipy.spatial.cKDTree``)."""
    tree = _TREES.get(path)
    if tree is None:
        from scipy.spatial import cKDTree

        n = len(path.x) if path.lap_samples is None else path.lap_samples  # a circuit: a lap
        tree = _TREES[path] = cKDTree(np.column_stack([path.x[:n], path.y[:n]]))
    return tree


def project_stations(path: ReferencePath, points: np.ndarray) -> np.ndarray:
    """(n,) arc length of the projections of points (n, 2) on the path [m] (NaN if not finite).

    The nearest sample refined along its tangent, as :meth:`ReferencePath.project` does. On a
    circuit the stations are within the first lap (a place is the same on every lap).
    """
    points = np.asarray(points, dtype=float)
    out = np.full(len(points), np.nan)
    ok = np.all(np.isfinite(points), axis=1)
    if not np.any(ok):
        return out
    _, i = _path_tree(path).query(points[ok])
    h = path.heading[i]
    along = (points[ok, 0] - path.x[i]) * np.cos(h) + (points[ok, 1] - path.y[i]) * np.sin(h)
    out[ok] = np.clip(path.s[i] + along, 0.0, path.s[-1])
    return out


def _normals(line: np.ndarray) -> np.ndarray:
    t = np.gradient(line, axis=0)
    t /= np.maximum(np.hypot(t[:, 0], t[:, 1]), 1e-12)[:, None]
    return np.column_stack([-t[:, 1], t[:, 0]])


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [a, b) where ``mask`` is True."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def driven_anchors(path: ReferencePath, xy: np.ndarray) -> np.ndarray:
    """Points the drawn road must cover: the driven positions and the path ahead of the last.

    Args:
        path: the reference path.
        xy: (n, 2) driven CG positions [m] (non-finite rows ignored).
    """
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    if len(xy) == 0:
        xy = np.array([[path.x[0], path.y[0]]])
    s_start, s_end = project_stations(path, xy[[0, -1]])
    ahead = np.arange(s_end, min(s_end + LOOK_AHEAD, path.length), 2.0)
    behind = np.arange(max(s_start - MARGIN, 0.0), s_start, 2.0)
    extra = np.column_stack(
        [
            np.interp(np.r_[behind, ahead], path.s, path.x),
            np.interp(np.r_[behind, ahead], path.s, path.y),
        ]
    )
    decimated = xy[:: max(1, len(xy) // 400)]
    return np.vstack([decimated, extra, xy[-1:]])


def road_scene(path: ReferencePath, xy: np.ndarray, reach: float = 25.0) -> RoadScene:
    """The road near the driven positions (within ``reach`` metres of them, laterally).

    Args:
        path: the reference path (its lane markings are drawn).
        xy: (n, 2) driven CG positions [m].
        reach: how far from the driven positions (and the path ahead) the road is drawn [m].
    """
    anchors = driven_anchors(path, xy)
    markings = path.lane_markings()
    scene = RoadScene()
    clipped: dict[str, np.ndarray] = {}
    lines = {k: _resample(np.asarray(line, dtype=float)) for k, line in sorted(markings.items())}
    # One query of every marking's points: the anchors' tree is built once.
    every = _near(np.vstack([pts for pts, _ in lines.values()]), anchors, reach)
    ends = np.cumsum([len(pts) for pts, _ in lines.values()])
    for (key, (pts, s)), near in zip(lines.items(), np.split(every, ends[:-1]), strict=True):
        for a, b in _runs(near):
            if b - a < 2:
                continue
            part, part_s = pts[a:b], s[a:b]
            if "/edge_" in key:
                scene.solid.append(part)
            else:
                on = np.mod(part_s, DASH + GAP) < DASH
                for c, d in _runs(on):
                    if d - c >= 2:
                        scene.dashes.append(part[c:d])
            clipped.setdefault(key, part)
    # Surfaces between each carriageway's edge lines; grass beyond them and in the median.
    edges = {k: v for k, v in clipped.items() if "/edge_" in k}
    for side in ("right", "left"):
        pair = sorted(k for k in edges if k.startswith(f"{side}/"))
        if len(pair) == 2:
            scene.surfaces.append(_paired(edges[pair[0]], edges[pair[1]]))
    inner = [edges.get("right/edge_0"), edges.get("left/edge_0")]
    if all(e is not None for e in inner):
        scene.grass.append(_paired(inner[0], inner[1]))
    for key in ("right/edge_4", "left/edge_4"):
        edge = edges.get(key)
        if edge is None or len(edge) < 2:
            continue
        normal = _normals(edge)
        # Outward: away from the other carriageway's edge (the road's centre).
        centre = np.mean([e.mean(axis=0) for e in edges.values()], axis=0)
        sign = 1.0 if np.dot(edge.mean(axis=0) - centre, normal.mean(axis=0)) > 0 else -1.0
        scene.grass.append((edge, edge + sign * VERGE_WIDTH * normal))
    return scene


def _paired(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two polylines resampled to the same number of points, for a ribbon between them."""
    m = max(len(a), len(b), 2)

    def resample(line: np.ndarray) -> np.ndarray:
        s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(line, axis=0).T))])
        grid = np.linspace(0.0, s[-1], m)
        return np.column_stack([np.interp(grid, s, line[:, 0]), np.interp(grid, s, line[:, 1])])

    return resample(a), resample(b)


def ribbon_mesh(left: np.ndarray, right: np.ndarray, z: float) -> tuple[np.ndarray, np.ndarray]:
    """Triangles of the ribbon between two polylines of equal length m: (2m, 3), (2(m−1), 3)."""
    m = len(left)
    vertices = np.vstack(
        [np.column_stack([left, np.full(m, z)]), np.column_stack([right, np.full(m, z)])]
    )
    i = np.arange(m - 1)
    tris = np.vstack(
        [np.column_stack([i, i + 1, m + i]), np.column_stack([i + 1, m + i + 1, m + i])]
    )
    return vertices, tris.astype(np.uint32)


def stations(path: ReferencePath, xy: np.ndarray) -> np.ndarray:
    """(n,) arc length of each CG position's projection on the path [m] (NaN where not finite)."""
    return project_stations(path, xy)


def state_pose(
    path: ReferencePath, s: np.ndarray, psi_l: np.ndarray, y_l: np.ndarray, preview: float
) -> tuple[np.ndarray, np.ndarray]:
    """World CG positions and yaw of path-frame states, as the linear plant places its CG.

    The CG is ``y_L − l_s sin ψ_L`` to the left of the path at the station ``s``, headed
    ``ψ_L`` off the path's heading there.

    Args:
        path: the reference path.
        s: (n,) stations [m].
        psi_l: (n,) heading errors ψ_L [rad].
        y_l: (n,) preview offsets y_L [m].
        preview: the preview distance l_s [m].

    Returns:
        (n, 2) positions [m], (n,) yaw [rad].
    """
    heading = np.interp(s, path.s, path.heading)
    lateral = y_l - preview * np.sin(psi_l)
    x = np.interp(s, path.s, path.x) - lateral * np.sin(heading)
    y = np.interp(s, path.s, path.y) + lateral * np.cos(heading)
    return np.column_stack([x, y]), heading + psi_l


def preview_points(
    path: ReferencePath, xy: np.ndarray, yaw: np.ndarray, preview: float
) -> tuple[np.ndarray, np.ndarray]:
    """The preview point l_s ahead of each CG, and its foot on the path: (n, 2), (n, 2)."""
    point = xy + preview * np.column_stack([np.cos(yaw), np.sin(yaw)])
    s = project_stations(path, point)
    foot = np.column_stack([np.interp(s, path.s, path.x), np.interp(s, path.s, path.y)])
    foot[~np.isfinite(s)] = np.nan
    return point, foot
