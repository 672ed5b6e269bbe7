"""A platoon run's Rerun recording: every vehicle's speed, gap, gap error, commands and delays.

Written after the run (:func:`write_platoon_recording`) from the run's per-step table, the one
``platoon.csv`` holds (:func:`testbed.sim.platoon.platoon_table`), its metrics and its scenario:
either a :class:`~testbed.sim.platoon.PlatoonResult` just run or a run directory. Columnar as a
single run's recording (:mod:`testbed.review.recording`), on the same two timelines (``step``,
``sim_time``). The vehicles are ``v0`` (the leader) … ``vN`` (follower N), the leader in a
neutral light grey, follower i in identity colour i − 1 (:mod:`testbed.review.identities`;
``platoon.png`` draws them alike, its leader near-black on white). Entities (paths without
Rerun's leading ``/``):

* ``platoon/gap_error/v<i>`` — follower i's gap error e_i = d_i − r − h·v_i [m], its legend
  naming its ℓ2 amplification ‖e_i‖₂ / ‖e_(i−1)‖₂; ``platoon/gap_error/zero`` the line e = 0;
* ``platoon/speed/v<i>`` — every vehicle's speed v [m/s];
* ``platoon/accel/v<i>`` — every vehicle's applied acceleration command [m/s²];
* ``platoon/d_O/v<i>``, ``platoon/d_I/v<i>`` — each vehicle's delays [steps] (points; the
  leader, steered on board, gets no command and has no d^I);
* on the MuJoCo plant ``platoon/y_L/v<i>`` — each car's preview offset from the road [m], kept
  on board or steered from the cloud (``platoon.steering``);
* ``vehicles/v<i>/gap/{gap,reference}`` — follower i's gap d_i and its reference r + h·v_i
  [m]; ``vehicles/v<i>/accel/{u_cmd,u_applied,a}`` — its commanded and applied acceleration
  and its true one [m/s²]; ``vehicles/v<i>/delays/{d_O,d_I}`` [steps]; in the meanings'
  colours (:mod:`testbed.review.palette`);
* ``platoon/info`` — the platoon panel (Markdown, :func:`platoon_panel_markdown`);
  ``events`` — a text log: the collision, the stop, a failure, the plant's warnings;
* on the MuJoCo plant the world, as a fleet's recording draws it (the same code,
  :func:`testbed.review.recording._log_world`): ``world/road/*``, ``world/reference``,
  ``world/cars/v<i>/…`` every car's SUV posed from ``world_x``, ``world_y``, ``yaw`` (its
  roll from the yaw rate, its wheels from ``steer``), trail and tag, and ``map/**`` the
  top-down map with every car's footprint and driven path;
* on the point-mass plant ``formation/cars`` — a 1-D strip of the platoon: each vehicle a box
  of length L with its front bumper at x_i − x_0 (the leader's front at 0, driving to the
  right), and ``formation/reference`` follower i's reference front bumper
  x_(i−1) − L − r − h·v_i (a tick; the box ahead of it is a follower too close).

The default blueprint: left the World view (its eye on the middle car, far enough back to see
the platoon) and the top-down map (MuJoCo) or the formation strip (point masses), the platoon
panel and the events; right four tabs: *Platoon* (open: the gap errors, large, over the speeds,
the applied accelerations and the delays), *Gaps* (each follower's gap and reference), *Commands*
(each vehicle's commanded, applied and true acceleration), *Delays* (each vehicle's d^O, d^I),
and on MuJoCo *Lane keeping* (every car's y_L); every time axis linked and in seconds
(``sim_time``). A recording imports no MuJoCo.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
import rerun as rr
import rerun.blueprint as rrb

from testbed.config.platoon import STEERING_ON_BOARD
from testbed.outputs import write_file
from testbed.review.fleet_recording import car_label, log_tags, world_views
from testbed.review.identities import identity_color
from testbed.review.palette import MEANINGS, WORLD_BACKGROUND
from testbed.review.recording import (
    _index,
    _log_world,
    _Run,
    _with_id,
    deterministic_batcher,
    time_axis,
)
from testbed.review.topdown import label_row, map_bounds
from testbed.review.world import road_scene
from testbed.sim.recorder import RunLog

if TYPE_CHECKING:
    from testbed.config.schema import Scenario
    from testbed.sim.platoon import PlatoonResult

__all__ = [
    "LEADER_COLOR",
    "PLATOON_PANEL",
    "platoon_panel_markdown",
    "vehicle_color",
    "vehicle_name",
    "write_platoon_recording",
]

# The leader's colour: neutral, apart from the followers' identities (platoon.png's near-black
# on white is this light grey on the viewer's dark background).
LEADER_COLOR = (225, 225, 225)
PLATOON_PANEL = "Platoon"
EVENTS_VIEW = "Events"
FORMATION_VIEW = "Formation: x_i − x_0 [m] (ticks: reference front bumpers)"
E_VIEW = "Gap error e_i = d_i − r − h·v_i [m]"
V_VIEW = "Speed v [m/s]"
A_VIEW = "Applied acceleration u [m/s²]"
D_VIEWS = {"d_O": "d^O, uplink [steps]", "d_I": "d^I, downlink [steps]"}
D_VIEW = "d^O uplink (circles), d^I downlink (crosses) [steps], in the vehicles' colours"
_MARKERS = {"d_O": ("circle", 2.5), "d_I": ("cross", 3.5)}
Y_VIEW = "y_L, lane keeping [m]"
_LEGEND = rrb.PlotLegend(corner=rrb.Corner2D.RightTop, visible=True)
# The overview's delay plots are too low for a legend of every vehicle: their colours are the
# vehicles' of the plots above, and hovering names a point.
_NO_LEGEND = rrb.PlotLegend(visible=False)
# The World view's eye: behind, right of and above the middle car [m], seeing the platoon from
# the side (driving to the right), so that the gaps show.
EYE = (10.0, -42.0, 20.0)
_ID = "platoon:"


def vehicle_name(index: int) -> str:
    """Vehicle ``index``'s name in the legends: ``v0 leader``, ``v<i> follower <i>``."""
    return f"{car_label(index)} " + ("leader" if index == 0 else f"follower {index}")


