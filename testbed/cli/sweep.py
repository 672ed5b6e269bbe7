"""``testbed sweep``: many runs, scenarios × controllers × seeds, in parallel."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``sweep`` sub-command."""
    p = sub.add_parser(
        "sweep",
        help="many runs in parallel (local processes or Dask)",
        description="Run every scenario x controller x seed, in local processes (all cores by "
        "default) or on a Dask cluster, and write the sweep directory: summary.csv, summary.md, "
        "boxplot.png, trajectories.png and one run directory per run. An existing sweep "
        "directory is resumed: complete runs are not run again. A failed run is recorded in "
        "summary.csv (status, error) and the sweep goes on.",
    )
    p.add_argument("scenarios", nargs="+", metavar="SCENARIO", help="shipped name or TOML path")
    p.add_argument(
        "--controllers",
        default="",
        help="comma-separated controller names (default: each scenario's own list)",
    )
    p.add_argument(
        "--seeds", type=int, default=None, help="seeds 0..N-1 (default: each scenario's seeds)"
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="sweep directory (default: runs/<time>-sweep-<scenarios>)",
    )
    p.add_argument(
        "--workers", type=int, default=None, help="local worker processes (default: all cores)"
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="Dask scheduler address (tcp://host:8786); its workers must see --out",
    )
    rec = p.add_mutually_exclusive_group()
    rec.add_argument(
        "--rerun",
        choices=("all", "first"),
        default="all",
        help="Rerun recordings (recording.rrd): every run (default) or the first seed of each "
        "scenario and controller",
    )
    rec.add_argument("--no-rerun", action="store_true", help="write no Rerun recordings")
    p.add_argument("--duration", type=float, default=None, help="override the runs' duration [s]")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=run)


def default_out(kind: str, names: list[str]) -> Path:
    """A new directory under ``runs/`` named by time and what runs in it.

    Two sweeps started within the same second get distinct directories (``-2``, ``-3``, …), so
    that the second never resumes the first by accident.
    """
    from testbed.sim.experiment import unused_path

    stamp = time.strftime("%Y%m%d-%H%M%S")
    label = "+".join(Path(n).stem for n in names)[:80]
    return unused_path(Path("runs") / f"{stamp}-{kind}-{label}")


def run(args: argparse.Namespace) -> int:
    """Run the sweep; exit code 1 when any run failed, 0 otherwise."""
    from testbed.config import load_scenario
    from testbed.review import report
    from testbed.review.sweep_report import write_reports
    from testbed.sim.sweep import run_sweep

    scenarios = [load_scenario(s) for s in args.scenarios]
    if args.duration is not None:
        scenarios = [s.with_overrides(duration=args.duration) for s in scenarios]
    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()] or None
    out = args.out or default_out("sweep", [s.name for s in scenarios])
    summary = run_sweep(
        scenarios,
        controllers,
        args.seeds,
        out,
        workers=args.workers,
        scheduler=args.scheduler,
        rerun=False if args.no_rerun else {"all": True, "first": "first"}[args.rerun],
        progress=not args.no_progress,
    )
    write_reports(summary, out, {s.name: s for s in scenarios})
    print(report.table_text(report.summary_table(summary)))
    failed = summary[summary["status"] == "error"]
    for r in failed.itertuples(index=False):
        print(f"failed: {r.scenario} {r.controller} seed {r.seed}: {r.error}", file=sys.stderr)
    print(f"sweep directory: {out}")
    return 1 if len(failed) else 0
