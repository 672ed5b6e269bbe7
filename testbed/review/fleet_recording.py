"""A fleet run's Rerun recording: every car on one road, the fleet panel, per-vehicle plots.

Written after the run from its vehicles' logs (:func:`write_fleet_recording`), columnar as a
single run's recording (:mod:`testbed.review.recording`), on the same two timelines (``step``,
``sim_time``). Entities (paths without Rerun's leading ``/``):

* ``world/road/*``, ``world/reference`` — the road over the range all the cars drove and the
  fleet's reference path (vehicle 0's road), once;
* ``world/cars/v<i>/…`` — vehicle i's SUV, trail and preview; ``map/cars/v<i>/…`` — its driven
  path, footprint and preview on the top-down map; its trail, path and footprint in its
  identity colour (:mod:`testbed.review.identities`, cycling past four) and named ``v<i>``;
  no ghosts unless asked for (``ghosts=True``): fifty see-through cars hide the fleet;
* ``fleet/y_L/v<i>`` — each vehicle's offset [m] in its identity colour, the fleet-worst
  vehicle (largest mean |y_L|) drawn wide, the others thin;
* ``fleet/d_O/{max,median}``, ``fleet/d_I/{max,median}`` — at each step the largest and the
  median delay [steps] over the fleet, and ``fleet/d_O/v<w>``, ``fleet/d_I/v<w>`` the
  fleet-worst vehicle's own; ``fleet/d_O/bounds``, ``fleet/d_I/bounds`` — the told h1, h2
  (the fleet's; a vehicle with bounds of its own is named in the panel);
* ``fleet/info`` — the fleet panel (Markdown): size, controller, seed, status, the fleet-worst
  metrics and which vehicle, the told-bound exceedance, each cell's utilisation, queue and
  drops, the server's utilisation and late commands, the events;
* ``vehicles/v<i>/states/{y_L,psi_L}/{actual,delayed,predicted,reference}`` — vehicle i's own
  offset and heading error as a single run's ``states/…`` (the true state, the delayed
  measurement behind the command applied at each step, the prediction that command was made
  for), and ``vehicles/v<i>/delays/{d_O,d_I}/{d_O,d_I}`` and ``…/bounds`` its delays and told
  bounds [steps];
* ``events`` — a text log: a collision, a vehicle's divergence, at their steps.

The default blueprint: left the World view (its eye on the fleet-worst car), the top-down map,
the fleet panel and the events; right two tabs: *Fleet* (open), the y_L plot (large) above the
two delay plots, and *One vehicle: v<w>*, the fleet-worst car's own y_L, ψ_L, d^O and d^I
(``vehicles/v<w>/…``); every time axis linked and in seconds. Another car's plots: change
``v<w>`` in those views' entity path filter (docs/review.md).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from testbed.outputs import write_file
from testbed.review.identities import IDENTITY_COLORS, identity_color
from testbed.review.palette import MEANINGS, WORLD_BACKGROUND
from testbed.review.recording import (
    DELAY_VIEWS,
    _check,
    _index,
    _log_world,
    _Run,
    _scalar_series,
    _series_style,
    _with_id,
    deterministic_batcher,
    recording_id,
    time_axis,
)
from testbed.review.topdown import label_row, map_bounds
from testbed.review.world import road_scene
from testbed.sim import build

if TYPE_CHECKING:
    from testbed.sim.fleet import FleetResult

__all__ = [
    "FLEET_PANEL",
    "ONE_VEHICLE_SERIES",
    "car_label",
    "fleet_panel_markdown",
    "log_tags",
    "world_views",
    "worst_vehicle",
    "write_fleet_recording",
]

FLEET_PANEL = "Fleet"
WORLD_VIEW = "World"
TOP_VIEW = "Top-down [m]"
EVENTS_VIEW = "Events"
Y_VIEW = "y_L per vehicle [m] (fleet-worst wide)"
DELAY_TITLES = {
    "d_O": "d^O over the fleet, uplink [steps]",
    "d_I": "d^I over the fleet, downlink [steps]",
}
_LEGEND = rrb.PlotLegend(corner=rrb.Corner2D.RightTop, visible=True)
FLEET_TAB = "Fleet"
ONE_TAB = "One vehicle"
# The series a single run's recording has that each vehicle gets under vehicles/v<i>/.
ONE_VEHICLE_SERIES = tuple(
    f"states/{s}/{kind}"
    for s in ("y_L", "psi_L")
    for kind in ("reference", "actual", "delayed", "predicted")
) + tuple(f"delays/{d}/{leaf}" for d in ("d_O", "d_I") for leaf in (d, "bounds"))
# The one-vehicle tab's plots: title (after "v<i>: ") → the series under vehicles/v<i>/.
ONE_VIEWS = {
    "y_L [m], actual / delayed / predicted": "states/y_L/**",
    "ψ_L [rad], actual / delayed / predicted": "states/psi_L/**",
    "d^O, uplink [steps]": "delays/d_O/**",
    "d^I, downlink [steps]": "delays/d_I/**",
}


def car_label(index: int) -> str:
    """Vehicle ``index``'s label in the recording (``v<index>``)."""
    return f"v{index}"


