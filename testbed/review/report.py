"""Plots and tables for sweeps: box plots as the paper's Fig. 12, trajectories as its Fig. 6.

Everything here works on plain data — a sweep's summary frame (one row per run, the columns of
``summary.csv``) and per-step frames of runs (the columns of a run's ``timeseries.csv``) — so it
can be used on any sweep directory after the fact. Figures are drawn with matplotlib's Agg
backend and written atomically (a temporary file renamed at the end).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

from testbed.outputs import FIGURE_FORMATS, write_file
from testbed.plant.road import ReferencePath
from testbed.review.identities import identity_hex, identity_style
from testbed.review.palette import meaning_hex
from testbed.tabular import markdown_table, text_table

__all__ = [
    "METRIC_LABELS",
    "TRACE_MARKERS",
    "Trace",
    "boxplot_figure",
    "colour",
    "figure_writer",
    "plot_boxplot",
    "plot_trajectories",
    "save_figure",
    "summary_table",
    "table_markdown",
    "table_text",
    "trajectories_figure",
]

METRIC_LABELS = {
    "mean_abs_y_L": r"mean $|y_L|$ [m]",
    "mean_abs_psi_L": r"mean $|\psi_L|$ [rad]",
}


@dataclass(frozen=True)
class Trace:
    """One run's trajectory, for :func:`plot_trajectories`.

    Attributes:
        scenario: scenario name (one figure row pair per scenario).
        controller: controller name (the colour).
        seed: the run's seed.
        frame: the run's per-step frame; uses ``time`` [s], ``pos_x``, ``pos_y`` [m], ``y_L`` [m].
        diverged: whether the run was flagged diverged (marked in the legend).
        label: legend text (default: the controller and seed).
        linestyle: matplotlib line style, to tell apart two runs of one controller.
    """

    scenario: str
    controller: str
    seed: int
    frame: pd.DataFrame
    diverged: bool = False
    label: str = ""
    linestyle: str = "-"

    def __post_init__(self) -> None:
        missing = {"time", "pos_x", "pos_y", "y_L"} - set(self.frame.columns)
        if missing:
            raise ValueError(f"trace frame: missing columns {sorted(missing)}")


def colour(controller: str, index: int = 0) -> str:
    """The colour of the ``index``-th controller of a figure.

    An identity colour (:mod:`testbed.review.identities`): ``controller`` names it, the colour
    follows the order, so that the box plot and the trajectories of one sweep read together.
    """
    del controller
    return identity_hex(index)


def _ordered(values: pd.Series) -> list[str]:
    """Unique values in order of first appearance."""
    return list(dict.fromkeys(values.astype(str)))


def _ok_runs(summary: pd.DataFrame) -> pd.DataFrame:
    """The runs that produced metrics (failed runs have no error-free row)."""
    if "error" not in summary.columns:
        return summary
    err = summary["error"].fillna("").astype(str)
    return summary[err == ""]


def summary_table(summary: pd.DataFrame) -> pd.DataFrame:
    """Median, IQR and divergence count per scenario × controller.

    Args:
        summary: one row per run with ``scenario``, ``controller``, ``seed``, ``error``,
            ``diverged``, ``mean_abs_y_L`` [m], ``mean_abs_psi_L`` [rad].

    Returns:
        One row per (scenario, controller), in order of first appearance: ``runs``,
        ``failed``, ``diverged``, and for mean |y_L| and mean |ψ_L| the ``median`` and ``iqr``
        over the runs that produced metrics (NaN when none did).
    """
    rows = []
    ok = _ok_runs(summary)
    for scenario in _ordered(summary["scenario"]):
        in_s = summary[summary["scenario"].astype(str) == scenario]
        for controller in _ordered(in_s["controller"]):
            sel = in_s[in_s["controller"].astype(str) == controller]
            good = ok.loc[ok.index.intersection(sel.index)]
            row: dict[str, object] = {
                "scenario": scenario,
                "controller": controller,
                "runs": len(sel),
                "failed": len(sel) - len(good),
                "diverged": int(good["diverged"].astype(bool).sum()) if len(good) else 0,
            }
            for metric, short in (("mean_abs_y_L", "y_L"), ("mean_abs_psi_L", "psi_L")):
                v = pd.to_numeric(good[metric], errors="coerce").dropna().to_numpy(float)
                if len(v):
                    q1, med, q3 = np.percentile(v, [25, 50, 75])
                else:
                    q1 = med = q3 = math.nan
                row[f"{short}_median"] = float(med)
                row[f"{short}_iqr"] = float(q3 - q1)
            rows.append(row)
    return pd.DataFrame(rows)


def _summary_rows(table: pd.DataFrame, missing: str) -> list[tuple[object, ...]]:
    """The cells of :func:`summary_table`'s rows; a metric without runs is ``missing``."""

    def num(x: float) -> str:
        return missing if not np.isfinite(x) else f"{x:.4f}"

    return [
        (r.scenario, r.controller, r.runs, r.failed, r.diverged, num(r.y_L_median),
         num(r.y_L_iqr), num(r.psi_L_median), num(r.psi_L_iqr))
        for r in table.itertuples(index=False)
    ]  # fmt: skip


