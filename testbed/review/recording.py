"""A run's Rerun recording (``.rrd``), written after the run from its RunLog.

Everything is logged columnar (``send_columns``), one call per entity, so a run of a few
hundred steps records in a fraction of a second and never needs a viewer. Two timelines:
``step`` (sequence, the control step) and ``sim_time`` (duration [s]).

Entities (paths without the leading ``/`` that Rerun adds):

* ``world/road/*`` — the road over the driven range (asphalt, grass, edge and lane lines;
  static); ``world/reference`` — the reference path (static); ``world/trajectory`` — the
  driven CG path up to each step;
* ``world/car/<body>`` — the SUV's visual geoms, each body posed per step;
  ``world/ghost/{delayed,predicted}`` — the car at the delayed and predicted states, from the
  first step each exists at; ``world/preview/*`` — the preview point and y_L;
* ``map/**`` — the top-down map in metres (:mod:`testbed.review.topdown`);
* several cars on one road (a fleet; :func:`_log_world` takes a list): the road and the
  reference once, each car's own entities under ``world/cars/<label>/…`` and
  ``map/cars/<label>/…``, its trail, path and footprint in its identity colour
  (:mod:`testbed.review.identities`) and named; a run's one car is as above;
* ``states/<s>/{actual,delayed,predicted}`` for ``s`` in β, r, ψ_L, y_L — on the actuator's
  time line as the paper's Fig. 7: at step ``j`` the true state, the delayed measurement the
  command applied at ``j`` was computed from (the ``meas_*`` row of ``cmd_stamp[j]``), and the
  prediction made for this instant (the ``pred_*`` row ``k`` with ``cmd_applied_step[k] == j``);
  ``states/{y_L,psi_L}/reference`` (zero: both are errors to the path);
* ``controller/<s>/{delayed,predicted}`` — the same on the controller's time line (row ``k``
  as the controller saw and predicted it at step ``k``);
* ``delays/d_O``, ``delays/d_I`` [steps] (points); ``steering/u_cmd``, ``steering/u_applied``,
  ``steering/steer`` [rad];
* ``telemetry/<name>`` — each telemetry value a controller publishes (the timeseries column
  ``tel_<name>``), on the controller's time line;
* ``delays/{d_O,d_I}/bounds`` — the told bounds h1, h2 as lines on each delay's plot;
* ``run/info`` — the run panel (Markdown: what the run is in its first block of at most 12
  lines, then every metric, the gains, the settings; :mod:`testbed.review.panel`);
  ``events`` — a text log with the
  divergence, any plant warning and a failure at their steps, and ``states/y_L/events``, a
  marker on the y_L plot at the same steps.

Colours are one per meaning (:mod:`testbed.review.palette`). The default blueprint
(:func:`blueprint_layout`) has the side panels collapsed, every time axis linked, time in
seconds, every plot's legend visible with its series named by meaning and unit, y ranges over
all of a plot's series, and a large y_L plot.

A series with no finite value (β of a 3-state controller's prediction, say) is not logged,
and the default blueprint shows only what was logged (:func:`blueprint_layout`). Reading back:
:func:`read_recording_summary` (rows per entity) and :func:`read_blueprint_contents` (what the
file's blueprint shows); :func:`spawn_viewer` opens a file.

Determinism: the recording id and name derive from the run's metadata, no recording
properties with wall-clock start times are sent, and the blueprint's view and container ids
derive from their names. Rerun still stamps every row and chunk with a time-based id (TUID)
and gives the blueprint store a random id, so two files of one RunLog are identical in
content (``rerun rrd compare`` passes) but not byte for byte.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import shutil
import subprocess
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from testbed.outputs import write_file
from testbed.params import VehicleParams, load_vehicle
from testbed.plant.lateral_model import STATE_NAMES_4
from testbed.plant.road import ReferencePath
from testbed.review.car import car_geometry, car_poses
from testbed.review.identities import identity_color
from testbed.review.palette import GHOST_ALPHA, MEANINGS, WORLD_BACKGROUND, WORLD_COLORS
from testbed.review.panel import Event, run_events, run_panel_markdown
from testbed.review.topdown import MapCar, label_row, log_map, map_bounds
from testbed.review.world import (
    RoadScene,
    driven_anchors,
    preview_points,
    ribbon_mesh,
    road_scene,
    state_pose,
    stations,
)
from testbed.sim.recorder import RunLog, column_names
from testbed.sim.recorder import column as declared_column

__all__ = [
    "REQUIRED_COLUMNS",
    "SERIES_COLORS",
    "STATE_LABELS",
    "blueprint_layout",
    "deterministic_batcher",
    "ghost_poses",
    "read_blueprint_contents",
    "read_blueprint_views",
    "read_recording_summary",
    "read_series_colors",
    "read_series_names",
    "recording_id",
    "rest_geoms",
    "spawn_viewer",
    "time_axis",
    "write_recording",
]

_SYMBOLS = {"beta": "β", "r": "r", "psi_L": "ψ_L", "y_L": "y_L"}
# Each state's symbol and unit (the unit as the recorder declares it).
STATE_SYMBOLS = {s: (_SYMBOLS[s], declared_column(s).unit) for s in STATE_NAMES_4}
STATE_LABELS = {s: f"{symbol} [{unit}]" for s, (symbol, unit) in STATE_SYMBOLS.items()}
# Entity leaf → (colour meaning, legend name; a state's series add its symbol and unit).
SERIES_STYLE: dict[str, tuple[str, str]] = {
    "actual": ("actual", "actual"),
    "delayed": ("delayed", "delayed"),
    "predicted": ("predicted", "predicted"),
    "reference": ("reference", "reference"),
    "events": ("event", "event"),
    "d_O": ("d_O", "d^O [steps]"),
    "d_I": ("d_I", "d^I [steps]"),
    "bounds": ("bound", "told bound"),
    "u_cmd": ("command", "u command [rad]"),
    "u_applied": ("applied", "u applied [rad]"),
    "steer": ("actual", "δ actual, road wheels [rad]"),
}
# The delay plots: delay → (title, the told bounds' names: one, so one legend entry).
DELAY_VIEWS = {
    "d_O": ("Delays: d^O, uplink [steps]", ("h1^O, h2^O told [steps]",) * 2),
    "d_I": ("Delays: d^I, downlink [steps]", ("h1^I, h2^I told [steps]",) * 2),
}
SERIES_COLORS = {leaf: MEANINGS[meaning] for leaf, (meaning, _) in SERIES_STYLE.items()}
# The recorder's columns the recording reads (a name the recorder does not declare fails here).
REQUIRED_COLUMNS = column_names(
    (
        "step",
        "time",
        *STATE_NAMES_4,
        *(f"meas_{s}" for s in STATE_NAMES_4),
        *(f"pred_{s}" for s in STATE_NAMES_4),
        "d_O",
        "d_I",
        "u_cmd",
        "u_applied",
        "steer",
        "cmd_stamp",
        "cmd_applied_step",
        "pos_x",
        "pos_y",
        "yaw",
    )
)
# A fixed namespace so that blueprint ids are the same on every machine and run.
_ID_NAMESPACE = uuid.UUID("5b0f6a52-43d1-4c1e-9a8e-7d5a2b1c9e30")


def recording_id(runlog: RunLog, application_id: str = "testbed") -> str:
    """A recording id that is a function of the run's metadata only.

    Args:
        runlog: the run.
        application_id: the Rerun application id.

    Returns:
        ``<controller>-seed<seed>-<12 hex digits of the metadata's SHA-256>``.
    """
    meta = runlog.meta
    canonical = json.dumps(
        {"application_id": application_id, **meta}, sort_keys=True, default=str
    ).encode()
    digest = hashlib.sha256(canonical).hexdigest()[:12]
    controller = str(meta.get("controller", "run"))
    return f"{controller}-seed{meta.get('seed', 0)}-{digest}"


class _Run:
    """A RunLog's columns as NumPy arrays, each read from the frame once.

    Selecting columns of a DataFrame costs far more than the arithmetic done on them here.
    """

    def __init__(self, runlog: RunLog) -> None:
        df = runlog.frame
        self.meta = runlog.meta
        self.n = len(df)
        self.columns = list(df.columns)
        self._arrays = {c: df[c].to_numpy() for c in self.columns}
        self.xy = np.column_stack([self.f("pos_x"), self.f("pos_y")])
        self.yaw = self.f("yaw")
        self._ghosts: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None

    def f(self, column: str) -> np.ndarray:
        """A column as float64."""
        return self._arrays[column].astype(float, copy=False)

    def i(self, column: str) -> np.ndarray:
        """A column as int64."""
        return self._arrays[column].astype(np.int64, copy=False)


def _series(step: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop non-finite samples; keep the steps in increasing order."""
    keep = np.isfinite(values)
    order = np.argsort(step[keep], kind="stable")
    return step[keep][order], values[keep][order]


