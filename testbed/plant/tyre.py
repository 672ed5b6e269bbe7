"""Magic Formula tyre forces, after Pacejka's MF 5.2 without shifts, camber or aligning moment.

Pure functions over arrays of wheels (shape (n,), normally the four wheels fl, fr, rl, rr),
compiled with numba so that the plant's inner loop can call them without leaving machine code;
they are as callable from Python as plain functions.

Conventions (ISO-like, per wheel, in the wheel's ground-plane frame x forward along the wheel's
heading, y to its left):

* slip velocities ``v_sx = v_x − ω R`` and ``v_sy = v_y`` [m/s] of the contact point;
* longitudinal slip κ = −v_sx / |v_x| (positive when driving) and slip angle
  α = −v_sy / |v_x| [rad] (small-angle form), so that F_x = K_x κ and F_y = K_y α in the linear
  range: a wheel sliding to the right (v_y < 0) is pushed left.

Transient slip (relaxation lengths σ_κ, σ_α): the slips that make force are states obeying
``σ dκ'/dt + |v_x| κ' = −v_sx`` and ``σ dα'/dt + |v_x| α' = −v_sy``. This is what real tyres do
(the carcass must deflect before force builds up), and it removes the stiffness of the
steady-slip model at low speed: with κ = −v_sx/|v_x| directly, the wheel-spin mode has a time
constant I_w |v_x| / (K_x R²) ≈ 0.3 ms at 3.5 m/s, shorter than a 2 ms physics step, while with
κ' it becomes an oscillator of ≈ 30 Hz that the step resolves (see :func:`spin_mode_radius`).
At standstill the deflection form turns the tyre into a spring, so a parked car does not creep;
a damping term blended in below ``v_low`` (Pacejka's low-speed correction) damps that spring.

Parameters are set per axle (:meth:`TyreParams.for_axle`) so that the cornering stiffness of one
wheel at the axle's static load is half the axle's c_f or c_r: the plant then agrees with the
paper's linear model in the linear range, and saturates at μ F_z beyond it.
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass, fields

import numba
import numpy as np

from testbed.plant.base import TYRE_MODES, TyreMode

__all__ = [
    "N_PARAMS",
    "TYRE_MODES",
    "TyreMode",
    "TyreParams",
    "combined_forces",
    "low_speed_weight",
    "param_array",
    "relax",
    "spin_mode_radius",
    "steady_slip",
    "transient_slip_step",
    "tyre_step",
    "wheel_forces",
    "wheel_step",
]


# Column order of a parameter row (see TyreParams).
N_PARAMS = 17


@dataclass(frozen=True)
class TyreParams:
    """Magic Formula parameters of one tyre (one axle's wheels share a set).

    Attributes:
        fz0: nominal load F_z0 [N] (the axle's static wheel load).
        p_ky1: cornering stiffness scale: K_y(F_z0) = p_ky1 F_z0 sin(2 atan(1 / p_ky2)) [1/rad].
        p_ky2: load (in F_z0) at which the cornering stiffness peaks [-].
        mu: peak friction coefficient at F_z0 [-].
        p_dy2: load sensitivity of friction: μ(F_z) = μ (1 + p_dy2 dF_z) [-].
        c_y: lateral shape factor C [-].
        e_y: lateral curvature factor E (≤ 1) [-].
        p_kx: longitudinal slip stiffness per load, K_x = p_kx F_z [-].
        c_x: longitudinal shape factor [-].
        e_x: longitudinal curvature factor (≤ 1) [-].
        r_bx1, r_bx2: combined-slip weighting of F_x by α [-].
        r_by1, r_by2: combined-slip weighting of F_y by κ [-].
        sigma_alpha: lateral relaxation length [m].
        sigma_kappa: longitudinal relaxation length [m].
        v_low: speed below which the low-speed damping is blended in [m/s].
    """

    fz0: float
    p_ky1: float
    p_ky2: float = 2.0
    mu: float = 0.9
    p_dy2: float = -0.05
    c_y: float = 1.3
    e_y: float = -0.5
    p_kx: float = 15.0
    c_x: float = 1.65
    e_x: float = 0.0
    r_bx1: float = 12.0
    r_bx2: float = 10.0
    r_by1: float = 6.5
    r_by2: float = 4.2
    sigma_alpha: float = 0.4
    sigma_kappa: float = 0.15
    v_low: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, int | float) and math.isfinite(value)):
                raise ValueError(f"tyre.{f.name}: must be a finite number, got {value!r}")
        for name in ("fz0", "p_ky1", "p_ky2", "mu", "c_y", "p_kx", "c_x"):
            if getattr(self, name) <= 0:
                raise ValueError(f"tyre.{name}: must be > 0, got {getattr(self, name)}")
        for name in ("sigma_alpha", "sigma_kappa", "v_low"):
            if getattr(self, name) <= 0:
                raise ValueError(f"tyre.{name}: must be > 0 m or m/s, got {getattr(self, name)}")
        for name in ("e_y", "e_x"):
            if getattr(self, name) > 1:
                raise ValueError(f"tyre.{name}: must be <= 1, got {getattr(self, name)}")

    @classmethod
    def for_axle(
        cls, axle_stiffness: float, axle_load: float, mu: float, **kw: float
    ) -> TyreParams:
        """Parameters whose two wheels together have ``axle_stiffness`` at ``axle_load``.

        Args:
            axle_stiffness: the axle's cornering stiffness (c_f or c_r) [N/rad].
            axle_load: the axle's static normal load [N].
            mu: friction coefficient [-].
            **kw: overrides of the other parameters.
        """
        fz0 = axle_load / 2
        p_ky2 = kw.pop("p_ky2", cls.p_ky2)
        p_ky1 = (axle_stiffness / 2) / (fz0 * math.sin(2 * math.atan(1 / p_ky2)))
        return cls(fz0=fz0, p_ky1=p_ky1, p_ky2=p_ky2, mu=mu, **kw)

    def cornering_stiffness(self, fz: float | np.ndarray) -> float | np.ndarray:
        """Cornering stiffness of one wheel K_y(F_z) [N/rad]."""
        return (
            self.p_ky1 * self.fz0 * np.sin(2 * np.arctan(np.asarray(fz) / (self.p_ky2 * self.fz0)))
        )

    def row(self) -> np.ndarray:
        """The parameters as one (N_PARAMS,) row of the kernels' parameter array."""
        return np.array(astuple(self), dtype=float)


def param_array(per_wheel: list[TyreParams]) -> np.ndarray:
    """Stack parameter sets into the kernels' (n, N_PARAMS) array."""
    return np.stack([p.row() for p in per_wheel])


_FZ_MIN = 1.0  # [N] below this the wheel is airborne and makes no force


@numba.njit(cache=True)
def wheel_forces(a: float, k: float, z: float, p: np.ndarray) -> tuple[float, float]:
    """One wheel's steady-state forces (F_x, F_y) [N]: see :func:`combined_forces`.

    Args:
        a: slip angle [rad].
        k: longitudinal slip [-].
        z: normal load [N].
        p: (N_PARAMS,) parameter row.
    """
    if not z > _FZ_MIN:
        return 0.0, 0.0
    fz0, ky1, ky2, mu0, dy2 = p[0], p[1], p[2], p[3], p[4]
    cy, ey, kx1, cx, ex = p[5], p[6], p[7], p[8], p[9]
    rbx1, rbx2, rby1, rby2 = p[10], p[11], p[12], p[13]
    mu = max(mu0 * (1.0 + dy2 * (z - fz0) / fz0), 0.05 * mu0)
    d = mu * z
    # Pure lateral slip.
    ky = ky1 * fz0 * math.sin(2.0 * math.atan(z / (ky2 * fz0)))
    bay = ky / (cy * d) * a
    fy0 = d * math.sin(cy * math.atan(bay - ey * (bay - math.atan(bay))))
    # Pure longitudinal slip.
    bkx = kx1 * z / (cx * d) * k
    fx0 = d * math.sin(cx * math.atan(bkx - ex * (bkx - math.atan(bkx))))
    # Combined slip: each force is weighted down by the other direction's slip.
    fx = math.cos(math.atan(rbx1 * math.cos(math.atan(rbx2 * k)) * a)) * fx0
    fy = math.cos(math.atan(rby1 * math.cos(math.atan(rby2 * a)) * k)) * fy0
    # The weighting functions alone can let the resultant exceed the grip available at
    # moderate combined slip; the friction circle caps it.
    total = math.sqrt(fx * fx + fy * fy)
    if total > d:
        return fx * d / total, fy * d / total
    return fx, fy


@numba.njit(cache=True)
def combined_forces(
    alpha: np.ndarray, kappa: np.ndarray, fz: np.ndarray, p: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state Magic Formula forces with combined slip and load sensitivity.

    The resultant is limited to μ(F_z) F_z (friction circle); an unloaded wheel makes no force.

    Args:
        alpha: (n,) slip angles [rad].
        kappa: (n,) longitudinal slips [-].
        fz: (n,) normal loads [N].
        p: (n, N_PARAMS) parameter rows (:func:`param_array`).

    Returns:
        (fx, fy): (n,) longitudinal and lateral forces in the wheel frame [N].
    """
    n = alpha.shape[0]
    fx = np.zeros(n)
    fy = np.zeros(n)
    for i in range(n):
        fx[i], fy[i] = wheel_forces(alpha[i], kappa[i], fz[i], p[i])
    return fx, fy


@numba.njit(cache=True)
def low_speed_weight(v_x: float, v_low: float) -> float:
    """Blending weight of the low-speed damping: 1 at rest, 0 from ``v_low`` on (raised cosine)."""
    s = abs(v_x)
    if s >= v_low:
        return 0.0
    return 0.5 * (1.0 + math.cos(math.pi * s / v_low))


@numba.njit(cache=True)
def transient_slip_step(
    slip: np.ndarray, v_s: np.ndarray, v_x: np.ndarray, sigma: np.ndarray, dt: float
) -> None:
    """Advance the transient slips ``σ ds/dt + |v_x| s = −v_s`` by one step, in place.

    Backward Euler in the decay term, so the update is stable for any speed and step; the
    forcing uses the current slip velocity, which with the wheel integrated afterwards makes the
    wheel-spin/slip pair a symplectic-Euler oscillator (stable while its frequency times the step
    is below 2, see :func:`spin_mode_radius`).

    Args:
        slip: (n,) κ' or α' [-] / [rad], updated in place.
        v_s: (n,) slip velocity v_sx or v_sy [m/s].
        v_x: (n,) longitudinal speed of the contact point [m/s].
        sigma: (n,) relaxation lengths [m].
        dt: step [s].
    """
    for i in range(slip.shape[0]):
        slip[i] = relax(slip[i], v_s[i], v_x[i], sigma[i], dt)


@numba.njit(cache=True)
def relax(slip: float, v_s: float, v_x: float, sigma: float, dt: float) -> float:
    """One wheel's transient-slip step (see :func:`transient_slip_step`)."""
    return (slip - dt * v_s / sigma) / (1.0 + dt * abs(v_x) / sigma)


@numba.njit(cache=True)
def wheel_step(
    kappa_t: float,
    alpha_t: float,
    v_x: float,
    v_y: float,
    omega: float,
    radius: float,
    fz: float,
    p: np.ndarray,
    damp_x: float,
    damp_y: float,
    dt: float,
) -> tuple[float, float, float, float]:
    """One wheel's physics step: see :func:`tyre_step`.

    Returns:
        (κ', α', F_x, F_y): the advanced transient slips and the forces [N].
    """
    v_sx = v_x - omega * radius
    kappa_t = relax(kappa_t, v_sx, v_x, p[15], dt)
    alpha_t = relax(alpha_t, v_y, v_x, p[14], dt)
    kappa, alpha = kappa_t, alpha_t
    w = low_speed_weight(v_x, p[16])
    if w > 0.0:
        # The damping force expressed as an extra slip at the nominal stiffnesses.
        fz0 = p[0]
        ky0 = p[1] * fz0 * math.sin(2.0 * math.atan(1.0 / p[2]))
        kx0 = p[7] * fz0
        kappa -= w * damp_x * v_sx / kx0
        alpha -= w * damp_y * v_y / ky0
    fx, fy = wheel_forces(alpha, kappa, fz, p)
    return kappa_t, alpha_t, fx, fy


@numba.njit(cache=True)
def tyre_step(
    kappa_t: np.ndarray,
    alpha_t: np.ndarray,
    v_x: np.ndarray,
    v_y: np.ndarray,
    omega: np.ndarray,
    radius: float,
    fz: np.ndarray,
    p: np.ndarray,
    damping: np.ndarray,
    dt: float,
) -> tuple[np.ndarray, np.ndarray]:
    """One physics step of the tyres: transient slips, low-speed damping, forces.

    The transient slips advance as in :func:`transient_slip_step`; below ``v_low`` a damping
    force on the slip velocities is blended in (as an extra slip, so it saturates with the rest).

    Args:
        kappa_t: (n,) transient longitudinal slips κ' [-], advanced in place.
        alpha_t: (n,) transient slip angles α' [rad], advanced in place.
        v_x: (n,) contact-point velocity along the wheel heading [m/s].
        v_y: (n,) contact-point velocity across it, positive left [m/s].
        omega: (n,) wheel spin rates [rad/s], positive rolling forward.
        radius: rolling radius R [m].
        fz: (n,) normal loads [N].
        p: (n, N_PARAMS) parameter rows.
        damping: (n, 2) low-speed damping [N s/m], longitudinal and lateral.
        dt: step [s].

    Returns:
        (fx, fy): (n,) forces in the wheel frame [N].
    """
    n = v_x.shape[0]
    fx = np.zeros(n)
    fy = np.zeros(n)
    for i in range(n):
        kappa_t[i], alpha_t[i], fx[i], fy[i] = wheel_step(
            kappa_t[i], alpha_t[i], v_x[i], v_y[i], omega[i], radius, fz[i], p[i],
            damping[i, 0], damping[i, 1], dt,
        )  # fmt: skip
    return fx, fy


def steady_slip(
    v_x: np.ndarray, v_y: np.ndarray, omega: np.ndarray, radius: float
) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state slips (κ, α) of a rolling wheel, for checks away from standstill.

    Args:
        v_x: (n,) contact-point velocity along the wheel heading [m/s], |v_x| > 0.
        v_y: (n,) contact-point velocity across the wheel, positive left [m/s].
        omega: (n,) spin [rad/s].
        radius: rolling radius [m].

    Returns:
        (kappa, alpha): (n,) [-], [rad].
    """
    v_x = np.asarray(v_x, dtype=float)
    speed = np.abs(v_x)
    return -(v_x - np.asarray(omega) * radius) / speed, -np.arctan(np.asarray(v_y) / speed)


def spin_mode_radius(
    speed: float,
    slip_stiffness: float,
    radius: float,
    inertia: float,
    sigma: float | None,
    dt: float,
    damping: float = 0.0,
    v_low: float = 1.0,
) -> float:
    """Spectral radius of one wheel's linearised spin/slip update at step ``dt``.

    With ``sigma`` the scheme of :func:`transient_slip_step` followed by an explicit update of the
    spin, as in the plant; with ``sigma=None`` the steady-slip model κ = −v_sx/|v| with an
    explicit spin update. Below 1 the step is stable.

    Args:
        speed: wheel-centre speed [m/s], > 0 when ``sigma`` is None.
        slip_stiffness: K_x of the wheel [N].
        radius: rolling radius [m].
        inertia: spin inertia [kg m^2].
        sigma: longitudinal relaxation length [m], or None.
        dt: step [s].
        damping: low-speed damping of the longitudinal slip velocity [N s/m].
        v_low: speed up to which the damping is blended in [m/s].
    """
    k, r = slip_stiffness, radius
    if sigma is None:
        # ω⁺ = ω − dt R F / I with F = K (ω R − v) / v: one state.
        return abs(1.0 - dt * k * r * r / (inertia * speed))
    # State (κ', ω): κ'⁺ = g (κ' + dt R ω / σ), F = K κ'⁺ + w c R ω, ω⁺ = ω − dt R F / I.
    g = 1.0 / (1.0 + dt * speed / sigma)
    wc = low_speed_weight(speed, v_low) * damping
    a = np.array(
        [
            [g, g * dt * r / sigma],
            [-dt * r * k * g / inertia, 1.0 - dt * r * (k * g * dt * r / sigma + wc * r) / inertia],
        ]
    )
    return float(np.max(np.abs(np.linalg.eigvals(a))))