def table_markdown(table: pd.DataFrame) -> str:
    """The summary table of :func:`summary_table` as a GitHub markdown table."""
    header = ("scenario", "controller", "runs", "failed", "diverged", "mean abs y_L median [m]",
              "IQR [m]", "mean abs psi_L median [rad]", "IQR [rad]")  # fmt: skip
    return markdown_table(_summary_rows(table, "–"), header)


def table_text(table: pd.DataFrame) -> str:
    """The summary table as aligned plain text, for the terminal."""
    header = ("scenario", "controller", "runs", "failed", "diverged", "|y_L| med [m]", "IQR [m]",
              "|psi_L| med [rad]", "IQR [rad]")  # fmt: skip
    return text_table(_summary_rows(table, "NaN"), header, rule=False)


# The trajectories' markers, one per curve of a panel (open, so that one under another shows).
TRACE_MARKERS = ("o", "s", "^", "D", "v", "P")
FIGURE_DPI = 300  # for print and docs; PDF and SVG are vector, the dpi sizes their rasters


def figure_writer(fig: Figure, dpi: int = FIGURE_DPI) -> Callable[[Path], object]:
    """A writer for :func:`testbed.outputs.write_files`: ``fig`` in its target's format.

    The format is the suffix of the (temporary) path it is given, one of
    :data:`~testbed.outputs.FIGURE_FORMATS`; the metadata is fixed, so that the same data give
    the same bytes. The figure is not closed.

    Raises:
        ValueError: when called with another suffix.
    """

    def write(path: Path) -> None:
        fmt = Path(path).suffix.lower().lstrip(".")
        if fmt not in FIGURE_FORMATS:
            raise ValueError(f"{path}: figure format must be one of {', '.join(FIGURE_FORMATS)}")
        metadata = {
            "png": {"Software": None},
            "svg": {"Date": None},
            "pdf": {"Creator": None, "Producer": None, "CreationDate": None},
        }[fmt]
        fig.savefig(path, dpi=dpi, format=fmt, metadata=metadata)

    return write


def save_figure(fig: Figure, path: str | os.PathLike[str], dpi: int = FIGURE_DPI) -> Path:
    """Write a figure atomically, in the format its suffix names (png, pdf, svg); closes it.

    Raises:
        ValueError: for another suffix.
    """
    try:
        fmt = Path(path).suffix.lower().lstrip(".")
        if fmt not in FIGURE_FORMATS:
            raise ValueError(f"{path}: figure format must be one of {', '.join(FIGURE_FORMATS)}")
        return write_file(path, figure_writer(fig, dpi))
    finally:
        plt.close(fig)


