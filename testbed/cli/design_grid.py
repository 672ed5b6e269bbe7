"""``testbed design … --speeds V1,V2,…``: a gain schedule, one CCL design per grid speed.

For each speed, in increasing order, the controller's model at that speed and the scenario's delay
bounds, a CCL design (as ``testbed design --objective decay``) started from the previous point's
gains (the first from the scenario's). A point whose design is certified by Theorem 1 + Lemma 1
keeps its gains and its decay rate; where the certificate cannot be had, the point falls back to
a recipe, marked not certified: K = dlqr(Q = diag(0, …, 0, 1, 0.1), R = 30) on [… ψ_L, y_L],
and L = A − 0.7 I (observer error e(k+1) = 0.7 e(k)). LQR and the predictor-observer share K.

With ``--recipe R`` no CCL is run: every point is the recipe with input weight R, checked by the
certificate (``testbed certify``) and marked certified where it holds.

Writes ``schedule.toml`` (the format of ``assets/schedules/*.toml``, :mod:`testbed.config.schedule`)
and ``certificate.json`` (one verdict per speed) to ``--out DIR``; exit code 0 when every point is
certified, 1 otherwise (the schedule is written either way).
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from dataclasses import replace

import numpy as np
import tomli_w

from controllers.base import LinearModelData
from controllers.lqr import dlqr_gain
from controllers.stability import DesignInfeasible, certify, design_ccl
from testbed.cli.certify import Problem, certificate_dict, out_dir
from testbed.config.schedule import GainSchedule
from testbed.errors import BadInput
from testbed.outputs import write_files
from testbed.params import GainSet

__all__ = ["parse_speeds", "recipe_gains", "run_grid"]

RECIPE_R = 30.0
RECIPE_OBSERVER_POLE = 0.7


def parse_speeds(text: str) -> list[float]:
    """``5,7.5,10`` → [5.0, 7.5, 10.0]; BadInput naming ``--speeds`` otherwise."""
    try:
        speeds = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise BadInput(f"--speeds: must be numbers separated by commas, got {text!r}") from None
    if len(speeds) < 2 or any(not (np.isfinite(v) and 0 < v <= 60) for v in speeds):
        raise BadInput(f"--speeds: need at least two speeds in (0, 60] m/s, got {text!r}")
    if any(b <= a for a, b in itertools.pairwise(speeds)):
        raise BadInput(f"--speeds: must increase strictly, got {text!r}")
    return speeds


def recipe_gains(prob: Problem, r: float = RECIPE_R) -> GainSet:
    """The recipe's gains (module docstring) at ``prob.speed``, input weight ``r``."""
    m = prob.model
    n = prob.n_states
    q = np.zeros(n)
    q[-2:] = (1.0, 0.1)
    k = dlqr_gain(LinearModelData.of(m), q, r)
    ell = np.array(m.A) - RECIPE_OBSERVER_POLE * np.eye(n)
    return GainSet(n, k, k, ell, name=f"recipe {prob.speed:g} m/s")


def run_grid(args: argparse.Namespace, prob: Problem) -> int:
    """Design every grid point; write the schedule and the verdicts. Returns the exit code."""
    speeds = parse_speeds(args.speeds)
    points, certified, decay, records = [], [], [], []
    start = prob.gains
    recipe = getattr(args, "recipe", None)
    if recipe is not None and not (np.isfinite(recipe) and recipe > 0):
        raise BadInput(f"--recipe: the input weight R must be > 0, got {recipe}")
    for v in speeds:
        p = replace(prob, speed=v, gains=start)
        m = p.model
        if recipe is not None:
            g = recipe_gains(p, recipe)
            cert = certify(m.A, m.B, g.K, g.L, p.bounds, p.uncertainty(), law=p.law)
            points.append(g)
            certified.append(bool(cert.certified))
            decay.append(float(cert.beta) if cert.certified else None)
            records.append(
                {"speed": v, "source": f"recipe R={recipe:g}"}
                | certificate_dict(replace(p, gains=g), cert, "identity")
            )
            print(f"  {v:g} m/s: {cert.summary()}", file=sys.stderr)
            continue
        try:
            des = design_ccl(
                m.A,
                m.B,
                p.bounds,
                p.uncertainty(),
                beta=args.beta,
                K0=start.K,
                L0=start.L,
                max_iter=args.iterations,
            )
            cert = des.certificate
        except DesignInfeasible as exc:
            des, cert = None, None
            print(f"  {v:g} m/s: no design ({exc})", file=sys.stderr)
        if des is not None and cert is not None and cert.certified:
            g = GainSet(p.n_states, des.K, des.K, des.L, name=f"ccl {v:g} m/s")
            points.append(g)
            certified.append(True)
            decay.append(float(cert.beta))
            records.append({"speed": v, "source": "ccl"} | certificate_dict(p, cert, "identity"))
            start = g
            print(f"  {v:g} m/s: {cert.summary()}", file=sys.stderr)
        else:
            g = recipe_gains(p)
            points.append(g)
            certified.append(False)
            decay.append(None)
            records.append({"speed": v, "source": "recipe", "certified": False})
            print(f"  {v:g} m/s: not certified; recipe gains", file=sys.stderr)
    b = prob.bounds
    how = "CCL designs" if recipe is None else f"dlqr recipe gains (R = {recipe:g})"
    schedule = GainSchedule(
        name=f"schedule-{prob.name}",
        description=(
            f"{prob.name}: {how} per speed for {b.describe()}; "
            f"{sum(certified)} of {len(speeds)} points certified"
        ),
        speeds=tuple(speeds),
        points=tuple(points),
        certified=tuple(certified),
        decay=tuple(decay),
        output_bounds=b.output,
        input_bounds=b.input,
    )
    d = out_dir(args, prob, "schedule")
    schedule_text = tomli_w.dumps(schedule.to_dict())
    cert_text = json.dumps({"points": records}, indent=2, default=str)
    write_files(
        {
            d / "schedule.toml": lambda tmp: tmp.write_text(schedule_text),
            d / "certificate.json": lambda tmp: tmp.write_text(cert_text),
        }
    )
    print(f"{sum(certified)} of {len(speeds)} grid points certified")
    print(f"wrote {d / 'schedule.toml'} and {d / 'certificate.json'}")
    schedule_path = (d / "schedule.toml").resolve()
    print(f'use the schedule in a scenario: [controller] schedule = "{schedule_path}"')
    return 0 if all(certified) else 1
