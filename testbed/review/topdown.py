"""The recording's top-down (bird's-eye) map: the road, the reference, the driven path and the car.

Everything is in metres on the ground plane, at true scale, under the entity ``map``:

* ``map/road/asphalt`` — each carriageway as a line as wide as it is; ``map/road/edges`` and
  ``map/road/lanes`` the edge and lane lines (static, the driven range only, as in the 3-D view);
* ``map/grid`` — grid lines every 5, 10, 20, 50 or 100 m with their coordinates as labels
  (a 2-D view has no axes of its own);
* ``map/reference`` — the path; ``map/path`` — the driven CG path, the whole run (static);
* ``map/car`` — the body's footprint (length × width, rotated by the yaw) at every step, and
  ``map/preview`` — the preview point and the arrow y_L from it to the path;
* ``map/ghost/{delayed,predicted}`` — the footprints at the delayed and predicted states, from
  the first step each exists at (never before: a ghost appears only once its state does).

Of several cars (:class:`MapCar` each) the road, grid and reference are drawn once and each
car's path, footprint, ghosts and preview under ``map/cars/<label>``, the path and footprint in
its identity colour and named; one car is as above.

Rerun's 2-D views draw y downwards, as images; the map is logged with y negated so that it reads
as a map (north up, left on the left), and the grid's labels give the true y.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rerun as rr

from testbed.review.palette import GHOST_ALPHA, MEANINGS, WORLD_COLORS

__all__ = [
    "GRID_STEPS",
    "MAP_ENTITIES",
    "MapCar",
    "footprints",
    "grid_step",
    "label_row",
    "log_map",
    "map_bounds",
]

GRID_STEPS = (5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0)  # [m] candidate grid spacings
MAP_ENTITIES = ("map/road/**", "map/grid", "map/reference", "map/path", "map/car", "map/preview/**")
_MARGIN = 8.0  # [m] around the driven range in the view's bounds
_GRID_COLOR = (70, 76, 84)
# The grid labels: 4.5:1 or more on the world background and on the asphalt.
_LABEL_COLOR = (190, 196, 204)


def _flip(xy: np.ndarray) -> np.ndarray:
    """Map (x, y) [m] → the 2-D view's (x, −y)."""
    out = np.array(xy, dtype=np.float32, copy=True)
    out[..., 1] *= -1.0
    return out


def footprints(
    xy: np.ndarray, yaw: np.ndarray, length: float, width: float, ahead: float
) -> np.ndarray:
    """Closed outlines of the body at each pose: (n, 5, 2) [m].

    Args:
        xy: (n, 2) CG positions [m].
        yaw: (n,) headings [rad].
        length: body length [m].
        width: body width [m].
        ahead: how far the body's centre is ahead of the CG [m].
    """
    hx, hy = length / 2, width / 2
    corners = np.array([[hx, hy], [hx, -hy], [-hx, -hy], [-hx, hy], [hx, hy]])
    corners[:, 0] += ahead
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    x = xy[:, None, 0] + c * corners[None, :, 0] - s * corners[None, :, 1]
    y = xy[:, None, 1] + s * corners[None, :, 0] + c * corners[None, :, 1]
    return np.stack([x, y], axis=-1)


def grid_step(extent: float) -> float:
    """The grid spacing [m] that puts at most about 10 lines across ``extent`` [m]."""
    for step in GRID_STEPS:
        if extent / step <= 10:
            return step
    return GRID_STEPS[-1]


def label_row(scene: Any, xy: np.ndarray) -> float | None:
    """The y [m] of the grid's x labels: 2 m below the road's lowest line, off every marking.

    Args:
        scene: the road over the driven range (:class:`testbed.review.world.RoadScene`).
        xy: (n, 2) driven CG positions [m].

    Returns:
        The y, or None when the scene has no lines (the labels then go along the bounds'
        bottom).
    """
    lines = [p for p in (*scene.solid, *scene.dashes) if len(p)]
    points = np.vstack(lines) if lines else np.zeros((0, 2))
    points = points[np.all(np.isfinite(points), axis=1)]
    ok = xy[np.all(np.isfinite(xy), axis=1)]
    if len(points) == 0 or len(ok) == 0:
        return None
    return float(min(points[:, 1].min(), ok[:, 1].min())) - 2.0