def worst_vehicle(vehicle_metrics: list[dict[str, Any]], key: str = "mean_abs_y_L") -> int:
    """The index of the vehicle with the largest ``key`` (the first on ties; 0 when unknown)."""
    best, worst = -np.inf, 0
    for m in vehicle_metrics:
        value = m.get(key)
        if isinstance(value, int | float) and np.isfinite(value) and value > best:
            best, worst = float(value), int(m["vehicle"])
    return worst


def _which(per: list[dict[str, Any]], key: str) -> str:
    """The vehicle with the largest ``key``, and how many share it (``v0 +19 tied``)."""
    values = [(m.get(key), m["vehicle"]) for m in per if isinstance(m.get(key), int | float)]
    if not values:
        return ""
    top = max(v for v, _ in values)
    tied = [i for v, i in values if v == top]
    return car_label(tied[0]) + (f" +{len(tied) - 1} tied" if len(tied) > 1 else "")


def fleet_panel_markdown(result: FleetResult) -> str:
    """The fleet panel: what the fleet is, what its cell and server carried, how it tracked.

    Args:
        result: the fleet run (its metrics and per-vehicle metrics computed).

    Returns:
        Markdown: a first block naming the fleet, its status, the cells (utilisation, queue,
        drops, waiting), the server (utilisation, late commands), the collisions and the
        fleet-worst vehicle; then the fleet-worst / median / p95 of the per-vehicle metrics
        with the vehicle that has the worst (``+k tied`` when more share it).
    """
    m, per = result.metrics, result.vehicle_metrics
    sc = result.fleet.scenario
    dt = sc.network.control_period
    worst = worst_vehicle(per)
    n_steps = max((len(log.frame) for log in result.logs), default=0)
    collisions = [e for e in m.get("events", []) if e.get("kind") == "collision"]
    lines = [
        f"## {m['scenario']} · fleet of {m['fleet_size']} · {m['controller']} · seed {m['seed']}",
        "",
        f"- status **{m['status']}** ({n_steps} of {sc.n_steps} steps, {n_steps * dt:.1f} s), "
        f"vehicles diverged {m['vehicles_diverged']}, collisions **{len(collisions)}**",
    ]
    for e in collisions:
        a, b = e["vehicles"]
        lines.append(f"  - {car_label(a)} and {car_label(b)} at t = {e['t']:.2f} s")
    for side, c in m.get("cell", {}).items():
        lines.append(
            f"- cell {side} {c['rate'] / 1e6:.3g} Mbit/s: utilisation **{c['utilisation']:.3f}**, "
            f"queue p50 {c['queue_p50']:g} / p99 {c['queue_p99']:g} packets, dropped "
            f"{c['dropped']} of {c['sent'] + c['dropped']}, wait mean "
            f"{1e3 * c['wait_mean_s']:.1f} / p99 {1e3 * c['wait_p99_s']:.1f} ms"
        )
    if not m.get("cell"):
        lines.append("- no cell: each vehicle its own channels")
    srv = m.get("server")
    if srv is not None:
        lines.append(
            f"- server {srv['cores']} core(s), {srv['policy']}: utilisation "
            f"**{srv['utilisation']:.3f}**, late commands **{srv['late_commands']}** of "
            f"{srv['jobs']}, lateness max {1e3 * srv['lateness_max_s']:.1f} ms"
        )
    else:
        lines.append("- no server: each vehicle its own cloud")
    lines += [
        f"- fleet-worst (largest mean \\|y_L\\|): **{car_label(worst)}**, wide in the plots, "
        "followed by the World view",
        "",
        "| metric | worst | median | p95 | worst of |",
        "|---|---:|---:|---:|---|",
    ]
    rows = (
        ("mean_abs_y_L", "mean \\|y_L\\| [m]", "{:.4f}"),
        ("max_abs_y_L", "max \\|y_L\\| [m]", "{:.4f}"),
        ("mean_d_O", "mean d^O [steps]", "{:.2f}"),
        ("max_d_O", "max d^O [steps]", "{:g}"),
        ("exceed_frac_d_O", "steps d^O > told h2^O", "{:.3f}"),
        ("mean_d_I", "mean d^I [steps]", "{:.2f}"),
        ("exceed_frac_d_I", "steps d^I > told h2^I", "{:.3f}"),
        ("late_commands", "late commands", "{:g}"),
    )
    for key, label, fmt in rows:
        s = m["vehicles"].get(key)
        if s is None:
            continue
        cells = (fmt.format(s[k]) for k in ("worst", "median", "p95"))
        lines.append(f"| {label} | {' | '.join(cells)} | {_which(per, key)} |")
    own = [i for i, vs in enumerate(result.fleet.scenarios) if _told(vs) != _told(sc)]
    if own:
        lines += ["", f"- told bounds of their own: {', '.join(car_label(i) for i in own)}"]
    return "\n".join(lines) + "\n"


