"""The report of a grid sweep: each metric against the swept value, per controller.

:func:`write_grid_report` writes, in the sweep directory:

* ``grid.csv`` — summary.csv with one column per swept key;
* ``grid.md`` — per point and controller: the swept values, runs, diverged, median and IQR of
  each metric (over the runs that did not diverge);
* ``grid.png`` — one panel per metric, three to a row: the median (line) and IQR (band) per
  controller against the first swept key (the other keys, if any, as separate lines: with one
  controller each in its own identity colour), the legend below; a point where runs diverged
  is marked with a red × at the top of the panel and the count of diverged runs; a platoon's
  worst amplification with its line at 1, its collisions as a count of runs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from testbed.outputs import FigureFormat, write_text
from testbed.review.identities import identity_hex
from testbed.review.palette import meaning_hex
from testbed.review.report import colour, save_figure
from testbed.tabular import markdown_table

__all__ = ["GRID_METRICS", "grid_frame", "grid_table", "write_grid_report"]

GRID_METRICS = ("mean_abs_y_L", "max_abs_y_L", "mean_abs_psi_L", "mean_abs_u_cmd")


def grid_frame(summary: pd.DataFrame, values: dict[str, dict[str, Any]]) -> pd.DataFrame:
    """summary.csv with the swept values as columns (``values``: scenario name → key → value)."""
    keys = list(next(iter(values.values())))
    df = summary.copy()
    for key in keys:
        df[key] = [values.get(s, {}).get(key) for s in df["scenario"]]
    return df


def _diverged(df: pd.DataFrame) -> pd.Series:
    return df["diverged"].astype(bool) | (df["status"] != "ok")


def grid_table(
    frame: pd.DataFrame, keys: Sequence[str], metrics: Sequence[str] = GRID_METRICS
) -> pd.DataFrame:
    """Per point × controller: runs, diverged, median and IQR of each metric (ok runs)."""
    rows = []
    metrics = [m for m in metrics if m in frame]
    for (scenario, ctl), g in frame.groupby(["scenario", "controller"], sort=False):
        row: dict[str, Any] = {k: g[k].iloc[0] for k in keys}
        row.update(controller=ctl, runs=len(g), diverged=int(_diverged(g).sum()))
        ok = g[~_diverged(g)]
        for m in metrics:
            x = pd.to_numeric(ok[m], errors="coerce").dropna()
            row[f"{m}_median"] = float(x.median()) if len(x) else np.nan
            row[f"{m}_iqr"] = float(x.quantile(0.75) - x.quantile(0.25)) if len(x) else np.nan
        row["scenario"] = scenario
        rows.append(row)
    return pd.DataFrame(rows)


def _markdown(table: pd.DataFrame) -> str:
    rows = [
        [f"{v:.4g}" if isinstance(v, float) else str(v) for v in r]
        for r in table.itertuples(index=False)
    ]
    return markdown_table(rows, list(table.columns))


def _positions(values: list[Any]) -> tuple[np.ndarray, list[str] | None]:
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return np.asarray(values, dtype=float), None
    labels = [str(v) for v in values]
    order = list(dict.fromkeys(labels))
    return np.array([order.index(v) for v in labels], dtype=float), order


# What each metric's panel is titled, and a reference line (None: none).
_METRIC_LABELS: dict[str, tuple[str, float | None]] = {
    "mean_abs_y_L": ("mean |y_L| [m]", None),
    "max_abs_y_L": ("max |y_L| [m]", None),
    "mean_abs_psi_L": ("mean |ψ_L| [rad]", None),
    "mean_abs_u_cmd": ("mean |δ command| [rad]", None),
    "worst_amplification": ("worst ‖e_i‖₂ / ‖e_(i−1)‖₂ (≤ 1: string stable)", 1.0),
    "min_gap": ("min gap [m]", None),
    "min_ttc": ("min time-to-collision [s]", None),
    "collisions": ("runs that collided", None),
    "mean_d_O": ("followers' mean d^O [steps]", None),
    "mean_d_I": ("followers' mean d^I [steps]", None),
    "cell_uplink_utilisation": ("uplink cell utilisation", None),
    "cell_downlink_utilisation": ("downlink cell utilisation", None),
}


def _key_label(key: str) -> str:
    """A swept key with its unit (``platoon.time_gap [s]``), from the schema's declarations."""
    from testbed.config.keys import key_rows

    units = {row.key: row.unit for row in key_rows()}
    # A platoon's cells take the fleet's cell keys (declared once, under fleet.cell).
    unit = units.get(key) or units.get(key.replace("platoon.cell.", "fleet.cell.", 1), "")
    return f"{key} [{unit}]" if unit else key


