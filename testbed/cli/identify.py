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
single-track model with body roll, its roll parameters from the base set's ``[body]`` (default
for the MuJoCo source, whose SUV rolls); the identified set carries only the paper's model's
parameters either way, so the controllers stay on the paper's model. The validation
(:mod:`testbed.analysis.identification.validate`) is the multi-step prediction error over the delay
horizon. Output directory (``--out``, default a new one in ``runs/``): ``identified.toml`` (a
parameter set a scenario can name as ``[controller] model``), ``identification.json``,
``report.txt``, ``fit.png``, ``prediction.png``, and the logs used (``estimation.csv``,
``validation.csv``). Exit code 2 on a bad log, naming the column or the problem.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from testbed.analysis.identification.data import (
    OPTIONAL_COLUMNS,
    REQUIRED_COLUMNS,
    UNITS,
    DriveLog,
    load_log,
    write_log,
)
from testbed.analysis.identification.excite import Excitation, mujoco_logs
from testbed.analysis.identification.fit import FREE_PARAMETERS, OUTPUTS, FitOptions, FitResult, fit
from testbed.analysis.identification.model import HOLDS, ModelParams, RollParams, simulate
from testbed.analysis.identification.report import (
    estimates_table,
    parameter_set_toml,
    plot_fit,
    plot_prediction,
    quality_table,
)
from testbed.analysis.identification.validate import (
    CONTROL_PERIOD,
    DEFAULT_HORIZON,
    Prediction,
    multistep_prediction,
)
from testbed.analysis.identification.verdict import Verdict, judge
from testbed.cli.options import float_in
from testbed.config.params import VehicleParams, load_vehicle
from testbed.config.schema import SPEED_MAX
from testbed.errors import BadInput
from testbed.outputs import atomic_dir, check_out_dir, default_dir
from testbed.plant.base import SensorNoise

__all__ = ["main", "register", "run"]
MODELS = ("single-track", "roll")


def model_params(base: VehicleParams, model: str, relaxation: float = 0.0) -> ModelParams:
    """The fitted model's starting point: the set's lateral values, and its roll for ``roll``.

    Raises:
        ValueError: for an unknown model, or a ``[body]`` whose roll cannot be derived.
    """
    if model not in MODELS:
        raise BadInput(f"--model: got {model!r}; allowed: {', '.join(MODELS)}")
    roll = None
    if model == "roll":
        try:
            roll = RollParams.from_vehicle(base)
        except ValueError as exc:
            raise BadInput(f"--model roll: {base.name}: {exc}") from None
    return ModelParams(base.lateral, relaxation=relaxation, roll=roll)