def vehicle_color(index: int) -> tuple[int, int, int]:
    """Vehicle ``index``'s colour: the leader's own, follower i identity colour i − 1."""
    return LEADER_COLOR if index == 0 else identity_color(index - 1)


def _fmt(value: Any, fmt: str = "{:.3f}") -> str:
    """``value`` formatted; ``-`` for none, ``∞`` for an infinite one (a ratio to a zero norm)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float) and math.isinf(value):
        return "∞" if value > 0 else "−∞"
    return fmt.format(value)


def platoon_panel_markdown(metrics: dict[str, Any], scenario: Scenario, n_steps: int) -> str:
    """The platoon panel: what the platoon is, whether it is string stable, its margins.

    Args:
        metrics: the run's ``metrics.json`` (:func:`testbed.sim.platoon.platoon_metrics` and
            the run's own keys).
        scenario: the run's scenario.
        n_steps: the steps run.

    Returns:
        Markdown: the scenario, plant, controller, gap source, h and r, the status; the
        verdict (worst amplification, string stable or not), the minimum gap and
        time-to-collision, the collisions; per follower ‖e_i‖₂, the amplification, the mean
        d^O and d^I; the cells (on a ``[platoon.cell]``), the events.
    """
    m, pc, plant = metrics, scenario.platoon, scenario.plant
    assert pc is not None
    dt = scenario.network.control_period
    if plant.kind == "mujoco":
        what = f"MuJoCo, {plant.vehicle.name} SUVs (L = {plant.vehicle.body.length:g} m), "
        if pc.steering == STEERING_ON_BOARD:
            what += "lane keeping on board (the [controller]'s LQR gain)"
        else:
            what += f"steered from the cloud by **{pc.steering}** over each car's delayed links"
    else:
        what = f"point masses (L = {pc.length:g} m, actuator lag τ = {pc.actuator_lag:g} s)"
    ref = m.get("controller_ref")
    controller = f"**{m['controller']}**" + (f" ({ref})" if ref and ref != m["controller"] else "")
    worst = m.get("worst_amplification")
    stable = m.get("string_stable")
    verdict = (
        "-" if stable is None else ("**string stable**" if stable else "**not string stable**")
    )
    amp = m.get("amplification") or []
    j_worst = max(
        (j for j, a in enumerate(amp) if a is not None), key=lambda j: amp[j], default=None
    )
    lines = [
        f"## {m['scenario']} · platoon of 1 + {m['followers']} · {m['controller']} · "
        f"seed {m['seed']}",
        "",
        f"- plant: {what}",
        f"- followers' controller {controller} in the cloud, gap source **{m['gap']}**, "
        f"spacing d_ref = r + h·v, h = **{m['time_gap']:g} s**, r = {pc.standstill:g} m"
        + ("" if pc.model_lag is None else f", told τ = **{pc.told_lag:g} s**"),
        f"- status **{m['status']}** ({n_steps} of {m['n_steps_planned']} steps, "
        f"{n_steps * dt:.1f} s)"
        + (f", stopped: {m['stop_reason']}" if m.get("stop_reason") else ""),
        f"- worst amplification ‖e_i‖₂/‖e_(i−1)‖₂ **{_fmt(worst, '{:.4f}')}**"
        + ("" if j_worst is None else f" ({car_label(j_worst + 1)})")
        + f": {verdict}",
        f"- min gap **{_fmt(m.get('min_gap'))} m** ({car_label(m['min_gap_follower'])}), "
        + (
            "no follower closes in"
            if m.get("min_ttc") is None
            else f"min time-to-collision **{_fmt(m['min_ttc'], '{:.3g}')} s**"
        )
        + ", "
        f"collisions **{m['collisions']}**",
    ]
    for e in m.get("events", []):
        if e.get("kind") == "collision":
            a, b = e["vehicles"]
            lines.append(f"  - {car_label(a)} and {car_label(b)} touched at t = {e['t']:.2f} s")
    for side, c in (m.get("cell") or {}).items():
        lines.append(
            f"- cell {side}: utilisation **{c['utilisation']:.3f}**, queue p50 "
            f"{c['queue_p50']:g} / p99 {c['queue_p99']:g} packets"
        )
    lines += [
        "",
        "| follower | ‖e_i‖₂ [m·s^½] | amplification | mean d^O | mean d^I [steps] |",
        "|---|---:|---:|---:|---:|",
    ]
    norms = m.get("gap_error_norm") or []
    d_o, d_i = m.get("mean_d_O") or [], m.get("mean_d_I") or []
    for j, norm in enumerate(norms):
        a = amp[j] if j < len(amp) else None
        cells = (
            _fmt(norm, "{:.4f}" if norm is None or norm >= 1e-3 else "{:.2g}"),  # 1e-12: no error
            "-" if a is None else _fmt(a, "{:.4f}") + (" > 1" if a > 1 else ""),
            _fmt(d_o[j] if j < len(d_o) else None, "{:.2f}"),
            _fmt(d_i[j] if j < len(d_i) else None, "{:.2f}"),
        )
        lines.append(f"| {vehicle_name(j + 1)} | {' | '.join(cells)} |")
    warnings = m.get("warnings") or []
    if warnings:
        lines += ["", *(f"- warning: {w}" for w in warnings)]
    if m.get("error"):
        lines += ["", f"- error: {m['error']}"]
    return "\n".join(lines) + "\n"


def _events(metrics: dict[str, Any], n: int) -> list[tuple[int, str, str]]:
    """(step, level, text) of the run's events: collisions, the stop, a failure, warnings."""
    out = []
    for e in metrics.get("events", []):
        if e.get("kind") == "collision":
            a, b = e["vehicles"]
            text = f"collision: {car_label(a)} and {car_label(b)} touched at t = {e['t']:.2f} s"
            out.append((min(int(e["step"]), n - 1), "ERROR", text))
    last = max(n - 1, 0)
    reason = metrics.get("stop_reason") or ""
    if reason and not reason.startswith("collision"):
        out.append((last, "WARN", f"stopped: {reason}"))
    if metrics.get("error"):
        out.append((last, "ERROR", f"error: {metrics['error']}"))
    out += [(last, "WARN", w) for w in metrics.get("warnings") or []]
    return sorted(out)


