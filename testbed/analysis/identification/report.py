"""Outputs of an identification: the TOML parameter set, the printed table, the plots.

:func:`write_outputs` writes them all into an output directory (``identified.toml``,
``identification.json``, ``report.txt``, the logs used, ``fit.png``, ``prediction.png``);
:func:`report_text` is what ``testbed identify`` prints.
"""

from __future__ import annotations

import json
import math
from dataclasses import fields
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from testbed.analysis.identification.data import write_log
from testbed.analysis.identification.fit import UNITS, FitResult
from testbed.analysis.identification.model import ModelParams
from testbed.analysis.identification.run import Identification, model_params, sim_channels
from testbed.outputs import FigureFormat, atomic_dir, check_out_dir
from testbed.params import LateralParams, VehicleParams
from testbed.tabular import text_table

__all__ = [
    "LATERAL_COMMENTS",
    "candidates_table",
    "estimates_table",
    "model_text",
    "parameter_set_toml",
    "plot_fit",
    "plot_prediction",
    "quality_table",
    "report_text",
    "write_outputs",
]

if TYPE_CHECKING:
    from testbed.analysis.identification.choose import ModelChoice
    from testbed.analysis.identification.data import DriveLog
    from testbed.analysis.identification.validate import Prediction

LATERAL_COMMENTS = {
    "l_f": "CG to front axle [m]",
    "l_r": "CG to rear axle [m]",
    "l_s": "preview distance [m]",
    "m": "total mass [kg]",
    "I_z": "yaw inertia [kg m^2]",
    "v": "speed [m/s]",
    "c_f": "front-axle cornering stiffness [N/rad]",
    "c_r": "rear-axle cornering stiffness [N/rad]",
}


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(float(value)) if not float(value).is_integer() else f"{float(value):.1f}"
    text = str(value).replace("\\", "\\\\").replace('"', '\\"').replace("\n", " ")
    return f'"{text}"'


def parameter_set_toml(
    vehicle: VehicleParams, fit: FitResult, header: list[str] | None = None
) -> str:
    """The identified set in the format of ``assets/vehicles/*.toml``.

    Args:
        vehicle: the identified set (lateral table with the estimates, body copied).
        fit: the fit, for the interval comments.
        header: comment lines written at the top (how the set was made).
    """
    lines = [f"# {h}" for h in header or []]
    lines += [f"name = {_toml_value(vehicle.name)}"]
    lines += [f"description = {_toml_value(vehicle.description)}", "", "[lateral]"]
    lat = vehicle.lateral
    lo, hi = fit.ci95
    for f in fields(LateralParams):
        value = getattr(lat, f.name)
        comment = LATERAL_COMMENTS.get(f.name, "")
        if f.name in fit.names:
            i = fit.names.index(f.name)
            comment += f"; identified, 95 % interval [{lo[i]:.6g}, {hi[i]:.6g}]"
        lines.append(f"{f.name} = {_toml_value(value)}  # {comment}")
    lines += ["", "[body]"]
    for f in fields(vehicle.body):
        lines.append(f"{f.name} = {_toml_value(getattr(vehicle.body, f.name))}")
    return "\n".join(lines) + "\n"


def estimates_table(fit: FitResult, reference: dict[str, float] | None = None) -> str:
    """A plain-text table: parameter, estimate, std, 95 % interval, start, reference."""
    lo, hi = fit.ci95
    header = ["parameter", "estimate", "std", "95 % interval", "start"]
    if reference:
        header += ["reference", "error"]
    rows = []
    for i, name in enumerate(fit.names):
        interval = (
            f"[{lo[i]:.5g}, {hi[i]:.5g}]" if math.isfinite(fit.std[i]) else "not identifiable"
        )
        row = [f"{name} [{UNITS[name]}]", f"{fit.estimate[i]:.6g}", f"{fit.std[i]:.3g}", interval,
               f"{fit.initial[i]:.6g}"]  # fmt: skip
        if reference:
            ref = reference.get(name)
            if ref is None:
                row += ["", ""]
            else:
                err = (fit.estimate[i] / ref - 1) * 100 if ref else math.nan
                row += [f"{ref:.6g}", f"{err:.2f}%"]
        rows.append(row)
    return text_table(rows, header, align="l" + "r" * (len(header) - 1))


def quality_table(
    fit: FitResult,
    validation: dict[str, Prediction],
    sim_nrmse: dict[str, dict[str, float]],
) -> str:
    """Fit quality: output-error NRMSE per channel, and multi-step prediction per state."""
    rows = [
        "output error (open-loop simulation), NRMSE = RMS(residual) / std(measured):",
        *(
            f"  {o:<6} estimation {fit.nrmse[o]:.3f}"
            + "".join(f"   {k} {v.get(o, math.nan):.3f}" for k, v in sim_nrmse.items())
            + f"   residual lag-1 autocorrelation {fit.whiteness[o]:+.2f}"
            for o in fit.outputs
        ),
        f"  condition number of the scaled normal matrix {fit.condition:.3g}; "
        f"{fit.nfev} model evaluations; solver: {fit.message}",
    ]
    for label, pred in validation.items():
        rows.append(
            f"held-out {pred.horizon}-step ({pred.horizon * pred.dt:.2f} s) prediction, "
            f"{label} parameters, {pred.n_starts} starts:"
        )
        for i, s in enumerate(pred.states):
            rows.append(
                f"  {s:<6} RMS {pred.rms[-1, i]:.4g}   NRMSE {pred.nrmse[i]:.3f}"
                f"   (RMS change to predict {pred.increment_rms[i]:.4g})"
            )
    return "\n".join(rows)


