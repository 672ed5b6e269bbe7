"""A sweep's own Rerun recording (``summary.rrd``): every run's y_L and ψ_L on one time line.

Rerun does not overlay separate recordings, so a sweep writes one more: for each scenario a
y_L and a ψ_L plot with one series per controller and seed (entities
``sweep/<scenario>/<controller>/seed<k>/{y_L,psi_L}``), and a panel with the sweep's summary
table and the colour key. A controller has one hue; its seeds are shades of it, so that no two
series of a plot share a colour and each stays above 3:1 contrast on the viewer's background.
Diverged runs end where they stopped; failed runs (no time series) are listed, not drawn.
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import rerun as rr
import rerun.blueprint as rrb

from testbed.outputs import write_file
from testbed.review.identities import IDENTITY_COLORS, identity_color

__all__ = ["series_color", "write_summary_recording"]

_ID_NAMESPACE = uuid.UUID("0d3c1f3e-6a0e-4d7c-9f1e-2b7d5c9a4e11")


def series_color(controller_index: int) -> tuple[int, int, int]:
    """The colour of a controller's series: its identity colour (:mod:`.identities`)."""
    return identity_color(controller_index)


def _with_id(part: Any, name: str) -> Any:
    part.id = uuid.uuid5(_ID_NAMESPACE, name)
    return part


def _read(run_dir: Path) -> pd.DataFrame | None:
    from testbed.sim.sweep import read_timeseries

    try:
        return read_timeseries(run_dir, ["step", "time", "psi_L", "y_L"])
    except (OSError, ValueError, KeyError):
        return None


def write_summary_recording(
    summary: pd.DataFrame, out_dir: str | os.PathLike[str], table_markdown: str = ""
) -> Path | None:
    """Write ``summary.rrd`` into a sweep directory.

    Args:
        summary: the sweep's summary (columns ``scenario``, ``controller``, ``seed``,
            ``run_dir``, ``diverged``).
        out_dir: the sweep directory.
        table_markdown: the summary table, for the panel.

    Returns:
        The file, or None when no run has a time series.
    """
    out = Path(out_dir)
    runs = []
    for row in summary.itertuples(index=False):
        frame = _read(Path(str(row.run_dir)))
        if frame is not None and len(frame):
            runs.append(
                (str(row.scenario), str(row.controller), int(row.seed), bool(row.diverged), frame)
            )
    if not runs:
        return None
    controllers = list(dict.fromkeys(c for _, c, _, _, _ in runs))
    seeds_of = {c: sorted({s for _, cc, s, _, _ in runs if cc == c}) for c in controllers}
    scenarios = list(dict.fromkeys(s for s, _, _, _, _ in runs))
    key = ["## Colour key", ""]
    for i, c in enumerate(controllers):
        again = i >= len(IDENTITY_COLORS)
        cycle = f" (colour {i % len(IDENTITY_COLORS) + 1} again)" if again else ""
        key.append(f"- {c}{cycle}: seeds {min(seeds_of[c])} … {max(seeds_of[c])}")
    text = "\n".join([f"# Sweep {out.name}", "", *key, "", "## Summary", "", table_markdown])
    views = []
    for sc in scenarios:
        for state, label in (("y_L", "y_L [m]"), ("psi_L", "ψ_L [rad]")):
            title = f"{sc}: {label}"
            view = rrb.TimeSeriesView(
                name=title,
                origin="/",
                contents=[
                    f"sweep/{sc}/{c}/seed{seed}/{state}" for scn, c, seed, _, _ in runs if scn == sc
                ],
                axis_x=rrb.TimeAxis(link=rrb.components.LinkAxis.LinkToGlobal),
                plot_legend=rrb.PlotLegend(visible=False),
            )
            views.append(_with_id(view, title))
    panel = _with_id(rrb.TextDocumentView(name="Sweep", origin="/", contents=["sweep/info"]), "p")
    plots = _with_id(rrb.Grid(*views, grid_columns=2 if len(views) > 2 else 1), "plots")
    blueprint = rrb.Blueprint(
        _with_id(rrb.Horizontal(plots, panel, column_shares=[3, 1]), "root"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="sim_time", play_state="following"),
    )
    target = out / "summary.rrd"

    def write(tmp: Path) -> None:
        rec = rr.RecordingStream(
            "testbed-sweep", recording_id=f"sweep-{out.name}", send_properties=False
        )
        rec.save(tmp, default_blueprint=blueprint)
        rec.send_recording_name(f"sweep {out.name}")
        rec.log("sweep/info", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)
        for sc, c, seed, diverged, frame in runs:
            ci = controllers.index(c)
            color = series_color(ci)
            times = frame["time"].to_numpy(dtype=float)
            for state in ("y_L", "psi_L"):
                entity = f"sweep/{sc}/{c}/seed{seed}/{state}"
                name = f"{c} seed {seed}" + (" (diverged)" if diverged else "")
                values = frame[state].to_numpy(dtype=float)
                ok = np.isfinite(values)
                rec.log(entity, rr.SeriesLines(colors=color, names=name, widths=1.5), static=True)
                rec.send_columns(
                    entity,
                    indexes=[rr.TimeColumn("sim_time", duration=times[ok])],
                    columns=rr.Scalars.columns(scalars=values[ok]),
                )
        rec.flush()
        rec.disconnect()

    return write_file(target, write)