class _Vehicles:
    """The platoon table's columns per vehicle, (n, N) arrays, leader first."""

    def __init__(self, frame: pd.DataFrame) -> None:
        ids = np.sort(frame["vehicle"].unique())
        if len(ids) < 2 or not np.array_equal(ids, np.arange(len(ids))):
            raise ValueError(f"platoon table: vehicles {list(ids)}; expected 0 … N, N ≥ 1")
        groups = [frame[frame["vehicle"] == i].sort_values("time", kind="stable") for i in ids]
        self.n = len(groups[0])
        if self.n == 0 or any(len(g) != self.n for g in groups):
            raise ValueError("platoon table: every vehicle needs the same steps, at least one")
        self.size = len(ids)
        self.columns = [c for c in frame.columns if c not in ("time", "vehicle")]
        self._data = {
            c: np.column_stack([g[c].to_numpy(dtype=float) for g in groups]) for c in self.columns
        }
        self.times = groups[0]["time"].to_numpy(dtype=float)

    def __getitem__(self, column: str) -> np.ndarray:
        return self._data[column]

    def has(self, column: str) -> bool:
        """Whether the table has ``column`` (the MuJoCo plant's lateral ones)."""
        return column in self._data


class _Rows:
    """The rows of a recording, kept in order until its sink is set (``log``, ``send_columns``)."""

    def __init__(self) -> None:
        self._calls: list[tuple[str, tuple[Any, ...], dict[str, Any]]] = []

    def log(self, *args: Any, **kwargs: Any) -> None:
        """As :meth:`rerun.RecordingStream.log`, later."""
        self._calls.append(("log", args, kwargs))

    def send_columns(self, *args: Any, **kwargs: Any) -> None:
        """As :meth:`rerun.RecordingStream.send_columns`, later."""
        self._calls.append(("send_columns", args, kwargs))

    def send(self, rec: rr.RecordingStream) -> None:
        """Send every row kept, in order."""
        for method, args, kwargs in self._calls:
            getattr(rec, method)(*args, **kwargs)


