"""A sweep's own Rerun recording (``summary.rrd``): the controllers compared on one time line.

Rerun does not overlay separate recordings, so a sweep writes one more. Per scenario (a tab
each), on the ``sim_time`` time line [s]:

* y_L, ψ_L and the road-wheel angle δ: per controller the **median** over the runs that did
  not diverge (a wide line) and the band between the 25th and 75th percentile (two thin lines:
  Rerun draws no filled band), in the controller's identity colour
  (:mod:`testbed.review.identities`); every **diverged** run a thin line to where it stopped,
  its stop a cross (drawn at the plot's edge when beyond it), the legend saying
  ``k/N diverged``; the zero line (the reference). The y range is that of the runs that did
  not diverge, with headroom: a diverging run's ±5 m does not flatten the others into a line.
* d^O and d^I: the median delay over all runs at each step and the bounds the controllers
  were told.
* A panel with the sweep's full summary table, under the plots and as wide as the window.

Every series is named by controller, statistic, state and unit (``lqr median, IQR,
3 runs, y_L [m]``: the median and its band share one legend entry), every plot has its legend.
Failed runs (no time series) are counted in the table, not drawn.

Entities: ``sweep/<scenario>/<state>/<controller>/{median,iqr,diverged}`` (``diverged``: one
instance per diverged run), ``sweep/<scenario>/<state>/{zero,stops}`` and
``sweep/<scenario>/delays/{d_O,d_I}/{median,bounds}``.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import rerun as rr
import rerun.blueprint as rrb

from testbed.outputs import write_file
from testbed.review.identities import IDENTITY_COLORS, identity_color
from testbed.review.palette import MEANINGS
from testbed.review.recording import deterministic_batcher, time_axis

__all__ = ["STATES", "series_color", "write_summary_recording"]

_ID_NAMESPACE = uuid.UUID("0d3c1f3e-6a0e-4d7c-9f1e-2b7d5c9a4e11")
# state column → (symbol, unit, plot title part)
STATES = {
    "y_L": ("y_L", "m", "y_L [m]"),
    "psi_L": ("ψ_L", "rad", "ψ_L [rad]"),
    "steer": ("δ", "rad", "δ, road wheels [rad]"),
}
_DELAYS = {"d_O": ("d^O", "h^O", "output"), "d_I": ("d^I", "h^I", "input")}
_COLUMNS = ["step", "time", "psi_L", "y_L", "steer", "d_O", "d_I"]
_LEGEND = rrb.PlotLegend(corner=rrb.Corner2D.RightTop, visible=True)


def series_color(controller_index: int) -> tuple[int, int, int]:
    """The colour of a controller's series: its identity colour (:mod:`.identities`)."""
    return identity_color(controller_index)


def _with_id(part: Any, name: str) -> Any:
    part.id = uuid.uuid5(_ID_NAMESPACE, name)
    return part


def _read(run_dir: Path) -> pd.DataFrame | None:
    from testbed.sim.sweep import read_timeseries

    try:
        return read_timeseries(run_dir, _COLUMNS)
    except (OSError, ValueError, KeyError):
        try:  # a run written before the steering or delay columns: what there is
            return read_timeseries(run_dir, ["step", "time", "psi_L", "y_L"])
        except (OSError, ValueError, KeyError):
            return None


@dataclass
class _Run:
    scenario: str
    controller: str
    seed: int
    diverged: bool
    frame: pd.DataFrame


def _band(frames: list[pd.DataFrame], column: str) -> tuple[np.ndarray, np.ndarray] | None:
    """Per step: times (m,) [s] and the 25th, 50th and 75th percentile (m, 3) over the runs."""
    frames = [f for f in frames if column in f.columns and len(f)]
    if not frames:
        return None
    m = min(len(f) for f in frames)
    values = np.column_stack([f[column].to_numpy(dtype=float)[:m] for f in frames])
    ok = np.all(np.isfinite(values), axis=1)
    if not np.any(ok):
        return None
    q = np.percentile(values[ok], [25, 50, 75], axis=1).T
    return frames[0]["time"].to_numpy(dtype=float)[:m][ok], q


def _padded(runs: list[_Run], column: str) -> tuple[np.ndarray, np.ndarray]:
    """Times (m,) [s] of the longest run and the runs' values (m, k), NaN after each stops."""
    longest = max(runs, key=lambda r: len(r.frame))
    t = longest.frame["time"].to_numpy(dtype=float)
    v = np.full((len(t), len(runs)), np.nan)
    for j, r in enumerate(runs):
        x = r.frame[column].to_numpy(dtype=float)
        v[: len(x), j] = x
    keep = np.any(np.isfinite(v), axis=1)
    return t[keep], v[keep]


def _range(parts: list[np.ndarray], legend_lines: int) -> tuple[float, float] | None:
    """A y range over ``parts`` with a tenth of headroom below and room above for the legend."""
    v = np.concatenate([np.ravel(p) for p in parts]) if parts else np.zeros(0)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    lo, hi = float(v.min()), float(v.max())
    span = max(hi - lo, 1e-3)
    return lo - 0.1 * span, hi + min(0.1 + 0.14 * legend_lines, 1.0) * span


