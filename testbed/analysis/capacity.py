"""How many vehicles a cell and a server carry: the capacity of a fleet scenario.

``testbed capacity SCENARIO`` runs the scenario's fleet over a grid of one key and K seeds (a
sweep, :func:`testbed.sim.sweep.run_sweep`: its run directories, ``summary.csv`` and resume) and
asks, at each grid value, whether every vehicle's *effective* delays stayed within the bounds
its controller was told: d^O (the true age of the measurement the controller used,
``d_O_true``) in ``controller.output_bounds`` and d^I in ``controller.input_bounds``, both at
once, on a step whose delays are known (a step before the first packet has none).

* A value passes **engineering** when, in every seed, every vehicle's delays were within its
  told bounds on at least 99 % of its steps (:data:`ENGINEERING_FRACTION`);
* it passes **certified** when they were within on every step: the switched certificate of
  the told bounds then applies to each vehicle.

The capacity is the grid value up to which every value passes, from the easiest end of the
grid: the largest ``fleet.size``, or the smallest ``fleet.cell.<side>.rate``, or the fewest
``fleet.server.cores`` (:data:`CAPACITY_KEYS`). ``None`` when the easiest value already fails.

Per value, over every vehicle's steps of every seed: the p99 of d^O and of d^I [steps], and
the fleet-worst mean |y_L| (the largest vehicle's mean |y_L| of a run), median and range over
the seeds. :func:`write_capacity_report` writes them as ``capacity.csv``, ``capacity.md`` and
the figure ``capacity.<format>`` beside the sweep's files.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from testbed.config import Scenario, load_scenario
from testbed.errors import BadInput
from testbed.outputs import write_text
from testbed.sim.sweep import read_timeseries
from testbed.tabular import markdown_table, text_table

__all__ = [
    "CAPACITY_KEYS",
    "DEFAULT_SEEDS",
    "ENGINEERING_FRACTION",
    "CapacityResult",
    "PointResult",
    "capacity_figure",
    "capacity_grid",
    "capacity_table",
    "default_sizes",
    "point_results",
    "result_text",
    "run_capacity",
    "write_capacity_report",
]

ENGINEERING_FRACTION = 0.99  # of a vehicle's steps within its told bounds, in every seed
DEFAULT_SEEDS = 5
# The keys a capacity is sought over → which end of the grid is the capacity ("largest": the
# load grows with the value; "smallest": the resource grows with it).
CAPACITY_KEYS: dict[str, str] = {
    "fleet.size": "largest",
    "fleet.cell.uplink.rate": "smallest",
    "fleet.cell.downlink.rate": "smallest",
    "fleet.server.cores": "smallest",
}
_INTEGER_KEYS = ("fleet.size", "fleet.server.cores")


@dataclass(frozen=True)
class PointResult:
    """One grid value over its seeds.

    Attributes:
        value: the key's value.
        runs: runs at the value (one per seed).
        failed: runs that ended in an error (a failed run passes nothing).
        within_min: the smallest fraction of a vehicle's steps within its told bounds, over
            the vehicles and seeds.
        vehicles_out: vehicles (summed over the seeds) outside their bounds on some step.
        engineering: within on >= 99 % of steps, every vehicle, every seed.
        certified: within on every step, every vehicle, every seed.
        p99_d_O: p99 of d^O over every vehicle's steps of every seed [steps].
        p99_d_I: p99 of d^I, likewise [steps].
        told_h2_O: the largest told h2^O of a vehicle [steps].
        told_h2_I: the largest told h2^I of a vehicle [steps].
        worst_y_median: the fleet-worst mean |y_L| [m], median over the seeds.
        worst_y_low: its smallest over the seeds [m].
        worst_y_high: its largest over the seeds [m].
        diverged: runs in which a vehicle diverged.
    """

    value: float
    runs: int
    failed: int
    within_min: float
    vehicles_out: int
    engineering: bool
    certified: bool
    p99_d_O: float
    p99_d_I: float
    told_h2_O: int
    told_h2_I: int
    worst_y_median: float
    worst_y_low: float
    worst_y_high: float
    diverged: int


@dataclass
class CapacityResult:
    """The capacity over a grid.

    Attributes:
        scenario: the scenario's name.
        controller: the controller's label.
        key: the swept key.
        direction: ``largest`` or ``smallest`` (:data:`CAPACITY_KEYS`).
        seeds: the seeds run.
        points: one per grid value, ascending.
        engineering: the engineering capacity (None when the easiest value fails).
        certified: the certified capacity (None likewise).
        out_dir: where the results were written.
        files: the written files by kind.
    """

    scenario: str
    controller: str
    key: str
    direction: str
    seeds: list[int]
    points: list[PointResult]
    engineering: float | None
    certified: float | None
    out_dir: Path | None = None
    files: dict[str, Path] = field(default_factory=dict)

    def describe(self, which: str) -> str:
        """``which`` (``engineering`` or ``certified``) capacity as one sentence's end."""
        value = getattr(self, which)
        values = [p.value for p in self.points]
        ends = (min(values), max(values))
        easiest, hardest = ends if self.direction == "largest" else ends[::-1]
        if value is None:
            return f"below the grid: {self.key} = {_fmt(easiest)} already fails"
        if value == hardest:
            bound = ">=" if self.direction == "largest" else "<="
            return f"{self.key} {bound} {_fmt(value)} (the whole grid passes)"
        return f"{self.key} = {_fmt(value)}"


