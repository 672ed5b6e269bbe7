"""The tables and the figure of a platoon's string stability (docs/platoon.md).

* :func:`platoon_summary_table` — a platoon sweep's ``summary.md``: per scenario (grid point) ×
  controller the runs, the failed and the colliding ones, the median worst amplification, the
  smallest gap and how many runs were string stable;
* :func:`platoon_grid` — what a platoon sweep's grid report shows (on a shared cell also the
  followers' mean delays and the cells' utilisation, against the swept load);
* :func:`boundary_figure` — the string-stability boundary, the time gap h against the loop's
  delay: the measured boundary (a point per delay, its bar the bracket the runs left: string
  unstable below, stable at the point) and the analytic one (a line), on the same axes. The
  measured points take the first identity colour, the analytic line the ``reference`` meaning
  colour (:mod:`testbed.review.palette`);
* :func:`platoon_run_figure` — one platoon run (``platoon.png`` of ``testbed run``): every
  vehicle's speed, every follower's gap error with its ℓ2 amplification, the commands, and on
  the MuJoCo plant every car's lateral position (the lane change, car after car).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from testbed.outputs import FigureFormat, write_text
from testbed.review.identities import identity_hex
from testbed.review.palette import meaning_hex
from testbed.review.report import save_figure
from testbed.tabular import markdown_table

__all__ = [
    "PLATOON_CELL_GRID_METRICS",
    "PLATOON_GRID_METRICS",
    "boundary_figure",
    "platoon_grid",
    "platoon_summary_table",
    "write_boundary",
    "write_platoon_summary",
]

# The metrics a platoon's grid report tabulates and draws against the swept key.
PLATOON_GRID_METRICS = ("worst_amplification", "min_gap", "min_ttc", "collisions")
# The same for a platoon on a [platoon.cell]: the followers' mean d^O and d^I [steps] (the mean
# of mean_d_O_<i> over the followers i) and each cell's utilisation in place of the gaps' two.
PLATOON_CELL_GRID_METRICS = (
    "worst_amplification",
    "mean_d_O",
    "mean_d_I",
    "cell_uplink_utilisation",
    "cell_downlink_utilisation",
    "collisions",
)


def platoon_grid(summary: pd.DataFrame) -> tuple[pd.DataFrame, tuple[str, ...]]:
    """A platoon sweep's summary and the metrics its grid report tabulates and draws.

    Without a shared cell: the summary as it is and :data:`PLATOON_GRID_METRICS`. On a cell
    (``cell_<side>_utilisation`` columns): the summary with ``mean_d_O`` and ``mean_d_I``
    added (each run's mean over its followers), and :data:`PLATOON_CELL_GRID_METRICS` (a side
    without a cell has no column, and no panel).
    """
    if not any(c.startswith("cell_") and c.endswith("_utilisation") for c in summary):
        return summary, PLATOON_GRID_METRICS
    out = summary.copy()
    for tag in ("O", "I"):
        cols = [c for c in summary if c.startswith(f"mean_d_{tag}_")]
        if cols:
            out[f"mean_d_{tag}"] = summary[cols].apply(pd.to_numeric, errors="coerce").mean(axis=1)
    return out, PLATOON_CELL_GRID_METRICS


def platoon_summary_table(
    summary: pd.DataFrame, values: dict[str, dict[str, Any]] | None = None
) -> pd.DataFrame:
    """Per scenario × controller: runs, failed, collided, stable, median worst amplification.

    Args:
        summary: a platoon sweep's summary (``testbed.sim.sweep.PLATOON_HEADLINE`` columns).
        values: a grid sweep's swept values per scenario (grid point): a column each, after
            ``scenario``.

    Returns:
        One row per (scenario, controller) in order of first appearance: ``runs``, ``failed``,
        ``collided``, ``string_stable`` (runs with every amplification ≤ 1 and no collision),
        ``worst_amplification_median``, ``min_gap`` (the smallest over the runs) [m].
    """
    rows = []
    for (scenario, ctl), g in summary.groupby(["scenario", "controller"], sort=False):
        ok = g[g["status"] != "error"]
        amp = pd.to_numeric(ok["worst_amplification"], errors="coerce").dropna()
        gap = pd.to_numeric(ok["min_gap"], errors="coerce").dropna()
        coll = pd.to_numeric(ok["collisions"], errors="coerce").fillna(0)
        stable = ok["string_stable"].astype("boolean").fillna(False).astype(bool) & (coll == 0)
        swept = (values or {}).get(scenario, {})
        rows.append(
            {
                "scenario": scenario,
                **{k: str(v) for k, v in swept.items()},
                "controller": ctl,
                "runs": len(g),
                "failed": len(g) - len(ok),
                "collided": int((coll > 0).sum()),
                "string_stable": int(stable.sum()),
                "worst_amplification_median": float(amp.median()) if len(amp) else np.nan,
                "min_gap": float(gap.min()) if len(gap) else np.nan,
            }
        )
    return pd.DataFrame(rows)


def _markdown(table: pd.DataFrame) -> str:
    rows = [
        [f"{v:.4g}" if isinstance(v, float) else str(v) for v in r]
        for r in table.itertuples(index=False)
    ]
    return markdown_table(rows, list(table.columns))


def write_platoon_summary(
    summary: pd.DataFrame, out: Path, values: dict[str, dict[str, Any]] | None = None
) -> Path:
    """Write a platoon sweep's ``summary.md`` (:func:`platoon_summary_table`); its path."""
    path = Path(out) / "summary.md"
    table = platoon_summary_table(summary, values)
    write_text(path, "# Platoon sweep\n\n" + _markdown(table) + "\n")
    return path