@dataclass(frozen=True)
class Identification:
    """Everything an identification produced.

    Attributes:
        vehicle: the identified parameter set (lateral estimates, the rest from the base).
        base: the base parameter set.
        fit: the least-squares result.
        verdict: whether the set may be used (identified / at a bound / not identifiable).
        estimation: the log fitted.
        validation: the held-out log.
        prediction: multi-step prediction on the held-out log, ``identified`` and ``base``.
        sim_nrmse: output-error NRMSE per channel on the held-out log, identified and base.
        meta: source description (MuJoCo settings, or the log's file).
    """

    vehicle: VehicleParams
    base: VehicleParams
    fit: FitResult
    verdict: Verdict
    estimation: DriveLog
    validation: DriveLog
    prediction: dict[str, Prediction]
    sim_nrmse: dict[str, dict[str, float]]
    meta: dict[str, Any] = field(default_factory=dict)

    def reference(self) -> dict[str, float]:
        """The base set's values of the free lateral parameters (the tyre model's, for MuJoCo)."""
        lat = self.base.lateral
        return {n: getattr(lat, n) for n in ("c_f", "c_r", "I_z") if n in self.fit.names}

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary."""
        lo, hi = self.fit.ci95
        f = self.fit
        return {
            "base": self.base.name,
            "identified": self.vehicle.name,
            "verdict": self.verdict.as_dict(),
            "meta": self.meta,
            "estimates": {
                n: {
                    "value": float(f.estimate[i]),
                    "std": float(f.std[i]),
                    "ci95": [float(lo[i]), float(hi[i])],
                    "start": float(f.initial[i]),
                    "reference": self.reference().get(n),
                }
                for i, n in enumerate(f.names)
            },
            "correlation": np.nan_to_num(f.correlation).tolist(),
            "fit": {
                "outputs": list(f.outputs),
                "nrmse": f.nrmse,
                "residual_std": f.residual_std,
                "residual_lag1_autocorrelation": f.whiteness,
                "condition": f.condition,
                "n_samples": f.n_samples,
                "nfev": f.nfev,
                "success": f.success,
                "message": f.message,
                "initial_state": f.x0.tolist(),
            },
            "validation": {
                "simulation_nrmse": self.sim_nrmse,
                "prediction": {k: p.as_dict() for k, p in self.prediction.items()},
            },
        }


def _sim_channels(
    params: ModelParams, log: DriveLog, x0: np.ndarray, hold: str = "foh"
) -> dict[str, np.ndarray]:
    resp = simulate(params, log, x0=x0, n_states=2, hold=hold)
    return {"beta": resp.states[:, 0], "r": resp.states[:, 1], "ay": resp.ay}


def _nrmse(sim: dict[str, np.ndarray], log: DriveLog) -> dict[str, float]:
    out = {}
    for c in OUTPUTS:
        meas = getattr(log, c)
        if meas is not None:
            out[c] = float(np.sqrt(np.mean((sim[c] - meas) ** 2)) / max(np.std(meas), 1e-300))
    return out


def identify(
    estimation: DriveLog,
    validation: DriveLog,
    base: VehicleParams,
    options: FitOptions | None = None,
    relaxation: float = 0.0,
    hold: str = "foh",
    horizon: int = DEFAULT_HORIZON,
    control_period: float = CONTROL_PERIOD,
    name: str | None = None,
    meta: dict[str, Any] | None = None,
    model: str = "single-track",
) -> Identification:
    """Fit on one log, validate on another.

    Args:
        estimation: the log to fit.
        validation: the held-out log.
        base: the parameter set to start from and to copy the fixed values of.
        options: what to fit.
        relaxation: tyre relaxation length σ [m] of the fitted model (0: the paper's model).
        hold: δ between samples, ``foh`` or ``zoh``.
        horizon: prediction horizon [steps of control_period].
        control_period: the controllers' T_c [s].
        name: name of the identified set; ``<base>-identified`` when None.
        meta: description of the source, stored with the result.
        model: the fitted model, ``single-track`` (the paper's) or ``roll`` (with body roll, its
            parameters from ``base.body``); the identified set is the paper's model either way.

    Returns:
        The identified set with its fit and validation.
    """
    if hold not in HOLDS:
        raise BadInput(f"hold: must be one of {', '.join(HOLDS)}, got {hold!r}")
    base_model = model_params(base, model, relaxation)
    options = replace(options or FitOptions(), hold=hold)
    result = fit(estimation, base_model, options)
    verdict = judge(result, estimation)
    speed = float(np.mean(estimation.v))
    lateral = replace(
        base.lateral,
        v=round(speed, 3),
        **{n: float(result.value(n)) for n in ("c_f", "c_r", "I_z") if n in result.names},
    )
    vehicle = replace(
        base,
        name=name or f"{base.name}-identified",
        lateral=lateral,
        description=(
            f"{base.description} Lateral stiffnesses identified by `testbed identify` at "
            f"{speed:.3g} m/s from {estimation.source}. {verdict.line()}."
        ).strip(),
    )
    # The held-out response of both sets, from the identified initial state estimate.
    x0_val = np.array([validation.beta[0] if validation.beta is not None else 0.0, validation.r[0]])
    sims = {
        "identified": _sim_channels(result.params, validation, x0_val),
        "base": _sim_channels(base_model, validation, x0_val),
    }
    prediction = {}
    for label, params, sim in (
        ("identified", result.params.lateral, sims["identified"]),
        ("base", base.lateral, sims["base"]),
    ):
        beta_est = None if validation.beta is not None else sim["beta"]
        prediction[label] = multistep_prediction(
            validation, params, horizon, control_period, beta_est
        )
    return Identification(
        vehicle=vehicle,
        base=base,
        fit=result,
        verdict=verdict,
        estimation=estimation,
        validation=validation,
        prediction=prediction,
        sim_nrmse={k: _nrmse(s, validation) for k, s in sims.items()},
        meta=dict(meta or {})
        | {
            "relaxation": relaxation,
            "hold": hold,
            "model": model,
            "roll": asdict(base_model.roll) if base_model.roll is not None else None,
        },
    )


def write_outputs(result: Identification, out: Path, plots: bool = True) -> Path:
    """Write the result into ``out`` (created whole: a temp dir renamed at the end)."""
    out = check_out_dir(out)
    with atomic_dir(out) as tmp:
        header = [
            result.verdict.line(),
            f"Identified by `testbed identify` from {result.estimation.source}",
            f"validated on {result.validation.source}; see identification.json beside it.",
        ]
        (tmp / "identified.toml").write_text(parameter_set_toml(result.vehicle, result.fit, header))
        (tmp / "identification.json").write_text(json.dumps(result.as_dict(), indent=2) + "\n")
        (tmp / "report.txt").write_text(report_text(result) + "\n")
        write_log(result.estimation, tmp / "estimation.csv")
        write_log(result.validation, tmp / "validation.csv")
        if plots:
            x0 = np.array(
                [
                    result.validation.beta[0] if result.validation.beta is not None else 0.0,
                    result.validation.r[0],
                ]
            )
            base_model = model_params(
                result.base,
                result.meta.get("model", "single-track"),
                result.fit.params.relaxation,
            )
            sims = {
                "estimation": _sim_channels(result.fit.params, result.estimation, result.fit.x0),
                "held-out": _sim_channels(result.fit.params, result.validation, x0),
            }
            for label, lg, xx in (
                ("estimation", result.estimation, result.fit.x0),
                ("held-out", result.validation, x0),
            ):
                for c, s in _sim_channels(base_model, lg, xx).items():
                    sims[label][f"{c}_base"] = s
            plot_fit(
                tmp / "fit.png",
                {"estimation": result.estimation, "held-out": result.validation},
                sims,
                f"{result.vehicle.name}: measured vs linear model",
            )
            plot_prediction(
                tmp / "prediction.png",
                result.prediction,
                f"{result.vehicle.name}: held-out multi-step prediction error",
            )
    return out


def report_text(result: Identification) -> str:
    """The printed table of estimates, intervals and fit quality."""
    f = result.fit
    lines = [
        f"identified {result.vehicle.name} from {result.estimation.source} "
        f"({f.n_samples} samples, {result.estimation.duration:.1f} s, "
        f"mean speed {np.mean(result.estimation.v):.3g} m/s); "
        f"fitted outputs: {', '.join(f.outputs)}; "
        f"tyre relaxation length in the model {result.fit.params.relaxation:g} m; "
        f"model {_model_label(result.fit.params)}",
        estimates_table(f, result.reference()),
        quality_table(f, result.prediction, result.sim_nrmse),
        result.verdict.line(),
    ]
    return "\n".join(lines)


def _model_label(params: ModelParams) -> str:
    roll = params.roll
    if roll is None:
        return "single-track"
    return (
        f"roll (h {roll.height:g} m, I_g {roll.inertia:.4g} kg m^2, K_phi {roll.stiffness:.4g} "
        f"N m/rad, C_phi {roll.damping:.4g} N m s/rad)"
    )


def _parse_list(text: str, allowed: tuple[str, ...], flag: str) -> tuple[str, ...]:
    items = tuple(s.strip() for s in text.split(",") if s.strip())
    for item in items:
        if item not in allowed:
            raise BadInput(f"{flag}: unknown name {item!r}; allowed: {', '.join(allowed)}")
    return items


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
        raise BadInput(f"--noise: {exc}") from None


def _split(log: DriveLog, holdout: float) -> tuple[DriveLog, DriveLog]:
    if not 0.05 <= holdout <= 0.7:
        raise BadInput(f"--holdout: must be in [0.05, 0.7], got {holdout}")
    cut = round(log.n * (1 - holdout))
    return (
        log.slice(0, cut, f"{log.source}[first {100 * (1 - holdout):.0f} %]"),
        log.slice(cut, log.n, f"{log.source}[last {100 * holdout:.0f} %]"),
    )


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
            "identification.json, report.txt, fit.png, prediction.png."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--vehicle", default="cs55", help="base parameter set (name or TOML path)")
    p.add_argument("--log", type=Path, help="CSV / Parquet log of a car (else: the MuJoCo plant)")
    p.add_argument("--validation", type=Path, help="held-out log (with --log)")
    p.add_argument(
        "--holdout", type=float, default=0.3, help="held-out fraction of --log without --validation"
    )
    p.add_argument(
        "--speed",
        type=float_in(0.0, SPEED_MAX),
        help=f"MuJoCo: speed (0, {SPEED_MAX:g}] m/s; default the set's v",
    )
    p.add_argument(
        "--noise",
        default="default",
        help="MuJoCo sensor noise: default | none | 4 comma-separated 1σ [rad, rad/s, rad, m]",
    )
    p.add_argument(
        "--tyre-mode",
        default="magic-formula",
        choices=("magic-formula", "native"),
        help="MuJoCo: tyre forces from the Magic Formula (default) or MuJoCo's own friction",
    )
    p.add_argument("--amplitude", type=float, help="MuJoCo: steering amplitude [rad]")
    p.add_argument(
        "--duration-scale", type=float, default=1.0, help="MuJoCo: scale the manoeuvre durations"
    )
    p.add_argument("--seed", type=int, default=0, help="MuJoCo: PRBS and noise seed")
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
        type=float,
        help="tyre relaxation length in the model [m]; default: MuJoCo the plant's, log 0",
    )
    p.add_argument(
        "--model",
        choices=MODELS,
        help=(
            "fitted model: the paper's single-track model, or with body roll about a roll axis "
            "at the ground (roll stiffness, damping, inertia and CG height from the set's "
            "[body]); default: MuJoCo roll, log single-track"
        ),
    )
    p.add_argument("--hold", default="foh", choices=HOLDS, help="δ between log samples")
    p.add_argument("--horizon", type=int, default=DEFAULT_HORIZON, help="prediction [steps]")
    p.add_argument("--control-period", type=float, default=CONTROL_PERIOD, help="T_c [s]")
    p.add_argument("--name", help="name of the identified set")
    p.add_argument("--out", type=Path, help="output directory (default: a new one in runs/)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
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
        raise BadInput(f"--vehicle: {exc}") from None
    free = _parse_list(args.fit, FREE_PARAMETERS, "--fit")
    outputs = _parse_list(args.outputs, OUTPUTS, "--outputs") if args.outputs else None
    if not (math.isfinite(args.control_period) and args.control_period > 0):
        raise BadInput(f"--control-period: must be > 0 s, got {args.control_period}")
    if args.log is not None:
        log = load_log(args.log)
        if args.validation is not None:
            est, val = log, load_log(args.validation)
        else:
            est, val = _split(log, args.holdout)
        relaxation = args.relaxation if args.relaxation is not None else 0.0
        model = args.model or "single-track"
        if args.speed is not None:
            raise BadInput(
                "--speed: applies to the MuJoCo source only; a log carries its own speed (column v)"
            )
        meta: dict[str, Any] = {"source": "log", "log": str(args.log)}
        label = args.log.stem
    else:
        from testbed.plant.tyre import TyreParams

        speed = args.speed if args.speed is not None else base.lateral.v
        if not args.duration_scale > 0:
            raise BadInput(f"--duration-scale: must be > 0, got {args.duration_scale}")
        # The SUV rolls (roll mode ≈ 1.4 Hz on the CS55, inside the excitation band).
        model = args.model or "roll"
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
    options = FitOptions(free=free, outputs=outputs)
    result = identify(
        est,
        val,
        base,
        options,
        relaxation=relaxation,
        hold=args.hold,
        horizon=args.horizon,
        control_period=args.control_period,
        name=args.name,
        meta=meta,
        model=model,
    )
    out = args.out or default_dir("identify", f"{base.name}-{label}")
    write_outputs(result, out, plots=not args.no_plots)
    print(report_text(result))
    print(f"wrote {out}/identified.toml")
    if not result.verdict.ok:
        print(f"testbed identify: {result.verdict.line()}", file=sys.stderr)
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m testbed.cli.identify``: the same as ``testbed identify``."""
    from testbed.cli import main as cli_main

    return cli_main(["identify", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
