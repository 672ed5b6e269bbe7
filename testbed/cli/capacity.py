"""``testbed capacity``: how many vehicles a fleet scenario's cell and server carry."""

from __future__ import annotations

import argparse

from testbed.cli import options
from testbed.outputs import check_out_dir, default_dir, removed_if_left_empty

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``capacity`` sub-command."""
    p = sub.add_parser(
        "capacity",
        help="the largest fleet (or smallest cell rate, fewest cores) within the told bounds",
        description="Run a [fleet] scenario over a grid of one key and K seeds and report the "
        "engineering capacity (every vehicle's effective d^O and d^I within its told bounds on "
        ">= 99 %% of its steps, in every seed) and the certified capacity (on every step): the "
        "largest fleet.size, or the smallest fleet.cell.<side>.rate, or the fewest "
        "fleet.server.cores. Writes the sweep's run directories and summary.csv, capacity.csv, "
        "capacity.md and the figure (p99 delay and fleet-worst mean |y_L| against the key) into "
        "--out; an existing directory is resumed.",
    )
    p.add_argument("scenario", metavar="SCENARIO", help="shipped name or TOML path, with [fleet]")
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="the key and values to seek the capacity over: fleet.size, "
        "fleet.cell.uplink.rate, fleet.cell.downlink.rate or fleet.server.cores (default: "
        "fleet.size from 1 to twice the scenario's, about a dozen sizes)",
    )
    options.add_seeds(p, default=5, default_help="default: 5")
    options.add_controller(p)
    options.add_out(p, "default: runs/<time>-capacity-<scenario>; an existing one is resumed")
    options.add_workers(p)
    options.add_duration(p)
    options.add_no_progress(p)
    options.add_set(p)
    options.add_format(p, "the capacity figure")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Seek the capacity; exit code 1 when a run failed, 0 otherwise."""
    from testbed.analysis.capacity import capacity_grid, result_text, run_capacity
    from testbed.config import load_scenario
    from testbed.config.overrides import check_options, parse_assignments
    from testbed.sim.sweep import accept_sweep_dir

    if args.out is not None:
        check_out_dir(args.out, accept=accept_sweep_dir, kind="sweep")
    check_options(
        parse_assignments(args.settings, "--set"),
        {"duration": "--duration" if args.duration is not None else None},
    )
    base = load_scenario(args.scenario, args.settings)
    capacity_grid(base, args.grid)  # bad input before a directory is made
    out = args.out or default_dir("capacity", base.name)
    with removed_if_left_empty(out):
        result = run_capacity(
            args.scenario,
            args.grid,
            seeds=args.seeds,
            out_dir=out,
            controller=args.controller,
            settings=args.settings,
            duration=args.duration,
            workers=options.worker_count(args),
            progress=not args.no_progress,
            fmt=args.format,
        )
    print(result_text(result))
    files = result.files
    print(f"results in {out}: {files['md']}, {files['csv']}, {files['figure']}")
    print(f"the runs: {out}/summary.csv and one fleet run directory per value and seed")
    return 1 if any(p.failed for p in result.points) else 0
