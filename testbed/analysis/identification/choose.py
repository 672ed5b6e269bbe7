"""Which model to fit a log with: the candidates the log itself can tell apart.

A car's log says nothing of the model it should be fitted with, and the choice decides the
result: on the CS55 at 3.5 m/s the paper's single-track model without tyre relaxation puts c_r
at −64 % of the set's value, the model with body roll and a 0.4 m relaxation length at −5 %
(docs/identification.md). Two effects grow as the car slows: the tyres' lag σ / v (0.11 s at
3.5 m/s for σ = 0.4 m, against 0.03 s at 15 m/s) and the side-slip the roll adds at the CG,
h φ̇ / v. Whether they matter for one log depends on its speed and its steering, so it is read
off the log: every candidate of

    {single-track, roll} × {no relaxation, σ = :data:`TYPICAL_RELAXATION`}

is fitted with the same free parameters and outputs, and the candidates are ranked by the
Gaussian likelihood of their residuals, −2 log L = Σ_c N log σ̂_c² over the fitted channels
(each channel's residual variance unknown, as the fit's own weighting assumes). They have the
same number of free parameters, so the likelihood alone compares them; a simpler candidate
(fewer of roll and relaxation) is preferred unless a richer one is better by more than
:data:`SCORE_MARGIN`. The roll candidates need the base set's ``[body]`` (the roll model's
parameters are derived from it, :meth:`.model.RollParams.from_vehicle`), and no candidate
fits the relaxation length: fitting it as well is ``--fit c_f,c_r,relaxation``, and the report
prints that fit as a check (:func:`relaxation_check`).

:func:`choose_model` is what ``testbed identify --log`` runs when neither ``--model`` nor
``--relaxation`` is given; with one of them given only the other is chosen, with both the
candidates are still fitted so that the report and the verdict can say when another model
explains the log better.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np

from testbed.analysis.identification.data import DriveLog
from testbed.analysis.identification.fit import FitOptions, FitResult, fit
from testbed.analysis.identification.model import ROLL_KEYS
from testbed.errors import BadInput
from testbed.params import VehicleParams
from testbed.plant.tyre import TyreParams

__all__ = [
    "SCORE_MARGIN",
    "TYPICAL_RELAXATION",
    "Candidate",
    "ModelChoice",
    "RelaxationCheck",
    "assumed_model",
    "choose_model",
    "describe_model",
    "fit_candidates",
    "relaxation_check",
]

# A passenger-car tyre's lateral relaxation length, and the MuJoCo plant's (TyreParams).
TYPICAL_RELAXATION = TyreParams.sigma_alpha  # [m]
# −2 log L by which a richer candidate must beat a simpler one to be chosen: a likelihood
# ratio of e^5 ≈ 150 (ten times what AIC asks of one extra parameter).
SCORE_MARGIN = 10.0
ChosenBy = Literal["log", "plant", "options"]


def describe_model(model: str, relaxation: float | None) -> str:
    """``roll, relaxation 0.4 m``; ``relaxation fitted`` when ``relaxation`` is None."""
    sigma = "relaxation fitted" if relaxation is None else (
        f"relaxation {relaxation:g} m" if relaxation > 0 else "no tyre relaxation"
    )  # fmt: skip
    return f"{model}, {sigma}"


@dataclass(frozen=True)
class Candidate:
    """One candidate model fitted to the log.

    Attributes:
        model: ``single-track`` or ``roll``.
        relaxation: tyre relaxation length σ [m] of the model (0: none); with ``relaxation``
            among the free parameters, its starting value.
        fit: the fit of that model (same free parameters and outputs as the identification).
        score: −2 log L of its residuals, Σ_c N log σ̂_c² [-]; lower explains the log better.
        complexity: how many of roll and relaxation it adds to the paper's model.
    """

    model: str
    relaxation: float
    fit: FitResult
    score: float
    complexity: int

    @property
    def label(self) -> str:
        """``roll, relaxation 0.4 m``."""
        fitted = "relaxation" in self.fit.names
        return describe_model(self.model, None if fitted else self.relaxation)

    def as_dict(self, reference: dict[str, float]) -> dict[str, Any]:
        """JSON-ready: the estimates, their change from ``reference``, NRMSE, lag-1, score."""
        f = self.fit
        return {
            "model": self.model,
            "relaxation": self.relaxation,
            "score": self.score,
            "estimates": {n: float(f.estimate[i]) for i, n in enumerate(f.names)},
            "change_from_base": {
                n: float(f.value(n) / reference[n] - 1) for n in f.names if n in reference
            },
            "nrmse": f.nrmse,
            "residual_lag1_autocorrelation": f.whiteness,
        }


@dataclass(frozen=True)
class ModelChoice:
    """The model an identification assumes, and why.

    Attributes:
        model: ``single-track`` or ``roll``.
        relaxation: tyre relaxation length σ [m] in the model (the start when it is fitted).
        chosen_by: ``log`` (the candidate that explains the log best), ``plant`` (the MuJoCo
            plant's physics) or ``options`` (``--model`` / ``--relaxation`` given).
        reason: one sentence: which model and why.
        candidates: every candidate fitted, best first (empty when none was fitted).
        speed: the log's mean speed [m/s].
        options: what the candidates were fitted with (free parameters, outputs, hold).
    """

    model: str
    relaxation: float
    chosen_by: ChosenBy
    reason: str
    candidates: tuple[Candidate, ...] = ()
    speed: float = float("nan")
    options: FitOptions | None = None

    @property
    def best(self) -> Candidate | None:
        """The candidate the log recommends (the simplest within the margin of the best)."""
        return _recommended(self.candidates)

    @property
    def assumed(self) -> Candidate | None:
        """The candidate that is the assumed model, if it was among those fitted."""
        for c in self.candidates:
            if c.model == self.model and c.relaxation == self.relaxation:
                return c
        return None

    def better_candidate(self) -> Candidate | None:
        """The recommended candidate when it explains the log clearly better than the assumed."""
        best, assumed = self.best, self.assumed
        if best is None or assumed is None or best is assumed:
            return None
        return best if best.score < assumed.score - SCORE_MARGIN else None

    def as_dict(self, reference: dict[str, float]) -> dict[str, Any]:
        """JSON-ready."""
        return {
            "model": self.model,
            "relaxation": self.relaxation,
            "chosen_by": self.chosen_by,
            "reason": self.reason,
            "speed": self.speed,
            "candidates": [c.as_dict(reference) for c in self.candidates],
        }


def _score(result: FitResult) -> float:
    """−2 log L of a fit's residuals with an unknown variance per channel (constants dropped)."""
    return float(
        sum(
            result.n_samples * np.log(max(result.residual_std[o], 1e-300) ** 2)
            for o in result.outputs
        )
    )


def _recommended(candidates: tuple[Candidate, ...]) -> Candidate | None:
    if not candidates:
        return None
    best = min(c.score for c in candidates)
    close = [c for c in candidates if c.score <= best + SCORE_MARGIN]
    return min(close, key=lambda c: (c.complexity, c.score))


def _grid(base: VehicleParams, free: tuple[str, ...]) -> list[tuple[str, float]]:
    """Every candidate (model, σ) for these free parameters and this set's ``[body]``."""
    from testbed.analysis.identification.model import RollParams

    models = [] if ROLL_KEYS & set(free) else ["single-track"]
    try:
        RollParams.from_vehicle(base)
        models.append("roll")
    except ValueError:
        pass  # a [body] the roll cannot be derived from: single-track only
    # With σ free the candidates differ in the model only (σ starts at the typical value).
    sigmas = [TYPICAL_RELAXATION] if "relaxation" in free else [0.0, TYPICAL_RELAXATION]
    return [(m, s) for m in models for s in sigmas]


def fit_candidates(
    log: DriveLog,
    base: VehicleParams,
    options: FitOptions,
    extra: tuple[tuple[str, float], ...] = (),
) -> tuple[Candidate, ...]:
    """Fit every candidate model to ``log``; best (lowest −2 log L) first.

    Args:
        log: the estimation log.
        base: the parameter set the fits start from (and the roll model's ``[body]``).
        options: free parameters and outputs, as for the identification itself.
        extra: (model, σ [m]) pairs fitted as well when they are not candidates (a given
            ``--relaxation``).
    """
    from testbed.analysis.identification.run import model_params

    grid = _grid(base, tuple(options.free))
    grid += [e for e in dict.fromkeys(extra) if e not in grid]
    out = []
    for m, sigma in grid:
        result = fit(log, model_params(base, m, sigma), options)
        complexity = int(m == "roll") + int(sigma > 0 or "relaxation" in options.free)
        out.append(Candidate(m, sigma, result, _score(result), complexity))
    return tuple(sorted(out, key=lambda c: c.score))


def assumed_model(
    log: DriveLog,
    base: VehicleParams,
    options: FitOptions,
    model: str,
    relaxation: float,
    chosen_by: ChosenBy,
    reason: str,
) -> ModelChoice:
    """A model given (by the options or the source), with the candidates fitted beside it."""
    candidates = fit_candidates(log, base, options, ((model, relaxation),))
    speed = float(np.mean(log.v))
    return ModelChoice(model, relaxation, chosen_by, reason, candidates, speed, options)


def choose_model(
    log: DriveLog,
    base: VehicleParams,
    options: FitOptions,
    model: str | None = None,
    relaxation: float | None = None,
) -> ModelChoice:
    """The model for a car's log: the candidate that explains it best, unless given.

    Args:
        log: the estimation log.
        base: the parameter set the fits start from.
        options: free parameters and outputs.
        model: ``--model``, or None to choose it.
        relaxation: ``--relaxation`` [m], or None to choose it.

    Returns:
        The model assumed, the candidates and one sentence saying why.
    """
    _check_roll_possible(base, options, model)
    if model is not None and relaxation is not None:
        reason = f"{describe_model(model, relaxation)}: given by --model and --relaxation"
        return assumed_model(log, base, options, model, relaxation, "options", reason)
    extra: tuple[tuple[str, float], ...] = ()
    if relaxation is not None:  # the given σ with each model
        models = [model] if model else list(dict.fromkeys(m for m, _ in _grid(base, options.free)))
        extra = tuple((m, relaxation) for m in models)
    candidates = fit_candidates(log, base, options, extra)
    allowed = tuple(
        c
        for c in candidates
        if (model is None or c.model == model)
        and (relaxation is None or c.relaxation == relaxation)
    )
    best = _recommended(allowed)
    if best is None:
        raise BadInput(f"--model: {model}: not a candidate for this log and --fit")
    speed = float(np.mean(log.v))
    lag = (
        f"the tyres' lag σ/v is {TYPICAL_RELAXATION / speed:.2g} s for σ = {TYPICAL_RELAXATION:g} m"
    )
    others = [c for c in candidates if c is not best]
    runner = min(others, key=lambda c: c.score) if others else None
    given = []
    if model is not None:
        given.append(f"--model {model} given")
    if relaxation is not None:
        given.append(f"--relaxation {relaxation:g} given")
    why = (
        f"of {len(allowed)} candidates it explains the log best"
        if best.score == allowed[0].score
        else "the simplest candidate within the margin of the best"
    )
    if runner is not None:
        why += (
            f" (-2 log L {best.score - runner.score:+.0f} against {runner.label}"
            f"; {_nrmse_text(best)} against {_nrmse_text(runner)})"
        )
    if not any(c.model == "roll" for c in candidates):
        given.append(f"no roll candidate ({_roll_unavailable(base)})")
    reason = (
        f"{best.label}: chosen from the log at its mean speed {speed:.3g} m/s ({lag}): {why}"
        + (f"; {', '.join(given)}" if given else "")
    )
    return ModelChoice(best.model, best.relaxation, "log", reason, candidates, speed, options)


def _check_roll_possible(base: VehicleParams, options: FitOptions, model: str | None) -> None:
    """A roll model asked for (by --model or a roll parameter in --fit) that the set cannot give.

    Raises:
        BadInput: naming the option and the ``[body]`` key, before any fit.
    """
    from testbed.analysis.identification.model import RollParams

    roll_free = sorted(ROLL_KEYS & set(options.free))
    if model != "roll" and not roll_free:
        return
    try:
        RollParams.from_vehicle(base)
    except ValueError as exc:
        flag = "--model roll" if model == "roll" else f"--fit {', '.join(roll_free)}"
        raise BadInput(
            f"{flag}: the roll model needs a [body] it can be derived from; {base.name}: {exc}"
        ) from None


def _roll_unavailable(base: VehicleParams) -> str:
    """Why the roll model is not among the candidates for ``base``."""
    from testbed.analysis.identification.model import RollParams

    try:
        RollParams.from_vehicle(base)
    except ValueError as exc:
        return f"{base.name}'s [body] gives no roll model: {exc}"
    return "--model single-track given"


def _nrmse_text(c: Candidate) -> str:
    return "NRMSE " + " / ".join(f"{o} {v:.3f}" for o, v in c.fit.nrmse.items())


@dataclass(frozen=True)
class RelaxationCheck:
    """The assumed model fitted once more with the relaxation length free.

    Attributes:
        sigma: the fitted relaxation length [m].
        std: its standard error [m].
        changes: the fitted c_f, c_r (and I_z) relative to the identification's estimates.
    """

    sigma: float
    std: float
    changes: dict[str, float]

    def line(self) -> str:
        """One line for the report."""
        moved = ", ".join(f"{n} {100 * v:+.1f} %" for n, v in self.changes.items())
        return (
            f"check: with the relaxation length fitted too (--fit ...,relaxation) σ = "
            f"{self.sigma:.3g} ± {self.std:.2g} m, and the estimates move by {moved}"
        )


def relaxation_check(
    log: DriveLog, base: VehicleParams, options: FitOptions, choice: ModelChoice, result: FitResult
) -> RelaxationCheck | None:
    """Fit σ as well, as a check of an assumed relaxation length; None when there is none.

    Args:
        log: the estimation log.
        base: the parameter set the fits start from.
        options: the identification's free parameters and outputs (without ``relaxation``).
        choice: the model assumed; checked only when it has a relaxation length.
        result: the identification's fit, for the change of the estimates.
    """
    from testbed.analysis.identification.run import model_params

    if choice.relaxation <= 0 or "relaxation" in options.free:
        return None
    opts = replace(options, free=(*options.free, "relaxation"))
    res = fit(log, model_params(base, choice.model, choice.relaxation), opts)
    i = res.names.index("relaxation")
    changes = {
        n: float(res.value(n) / result.value(n) - 1)
        for n in result.names
        if n in ("c_f", "c_r", "I_z") and result.value(n)
    }
    return RelaxationCheck(float(res.estimate[i]), float(res.std[i]), changes)
