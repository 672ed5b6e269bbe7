"""Whether an identification can be used: identified, at a bound, or not identifiable.

A least-squares fit always returns numbers. They are the car's parameters only when no
estimate sits at the edge of its search range, every estimate is pinned down by the data (a
finite, reasonably narrow interval) and the model explains the measured response. Otherwise
the verdict says which estimate failed and the likely cause, read off the log:

* **units**: a column whose values a car does not reach in SI units (speed above 70 m/s: km/h?;
  steering above 1 rad at the road wheels: degrees, or the hand-wheel angle?; yaw rate above
  3 rad/s: deg/s?);
* **excitation**: steering that hardly varies, from which the stiffnesses cannot be told apart.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from testbed.analysis.identification.data import DriveLog
from testbed.analysis.identification.fit import FitResult

__all__ = ["STATUSES", "Verdict", "judge"]

STATUSES = ("identified", "at-bound", "not-identifiable")
BOUND_MARGIN = 0.01  # an estimate within this share of the search range of its edge is "at" it
MAX_RELATIVE_STD = 0.5  # a standard error above this share of the estimate: not identified
MAX_NRMSE = 0.5  # a fit that leaves more than this share of the response unexplained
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

    status: Literal["identified", "at-bound", "not-identifiable"]
    problems: tuple[str, ...] = ()
    causes: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        """Whether the identified set may be used."""
        return self.status == "identified"

    def line(self) -> str:
        """One line for the terminal and the files."""
        if self.ok:
            return "verdict: identified (no estimate at a bound, every interval finite)"
        text = {"at-bound": "AT A BOUND", "not-identifiable": "NOT IDENTIFIABLE"}[self.status]
        parts = [f"verdict: {text}: {'; '.join(self.problems)}"]
        if self.causes:
            parts.append(f"likely cause: {'; '.join(self.causes)}")
        parts.append("do not use this set")
        return " — ".join(parts)

    def as_dict(self) -> dict[str, object]:
        """JSON-ready."""
        return {"status": self.status, "problems": list(self.problems), "causes": list(self.causes)}


def likely_causes(log: DriveLog) -> tuple[str, ...]:
    """What in the log most likely spoils an identification (units, excitation)."""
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
    spread = float(np.std(log.delta))
    if spread < MIN_STEER_STD:
        causes.append(
            f"excitation: the steering varies by {spread:.2g} rad (std) only; the log needs "
            "steps, sweeps or random steering"
        )
    return tuple(causes)


def judge(fit: FitResult, log: DriveLog) -> Verdict:
    """The verdict on ``fit``, an identification from ``log``."""
    at_bound, loose = [], []
    lower, upper = fit.bounds
    for i, name in enumerate(fit.names):
        est = float(fit.estimate[i])
        if len(lower):
            lo, hi = float(lower[i]), float(upper[i])
            margin = BOUND_MARGIN * (hi - lo)
            if est <= lo + margin or est >= hi - margin:
                edge = "lower" if est <= lo + margin else "upper"
                change = (
                    f" ({100 * (est / fit.initial[i] - 1):+.0f} % from the start)"
                    if fit.initial[i]
                    else ""
                )
                at_bound.append(f"{name} = {est:.4g} at the {edge} search bound{change}")
                continue
        std = float(fit.std[i])
        if not np.isfinite(std) or std > MAX_RELATIVE_STD * abs(est):
            loose.append(f"{name}: standard error {std:.3g} for an estimate of {est:.4g}")
    if not np.isfinite(fit.condition) or fit.condition > MAX_CONDITION:
        loose.append(f"the parameters are confounded (condition number {fit.condition:.3g})")
    poor = [f"{o}: {v:.2f}" for o, v in fit.nrmse.items() if not v <= MAX_NRMSE]
    if poor:
        loose.append(f"the model leaves the response unexplained (NRMSE {', '.join(poor)})")
    if not at_bound and not loose:
        return Verdict("identified")
    causes = likely_causes(log)
    if at_bound:
        return Verdict("at-bound", tuple(at_bound + loose), causes)
    return Verdict("not-identifiable", tuple(loose), causes)