def _told(scenario: Any) -> tuple[float, ...]:
    o, i = scenario.controller.output_bounds, scenario.controller.input_bounds
    return (o.low, o.high, i.low, i.high)


def _events(result: FleetResult, n: int) -> list[tuple[int, str, str]]:
    """(step, level, text) of the fleet's events: collisions and divergences."""
    out = []
    for e in result.metrics.get("events", []):
        if e.get("kind") == "collision":
            a, b = e["vehicles"]
            text = f"collision of {car_label(a)} and {car_label(b)} at t = {e['t']:.2f} s"
            out.append((min(int(e["step"]), n - 1), "ERROR", text))
    for log, vm in zip(result.logs, result.vehicle_metrics, strict=True):
        if vm.get("status") == "diverged":
            reason = log.meta.get("stop_reason") or "diverged"
            step = max(len(log.frame) - 1, 0)
            out.append((step, "ERROR", f"{car_label(vm['vehicle'])} diverged: {reason}"))
    return sorted(out)


def _series_rows(
    rec: rr.RecordingStream, runs: list[tuple[int, _Run]], times: np.ndarray, worst: int
) -> list[str]:
    """Each vehicle's y_L; per delay the fleet's largest, median and fleet-worst vehicle's.

    y_L in each vehicle's identity colour, the worst one wide; the delays at each step.

    Returns:
        The delays logged (``d_O``, ``d_I``: those with a sample).
    """
    n = len(times)
    for i, run in runs:
        values = run.f("y_L")
        keep = np.isfinite(values)
        if not np.any(keep):
            continue
        cycle = i // len(IDENTITY_COLORS)
        width = 3.0 if i == worst else 1.25 - 0.5 * (cycle % 2)
        entity = f"fleet/y_L/{car_label(i)}"
        rec.log(entity, rr.SeriesLines(colors=identity_color(i), names=car_label(i),
                                       widths=width), static=True)  # fmt: skip
        step = np.flatnonzero(keep)
        rec.send_columns(entity, indexes=_index(step, times),
                         columns=rr.Scalars.columns(scalars=values[keep]))  # fmt: skip
    logged = []
    for name in ("d_O", "d_I"):
        d = np.full((n, len(runs)), np.nan)
        for j, (_, run) in enumerate(runs):
            v = run.f(name)
            d[: run.n, j] = np.where(v >= 0, v, np.nan)
        have = np.any(np.isfinite(d), axis=1)
        if not np.any(have):
            continue
        logged.append(name)
        step = np.flatnonzero(have)
        index = _index(step, times)
        with np.errstate(all="ignore"):
            largest, median = np.nanmax(d[have], axis=1), np.nanmedian(d[have], axis=1)
        j_worst = [i for i, _ in runs].index(worst) if worst in dict(runs) else 0
        own = d[:, j_worst]
        parts = (
            ("max", largest, rr.SeriesPoints(colors=MEANINGS[name], names="fleet max",
                                             markers="circle", marker_sizes=2.5)),
            ("median", median, rr.SeriesLines(colors=MEANINGS["actual"], names="fleet median",
                                              widths=2.0)),
        )  # fmt: skip
        for leaf, values, style in parts:
            rec.log(f"fleet/{name}/{leaf}", style, static=True)
            rec.send_columns(f"fleet/{name}/{leaf}", indexes=index,
                             columns=rr.Scalars.columns(scalars=values))  # fmt: skip
        keep = np.isfinite(own)
        if np.any(keep):
            entity = f"fleet/{name}/{car_label(worst)}"
            rec.log(
                entity,
                rr.SeriesPoints(
                    colors=identity_color(worst),
                    names=f"{car_label(worst)} (fleet-worst)",
                    markers="cross",
                    marker_sizes=3.0,
                ),
                static=True,
            )
            rec.send_columns(entity, indexes=_index(np.flatnonzero(keep), times),
                             columns=rr.Scalars.columns(scalars=own[keep]))  # fmt: skip
    return logged