def _send(rec: Any, entity: str, values: np.ndarray, times: np.ndarray, style: Any) -> bool:
    """One scalar series (its finite samples) and its static style; False when none."""
    keep = np.flatnonzero(np.isfinite(values))
    if not len(keep):
        return False
    rec.log(entity, style, static=True)
    rec.send_columns(entity, indexes=_index(keep, times),
                     columns=rr.Scalars.columns(scalars=values[keep]))  # fmt: skip
    return True


def _span(values: list[np.ndarray], pad: float = 0.1, top: float = 0.3) -> tuple[float, float]:
    """A y range over the finite values, ``pad`` of the span below and ``top`` above."""
    v = np.concatenate([np.ravel(x) for x in values]) if values else np.zeros(0)
    v = v[np.isfinite(v)]
    if not v.size:
        return (-1.0, 1.0)
    lo, hi = float(v.min()), float(v.max())
    span = max(hi - lo, 1e-3)
    return (lo - pad * span, hi + top * span)


def _series(
    rec: Any,
    veh: _Vehicles,
    metrics: dict[str, Any],
    h: float,
    r: float,
) -> dict[str, Any]:
    """Every scalar series; returns what the blueprint needs (y ranges, which were logged)."""
    times, n, size = veh.times, veh.n, veh.size
    ends = np.unique(np.array([0, n - 1], dtype=np.int64))
    amp = metrics.get("amplification") or []
    gap, v = veh["gap"], veh["v"]
    e = gap - r - h * v
    ranges: dict[str, tuple[float, float]] = {}
    logged: dict[str, list[str]] = {}
    rec.log("platoon/gap_error/zero", rr.SeriesLines(colors=MEANINGS["reference"], names="e = 0",
                                                     widths=1.0), static=True)  # fmt: skip
    rec.send_columns("platoon/gap_error/zero", indexes=_index(ends, times),
                     columns=rr.Scalars.columns(scalars=np.zeros(len(ends))))  # fmt: skip
    for i in range(1, size):
        a = amp[i - 1] if i - 1 < len(amp) else None
        note = "" if a is None else f", ‖e‖₂ ratio {a:.3f}"
        style = rr.SeriesLines(colors=vehicle_color(i), names=vehicle_name(i) + note, widths=2.0)
        _send(rec, f"platoon/gap_error/{car_label(i)}", e[:, i], times, style)
    # Room above the curves for the legend (top right).
    ranges["e"] = _span([e[:, 1:], np.zeros(1)], 0.1, 0.6)
    for i in range(size):
        width = 2.5 if i == 0 else 1.5
        style = rr.SeriesLines(colors=vehicle_color(i), names=vehicle_name(i), widths=width)
        _send(rec, f"platoon/speed/{car_label(i)}", v[:, i], times, style)
        style = rr.SeriesLines(colors=vehicle_color(i), names=vehicle_name(i), widths=width)
        _send(rec, f"platoon/accel/{car_label(i)}", veh["u_applied"][:, i], times, style)
    ranges["v"] = _span([v], 0.1, 0.9)
    ranges["a"] = _span([veh["u_applied"]], 0.1, 0.9)
    for name in ("d_O", "d_I"):
        d = np.where(veh[name] >= 0, veh[name], np.nan)
        logged[name] = []
        for i in range(size):
            marker, size_px = _MARKERS[name]
            style = rr.SeriesPoints(colors=vehicle_color(i), names=f"{vehicle_name(i)} {name}",
                                    markers=marker, marker_sizes=size_px)  # fmt: skip
            if _send(rec, f"platoon/{name}/{car_label(i)}", d[:, i], times, style):
                logged[name].append(car_label(i))
            own = rr.SeriesPoints(colors=MEANINGS[name], names=f"{name.replace('_', '^')} [steps]",
                                  markers=marker, marker_sizes=size_px)  # fmt: skip
            _send(rec, f"vehicles/{car_label(i)}/delays/{name}", d[:, i], times, own)
        finite = d[np.isfinite(d)]
        if finite.size:
            ranges[name] = (float(finite.min()) - 0.4, float(finite.max()) + 1.2)
    if veh.has("y_L"):
        for i in range(size):
            style = rr.SeriesLines(colors=vehicle_color(i), names=vehicle_name(i), widths=1.5)
            _send(rec, f"platoon/y_L/{car_label(i)}", veh["y_L"][:, i], times, style)
        ranges["y_L"] = _span([veh["y_L"]], 0.1, 0.9)
    for i in range(1, size):
        root = f"vehicles/{car_label(i)}/gap"
        _send(
            rec,
            f"{root}/gap",
            gap[:, i],
            times,
            rr.SeriesLines(colors=MEANINGS["actual"], names=f"gap d_{i} [m]", widths=2.5),
        )
        _send(rec, f"{root}/reference", r + h * v[:, i], times,
              rr.SeriesLines(colors=MEANINGS["reference"], names=f"r + h·v_{i} [m]",
                             widths=1.5))  # fmt: skip
    # One y range for every follower's gap plot, one for every vehicle's accelerations: the
    # plots one above the other compare at a glance (an amplification is a taller curve).
    ranges["gap"] = _span([gap[:, 1:], r + h * v[:, 1:]], 0.1, 0.45)
    ranges["accel"] = _span([veh[c] for c in ("a", "u_applied", "u_cmd")], 0.1, 0.55)
    for i in range(size):
        root = f"vehicles/{car_label(i)}/accel"
        for leaf, meaning, label, width in (
            ("a", "actual", "a, true [m/s²]", 1.0),
            ("u_applied", "applied", "u applied [m/s²]", 2.5),
            ("u_cmd", "command", "u commanded [m/s²]", 1.5),
        ):
            _send(rec, f"{root}/{leaf}", veh[leaf][:, i], times,
                  rr.SeriesLines(colors=MEANINGS[meaning], names=label, widths=width))  # fmt: skip
    return {"ranges": ranges, "delays": logged}


