"""Validation on a held-out manoeuvre: what the controllers' predictor needs.

The predictor-observer propagates the discrete model over the delay horizon h2^O + h2^I steps
(0.6 s for the paper's delays d^O ≤ 7, d^I ≤ 5 at T_c = 0.05 s). So the identified model is
judged by its multi-step prediction error: from every sample k of the held-out log, start at
the measured state and propagate :class:`testbed.plant.LateralModel` (the very model the
controllers build from the parameter set) with the logged steering for h = 1 … H steps, and
compare with the measurement at k + h. The steering held over each step is the logged δ's mean
over that step.

NRMSE at the horizon, per state, is RMS(x̂(k+H|k) − x(k+H)) / RMS(x(k+H) − x(k)): the error
relative to the change the prediction must account for, so 1 is no better than holding the
last measurement, 0 is perfect (and the sensor noise sets a floor above 0).

States the log lacks: β, when not measured, starts from the identified model's own open-loop
response to the held-out log (a state estimate from δ alone); without ψ and y only β and r are
predicted (the lateral dynamics do not depend on them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from testbed.analysis.identification.data import DriveLog
from testbed.errors import BadInput
from testbed.params import LateralParams
from testbed.plant.lateral_model import STATE_NAMES_4, LateralModel

__all__ = [
    "CONTROL_PERIOD",
    "DEFAULT_HORIZON",
    "SPEED_BIN",
    "Prediction",
    "interval_means",
    "measured_states",
    "multistep_prediction",
    "resample",
]

CONTROL_PERIOD = 0.05  # [s] the paper's T_c
DEFAULT_HORIZON = 12  # [steps] h2^O + h2^I = 7 + 5 of the paper's simulation
# The model is rebuilt per 0.1 m/s of speed: the controllers hold one model per speed.
SPEED_BIN = 0.1  # [m/s]


@dataclass(frozen=True)
class Prediction:
    """Multi-step prediction errors over a held-out log.

    Attributes:
        horizon: H [steps].
        dt: step [s].
        states: names of the predicted states (n,).
        rms: (H, n) RMS error at h = 1 … H steps [rad, rad/s, rad, m].
        increment_rms: (n,) RMS of x(k+H) − x(k), the change to predict.
        nrmse: (n,) rms[H−1] / increment_rms [-].
        n_starts: number of start samples averaged over.
    """

    horizon: int
    dt: float
    states: tuple[str, ...]
    rms: np.ndarray
    increment_rms: np.ndarray
    nrmse: np.ndarray
    n_starts: int

    def as_dict(self) -> dict[str, object]:
        """JSON-ready summary."""
        return {
            "horizon_steps": self.horizon,
            "horizon_s": self.horizon * self.dt,
            "dt": self.dt,
            "n_starts": self.n_starts,
            "states": list(self.states),
            "rms_at_horizon": dict(zip(self.states, self.rms[-1].tolist(), strict=True)),
            "nrmse_at_horizon": dict(zip(self.states, self.nrmse.tolist(), strict=True)),
            "rms_by_step": {s: self.rms[:, i].tolist() for i, s in enumerate(self.states)},
        }


def resample(log: DriveLog, dt: float) -> dict[str, np.ndarray]:
    """Every column of the log on the grid t0 + k dt (linear interpolation)."""
    grid = np.arange(log.t[0], log.t[-1] + 1e-9 * dt, dt)
    return {"t": grid} | {
        c: np.interp(grid, log.t, getattr(log, c)) for c in log.columns if c != "t"
    }


def interval_means(t: np.ndarray, x: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Mean of the piecewise-linear x(t) over [grid[k], grid[k+1]] (N_grid,), last one held.

    The discrete model holds its input over a period: the held value that moves the state as
    the logged, continuously varying δ does is its mean over the period, not its first sample.
    """
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (x[1:] + x[:-1]) * np.diff(t))])
    at = np.interp(grid, t, integral)
    means = np.empty(len(grid))
    means[:-1] = np.diff(at) / np.diff(grid)
    means[-1] = means[-2] if len(grid) > 1 else x[0]
    return means


def measured_states(
    log: DriveLog, lateral: LateralParams, beta_estimate: np.ndarray | None = None
) -> tuple[tuple[str, ...], np.ndarray]:
    """The log's states in the model's coordinates on its own samples.

    Returns:
        (names, (N, n) array): β, r and, when the log has ψ and y, ψ_L = ψ and the preview
        point's offset y_L = y + l_s sin ψ.
    """
    beta = log.beta if log.beta is not None else beta_estimate
    if beta is None:
        raise ValueError(f"{log.source}: column 'beta': needed, or an estimate of it")
    cols = [beta, log.r]
    if log.psi is not None and log.y is not None:
        cols += [log.psi, log.y + lateral.l_s * np.sin(log.psi)]
    return STATE_NAMES_4[: len(cols)], np.column_stack(cols)


def multistep_prediction(
    log: DriveLog,
    lateral: LateralParams,
    horizon: int = DEFAULT_HORIZON,
    dt: float = CONTROL_PERIOD,
    beta_estimate: np.ndarray | None = None,
) -> Prediction:
    """Multi-step prediction error of the discrete model over a held-out log.

    Args:
        log: the held-out manoeuvre.
        lateral: the parameter set under test.
        horizon: H [steps].
        dt: the controllers' period [s]; the log is resampled onto it.
        beta_estimate: (N,) β on the log's samples when the log has no ``beta``.

    Returns:
        The errors per step and state.

    Raises:
        BadInput: the log is too short for the horizon.
    """
    if horizon < 1:
        raise ValueError(f"horizon: must be >= 1 step, got {horizon}")
    names, x_log = measured_states(log, lateral, beta_estimate)
    grid = np.arange(log.t[0], log.t[-1] + 1e-9 * dt, dt)
    x = np.column_stack([np.interp(grid, log.t, x_log[:, i]) for i in range(x_log.shape[1])])
    u = interval_means(log.t, log.delta, grid)
    v = np.interp(grid, log.t, log.v)
    rho = interval_means(log.t, log.rho, grid) if log.rho is not None else np.zeros(len(grid))
    n = x.shape[1]
    n_starts = len(grid) - horizon
    if n_starts < 10:
        raise BadInput(
            f"{log.source}: too short to validate: {len(grid)} steps of {dt} s for a "
            f"{horizon}-step horizon; need at least {horizon + 10} (a longer log, or a shorter "
            "--horizon)"
        )
    err = np.zeros((horizon, n_starts, n))
    vbin = np.round(v[:n_starts] / SPEED_BIN).astype(np.int64)
    for b in np.unique(vbin):
        starts = np.flatnonzero(vbin == b)
        model = LateralModel.from_params(lateral, dt=dt, v=float(np.mean(v[starts])))
        a = model.A[np.ix_(range(n), range(n))] if n < 4 else model.A
        bb, pp = model.B[:n], model.P[:n]
        xh = x[starts].copy()
        for h in range(horizon):
            xh = xh @ a.T + np.outer(u[starts + h], bb) + np.outer(rho[starts + h], pp)
            err[h, starts] = xh - x[starts + h + 1]
    rms = np.sqrt(np.mean(err**2, axis=1))
    inc = np.sqrt(np.mean((x[horizon:] - x[:n_starts]) ** 2, axis=0))
    with np.errstate(divide="ignore", invalid="ignore"):
        nrmse = np.where(inc > 0, rms[-1] / inc, np.inf)
    return Prediction(
        horizon=horizon,
        dt=dt,
        states=names,
        rms=rms,
        increment_rms=inc,
        nrmse=nrmse,
        n_starts=n_starts,
    )
