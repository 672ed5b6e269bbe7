"""The linear model's simulated response to a log's measured steering and speed.

The fit compares this response with the measurement (output error), so the model is simulated
open-loop over the whole log from the measured road-wheel angle δ and speed v, exactly
discretised between samples: the lateral dynamics are stiff at low speed (at 3.5 m/s the CS55's
fast pole is near −60 1/s), which rules out explicit integrators at a 20 Hz log rate.

Between samples δ is either linear (first-order hold, ``foh``, the default: a logged road-wheel
angle is a sampled continuous signal, and holding it constant would delay it by half a sample)
or constant (zero-order hold, ``zoh``: a log of piecewise-constant commands).

Optionally the steering reaches the tyres through an actuator: a dead time θ (δ delayed by θ,
linearly interpolated between samples) then a first-order lag τ, and a constant offset (a
steering-angle sensor's zero error). The continuous model is :func:`testbed.lateral_model.
continuous_matrices`, evaluated at each distinct speed of the log.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import numba
import numpy as np
from scipy.linalg import expm

from testbed.identification.data import DriveLog
from testbed.lateral_model import continuous_matrices
from testbed.params import LateralParams

# Speeds are grouped on a logarithmic grid of this relative spacing, so that one matrix
# exponential serves every sample at (nearly) the same speed; 0.1 % is far below what the
# stiffnesses can be identified to.
SPEED_QUANTUM = 1e-3
# Below this lag the actuator is a direct feed-through (a state with τ → 0 is stiff and useless).
MIN_LAG = 1e-3  # [s]
Hold = Literal["foh", "zoh"]
HOLDS = ("foh", "zoh")


@dataclass(frozen=True)
class ModelParams:
    """What the fit may change: the lateral model and the steering path to the tyres.

    Attributes:
        lateral: the linear model's parameters (``v`` is unused: the log gives the speed).
        lag: steering actuator first-order time constant τ [s]; 0 for none.
        dead_time: steering dead time θ [s]; 0 for none.
        delta_offset: added to the logged δ [rad] (a sensor zero error).
        relaxation: tyre relaxation length σ [m] (both axles); 0 for the paper's model, where
            the axle force follows the slip angle at once.
    """

    lateral: LateralParams
    lag: float = 0.0
    dead_time: float = 0.0
    delta_offset: float = 0.0
    relaxation: float = 0.0

    def __post_init__(self) -> None:
        for name in ("lag", "dead_time", "delta_offset", "relaxation"):
            value = getattr(self, name)
            if not np.isfinite(value):
                raise ValueError(f"{name}: must be finite, got {value!r}")
        if self.lag < 0 or self.dead_time < 0:
            raise ValueError(
                f"lag, dead_time: must be >= 0 s, got {self.lag!r}, {self.dead_time!r}"
            )
        if self.relaxation < 0:
            raise ValueError(f"relaxation: must be >= 0 m, got {self.relaxation!r}")

    def with_values(self, **values: float) -> ModelParams:
        """A copy with some of c_f, c_r, I_z, lag, dead_time, delta_offset, relaxation replaced."""
        lateral_keys = {"c_f", "c_r", "I_z", "m", "l_f", "l_r", "l_s"}
        lat = {k: float(v) for k, v in values.items() if k in lateral_keys}
        own = {k: float(v) for k, v in values.items() if k not in lateral_keys}
        return replace(self, lateral=replace(self.lateral, **lat), **own)


@dataclass(frozen=True)
class Response:
    """The simulated response on the log's samples.

    Attributes:
        states: (N, n) [β, r] or [β, r, ψ_L, y_L] [rad, rad/s, rad, m].
        ay: (N,) lateral acceleration v (β̇ + r) [m/s^2].
        delta_eff: (N,) steering angle at the tyres after offset, dead time and lag [rad].
    """

    states: np.ndarray
    ay: np.ndarray
    delta_eff: np.ndarray


@numba.njit(cache=True)
def _recurrence(
    x: np.ndarray, ad: np.ndarray, bd: np.ndarray, b2: np.ndarray, w: np.ndarray, pidx: np.ndarray
) -> None:
    """x[k+1] = Φ_j x[k] + Γ1_j w[k] + Γ2_j (w[k+1] − w[k]) in place, j = pidx[k]."""
    n, nx = x.shape
    nw = w.shape[1]
    for k in range(n - 1):
        j = pidx[k]
        for i in range(nx):
            acc = 0.0
            for c in range(nx):
                acc += ad[j, i, c] * x[k, c]
            for c in range(nw):
                acc += bd[j, i, c] * w[k, c] + b2[j, i, c] * (w[k + 1, c] - w[k, c])
            x[k + 1, i] = acc


def _continuous(
    params: ModelParams, v: float, n_states: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Continuous system at speed v: A (nx, nx), [B_u B_ρ] (nx, 2), a_y row (nx,), a_y feed-through.

    The state is the model's n_states, then δ_e (with a lag), then the transient slip angles
    α'_f, α'_r (with a relaxation length σ: σ α̇' + v α' = v α, so the axle forces c α' follow
    the kinematic slip α with the time constant σ / v).
    """
    a, b, pr = continuous_matrices(params.lateral, v, 4)
    lat = params.lateral
    use_lag = params.lag >= MIN_LAG
    use_relax = params.relaxation > 0
    ns = n_states
    i_lag = ns
    i_af = ns + (1 if use_lag else 0)
    nx = i_af + (2 if use_relax else 0)
    am = np.zeros((nx, nx))
    bw = np.zeros((nx, 2))
    am[:ns, :ns] = a[:ns, :ns]
    bw[:ns, 1] = pr[:ns]
    c_ay = np.zeros(nx)
    # Steering at the tyres: the lag state, or the input itself.
    steer_col = np.zeros(nx)
    steer_u = 1.0
    if use_lag:
        steer_col[i_lag] = 1.0
        steer_u = 0.0
        am[i_lag, i_lag] = -1.0 / params.lag
        bw[i_lag, 0] = 1.0 / params.lag
    if use_relax:
        m, iz, lf, lr = lat.m, lat.I_z, lat.l_f, lat.l_r
        k = v / params.relaxation
        # Forces from the transient slips replace the kinematic-slip rows of β and r.
        am[0, :2] = [0.0, -1.0]
        am[0, i_af] = lat.c_f / (m * v)
        am[0, i_af + 1] = lat.c_r / (m * v)
        am[1, :2] = 0.0
        am[1, i_af] = lf * lat.c_f / iz
        am[1, i_af + 1] = -lr * lat.c_r / iz
        # α_f = δ − β − l_f r / v, α_r = −β + l_r r / v.
        am[i_af, 0], am[i_af, 1], am[i_af, i_af] = -k, -k * lf / v, -k
        am[i_af] += k * steer_col
        bw[i_af, 0] += k * steer_u
        am[i_af + 1, 0], am[i_af + 1, 1], am[i_af + 1, i_af + 1] = -k, k * lr / v, -k
        c_ay[i_af], c_ay[i_af + 1] = lat.c_f / m, lat.c_r / m
        return am, bw, c_ay, 0.0
    am[:ns] += np.outer(b[:ns], steer_col)
    bw[:ns, 0] += b[:ns] * steer_u
    # a_y = v (β̇ + r).
    c_ay[:nx] = v * am[0]
    c_ay[1] += v
    return am, bw, c_ay, v * bw[0, 0]