def map_bounds(
    xy: np.ndarray, labels_at: float | None = None
) -> tuple[tuple[float, float], tuple[float, float]]:
    """The view's x and y ranges (in its flipped coordinates) around the driven positions.

    Args:
        xy: (n, 2) driven CG positions [m].
        labels_at: the y [m] of the x labels (:func:`label_row`), kept in view when given.
    """
    ok = xy[np.all(np.isfinite(xy), axis=1)]
    if len(ok) == 0:
        return (-10.0, 10.0), (-10.0, 10.0)
    lo, hi = ok.min(axis=0) - _MARGIN, ok.max(axis=0) + _MARGIN
    if labels_at is not None:
        lo[1] = min(lo[1], labels_at - 4.0)  # the label is drawn under its point
    return (float(lo[0]), float(hi[0])), (float(-hi[1]), float(-lo[1]))


def _grid(rec: rr.RecordingStream, xy: np.ndarray, labels_at: float | None) -> None:
    (x0, x1), (fy0, fy1) = map_bounds(xy, labels_at)
    y0, y1 = -fy1, -fy0
    step = grid_step(max(x1 - x0, y1 - y0))
    xs = np.arange(np.ceil(x0 / step) * step, x1 + 1e-9, step)
    ys = np.arange(np.ceil(y0 / step) * step, y1 + 1e-9, step)
    lines = [np.array([[x, y0], [x, y1]]) for x in xs] + [np.array([[x0, y], [x1, y]]) for y in ys]
    if not lines:
        return
    rec.log(
        "map/grid",
        rr.LineStrips2D([_flip(p) for p in lines], colors=_GRID_COLOR, radii=-0.5, draw_order=1),
        static=True,
    )
    # The x labels in a row below the road (where no marking runs through them), the y labels
    # along the left, far enough in that they are not cut at the view's edge.
    row = y0 + 0.03 * (y1 - y0) if labels_at is None else labels_at
    at = [(x, row) for x in xs] + [(x0 + 0.05 * (x1 - x0), y) for y in ys]
    labels = [f"x {x + 0.0:g} m" for x in xs] + [f"y {y + 0.0:g} m" for y in ys]
    rec.log(
        "map/grid/labels",
        rr.Points2D(_flip(np.array(at)), radii=-1.0, colors=_LABEL_COLOR, labels=labels,
                    show_labels=True, draw_order=9),
        static=True,
    )  # fmt: skip


@dataclass
class MapCar:
    """What the map draws of one car.

    Attributes:
        xy: (n, 2) CG positions of the steps with a finite pose [m].
        yaw: (n,) their yaw [rad].
        ok_index: the time columns of those steps (None: no finite pose, nothing drawn).
        body: (length, width, how far the body's centre is ahead of the CG) [m].
        colour: the car's identity colour; None for the one car of a run (the meaning
            ``actual``).
        label: the car's name, on its path and footprint ("" for the one car of a run).
        root: the entity its parts go under: ``map`` for one car, ``map/cars/<label>`` else.
        ghosts: kind → (time columns, positions (m, 2), yaw (m,)), from the first step each
            ghost's state exists at.
        preview: (time columns, preview points (k, 2), their feet on the path (k, 2)).
        path_label: whether the path carries its name (a fleet's many names would cover the
            road; its footprint's label names the car).
    """

    xy: np.ndarray
    yaw: np.ndarray
    ok_index: list[Any] | None
    body: tuple[float, float, float]
    colour: tuple[int, int, int] | None = None
    label: str = ""
    root: str = "map"
    ghosts: dict[str, tuple[list[Any], np.ndarray, np.ndarray]] = field(default_factory=dict)
    preview: tuple[list[Any], np.ndarray, np.ndarray] | None = None
    path_label: bool = True