def _analytic_lines(analytic: pd.DataFrame) -> list[tuple[str, pd.DataFrame]]:
    """The analytic curves to draw: one per distinct ``loop`` (its parameters), else one."""
    if "loop" not in analytic:
        return [("", analytic.sort_values("delay_s"))]
    groups = list(analytic.groupby("loop", sort=False))
    # Name each curve by the parameters in which the curves differ ("τ = 0.3 s").
    parts = [str(loop).split(", ") for loop, _ in groups]
    differ = [j for j in range(len(parts[0])) if len({p[j] for p in parts}) > 1]
    return [
        (", ".join(p[j] for j in differ), g.drop_duplicates("delay_s").sort_values("delay_s"))
        for p, (_, g) in zip(parts, groups, strict=True)
    ]


def boundary_figure(
    measured: pd.DataFrame, analytic: pd.DataFrame | None = None, title: str = ""
) -> Any:
    """The boundary figure (the module docstring).

    Args:
        measured: ``delay_s`` (the loop's delay d^O + d^I [s]), ``h`` (the smallest stable time
            gap measured [s], NaN where none was), ``h_low`` (the largest unstable one below
            it [s], NaN where none was).
        analytic: ``delay_s`` and ``h`` (the analytic h* [s]), or None; with ``variant`` and
            ``loop`` columns (the loop's parameters), one line per distinct ``loop``.
        title: the figure's title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    many = "variant" in measured
    jitter = "jitter" in measured and bool((measured["jitter"] > 0).any())
    entries = (measured["variant"].nunique() + 2) if many else 0
    fig, ax = plt.subplots(figsize=(5.2, 4.4 + 0.17 * entries if many else 4.0))
    if analytic is not None and len(analytic):
        what = "plain CACC, constant delay" if jitter else "plain CACC"
        lines = _analytic_lines(analytic)
        for j, (loop, a) in enumerate(lines):
            # One line for all when the variants share the loop, else one per loop, told apart
            # by its dashes (the colours are the measured variants').
            name = f" ({what})" if len(lines) == 1 else f" ({what}), {loop}"
            ax.plot(a["delay_s"], a["h"], ("-", "-.", ":", (0, (5, 2)))[j % 4],
                    color=meaning_hex("reference"), lw=1.6,
                    label=r"analytic: $\|\Gamma\|_\infty = 1$" + name)  # fmt: skip
    label = r"measured: smallest $h$ with every $\|e_i\|_2/\|e_{i-1}\|_2 \leq 1$"
    groups: Any = (
        measured.groupby("variant", sort=False) if "variant" in measured else [("", measured)]
    )
    markers = "osD^vP"  # with the identities' four colours, and past four another dash
    n_variants = measured["variant"].nunique() if many else 1
    for i, (variant, g) in enumerate(groups):
        m = g.sort_values("delay_s")
        have = m[np.isfinite(m["h"].to_numpy(float))]
        low = have["h_low"].to_numpy(float)
        below = np.where(np.isfinite(low), have["h"].to_numpy(float) - low, 0.0)
        dash = ("--", ":", "-.")[i // 4 % 3] if many else ""
        # Variants' points may coincide (two gap sources with equal delays): each a ring one
        # size smaller than the one before, so that all of them show.
        size = 4.0 + 2.0 * (n_variants - 1 - i) if many else 5.0
        ax.errorbar(have["delay_s"], have["h"], yerr=[below, np.zeros(len(have))],
                    fmt=markers[i % len(markers)] + dash, lw=0.8, ms=size, capsize=3,
                    mfc="none" if many else identity_hex(i), mew=1.3,
                    color=identity_hex(i), label=str(variant) if many else label)  # fmt: skip
    if many:
        ax.text(0.98, 0.09, r"measured: smallest $h$ with every $\|e_i\|_2/\|e_{i-1}\|_2 \leq 1$",
                transform=ax.transAxes, ha="right", va="bottom", fontsize=7,
                color="0.35")  # fmt: skip
    ax.set_xlabel(("mean " if jitter else "") + r"loop delay $d^O + d^I$ [s]")
    ax.set_ylabel(r"time gap $h$ [s]")
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    if many:  # below the axes: the variants' points may be anywhere in them
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=1)
    else:
        ax.legend(fontsize=7, loc="upper left")
    ax.text(0.98, 0.03, "string stable above, unstable below", transform=ax.transAxes,
            ha="right", va="bottom", fontsize=7, color="0.35")  # fmt: skip
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig


def write_boundary(
    measured: pd.DataFrame,
    analytic: pd.DataFrame | None,
    out: Path,
    fmt: FigureFormat = "png",
    title: str = "",
    columns: Sequence[str] = (),
) -> dict[str, Path]:
    """Write ``boundary.csv``, ``boundary.md`` and ``boundary.<fmt>`` into ``out``.

    The table is ``measured`` with the analytic h* of each delay (``h_analytic``) and the
    relative difference (``error``) where both are known; ``columns`` restricts the markdown
    table's columns (default all).

    Returns:
        The paths by kind: ``csv``, ``md``, ``figure``.
    """
    table = measured.copy()
    if analytic is not None and len(analytic):
        by_variant = "variant" in analytic and "variant" in table
        keys = zip(analytic["variant"] if by_variant else [""] * len(analytic),
                   analytic["delay_s"].round(9), strict=True)  # fmt: skip
        h_a = dict(zip(keys, analytic["h"], strict=True))
        variants = table["variant"] if by_variant else [""] * len(table)
        table["h_analytic"] = [
            h_a.get((v, round(d, 9)), np.nan)
            for v, d in zip(variants, table["delay_s"], strict=True)
        ]
        table["error"] = table["h"] / table["h_analytic"] - 1.0
    out = Path(out)
    paths = {
        "csv": out / "boundary.csv",
        "md": out / "boundary.md",
        "figure": out / f"boundary.{fmt}",
    }
    write_text(paths["csv"], table.to_csv(index=False))
    shown = table[list(columns)] if columns else table
    write_text(paths["md"], "# String-stability boundary\n\n" + _markdown(shown) + "\n")
    save_figure(boundary_figure(measured, analytic, title), paths["figure"])
    return paths


def platoon_run_figure(frame: pd.DataFrame, metrics: dict[str, Any], title: str = "") -> Any:
    """One platoon run's figure (the module docstring).

    Args:
        frame: the run's ``platoon.csv`` (one row per step and vehicle).
        metrics: its ``metrics.json`` (time gap, standstill gap, amplification per follower).
        title: the figure's title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lateral = "world_y" in frame
    fig, axes = plt.subplots(4 if lateral else 3, 1, figsize=(8.4, 9.0 if lateral else 7.0),
                             sharex=True)  # fmt: skip
    h, r = float(metrics["time_gap"]), float(metrics.get("standstill", 2.0))
    amp = metrics.get("amplification") or []
    for i, g in frame.groupby("vehicle", sort=True):
        i = int(i)
        t = g["time"].to_numpy(float)
        who = "leader" if i == 0 else f"follower {i}"
        # The leader in near-black: the identities' colours are the followers'.
        style = {"color": "#202020", "lw": 1.8} if i == 0 else {"color": identity_hex(i - 1)}
        axes[0].plot(t, g["v"], label=who, **style)
        axes[2].plot(t, g["u_applied"], label=who, **style)
        if i > 0:
            e = g["gap"].to_numpy(float) - r - h * g["v"].to_numpy(float)
            a = amp[i - 1] if i - 1 < len(amp) else None
            note = "" if a is None else f": ‖e‖₂ ratio {a:.3f}"
            axes[1].plot(t, e, label=f"{who}{note}", **style)
        if lateral:
            axes[3].plot(t, g["world_y"], label=who, **style)
    axes[0].set_ylabel("speed v [m/s]")
    axes[1].set_ylabel(r"gap error $d - r - h v$ [m]")
    axes[1].axhline(0.0, color=meaning_hex("reference"), lw=0.8)
    axes[2].set_ylabel("applied accel. [m/s²]")
    if lateral:
        axes[3].set_ylabel("world y [m]")
    axes[-1].set_xlabel("time [s]")
    for event in metrics.get("events") or []:  # a collision: where the run ended, on every axis
        if event.get("kind") != "collision":
            continue
        i, j = event["vehicles"]
        for ax in axes:
            ax.axvline(event["t"], color=meaning_hex("event"), lw=1.2, ls="--")
        axes[1].annotate(f"collision: follower {j} hit vehicle {i}", (event["t"], 0.5),
                         xycoords=("data", "axes fraction"), xytext=(-4, 0),
                         textcoords="offset points", ha="right", fontsize=7,
                         color=meaning_hex("event"))  # fmt: skip
    for j, ax in enumerate(axes):
        ax.grid(alpha=0.3)
        if j in (0, 1):  # outside the axes: the curves fill them
            ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    worst = metrics.get("worst_amplification")
    verdict = "-" if worst is None else f"{worst:.3f}"
    stable = "string stable" if metrics.get("string_stable") else "not string stable"
    axes[1].set_title(f"worst ‖e_i‖₂/‖e_(i−1)‖₂ = {verdict}: {stable}", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return fig
