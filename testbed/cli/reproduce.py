"""``testbed reproduce``: the paper's two experiments on the MuJoCo plant, and its claims checked.

The experiments, the claims and the report are :mod:`testbed.analysis.reproduction`; this module
is the command line.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from testbed.analysis.reproduction import DEFAULT_SEEDS, reproduce
from testbed.cli import options
from testbed.config.schema import PLANT_KINDS
from testbed.outputs import check_out_dir, default_dir, removed_if_left_empty

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``reproduce`` sub-command."""
    p = sub.add_parser(
        "reproduce",
        help="re-run the paper's experiments",
        description="Re-run the paper's simulation and field experiments on the MuJoCo plant "
        "(every controller, 10 seeds each), write box plots (Fig. 12), trajectories (Fig. 6), "
        "the summary table and one line per claim of the paper saying whether the measured "
        "ordering holds. An existing --out directory is resumed.",
    )
    options.add_out(p, "default: runs/<time>-reproduce-paper; an existing one is resumed")
    options.add_seeds(
        p, default=DEFAULT_SEEDS, default_help=f"per controller, default {DEFAULT_SEEDS}"
    )
    p.add_argument(
        "--docs",
        type=Path,
        default=None,
        help="also write reproduction.md and figures/*.png (or --format) into this directory "
        "(e.g. docs)",
    )
    options.add_format(p, "the box plots and trajectories (png at 300 dpi)")
    options.add_workers(p)
    options.add_scheduler(p)
    options.add_recording(p, default="first")
    options.add_duration(p)
    p.add_argument(
        "--plant",
        choices=PLANT_KINDS,
        default=None,
        help="override the plant (quick checks; the paper's experiments are on mujoco)",
    )
    options.add_no_progress(p)
    p.set_defaults(func=run)


def _command_line(args: argparse.Namespace) -> str:
    """The command as the user would type it (the options that differ from the defaults)."""
    parts = ["testbed reproduce"]
    if args.seeds != DEFAULT_SEEDS:
        parts.append(f"--seeds {args.seeds}")
    for flag, value in (("--docs", args.docs), ("--duration", args.duration)):
        if value is not None:
            parts.append(f"{flag} {value}")
    if args.plant is not None:
        parts.append(f"--plant {args.plant}")
    if args.rerun != "first":
        parts.append(f"--rerun {args.rerun}")
    if args.format != "png":
        parts.append(f"--format {args.format}")
    return " ".join(parts)


def run(args: argparse.Namespace) -> int:
    """Run ``testbed reproduce``; exit code 1 when a run failed, 0 otherwise."""
    from testbed.review import report
    from testbed.sim.sweep import accept_sweep_dir

    if args.out is not None:
        check_out_dir(args.out, accept=accept_sweep_dir, kind="sweep")
    if args.docs is not None:
        check_out_dir(args.docs, "--docs", accept=lambda _: True)
    out = args.out or default_dir("reproduce", "paper")
    command = _command_line(args)
    with removed_if_left_empty(out):
        result = reproduce(
            out,
            seeds=args.seeds,
            docs=args.docs,
            workers=options.worker_count(args),
            scheduler=args.scheduler,
            rerun=options.recording(args),
            duration=args.duration,
            plant=args.plant,
            progress=not args.no_progress,
            command=command,
            fmt=args.format,
        )
    print(report.table_text(report.summary_table(result.summary)))
    print()
    for claim in result.claims:
        print(claim.line())
    print(f"\nwall time {result.wall_s:.1f} s; report: {out / 'reproduction.md'}")
    figures = sorted((Path(out) / "figures").glob(f"*.{args.format}"))
    if figures:
        print(f"figures: {out / 'figures'} (open one with: xdg-open {figures[0]})")
    if (Path(out) / "summary.rrd").is_file():
        print(f"compare the controllers (median, band, diverged runs) with: testbed view {out}")
    if args.docs is not None:
        print(f"written: {Path(args.docs) / 'reproduction.md'} and {Path(args.docs) / 'figures'}")
    failed = int((result.summary["status"] == "error").sum())
    return 1 if failed else 0
