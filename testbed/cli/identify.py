"""``testbed identify``: the controllers' linear model from the MuJoCo plant or a car's log.

Two sources:

* the MuJoCo plant (default), driven open-loop on a straight road at ``--speed`` by steps, a
  chirp and a PRBS of small amplitude (no network, sensor noise as configured), with a
  different held-out manoeuvre (:mod:`testbed.analysis.identification.excite`);
* ``--log FILE``: a CSV or Parquet log of a real car with the columns of
  :mod:`~testbed.analysis.identification.data`
  (t, v, delta, r; optionally beta, psi, y, ay, rho); the
  held-out part is ``--validation FILE`` or the last ``--holdout`` fraction of the log.

The fit (:mod:`~testbed.analysis.identification.fit`)
estimates c_f, c_r (and on request I_z, a steering
lag, a dead time, a steering offset, a tyre relaxation length, the roll stiffness, damping and
inertia) by least squares on the linear model's simulated response, with 95 % intervals from
the Jacobian. The fitted model (``--model``) is the paper's single-track model or the 3-DOF
single-track model with body roll, its roll parameters from the base set's ``[body]``, with or
without a tyre relaxation length (``--relaxation``). The MuJoCo source assumes the plant's
physics (roll, σ_α = 0.4 m); for a log, what is not given is chosen from the log: the candidate
of {single-track, roll} × {no relaxation, 0.4 m} that explains it best
(:mod:`~testbed.analysis.identification.choose`), and the report says which and why. The
identified set carries only the paper's model's parameters either way, so the controllers stay
on the paper's model. The validation
(:mod:`testbed.analysis.identification.validate`) is the multi-step prediction error over the delay
horizon. Output directory (``--out``, default a new one in ``runs/``): ``identified.toml`` (a
parameter set a scenario can name as ``[controller] model``), ``identification.json``,
``report.txt``, ``fit.png``, ``prediction.png``, and the logs used (``estimation.csv``,
``validation.csv``). Exit code 2 on a bad log, naming the column or the problem.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from testbed.analysis.identification.choose import (
    TYPICAL_RELAXATION,
    ModelChoice,
    assumed_model,
    choose_model,
    describe_model,
)
from testbed.analysis.identification.data import (
    OPTIONAL_COLUMNS,
    REQUIRED_COLUMNS,
    UNITS,
    DriveLog,
    load_log,
)
from testbed.analysis.identification.excite import Excitation, mujoco_logs
from testbed.analysis.identification.fit import FREE_PARAMETERS, OUTPUTS, FitOptions
from testbed.analysis.identification.model import HOLDS, ROLL_KEYS
from testbed.analysis.identification.report import report_text, write_outputs
from testbed.analysis.identification.run import MODELS, identify, model_params
from testbed.analysis.identification.validate import CONTROL_PERIOD, DEFAULT_HORIZON
from testbed.cli.options import add_format, float_in, int_in
from testbed.config.schema import SEED_MAX, SPEED_MAX
from testbed.errors import BadInput
from testbed.outputs import check_out_dir, default_dir
from testbed.params import VehicleParams, load_vehicle
from testbed.plant.base import TYRE_MODES, SensorNoise

__all__ = ["main", "register", "run"]


def _parse_list(text: str, allowed: tuple[str, ...], flag: str) -> tuple[str, ...]:
    items = tuple(s.strip() for s in text.split(",") if s.strip())
    if not items:
        raise BadInput(f"{flag}: name at least one; allowed: {', '.join(allowed)}")
    for item in items:
        if item not in allowed:
            raise BadInput(f"{flag}: unknown name {item!r}; allowed: {', '.join(allowed)}")
    if len(set(items)) != len(items):
        raise BadInput(f"{flag}: a name given twice in {text!r}; give each once")
    return items


def _check_roll(free: tuple[str, ...], model: str | None) -> None:
    """Roll parameters can be fitted only in the model with roll (before any work)."""
    roll = sorted(ROLL_KEYS & set(free))
    if roll and model not in ("roll", None):
        raise BadInput(
            f"--fit: {', '.join(roll)}: only with the roll model; allowed: --model roll, "
            "or no roll parameter"
        )


def _parse_noise(text: str) -> SensorNoise:
    if text == "default":
        return SensorNoise()
    if text == "none":
        return SensorNoise.none()
    try:
        values = tuple(float(s) for s in text.split(","))
    except ValueError:
        raise BadInput(
            f"--noise: got {text!r}; allowed: default, none, or 4 comma-separated 1σ values "
            "for beta [rad], r [rad/s], psi_L [rad], y_L [m]"
        ) from None
    try:
        return SensorNoise(values)  # type: ignore[arg-type]
    except ValueError as exc:
        raise BadInput(str(exc), source="--noise") from None


def _split(log: DriveLog, holdout: float) -> tuple[DriveLog, DriveLog]:
    if not 0.05 <= holdout <= 0.7:
        raise BadInput(f"--holdout: must be in [0.05, 0.7], got {holdout}")
    cut = round(log.n * (1 - holdout))
    return (
        log.slice(0, cut, f"{log.source}[first {100 * (1 - holdout):.0f} %]"),
        log.slice(cut, log.n, f"{log.source}[last {100 * holdout:.0f} %]"),
    )


MIN_SPEED = 0.5  # [m/s]: below it the lateral model cannot be identified (excite.mujoco_logs)
AMPLITUDE_MAX = 0.2  # [rad] of the excitation (excite.Excitation)
# The manoeuvre's scale: at 0.3 the held-out manoeuvre is 2.4 s (the validation needs 2 s); at 100
# the drive is 50 minutes of simulated time.
DURATION_SCALE = (0.3, 100.0)
RELAXATION_MAX = 10.0  # [m]: tyre relaxation lengths are tenths of a metre

COLUMNS_HELP = "; ".join(
    f"{c} [{UNITS[c]}]" + ("" if c in REQUIRED_COLUMNS else " (optional)")
    for c in REQUIRED_COLUMNS + OPTIONAL_COLUMNS
)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``identify`` command."""
    p = subparsers.add_parser(
        "identify",
        help="identify the linear model from the plant or a log",
        description=(
            "Identify the linear lateral model's cornering stiffnesses (and optionally I_z, "
            "steering lag / dead time / offset, tyre relaxation length) from the MuJoCo plant "
            "driven by its own excitation, or from a real car's log (--log). Log columns: "
            f"{COLUMNS_HELP}. beta: side-slip at the CG; psi: heading and y: CG offset, both "
            "relative to a straight reference line; delta: front road-wheel angle; all + left. "
            "Writes identified.toml (usable as a scenario's [controller] model), "
            "identification.json, report.txt, fit.png, prediction.png (or --format)."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--vehicle", default="cs55", help="base parameter set (name or TOML path)")
    p.add_argument("--log", type=Path, help="CSV / Parquet log of a car (else: the MuJoCo plant)")
    p.add_argument("--validation", type=Path, help="held-out log (with --log)")
    p.add_argument(
        "--holdout",
        type=float_in(0.05, 0.7, low_open=False),
        default=0.3,
        help="held-out fraction of --log without --validation, in [0.05, 0.7]",
    )
    p.add_argument(
        "--speed",
        type=float_in(MIN_SPEED, SPEED_MAX),
        help=f"MuJoCo: speed ({MIN_SPEED:g}, {SPEED_MAX:g}] m/s; default the set's v",
    )
    p.add_argument(
        "--noise",
        default="default",
        help="MuJoCo sensor noise: default | none | 4 comma-separated 1σ [rad, rad/s, rad, m]",
    )
    p.add_argument(
        "--tyre-mode",
        default="magic-formula",
        choices=TYRE_MODES,
        help="MuJoCo: tyre forces from the Magic Formula (default) or MuJoCo's own friction",
    )
    p.add_argument(
        "--amplitude",
        type=float_in(0.0, AMPLITUDE_MAX),
        help=f"MuJoCo: steering amplitude (0, {AMPLITUDE_MAX:g}] rad",
    )
    p.add_argument(
        "--duration-scale",
        type=float_in(*DURATION_SCALE, low_open=False),
        default=1.0,
        help="MuJoCo: scale the manoeuvre durations, in [{:g}, {:g}]".format(*DURATION_SCALE),
    )
    p.add_argument(
        "--seed", type=int_in(0, SEED_MAX), default=0, help="MuJoCo: PRBS and noise seed, >= 0"
    )
    p.add_argument(
        "--fit",
        default="c_f,c_r",
        help=f"parameters to estimate, from {','.join(FREE_PARAMETERS)}",
    )
    p.add_argument(
        "--outputs",
        help="fitted channels from beta,r,ay; default: MuJoCo r (see docs), log: all present",
    )
    p.add_argument(
        "--relaxation",
        type=float_in(0.0, RELAXATION_MAX, low_open=False),
        help=f"tyre relaxation length in the model, [0, {RELAXATION_MAX:g}] m; default: MuJoCo "
        f"the plant's ({TYPICAL_RELAXATION:g}), log: 0 or {TYPICAL_RELAXATION:g}, whichever "
        "explains the log better (see the report)",
    )
    p.add_argument(
        "--model",
        choices=MODELS,
        help=(
            "fitted model: the paper's single-track model, or with body roll about a roll axis "
            "at the ground (roll stiffness, damping, inertia and CG height from the set's "
            "[body]); default: MuJoCo roll, log: whichever explains the log better (see the "
            "report)"
        ),
    )
    p.add_argument("--hold", default="foh", choices=HOLDS, help="δ between log samples")
    p.add_argument(
        "--horizon", type=int_in(1), default=DEFAULT_HORIZON, help="prediction [steps], >= 1"
    )
    p.add_argument(
        "--control-period",
        type=float_in(0.0, 1.0),
        default=CONTROL_PERIOD,
        help="T_c, (0, 1] s",
    )
    p.add_argument("--name", help="name of the identified set")
    p.add_argument("--out", type=Path, help="output directory (default: a new one in runs/)")
    p.add_argument("--no-plots", action="store_true", help="skip the plots")
    add_format(p, "fit and prediction (png at 110 dpi)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the command; returns the exit code."""
    if args.out is not None:
        check_out_dir(args.out)
    if args.validation is not None and args.log is None:
        raise BadInput("--validation: a held-out log goes with --log (the log to fit)")
    try:
        base = load_vehicle(args.vehicle)
    except ValueError as exc:
        raise BadInput(str(exc), source="--vehicle") from None
    free = _parse_list(args.fit, FREE_PARAMETERS, "--fit")
    outputs = _parse_list(args.outputs, OUTPUTS, "--outputs") if args.outputs is not None else None
    if not (math.isfinite(args.control_period) and args.control_period > 0):
        raise BadInput(f"--control-period: must be > 0 s, got {args.control_period}")
    if args.log is not None:
        log = load_log(args.log)
        if args.validation is not None:
            est, val = log, load_log(args.validation)
        else:
            est, val = _split(log, args.holdout)
        _check_roll(free, args.model)
        if args.speed is not None:
            raise BadInput(
                "--speed: applies to the MuJoCo source only; a log carries its own speed (column v)"
            )
        meta: dict[str, Any] = {"source": "log", "log": str(args.log)}
        label = args.log.stem
        options = FitOptions(free=free, outputs=outputs, hold=args.hold)
        # What the log does not say is chosen from it: the candidate that explains it best.
        choice = choose_model(est, base, options, args.model, args.relaxation)
    else:
        from testbed.plant.tyre import TyreParams

        speed = args.speed if args.speed is not None else base.lateral.v
        if not args.duration_scale > 0:
            raise BadInput(f"--duration-scale: must be > 0, got {args.duration_scale}")
        # The SUV rolls (roll mode ≈ 1.4 Hz on the CS55, inside the excitation band).
        model = args.model or "roll"
        _check_roll(free, model)
        model_params(base, model)  # a set whose roll cannot be derived fails before driving
        exc = Excitation(amplitude=args.amplitude, seed=args.seed).scaled(args.duration_scale)
        est, val, meta = mujoco_logs(
            base, speed, exc, noise=_parse_noise(args.noise), tyre_mode=args.tyre_mode
        )
        # The plant's tyres relax over σ_α; the paper's model has none (see the docs).
        relaxation = args.relaxation if args.relaxation is not None else TyreParams.sigma_alpha
        if outputs is None:
            outputs = ("r",)
        label = f"mujoco-{speed:g}"
        options = FitOptions(free=free, outputs=outputs, hold=args.hold)
        choice = _plant_choice(est, base, options, args.model, args.relaxation, model, relaxation)
    result = identify(
        est,
        val,
        base,
        options,
        hold=args.hold,
        horizon=args.horizon,
        control_period=args.control_period,
        name=args.name,
        meta=meta,
        choice=choice,
    )
    out = args.out or default_dir("identify", f"{base.name}-{label}")
    write_outputs(result, out, plots=not args.no_plots, fmt=args.format)
    print(report_text(result))
    print(f"wrote {out}/identified.toml (report.txt and identification.json beside it)")
    if not args.no_plots:
        print(f"open the fit with: xdg-open {out}/fit.{args.format} (and prediction.{args.format})")
    print(
        f'use the set in a scenario: [controller] model = "{(out / "identified.toml").resolve()}"'
    )
    if not result.verdict.ok:
        print(f"testbed identify: {result.verdict.line()}", file=sys.stderr)
        return 1
    return 0


def _plant_choice(
    est: DriveLog,
    base: VehicleParams,
    options: FitOptions,
    given_model: str | None,
    given_relaxation: float | None,
    model: str,
    relaxation: float,
) -> ModelChoice:
    """The MuJoCo source's model: the plant's physics unless given, the candidates beside it."""
    if given_model is None and given_relaxation is None:
        reason = (
            f"{describe_model(model, relaxation)}: the MuJoCo plant's physics (its SUV body "
            f"rolls on its suspension, its tyres relax over σ_α = {relaxation:g} m)"
        )
        by = "plant"
    else:
        given = [f"--model {given_model}" if given_model else "", ""]
        if given_relaxation is not None:
            given[1] = f"--relaxation {given_relaxation:g}"
        reason = (
            f"{describe_model(model, relaxation)}: {' and '.join(g for g in given if g)} given, "
            "the rest the MuJoCo plant's physics"
        )
        by = "options"
    return assumed_model(est, base, options, model, relaxation, by, reason)  # type: ignore[arg-type]


def main(argv: list[str] | None = None) -> int:
    """``python -m testbed.cli.identify``: the same as ``testbed identify``."""
    from testbed.cli import main as cli_main

    return cli_main(["identify", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