def _vehicle_rows(rec: rr.RecordingStream, runs: list[tuple[int, _Run]], times: np.ndarray) -> None:
    """Each vehicle's own y_L, ψ_L (actual, delayed, predicted), d^O, d^I under vehicles/v<i>/.

    The same series, styles and names as a single run's recording (one send_columns each).
    """
    every = np.arange(len(times), dtype=np.int64)
    every_index = _index(every, times)
    wanted = set(ONE_VEHICLE_SERIES)
    for i, run in runs:
        for sub, (steps, values) in _scalar_series(run, []).items():
            if sub not in wanted:
                continue
            entity = f"vehicles/{car_label(i)}/{sub}"
            rec.log(entity, _series_style(sub), static=True)
            index = every_index if np.array_equal(steps, every) else _index(steps, times)
            if values.ndim == 2:  # the told bounds: h1, h2 per row
                column = rr.Scalars.columns(scalars=values.ravel()).partition(
                    [values.shape[1]] * len(values)
                )
            else:
                column = rr.Scalars.columns(scalars=values)
            rec.send_columns(entity, indexes=index, columns=column)


def log_tags(
    rec: rr.RecordingStream,
    runs: list[tuple[int, _Run]],
    times: np.ndarray,
    cars: list,
    colours: list[tuple[int, int, int]] | None = None,
) -> None:
    """Each car's label above its roof in the World view, in its identity colour.

    Args:
        rec: the recording.
        runs: (vehicle index, run) per car.
        times: the time [s] of every step.
        cars: (run, vehicle, label) per car, as :func:`testbed.review.recording._log_world`
            takes them; the label is the tag's text.
        colours: each car's colour (None: the identity colour of its index).
    """
    for k, ((i, run), (_, vehicle, label)) in enumerate(zip(runs, cars, strict=True)):
        ok = np.flatnonzero(np.all(np.isfinite(run.xy), axis=1))
        if not len(ok):
            continue
        z = np.full(len(ok), vehicle.body.height + 0.8)
        entity = f"world/cars/{label}/tag"
        colour = identity_color(i) if colours is None else colours[k]
        rec.send_columns(
            entity,
            indexes=_index(ok, times),
            columns=rr.Points3D.columns(positions=np.column_stack([run.xy[ok], z])),
        )
        rec.log(entity, rr.Points3D.from_fields(colors=colour, radii=0.12, labels=[label],
                                                show_labels=True),
                static=True)  # fmt: skip