def grid_figure(
    frame: pd.DataFrame, keys: Sequence[str], metrics: Sequence[str] = GRID_METRICS
) -> Any:
    """The figure of :mod:`this module <testbed.review.grid_report>`.

    One panel per metric, three to a row, against the first swept key; one series per
    controller and value of the other swept keys (with one controller, each series its own
    identity colour), the legend below the panels.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = [m for m in metrics if m in frame]
    ncols = min(3, len(metrics))
    nrows = math.ceil(len(metrics) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.6 * ncols, 3.6 * nrows + 0.8),
                             squeeze=False)  # fmt: skip
    x_key, others = keys[0], list(keys[1:])
    controllers = list(dict.fromkeys(frame["controller"]))
    groups = list(frame.groupby(others, sort=False)) if others else [((), frame)]
    styles = ["-", "--", ":", "-."]
    flat = list(axes.flat)
    for ax, metric in zip(flat, metrics, strict=False):
        marks = []
        for gi, (other, sub) in enumerate(groups):
            other = other if isinstance(other, tuple) else (other,)
            suffix = ", ".join(f"{k}={v}" for k, v in zip(others, other, strict=True))
            for ci, ctl in enumerate(controllers):
                c = sub[sub["controller"] == ctl]
                if c.empty:
                    continue
                pts = list(dict.fromkeys(c[x_key]))
                xs, labels = _positions(pts)
                med, lo, hi, div = [], [], [], []
                for p in pts:
                    runs = c[c[x_key] == p]
                    ok = pd.to_numeric(runs[~_diverged(runs)][metric], errors="coerce").dropna()
                    if metric == "collisions":  # a count of runs, not a median of 0s and 1s
                        n = float((ok > 0).sum())
                        med.append(n), lo.append(n), hi.append(n)
                    else:
                        med.append(ok.median() if len(ok) else np.nan)
                        lo.append(ok.quantile(0.25) if len(ok) else np.nan)
                        hi.append(ok.quantile(0.75) if len(ok) else np.nan)
                    div.append(int(_diverged(runs).sum()))
                order = np.argsort(xs)
                xs, med, lo, hi = (
                    xs[order],
                    np.array(med)[order],
                    np.array(lo)[order],
                    np.array(hi)[order],
                )
                div = np.array(div)[order]
                if len(controllers) == 1:  # the series are the other keys' values
                    col, style = identity_hex(gi), styles[gi // 4 % 4]
                else:
                    col, style = colour(ctl, ci), styles[gi % 4]
                label = ctl + (f" ({suffix})" if suffix else "")
                ax.plot(xs, med, style, marker="o", ms=3, color=col, label=label)
                ax.fill_between(xs, lo, hi, color=col, alpha=0.18, lw=0)
                marks.extend((x, n, col) for x, n in zip(xs, div, strict=True) if n > 0)
                if labels is not None:
                    ax.set_xticks(range(len(labels)), [labels[i] for i in range(len(labels))])
        for x, n, col in marks:
            ax.plot([x], [1.0], "x", color="tab:red", ms=8, mew=2, clip_on=False,
                    transform=ax.get_xaxis_transform())  # fmt: skip
            ax.annotate(f"{n} div.", (x, 1.0), xycoords=("data", "axes fraction"),
                        xytext=(0, 6), textcoords="offset points", ha="center", fontsize=7,
                        color=col)  # fmt: skip
        title, line = _METRIC_LABELS.get(metric, (metric, None))
        if line is not None:
            ax.axhline(line, color=meaning_hex("bound"), lw=1.0, ls="--")
        if metric == "collisions":
            ax.set_ylim(bottom=0.0, top=max(1.0, ax.get_ylim()[1]))
            ax.yaxis.get_major_locator().set_params(integer=True)
        if labels is None:
            ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4), useMathText=True)
        ax.set_xlabel(_key_label(x_key))
        ax.set_title(title, fontsize=10, pad=16)
        ax.grid(alpha=0.3)
    for ax in flat[len(metrics) :]:
        ax.set_visible(False)
    handles, names = flat[0].get_legend_handles_labels()
    fig.legend(handles, names, fontsize=7, loc="lower center", ncol=min(3, len(names)),
               frameon=False)  # fmt: skip
    fig.suptitle(
        "median and IQR over seeds (non-diverged runs); × = runs that diverged", fontsize=9
    )
    rows_of_legend = math.ceil(len(names) / min(3, max(1, len(names))))
    fig.tight_layout(rect=(0, min(0.4, 0.035 * rows_of_legend + 0.02), 1, 1))
    return fig


def write_grid_report(
    summary: pd.DataFrame,
    values: dict[str, dict[str, Any]],
    out: Path,
    fmt: FigureFormat = "png",
    metrics: Sequence[str] = GRID_METRICS,
) -> dict[str, Path]:
    """Write grid.csv, grid.md and grid.``fmt`` into ``out``; returns their paths.

    The paths are by kind: ``csv``, ``md`` and ``figure``. ``metrics``: the columns tabulated and
    drawn (a platoon's are ``testbed.review.platoon_report.PLATOON_GRID_METRICS``).
    """
    keys = list(next(iter(values.values())))
    frame = grid_frame(summary, values)
    paths = {"csv": out / "grid.csv", "md": out / "grid.md", "figure": out / f"grid.{fmt}"}
    write_text(paths["csv"], frame.to_csv(index=False))
    table = grid_table(frame, keys, metrics)
    write_text(paths["md"], "# Grid sweep\n\n" + _markdown(table.drop(columns="scenario")))
    save_figure(grid_figure(frame, keys, metrics), paths["figure"])  # closes the figure
    return paths