def _scalar_series(run: _Run, events: list[Event]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every scalar entity → (steps (n,), values (n,)), only those with a finite sample."""
    n = run.n
    step = np.arange(n, dtype=np.int64)
    cmd_stamp = run.i("cmd_stamp")
    applied_at = run.i("cmd_applied_step")
    used = (cmd_stamp >= 0) & (cmd_stamp < n)
    reached = (applied_at >= 0) & (applied_at < n)
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    ends = np.unique(np.array([0, n - 1], dtype=np.int64))
    for s in STATE_NAMES_4:
        actual = run.f(s)
        meas = run.f(f"meas_{s}")
        pred = run.f(f"pred_{s}")
        out[f"states/{s}/actual"] = _series(step, actual)
        out[f"states/{s}/delayed"] = _series(step[used], meas[cmd_stamp[used]])
        out[f"states/{s}/predicted"] = _series(applied_at[reached], pred[reached])
        out[f"controller/{s}/delayed"] = _series(step, meas)
        out[f"controller/{s}/predicted"] = _series(step, pred)
        if s in ("y_L", "psi_L"):
            # Offset and heading are errors to the path: the reference is zero.
            out[f"states/{s}/reference"] = (ends, np.zeros(len(ends)))
    if events:
        y = run.f("y_L")
        ev = np.array(sorted({e.step for e in events}), dtype=np.int64)
        values = np.where(np.isfinite(y[ev]), y[ev], 0.0)
        out["states/y_L/events"] = (ev, values)
    for name, key in (("d_O", "told_output_bounds"), ("d_I", "told_input_bounds")):
        d = run.f(name)
        out[f"delays/{name}/{name}"] = _series(step, np.where(d >= 0, d, np.nan))
        bounds = _told_bounds(run.meta, key)
        if bounds is not None:
            # Two instances per row (h1, h2): lines from the first step to the last.
            out[f"delays/{name}/bounds"] = (ends, np.tile(np.array(bounds), (len(ends), 1)))
    for name in ("u_cmd", "u_applied", "steer"):
        out[f"steering/{name}"] = _series(step, run.f(name))
    for column in run.columns:
        if column.startswith("tel_"):
            out[f"telemetry/{column[4:]}"] = _series(step, run.f(column))
    return {k: v for k, v in out.items() if len(v[0]) > 0}


def _told_bounds(meta: dict[str, Any], key: str) -> tuple[float, float] | None:
    """The delay bounds [steps] the controller was told (``told_output_bounds``, …), if known."""
    value = meta.get(key)
    try:
        low, high = (float(v) for v in value)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        return None
    return (low, high) if np.isfinite(low) and np.isfinite(high) else None


def _view_id(name: str) -> uuid.UUID:
    return uuid.uuid5(_ID_NAMESPACE, name)


def _with_id(part: Any, name: str) -> Any:
    # Blueprint parts get a random uuid4 on construction; a name-derived one keeps the
    # blueprint's content the same from one file to the next.
    part.id = _view_id(name)
    return part


# Every plot has its legend, naming each series by meaning and unit; in a corner the data
# seldom reach (a run starts off the path, at the top left of its y_L plot).
_LEGEND = rrb.PlotLegend(corner=rrb.Corner2D.RightTop, visible=True)
RUN_PANEL = "Run"
EVENTS_VIEW = "Events"
WORLD_VIEW = "World"
TOP_VIEW = "Top-down [m]"
MAIN_PLOT = f"Actuator time: {STATE_LABELS['y_L']}"
STEERING_VIEW = "Steering [rad]"
ACTUATOR_TAB = "Actuator time"
SIGNALS_TAB = "Delays and steering"


def time_axis(duration: float) -> Any:
    """The time axis of every plot: the whole run on ``sim_time`` [s], linked to the others.

    Args:
        duration: the run's last time [s].
    """
    return rrb.TimeAxis(
        link=rrb.components.LinkAxis.LinkToGlobal,
        view_range=rrb.TimeRange(
            start=rrb.TimeRangeBoundary.absolute(seconds=0.0),
            end=rrb.TimeRangeBoundary.absolute(seconds=max(duration, 1e-3)),
        ),
    )


def _time_series_view(
    title: str, contents: list[str], axis: Any, y_range: tuple[float, float] | None = None
) -> Any:
    # The y axis spans the view's series with headroom (:func:`_y_ranges`).
    axis_y = rrb.ScalarAxis(range=y_range) if y_range is not None else None
    return _with_id(
        rrb.TimeSeriesView(
            name=title,
            origin="/",
            contents=contents,
            axis_x=axis,
            axis_y=axis_y,
            plot_legend=_LEGEND,
        ),
        title,
    )


CAR_ENTITY = "/world/car/chassis/boxes"


def _world_view(contents: list[str], start: tuple[float, float, float]) -> Any:
    # The eye follows the car (Rerun keeps the eye's offset to the tracked entity), starting
    # behind, to the left of and well above it, so that a lane change is seen from the side
    # rather than end-on.
    x, y, yaw = start
    eye = rrb.EyeControls3D(
        kind=rrb.Eye3DKind.Orbital,
        position=(
            x - 11.0 * np.cos(yaw) - 9.0 * np.sin(yaw),
            y - 11.0 * np.sin(yaw) + 9.0 * np.cos(yaw),
            9.0,
        ),
        look_target=(x, y, 0.8),
        eye_up=(0.0, 0.0, 1.0),
        tracking_entity=CAR_ENTITY,
    )
    view = rrb.Spatial3DView(
        name=WORLD_VIEW,
        origin="world",
        contents=contents,
        eye_controls=eye,
        background=rrb.Background(kind="SolidColor", color=WORLD_BACKGROUND),
        line_grid=rrb.LineGrid3D(visible=False),
    )
    return _with_id(view, WORLD_VIEW)


def _blueprint(
    layout: dict[str, list[str]],
    duration: float,
    start: tuple[float, float, float],
    ranges: dict[str, tuple[float, float]] | None = None,
    bounds_2d: tuple[tuple[float, float], tuple[float, float]] = ((-10, 10), (-10, 10)),
) -> rrb.Blueprint:
    """The default blueprint.

    Left: the world (large), the run panel and the events under it. Right, in tabs: the
    actuator's time line with a large y_L plot above the other states; the delays (d^O and
    d^I apart, with their told bounds) and the steering; the controller's time line. Side
    panels collapsed, time axes linked.
    """
    views: dict[str, Any] = {}
    axis = time_axis(duration)  # the same for every plot: built once
    for title, contents in layout.items():
        if title == WORLD_VIEW:
            views[title] = _world_view(contents, start)
        elif title == TOP_VIEW:
            x_range, y_range = bounds_2d
            view = rrb.Spatial2DView(
                name=title,
                origin="/",
                contents=contents,
                background=WORLD_BACKGROUND,
                visual_bounds=rrb.VisualBounds2D(x_range=x_range, y_range=y_range),
            )
            views[title] = _with_id(view, title)
        elif title == RUN_PANEL:
            views[title] = _with_id(
                rrb.TextDocumentView(name=title, origin="/", contents=contents), title
            )
        elif title == EVENTS_VIEW:
            # The time and the message: the entity path column said only "/eve…".
            columns = rrb.archetypes.TextLogColumns(
                timeline_columns=[
                    rrb.encodings.TimelineColumn("sim_time"),
                    rrb.encodings.TimelineColumn("step", visible=False),
                ],
                text_log_columns=[
                    rrb.encodings.TextLogColumn(kind, visible=kind.name != "EntityPath")
                    for kind in rrb.encodings.TextLogColumnKind
                ],
            )
            views[title] = _with_id(
                rrb.TextLogView(name=title, origin="/", contents=contents, columns=columns), title
            )
        else:
            views[title] = _time_series_view(title, contents, axis, (ranges or {}).get(title))
    left_parts = [views[t] for t in (WORLD_VIEW, TOP_VIEW, RUN_PANEL, EVENTS_VIEW) if t in views]
    left_shares = [4, 3, 4, 2][: len(left_parts)]
    left = _with_id(rrb.Vertical(*left_parts, row_shares=left_shares), "left")
    actuator = [v for t, v in views.items() if t.startswith("Actuator time") and t != MAIN_PLOT]
    controller = [v for t, v in views.items() if t.startswith("Controller time")]
    signals = [v for t, v in views.items() if t.startswith(("Delays", "Steering", "Telemetry"))]
    tabs = []
    if MAIN_PLOT in views or actuator:
        parts: list[Any] = [views[MAIN_PLOT]] if MAIN_PLOT in views else []
        if actuator:
            parts.append(_with_id(rrb.Grid(*actuator, grid_columns=3), "grid:actuator"))
        tab = rrb.Vertical(*parts, row_shares=[1, 1][: len(parts)], name=ACTUATOR_TAB)
        tabs.append(_with_id(tab, "tab:actuator"))
    if signals:
        tabs.append(_with_id(rrb.Vertical(*signals, name=SIGNALS_TAB), "tab:signals"))
    if controller:
        tabs.append(_with_id(rrb.Grid(*controller, name="Controller time"), "tab:controller"))
    right = _with_id(rrb.Tabs(*tabs), "tabs") if tabs else None
    parts = [left] + ([right] if right is not None else [])
    root = _with_id(rrb.Horizontal(*parts, column_shares=[2, 3][: len(parts)]), "root")
    return rrb.Blueprint(
        root,
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        # Opened, the run is shown whole: the cursor at its end, time in seconds (the step time
        # line is one click away).
        rrb.TimePanel(state="collapsed", timeline="sim_time", play_state="following"),
    )


def blueprint_layout(runlog: RunLog, metrics: dict[str, Any] | None = None) -> dict[str, list[str]]:
    """What the default blueprint shows: view title → entity paths (without leading ``/``).

    Args:
        runlog: the run.
        metrics: the run's metrics (a failure recorded there is an event).

    Returns:
        ``World``, ``Run`` (the run panel), ``Events`` (when the run has any), one view per
        state on each time line, ``Delays [steps]`` and ``Steering [rad]``; a view is left out
        when none of its series has a finite sample.
    """
    run = _Run(runlog)
    events = run_events(run.meta, run.n, metrics)
    return _layout(run, events, _scalar_series(run, events))


def _layout(
    run: _Run, events: list[Event], series: dict[str, tuple[np.ndarray, np.ndarray]]
) -> dict[str, list[str]]:
    """:func:`blueprint_layout` of a run whose events and scalar series are known."""
    logged = set(series)
    layout: dict[str, list[str]] = {
        WORLD_VIEW: _world_entities(run),
        TOP_VIEW: _map_entities(run),
        RUN_PANEL: ["run/info"],
    }
    if events:
        layout[EVENTS_VIEW] = ["events"]
    for s in ("y_L", "psi_L", "r", "beta"):
        for prefix, title in (("states", "Actuator time"), ("controller", "Controller time")):
            kinds = ("reference", "actual", "delayed", "predicted", "events")
            paths = [f"{prefix}/{s}/{k}" for k in kinds]
            if prefix == "controller":
                # The true state and the reference belong on both time lines.
                paths[:2] = [f"states/{s}/reference", f"states/{s}/actual"]
                paths = paths[:4]
            paths = [p for p in paths if p in logged]
            if paths:
                layout[f"{title}: {STATE_LABELS[s]}"] = paths
    for name, (title, _) in DELAY_VIEWS.items():
        paths = [p for p in (f"delays/{name}/bounds", f"delays/{name}/{name}") if p in logged]
        if paths:
            layout[title] = paths
    paths = [f"steering/{n}" for n in ("steer", "u_applied", "u_cmd") if f"steering/{n}" in logged]
    if paths:
        layout[STEERING_VIEW] = paths
    telemetry = sorted(p for p in logged if p.startswith("telemetry/"))
    if telemetry:
        layout["Telemetry"] = telemetry
    return layout


def _world_entities(run: _Run) -> list[str]:
    """The world entities a run logs (paths the World view shows)."""
    xy, yaw = run.xy, run.yaw
    ok = np.all(np.isfinite(xy), axis=1) & np.isfinite(yaw)
    entities = ["world/road/**", "world/reference"]
    if np.any(ok):
        entities += ["world/car/**", "world/preview/**", "world/trajectory"]
    entities += [f"world/ghost/{kind}/**" for kind in _ghost_states(run)]
    return entities


def _map_entities(run: _Run) -> list[str]:
    """The top-down map's entities a run logs (paths the Top-down view shows)."""
    ok = np.all(np.isfinite(run.xy), axis=1) & np.isfinite(run.yaw)
    entities = ["map/road/**", "map/grid/**", "map/reference"]
    if np.any(ok):
        entities += ["map/path", "map/car", "map/preview/**"]
    entities += [f"map/ghost/{kind}" for kind in _ghost_states(run)]
    return entities