def _formation(rec: Any, veh: _Vehicles, length: float, h: float, r: float) -> Any:
    """The point masses' 1-D strip (the module docstring); returns its view's bounds."""
    x, v, times = veh["x"], veh["v"], veh.times
    rel = x - x[:, :1]  # the leader's front bumper at 0
    ok = np.flatnonzero(np.all(np.isfinite(rel), axis=1))
    size = veh.size
    centers = np.zeros((len(ok), size, 2))
    centers[:, :, 0] = rel[ok] - length / 2
    rec.send_columns("formation/cars", indexes=_index(ok, times),
                     columns=rr.Boxes2D.columns(centers=centers.reshape(-1, 2)).partition(
                         [size] * len(ok)))  # fmt: skip
    rec.log(
        "formation/cars",
        rr.Boxes2D.from_fields(
            half_sizes=[[length / 2, 0.9]] * size,
            colors=[vehicle_color(i) for i in range(size)],
            labels=[car_label(i) for i in range(size)],
            show_labels=True,
            radii=0.25,
        ),
        static=True,
    )
    # Follower i's reference front bumper: x_(i−1) − L − r − h·v_i.
    ticks = rel[:, :-1] - length - r - h * v[:, 1:]
    k = len(ok)
    strips = np.zeros((k, size - 1, 2, 2))
    strips[:, :, 0, 0] = strips[:, :, 1, 0] = ticks[ok]
    strips[:, :, 0, 1], strips[:, :, 1, 1] = -2.0, 2.0
    rec.send_columns("formation/reference", indexes=_index(ok, times),
                     columns=rr.LineStrips2D.columns(strips=strips.reshape(-1, 2, 2)).partition(
                         [size - 1] * k))  # fmt: skip
    style = rr.LineStrips2D.from_fields(colors=MEANINGS["reference"], radii=0.2)
    rec.log("formation/reference", style, static=True)
    lo = float(np.nanmin(rel)) - length - 4.0 if np.any(np.isfinite(rel)) else -50.0
    # A strip: as wide as the platoon, its height a tenth of that (the view keeps the aspect).
    return rrb.VisualBounds2D(x_range=(lo, 4.0), y_range=(-0.05 * (4.0 - lo), 0.05 * (4.0 - lo)))


