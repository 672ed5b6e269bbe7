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
steering-angle sensor's zero error). The continuous model is :func:`testbed.plant.lateral_model.
continuous_matrices`, evaluated at each distinct speed of the log.

Optionally (``ModelParams.roll``) the body rolls: the classical 3-DOF yaw / side-slip / roll
single-track model (Segel's), with the roll axis at the ground (the roll centres of a
sliding-pillar suspension, assets/suv/README.md) and the whole car's mass m at the CG height h
above it. States [β_g, r, φ, p = φ̇]: β_g is the side-slip of the point on the roll axis below
the CG, which is where the tyres' contact patches are, so the slip angles are α_f = δ − β_g −
l_f r / v and α_r = −β_g + l_r r / v; the CG moves sideways against the roll, v β = v β_g − h p
(φ > 0 rolls the body to the right, outward in a left turn). With F = F_f + F_r:

    m (v (β̇_g + r) − h ṗ) = F
    I_z ṙ = l_f F_f − l_r F_r
    I_g ṗ − m h v (β̇_g + r) = (m g h − K_φ) φ − C_φ p

I_g the roll inertia about the roll axis, K_φ, C_φ the suspension's roll stiffness and damping.
The roll reaches the tyres only through that sideways motion of the CG against the contact
patches: the knuckles slide and steer along the body's z axis, so there is no first-order roll
steer, and the tyre model has no camber thrust. The measured β is the CG's, a_y = F / m.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal, get_args

import numba
import numpy as np
from scipy.linalg import expm

from testbed.analysis.identification.data import DriveLog
from testbed.params import LateralParams, VehicleParams

__all__ = [
    "GRAVITY",
    "HOLDS",
    "MIN_LAG",
    "ROLL_KEYS",
    "SPEED_QUANTUM",
    "Hold",
    "ModelParams",
    "Response",
    "RollParams",
    "quantized_speeds",
    "simulate",
    "steering_input",
]

# Speeds are grouped on a logarithmic grid of this relative spacing, so that one matrix
# exponential serves every sample at (nearly) the same speed; 0.1 % is far below what the
# stiffnesses can be identified to.
SPEED_QUANTUM = 1e-3
# Below this lag the actuator is a direct feed-through (a state with τ → 0 is stiff and useless).
MIN_LAG = 1e-3  # [s]
GRAVITY = 9.81  # [m/s^2]
ROLL_KEYS = frozenset({"roll_stiffness", "roll_damping", "roll_inertia"})
Hold = Literal["foh", "zoh"]
HOLDS: tuple[str, ...] = get_args(Hold)


@dataclass(frozen=True)
class RollParams:
    """The body's roll about a roll axis at the ground (the 3-DOF model's extra parameters).

    Attributes:
        height: CG height above the roll axis [m].
        inertia: roll inertia of the rolling masses about the roll axis [kg m^2].
        stiffness: suspension roll stiffness K_φ, springs and anti-roll bars [N m/rad].
        damping: suspension roll damping C_φ [N m s/rad].
    """

    height: float
    inertia: float
    stiffness: float
    damping: float

    def __post_init__(self) -> None:
        for name in ("height", "inertia", "stiffness"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"roll.{name}: must be a finite number > 0, got {value!r}")
        if not (np.isfinite(self.damping) and self.damping >= 0):
            raise ValueError(f"roll.damping: must be a finite number >= 0, got {self.damping!r}")

    @classmethod
    def from_vehicle(cls, vehicle: VehicleParams) -> RollParams:
        """The roll of a parameter set's ``[body]``, derived as the MuJoCo SUV realises it.

        K_φ = m g h (1 + 1 / G) from the roll gradient G (springs and bars,
        :func:`testbed.plant.suv.roll_stiffness`); C_φ = Σ c_i (t / 2)² from each corner's damper
        c_i = 2 ζ √(k_i m_i) (heave frequency and damping ratio); I_g from the mass layout
        (:func:`testbed.plant.suv.layout`): the chassis rolls rigidly, the unsprung masses turn
        with it but stay on the road, so each adds its own roll inertia and m_u r_w² only.

        Raises:
            ValueError: naming the ``[body]`` key when the set cannot be realised.
        """
        from testbed.plant.suv import layout, roll_stiffness

        body = vehicle.body
        lay = layout(vehicle)
        roll = roll_stiffness(vehicle, lay)
        half = np.array([body.track_front, body.track_front, body.track_rear, body.track_rear]) / 2
        dampers = (
            2
            * body.suspension_damping_ratio
            * np.sqrt(roll.spring_rates * lay.sprung_corner_load / GRAVITY)
        )
        h = body.cg_height
        h_chassis = h + lay.chassis_com[2]
        radius = body.wheel_radius
        unsprung = lay.knuckle_mass + lay.wheel_mass
        inertia = (
            lay.chassis_inertia[0]
            + lay.chassis_mass * (h_chassis**2 + lay.chassis_com[1] ** 2)
            + 4 * (lay.knuckle_inertia[0] + lay.wheel_inertia[0] + unsprung * radius**2)
        )
        return cls(
            height=h,
            inertia=float(inertia),
            stiffness=float(roll.total),
            damping=float(np.sum(dampers * half**2)),
        )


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
        roll: the body's roll (the 3-DOF model), or None for the paper's single-track model.
    """

    lateral: LateralParams
    lag: float = 0.0
    dead_time: float = 0.0
    delta_offset: float = 0.0
    relaxation: float = 0.0
    roll: RollParams | None = None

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
        """A copy with some parameters replaced.

        Names: c_f, c_r, I_z, lag, dead_time, delta_offset, relaxation, and the roll's
        ``roll_stiffness``, ``roll_damping``, ``roll_inertia``.

        Raises:
            ValueError: when a roll parameter is given to a model without roll.
        """
        lateral_keys = {"c_f", "c_r", "I_z", "m", "l_f", "l_r", "l_s"}
        lat = {k: float(v) for k, v in values.items() if k in lateral_keys}
        rolls = {k.removeprefix("roll_"): float(v) for k, v in values.items() if k in ROLL_KEYS}
        own = {
            k: float(v) for k, v in values.items() if k not in lateral_keys and k not in ROLL_KEYS
        }
        roll = self.roll
        if rolls:
            if roll is None:
                raise ValueError(
                    f"{', '.join(sorted(ROLL_KEYS & set(values)))}: only with the roll model"
                )
            roll = replace(roll, **rolls)
        return replace(self, lateral=replace(self.lateral, **lat), roll=roll, **own)


@dataclass(frozen=True)
class Response:
    """The simulated response on the log's samples.

    Attributes:
        states: (N, n) [β, r] or [β, r, ψ_L, y_L] [rad, rad/s, rad, m]; β and y of the CG.
        ay: (N,) lateral acceleration of the CG in the road plane, (F_f + F_r) / m [m/s^2].
        delta_eff: (N,) steering angle at the tyres after offset, dead time and lag [rad].
        roll: (N, 2) [φ, φ̇] [rad, rad/s] with the roll model, else None.
    """

    states: np.ndarray
    ay: np.ndarray
    delta_eff: np.ndarray
    roll: np.ndarray | None = None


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


def _continuous(params: ModelParams, v: float, n_states: int) -> tuple[np.ndarray, ...]:
    """Continuous system at speed v: A (nx, nx), [B_u B_ρ] (nx, 2), outputs C (3, nx), D (3,).

    The state is the model's n_states ([β, r] or [β, r, ψ_L, y_L]), then [φ, p] (with roll;
    β is then β_g, the roll axis's side-slip), then δ_e (with a lag), then the transient slip
    angles α'_f, α'_r (with a relaxation length σ: σ α̇' + v α' = v α, so the axle forces c α'
    follow the kinematic slip α with the time constant σ / v). Outputs [β of the CG, r, a_y]
    = C x + D δ. Built as M ẋ = F x + G w, w = [δ, ρ], so the roll's inertial coupling is the
    mass matrix M.
    """
    lat = params.lateral
    roll = params.roll
    m, iz, lf, lr = lat.m, lat.I_z, lat.l_f, lat.l_r
    use_lag = params.lag >= MIN_LAG
    use_relax = params.relaxation > 0
    ns = n_states
    i_phi = ns
    i_lag = i_phi + (2 if roll is not None else 0)
    i_af = i_lag + (1 if use_lag else 0)
    nx = i_af + (2 if use_relax else 0)
    mass = np.eye(nx)
    f = np.zeros((nx, nx))
    g = np.zeros((nx, 2))
    # Steering at the tyres: the lag state, or the input itself.
    steer = np.zeros(nx)
    steer_u = 0.0
    if use_lag:
        steer[i_lag] = 1.0
        f[i_lag, i_lag] = -1.0 / params.lag
        g[i_lag, 0] = 1.0 / params.lag
    else:
        steer_u = 1.0
    # Kinematic slip angles α_f = δ − β − l_f r / v, α_r = −β + l_r r / v (β: at the contacts).
    alpha_f = steer.copy()
    alpha_f[0] -= 1.0
    alpha_f[1] -= lf / v
    alpha_r = np.zeros(nx)
    alpha_r[0], alpha_r[1] = -1.0, lr / v
    # Axle forces F = c α (or c α'): rows over x and the steering input.
    if use_relax:
        k = v / params.relaxation
        for i, a_row, a_u in ((i_af, alpha_f, steer_u), (i_af + 1, alpha_r, 0.0)):
            f[i] += k * a_row
            f[i, i] -= k
            g[i, 0] += k * a_u
        force_f = np.zeros(nx)
        force_f[i_af] = lat.c_f
        force_r = np.zeros(nx)
        force_r[i_af + 1] = lat.c_r
        force_f_u = 0.0
    else:
        force_f, force_r, force_f_u = lat.c_f * alpha_f, lat.c_r * alpha_r, lat.c_f * steer_u
    # Side slip: m v (β̇ + r) − m h ṗ = F.
    f[0] = (force_f + force_r) / (m * v)
    f[0, 1] -= 1.0
    g[0, 0] = force_f_u / (m * v)
    # Yaw: I_z ṙ = l_f F_f − l_r F_r.
    f[1] = (lf * force_f - lr * force_r) / iz
    g[1, 0] = lf * force_f_u / iz
    h = roll.height if roll is not None else 0.0
    if roll is not None:
        i_p = i_phi + 1
        mass[0, i_p] = -h / v
        f[i_phi, i_p] = 1.0
        # Roll: I_g ṗ − m h v (β̇ + r) = (m g h − K) φ − C p.
        mass[i_p, i_p] = roll.inertia
        mass[i_p, 0] = -m * h * v
        f[i_p, 1] = m * h * v
        f[i_p, i_phi] = m * GRAVITY * h - roll.stiffness
        f[i_p, i_p] = -roll.damping
    if ns == 4:
        # ψ̇_L = r − v ρ; ẏ_L = v β_CG + l_s r + v ψ_L − v l_s ρ, β_CG = β − h p / v.
        f[2, 1] = 1.0
        g[2, 1] = -v
        f[3, 0], f[3, 1], f[3, 2] = v, lat.l_s, v
        g[3, 1] = -v * lat.l_s
        if roll is not None:
            f[3, i_phi + 1] = -h
    minv = np.linalg.inv(mass)
    am, bw = minv @ f, minv @ g
    c = np.zeros((3, nx))
    c[0, 0] = 1.0
    if roll is not None:
        c[0, i_phi + 1] = -h / v
    c[1, 1] = 1.0
    c[2] = (force_f + force_r) / m
    d = np.array([0.0, 0.0, force_f_u / m])
    return am, bw, c, d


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
    i_lag = n_states + (2 if params.roll is not None else 0)
    if use_lag:
        x[0, i_lag] = u[0]
    inputs = np.column_stack([u, rho])
    _recurrence(x, ad, bd, b2, inputs, pidx.astype(np.int64))
    c_out = np.stack([systems[i][2] for i in range(len(speeds))])[sidx]
    d_out = np.stack([systems[i][3] for i in range(len(speeds))])[sidx]
    out = np.einsum("ioj,ij->io", c_out, x) + d_out * u[:, None]
    states = x[:, :n_states].copy()
    states[:, 0] = out[:, 0]
    delta_eff = x[:, i_lag] if use_lag else u
    roll = x[:, n_states : n_states + 2].copy() if params.roll is not None else None
    return Response(states=states, ay=out[:, 2], delta_eff=np.asarray(delta_eff).copy(), roll=roll)