# A prediction more than this many times the plant's own span away is a blow-up (a diverged
# run's): the y axis stops there rather than squash the true state into a line.
_BLOW_UP = 4.0
# Headroom above the data per legend line, as a fraction of the data's span.
_LEGEND_ROOM = 0.1


def _y_ranges(
    layout: dict[str, list[str]], series: dict[str, tuple[np.ndarray, np.ndarray]]
) -> dict[str, tuple[float, float]]:
    """Per time-series view: the range of all its series, with headroom.

    Command and prediction are included, a tenth of the range as headroom either side; only
    values more than :data:`_BLOW_UP` times the plant's own span (the true state, the
    road-wheel angle) beyond it are left out, as a diverged run's prediction.
    """
    out = {}
    for title, paths in layout.items():
        if not title.startswith(("Actuator", "Controller", "Steering", "Delays")):
            continue
        own = [series[p][1] for p in paths if p in series and p.endswith(("/actual", "/steer"))]
        rest = [series[p][1] for p in paths if p in series]
        v = np.concatenate([np.ravel(x) for x in rest]) if rest else np.zeros(0)
        v = v[np.isfinite(v)]
        if v.size == 0:
            continue
        lo, hi = float(v.min()), float(v.max())
        if own:
            o = np.concatenate(own)
            o = o[np.isfinite(o)]
            if o.size:
                o_lo, o_hi = float(o.min()), float(o.max())
                span = max(o_hi - o_lo, 1e-3)
                lo = max(lo, o_lo - _BLOW_UP * span)
                hi = min(hi, o_hi + _BLOW_UP * span)
        span = max(hi - lo, 1e-3 if not title.startswith("Delays") else 1.0)
        # Room above the data for the legend in the top right corner: a line per series.
        lines = sum(1 for p in paths if p in series)
        out[title] = (lo - 0.1 * span, hi + (0.1 + _LEGEND_ROOM * lines) * span)
    return out


