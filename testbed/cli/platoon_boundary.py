"""``testbed platoon-boundary``: a platoon's string-stability boundary, h against delay."""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

from testbed.cli import options
from testbed.errors import BadInput
from testbed.outputs import check_out_dir, default_dir, removed_if_left_empty

__all__ = ["register", "run"]


def _delays(text: str) -> list[int]:
    """``--delays 0,1,2``: distinct whole steps >= 0."""
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"got {text!r}; allowed: comma-separated whole numbers of steps >= 0, e.g. 0,1,2,3,4"
        ) from None
    if not values or any(v < 0 for v in values) or len(set(values)) < len(values):
        raise argparse.ArgumentTypeError(
            f"got {text!r}; allowed: distinct whole numbers of steps >= 0, e.g. 0,1,2,3,4"
        )
    return values


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"got {text!r}; allowed: a number of seconds > 0")
    return value


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``platoon-boundary`` sub-command."""
    p = sub.add_parser(
        "platoon-boundary",
        help="a platoon's string-stability boundary, h against delay",
        description="For each constant delay of n steps on the uplink and on the downlink, find "
        "the smallest time gap h whose run keeps every follower's gap-error amplification "
        "||e_i||_2/||e_(i-1)||_2 <= 1 without a collision (bisection on runs of SCENARIO), and "
        "the analytic boundary of plain CACC (||Gamma||_inf <= 1, testbed.analysis."
        "string_stability). Writes boundary.csv, boundary.md and the figure of both against "
        "the loop delay (docs/platoon.md).",
    )
    p.add_argument("scenario", metavar="SCENARIO", help="a [platoon] scenario (name or TOML)")
    p.add_argument(
        "--delays",
        type=_delays,
        default=[0, 1, 2, 3, 4],
        metavar="N,N,...",
        help="constant delays, steps each way (loop delay 2N steps; default 0,1,2,3,4)",
    )
    p.add_argument(
        "--tol",
        type=_positive,
        default=0.01,
        metavar="S",
        help="the bisection's final bracket width [s] (default 0.01)",
    )
    p.add_argument(
        "--jitter",
        type=options.int_in(0, 1000),
        default=0,
        metavar="J",
        help="each link's delay uniform on n … n + J whole steps instead of n (default 0: "
        "constant); the x axis is then the mean loop delay 2n + J, where the analytic line is "
        "drawn for a constant delay",
    )
    p.add_argument(
        "--compare",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="a boundary per value, all in one figure (repeatable: every combination), e.g. "
        "platoon.compensation=false,true or platoon.kd=0.5,0.7; any key --set takes but "
        "the delays, not the same key as a --set",
    )
    p.add_argument("--seed", type=options.int_in(0, 2**63 - 1), default=None,
                   help="the runs' seed (default: the scenario's)")  # fmt: skip
    options.add_out(p, "default: runs/<time>-platoon-boundary-<scenario>")
    options.add_set(p)
    options.add_format(p, "the boundary figure (png at 300 dpi)")
    p.set_defaults(func=run)


def _variant_label(combo: list[Any]) -> str:
    """``gap=radar, compensation=true``: the compared keys' last parts and their values."""
    return ", ".join(f"{a.key.rsplit('.', 1)[-1]}={a.text.partition('=')[2]}" for a in combo)


def _difference(h_low: float, h: float, h_star: float) -> str:
    """The measured boundary against h*: the bracket's ends, ``-2.9 … -1.9 %``."""
    if not (math.isfinite(h) and math.isfinite(h_star)):
        return "-"
    high = 100 * (h / h_star - 1.0)
    if not math.isfinite(h_low):
        return f"≤ {high:+.1f} %"
    return f"{100 * (h_low / h_star - 1.0):+.1f} … {high:+.1f} %"


def _loop_label(scenario: Any) -> str:
    """What the analytic boundary depends on: τ, k_p, k_d and T_c."""
    pc = scenario.platoon
    return (
        f"τ = {pc.actuator_lag:g} s, k_p = {pc.kp:g}, k_d = {pc.kd:g}, "
        f"T_c = {scenario.network.control_period:g} s"
    )