def quantized_speeds(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Representative speeds (the mean of each bin of the logarithmic grid), each sample's bin."""
    q = np.round(np.log(v) / np.log1p(SPEED_QUANTUM)).astype(np.int64)
    _, index = np.unique(q, return_inverse=True)
    speeds = np.bincount(index, weights=v) / np.bincount(index)
    return speeds, index


def steering_input(params: ModelParams, t: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """δ after offset and dead time, on the samples t (held at δ[0] before the log starts)."""
    u = delta + params.delta_offset
    if params.dead_time > 0:
        u = np.interp(t - params.dead_time, t, u)
    return u


def simulate(
    params: ModelParams,
    log: DriveLog,
    x0: np.ndarray | None = None,
    n_states: int = 2,
    hold: Hold = "foh",
) -> Response:
    """Open-loop response of the linear model to the log's δ, v (and ρ).

    Args:
        params: model parameters.
        log: the manoeuvre; t, v, delta (and rho) are used.
        x0: initial state, (n_states,); zeros when None.
        n_states: 2 for the lateral dynamics [β, r] alone (all the fit needs: ψ_L and y_L
            only integrate them), 4 to add [ψ_L, y_L].
        hold: δ between samples, ``foh`` (linear) or ``zoh`` (constant).

    Returns:
        The response on the log's N samples.
    """
    if n_states not in (2, 4):
        raise ValueError(f"n_states: must be 2 or 4, got {n_states!r}")
    if hold not in HOLDS:
        raise ValueError(f"hold: must be one of {', '.join(HOLDS)}, got {hold!r}")
    t, v = log.t, log.v
    n_samples = len(t)
    u = steering_input(params, t, log.delta)
    rho = log.rho if log.rho is not None else np.zeros(n_samples)
    use_lag = params.lag >= MIN_LAG
    use_relax = params.relaxation > 0

    # One continuous system per distinct speed; the step of sample k uses v[k].
    speeds, sidx = quantized_speeds(v)
    systems = [_continuous(params, vq, n_states) for vq in speeds]
    nx = systems[0][0].shape[0]
    dts = np.diff(t)
    dt_key = np.round(dts / (1e-9 + np.median(dts)), 6)
    pair = sidx[:-1] * (dt_key.max() + 1.0) + dt_key
    pairs, pidx = np.unique(pair, return_inverse=True)
    first = np.array([np.argmax(pair == p) for p in pairs])
    # Augmented exponent [[A h, B h, 0], [0, 0, I], [0, 0, 0]]: its exponential holds Φ, the
    # zero-order-hold Γ1 and, for the first-order hold, Γ2 acting on w(k+1) − w(k).
    na = nx + 4
    aug = np.zeros((len(pairs), na, na))
    for j, k in enumerate(first):
        a, bw, _, _ = systems[sidx[k]]
        aug[j, :nx, :nx] = a * dts[k]
        aug[j, :nx, nx : nx + 2] = bw * dts[k]
        aug[j, nx : nx + 2, nx + 2 :] = np.eye(2)
    # One exponential per distinct (speed, step): a handful per log, so a plain loop.
    e = np.stack([expm(mm) for mm in aug])
    ad = e[:, :nx, :nx]
    bd = e[:, :nx, nx : nx + 2]
    b2 = e[:, :nx, nx + 2 :] if hold == "foh" else np.zeros_like(bd)

    x = np.zeros((n_samples, nx))
    if x0 is not None:
        x[0, :n_states] = x0
    if use_lag:
        x[0, n_states] = u[0]
    inputs = np.column_stack([u, rho])
    _recurrence(x, ad, bd, b2, inputs, pidx.astype(np.int64))
    c_ay = np.stack([systems[i][2] for i in range(len(speeds))])[sidx]
    d_ay = np.array([systems[i][3] for i in range(len(speeds))])[sidx]
    ay = np.einsum("ij,ij->i", c_ay, x) + d_ay * u
    delta_eff = x[:, n_states] if use_lag else u
    del use_relax
    return Response(states=x[:, :n_states].copy(), ay=ay, delta_eff=np.asarray(delta_eff).copy())