def log_map(
    rec: rr.RecordingStream, *, scene: Any, reference: np.ndarray | None, cars: list[MapCar]
) -> None:
    """Log the top-down map: the road, the grid and the reference once, then every car.

    Args:
        rec: the recording.
        scene: the road over the driven range (:class:`testbed.review.world.RoadScene`).
        reference: (m, 2) the reference path over the driven range [m], None when not drawn.
        cars: the cars (one for a run's recording), each under its :attr:`MapCar.root`.
    """
    if scene.surfaces:
        centres = [(a + b) / 2 for a, b in scene.surfaces]
        widths = [float(np.median(np.hypot(*(a - b).T))) for a, b in scene.surfaces]
        rec.log(
            "map/road/asphalt",
            rr.LineStrips2D([_flip(c) for c in centres], radii=[w / 2 for w in widths],
                            colors=WORLD_COLORS["asphalt"], draw_order=2),
            static=True,
        )  # fmt: skip
    for name, lines, radius in (("edges", scene.solid, 0.1), ("lanes", scene.dashes, 0.075)):
        if lines:
            rec.log(
                f"map/road/{name}",
                rr.LineStrips2D([_flip(p) for p in lines], colors=WORLD_COLORS["marking"],
                                radii=radius, draw_order=3),
                static=True,
            )  # fmt: skip
    xy_all = np.vstack([car.xy for car in cars]) if cars else np.zeros((0, 2))
    _grid(rec, xy_all, label_row(scene, xy_all))
    if reference is not None and len(reference) >= 2:
        rec.log(
            "map/reference",
            rr.LineStrips2D([_flip(reference)], colors=MEANINGS["reference"], radii=-1.5,
                            labels=["reference"], draw_order=4),
            static=True,
        )  # fmt: skip
    for car in cars:
        if car.ok_index is not None and len(car.xy):
            _log_car(rec, car)


def _log_car(rec: rr.RecordingStream, car: MapCar) -> None:
    """One car's path, ghosts, footprint and preview under ``car.root``."""
    root, xy, yaw, ok_index = car.root, car.xy, car.yaw, car.ok_index
    colour = car.colour or MEANINGS["actual"]
    named = f", {car.label}" if car.label else ""
    labels = {"labels": [f"driven path{named}"]} if car.path_label else {}
    rec.log(
        f"{root}/path",
        rr.LineStrips2D([_flip(xy)], colors=colour, radii=-1.5, draw_order=5, **labels),
        static=True,
    )
    length, width, ahead = car.body
    for kind, (index, pos, gyaw) in car.ghosts.items():
        rec.send_columns(
            f"{root}/ghost/{kind}",
            indexes=index,
            columns=rr.LineStrips2D.columns(
                strips=_flip(footprints(pos, gyaw, length, width, ahead))
            ),
        )
        rec.log(
            f"{root}/ghost/{kind}",
            rr.LineStrips2D.from_fields(colors=(*MEANINGS[kind], max(GHOST_ALPHA, 160)),
                                        radii=0.12, draw_order=6),
            static=True,
        )  # fmt: skip
    rec.send_columns(
        f"{root}/car",
        indexes=ok_index,
        columns=rr.LineStrips2D.columns(strips=_flip(footprints(xy, yaw, length, width, ahead))),
    )
    fields: dict[str, Any] = {"labels": [car.label]} if car.label else {}
    rec.log(
        f"{root}/car",
        rr.LineStrips2D.from_fields(colors=colour, radii=0.18, draw_order=7, **fields),
        static=True,
    )
    if car.preview is not None:
        index, point, foot = car.preview
        rec.send_columns(
            f"{root}/preview/y_L",
            indexes=index,
            columns=rr.Arrows2D.columns(origins=_flip(point), vectors=_flip(foot - point)),
        )
        rec.log(
            f"{root}/preview/y_L",
            rr.Arrows2D.from_fields(colors=MEANINGS["preview"], radii=0.1, draw_order=8),
            static=True,
        )
        rec.send_columns(
            f"{root}/preview/point",
            indexes=index,
            columns=rr.Points2D.columns(positions=_flip(point)),
        )
        rec.log(
            f"{root}/preview/point",
            rr.Points2D.from_fields(colors=MEANINGS["preview"], radii=0.3, draw_order=8),
            static=True,
        )
