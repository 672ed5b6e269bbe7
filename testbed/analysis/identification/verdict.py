"""Whether an identification can be used: identified, at a bound, or not identifiable.

A least-squares fit always returns numbers. They are the car's parameters only when no
estimate sits at the edge of its search range, every estimate is pinned down by the data (a
finite, reasonably narrow interval) and the model explains the measured response: what it
leaves is sensor noise, a white residual (lag-1 autocorrelation at most
:data:`MAX_RESIDUAL_LAG1`). A residual that is white but large is a channel with little signal
against its noise (β at speed), which the intervals account for; a coloured one is dynamics the
model does not have, which the estimates absorb and the intervals do not show. Otherwise the
verdict says which estimate failed and the likely cause:

* **units** (read off the log): a column whose values a car does not reach in SI units (speed
  above 70 m/s: km/h?; steering above 1 rad at the road wheels: degrees, or the hand-wheel
  angle?; yaw rate above 3 rad/s: deg/s?);
* **model** (from the candidate models fitted to the same log, :mod:`.choose`): another
  candidate explains the log clearly better than the one assumed (name it), or the residual
  stays coloured with every candidate (the car has dynamics none of them has: what to fit);
* **excitation** (read off the log): steering that hardly varies, from which the stiffnesses
  cannot be told apart.

An estimate is "at" a bound when it is within 1 % of its search range of the edge, on a
logarithmic scale for the parameters searched over a ratio (c_f, c_r, I_z between 0.02× and
50× the base value: within a factor 1.08 of the edge), linearly for the others.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, get_args

import numpy as np

from testbed.analysis.identification.data import DriveLog
from testbed.analysis.identification.fit import FitResult

if TYPE_CHECKING:
    from testbed.analysis.identification.choose import ModelChoice

__all__ = [
    "MAX_RESIDUAL_LAG1",
    "STATUSES",
    "Status",
    "Verdict",
    "judge",
    "likely_causes",
    "model_causes",
]

Status = Literal["identified", "at-bound", "not-identifiable"]
STATUSES: tuple[str, ...] = get_args(Status)
BOUND_MARGIN = 0.01  # an estimate within this share of the search range of its edge is "at" it
MAX_RELATIVE_STD = 0.5  # a standard error above this share of the estimate: not identified
# A fitted channel's residual lag-1 autocorrelation above this: model error, not sensor noise
# (the right model on the MuJoCo logs: |lag-1| <= 0.1; a model without roll or without the
# tyres' relaxation: +0.6 to +0.95, docs/identification.md).
MAX_RESIDUAL_LAG1 = 0.5
MAX_CONDITION = 1e8  # of the scaled JᵀJ: the parameters are confounded
# What a car reaches in SI units; beyond it a column is very likely in other units.
MAX_SPEED = 70.0  # [m/s]
MAX_STEER = 1.0  # [rad] at the road wheels
MAX_YAW_RATE = 3.0  # [rad/s]
MIN_STEER_STD = 0.002  # [rad] steering spread below which nothing is excited


@dataclass(frozen=True)
class Verdict:
    """The verdict on one identification.

    Attributes:
        status: ``identified``, ``at-bound`` or ``not-identifiable``.
        problems: what failed, one line each (empty when identified).
        causes: the likely causes read off the log (units, excitation); may be empty.
    """

    status: Status
    problems: tuple[str, ...] = ()
    causes: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        """Whether the identified set may be used."""
        return self.status == "identified"

    def line(self) -> str:
        """One line for the terminal and the files."""
        if self.ok:
            return (
                "verdict: identified (no estimate at a bound, every interval finite, "
                "the residual white)"
            )
        text = {"at-bound": "AT A BOUND", "not-identifiable": "NOT IDENTIFIABLE"}[self.status]
        parts = [f"verdict: {text}: {'; '.join(self.problems)}"]
        if self.causes:
            parts.append(f"likely cause: {'; '.join(self.causes)}")
        parts.append("do not use this set")
        return " — ".join(parts)

    def as_dict(self) -> dict[str, object]:
        """JSON-ready."""
        return {"status": self.status, "problems": list(self.problems), "causes": list(self.causes)}


def likely_causes(
    log: DriveLog, fit: FitResult | None = None, choice: ModelChoice | None = None
) -> tuple[str, ...]:
    """What most likely spoils an identification: units, then the model, then excitation.

    Args:
        log: the estimation log (units and excitation are read off it).
        fit: the identification's fit (its residuals), for the model causes.
        choice: the model assumed and the candidates fitted, for the model causes.
    """
    causes = list(_unit_causes(log))
    if fit is not None and not causes:  # with a column in other units no model fits
        causes += model_causes(fit, choice)
    causes += _excitation_causes(log)
    return tuple(causes)


def _coloured(fit: FitResult) -> dict[str, float]:
    return {o: w for o, w in fit.whiteness.items() if not w <= MAX_RESIDUAL_LAG1}


def _lag1_text(fit: FitResult) -> str:
    return ", ".join(f"{o} {w:+.2f}" for o, w in fit.whiteness.items())


def model_causes(fit: FitResult, choice: ModelChoice | None) -> tuple[str, ...]:
    """The model as a likely cause: a better candidate, or a residual no candidate whitens."""
    if choice is not None:
        better = choice.better_candidate()
        if better is not None:
            how = {
                "options": "given by --model / --relaxation",
                "plant": "the MuJoCo source's default",
                "log": "chosen from the log",
            }[choice.chosen_by]
            moved = ", ".join(
                f"{n} {100 * (better.fit.value(n) / fit.value(n) - 1):+.0f} %"
                for n in fit.names
                if n in better.fit.names and n in ("c_f", "c_r", "I_z") and fit.value(n)
            )
            flags = f"--model {better.model} --relaxation {better.relaxation:g}"
            return (
                f"model: {choice.assumed.label if choice.assumed else choice.model} assumed "
                f"({how}), but {better.label} explains the log far better "
                f"(-2 log L {better.score - choice.assumed.score:+.0f}; residual lag-1 "
                f"{_lag1_text(better.fit)}; estimates {moved}): use it ({flags}, or neither "
                "option with --log)",
            )
    coloured = _coloured(fit)
    if not coloured:
        return ()
    candidates = choice.candidates if choice is not None else ()
    every = bool(candidates) and all(_coloured(c.fit) for c in candidates)
    tried = f" with each of the {len(candidates)} candidate models" if every else ""
    fixes = [
        "a steering lag or dead time between the logged δ and the road wheels (--fit "
        "c_f,c_r,lag or dead_time)"
    ]
    if "relaxation" not in fit.names:
        fixes.append(
            "a tyre relaxation length other than the one assumed (--fit c_f,c_r,relaxation)"
        )
    if not any(c.model == "roll" for c in candidates) and fit.params.roll is None:
        fixes.append("body roll (--model roll, with the car's [body] in --vehicle)")
    return (
        f"model: the residual is coloured{tried} (lag-1 {_lag1_text(fit)}): the car has "
        f"dynamics the model lacks — {'; '.join(fixes)}",
    )


def _unit_causes(log: DriveLog) -> list[str]:
    causes = []
    v = float(np.median(log.v))
    if v > MAX_SPEED:
        causes.append(f"units: column 'v' has a median of {v:.4g}; in km/h? (v is in m/s)")
    steer = float(np.max(np.abs(log.delta)))
    if steer > MAX_STEER:
        causes.append(
            f"units: column 'delta' reaches {steer:.4g}; in degrees, or the hand-wheel angle? "
            "(delta is the road-wheel angle in rad)"
        )
    r = float(np.max(np.abs(log.r)))
    if r > MAX_YAW_RATE:
        causes.append(f"units: column 'r' reaches {r:.4g}; in deg/s? (r is in rad/s)")
    return causes


def _excitation_causes(log: DriveLog) -> list[str]:
    causes = []
    spread = float(np.std(log.delta))
    if spread < MIN_STEER_STD:
        causes.append(
            f"excitation: the steering varies by {spread:.2g} rad (std) only; the log needs "
            "steps, sweeps or random steering"
        )
    return causes


def _at_edge(est: float, lo: float, hi: float) -> str | None:
    """``lower`` / ``upper`` when ``est`` is within the margin of that edge, else None."""
    if lo > 0 and est > 0:  # a ratio range: 1 % of it on a logarithmic scale
        span = BOUND_MARGIN * np.log(hi / lo)
        low, high = np.log(est / lo) <= span, np.log(hi / est) <= span
    else:
        margin = BOUND_MARGIN * (hi - lo)
        low, high = est <= lo + margin, est >= hi - margin
    return "lower" if low else "upper" if high else None


def judge(fit: FitResult, log: DriveLog, choice: ModelChoice | None = None) -> Verdict:
    """The verdict on ``fit``, an identification from ``log``.

    Args:
        fit: the identification's fit.
        log: the log it was fitted to.
        choice: the model assumed and the candidates fitted (for the model as a cause).
    """
    at_bound, loose = [], []
    lower, upper = fit.bounds
    for i, name in enumerate(fit.names):
        est = float(fit.estimate[i])
        if len(lower):
            lo, hi = float(lower[i]), float(upper[i])
            edge = _at_edge(est, lo, hi)
            if edge is not None:
                bound = lo if edge == "lower" else hi
                change = (
                    f", {100 * (est / fit.initial[i] - 1):+.0f} % from the start"
                    if fit.initial[i]
                    else ""
                )
                at_bound.append(
                    f"{name} = {est:.4g} at the {edge} search bound ({bound:.4g}{change})"
                )
                continue
        std = float(fit.std[i])
        if not np.isfinite(std) or std > MAX_RELATIVE_STD * abs(est):
            loose.append(f"{name}: standard error {std:.3g} for an estimate of {est:.4g}")
    if not np.isfinite(fit.condition) or fit.condition > MAX_CONDITION:
        loose.append(f"the parameters are confounded (condition number {fit.condition:.3g})")
    coloured = _coloured(fit)
    if coloured:
        loose.append(
            "the model leaves part of the response unexplained, a coloured residual ("
            + ", ".join(
                f"{o}: lag-1 {w:+.2f} > {MAX_RESIDUAL_LAG1:g}, NRMSE {fit.nrmse[o]:.2f}"
                for o, w in coloured.items()
            )
            + "): the intervals are too narrow"
        )
    if not at_bound and not loose:
        return Verdict("identified")
    causes = likely_causes(log, fit, choice)
    if at_bound:
        return Verdict("at-bound", tuple(at_bound + loose), causes)
    return Verdict("not-identifiable", tuple(loose), causes)