def _start(run: _Run) -> tuple[float, float, float]:
    """The first finite pose (x, y, yaw), where the eye starts."""
    xy, yaw = run.xy, run.yaw
    ok = np.flatnonzero(np.all(np.isfinite(xy), axis=1) & np.isfinite(yaw))
    if len(ok) == 0:
        return (0.0, 0.0, 0.0)
    i = ok[0]
    return (float(xy[i, 0]), float(xy[i, 1]), float(yaw[i]))


def _check(runlog: RunLog) -> None:
    missing = [c for c in REQUIRED_COLUMNS if c not in runlog.frame.columns]
    if missing:
        raise ValueError(f"runlog.frame: missing columns {', '.join(missing)}")
    if len(runlog.frame) == 0:
        raise ValueError("runlog.frame: no rows; a recording needs at least one step")


def _xyz(points: np.ndarray, z: float) -> np.ndarray:
    return np.column_stack([points[:, 0], points[:, 1], np.full(len(points), z)])


def _strips(lines: list[np.ndarray], z: float) -> Any:
    """Polylines (m, 2) at height ``z`` for LineStrips3D.

    One (n, m, 3) array when all are as long (Rerun converts it in one go), else one per line.
    """
    if len({len(p) for p in lines}) == 1:
        return _xyz(np.concatenate(lines), z).reshape(len(lines), -1, 3)
    return [_xyz(p, z) for p in lines]


def _rgba(rgba: np.ndarray, alpha: int | None = None) -> np.ndarray:
    out = np.round(np.asarray(rgba) * 255).astype(np.uint8)
    if alpha is not None:
        out[..., 3] = alpha
    return out


def _wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    return np.asarray(q)[..., [1, 2, 3, 0]]


def _shapes(
    geoms: list, color: tuple[int, int, int, int] | None = None
) -> tuple[tuple[str, Any], ...]:
    """Static boxes and cylinders of one body, in its frame (``color`` overrides theirs).

    Returns:
        (entity leaf ``boxes`` / ``cylinders``, archetype) of each kind the body has.
    """
    out = []
    for kind in ("box", "cylinder"):
        part = [g for g in geoms if g[1] == kind]
        if not part:
            continue
        size = np.array([g[2] for g in part])
        centers = np.array([g[3] for g in part])
        quats = _wxyz_to_xyzw(np.array([g[4] for g in part]))
        colors = np.array([_rgba(g[5]) for g in part]) if color is None else [color] * len(part)
        if kind == "box":
            arch: Any = rr.Boxes3D(
                half_sizes=size, centers=centers, quaternions=quats, colors=colors,
                fill_mode="solid",
            )  # fmt: skip
        else:
            arch = rr.Cylinders3D(
                lengths=2 * size[:, 1], radii=size[:, 0], centers=centers, quaternions=quats,
                colors=colors, fill_mode="solid",
            )  # fmt: skip
        out.append(("boxes" if kind == "box" else "cylinders", arch))
    return tuple(out)


# The car's shapes are a function of the parameter set alone (testbed.plant.suv_shape, no
# physics model compiled): built once per set.
@functools.lru_cache(maxsize=8)
def _car_shapes(vehicle: VehicleParams) -> tuple[tuple[str, tuple[tuple[str, Any], ...]], ...]:
    """Per body with visual geoms: (body name, its :func:`_shapes`)."""
    geo = car_geometry(vehicle)
    return tuple((body, _shapes(geo.geoms[body])) for body in geo.bodies)


@functools.lru_cache(maxsize=16)
def _ghost_shape_columns(vehicle: VehicleParams, kind: str) -> tuple[tuple[str, list], ...]:
    """A ghost car's shapes (``delayed``, ``predicted``): the car at rest, see-through.

    As one row of columns, to send at the first step the ghost's state exists at.
    """
    out = []
    for kind_, part in (("boxes", "box"), ("cylinders", "cylinder")):
        geoms = [g for g in rest_geoms(vehicle) if g[1] == part]
        if not geoms:
            continue
        size = np.array([g[2] for g in geoms])
        fields = {
            "centers": np.array([g[3] for g in geoms]),
            "quaternions": _wxyz_to_xyzw(np.array([g[4] for g in geoms])),
            "colors": [(*MEANINGS[kind], GHOST_ALPHA)] * len(geoms),
        }
        if part == "box":
            cls: Any = rr.Boxes3D
            fields["half_sizes"] = size
        else:
            cls = rr.Cylinders3D
            fields["lengths"], fields["radii"] = 2 * size[:, 1], size[:, 0]
        columns = list(cls.columns(**fields).partition([len(geoms)]))
        columns += list(cls.columns(fill_mode=["solid"]).partition([1]))
        out.append((kind_, columns))
    return tuple(out)


def _log_shapes(rec: rr.RecordingStream, entity: str, shapes: tuple[tuple[str, Any], ...]) -> None:
    for leaf, arch in shapes:
        rec.log(f"{entity}/{leaf}", arch, static=True)


