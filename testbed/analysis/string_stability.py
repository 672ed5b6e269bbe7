"""String stability of the cloud CACC, from its transfer function (docs/platoon.md).

For a homogeneous platoon of :class:`controllers.cacc.CACC` followers on the point-mass model
with actuator lag (:func:`testbed.plant.longitudinal.point_mass_matrices`), with constant
delays of d^O steps on the uplink and d^I on the downlink, the loop of follower i is linear and
time invariant; its position answers its predecessor's through

    Γ(z) = z^{−d} F(z) (k_p G_x + k_d G_v + G_a) / (1 + z^{−d} F(z) (k_p (G_x + h G_v)
           + k_d (G_v + h G_a))),          d = d^O + d^I,

with G_x, G_v, G_a the discrete transfer functions from the held command to position, speed
and acceleration, and F(z) = (1 − α) / (1 − α z^{−1}), α = exp(−T_c/h), the controller's
filter. The gap errors then obey e_{i+1}(z) = Γ(z) e_i(z) (every term of e_i is a function of
the predecessor's motion through Γ), so the string is stable in the ℓ2 sense when the loop is
stable and ‖Γ(e^{jωT_c})‖∞ ≤ 1. With equal constant delays on every vehicle, the cloud's and
the radar's gap are the same signal (both delayed by d^O), so this Γ holds for both.

:func:`gamma_peak` sweeps ω over (0, π/T_c]; :func:`min_time_gap` bisects the smallest h that
keeps the loop stable and the peak ≤ 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from testbed.plant.longitudinal import point_mass_matrices

__all__ = ["CaccLoop", "gamma", "gamma_peak", "loop_stable", "min_time_gap"]


@dataclass(frozen=True)
class CaccLoop:
    """One CACC follower's loop, as the transfer function sees it.

    Attributes:
        dt: T_c [s].
        time_constant: τ, the actuator lag [s].
        kp: k_p [1/s^2].
        kd: k_d [1/s].
        delay: d = d^O + d^I, the loop's total delay [steps].
    """

    dt: float
    time_constant: float
    kp: float = 0.2
    kd: float = 0.7
    delay: int = 0

    def parts(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """G_x, G_v, G_a at the points ``z`` (complex)."""
        d, nx, nv, na = self.polynomials()
        den = np.polyval(d, z)
        return np.polyval(nx, z) / den, np.polyval(nv, z) / den, np.polyval(na, z) / den

    def polynomials(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(D, N_x, N_v, N_a): G_q = N_q / D as polynomials in z (highest power first)."""
        phi, gam = point_mass_matrices(self.time_constant, self.dt)
        d = np.poly(phi)
        nums = []
        for q in range(3):
            c = np.zeros(3)
            c[q] = 1.0
            # The matrix determinant lemma: det(zI − Φ + Γc) = D(z) (1 + c (zI − Φ)^{-1} Γ).
            nums.append(np.poly(phi - np.outer(gam, c)) - d)
        return d, nums[0], nums[1], nums[2]


def gamma(loop: CaccLoop, h: float, omega: np.ndarray) -> np.ndarray:
    """Γ(e^{jωT_c}) of time gap ``h`` [s] at the angular frequencies ``omega`` [rad/s]."""
    z = np.exp(1j * np.asarray(omega, dtype=float) * loop.dt)
    gx, gv, ga = loop.parts(z)
    alpha = math.exp(-loop.dt / h)
    f = (1.0 - alpha) / (1.0 - alpha / z)
    lag = z ** (-loop.delay)
    num = lag * f * (loop.kp * gx + loop.kd * gv + ga)
    den = 1.0 + lag * f * (loop.kp * (gx + h * gv) + loop.kd * (gv + h * ga))
    return num / den


def loop_stable(loop: CaccLoop, h: float) -> bool:
    """Whether the follower's loop is asymptotically stable at time gap ``h``."""
    d, nx, nv, na = loop.polynomials()
    alpha = math.exp(-loop.dt / h)
    feedback = loop.kp * (nx + h * nv) + loop.kd * (nv + h * na)
    left = np.polymul(np.polymul(np.r_[1.0, np.zeros(loop.delay)], [1.0, -alpha]), d)
    right = (1.0 - alpha) * np.polymul([1.0, 0.0], feedback)
    char = np.polyadd(left, right)
    return bool(np.max(np.abs(np.roots(char))) < 1.0 - 1e-9)


def _omegas(dt: float, n: int = 4000) -> np.ndarray:
    return np.logspace(-4, math.log10(math.pi / dt), n)


def gamma_peak(loop: CaccLoop, h: float, n: int = 4000) -> tuple[float, float]:
    """(‖Γ‖∞ on a log grid of ω ∈ [1e-4, π/T_c] rad/s, the ω [rad/s] it is at)."""
    omega = _omegas(loop.dt, n)
    mag = np.abs(gamma(loop, h, omega))
    j = int(np.argmax(mag))
    return float(mag[j]), float(omega[j])


def min_time_gap(loop: CaccLoop, h_max: float = 10.0, tol: float = 1e-4) -> float:
    """The smallest time gap h [s] with a stable loop and ‖Γ‖∞ ≤ 1, by bisection.

    Raises:
        ValueError: not even ``h_max`` is string stable.
    """

    def ok(h: float) -> bool:
        return loop_stable(loop, h) and gamma_peak(loop, h)[0] <= 1.0 + 1e-9

    if not ok(h_max):
        raise ValueError(f"h_max: not string stable at h = {h_max} s")
    low, high = 1e-3, h_max
    if ok(low):
        return low
    while high - low > tol:
        mid = 0.5 * (low + high)
        low, high = (low, mid) if ok(mid) else (mid, high)
    return high
