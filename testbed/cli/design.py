"""``testbed design``: synthesise K and L by cone complementarity linearisation (CCL).

Examples::

    testbed design paper-sim --out runs/design-sim
    testbed design --vehicle hatchback --gains paper-sim --output-delay 4 7 --input-delay 3 5
    testbed design paper-sim --objective range --axis in --h2-max 16
    testbed design paper-sim --speeds 5,7.5,10,12.5,15     # a gain schedule across speed

``--objective decay`` (the default) designs for the given bounds. ``--objective range`` widens
h2^I (``--axis in``) or h2^O (``--axis out``) from the given bounds up to ``--h2-max`` by
bisection, with a CCL design at each candidate, and writes the gains of the largest range whose
certificate holds; ``certificate.json`` then lists every candidate tried.

The gains of ``--gains`` (or the scenario's) fix the channel structure and serve as K_lqr of the
written set; the new K (law u = K S⁻¹ Ẑ) and L are certified by the analysis of
``testbed certify`` before they are written. Writes ``gains.toml`` (the format of
``assets/gains/*.toml``) and ``certificate.json`` to ``--out DIR``; exit code 1 when no
certified gains were found. ``--speeds`` designs one point per speed and writes a gain schedule
instead (:mod:`testbed.cli.design_grid`, docs/speed.md).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from typing import get_args

import numpy as np

from controllers.stability import DesignInfeasible, design_ccl, design_largest_range
from controllers.stability.ccl import Axis
from testbed.cli import plain_help
from testbed.cli.certify import (
    add_problem_arguments,
    certificate_dict,
    check_out,
    out_dir,
    problem_from_args,
)
from testbed.cli.options import int_in
from testbed.config.schema import DELAY_MAX
from testbed.errors import BadInput
from testbed.outputs import write_files, write_text

__all__ = ["register"]


def _fmt_row(row: np.ndarray) -> str:
    return "[" + ", ".join(f"{v:.6g}" for v in row) + "]"


def gains_toml(
    name: str, description: str, n: int, K_lqr: np.ndarray, K: np.ndarray, L: np.ndarray
) -> str:
    """A gain-set TOML document (keys name, description, n_states, K_lqr, K, L)."""
    lines = [
        f'name = "{name}"',
        f'description = "{description}"',
        f"n_states = {n}",
        f"K_lqr = {_fmt_row(np.ravel(K_lqr))}",
        f"K = {_fmt_row(np.ravel(K))}",
        "L = [",
        *[f"  {_fmt_row(r)}," for r in L],
        "]",
    ]
    return "\n".join(lines) + "\n"


def _main(args: argparse.Namespace) -> int:
    check_out(args)
    if args.iterations < 1:
        raise BadInput(f"--iterations: must be >= 1, got {args.iterations}")
    if not (0 < args.beta <= 1):
        raise BadInput(f"--beta: must be a decay rate in (0, 1], got {args.beta}")
    # Options that would be ignored are refused: the user meant something else.
    if args.recipe is not None and args.speeds is None:
        raise BadInput("--recipe: goes with --speeds (a gain schedule); allowed: both or neither")
    if args.speeds is not None and args.objective == "range":
        raise BadInput(
            "--objective range: a gain schedule (--speeds) designs for the given bounds; "
            "allowed: --objective decay with --speeds"
        )
    if (args.h2_max is not None) != (args.objective == "range"):
        raise BadInput(
            "--h2-max: goes with --objective range (the largest h2 tried [steps]); "
            "allowed: both or neither"
        )
    prob = problem_from_args(args)
    if args.multipliers != "identity":
        raise BadInput("multipliers: the design uses Lemma 1 as printed; allowed: identity")
    if args.speeds is not None:
        from testbed.cli.design_grid import run_grid

        return run_grid(args, prob)
    m = prob.model
    ccl = {"beta": args.beta, "K0": prob.gains.K, "L0": prob.gains.L, "max_iter": args.iterations}
    extra: dict = {}
    if args.objective == "range":
        start = (prob.bounds.input if args.axis == "in" else prob.bounds.output).high
        if args.h2_max < start:
            raise BadInput(
                f"--h2-max: must be >= the given h2^{'I' if args.axis == 'in' else 'O'} = {start}, "
                f"got {args.h2_max}"
            )

        def report(h2: int, ok: bool) -> None:
            verdict = "certified" if ok else "not certified"
            print(f"  h2^{'I' if args.axis == 'in' else 'O'} = {h2}: {verdict}", file=sys.stderr)

        rd = design_largest_range(
            m.A,
            m.B,
            prob.bounds,
            prob.uncertainty(),
            axis=args.axis,
            h2_max=args.h2_max,
            progress=report,
            **ccl,
        )
        extra = {"range_tried": [{"h2": h, "certified": ok} for h, ok in rd.tried]}
        if rd.design is None:
            print(f"no certified design even for the given bounds; tried {rd.tried}")
            d = out_dir(args, prob, "design")
            write_text(d / "range.json", json.dumps(extra, indent=2))
            print(f"wrote {d / 'range.json'}")
            return 1
        des, b = rd.design, rd.bounds
        print(
            f"largest certified h2^{'I' if args.axis == 'in' else 'O'}: "
            f"{(b.input if args.axis == 'in' else b.output).high} (tried {rd.tried})"
        )
    else:
        try:
            des = design_ccl(m.A, m.B, prob.bounds, prob.uncertainty(), **ccl)
        except DesignInfeasible as exc:
            print(f"no design: {exc}", file=sys.stderr)
            return 1
        b = prob.bounds
    d = out_dir(args, prob, "design")
    cert = des.certificate
    rec = certificate_dict(replace(prob, bounds=b), cert, "identity")
    cert_text = json.dumps(rec | {"ccl_history": list(des.history)} | extra, indent=2)
    text = gains_toml(
        f"design-{prob.name}",
        f"CCL design for {b.describe()}, "
        f"stiffness band {prob.band}; {'certified' if cert.certified else 'NOT certified'}",
        prob.n_states,
        prob.gains.K_lqr,
        des.K,
        des.L,
    )
    # Renamed into place together: the certificate always describes the gains beside it.
    write_files(
        {
            d / "certificate.json": lambda tmp: tmp.write_text(cert_text),
            d / "gains.toml": lambda tmp: tmp.write_text(text),
        }
    )
    print(f"CCL: {des.iterations} iterations; {cert.summary()}")
    print(f"wrote {d / 'gains.toml'} and {d / 'certificate.json'}")
    print(f'use the gains in a scenario: [controller] gains = "{(d / "gains.toml").resolve()}"')
    return 0 if cert.certified else 1


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``design`` sub-command."""
    p = subparsers.add_parser(
        "design",
        help="synthesise gains by cone complementarity",
        description=plain_help(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_problem_arguments(p)
    p.add_argument("--beta", type=float, default=0.999, help="decay rate imposed in the design")
    p.add_argument("--iterations", type=int, default=30, help="largest number of CCL iterations")
    p.add_argument(
        "--objective",
        choices=("decay", "range"),
        default="decay",
        help="decay: gains for the given bounds; range: the largest certified delay range",
    )
    p.add_argument(
        "--axis", choices=get_args(Axis), default="in", help="range: widen h2^I (in) or h2^O (out)"
    )
    p.add_argument(
        "--h2-max",
        type=int_in(0, DELAY_MAX),
        default=None,
        help=f"range: largest h2 tried [steps], <= {DELAY_MAX}",
    )
    p.add_argument(
        "--speeds",
        default=None,
        help="comma-separated grid speeds [m/s]: write a gain schedule, one design per speed",
    )
    p.add_argument(
        "--recipe",
        type=float,
        default=None,
        help="with --speeds: dlqr recipe gains with this input weight R at every point instead "
        "of CCL, each certified where the certificate holds",
    )
    p.set_defaults(func=_main)