def _ghost_states(run: _Run) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per ghost (``delayed``, ``predicted``): steps (m,), stations' steps (m,), states (m, 2).

    At step j the delayed ghost is the measurement behind the command applied at j, placed at
    the station the car had when it was measured; the predicted ghost is the prediction made
    for step j, placed at the car's station at j. States are (ψ_L, y_L). Computed once per
    run (the layout and the world both ask).
    """
    if run._ghosts is not None:
        return run._ghosts
    n = run.n
    stamp = run.i("cmd_stamp")
    applied = run.i("cmd_applied_step")
    meas = np.column_stack([run.f("meas_psi_L"), run.f("meas_y_L")])
    pred = np.column_stack([run.f("pred_psi_L"), run.f("pred_y_L")])
    out = {}
    j = np.flatnonzero((stamp >= 0) & (stamp < n))
    j = j[np.all(np.isfinite(meas[stamp[j]]), axis=1)]
    if len(j):
        out["delayed"] = (j, stamp[j], meas[stamp[j]])
    k = np.flatnonzero((applied >= 0) & (applied < n) & np.all(np.isfinite(pred), axis=1))
    if len(k):
        order = np.argsort(applied[k], kind="stable")
        k = k[order]
        out["predicted"] = (applied[k], applied[k], pred[k])
    run._ghosts = out
    return out


def ghost_poses(
    runlog: RunLog, path: ReferencePath, preview: float
) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """World poses of the ghost cars: kind → steps (m,), positions (m, 2) [m], yaw (m,) [rad].

    Args:
        runlog: the run.
        path: its reference path.
        preview: the preview distance l_s [m] of the vehicle.
    """
    run = _Run(runlog)
    return _ghost_poses(run, stations(path, run.xy), path, preview)


def _ghost_poses(
    run: _Run, s: np.ndarray, path: ReferencePath, preview: float
) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """:func:`ghost_poses`, given the stations ``s`` (n,) [m] of the run's positions."""
    out = {}
    for kind, (steps, at, states) in _ghost_states(run).items():
        station = s[at]
        ok = np.isfinite(station)
        pos, yaw = state_pose(path, station[ok], states[ok, 0], states[ok, 1], preview)
        out[kind] = (steps[ok], pos, yaw)
    return out


_TRAIL_RECENT, _TRAIL_PICKS = 40, 60