def world_views(
    tracked: str,
    start: tuple[float, float, float],
    bounds_2d: tuple[tuple[float, float], tuple[float, float]],
    prefix: str = "fleet:",
    eye: tuple[float, float, float] = (16.0, 12.0, 12.0),
) -> tuple[Any, Any]:
    """The World view (its eye on one car) and the top-down map of cars on one road.

    Args:
        tracked: the entity the World view's eye follows (a car's chassis boxes).
        start: that car's first (x, y, yaw), where the eye starts.
        bounds_2d: the map's x and y ranges (:func:`testbed.review.topdown.map_bounds`).
        prefix: the views' id prefix (their ids derive from it and their names).
        eye: where the eye starts: (behind, to the left of, above) the car [m] (a platoon's
            60 m want a wider view than one car's).

    Returns:
        (World view, top-down view), ids set.
    """
    x, y, yaw = start
    back, side, up = eye
    controls = rrb.EyeControls3D(
        kind=rrb.Eye3DKind.Orbital,
        position=(
            x - back * np.cos(yaw) - side * np.sin(yaw),
            y - back * np.sin(yaw) + side * np.cos(yaw),
            up,
        ),
        look_target=(x, y, 0.8),
        eye_up=(0.0, 0.0, 1.0),
        tracking_entity=tracked,
    )
    world = rrb.Spatial3DView(
        name=WORLD_VIEW,
        origin="world",
        contents=["world/road/**", "world/reference", "world/cars/**"],
        eye_controls=controls,
        background=rrb.Background(kind="SolidColor", color=WORLD_BACKGROUND),
        line_grid=rrb.LineGrid3D(visible=False),
    )
    x_range, yy = bounds_2d
    top = rrb.Spatial2DView(
        name=TOP_VIEW,
        origin="/",
        contents=["map/**"],
        background=WORLD_BACKGROUND,
        visual_bounds=rrb.VisualBounds2D(x_range=x_range, y_range=yy),
    )
    return _with_id(world, prefix + WORLD_VIEW), _with_id(top, prefix + TOP_VIEW)


def _bounds_rows(rec: rr.RecordingStream, scenario: Any, times: np.ndarray) -> None:
    ends = np.unique(np.array([0, len(times) - 1], dtype=np.int64))
    for name, told in (
        ("d_O", scenario.controller.output_bounds),
        ("d_I", scenario.controller.input_bounds),
    ):
        if not (np.isfinite(told.low) and np.isfinite(told.high)):
            continue
        entity = f"fleet/{name}/bounds"
        names = list(DELAY_VIEWS[name][1])
        color = MEANINGS["bound"]
        rec.log(entity, rr.SeriesLines(colors=[color] * 2, names=names, widths=[1.5] * 2),
                static=True)  # fmt: skip
        values = np.tile(np.array([told.low, told.high], dtype=float), (len(ends), 1))
        rec.send_columns(
            entity,
            indexes=_index(ends, times),
            columns=rr.Scalars.columns(scalars=values.ravel()).partition([2] * len(ends)),
        )


