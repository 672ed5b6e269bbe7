"""Least squares on the simulated response, with confidence intervals from the Jacobian.

The residual stacks, for every measured output among β, r and a_y, the difference between the
log and the model's open-loop response (:func:`.model.simulate`), each
channel divided by its own residual standard deviation: the fit runs twice, the second time
weighted by the first pass's residual spread, which is the maximum-likelihood weighting for
white noise of unknown, per-channel variance. ψ and y are not fitted: they only integrate β and
r, so they carry no further information on the stiffnesses, while any bias (a steering offset,
a banked road) grows in them with time and would dominate an open-loop fit.

The initial lateral state [β0, r0] is estimated along (nuisance parameters, not reported in the
table). Intervals are σ̂² (JᵀJ)⁻¹ with σ̂² the residual variance of the weighted fit; they
assume white residuals and are optimistic when the residual is coloured (model error rather
than sensor noise): :attr:`FitResult.whiteness` reports the lag-1 autocorrelation of each
channel's residual to judge that.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from testbed.analysis.identification.data import DriveLog
from testbed.analysis.identification.model import HOLDS, MIN_LAG, ROLL_KEYS, ModelParams, simulate
from testbed.errors import BadInput

__all__ = ["FREE_PARAMETERS", "OUTPUTS", "UNITS", "Z95", "FitOptions", "FitResult", "fit"]

FREE_PARAMETERS = (
    "c_f",
    "c_r",
    "I_z",
    "lag",
    "dead_time",
    "delta_offset",
    "relaxation",
    "roll_stiffness",
    "roll_damping",
    "roll_inertia",
)
# Scaled like c_f: estimates between 0.02x and 50x the base value.
_RATIO_BOUNDED = ("c_f", "c_r", "I_z", *sorted(ROLL_KEYS))
UNITS = {
    "c_f": "N/rad",
    "c_r": "N/rad",
    "I_z": "kg m^2",
    "lag": "s",
    "dead_time": "s",
    "delta_offset": "rad",
    "relaxation": "m",
    "roll_stiffness": "N m/rad",
    "roll_damping": "N m s/rad",
    "roll_inertia": "kg m^2",
}
OUTPUTS = ("beta", "r", "ay")
Z95 = 1.959963984540054  # two-sided 95 % quantile of the standard normal


@dataclass(frozen=True)
class FitOptions:
    """What to fit.

    Attributes:
        free: parameters to estimate, a subset of :data:`FREE_PARAMETERS`.
        outputs: measured channels to fit among ``beta``, ``r``, ``ay``; None for every one the
            log has.
        max_nfev: evaluation budget of each least-squares pass.
        hold: δ between log samples, ``foh`` (linear) or ``zoh`` (constant).
    """

    free: tuple[str, ...] = ("c_f", "c_r")
    outputs: tuple[str, ...] | None = None
    max_nfev: int = 400
    hold: str = "foh"

    def __post_init__(self) -> None:
        free = tuple(self.free)
        if not free:
            raise ValueError(f"fit: name at least one of {', '.join(FREE_PARAMETERS)}")
        for name in free:
            if name not in FREE_PARAMETERS:
                raise ValueError(
                    f"fit: unknown parameter {name!r}; allowed: {', '.join(FREE_PARAMETERS)}"
                )
        if len(set(free)) != len(free):
            raise ValueError(f"fit: parameters named twice in {free}")
        object.__setattr__(self, "free", free)
        if self.outputs is not None:
            outs = tuple(self.outputs)
            for name in outs:
                if name not in OUTPUTS:
                    raise ValueError(
                        f"outputs: unknown channel {name!r}; allowed: {', '.join(OUTPUTS)}"
                    )
            object.__setattr__(self, "outputs", outs)
        if self.hold not in HOLDS:
            raise ValueError(f"hold: must be one of {', '.join(HOLDS)}, got {self.hold!r}")
        if self.max_nfev < 10:
            raise ValueError(f"max_nfev: must be >= 10, got {self.max_nfev}")


@dataclass(frozen=True)
class FitResult:
    """Estimates, their uncertainty and the fit quality.

    Attributes:
        params: the identified model (free parameters replaced, the rest from the base).
        names: free parameter names, (p,).
        estimate: (p,) estimates in the units of :data:`UNITS`.
        std: (p,) standard errors (inf when not identifiable).
        cov: (p, p) covariance of the estimates.
        initial: (p,) starting values (the base set's).
        x0: (2,) estimated initial [β, r].
        outputs: fitted channels.
        nrmse: per channel, RMS(residual) / RMS(measured − its mean) [-].
        residual_std: per channel, the residual's standard deviation [channel's unit].
        whiteness: per channel, lag-1 autocorrelation of the residual [-] (0 for white).
        condition: condition number of the scaled JᵀJ (large: parameters confounded).
        n_samples: samples in the log.
        nfev: model evaluations used.
        success: whether the solver reported convergence.
        message: the solver's message.
    """

    params: ModelParams
    names: tuple[str, ...]
    estimate: np.ndarray
    std: np.ndarray
    cov: np.ndarray
    initial: np.ndarray
    x0: np.ndarray
    outputs: tuple[str, ...]
    nrmse: dict[str, float]
    residual_std: dict[str, float]
    whiteness: dict[str, float]
    condition: float
    n_samples: int
    nfev: int
    success: bool
    message: str
    correlation: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    bounds: tuple[np.ndarray, np.ndarray] = field(
        default_factory=lambda: (np.zeros(0), np.zeros(0))
    )

    @property
    def ci95(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) (p,) of the 95 % intervals estimate ± 1.96 std."""
        return self.estimate - Z95 * self.std, self.estimate + Z95 * self.std

    def value(self, name: str) -> float:
        """The estimate of a free parameter."""
        return float(self.estimate[self.names.index(name)])


