"""The paper's linear lateral model (eqs. lat_sys_dynamic … lat_mtx_def_3).

State x = [β, r, ψ_L, y_L] [rad, rad/s, rad, m]: side-slip angle, yaw rate, heading relative to
the path, lateral offset of the preview point (``l_s`` ahead of the CG) from the path. Input δ
[rad]: front-wheel steering angle, positive to the left. Disturbance ρ [1/m]: path curvature.

The field test's 3-state model x = [r, ψ_L, y_L] deletes β's row and column.

Discretisation is a zero-order hold on [δ, ρ] at the control period T_c.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.linalg import expm

from testbed.params import LateralParams

__all__ = [
    "STATE_NAMES_3",
    "STATE_NAMES_4",
    "LateralModel",
    "StateCount",
    "continuous_matrices",
    "zoh",
]

STATE_NAMES_4 = ("beta", "r", "psi_L", "y_L")
STATE_NAMES_3 = ("r", "psi_L", "y_L")
StateCount = Literal[3, 4]


def continuous_matrices(
    p: LateralParams, v: float | None = None, n_states: StateCount = 4
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous-time A_c (n, n), B_c (n,), P_rc (n,) of the lateral model at speed ``v``.

    Args:
        p: the vehicle's lateral parameters.
        v: longitudinal speed [m/s]; ``p.v`` when None.
        n_states: 4 for [β, r, ψ_L, y_L]; 3 drops β (the field test's model).
    """
    v = p.v if v is None else float(v)
    if not np.isfinite(v) or v <= 0:
        raise ValueError(f"v: must be a finite speed > 0 m/s, got {v!r}")
    if n_states not in (3, 4):
        raise ValueError(f"n_states: must be 3 or 4, got {n_states!r}")
    cf, cr, lf, lr, m, iz, ls = p.c_f, p.c_r, p.l_f, p.l_r, p.m, p.I_z, p.l_s
    a = np.array(
        [
            [-(cf + cr) / (m * v), -1.0 + (cr * lr - cf * lf) / (m * v**2), 0.0, 0.0],
            [(cr * lr - cf * lf) / iz, -(cf * lf**2 + cr * lr**2) / (v * iz), 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [v, ls, v, 0.0],
        ]
    )
    b = np.array([cf / (m * v), cf * lf / iz, 0.0, 0.0])
    pr = np.array([0.0, 0.0, -v, -v * ls])
    if n_states == 3:
        a, b, pr = a[1:, 1:], b[1:], pr[1:]
    return a, b, pr


def zoh(a_c: np.ndarray, b_c: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation: returns A = e^{A_c dt}, B = ∫ e^{A_c s} ds B_c."""
    n = a_c.shape[0]
    b_c = np.atleast_2d(b_c.T).T if b_c.ndim == 1 else b_c
    m = b_c.shape[1]
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = a_c
    aug[:n, n:] = b_c
    aug = aug * dt
    # expm is deterministic: the same matrix gives the same result, so a fleet of one vehicle
    # set builds its models from one exponential (each caller gets its own copy).
    key = (aug.shape, aug.tobytes())
    e = _ZOH_CACHE.get(key)
    if e is None:
        e = expm(aug)
        if len(_ZOH_CACHE) >= _ZOH_CACHE_SIZE:
            _ZOH_CACHE.clear()
        _ZOH_CACHE[key] = e
    e = e.copy()  # views of the caller's own copy, laid out as expm's result
    return e[:n, :n], e[:n, n:]


_ZOH_CACHE: dict[tuple[tuple[int, ...], bytes], np.ndarray] = {}
_ZOH_CACHE_SIZE = 256


@dataclass(frozen=True)
class LateralModel:
    """The discrete lateral model x(k+1) = A x(k) + B δ(k) + P ρ(k).

    Attributes:
        A: (n, n) state matrix.
        B: (n,) steering input vector [per rad].
        P: (n,) curvature input vector [per 1/m].
        dt: control period T_c [s].
        v: speed the model was built for [m/s].
        state_names: names of the n states.
    """

    A: np.ndarray
    B: np.ndarray
    P: np.ndarray
    dt: float
    v: float
    state_names: tuple[str, ...]

    def __post_init__(self) -> None:
        n = self.A.shape[0]
        if self.A.shape != (n, n) or self.B.shape != (n,) or self.P.shape != (n,):
            raise ValueError(
                f"A, B, P: shapes must be (n, n), (n,), (n,); got "
                f"{self.A.shape}, {self.B.shape}, {self.P.shape}"
            )
        if len(self.state_names) != n:
            raise ValueError(f"state_names: must name {n} states, got {self.state_names}")
        if not self.dt > 0:
            raise ValueError(f"dt: must be > 0 s, got {self.dt}")
        for arr in (self.A, self.B, self.P):
            arr.setflags(write=False)

    @property
    def n_states(self) -> int:
        """Number of states n."""
        return self.A.shape[0]

    @property
    def state_indices(self) -> tuple[int, ...]:
        """Indices of this model's states within the full [β, r, ψ_L, y_L] vector."""
        return tuple(STATE_NAMES_4.index(s) for s in self.state_names)

    @classmethod
    def from_params(
        cls,
        p: LateralParams,
        dt: float = 0.05,
        v: float | None = None,
        n_states: StateCount = 4,
    ) -> LateralModel:
        """Discretise the paper's model for a parameter set.

        Args:
            p: lateral parameters (Table 1 or Table 4).
            dt: control period T_c [s].
            v: speed [m/s]; ``p.v`` when None.
            n_states: 4 or 3 (3 drops β, as in the field test).
        """
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: must be a finite period > 0 s, got {dt!r}")
        a_c, b_c, p_c = continuous_matrices(p, v, n_states)
        a, bp = zoh(a_c, np.column_stack([b_c, p_c]), dt)
        names = STATE_NAMES_4 if n_states == 4 else STATE_NAMES_3
        return cls(
            A=a,
            B=bp[:, 0].copy(),
            P=bp[:, 1].copy(),
            dt=float(dt),
            v=float(p.v if v is None else v),
            state_names=names,
        )

    def simulate(self, x0: np.ndarray, u: np.ndarray, rho: np.ndarray | None = None) -> np.ndarray:
        """Open-loop response: states (len(u) + 1, n) from x0 under inputs u and curvature rho."""
        n_steps = len(u)
        rho = np.zeros(n_steps) if rho is None else rho
        x = np.empty((n_steps + 1, self.n_states))
        x[0] = x0
        for k in range(n_steps):
            x[k + 1] = self.A @ x[k] + self.B * u[k] + self.P * rho[k]
        return x