def _one_axis(series: str, delays: dict[str, tuple[float, float]]) -> rrb.ScalarAxis | None:
    # A delay plot spans the fleet's delays and the told bounds (every step labelled).
    name = series.split("/")[1]
    return rrb.ScalarAxis(range=delays[name]) if name in delays else None


def _blueprint(
    duration: float,
    tracked: str,
    start: tuple[float, float, float],
    bounds_2d: tuple[tuple[float, float], tuple[float, float]],
    delays: dict[str, tuple[float, float]],
    events: bool,
    y_range: tuple[float, float] | None,
    worst: int = 0,
) -> rrb.Blueprint:
    world, top = world_views(tracked, start, bounds_2d)
    panel = rrb.TextDocumentView(name=FLEET_PANEL, origin="/", contents=["fleet/info"])
    left = [world, top, _with_id(panel, "fleet:" + FLEET_PANEL)]
    shares = [4, 2, 6]
    if events:
        log = rrb.TextLogView(name=EVENTS_VIEW, origin="/", contents=["events"])
        left.append(_with_id(log, "fleet:" + EVENTS_VIEW))
        shares.append(1)
    axis = time_axis(duration)
    plots = [
        rrb.TimeSeriesView(
            name=Y_VIEW, origin="/", contents=["fleet/y_L/**"], axis_x=axis,
            axis_y=None if y_range is None else rrb.ScalarAxis(range=y_range),
            plot_legend=_LEGEND,
        )
    ]  # fmt: skip
    for name, d_range in delays.items():
        plots.append(
            rrb.TimeSeriesView(name=DELAY_TITLES[name], origin="/", contents=[f"fleet/{name}/**"],
                               axis_x=axis, axis_y=rrb.ScalarAxis(range=d_range),
                               plot_legend=_LEGEND)
        )  # fmt: skip
    right = [_with_id(p, "fleet:" + p.name) for p in plots]
    v = car_label(worst)
    one = [
        _with_id(
            rrb.TimeSeriesView(name=f"{v}: {title}", origin="/",
                               contents=[f"vehicles/{v}/{series}"], axis_x=axis,
                               axis_y=_one_axis(series, delays), plot_legend=_LEGEND),
            "fleet:one:" + title,
        )
        for title, series in ONE_VIEWS.items()
        if not series.startswith("delays/") or series.split("/")[1] in delays
    ]  # fmt: skip
    tabs = rrb.Tabs(
        _with_id(rrb.Vertical(*right, row_shares=[2] + [1] * len(delays), name=FLEET_TAB),
                 "fleet:right"),
        _with_id(rrb.Vertical(*one, row_shares=[2, 2] + [1] * (len(one) - 2),
                              name=f"{ONE_TAB}: {v}"), "fleet:one"),
        active_tab=0,
    )  # fmt: skip
    root = rrb.Horizontal(
        _with_id(rrb.Vertical(*left, row_shares=shares), "fleet:left"),
        _with_id(tabs, "fleet:tabs"),
        column_shares=[2, 3],
    )
    return rrb.Blueprint(
        _with_id(root, "fleet:root"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="sim_time", play_state="following"),
    )