def _measured(log: DriveLog, outputs: tuple[str, ...]) -> dict[str, np.ndarray]:
    return {name: getattr(log, name) for name in outputs}


def _scales(base: ModelParams) -> dict[str, float]:
    lat = base.lateral
    roll = {}
    if base.roll is not None:
        roll = {
            "roll_stiffness": base.roll.stiffness,
            "roll_damping": max(base.roll.damping, 1.0),
            "roll_inertia": base.roll.inertia,
        }
    return roll | {
        "c_f": lat.c_f,
        "c_r": lat.c_r,
        "I_z": lat.I_z,
        "lag": 0.1,
        "dead_time": 0.1,
        "delta_offset": 0.01,
        "relaxation": 0.5,
    }


def _bounds(name: str, scale: float, log: DriveLog) -> tuple[float, float]:
    """Bounds in scaled units (value / scale)."""
    if name in _RATIO_BOUNDED:
        return 0.02, 50.0
    if name == "lag":
        return MIN_LAG / scale, 1.0 / scale
    if name == "dead_time":
        return 0.0, min(0.5, log.duration / 4) / scale
    if name == "relaxation":
        return 0.01 / scale, 3.0 / scale
    return -0.1 / scale, 0.1 / scale


def _start(name: str, base: ModelParams) -> float:
    if name in ("c_f", "c_r", "I_z"):
        return getattr(base.lateral, name)
    if name in ROLL_KEYS:
        assert base.roll is not None
        return max(getattr(base.roll, name.removeprefix("roll_")), 1.0)
    if name == "lag":
        return base.lag if base.lag >= MIN_LAG else 0.05
    if name == "dead_time":
        return base.dead_time if base.dead_time > 0 else 0.02
    if name == "relaxation":
        return base.relaxation if base.relaxation > 0 else 0.3
    return base.delta_offset