def _fmt(value: float) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def default_sizes(size: int) -> list[int]:
    """The default grid of ``fleet.size``: about a dozen sizes from 1 to 2·size, size included."""
    top = max(2 * int(size), 4)
    sizes = {int(v + 0.5) for v in np.geomspace(1, top, 12)} | {int(size)}
    return sorted(sizes)


def capacity_grid(scenario: Scenario, specs: Sequence[str]) -> tuple[str, list[Any]]:
    """The key and values to seek the capacity over (``--grid``, or the default sizes).

    Raises:
        BadInput: more than one grid, a key that is not a capacity key, values that are not
            positive numbers (integers for sizes and cores), or a grid of one value.
    """
    from testbed.sim.grid import parse_grid

    if scenario.fleet is None:
        raise BadInput(
            "capacity is sought for a fleet: the scenario has no [fleet] table",
            key=("fleet",),
            source=scenario.source or scenario.name,
        )
    if not specs:
        return "fleet.size", default_sizes(scenario.fleet.size)
    grids = parse_grid(list(specs))
    if len(grids) != 1:
        raise BadInput(f"--grid: capacity is sought over one key, got {len(grids)}")
    key, values = grids[0]
    if key not in CAPACITY_KEYS:
        allowed = ", ".join(CAPACITY_KEYS)
        raise BadInput(f"--grid {key}: not a capacity key; allowed: {allowed}")
    integer = key in _INTEGER_KEYS
    for v in values:
        ok = not isinstance(v, bool) and isinstance(v, int | float) and v > 0
        ok = ok and math.isfinite(v) and (not integer or isinstance(v, int))
        if not ok:
            kind = "integers >= 1" if integer else "finite numbers > 0"
            raise BadInput(f"--grid {key}: got {v!r}; allowed: {kind}")
    if len(set(values)) < 2:
        raise BadInput(f"--grid {key}: give at least two distinct values, got {values}")
    return key, sorted(set(values))


def _delay_steps(run_dir: Path) -> list[tuple[np.ndarray, np.ndarray, Scenario]]:
    """Each vehicle's (d^O, d^I, its scenario) of a fleet run directory."""
    out = []
    vehicles = sorted((run_dir / "vehicles").iterdir(), key=lambda p: int(p.name))
    for vdir in vehicles:
        frame = read_timeseries(vdir, ["d_O_true", "d_I"])
        d_o = frame["d_O_true"].to_numpy(dtype=int)
        out.append((d_o, frame["d_I"].to_numpy(dtype=int), load_scenario(vdir / "scenario.toml")))
    return out