def write_fleet_recording(
    result: FleetResult,
    out_file: Path | str,
    ghosts: bool = False,
    application_id: str = "testbed-fleet",
) -> Path:
    """Write a fleet run's recording (see the module docstring), with its default blueprint.

    The file appears complete or not at all (written under a temporary name, then renamed).

    Args:
        result: the fleet run, its metrics computed (:func:`testbed.sim.fleet.run_fleet`).
        out_file: the ``.rrd`` to write; its directory must exist.
        ghosts: also draw every car's delayed and predicted ghost (off for a fleet: they hide
            the cars).
        application_id: Rerun application id.

    Returns:
        ``out_file``.

    Raises:
        ValueError: a vehicle's log lacks a column or has no rows, or the directory is missing.
    """
    out_file = Path(out_file)
    if not out_file.parent.is_dir():
        raise ValueError(f"{out_file}: directory {out_file.parent} does not exist")
    fleet = result.fleet
    indexed = [(int(log.meta.get("fleet_index", k)), log) for k, log in enumerate(result.logs)]
    for _, log in indexed:
        _check(log)
    runs = [(i, _Run(log)) for i, log in indexed]
    longest = max(runs, key=lambda r: r[1].n)[1]
    times = longest.f("time")
    path = build.road(fleet.scenarios[0])
    xy_all = np.vstack([run.xy for _, run in runs])
    scene = road_scene(path, xy_all)
    worst = worst_vehicle(result.vehicle_metrics)
    worst_run = dict(runs).get(worst, runs[0][1])
    ok = np.flatnonzero(np.all(np.isfinite(worst_run.xy), axis=1) & np.isfinite(worst_run.yaw))
    k = int(ok[0]) if len(ok) else 0
    start = (float(worst_run.xy[k, 0]), float(worst_run.xy[k, 1]), float(worst_run.yaw[k]))
    if len(ok) == 0:
        start = (0.0, 0.0, 0.0)
    events = _events(result, len(times))
    delays = {}
    for name, told in (
        ("d_O", fleet.scenario.controller.output_bounds),
        ("d_I", fleet.scenario.controller.input_bounds),
    ):
        d = np.concatenate([run.f(name) for _, run in runs])
        d = d[np.isfinite(d) & (d >= 0)]
        if d.size:
            # The data and the told bounds in view, a little room under and above.
            lo = min(float(d.min()), *(b for b in (told.low,) if np.isfinite(b)))
            hi = max(float(d.max()), *(b for b in (told.high,) if np.isfinite(b)))
            delays[name] = (lo - 0.4, hi + 1.2)
    y = np.concatenate([run.f("y_L") for _, run in runs])
    y = y[np.isfinite(y)]
    y_range = None
    if y.size:
        span = max(float(y.max() - y.min()), 1e-3)
        y_range = (float(y.min()) - 0.1 * span, float(y.max()) + 0.3 * span)
    duration = float(times[-1]) if np.isfinite(times[-1]) else 0.0
    tracked = f"/world/cars/{car_label(worst)}/car/chassis/boxes"
    blueprint = _blueprint(
        duration, tracked, start, map_bounds(xy_all, label_row(scene, xy_all)), delays,
        bool(events), y_range, worst,
    )  # fmt: skip
    m = result.metrics
    name = f"{m['scenario']} · fleet of {m['fleet_size']} · {m['controller']} · seed {m['seed']}"
    cars = [(run, fleet.scenarios[i].plant.vehicle, car_label(i)) for i, run in runs]

    def write(tmp: Path) -> None:
        rec = rr.RecordingStream(
            application_id,
            recording_id=recording_id(result.logs[0], application_id),
            send_properties=False,
            batcher_config=deterministic_batcher(),
        )
        rec.save(tmp, default_blueprint=blueprint)
        rec.send_recording_name(name)
        _log_world(rec, cars, path, times, scene, ghosts=ghosts, named=True, path_labels=False)
        _series_rows(rec, runs, times, worst)
        _vehicle_rows(rec, runs, times)
        log_tags(rec, runs, times, cars)
        _bounds_rows(rec, fleet.scenario, times)
        text = fleet_panel_markdown(result)
        rec.log("fleet/info", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN),
                static=True)  # fmt: skip
        if events:
            steps = np.array([e[0] for e in events], dtype=np.int64)
            rec.send_columns(
                "events",
                indexes=_index(steps, times),
                columns=rr.TextLog.columns(text=[e[2] for e in events],
                                           level=[e[1] for e in events]),
            )  # fmt: skip
        rec.disconnect()

    return write_file(out_file, write)