def _trajectory_trail(xy: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """The driven path up to each step: the last 40 positions, and 60 of those before.

    Returns:
        (m, 3) points of every step's trail one after the other, and each trail's length.
    """
    i = np.arange(len(xy))
    older = np.maximum(i + 1 - _TRAIL_RECENT, 0)  # positions before the last 40
    picks = np.minimum(older, _TRAIL_PICKS)
    recent = i + 1 - older
    lengths = picks + recent
    start = np.cumsum(lengths) - lengths
    idx = np.empty(int(lengths.sum()), dtype=np.int64)
    # Per trail, as np.linspace(0, older - 1, picks).astype(int) computes it: k * step, the
    # last sample exactly older - 1.
    row, k = _ragged(picks)
    num, stop = picks[row], older[row] - 1
    step = stop / np.maximum(num - 1, 1)
    idx[start[row] + k] = np.where(k == num - 1, stop, k * step).astype(int)
    row, k = _ragged(recent)
    idx[start[row] + picks[row] + k] = older[row] + k
    return _xyz(xy[idx], 0.03), lengths.tolist()


def _ragged(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For rows of ``counts`` (n,) items: each item's row and its place in the row."""
    row = np.repeat(np.arange(len(counts)), counts)
    return row, np.arange(len(row)) - np.repeat(np.cumsum(counts) - counts, counts)


def _car_roots(
    labels: list[str],
    named: bool = False,
    colours: list[tuple[int, int, int]] | None = None,
) -> list[tuple[str, str, tuple[int, int, int] | None]]:
    """Per car: its World entity root, its map root and its identity colour (None: one car).

    One car is ``world/…`` and ``map/…`` in the meanings' colours, as a single run's recording
    has always been; each of several is under ``world/cars/<label>`` and ``map/cars/<label>``
    in its identity colour (:mod:`testbed.review.identities`, cycling past their number; the
    labels tell the repeats apart), or in ``colours`` when given (one per car: a platoon's
    leader has a colour of its own). ``named``: a single car too, as a fleet of one.
    """
    if len(labels) == 1 and not named:
        return [("world", "map", None)]
    if len(set(labels)) != len(labels):
        raise ValueError(f"car labels must differ, got {labels}")
    if colours is not None and len(colours) != len(labels):
        raise ValueError(f"{len(colours)} colours for {len(labels)} cars")
    return [
        (
            f"world/cars/{label}",
            f"map/cars/{label}",
            identity_color(i) if colours is None else colours[i],
        )
        for i, label in enumerate(labels)
    ]


def _log_world(
    rec: rr.RecordingStream,
    cars: list[tuple[_Run, VehicleParams, str]],
    path: ReferencePath,
    times: np.ndarray,
    scene: RoadScene,
    ghosts: bool = True,
    named: bool = False,
    path_labels: bool = True,
    colours: list[tuple[int, int, int]] | None = None,
) -> None:
    """The World view and the top-down map of one car or several on one road.

    Args:
        rec: the recording.
        cars: (run, vehicle, label) per car; the runs share the time line ``times`` (step k
            at ``times[k]``).
        path: the reference path.
        times: the time [s] of every step.
        scene: the road over the range all the cars drove (:func:`road_scene`).
        ghosts: also the cars at their delayed and predicted states (a fleet's recording
            leaves them out).
        named: each car under its label even when there is one (a fleet of one).
        path_labels: name each car's path on the map (a fleet names only the footprints).
        colours: each car's colour (None: the identity colours in order).
    """
    xy_all = np.vstack([run.xy for run, _, _ in cars])
    # The road, over the driven range only (``scene``).
    for name, ribbons, color, z in (
        ("surface", scene.surfaces, WORLD_COLORS["asphalt"], 0.0),
        ("grass", scene.grass, WORLD_COLORS["grass"], -0.01),
    ):
        meshes = [ribbon_mesh(a, b, z) for a, b in ribbons if len(a) >= 2]
        if not meshes:
            continue
        offsets = np.cumsum([0] + [len(v) for v, _ in meshes[:-1]])
        vertices = np.vstack([v for v, _ in meshes])
        triangles = np.vstack([t + o for (_, t), o in zip(meshes, offsets, strict=True)])
        rec.log(
            f"world/road/{name}",
            rr.Mesh3D(vertex_positions=vertices, triangle_indices=triangles, albedo_factor=color),
            static=True,
        )
    if scene.solid:
        rec.log(
            "world/road/edges",
            rr.LineStrips3D(_strips(scene.solid, 0.01), colors=WORLD_COLORS["marking"], radii=0.08),
            static=True,
        )  # fmt: skip
    if scene.dashes:
        rec.log(
            "world/road/lanes",
            rr.LineStrips3D(_strips(scene.dashes, 0.01), colors=WORLD_COLORS["marking"],
                            radii=0.06),
            static=True,
        )  # fmt: skip
    anchors = driven_anchors(path, xy_all)
    s_anchors = stations(path, anchors)
    s_lo, s_hi = np.nanmin(s_anchors), np.nanmax(s_anchors)
    ref = (path.s >= s_lo - 1.0) & (path.s <= s_hi + 1.0)
    ref_xy = None
    if np.count_nonzero(ref) >= 2:
        ref_xy = np.column_stack([path.x[ref], path.y[ref]])[
            :: max(1, int(0.5 / float(np.mean(np.diff(path.s)))))
        ]
        rec.log(
            "world/reference",
            rr.LineStrips3D([_xyz(ref_xy, 0.02)], colors=MEANINGS["reference"], radii=0.07),
            static=True,
        )
    roots = _car_roots([label for _, _, label in cars], named, colours)
    map_cars = [
        _log_car(rec, run, path, vehicle, times, roots_i, label if roots_i[2] else "", ghosts)
        for (run, vehicle, label), roots_i in zip(cars, roots, strict=True)
    ]
    for car in map_cars:
        car.path_label = path_labels
    log_map(rec, scene=scene, reference=ref_xy, cars=map_cars)


def _log_car(
    rec: rr.RecordingStream,
    run: _Run,
    path: ReferencePath,
    vehicle: VehicleParams,
    times: np.ndarray,
    roots: tuple[str, str, tuple[int, int, int] | None],
    label: str,
    ghosts: bool = True,
) -> MapCar:
    """One car's World entities; returns what the map draws of it.

    ``roots`` is the car's World root, map root and identity colour (:func:`_car_roots`);
    ``ghosts`` False leaves the delayed and predicted cars out.
    """
    root, map_root, colour = roots
    xy, yaw = run.xy, run.yaw
    dt = float(run.meta.get("dt") or (times[1] - times[0] if len(times) > 1 else 0.05))
    ok = np.all(np.isfinite(xy), axis=1) & np.isfinite(yaw)
    lat = vehicle.lateral
    footprint = (vehicle.body.length, vehicle.body.width, (lat.l_f - lat.l_r) / 2)
    car = MapCar(xy=xy[ok], yaw=yaw[ok], ok_index=None, body=footprint, colour=colour,
                 label=label, root=map_root)  # fmt: skip
    if not np.any(ok):
        return car
    # The car: the MuJoCo model's visual geoms, each body posed per step.
    geo = car_geometry(vehicle)
    poses = car_poses(vehicle, xy, yaw, run.f("r"), run.f("steer"), dt)
    car_index = index = _index(poses.steps, times)
    shapes = dict(_car_shapes(vehicle))
    for b, body in enumerate(geo.bodies):
        entity = f"{root}/car/{body}"
        rec.send_columns(
            entity,
            indexes=index,
            columns=rr.Transform3D.columns(
                translation=poses.position[:, b], quaternion=poses.quaternion[:, b]
            ),
        )
        _log_shapes(rec, entity, shapes[body])
    # Ghosts: the whole car at rest, see-through, at the delayed and predicted states.
    poses_of = _ghost_poses(run, stations(path, xy), path, vehicle.lateral.l_s) if ghosts else {}
    map_ghosts = {}
    for kind, (steps, pos, gyaw) in poses_of.items():
        if len(steps) == 0:
            continue
        entity = f"{root}/ghost/{kind}"
        translation = np.column_stack([pos, np.full(len(pos), vehicle.body.cg_height)])
        half = gyaw / 2
        zero = np.zeros_like(half)
        quat = np.column_stack([zero, zero, np.sin(half), np.cos(half)])
        index = _index(steps, times)
        map_ghosts[kind] = (index, pos, gyaw)
        rec.send_columns(
            entity,
            indexes=index,
            columns=rr.Transform3D.columns(translation=translation, quaternion=quat),
        )
        # The shapes from the first step the ghost's state exists at, not before (static
        # shapes would stand at the origin until then).
        first = _index(steps[:1], times)
        for leaf, columns in _ghost_shape_columns(vehicle, kind):
            rec.send_columns(f"{entity}/{leaf}", indexes=first, columns=columns)
    # The preview point and y_L, its offset from the path: an arrow from the point to its
    # foot on the reference.
    steps = np.flatnonzero(ok)
    # The steps with a finite pose are the car's: their time columns are built once.
    ok_index = car_index if np.array_equal(steps, poses.steps) else _index(steps, times)
    point, foot = preview_points(path, xy[ok], yaw[ok], vehicle.lateral.l_s)
    # Drawn above the roof: on the road, just ahead of the bumper, the body would hide it.
    lift = vehicle.body.height + 0.3
    have = np.all(np.isfinite(foot), axis=1)
    index = None
    if np.any(have):
        index = ok_index if np.all(have) else _index(steps[have], times)
        rec.send_columns(
            f"{root}/preview/y_L",
            indexes=index,
            columns=rr.Arrows3D.columns(
                origins=_xyz(point[have], lift), vectors=_xyz(foot[have] - point[have], 0.0)
            ),
        )
        rec.log(
            f"{root}/preview/y_L",
            rr.Arrows3D.from_fields(colors=MEANINGS["preview"], radii=0.08),
            static=True,
        )
        rec.send_columns(
            f"{root}/preview/point",
            indexes=index,
            columns=rr.Points3D.columns(positions=_xyz(point[have], lift)),
        )
        rec.log(
            f"{root}/preview/point",
            rr.Points3D.from_fields(colors=MEANINGS["preview"], radii=0.3),
            static=True,
        )
    # The driven path, growing with time: a trail of the CG's positions up to each step.
    trail, lengths = _trajectory_trail(xy[ok])
    rec.send_columns(
        f"{root}/trajectory",
        indexes=ok_index,
        columns=rr.Points3D.columns(positions=trail).partition(lengths),
    )
    rec.log(
        f"{root}/trajectory",
        rr.Points3D.from_fields(colors=colour or MEANINGS["actual"], radii=0.07),
        static=True,
    )
    car.ok_index, car.ghosts = ok_index, map_ghosts
    car.preview = None if index is None else (index, point[have], foot[have])
    return car


def rest_geoms(vehicle: VehicleParams) -> list:
    """Every visual geom of the car at rest, in the chassis frame (for the ghosts).

    Returns:
        (name, kind, size, position (3,), w-first quaternion (4,), rgba) per geom, ``kind``
        ``box`` or ``cylinder`` and ``size`` as MuJoCo sizes them; positions are from the point
        at the CG's height above the car's ground point.
    """
    geo = car_geometry(vehicle)
    # One pose, at rest: no speed, so the control period does not matter.
    rest = car_poses(vehicle, np.zeros((1, 2)), np.zeros(1), np.zeros(1), np.zeros(1), 1.0)
    out = []
    lift = np.array([0.0, 0.0, vehicle.body.cg_height])
    for b, body in enumerate(geo.bodies):
        origin = rest.position[0, b] - lift
        q_body = rest.quaternion[0, b][[3, 0, 1, 2]]  # w-first
        geoms = geo.geoms[body]
        pos = origin + _rotate(q_body, np.array([g[3] for g in geoms]))
        quat = _qmul(q_body, np.array([g[4] for g in geoms]))
        for (name, kind, size, _, _, rgba), p, q in zip(geoms, pos, quat, strict=True):
            out.append((name, kind, size, p, q, rgba))
    return out


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Vectors (…, 3) rotated by a w-first unit quaternion (4,)."""
    w, u = q[0], q[1:]
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The products a b of w-first quaternions: a (4,), b (…, 4)."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = (b[..., k] for k in range(4))
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )


def _index(steps: np.ndarray, times: np.ndarray) -> list[rr.TimeColumn]:
    """The two timelines for rows at ``steps`` (n,); ``times`` (n_steps,) [s] per step."""
    return [
        rr.TimeColumn("step", sequence=steps),
        rr.TimeColumn("sim_time", duration=times[steps]),
    ]


@functools.lru_cache(maxsize=512)
def _series_style(entity: str) -> Any:
    """The static style of a series entity: its meaning's colour, its name with the unit.

    Overlapping series differ by width (the true state widest, under the rest) or by marker.
    """
    parts = entity.split("/")
    kind = parts[-1]
    meaning, label = SERIES_STYLE.get(kind, ("actual", kind))
    color = MEANINGS[meaning]
    if parts[0] in ("states", "controller") and parts[1] in STATE_SYMBOLS:
        symbol, unit = STATE_SYMBOLS[parts[1]]
        when = " at step k" if parts[0] == "controller" else ""
        label = (
            f"{label} at {symbol} [{unit}]"
            if kind == "events"
            else (f"{symbol} {label}{when} [{unit}]")
        )
    elif parts[0] == "telemetry":
        label = f"telemetry {kind}"
        color = MEANINGS["command"]
    if kind in ("d_O", "d_I"):
        # A delay is an integer per step: points, not a line jumping between values.
        return rr.SeriesPoints(colors=color, names=label, markers="circle", marker_sizes=2.5)
    if kind == "bounds":
        names = list(DELAY_VIEWS[parts[1]][1])
        return rr.SeriesLines(colors=[color, color], names=names, widths=[1.5, 1.5])
    if kind == "events":
        return rr.SeriesPoints(colors=color, names=label, markers="cross", marker_sizes=8.0)
    width = {"actual": 3.0, "steer": 3.0, "reference": 1.0, "delayed": 1.0}.get(kind, 1.5)
    return rr.SeriesLines(colors=color, names=label, widths=width)


def _log_series(
    rec: rr.RecordingStream, series: dict[str, tuple[np.ndarray, np.ndarray]], times: np.ndarray
) -> None:
    every = np.arange(len(times), dtype=np.int64)
    every_index = _index(every, times)
    for entity, (steps, values) in series.items():
        rec.log(entity, _series_style(entity), static=True)
        # Most series have a sample at every step: their time columns are built once.
        index = every_index if np.array_equal(steps, every) else _index(steps, times)
        if values.ndim == 2:  # several instances per row (the told bounds)
            column = rr.Scalars.columns(scalars=values.ravel()).partition(
                [values.shape[1]] * len(values)
            )
        else:
            column = rr.Scalars.columns(scalars=values)
        rec.send_columns(entity, indexes=index, columns=column)


def _log_text(
    rec: rr.RecordingStream,
    meta: dict[str, Any],
    events: list[Event],
    times: np.ndarray,
    metrics: dict[str, Any] | None,
    scenario: Any,
) -> None:
    text = run_panel_markdown(meta, metrics, scenario, events)
    rec.log("run/info", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)
    if events:
        steps = np.array([e.step for e in events], dtype=np.int64)
        rec.send_columns(
            "events",
            indexes=_index(steps, times),
            columns=rr.TextLog.columns(
                text=[e.text for e in events], level=[e.level for e in events]
            ),
        )


def write_recording(
    runlog: RunLog,
    path: ReferencePath,
    out_file: Path,
    vehicle: VehicleParams | None = None,
    application_id: str = "testbed",
    metrics: dict[str, Any] | None = None,
    scenario: Any = None,
) -> Path:
    """Write a run's Rerun recording, with its default blueprint.

    The file appears complete or not at all: it is written next to ``out_file`` under a
    temporary name and renamed at the end.

    Args:
        runlog: the run (any length ≥ 1, 3- or 4-state, early-stopped or not).
        path: the reference path the run followed.
        out_file: the ``.rrd`` to write; its directory must exist.
        vehicle: the run's vehicle parameter set, which shapes the SUV drawn (the CS55 when
            None).
        application_id: Rerun application id; recordings with one id share a blueprint.
        metrics: the run's metrics, shown in the run panel (the metadata's when None).
        scenario: the run's :class:`testbed.config.Scenario`, for the run panel's set-up
            (network, told delay bounds, gains).

    Returns:
        ``out_file``.

    Raises:
        ValueError: when the RunLog lacks a column, has no rows, or the directory is missing.
    """
    _check(runlog)
    out_file = Path(out_file)
    if not out_file.parent.is_dir():
        raise ValueError(f"{out_file}: directory {out_file.parent} does not exist")
    vehicle = vehicle if vehicle is not None else load_vehicle("cs55")
    run = _Run(runlog)
    times = run.f("time")
    events = run_events(run.meta, run.n, metrics)
    series = _scalar_series(run, events)
    layout = _layout(run, events, series)
    scene = road_scene(path, run.xy)  # the road over the driven range
    duration = float(times[-1]) if np.isfinite(times[-1]) else 0.0
    blueprint = _blueprint(
        layout,
        duration,
        _start(run),
        _y_ranges(layout, series),
        map_bounds(run.xy, label_row(scene, run.xy)),
    )
    meta = run.meta
    name = (
        " · ".join(str(meta[k]) for k in ("scenario", "controller") if meta.get(k) is not None)
        + f" · seed {meta.get('seed', 0)}"
    )

    def write(tmp: Path) -> None:
        # No properties: they carry the wall-clock start time, which would differ per file.
        rec = rr.RecordingStream(
            application_id,
            recording_id=recording_id(runlog, application_id),
            send_properties=False,
            batcher_config=deterministic_batcher(),
        )
        rec.save(tmp, default_blueprint=blueprint)
        rec.send_recording_name(name)
        _log_world(rec, [(run, vehicle, "")], path, times, scene)
        _log_series(rec, series, times)
        _log_text(rec, meta, events, times, metrics, scenario)
        rec.disconnect()  # sends what is pending to the file and closes it

    return write_file(out_file, write)


def deterministic_batcher() -> rr.ChunkBatcherConfig:
    """A chunk batcher that flushes by size only, never on its clock.

    Rerun's default batcher also flushes every 200 ms, so where the chunks split depended on
    how fast the write ran (on a loaded machine the same run gave differently cut files).

    Returns:
        Rerun's default configuration without the time-driven flush.
    """
    config = rr.ChunkBatcherConfig.DEFAULT()
    config.flush_tick = 1e9  # [s]: never within a write
    return config


def read_recording_summary(file: Path | str) -> dict[str, int]:
    """Rows per entity of a recording file (its first recording store).

    Args:
        file: an ``.rrd`` file.

    Returns:
        Entity path (as Rerun writes it, with a leading ``/``) → number of rows on the
        timelines over all its chunks; for an entity with static data only, its number of
        static rows (1 when logged once). Rerun's own ``/__properties`` entities are left out.

    Raises:
        ValueError: when the file does not exist or holds no recording.
    """
    file = Path(file)
    if not file.is_file():
        raise ValueError(f"{file}: no such recording file")
    reader = RrdReader(file)
    if not reader.recordings():
        raise ValueError(f"{file}: holds no recording store")
    temporal: dict[str, int] = {}
    static: dict[str, int] = {}
    for chunk in reader.stream().to_chunks():
        entity = chunk.entity_path
        if entity.startswith("/__"):
            continue
        target = static if chunk.is_static else temporal
        target[entity] = target.get(entity, 0) + chunk.num_rows
    # A series' static style row is not one of its samples: count it only when the entity
    # has nothing on the timelines.
    rows = {e: temporal.get(e, n) for e, n in static.items()} | temporal
    return dict(sorted(rows.items()))


def _blueprint_batches(file: Path | str) -> Iterator[tuple[Any, Any]]:
    """(chunk, record batch) of every chunk of the file's first blueprint store.

    Raises:
        ValueError: when the file does not exist or holds no blueprint.
    """
    file = Path(file)
    if not file.is_file():
        raise ValueError(f"{file}: no such recording file")
    reader = RrdReader(file)
    blueprints = reader.blueprints()
    if not blueprints:
        raise ValueError(f"{file}: holds no blueprint store")
    for chunk in reader.stream(store=blueprints[0]).to_chunks():
        yield chunk, chunk.to_record_batch()


def read_blueprint_contents(file: Path | str) -> list[str]:
    """The entity-path expressions the file's blueprint views show (e.g. ``+ /states/r/actual``).

    Args:
        file: an ``.rrd`` file written by :func:`write_recording`.

    Returns:
        Sorted, de-duplicated query expressions of all views of the first blueprint store.

    Raises:
        ValueError: when the file does not exist or holds no blueprint.
    """
    exprs: set[str] = set()
    for _, batch in _blueprint_batches(file):
        for field, column in zip(batch.schema, batch.columns, strict=True):
            if field.name.endswith(":query"):
                for row in column.to_pylist():
                    exprs.update(row or [])
    return sorted(exprs)


def read_blueprint_views(file: Path | str) -> dict[str, dict[str, Any]]:
    """The views of the file's blueprint, as the viewer will lay them out.

    Args:
        file: an ``.rrd`` file with a blueprint store.

    Returns:
        View name → ``kind`` (Rerun's view class: ``TimeSeries``, ``3D``, ``2D``,
        ``TextDocument``, ``TextLog``), ``contents`` (entity paths), ``legend_visible``,
        ``time_link`` (``LinkToGlobal`` or ``Independent``), ``eye`` (the 3D eye's tracked
        entity), ``y_range`` (the y axis' (min, max)), ``time_range`` (the time axis' view
        range, ``start`` and ``end`` in the timeline's unit: ns for ``sim_time``) and
        ``bounds_2d`` (a 2D view's visual bounds), each None when not set; and under the key
        ``"panels"``, the state of the blueprint, selection and time panels (``collapsed``,
        ``expanded``, …) and the time panel's ``timeline``.

    Raises:
        ValueError: when the file does not exist or holds no blueprint.
    """
    props: dict[str, dict[str, Any]] = {}
    for chunk, batch in _blueprint_batches(file):
        row = props.setdefault(chunk.entity_path, {})
        for field, column in zip(batch.schema, batch.columns, strict=True):
            if ":" in field.name:
                values = column.to_pylist()
                if values and values[-1] is not None:
                    row[field.name] = values[-1]
    links = {1: "Independent", 2: "LinkToGlobal"}
    panel_states = {1: "hidden", 2: "collapsed", 3: "expanded"}
    views: dict[str, dict[str, Any]] = {}
    for entity, row in props.items():
        if "ViewBlueprint:display_name" not in row:
            continue
        sub = {k: v for e, r in props.items() if e.startswith(entity + "/") for k, v in r.items()}
        legend = sub.get("PlotLegend:visible")
        link = sub.get("TimeAxis:link")
        eye = sub.get("EyeControls3D:tracking_entity")
        y_range = sub.get("ScalarAxis:range")
        time_range = sub.get("TimeAxis:view_range")
        bounds_2d = sub.get("VisualBounds2D:range")
        views[row["ViewBlueprint:display_name"][0]] = {
            "kind": row["ViewBlueprint:class_identifier"][0],
            "contents": list(sub.get("ViewContents:query", [])),
            "legend_visible": None if legend is None else bool(legend[0]),
            "time_link": None if link is None else links.get(link[0], str(link[0])),
            "eye": None if eye is None else eye[0],
            "y_range": None if y_range is None else tuple(y_range[0]),
            "time_range": None if time_range is None else dict(time_range[0]),
            "bounds_2d": None if bounds_2d is None else bounds_2d[0],
        }
    panels = {}
    for name in ("blueprint_panel", "selection_panel", "time_panel"):
        row = props.get(f"/{name}", {})
        state = row.get("PanelBlueprint:state") or row.get("TimePanelBlueprint:state")
        panels[name] = None if state is None else panel_states.get(state[0], str(state[0]))
    timeline = props.get("/time_panel", {}).get("TimePanelBlueprint:timeline")
    panels["timeline"] = None if timeline is None else timeline[0]
    views["panels"] = panels
    return views


def read_series_names(file: Path | str) -> dict[str, list[str]]:
    """The legend names of each time series of a recording (one per instance).

    Args:
        file: an ``.rrd`` file.

    Returns:
        Entity path without the leading ``/`` → names, for every entity with a ``SeriesLines``
        or ``SeriesPoints`` style.
    """
    out: dict[str, list[str]] = {}
    for chunk in RrdReader(Path(file)).stream().to_chunks():
        if not chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        for name in ("SeriesLines:names", "SeriesPoints:names"):
            if name in batch.schema.names:
                out[chunk.entity_path.lstrip("/")] = list(batch.column(name).to_pylist()[-1])
    return out


def read_series_colors(file: Path | str) -> dict[str, tuple[int, int, int]]:
    """The colour (r, g, b) each time series of a recording is drawn in.

    Args:
        file: an ``.rrd`` file.

    Returns:
        Entity path without the leading ``/`` → colour, for every entity with a
        ``SeriesLines`` or ``SeriesPoints`` style.
    """
    out: dict[str, tuple[int, int, int]] = {}
    for chunk in RrdReader(Path(file)).stream().to_chunks():
        if not chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        for name in ("SeriesLines:colors", "SeriesPoints:colors"):
            if name in batch.schema.names:
                packed = int(batch.column(name).to_pylist()[-1][0])
                rgb = ((packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255)
                out[chunk.entity_path.lstrip("/")] = rgb
    return out


def spawn_viewer(file: Path | str) -> bool:
    """Open a recording in the Rerun viewer, in the background.

    Args:
        file: the ``.rrd`` to open.

    Returns:
        True when the viewer was started; False, with the reason on stderr, when there is no
        display or no ``rerun`` executable.

    Raises:
        ValueError: when the file does not exist.
    """
    file = Path(file)
    if not file.is_file():
        raise ValueError(f"{file}: no such recording file")
    exe = Path(sys.executable).with_name("rerun")
    viewer = str(exe) if exe.is_file() else shutil.which("rerun")
    if viewer is None:
        print("spawn: no `rerun` executable next to Python or on PATH", file=sys.stderr)
        return False
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        print(
            f"spawn: no display (DISPLAY and WAYLAND_DISPLAY unset); open it elsewhere with "
            f"`rerun {file}`",
            file=sys.stderr,
        )
        return False
    try:
        subprocess.Popen(
            [viewer, str(file)],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
    except OSError as err:
        print(f"spawn: could not start {viewer}: {err}", file=sys.stderr)
        return False
    return True
