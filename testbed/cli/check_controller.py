r"""``testbed check-controller REF``: the controller contract, exercised on the linear plant.

Examples::

    testbed check-controller ./my_controller.py:MyController
    testbed check-controller my_pkg.module:MyController --scenario paper-sim \
        --set controller.options.gain=0.5
    testbed check-controller proposed

The checks (testbed.contracts): the controller builds, resets, its steps before any packet are
finite, every step returns a real number, finite measurements give finite commands, the same
seed gives the same commands, a NaN measurement does not make it raise, and its median step is
shorter than the control period. Exit code 0 when every check passes, 1 when one fails, 2 for a
reference that cannot be loaded or built.
"""

from __future__ import annotations

import argparse

from testbed.cli import options
from testbed.errors import BadInput

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``check-controller`` sub-command."""
    p = sub.add_parser(
        "check-controller",
        help="check a controller against the controller contract",
        description="Build the controller from a scenario's setup and exercise it on the "
        "scenario's linear plant (types, determinism, finite output, no packet yet, a NaN "
        "measurement, step time); print one line per check. Exit 0: all pass, 1: a check "
        "failed, 2: the reference cannot be loaded or built.",
    )
    p.add_argument(
        "controller",
        metavar="REF",
        help="built-in or registered name, package.module:Class or path/to/file.py:Class",
    )
    p.add_argument(
        "--scenario",
        default="linear-sim",
        help="scenario whose model, gains, delays and options the controller gets "
        "(default: linear-sim; always on its linear plant); --set controller.options.KEY=VALUE "
        "gives the controller a constructor option",
    )
    options.add_set(p)  # controller.options.KEY=VALUE: a constructor option
    p.add_argument("--seed", type=int, default=0, help="seed of the closed-loop runs, >= 0")
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="simulated time of each run [s] (default: the scenario's, at most 10 s)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the checks and print the report; 0 when all pass, 1 otherwise."""
    from testbed.config.schema import DURATION_MAX, SEED_MAX
    from testbed.contracts import check_controller

    if not 0 <= args.seed <= SEED_MAX:
        raise BadInput(f"--seed: must be an integer in [0, {SEED_MAX}], got {args.seed}")
    if args.duration is not None and not 0 < args.duration <= DURATION_MAX:
        raise BadInput(
            f"--duration: must be a number in (0, {DURATION_MAX:g}] s, got {args.duration}"
        )
    from testbed.config import load_scenario

    report = check_controller(
        args.controller,
        load_scenario(args.scenario, args.settings),
        seed=args.seed,
        duration=args.duration,
    )
    print(report.text())
    return 0 if report.ok else 1