def write_summary_recording(
    summary: pd.DataFrame,
    out_dir: str | os.PathLike[str],
    table_markdown: str = "",
    told_bounds: Mapping[str, tuple[tuple[float, float], tuple[float, float]]] | None = None,
) -> Path | None:
    """Write ``summary.rrd`` into a sweep directory.

    Args:
        summary: the sweep's summary (columns ``scenario``, ``controller``, ``seed``,
            ``run_dir``, ``diverged``).
        out_dir: the sweep directory.
        table_markdown: the summary table, for the panel.
        told_bounds: per scenario, the delay bounds ((h1^O, h2^O), (h1^I, h2^I)) [steps] its
            controllers were told, drawn on the delay plots (none drawn when missing).

    Returns:
        The file, or None when no run has a time series.
    """
    out = Path(out_dir)
    runs: list[_Run] = []
    for row in summary.itertuples(index=False):
        frame = _read(Path(str(row.run_dir)))
        if frame is not None and len(frame):
            runs.append(
                _Run(str(row.scenario), str(row.controller), int(row.seed), bool(row.diverged),
                     frame)
            )  # fmt: skip
    if not runs:
        return None
    controllers = list(dict.fromkeys(r.controller for r in runs))
    scenarios = list(dict.fromkeys(r.scenario for r in runs))
    duration = max(float(np.nanmax(r.frame["time"].to_numpy(dtype=float))) for r in runs)
    axis = time_axis(duration)
    # What to log: entity → (style, times (m,), values (m,) or (m, k)).
    logs: dict[str, tuple[Any, np.ndarray, np.ndarray]] = {}
    tabs = []
    for sc in scenarios:
        mine = [r for r in runs if r.scenario == sc]
        views = []
        for state, (symbol, unit, title) in STATES.items():
            if not any(state in r.frame.columns for r in mine):
                continue
            contents, in_range, lines = [], [], 1
            stops_t: list[float] = []
            stops_v: list[float] = []
            zero = f"sweep/{sc}/{state}/zero"
            t_all = np.array([0.0, duration])
            logs[zero] = (
                rr.SeriesLines(colors=MEANINGS["reference"], widths=1.0,
                               names=f"{symbol} reference (0) [{unit}]"),
                t_all, np.zeros(2),
            )  # fmt: skip
            contents.append(zero)
            for ci, c in enumerate(controllers):
                of_c = [r for r in mine if r.controller == c]
                if not of_c:
                    continue
                color = series_color(ci)
                cycle = ci // len(IDENTITY_COLORS)
                width = 2.5 - 0.75 * (cycle % 2)  # past the colours' cycle: thinner
                good = [r.frame for r in of_c if not r.diverged]
                bad = [r for r in of_c if r.diverged]
                tag = f"{len(good)} of {len(of_c)} runs" if bad else f"{len(of_c)} runs"
                band = _band(good, state)
                base = f"sweep/{sc}/{state}/{c}"
                if band is not None:
                    t, q = band
                    # The median and the band's two edges share one name: one legend entry
                    # (the wide line is the median, the thin ones the band).
                    label = f"{c} median, IQR, {tag}, {symbol} [{unit}]"
                    logs[f"{base}/median"] = (
                        rr.SeriesLines(colors=color, widths=width, names=label),
                        t, q[:, 1],
                    )  # fmt: skip
                    iqr = label
                    logs[f"{base}/iqr"] = (
                        rr.SeriesLines(colors=[color, color], widths=[0.75, 0.75],
                                       names=[iqr, iqr]),
                        t, q[:, [0, 2]],
                    )  # fmt: skip
                    contents += [f"{base}/median", f"{base}/iqr"]
                    in_range.append(q)
                    lines += 1
                tracks = [r for r in bad if state in r.frame.columns]
                if tracks:
                    # Every diverged run of the controller, one instance each (NaN after its
                    # stop: a gap), under one name.
                    t, v = _padded(tracks, state)
                    name = f"{c} {len(bad)}/{len(of_c)} diverged, {symbol} [{unit}]"
                    logs[f"{base}/diverged"] = (
                        rr.SeriesLines(colors=[color] * v.shape[1], widths=[0.75] * v.shape[1],
                                       names=[name] * v.shape[1]),
                        t, v,
                    )  # fmt: skip
                    contents.append(f"{base}/diverged")
                    lines += 1
                    last = np.array([np.flatnonzero(np.isfinite(col))[-1] for col in v.T])
                    stops_t += list(t[last])
                    stops_v += list(v[last, np.arange(v.shape[1])])
            if stops_t:
                stops = f"sweep/{sc}/{state}/stops"
                logs[stops] = (
                    rr.SeriesPoints(colors=MEANINGS["event"], markers="cross", marker_sizes=6.0,
                                    names=f"where a diverged run stopped, {symbol} [{unit}]"),
                    np.array(stops_t), np.array(stops_v),
                )  # fmt: skip
                order = np.argsort(logs[stops][1], kind="stable")
                logs[stops] = (logs[stops][0], logs[stops][1][order], logs[stops][2][order])
                contents.append(stops)
                lines += 1
            if not in_range:  # every run diverged: their own range
                in_range = [logs[p][2] for p in contents if p.endswith("/diverged")]
            y = _range([*in_range, np.zeros(1)], lines)
            # A stop beyond the range is drawn at its edge, so that it stays in view.
            if y is not None and stops_t:
                style, t, v = logs[stops]
                inset = 0.02 * (y[1] - y[0])
                logs[stops] = (style, t, np.clip(v, y[0] + inset, y[1] - inset))
            name = f"{sc}: {title}"
            views.append(
                _with_id(
                    rrb.TimeSeriesView(
                        name=name, origin="/", contents=contents, axis_x=axis,
                        axis_y=None if y is None else rrb.ScalarAxis(range=y),
                        plot_legend=_LEGEND,
                    ),
                    name,
                )
            )  # fmt: skip
        bounds = (told_bounds or {}).get(sc)
        for k, (d, (symbol, h, _)) in enumerate(_DELAYS.items()):
            # Over the runs still going at each step (a diverged run's stop does not end it).
            with_d = [r for r in mine if d in r.frame.columns]
            if not with_d:
                continue
            t, v = _padded(with_d, d)
            v = np.where(v >= 0, v, np.nan)  # a step with no delivery logs −1
            some = np.any(np.isfinite(v), axis=1)
            median = np.full(len(t), np.nan)
            median[some] = np.nanmedian(v[some], axis=1)
            keep = np.isfinite(median)
            base = f"sweep/{sc}/delays/{d}"
            logs[f"{base}/median"] = (
                rr.SeriesPoints(colors=MEANINGS[d], markers="circle", marker_sizes=2.5,
                                names=f"{symbol} median over runs [steps]"),
                t[keep], median[keep],
            )  # fmt: skip
            contents = [f"{base}/median"]
            parts = [median[keep]]
            if bounds is not None:
                low, high = (float(b) for b in bounds[k])
                logs[f"{base}/bounds"] = (
                    rr.SeriesLines(colors=[MEANINGS["bound"]] * 2, widths=[1.5, 1.5],
                                   names=[f"h1{h[1:]}, h2{h[1:]} told [steps]"] * 2),
                    np.array([0.0, duration]), np.array([[low, high], [low, high]]),
                )  # fmt: skip
                contents.insert(0, f"{base}/bounds")
                parts.append(np.array([low, high]))
            name = f"{sc}: {symbol} [steps]"
            y = _range(parts, len(contents) + 1)
            y = None if y is None else (y[0] - 0.5, y[1] + 0.5)
            views.append(
                _with_id(
                    rrb.TimeSeriesView(
                        name=name, origin="/", contents=contents, axis_x=axis,
                        axis_y=None if y is None else rrb.ScalarAxis(range=y),
                        plot_legend=_LEGEND,
                    ),
                    name,
                )
            )  # fmt: skip
        states = [v for v in views if "[steps]" not in str(v.name)]
        delays = [v for v in views if "[steps]" in str(v.name)]
        parts = states[:1]
        if states[1:]:
            parts.append(_with_id(rrb.Horizontal(*states[1:]), f"row:{sc}"))
        if parts:
            tabs.append(_with_id(rrb.Vertical(*parts, row_shares=[1, 1][: len(parts)], name=sc),
                                 f"tab:{sc}"))  # fmt: skip
        if delays:
            tabs.append(_with_id(rrb.Vertical(*delays, name=f"{sc}: delays"), f"tab:{sc}:d"))
    note = (
        "Median (wide) and IQR, the 25th–75th percentile (thin), over the runs that did not "
        "diverge, per "
        "controller; a diverged run is a thin line to where it stopped, its stop a cross (at "
        "the plot's edge when beyond it)."
    )
    text = "\n".join([f"**Sweep {out.name}.** {note}", "", table_markdown])
    panel = _with_id(rrb.TextDocumentView(name="Sweep", origin="/", contents=["sweep/info"]), "p")
    plots = _with_id(rrb.Tabs(*tabs), "tabs")
    blueprint = rrb.Blueprint(
        _with_id(rrb.Vertical(plots, panel, row_shares=[5, 1.6]), "root"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="sim_time", play_state="following"),
    )
    target = out / "summary.rrd"

    def write(tmp: Path) -> None:
        rec = rr.RecordingStream(
            "testbed-sweep",
            recording_id=f"sweep-{out.name}",
            send_properties=False,
            batcher_config=deterministic_batcher(),
        )
        rec.save(tmp, default_blueprint=blueprint)
        rec.send_recording_name(f"sweep {out.name}")
        rec.log("sweep/info", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)
        for entity, (style, t, v) in logs.items():
            rec.log(entity, style, static=True)
            if v.ndim == 2:
                column = rr.Scalars.columns(scalars=v.ravel()).partition([v.shape[1]] * len(v))
            else:
                column = rr.Scalars.columns(scalars=v)
            rec.send_columns(
                entity, indexes=[rr.TimeColumn("sim_time", duration=t)], columns=column
            )
        rec.disconnect()

    return write_file(target, write)
