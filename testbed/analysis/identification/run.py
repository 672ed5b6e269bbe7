"""One identification: fit the linear model on one log, validate it on another.

:func:`identify` is what ``testbed identify`` runs once it has the logs (from the MuJoCo plant
or a car): the least-squares fit (:mod:`.fit`), its verdict (:mod:`.verdict`), the held-out
simulation and multi-step prediction (:mod:`.validate`) of the identified set against the base
set. :mod:`.report` writes and prints the result.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from testbed.analysis.identification.data import DriveLog
from testbed.analysis.identification.fit import OUTPUTS, FitOptions, FitResult, fit
from testbed.analysis.identification.model import HOLDS, ModelParams, RollParams, simulate
from testbed.analysis.identification.validate import (
    CONTROL_PERIOD,
    DEFAULT_HORIZON,
    Prediction,
    multistep_prediction,
)
from testbed.analysis.identification.verdict import Verdict, judge
from testbed.errors import BadInput
from testbed.params import VehicleParams

if TYPE_CHECKING:
    from testbed.analysis.identification.choose import ModelChoice, RelaxationCheck

__all__ = ["MODELS", "Identification", "identify", "model_params", "sim_channels"]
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
        choice: the model assumed, why, and the candidate models fitted beside it (None when
            the caller gave the model without candidates).
        relaxation_check: the assumed model fitted once more with σ free (None without an
            assumed relaxation length).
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
    choice: ModelChoice | None = None
    relaxation_check: RelaxationCheck | None = None

    def reference(self) -> dict[str, float]:
        """The base set's values of the free lateral parameters (the tyre model's, for MuJoCo)."""
        lat = self.base.lateral
        return {n: getattr(lat, n) for n in ("c_f", "c_r", "I_z") if n in self.fit.names}

    def base_values(self) -> dict[str, float]:
        """The base set's c_f, c_r, I_z (what the candidates' changes are relative to)."""
        lat = self.base.lateral
        return {n: float(getattr(lat, n)) for n in ("c_f", "c_r", "I_z")}

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary."""
        lo, hi = self.fit.ci95
        f = self.fit
        return {
            "base": self.base.name,
            "identified": self.vehicle.name,
            "verdict": self.verdict.as_dict(),
            "meta": self.meta,
            "model_choice": (
                self.choice.as_dict(self.base_values()) if self.choice is not None else None
            ),
            "relaxation_check": (
                asdict(self.relaxation_check) if self.relaxation_check is not None else None
            ),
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


def sim_channels(
    params: ModelParams, log: DriveLog, x0: np.ndarray, hold: str = "foh"
) -> dict[str, np.ndarray]:
    """The model's β [rad], r [rad/s] and a_y [m/s²] over a log, from the initial state ``x0``."""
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
    choice: ModelChoice | None = None,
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
        choice: the model choice (:mod:`.choose`); when given, its model and relaxation length
            replace ``model`` and ``relaxation``, the verdict may name the model as the cause,
            and an assumed relaxation length is checked by a fit with σ free.

    Returns:
        The identified set with its fit and validation.
    """
    from testbed.analysis.identification.choose import relaxation_check

    if hold not in HOLDS:
        raise BadInput(f"hold: must be one of {', '.join(HOLDS)}, got {hold!r}")
    if choice is not None:
        model, relaxation = choice.model, choice.relaxation
    base_model = model_params(base, model, relaxation)
    options = replace(options or FitOptions(), hold=hold)
    assumed = choice.assumed if choice is not None else None
    if assumed is not None and choice.options == options:
        result = assumed.fit  # fitted already, as a candidate, with these very options
    else:
        result = fit(estimation, base_model, options)
    verdict = judge(result, estimation, choice)
    check = (
        relaxation_check(estimation, base, options, choice, result) if choice is not None else None
    )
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
        "identified": sim_channels(result.params, validation, x0_val),
        "base": sim_channels(base_model, validation, x0_val),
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
        choice=choice,
        relaxation_check=check,
        meta=dict(meta or {})
        | {
            "relaxation": relaxation,
            "hold": hold,
            "model": model,
            "roll": asdict(base_model.roll) if base_model.roll is not None else None,
        },
    )