def run(args: argparse.Namespace) -> int:
    """Measure and draw the boundary (one per compared combination); exit 0."""
    import numpy as np
    import pandas as pd

    from testbed.analysis.platoon_boundary import (
        H_MAX,
        analytic_boundary,
        measure_boundary,
        with_delay,
    )
    from testbed.config import load_scenario
    from testbed.config.overrides import check_disjoint, parse_assignments
    from testbed.review.platoon_report import write_boundary
    from testbed.sim.grid import grid_combinations
    from testbed.tabular import text_table

    if args.out is not None:
        check_out_dir(args.out, accept=lambda p: (p / "boundary.csv").is_file(), kind="boundary")
    sets = parse_assignments(args.settings, "--set")
    combos = grid_combinations(args.compare, "--compare") if args.compare else [[]]
    if args.compare:
        check_disjoint(sets, combos[0])
    # Every variant is read (and checked) before the first run.
    variants = [(combo, load_scenario(args.scenario, [*sets, *combo])) for combo in combos]
    scenario = variants[0][1]
    if scenario.platoon is None:
        raise BadInput(
            "platoon-boundary: the scenario has no [platoon] table; allowed: a platoon scenario "
            "(docs/platoon.md, e.g. platoon-sine)",
            key=("platoon",),
            source=scenario.source or scenario.name,
        )
    for combo, _ in variants:
        with_delay(args.scenario, [*sets, *combo], 0, args.jitter)  # a delay key: exit 2 now
    for _, sc in variants:
        if sc.platoon is not None and sc.platoon.followers < 2:
            raise BadInput(
                f"{sc.platoon.followers}; the boundary compares each follower's gap error with "
                "its predecessor's (from follower 2 on); allowed: 2 or more followers",
                key=("platoon", "followers"),
                source=sc.source or sc.name,
            )
    notes = []
    for combo, sc in variants:
        pc = sc.platoon
        assert pc is not None
        if pc.compensation or (pc.controller and pc.controller != "cacc"):
            what = "platoon.compensation" if pc.compensation else "platoon.controller"
            label = f" ({_variant_label(combo)})" if combo else ""
            notes.append(f"the analytic line is plain CACC's; the runs{label} use {what}")
    dt, jitter = scenario.network.control_period, args.jitter
    loop_delays = [2 * n + jitter for n in args.delays]
    # Each variant's own analytic boundary (a compared key may be one of its loop's: τ, k_p …).
    analytic = pd.concat(
        [
            analytic_boundary(sc, loop_delays).assign(
                variant=_variant_label(combo), loop=_loop_label(sc)
            )
            for combo, sc in variants
        ],
        ignore_index=True,
    )
    if not args.compare:
        analytic = analytic.drop(columns=["variant", "loop"])
    t0 = time.perf_counter()
    rows = []
    for combo, _ in variants:
        own = analytic[analytic["variant"] == _variant_label(combo)] if args.compare else analytic
        for n, guess in zip(args.delays, own["h"], strict=True):
            probe = with_delay(args.scenario, [*sets, *combo], n, jitter)
            h, h_low, runs = measure_boundary(probe, guess, args.tol, args.seed)
            row = {"variant": _variant_label(combo)} if combo else {}
            rows.append({**row, "delay_each_way": n, "jitter": jitter,
                         "delay_steps": 2 * n + jitter, "delay_s": (2 * n + jitter) * dt,
                         "h": h, "h_low": h_low, "runs": runs})  # fmt: skip
    measured = pd.DataFrame(rows)
    wall = time.perf_counter() - t0
    out = args.out or default_dir("platoon-boundary", scenario.name)
    pc = scenario.platoon
    compared = {a.key for a in combos[0]}
    title = f"{scenario.name}: {pc.followers} followers"
    if not compared & {"platoon.compensation", "platoon.controller"}:
        title += f", {pc.cacc}"
    if "platoon.gap" not in compared:
        title += f", gap = {pc.gap}"
    title += f", T_c = {dt:g} s" + (f", delays n … n + {jitter} steps" if jitter else "")
    with removed_if_left_empty(out):
        out.mkdir(parents=True, exist_ok=True)
        paths = write_boundary(measured, analytic, out, args.format, title)
    table = pd.read_csv(paths["csv"], keep_default_na=False, na_values=[""])
    each = (lambda n: f"{n}..{n + jitter}") if jitter else str
    body = [
        (
            *((r.variant,) if args.compare else ()),
            f"{each(r.delay_each_way)} + {each(r.delay_each_way)}",
            f"{r.delay_s:.3g}",
            f"{r.h:.3f}" if math.isfinite(r.h) else "-",
            f"{r.h_low:.3f}" if math.isfinite(r.h_low) else "-",
            f"{r.h_analytic:.3f}" if math.isfinite(r.h_analytic) else f"> {H_MAX:g}",
            _difference(r.h_low, r.h, r.h_analytic),
        )
        for r in table.itertuples(index=False)
    ]
    header = ("delay [steps]", "d [s]" if not jitter else "mean d [s]", "h measured [s]",
              "unstable at [s]", "h* plain CACC [s]", "difference (bracket)")  # fmt: skip
    if args.compare:
        header = ("variant", *header)
    print(text_table(body, header=header))
    print(f"{int(measured['runs'].sum())} runs in {wall:.1f} s, bracket {args.tol:g} s")
    missing = table[~np.isfinite(table["h"].to_numpy(float))]
    if len(missing):
        notes.append(f"no string-stable h up to {H_MAX:g} s at {len(missing)} of the delays ('-')")
    for note in notes:
        print(f"note: {note}")
    print(f"results: {paths['csv']}, {paths['md']}, {paths['figure']}")
    return 0
