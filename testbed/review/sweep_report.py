"""The figures and tables of a sweep directory, drawn from its summary and run directories.

:func:`testbed.sim.sweep.run_sweep` writes ``summary.csv`` and the run directories;
:func:`write_reports` adds ``summary.md``, ``boxplot.png``, ``summary.rrd`` and
``trajectories.png``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import pandas as pd

from testbed.config import Scenario
from testbed.outputs import FigureFormat, write_text
from testbed.review import report
from testbed.review.report import Trace
from testbed.sim import build
from testbed.sim.sweep import read_timeseries

__all__ = ["first_seed_traces", "write_reports"]


def write_reports(
    summary: pd.DataFrame,
    out_dir: str | os.PathLike[str],
    scenarios: Mapping[str, Scenario] | None = None,
    title: str | None = None,
    fmt: FigureFormat = "png",
) -> dict[str, Path]:
    """Write the summary table, box plot and trajectory plot of a sweep into ``out_dir``.

    Args:
        summary: the sweep's summary frame.
        out_dir: the sweep directory.
        scenarios: scenarios by name, for the reference paths (none drawn for a missing one).
        title: figure title.
        fmt: the figures' format: ``png`` (300 dpi), ``pdf`` or ``svg``.

    Returns:
        The written files by kind: ``summary_md``, ``boxplot``, ``summary_rrd`` (the sweep's
        Rerun recording, :mod:`testbed.review.summary_recording`) and ``trajectories`` (the
        last two only when some run finished).
    """
    out = Path(out_dir)
    written: dict[str, Path] = {}
    table = report.summary_table(summary)
    write_text(out / "summary.md", report.table_markdown(table))
    written["summary_md"] = out / "summary.md"
    written["boxplot"] = report.plot_boxplot(summary, out / f"boxplot.{fmt}", title=title)
    from testbed.review.summary_recording import write_summary_recording

    told = {
        name: (
            (sc.controller.output_bounds.low, sc.controller.output_bounds.high),
            (sc.controller.input_bounds.low, sc.controller.input_bounds.high),
        )
        for name, sc in (scenarios or {}).items()
    }
    rrd = write_summary_recording(summary, out, report.table_markdown(table), told)
    if rrd is not None:
        written["summary_rrd"] = rrd
    traces = first_seed_traces(summary)
    if traces:
        refs = {name: build.road(sc) for name, sc in (scenarios or {}).items()}
        written["trajectories"] = report.plot_trajectories(
            traces, out / f"trajectories.{fmt}", refs, title=title
        )
    return written


def first_seed_traces(summary: pd.DataFrame) -> list:
    """The trajectories of the first finished seed of every scenario × controller."""
    ok = summary[summary["error"] == ""]
    traces = []
    for (scenario, controller), sel in ok.groupby(["scenario", "controller"], sort=False):
        row = sel.sort_values("seed").iloc[0]
        try:
            frame = read_timeseries(row["run_dir"], ["time", "pos_x", "pos_y", "y_L"])
        except (OSError, ValueError, KeyError):
            continue
        traces.append(
            Trace(str(scenario), str(controller), int(row["seed"]), frame, bool(row["diverged"]))
        )
    return traces