def point_results(summary: pd.DataFrame, values: dict[str, Any]) -> list[PointResult]:
    """Each grid value's :class:`PointResult` from a capacity sweep's summary.

    Args:
        summary: the sweep's summary frame (one row per run).
        values: grid point name → the key's value there.
    """
    out = []
    for name, value in values.items():
        rows = summary[summary["scenario"] == name]
        failed = int(rows["status"].eq("error").sum())
        within_min, vehicles_out, all_o, all_i, worst_y = 1.0, 0, [], [], []
        h2_o = h2_i = 0
        for row in rows[~rows["status"].eq("error")].itertuples(index=False):
            for d_o, d_i, vs in _delay_steps(Path(row.run_dir)):
                bo, bi = vs.controller.output_bounds, vs.controller.input_bounds
                h2_o, h2_i = max(h2_o, bo.high), max(h2_i, bi.high)
                known = (d_o >= 0) & (d_i >= 0)
                inside = (d_o >= bo.low) & (d_o <= bo.high) & (d_i >= bi.low) & (d_i <= bi.high)
                n = int(known.sum())
                frac = float((inside & known).sum() / n) if n else 1.0
                within_min = min(within_min, frac)
                vehicles_out += frac < 1.0
                all_o.append(d_o[d_o >= 0])
                all_i.append(d_i[d_i >= 0])
            worst_y.append(float(row.mean_abs_y_L))
        ok_runs = len(rows) - failed
        engineering = failed == 0 and ok_runs > 0 and within_min >= ENGINEERING_FRACTION
        certified = failed == 0 and ok_runs > 0 and vehicles_out == 0
        d_o = np.concatenate(all_o) if all_o else np.zeros(0)
        d_i = np.concatenate(all_i) if all_i else np.zeros(0)
        y = np.asarray(worst_y, dtype=float)
        out.append(
            PointResult(
                value=value,
                runs=len(rows),
                failed=failed,
                within_min=within_min,
                vehicles_out=vehicles_out,
                engineering=engineering,
                certified=certified,
                p99_d_O=float(np.percentile(d_o, 99)) if d_o.size else math.nan,
                p99_d_I=float(np.percentile(d_i, 99)) if d_i.size else math.nan,
                told_h2_O=int(h2_o),
                told_h2_I=int(h2_i),
                worst_y_median=float(np.nanmedian(y)) if y.size else math.nan,
                worst_y_low=float(np.nanmin(y)) if y.size else math.nan,
                worst_y_high=float(np.nanmax(y)) if y.size else math.nan,
                diverged=int(rows["diverged"].astype(bool).sum()),
            )
        )
    return sorted(out, key=lambda p: p.value)


def _capacity(points: Sequence[PointResult], direction: str, test: str) -> float | None:
    """The value up to which every value passes ``test``, from the grid's easiest end."""
    order = list(points) if direction == "largest" else list(points)[::-1]
    best = None
    for p in order:
        if not getattr(p, test):
            break
        best = p.value
    return best


def capacity_table(result: CapacityResult) -> tuple[list[str], list[list[str]]]:
    """The header and rows of the capacity table (one row per grid value)."""
    header = [
        result.key,
        "runs",
        "failed",
        "within min [%]",
        "vehicles out",
        "engineering",
        "certified",
        "p99 d^O",
        "told h2^O",
        "p99 d^I",
        "told h2^I",
        "worst mean |y_L| [m]",
        "min [m]",
        "max [m]",
        "diverged",
    ]
    rows = [
        [
            _fmt(p.value),
            str(p.runs),
            str(p.failed),
            f"{100 * p.within_min:.2f}",
            str(p.vehicles_out),
            "yes" if p.engineering else "no",
            "yes" if p.certified else "no",
            f"{p.p99_d_O:g}",
            str(p.told_h2_O),
            f"{p.p99_d_I:g}",
            str(p.told_h2_I),
            f"{p.worst_y_median:.4f}",
            f"{p.worst_y_low:.4f}",
            f"{p.worst_y_high:.4f}",
            str(p.diverged),
        ]
        for p in result.points
    ]
    return header, rows