def _world(
    rec: Any, veh: _Vehicles, scenario: Scenario
) -> tuple[str, tuple[float, float, float], Any]:
    """Every SUV, its trail, tag and the map, by the fleet's code; (tracked, start, bounds)."""
    from testbed.sim.platoon import platoon_road

    dt, times, size = scenario.network.control_period, veh.times, veh.size
    runs = []
    for i in range(size):
        yaw = veh["yaw"][:, i]
        rate = np.gradient(np.unwrap(yaw), dt) if veh.n > 1 else np.zeros(veh.n)
        frame = pd.DataFrame({"pos_x": veh["world_x"][:, i], "pos_y": veh["world_y"][:, i],
                              "yaw": yaw, "r": rate, "steer": veh["steer"][:, i]})  # fmt: skip
        runs.append((i, _Run(RunLog(frame, {"dt": dt}))))
    path = platoon_road(scenario)
    xy_all = np.vstack([run.xy for _, run in runs])
    scene = road_scene(path, xy_all)
    vehicle = scenario.plant.vehicle
    cars = [(run, vehicle, car_label(i)) for i, run in runs]
    colours = [vehicle_color(i) for i in range(size)]
    _log_world(rec, cars, path, times, scene, ghosts=False, named=True, path_labels=False,
               colours=colours)  # fmt: skip
    log_tags(rec, runs, times, cars, colours)
    middle = size // 2
    run = runs[middle][1]
    ok = np.flatnonzero(np.all(np.isfinite(run.xy), axis=1) & np.isfinite(run.yaw))
    start = (0.0, 0.0, 0.0)
    if len(ok):
        k = int(ok[0])
        start = (float(run.xy[k, 0]), float(run.xy[k, 1]), float(run.yaw[k]))
    tracked = f"/world/cars/{car_label(middle)}/car/chassis/boxes"
    return tracked, start, map_bounds(xy_all, label_row(scene, xy_all))


def _plot(
    name: str,
    contents: list[str],
    axis: Any,
    y_range: tuple[float, float] | None,
    legend: Any = _LEGEND,
) -> Any:
    view = rrb.TimeSeriesView(
        name=name, origin="/", contents=contents, axis_x=axis,
        axis_y=None if y_range is None else rrb.ScalarAxis(range=y_range), plot_legend=legend,
    )  # fmt: skip
    return _with_id(view, _ID + name)


