"""The paper's two experiments on the MuJoCo plant, its claims checked, and the report.

The simulation experiment runs LQR, MPC, González and the proposed predictor-observer (and the
delay-aware MPC, an extra baseline that is not in the paper) under the paper's delays
(``paper-sim``), and LQR with one step of delay each way (``paper-sim-near-zero``). The field
experiment runs LQR with the test vehicle's inherent delays only (``paper-field-no-added``) and
LQR and the proposed controller with the added delays (``paper-field``). Every controller runs
10 seeds; the same seed draws the same sensor noise and channel delays in every scenario, so
controllers are also compared seed by seed.

The output directory is a sweep directory (``summary.csv``, ``boxplot.png``,
``trajectories.png``, run directories) plus ``reproduction.md`` and its figures under
``figures/``; ``--docs DIR`` writes the same markdown and figures into DIR too.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from testbed.errors import BadInput
from testbed.outputs import FigureFormat, write_file, write_text
from testbed.sim import build
from testbed.tabular import markdown_table

# (experiment, scenario, controllers) — the paper's two experiments.
EXPERIMENTS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("sim", "paper-sim", ("lqr", "mpc", "gonzalez", "proposed", "mpc-delay-aware")),
    ("sim", "paper-sim-near-zero", ("lqr",)),
    ("field", "paper-field-no-added", ("lqr",)),
    ("field", "paper-field", ("lqr", "proposed")),
)
DEFAULT_SEEDS = 10
# The scenario whose panel the other runs of an experiment are drawn in.
_MAIN = {"sim": "paper-sim", "field": "paper-field"}
# How the reference runs are labelled when drawn beside the main scenario's.
_SHORT = {
    "paper-sim-near-zero": "near-zero delay",
    "paper-field-no-added": "no added delay",
}
# What "markedly" and "close" mean in the claims below, stated in every claim line.
MARKED_RATIO = 1.5  # a median at least this many times the reference's is a marked degradation
CLOSE_FRACTION = 0.25  # medians within this fraction of each other are "close"
METRIC = "mean_abs_y_L"


@dataclass(frozen=True)
class Claim:
    """One claim of the paper and whether the measured numbers bear it out.

    Attributes:
        key: short identifier (``sim-degrade``, ...).
        text: the claim as the paper makes it.
        holds: True / False, None when the runs needed for it did not finish.
        evidence: the measured numbers behind the verdict.
    """

    key: str
    text: str
    holds: bool | None
    evidence: str

    def line(self) -> str:
        """``[holds] text — evidence``."""
        verdict = {True: "holds", False: "does NOT hold", None: "not measured"}[self.holds]
        return f"[{verdict}] {self.text} — {self.evidence}"


class _Numbers:
    """Per scenario × controller numbers of a summary frame."""

    def __init__(self, summary: pd.DataFrame) -> None:
        self.summary = summary
        self.ok = summary[summary["error"].fillna("") == ""]

    def values(self, scenario: str, controller: str, metric: str = METRIC) -> pd.Series:
        sel = self.ok[(self.ok["scenario"] == scenario) & (self.ok["controller"] == controller)]
        return pd.to_numeric(sel.set_index("seed")[metric], errors="coerce").dropna()

    def median(self, scenario: str, controller: str, metric: str = METRIC) -> float:
        v = self.values(scenario, controller, metric)
        return float(np.median(v)) if len(v) else float("nan")

    def diverged(self, scenario: str, controller: str) -> int:
        sel = self.ok[(self.ok["scenario"] == scenario) & (self.ok["controller"] == controller)]
        return int(sel["diverged"].astype(bool).sum())

    def runs(self, scenario: str, controller: str) -> int:
        return len(self.values(scenario, controller))

    def paired_wins(self, a: tuple[str, str], b: tuple[str, str]) -> tuple[int, int]:
        """Seeds where ``a`` has the smaller metric than ``b``, and seeds compared."""
        va, vb = self.values(*a), self.values(*b)
        common = va.index.intersection(vb.index)
        return int((va[common] < vb[common]).sum()), len(common)

    def describe(self, scenario: str, controller: str) -> str:
        med = self.median(scenario, controller)
        psi = self.median(scenario, controller, "mean_abs_psi_L")
        div = self.diverged(scenario, controller)
        n = self.runs(scenario, controller)
        return (
            f"{controller}@{scenario}: median mean|y_L| {med:.3f} m, mean|ψ_L| {psi:.4f} rad, "
            f"{div}/{n} diverged"
        )

    def have(self, *pairs: tuple[str, str]) -> bool:
        return all(self.runs(*p) > 0 for p in pairs)


def evaluate_claims(summary: pd.DataFrame) -> list[Claim]:
    """The paper's claims, checked against a reproduction's summary frame.

    Medians of the per-run mean |y_L| are compared; "markedly" means a median at least
    :data:`MARKED_RATIO` times the reference's (or most runs diverged), "close" means medians
    within :data:`CLOSE_FRACTION` of each other. Paired counts compare seed by seed (the same
    seed draws the same noise and delays for every controller).
    """
    n = _Numbers(summary)
    sim, nz = "paper-sim", "paper-sim-near-zero"
    field, field0 = "paper-field", "paper-field-no-added"
    claims: list[Claim] = []

    # 1. Delays hurt the controllers that ignore them.
    base = (nz, "lqr")
    parts, ok_all = [n.describe(*base)], True
    have = n.have(base, (sim, "lqr"), (sim, "mpc"))
    for c in ("lqr", "mpc"):
        if not n.have((sim, c)) or not n.have(base):
            continue
        ratio = n.median(sim, c) / n.median(*base)
        mostly_div = n.diverged(sim, c) * 2 > n.runs(sim, c)
        ok_all &= bool(ratio >= MARKED_RATIO or mostly_div)
        parts.append(f"{n.describe(sim, c)} (×{ratio:.2f})")
    claims.append(
        Claim(
            "sim-degrade",
            "sim: LQR and MPC degrade markedly under the paper's delays vs near-zero-delay LQR",
            ok_all if have else None,
            "; ".join(parts) + f"; markedly = median ≥ {MARKED_RATIO}× or most runs diverged",
        )
    )

    # 2. The predictor-observers track.
    pairs = [(sim, "proposed"), (sim, "gonzalez")]
    if n.have(*pairs, (sim, "lqr"), (sim, "mpc")):
        no_div = all(n.diverged(*p) == 0 for p in pairs)
        worst_po = max(n.median(*p) for p in pairs)
        best_naive = min(n.median(sim, "lqr"), n.median(sim, "mpc"))
        holds = bool(no_div and worst_po < best_naive)
        ev = "; ".join(n.describe(*p) for p in pairs)
        ev += f"; worst of the two {worst_po:.3f} m vs best of LQR/MPC {best_naive:.3f} m"
        claims.append(
            Claim(
                "sim-track",
                "sim: proposed and González both track (no divergence, mean |y_L| below LQR "
                "and MPC under the same delays)",
                holds,
                ev,
            )
        )
    else:
        claims.append(Claim("sim-track", "sim: proposed and González both track", None, "-"))

    # 3. Proposed ≈ González, without measuring d^I.
    if n.have(*pairs):
        mp, mg = n.median(*pairs[0]), n.median(*pairs[1])
        rel = abs(mp - mg) / max(mg, 1e-12)
        wins, total = n.paired_wins(pairs[0], pairs[1])
        claims.append(
            Claim(
                "sim-equivalent",
                "sim: proposed ≈ González without measuring d^I (the proposed controller is "
                "never told the input delay)",
                bool(rel <= CLOSE_FRACTION),
                f"median mean|y_L| proposed {mp:.3f} m vs González {mg:.3f} m "
                f"({100 * rel:.1f} % apart, close = within {100 * CLOSE_FRACTION:.0f} %); "
                f"proposed smaller on {wins}/{total} seeds",
            )
        )
    else:
        claims.append(Claim("sim-equivalent", "sim: proposed ≈ González", None, "-"))

    # 4. Field: added delay hurts LQR.
    a, b = (field, "lqr"), (field0, "lqr")
    if n.have(a, b):
        wins, total = n.paired_wins(b, a)
        claims.append(
            Claim(
                "field-lqr-delay",
                "field: LQR with added delay worse than without",
                bool(n.median(*a) > n.median(*b)),
                f"{n.describe(*a)}; {n.describe(*b)}; without added delay better on "
                f"{wins}/{total} seeds",
            )
        )
    else:
        claims.append(Claim("field-lqr-delay", "field: LQR with added delay worse", None, "-"))

    # 5. Field: the proposed controller beats LQR under the added delay.
    a, b = (field, "proposed"), (field, "lqr")
    if n.have(a, b):
        wins, total = n.paired_wins(a, b)
        claims.append(
            Claim(
                "field-proposed",
                "field: proposed with added delay better than LQR with it",
                bool(n.median(*a) < n.median(*b) and n.diverged(*a) <= n.diverged(*b)),
                f"{n.describe(*a)}; {n.describe(*b)}; proposed better on {wins}/{total} seeds",
            )
        )
    else:
        claims.append(Claim("field-proposed", "field: proposed better than LQR", None, "-"))
    return claims


# --------------------------------------------------------------------------------------------
# The report
# --------------------------------------------------------------------------------------------


def _setup_table(scenarios: Sequence) -> str:
    rows = []
    for sc in scenarios:
        s = sc.summary()
        rows.append((s["name"], s["plant"], s["vehicle"], s["speed"], s["d_O"], s["d_I"],
                     s["path"], f"{sc.duration:g} s"))  # fmt: skip
    header = ("scenario", "plant", "vehicle", "speed", "d^O [steps]", "d^I [steps]", "path",
              "duration")  # fmt: skip
    return markdown_table(rows, header).rstrip("\n")


def markdown(
    summary: pd.DataFrame,
    claims: Sequence[Claim],
    scenarios: Sequence,
    figures: dict[str, str],
    wall_s: float,
    command: str,
    seeds: int,
    workers: int,
) -> str:
    """The reproduction report as markdown (figures referenced relative to it)."""
    from testbed.review import report

    table = report.table_markdown(report.summary_table(summary))
    failed = summary[summary["status"] == "error"]
    held = sum(c.holds is True for c in claims)
    lines = [
        "# Reproduction of the paper's experiments",
        "",
        f"Generated by `{command}`: {len(summary)} runs ({seeds} seeds per controller), "
        f"{workers} worker processes on a {os.cpu_count()}-core {platform.machine()} machine, "
        f"wall time {wall_s:.0f} s, Rerun recordings included "
        f"(runs resumed from an earlier call: {int(summary['resumed'].astype(bool).sum())}). "
        f"{held} of {len(claims)} claims hold.",
        "",
        "## Claims",
        "",
        "Medians are over seeds of each run's mean |y_L| (the lateral offset at the preview "
        "point, averaged over the run); every controller sees the same noise and delay draws "
        "for the same seed, so seed-by-seed counts are paired comparisons.",
        "",
        *[f"- {c.line()}" for c in claims],
        "",
        "## Set-up",
        "",
        _setup_table(scenarios),
        "",
        "Controllers: `lqr` (the state feedback on the delayed measurement), `mpc` (Table 3, on "
        "the delayed measurement), `gonzalez` (predictor-observer that is told d^I), "
        "`proposed` (predictor-observer that is not), and `mpc-delay-aware` (an MPC predicting "
        "over the known output delay and the mid-range input delay; not in the paper).",
        "",
        "## Summary",
        "",
        table,
    ]
    if len(failed):
        lines += ["Failed runs:", ""]
        lines += [
            f"- {r.scenario} / {r.controller} / seed {r.seed}: {r.error}"
            for r in failed.itertuples(index=False)
        ]
        lines.append("")
    lines += ["## Figures", ""]
    for caption, rel in figures.items():
        lines += [f"{caption}", "", f"![{caption}]({rel})", ""]
    lines += [
        "## Re-running",
        "",
        "`make demo` (or `testbed reproduce`) writes all of this under `runs/`; `--docs docs` "
        "refreshes this page. Each run directory holds `scenario.toml`, `timeseries.csv`, "
        "`metrics.json`, and `recording.rrd` for the first seed of every controller "
        "(`rerun runs/<dir>/<scenario>/<controller>/seed-0/recording.rrd`).",
        "",
    ]
    return "\n".join(lines)


def _write_figures(
    summary: pd.DataFrame, scenarios: dict, fig_dir: Path, fmt: FigureFormat = "png"
) -> dict[str, str]:
    """The per-experiment box plots and trajectories; returns caption → path relative."""
    from testbed.review import report
    from testbed.review.sweep_report import first_seed_traces

    figures: dict[str, str] = {}
    for exp, title in (("sim", "Simulation"), ("field", "Field test")):
        names = [s for e, s, _ in EXPERIMENTS if e == exp and s in scenarios]
        part = summary[summary["scenario"].isin(names)]
        if part.empty:
            continue
        box = fig_dir / f"reproduction-{exp}-boxplot.{fmt}"
        report.plot_boxplot(part, box, title=f"{title}: per-run means over seeds (Fig. 12)")
        figures[f"{title}: mean |y_L| and mean |ψ_L| per controller (as Fig. 12)."] = (
            f"figures/{box.name}"
        )
        traces = first_seed_traces(part)
        if traces:
            # One panel per experiment, as Fig. 6: the reference-delay runs dashed beside it.
            main_name = _MAIN[exp]
            traces = [
                t
                if t.scenario == main_name
                else dataclasses.replace(
                    t,
                    scenario=main_name,
                    label=f"{t.controller}, {_SHORT[t.scenario]} (seed {t.seed})",
                    linestyle="--",
                )
                for t in traces
            ]
            traj = fig_dir / f"reproduction-{exp}-trajectories.{fmt}"
            refs = {main_name: build.road(scenarios[main_name])}
            report.plot_trajectories(traces, traj, refs, title=f"{title}: first seed (Fig. 6)")
            figures[f"{title}: driven paths and y_L(t), first seed (as Fig. 6)."] = (
                f"figures/{traj.name}"
            )
    return figures


def _publish(src_md: Path, src_figs: Sequence[Path], docs: Path) -> None:
    """Copy the markdown and figures into ``docs`` (each file replaced atomically)."""
    for src, dst in [(f, docs / "figures" / f.name) for f in src_figs] + [
        (src_md, docs / "reproduction.md")
    ]:
        write_file(dst, lambda tmp, src=src: shutil.copyfile(src, tmp))


@dataclass(frozen=True)
class Reproduction:
    """What :func:`reproduce` produced.

    Attributes:
        summary: one row per run.
        claims: the claims checked.
        markdown: the report's text.
        out_dir: the output directory.
        wall_s: wall time of the call [s].
    """

    summary: pd.DataFrame
    claims: list[Claim]
    markdown: str
    out_dir: Path
    wall_s: float


def reproduce(
    out_dir: str | os.PathLike[str],
    seeds: int = DEFAULT_SEEDS,
    docs: str | os.PathLike[str] | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    rerun: bool | str = "first",
    duration: float | None = None,
    plant: str | None = None,
    progress: bool = True,
    command: str = "testbed reproduce",
    fmt: FigureFormat = "png",
) -> Reproduction:
    """Run the paper's experiments and write the report.

    Args:
        out_dir: output directory (a sweep directory; resumed if it exists).
        seeds: seeds 0..N-1 for every controller.
        docs: also write ``reproduction.md`` and ``figures/`` here.
        workers: local worker processes (default: all cores).
        scheduler: a Dask scheduler address, None for local processes.
        rerun: Rerun recordings: ``"first"`` seed of each controller, True for all, False none.
        duration: override of every run's duration [s] (quick checks).
        plant: override of the plant kind (quick checks).
        progress: draw the progress bar.
        command: the command line, for the report.
        fmt: the figures' format (png at 300 dpi, pdf or svg).

    Returns:
        The :class:`Reproduction`.
    """
    from testbed.config import load_scenario
    from testbed.review.sweep_report import write_reports
    from testbed.sim.sweep import run_sweep

    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise BadInput(f"--seeds: must be an integer >= 1, got {seeds!r}")
    t0 = time.perf_counter()
    scenarios = {}
    for _, name, _ in EXPERIMENTS:
        sc = load_scenario(name)
        scenarios[name] = sc.with_overrides(duration=duration, plant_kind=plant)
    plan = {name: list(ctl) for _, name, ctl in EXPERIMENTS}
    n_workers = workers if workers is not None else (os.cpu_count() or 1)
    out = Path(out_dir)
    summary = run_sweep(
        list(scenarios.values()),
        plan,
        seeds,
        out,
        workers=n_workers,
        scheduler=scheduler,
        rerun=rerun,
        progress=progress,
    )
    write_reports(summary, out, scenarios, title="testbed reproduce", fmt=fmt)
    claims = evaluate_claims(summary)
    fig_dir = out / "figures"
    figures = _write_figures(summary, scenarios, fig_dir, fmt)
    wall = time.perf_counter() - t0
    text = markdown(
        summary, claims, list(scenarios.values()), figures, wall, command, seeds, n_workers
    )
    md = out / "reproduction.md"
    write_text(md, text)
    if docs is not None:
        _publish(md, [out / rel for rel in figures.values()], Path(docs))
    return Reproduction(summary, claims, text, out, wall)


__all__ = [
    "DEFAULT_SEEDS",
    "EXPERIMENTS",
    "Claim",
    "Reproduction",
    "evaluate_claims",
    "markdown",
    "reproduce",
]