def fit(log: DriveLog, base: ModelParams, options: FitOptions | None = None) -> FitResult:
    """Estimate the free parameters from one manoeuvre.

    Args:
        log: the manoeuvre (at least δ, v and r; β and a_y are used when present).
        base: starting values and every parameter that is not free.
        options: what to fit; c_f and c_r on every available channel by default.

    Returns:
        The estimates with their intervals and the fit quality.

    Raises:
        BadInput: when a requested output channel is not in the log, or a roll parameter is
            free in a model without roll.
    """
    options = options or FitOptions()
    if base.roll is None and ROLL_KEYS & set(options.free):
        raise BadInput(
            f"fit: {', '.join(sorted(ROLL_KEYS & set(options.free)))}: only with the roll model "
            "(--model roll)"
        )
    available = tuple(o for o in OUTPUTS if getattr(log, o) is not None)
    outputs = options.outputs if options.outputs is not None else available
    for name in outputs:
        if getattr(log, name) is None:
            raise BadInput(
                f"{log.source}: column {name!r}: requested as a fitted output but not in the "
                f"log; the log has {', '.join(log.columns)}"
            )
    meas = _measured(log, outputs)
    scales = _scales(base)
    names = options.free
    p = len(names)
    scale = np.array([scales[n] for n in names])
    lo = np.array([_bounds(n, scales[n], log)[0] for n in names] + [-1.0, -1.0])
    hi = np.array([_bounds(n, scales[n], log)[1] for n in names] + [1.0, 1.0])
    theta0 = np.array([_start(n, base) for n in names]) / scale
    beta0 = float(log.beta[0]) if log.beta is not None else 0.0
    z0 = np.concatenate([theta0, [beta0, float(log.r[0])]])
    z0 = np.clip(z0, lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))

    def model_of(z: np.ndarray) -> ModelParams:
        return base.with_values(**dict(zip(names, z[:p] * scale, strict=True)))

    def channels(z: np.ndarray) -> dict[str, np.ndarray]:
        resp = simulate(model_of(z), log, x0=z[p:], n_states=2, hold=options.hold)  # type: ignore[arg-type]
        sim = {"beta": resp.states[:, 0], "r": resp.states[:, 1], "ay": resp.ay}
        return {o: sim[o] - meas[o] for o in outputs}

    # Pass 1: each channel normalised by its spread; pass 2: by its residual spread.
    weights = {o: 1.0 / max(float(np.std(meas[o])), 1e-12) for o in outputs}
    z = z0
    nfev = 0
    res = None
    for _ in range(2):

        def residual(zz: np.ndarray, w: dict[str, float] = weights) -> np.ndarray:
            ch = channels(zz)
            return np.concatenate([w[o] * ch[o] for o in outputs])

        res = least_squares(
            residual, z, bounds=(lo, hi), x_scale=1.0, max_nfev=options.max_nfev, method="trf"
        )
        nfev += res.nfev
        z = res.x
        ch = channels(z)
        weights = {
            o: 1.0 / max(float(np.std(ch[o])), 1e-9 * max(float(np.std(meas[o])), 1e-12))
            for o in outputs
        }
    assert res is not None
    ch = channels(z)
    n_res = sum(len(c) for c in ch.values())
    r_w = np.concatenate([weights[o] * ch[o] for o in outputs])
    dof = max(n_res - len(z), 1)
    s2 = float(r_w @ r_w) / dof
    jac = np.asarray(res.jac)
    jtj = jac.T @ jac
    try:
        cov_z = s2 * np.linalg.inv(jtj)
        if not np.all(np.isfinite(cov_z)) or np.any(np.diag(cov_z) < 0):
            raise np.linalg.LinAlgError
    except np.linalg.LinAlgError:
        cov_z = np.full_like(jtj, np.inf)
    cov = cov_z[:p, :p] * np.outer(scale, scale)
    std = np.sqrt(np.abs(np.diag(cov)))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(std, std)
    d = np.sqrt(np.diag(jtj)[:p])
    with np.errstate(invalid="ignore", divide="ignore"):
        cond = float(np.linalg.cond(jtj[:p, :p] / np.outer(d, d))) if np.all(d > 0) else np.inf

    def lag1(e: np.ndarray) -> float:
        e = e - e.mean()
        den = float(e @ e)
        return float(e[1:] @ e[:-1]) / den if den > 0 else 0.0

    return FitResult(
        params=model_of(z),
        names=names,
        estimate=z[:p] * scale,
        std=std,
        cov=cov,
        initial=theta0 * scale,
        x0=z[p:].copy(),
        outputs=outputs,
        nrmse={
            o: float(np.sqrt(np.mean(ch[o] ** 2)) / max(np.std(meas[o]), 1e-300)) for o in outputs
        },
        residual_std={o: float(np.std(ch[o])) for o in outputs},
        whiteness={o: lag1(ch[o]) for o in outputs},
        condition=cond,
        n_samples=log.n,
        nfev=nfev,
        success=bool(res.success),
        message=str(res.message),
        correlation=corr,
        bounds=(lo[:p] * scale, hi[:p] * scale),
    )