def _blueprint(
    veh: _Vehicles,
    info: dict[str, Any],
    left: list[Any],
    shares: list[int],
    active_tab: int = 0,
) -> rrb.Blueprint:
    size, ranges = veh.size, info["ranges"]
    axis = time_axis(float(veh.times[-1]))
    labels = [car_label(i) for i in range(size)]
    followers = labels[1:]
    overview = [
        _plot(E_VIEW, ["platoon/gap_error/zero"] + [f"platoon/gap_error/{v}" for v in followers],
              axis, ranges["e"]),
        _plot(V_VIEW, [f"platoon/speed/{v}" for v in labels], axis, ranges["v"]),
        _plot(A_VIEW, [f"platoon/accel/{v}" for v in labels], axis, ranges["a"]),
    ]  # fmt: skip
    row_shares = [8, 6, 6]
    d_all = [r for k, r in ranges.items() if k in D_VIEWS]
    d_range = (min(r[0] for r in d_all), max(r[1] for r in d_all)) if d_all else None
    d_contents = [f"platoon/{name}/{v}" for name in D_VIEWS for v in info["delays"].get(name, [])]
    if d_contents:
        overview.append(_plot(D_VIEW, d_contents, axis, d_range, _NO_LEGEND))
        row_shares.append(3)
    gaps = [
        _plot(f"{vehicle_name(i)}: gap d_{i} and r + h·v_{i} [m]",
              [f"vehicles/{car_label(i)}/gap/**"], axis, ranges["gap"])
        for i in range(1, size)
    ]  # fmt: skip
    commands = [
        _plot(f"{vehicle_name(i)}: acceleration [m/s²]", [f"vehicles/{car_label(i)}/accel/**"],
              axis, ranges["accel"])
        for i in range(size)
    ]  # fmt: skip
    delays = [
        _plot(f"{vehicle_name(i)}: d^O, d^I [steps]", [f"vehicles/{car_label(i)}/delays/**"],
              axis, d_range)
        for i in range(size)
    ]  # fmt: skip
    tabs = [
        _with_id(rrb.Vertical(*overview, row_shares=row_shares, name="Platoon"), _ID + "tab:1"),
        _with_id(rrb.Vertical(*gaps, name="Gaps"), _ID + "tab:2"),
        _with_id(rrb.Vertical(*commands, name="Commands"), _ID + "tab:3"),
        _with_id(rrb.Vertical(*delays, name="Delays"), _ID + "tab:4"),
    ]
    if "y_L" in ranges:
        lane = _plot(Y_VIEW, [f"platoon/y_L/{v}" for v in labels], axis, ranges["y_L"])
        tabs.append(_with_id(rrb.Vertical(lane, name="Lane keeping"), _ID + "tab:5"))
    root = rrb.Horizontal(
        _with_id(rrb.Vertical(*left, row_shares=shares), _ID + "left"),
        _with_id(rrb.Tabs(*tabs, active_tab=min(active_tab, len(tabs) - 1)), _ID + "tabs"),
        column_shares=[2, 3],
    )
    return rrb.Blueprint(
        _with_id(root, _ID + "root"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="sim_time", play_state="following"),
    )


def _inputs(
    source: PlatoonResult | Path | str, scenario: Scenario | None
) -> tuple[pd.DataFrame, dict[str, Any], Scenario]:
    """(the platoon table, the metrics, the scenario) of a result or a run directory."""
    if isinstance(source, str | Path):
        run_dir = Path(source)
        missing = [f for f in ("platoon.csv", "metrics.json", "scenario.toml")
                   if not (run_dir / f).is_file()]  # fmt: skip
        if missing:
            raise ValueError(f"{run_dir}: not a platoon's run directory (no {', '.join(missing)})")
        if scenario is None:
            from testbed.config import load_scenario

            scenario = load_scenario(run_dir / "scenario.toml")
        frame = pd.read_csv(run_dir / "platoon.csv")
        metrics = json.loads((run_dir / "metrics.json").read_text())
        return frame, metrics, scenario
    if scenario is None:
        raise ValueError("scenario: needed with a PlatoonResult (the run directory has its own)")
    from testbed.sim.platoon import platoon_table

    return platoon_table(source, scenario.network.control_period), source.metrics, scenario


