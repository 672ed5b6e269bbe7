"""``testbed sweep``: many runs, scenarios × controllers × seeds, in parallel."""

from __future__ import annotations

import argparse
import sys

from testbed.cli import options
from testbed.errors import BadInput
from testbed.outputs import check_out_dir, default_dir, removed_if_left_empty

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
        type=options.controller_list,
        default=None,
        metavar="REFS",
        help="comma-separated controller names or references (package.module:Class, "
        "path/to/file.py:Class, a registered name; default: each scenario's own list)",
    )
    options.add_seeds(p, default=None, default_help="default: each scenario's seeds")
    options.add_out(p, "default: runs/<time>-sweep-<scenarios>; an existing sweep is resumed")
    options.add_workers(p)
    options.add_scheduler(p)
    options.add_recording(p, default="all")
    options.add_duration(p)
    options.add_no_progress(p)
    options.add_set(p)
    options.add_format(p, "boxplot, trajectories and grid (png at 300 dpi)")
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="sweep a key of the scenario file over values (repeatable: every combination; one "
        "scenario only), e.g. network.uplink.delay.high=5,7,9; any key --set takes, not the same "
        "key as a --set; adds grid.csv, grid.md, grid.png (or --format)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the sweep; exit code 1 when any run failed, 0 otherwise."""
    from testbed.config import load_scenario
    from testbed.review import report
    from testbed.review.sweep_report import write_reports
    from testbed.sim.sweep import accept_sweep_dir, run_sweep

    if args.out is not None:
        check_out_dir(args.out, accept=accept_sweep_dir, kind="sweep")
    from testbed.config.overrides import check_options, parse_assignments

    check_options(
        parse_assignments(args.settings, "--set"),
        {
            "duration": "--duration" if args.duration is not None else None,
            "seeds": "--seeds" if args.seeds is not None else None,
            "controllers": "--controllers" if args.controllers is not None else None,
        },
    )
    points = []
    if args.grid:
        from testbed.sim.grid import expand_grid

        if len(args.scenarios) != 1:
            raise BadInput(f"--grid: sweeps one scenario, got {len(args.scenarios)}")
        points = expand_grid(args.scenarios[0], args.grid, args.settings)
        scenarios = [p.scenario for p in points]
    else:
        scenarios = [load_scenario(s, args.settings) for s in args.scenarios]
    if args.duration is not None:
        scenarios = [s.with_overrides(duration=args.duration) for s in scenarios]
    label = points[0].scenario.name.rsplit(".g", 1)[0] + "-grid" if points else None
    platoon = any(s.platoon is not None for s in scenarios)
    out = args.out or default_dir("sweep", label or "+".join(s.name for s in scenarios))
    with removed_if_left_empty(out):
        summary = run_sweep(
            scenarios,
            args.controllers,
            args.seeds,
            out,
            workers=options.worker_count(args),
            scheduler=args.scheduler,
            rerun=options.recording(args),
            progress=not args.no_progress,
        )
    if platoon:
        return _platoon_reports(summary, points, out, args.format)
    written = write_reports(summary, out, {s.name: s for s in scenarios}, fmt=args.format)
    print(report.table_text(report.summary_table(summary)))
    if points:
        from testbed.review.grid_report import write_grid_report

        paths = write_grid_report(
            summary, {p.scenario.name: p.values for p in points}, out, fmt=args.format
        )
        print(f"grid: {paths['csv']}, {paths['md']}, {paths['figure']}")
    failed = summary[summary["status"] == "error"]
    for r in failed.itertuples(index=False):
        print(f"failed: {r.scenario} {r.controller} seed {r.seed}: {r.error}", file=sys.stderr)
    print(f"sweep directory: {out}")
    for kind in ("boxplot", "trajectories"):
        if kind in written:
            print(f"{kind}: {written[kind]} (open it with: xdg-open {written[kind]})")
    if "summary_rrd" in written:
        print(f"compare the controllers (median, band, diverged runs) with: testbed view {out}")
    return 1 if len(failed) else 0


def _platoon_reports(summary, points, out, fmt) -> int:
    """A platoon sweep's reports (docs/platoon.md): summary.md, the grid's, the boundary's.

    With ``platoon.time_gap`` among the grid's keys, the boundary is read off the grid (the
    smallest swept h whose runs are all string stable, per value of the other keys) and drawn
    with the analytic one where the points' delays are constant.
    """
    import pandas as pd

    from testbed.review.grid_report import grid_frame, write_grid_report
    from testbed.review.platoon_report import (
        platoon_grid,
        platoon_summary_table,
        write_platoon_summary,
    )
    from testbed.tabular import text_table

    values = {p.scenario.name: p.values for p in points} if points else None
    md = write_platoon_summary(summary, out, values)
    table = platoon_summary_table(summary, values)
    print(text_table(
        [[f"{v:.4g}" if isinstance(v, float) else str(v) for v in r]
         for r in table.itertuples(index=False)],
        header=tuple(table.columns),
    ))  # fmt: skip
    print(f"sweep directory: {out}")
    print(f"summary: {out / 'summary.csv'}, {md}")
    if points:
        assert values is not None
        shown, metrics = platoon_grid(summary)
        paths = write_grid_report(shown, values, out, fmt=fmt, metrics=metrics)
        print(f"grid: {paths['csv']}, {paths['md']}, {paths['figure']}")
        keys = list(points[0].values)
        if "platoon.time_gap" in keys:
            from testbed.analysis.platoon_boundary import (
                analytic_boundary,
                boundary_from_grid,
                constant_loop_delay,
            )
            from testbed.review.platoon_report import write_boundary

            first = points[0].scenario
            dt = first.network.control_period
            delays = {p.scenario.name: constant_loop_delay(p.scenario) for p in points}
            measured = boundary_from_grid(grid_frame(summary, values), keys, delays, dt)
            known = sorted({int(d) for d in measured["delay_steps"].dropna()})
            analytic = analytic_boundary(first, known) if known else None
            title = f"{first.name.rsplit('.g', 1)[0]}: boundary read off the grid of h"
            b = write_boundary(measured, analytic, out, fmt, title)
            print(text_table(
                [[f"{v:.4g}" if isinstance(v, float) else str(v) for v in r]
                 for r in pd.read_csv(b["csv"]).itertuples(index=False)],
                header=tuple(pd.read_csv(b["csv"]).columns),
            ))  # fmt: skip
            print(f"boundary: {b['csv']}, {b['md']}, {b['figure']}")
    failed = summary[summary["status"] == "error"]
    for r in failed.itertuples(index=False):
        print(f"failed: {r.scenario} {r.controller} seed {r.seed}: {r.error}", file=sys.stderr)
    return 1 if len(failed) else 0