def capacity_figure(result: CapacityResult) -> Any:
    """The figure: the key → p99 d^O and d^I (told h2 dashed), → fleet-worst mean |y_L|.

    d^O and d^I in their meaning colours (:mod:`testbed.review.palette`), the controller's
    curve in its identity colour (:mod:`testbed.review.identities`), the capacities as
    vertical lines: engineering solid, certified dotted.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from testbed.review.identities import identity_hex
    from testbed.review.palette import meaning_hex

    xs = np.array([p.value for p in result.points], dtype=float)
    fig, (ax_d, ax_y) = plt.subplots(1, 2, figsize=(9.6, 4.0))
    for tag, attr, h2 in (("O", "p99_d_O", "told_h2_O"), ("I", "p99_d_I", "told_h2_I")):
        col = meaning_hex(f"d_{tag}")
        ys = [getattr(p, attr) for p in result.points]
        ax_d.plot(xs, ys, "-", marker="o", ms=3, color=col, label=f"p99 d^{tag}")
        told = [getattr(p, h2) for p in result.points]
        ax_d.step(xs, told, "--", where="mid", color=col, lw=1, label=f"told h2^{tag}")
    ax_d.set_ylabel("delay [steps]")
    ax_d.set_title("p99 delay over every vehicle's steps", fontsize=10)
    col = identity_hex(0)
    med = [p.worst_y_median for p in result.points]
    lo = [p.worst_y_low for p in result.points]
    hi = [p.worst_y_high for p in result.points]
    ax_y.plot(xs, med, "-", marker="o", ms=3, color=col, label=f"{result.controller} (median)")
    ax_y.fill_between(xs, lo, hi, color=col, alpha=0.18, lw=0, label="range over seeds")
    ax_y.set_ylabel("fleet-worst mean |y_L| [m]")
    ax_y.set_title("fleet-worst tracking", fontsize=10)
    bound = meaning_hex("bound")
    for ax in (ax_d, ax_y):
        for which, style in (("engineering", "-"), ("certified", ":")):
            value = getattr(result, which)
            if value is not None:
                ax.axvline(value, ls=style, color=bound, lw=1.2, label=f"{which} capacity")
        ax.set_xlabel(result.key)
        if result.key.endswith(".rate") and xs.max() / xs.min() > 20:
            ax.set_xscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    fig.suptitle(
        f"{result.scenario}, {result.controller}: {len(result.seeds)} seeds per value", fontsize=9
    )
    fig.tight_layout()
    return fig


def write_capacity_report(result: CapacityResult, out: Path, fmt: str = "png") -> dict[str, Path]:
    """Write ``capacity.csv``, ``capacity.md`` and ``capacity.<fmt>`` into ``out``."""
    from testbed.review.report import save_figure

    header, rows = capacity_table(result)
    paths = {
        "csv": out / "capacity.csv",
        "md": out / "capacity.md",
        "figure": out / f"capacity.{fmt}",
    }
    frame = pd.DataFrame([p.__dict__ for p in result.points]).rename(columns={"value": result.key})
    write_text(paths["csv"], frame.to_csv(index=False))
    text = (
        f"# Capacity of {result.scenario} ({result.controller})\n\n"
        f"Seeds {', '.join(map(str, result.seeds))}. Engineering capacity (every vehicle's d^O "
        f"and d^I within its told bounds on >= {100 * ENGINEERING_FRACTION:g} % of its steps, "
        f"every seed): {result.describe('engineering')}. Certified capacity (on every step): "
        f"{result.describe('certified')}.\n\n" + markdown_table(rows, header)
    )
    write_text(paths["md"], text)
    save_figure(capacity_figure(result), paths["figure"])
    return paths


def run_capacity(
    scenario: str | os.PathLike[str],
    specs: Sequence[str] = (),
    seeds: int = DEFAULT_SEEDS,
    out_dir: str | os.PathLike[str] = "capacity",
    controller: str | None = None,
    settings: Sequence[str] = (),
    duration: float | None = None,
    workers: int | None = None,
    progress: bool = True,
    fmt: str = "png",
) -> CapacityResult:
    """Run the capacity sweep and write its report (see the module docstring).

    Args:
        scenario: a shipped fleet scenario's name or a TOML path.
        specs: at most one ``--grid KEY=V1,V2,...`` (default: :func:`default_sizes`).
        seeds: K, for seeds 0..K-1.
        out_dir: the sweep directory; an existing one is resumed.
        controller: the fleet's controller (default: the scenario's first).
        settings: ``--set`` assignments, applied before the grid's.
        duration: the runs' duration [s] (default: the scenario's).
        workers: local worker processes (default: all cores).
        progress: draw the sweep's progress bar.
        fmt: the figure's format (png, pdf, svg).

    Raises:
        BadInput: bad input, before any run.
    """
    from controllers.registry import parse_reference
    from testbed.sim.grid import expand_grid
    from testbed.sim.sweep import run_sweep

    base = load_scenario(scenario, settings)
    key, values = capacity_grid(base, specs)
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise BadInput(f"--seeds: must be an integer >= 1, got {seeds!r}")
    spec = f"{key}=" + ",".join(repr(v) if isinstance(v, float) else str(v) for v in values)
    points = expand_grid(scenario, [spec], settings)
    scenarios = [p.scenario for p in points]
    if duration is not None:
        scenarios = [s.with_overrides(duration=duration) for s in scenarios]
    ref = controller or base.controllers[0]
    summary = run_sweep(
        scenarios,
        [ref],
        seeds,
        out_dir,
        workers=workers,
        rerun=False,
        progress=progress,
    )
    by_name = {p.scenario.name: p.values[key] for p in points}
    pts = point_results(summary, by_name)
    direction = CAPACITY_KEYS[key]
    result = CapacityResult(
        scenario=base.name,
        controller=str(summary["controller"].iloc[0]) if len(summary) else parse_reference(ref).ref,
        key=key,
        direction=direction,
        seeds=list(range(seeds)),
        points=pts,
        engineering=_capacity(pts, direction, "engineering"),
        certified=_capacity(pts, direction, "certified"),
        out_dir=Path(out_dir),
    )
    result.files = write_capacity_report(result, Path(out_dir), fmt)
    return result


def result_text(result: CapacityResult) -> str:
    """The table and the two capacities, for the terminal."""
    header, rows = capacity_table(result)
    return (
        text_table(rows, header)
        + f"\nengineering capacity: {result.describe('engineering')}"
        + f"\ncertified capacity: {result.describe('certified')}"
    )