def boxplot_figure(
    summary: pd.DataFrame,
    metrics: Sequence[str] = ("mean_abs_y_L", "mean_abs_psi_L"),
    title: str | None = None,
) -> Figure:
    """Box plots of per-run metrics per controller, one column per scenario (Fig. 12).

    Args:
        summary: one row per run (see :func:`summary_table`); failed runs are left out.
        metrics: the metric columns, one row of axes each.
        title: figure title.

    Returns:
        The figure; a diverged count is written above a controller's box when non-zero. The
        y axis is shared along a row, logarithmic when the values span more than 10×.
    """
    ok = _ok_runs(summary)
    scenarios = _ordered(summary["scenario"])
    if not scenarios:
        raise ValueError("summary: no runs to plot")
    per_scenario = {
        s: _ordered(summary.loc[summary["scenario"].astype(str) == s, "controller"])
        for s in scenarios
    }
    widths = [max(len(c), 1) + 0.6 for c in per_scenario.values()]
    fig = plt.figure(figsize=(max(4.0, 1.1 * sum(widths)), 3.0 * len(metrics) + 0.6))
    grid = fig.add_gridspec(len(metrics), len(scenarios), width_ratios=widths)
    for i, metric in enumerate(metrics):
        # One y scale per metric across scenarios, so that boxes compare across panels; a log
        # scale when the values span more than a decade.
        values = pd.to_numeric(ok[metric], errors="coerce").to_numpy(float)
        values = values[np.isfinite(values) & (values > 0)]
        log = len(values) > 1 and values.max() / values.min() > 10.0
        first = None
        for j, scenario in enumerate(scenarios):
            ax = fig.add_subplot(grid[i, j], sharey=first)
            first = first or ax
            if log:
                ax.set_yscale("log")
                ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
                ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
                ax.yaxis.set_minor_formatter(NullFormatter())
            names = per_scenario[scenario]
            data, n_div = [], []
            for c in names:
                sel = ok[(ok["scenario"].astype(str) == scenario) & (ok["controller"] == c)]
                data.append(pd.to_numeric(sel[metric], errors="coerce").dropna().to_numpy())
                n_div.append(int(sel["diverged"].astype(bool).sum()) if len(sel) else 0)
            positions = np.arange(1, len(names) + 1)
            filled = [k for k, d in enumerate(data) if len(d)]
            if filled:
                parts = ax.boxplot(
                    [data[k] for k in filled],
                    positions=positions[filled],
                    widths=0.6,
                    patch_artist=True,
                    medianprops={"color": "black"},
                )
                for box, k in zip(parts["boxes"], filled, strict=True):
                    box.set_facecolor(colour(names[k], k))
                    box.set_alpha(0.6)
            ax.set_xticks(positions, names, rotation=30, ha="right")
            ax.set_xlim(0.4, len(names) + 0.6)
            for k, nd in enumerate(n_div):
                if nd:
                    ax.annotate(
                        f"{nd} div.",
                        (positions[k], 1.0),
                        xycoords=("data", "axes fraction"),
                        ha="center",
                        va="bottom",
                        fontsize=7,
                        color="darkred",
                    )
            if i == 0:
                ax.set_title(scenario, fontsize=9, pad=12)
            if j == 0:
                label = METRIC_LABELS.get(metric, metric)
                ax.set_ylabel(f"{label}, log scale" if log else label)
            ax.grid(axis="y", alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_boxplot(
    summary: pd.DataFrame, path: str | os.PathLike[str], title: str | None = None
) -> Path:
    """Write :func:`boxplot_figure` to ``path`` (PNG)."""
    return save_figure(boxplot_figure(summary, title=title), path)


def _symlog_threshold(traces: Sequence[Trace]) -> float | None:
    """The linear range [m] of a symlog y_L axis, or None when a linear axis serves.

    Symlog when a diverged run's largest |y_L| is more than 10× that of the runs that did not
    diverge; linear within the latter's largest |y_L| (rounded up to 1, 2 or 5 × 10^k).
    """

    def peak(ts: list[Trace]) -> float:
        v = np.concatenate([np.abs(t.frame["y_L"].to_numpy(float)) for t in ts] or [np.zeros(0)])
        v = v[np.isfinite(v)]
        return float(v.max()) if len(v) else 0.0

    kept = peak([t for t in traces if not t.diverged])
    wild = peak([t for t in traces if t.diverged])
    if kept <= 0 or wild <= 10 * kept:
        return None
    decade = 10.0 ** math.floor(math.log10(kept))
    return next(m * decade for m in (1.0, 2.0, 5.0, 10.0) if m * decade >= kept)


def trajectories_figure(
    traces: Sequence[Trace],
    references: Mapping[str, ReferencePath | None] | None = None,
    title: str | None = None,
) -> Figure:
    """Driven paths against the reference and the lane markings, and y_L(t) (Fig. 6).

    Args:
        traces: one run per controller (and scenario) to draw.
        references: the reference path of each scenario (None or missing: not drawn).
        title: figure title.

    Returns:
        The figure: per scenario, the world x-y plot above y_L over time.
    """
    if not traces:
        raise ValueError("traces: nothing to plot")
    references = references or {}
    scenarios = list(dict.fromkeys(t.scenario for t in traces))
    fig, axes = plt.subplots(
        2 * len(scenarios), 1, figsize=(10.0, 3.0 * 2 * len(scenarios)), squeeze=False
    )
    for j, scenario in enumerate(scenarios):
        ax_xy, ax_y = axes[2 * j, 0], axes[2 * j + 1, 0]
        mine = [t for t in traces if t.scenario == scenario]
        xs = np.concatenate([t.frame["pos_x"].to_numpy(float) for t in mine])
        ys = np.concatenate([t.frame["pos_y"].to_numpy(float) for t in mine])
        finite = np.isfinite(xs) & np.isfinite(ys)
        x_lo, x_hi = (xs[finite].min(), xs[finite].max()) if finite.any() else (0.0, 1.0)
        ref = references.get(scenario)
        y_parts = [ys[finite]]
        if ref is not None:
            in_x = (ref.x >= x_lo) & (ref.x <= x_hi)
            if in_x.any():
                ref_style = {"color": meaning_hex("reference"), "ls": "--", "lw": 1.0, "zorder": 5}
                ax_xy.plot(ref.x[in_x], ref.y[in_x], label="reference", **ref_style)
                y_parts.append(ref.y[in_x])
            labelled: set[str] = set()
            for key, line in ref.lane_markings().items():
                in_l = (line[:, 0] >= x_lo - 5) & (line[:, 0] <= x_hi + 5)
                kind = "edge line" if "edge" in key else "lane line"
                style = "-" if kind == "edge line" else (0, (6, 6))
                label = kind if kind not in labelled else None
                labelled.add(kind)
                ax_xy.plot(line[in_l, 0], line[in_l, 1], color="0.6", lw=0.8, ls=style, label=label)
        y_all = np.concatenate(y_parts) if y_parts else np.zeros(1)
        y_all = y_all[np.isfinite(y_all)]
        if len(y_all):
            # A lane's margin around what was driven; the far carriageway would flatten the view.
            ax_xy.set_ylim(y_all.min() - 2.5, y_all.max() + 2.5)
        ax_xy.set_xlim(x_lo - 2, x_hi + 2)
        stopped = False
        for k, t in enumerate(mine):
            label = (t.label or f"{t.controller} (seed {t.seed})") + (
                ", diverged" if t.diverged else ""
            )
            c = colour(t.controller, k)
            # A marker of its own every twelfth of the run, shifted per curve: a curve lying on
            # another (gonzalez under proposed) still shows.
            n = len(t.frame)
            every = max(1, n // 12)
            style = {
                "color": c, "lw": 1.2, "label": label,
                # Past the identity colours' cycle, their dash (unless the trace sets its own).
                "ls": t.linestyle if t.linestyle != "-" else identity_style(k)["ls"],
                "marker": TRACE_MARKERS[k % len(TRACE_MARKERS)], "markersize": 4,
                "markevery": (min(n - 1, (k * every) // max(len(mine), 1)), every),
                "markerfacecolor": "none",
            }  # fmt: skip
            ax_xy.plot(t.frame["pos_x"], t.frame["pos_y"], **style)
            ax_y.plot(t.frame["time"], t.frame["y_L"], **style)
            if t.diverged and n:
                # Where the diverged run stopped.
                end = {"color": meaning_hex("event"), "marker": "x", "ms": 7, "mew": 1.6,
                       "ls": "none", "zorder": 6,
                       "label": None if stopped else "where a diverged run stopped"}  # fmt: skip
                ax_xy.plot(t.frame["pos_x"].iloc[-1], t.frame["pos_y"].iloc[-1], **end)
                end["label"] = None
                ax_y.plot(t.frame["time"].iloc[-1], t.frame["y_L"].iloc[-1], **end)
                stopped = True
        ax_xy.set_xlabel("x [m]")
        ax_xy.set_ylabel("y [m]")
        ax_xy.set_title(f"{scenario}: driven path", fontsize=9)
        ax_xy.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
        ax_y.axhline(0.0, color=meaning_hex("reference"), lw=0.8, label="reference (0)")
        ax_y.set_xlabel("time [s]")
        linear = _symlog_threshold(mine)
        if linear is not None:
            # A diverged run's metres would flatten the others' centimetres into a line.
            ax_y.set_yscale("symlog", linthresh=linear)
            ax_y.set_ylabel(rf"$y_L$ [m], symlog (linear within $\pm${linear:g} m)")
        else:
            ax_y.set_ylabel(r"$y_L$ [m]")
        ax_y.set_title(f"{scenario}: lateral offset at the preview point", fontsize=9)
        ax_y.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
        ax_y.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_trajectories(
    traces: Sequence[Trace],
    path: str | os.PathLike[str],
    references: Mapping[str, ReferencePath | None] | None = None,
    title: str | None = None,
) -> Path:
    """Write :func:`trajectories_figure` to ``path`` (PNG)."""
    return save_figure(trajectories_figure(traces, references, title), path)