def plot_fit(
    path: Path,
    logs: dict[str, DriveLog],
    sims: dict[str, dict[str, np.ndarray]],
    title: str,
) -> Path:
    """Measured vs model response (β, r, a_y where measured) for each log, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    channels = [("delta", "δ [rad]"), ("beta", "β [rad]"), ("r", "r [rad/s]"), ("ay", "a_y [m/s²]")]
    present = [
        (c, lab) for c, lab in channels if any(getattr(lg, c) is not None for lg in logs.values())
    ]
    fig, axes = plt.subplots(
        len(present), len(logs), figsize=(6 * len(logs), 2.2 * len(present)), squeeze=False
    )
    for j, (label, lg) in enumerate(logs.items()):
        for i, (c, ylabel) in enumerate(present):
            ax = axes[i, j]
            meas = getattr(lg, c)
            if meas is not None:
                ax.plot(lg.t, meas, color="0.55", lw=0.8, label="measured")
            if c in sims[label]:
                ax.plot(lg.t, sims[label][c], color="C0", lw=1.0, label="identified model")
            if c in sims[label] and f"{c}_base" in sims[label]:
                ax.plot(lg.t, sims[label][f"{c}_base"], "C3--", lw=0.8, label="base set")
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
            if i == 0:
                ax.set_title(label)
                ax.legend(loc="upper right", fontsize=7)
        axes[-1, j].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_prediction(path: Path, predictions: dict[str, Prediction], title: str) -> Path:
    """RMS multi-step prediction error vs horizon, per state, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = next(iter(predictions.values()))
    units = {"beta": "rad", "r": "rad/s", "psi_L": "rad", "y_L": "m"}
    fig, axes = plt.subplots(1, len(first.states), figsize=(3.2 * len(first.states), 3.0))
    axes = np.atleast_1d(axes)
    for label, pred in predictions.items():
        h = np.arange(1, pred.horizon + 1) * pred.dt
        for i in range(len(pred.states)):
            axes[i].plot(h, pred.rms[:, i], marker=".", label=label)
    for i, s in enumerate(first.states):
        axes[i].set_title(s)
        axes[i].set_xlabel("horizon [s]")
        axes[i].set_ylabel(f"RMS error [{units[s]}]")
        axes[i].grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_outputs(
    result: Identification, out: Path, plots: bool = True, fmt: FigureFormat = "png"
) -> Path:
    """Write the result into ``out`` (created whole: a temp dir renamed at the end).

    The plots, ``fit`` and ``prediction``, are in ``fmt`` (png at 110 dpi, pdf or svg).
    """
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
                "estimation": sim_channels(result.fit.params, result.estimation, result.fit.x0),
                "held-out": sim_channels(result.fit.params, result.validation, x0),
            }
            for label, lg, xx in (
                ("estimation", result.estimation, result.fit.x0),
                ("held-out", result.validation, x0),
            ):
                for c, s in sim_channels(base_model, lg, xx).items():
                    sims[label][f"{c}_base"] = s
            plot_fit(
                tmp / f"fit.{fmt}",
                {"estimation": result.estimation, "held-out": result.validation},
                sims,
                f"{result.vehicle.name}: measured vs linear model",
            )
            plot_prediction(
                tmp / f"prediction.{fmt}",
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
        *model_text(result),
        estimates_table(f, result.reference()),
        quality_table(f, result.prediction, result.sim_nrmse),
        result.verdict.line(),
    ]
    return "\n".join(lines)


def candidates_table(choice: ModelChoice, base: dict[str, float]) -> str:
    """The candidate models fitted to the log: score, estimates against the base set, residuals."""
    if not choice.candidates:
        return ""
    first = choice.candidates[0].fit
    names = [n for n in first.names if n in base]
    header = ["candidate", "-2 log L", *(f"{n} vs base" for n in names)]
    header += [f"NRMSE {'/'.join(first.outputs)}", f"lag-1 {'/'.join(first.outputs)}", ""]
    rows = []
    assumed, best = choice.assumed, choice.best
    for c in choice.candidates:
        mark = "assumed" if c is assumed else ""
        if c is best and c is not assumed:
            mark = "recommended"
        rows.append(
            [
                c.label,
                f"{c.score:.0f}",
                *(f"{100 * (c.fit.value(n) / base[n] - 1):+.1f} %" for n in names),
                " / ".join(f"{c.fit.nrmse[o]:.3f}" for o in c.fit.outputs),
                " / ".join(f"{c.fit.whiteness[o]:+.2f}" for o in c.fit.outputs),
                mark,
            ]
        )
    return text_table(rows, header, align="lr" + "r" * len(names) + "rrl", indent="  ")


def model_text(result: Identification) -> list[str]:
    """Which model was assumed and why; the candidates fitted beside it; the σ check."""
    choice = result.choice
    if choice is None:
        return [f"model assumed: {_model_label(result.fit.params)} (given)"]
    lines = [f"model assumed: {choice.reason}"]
    better = choice.better_candidate()
    if better is not None:
        lines.append(
            f"  the log is explained far better by {better.label}: see the verdict's likely cause"
        )
    if choice.candidates:
        lines.append(
            "candidate models fitted to the same log (same free parameters and outputs; lower "
            "-2 log L explains it better):"
        )
        lines.append(candidates_table(choice, result.base_values()))
    if result.relaxation_check is not None:
        lines.append(result.relaxation_check.line())
    return lines


def _model_label(params: ModelParams) -> str:
    roll = params.roll
    if roll is None:
        return "single-track"
    return (
        f"roll (h {roll.height:g} m, I_g {roll.inertia:.4g} kg m^2, K_phi {roll.stiffness:.4g} "
        f"N m/rad, C_phi {roll.damping:.4g} N m s/rad)"
    )