def write_platoon_recording(
    source: PlatoonResult | Path | str,
    out_file: Path | str,
    scenario: Scenario | None = None,
    application_id: str = "testbed-platoon",
    active_tab: int = 0,
) -> Path:
    """Write a platoon run's recording (see the module docstring), with its default blueprint.

    The file appears complete or not at all (written under a temporary name, then renamed).

    Args:
        source: the run (:func:`testbed.sim.platoon.run_platoon`) or its run directory
            (``platoon.csv``, ``metrics.json``, ``scenario.toml``).
        out_file: the ``.rrd`` to write; its directory must exist.
        scenario: the run's scenario (needed with a result; a run directory's by default).
        application_id: Rerun application id.
        active_tab: the right-hand tab the viewer opens (0: *Platoon*; 1 *Gaps*, 2
            *Commands*, 3 *Delays*, 4 *Lane keeping*).

    Returns:
        ``out_file``.

    Raises:
        ValueError: the directory is missing, the run directory is not a platoon's, the table
            lacks vehicles or steps.
    """
    out_file = Path(out_file)
    if not out_file.parent.is_dir():
        raise ValueError(f"{out_file}: directory {out_file.parent} does not exist")
    frame, metrics, scenario = _inputs(source, scenario)
    pc = scenario.platoon
    if pc is None:
        raise ValueError(f"{scenario.name}: has no [platoon]")
    veh = _Vehicles(frame)
    h, r = float(pc.time_gap), float(pc.standstill)
    from testbed.sim.platoon import platoon_length

    mujoco = veh.has("world_x") and scenario.plant.kind == "mujoco"
    events = _events(metrics, veh.n)
    stamp = {k: v for k, v in metrics.items() if k not in ("wall_time_s", "recording")}
    digest = hashlib.sha256(json.dumps(stamp, sort_keys=True, default=str).encode()).hexdigest()
    rec_id = (
        f"platoon-{metrics.get('controller', 'run')}-seed{metrics.get('seed', 0)}-{digest[:12]}"
    )
    name = (
        f"{metrics['scenario']} · platoon of 1 + {metrics['followers']} · "
        f"{metrics['controller']} · seed {metrics['seed']}"
    )

    def write(tmp: Path) -> None:
        # The blueprint's ranges come from the data: the rows are built first, sent after
        # the file's sink is set (Rerun wants it before any row).
        rows = _Rows()
        info = _series(rows, veh, metrics, h, r)
        panel = rrb.TextDocumentView(name=PLATOON_PANEL, origin="/", contents=["platoon/info"])
        panel = _with_id(panel, _ID + PLATOON_PANEL)
        if mujoco:
            tracked, start, bounds = _world(rows, veh, scenario)
            world, top = world_views(tracked, start, bounds, prefix=_ID, eye=EYE)
            left, shares = [world, top, panel], [4, 2, 5]
        else:
            strip = _formation(rows, veh, platoon_length(scenario), h, r)
            view = rrb.Spatial2DView(name=FORMATION_VIEW, origin="/", contents=["formation/**"],
                                     background=WORLD_BACKGROUND, visual_bounds=strip)  # fmt: skip
            left, shares = [_with_id(view, _ID + "formation"), panel], [2, 6]
        if events:
            log = rrb.TextLogView(name=EVENTS_VIEW, origin="/", contents=["events"])
            left.append(_with_id(log, _ID + EVENTS_VIEW))
            shares.append(1)
        rec = rr.RecordingStream(application_id, recording_id=rec_id, send_properties=False,
                                 batcher_config=deterministic_batcher())  # fmt: skip
        rec.save(tmp, default_blueprint=_blueprint(veh, info, left, shares, active_tab))
        rec.send_recording_name(name)
        rows.send(rec)
        text = platoon_panel_markdown(metrics, scenario, veh.n)
        rec.log("platoon/info", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN),
                static=True)  # fmt: skip
        if events:
            steps = np.array([e[0] for e in events], dtype=np.int64)
            rec.send_columns(
                "events",
                indexes=_index(steps, veh.times),
                columns=rr.TextLog.columns(text=[e[2] for e in events],
                                           level=[e[1] for e in events]),
            )  # fmt: skip
        rec.disconnect()

    return write_file(out_file, write)
