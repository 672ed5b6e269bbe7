"""LQR on the delayed measurement: the paper's delay-naive comparison controller.

u(k) = K y(k), where y(k) = x(k − d_k^O) is the freshest delivered measurement. The gain comes
from a table (the paper's Table 2 / Table 6) or from Q, R through the discrete Riccati equation.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_discrete_are

from controllers.base import Controller, ControllerSetup, LinearModelData, gain_row

__all__ = ["LQRController", "dlqr_gain"]


def dlqr_gain(model: LinearModelData, q: np.ndarray, r: float) -> np.ndarray:
    """The discrete LQR gain K (n,) for u = K x (note the sign: u = −K_std x).

    Args:
        model: the discrete model.
        q: (n,) diagonal or (n, n) state weight, positive semi-definite.
        r: input weight > 0.
    """
    n = model.n
    q = np.diag(q) if np.ndim(q) == 1 else np.asarray(q, dtype=float)
    if q.shape != (n, n) or not np.all(np.isfinite(q)):
        raise ValueError(f"Q: must be (n,) or (n, n) with n={n}, finite; got shape {q.shape}")
    if np.min(np.linalg.eigvalsh((q + q.T) / 2)) < -1e-12:
        raise ValueError("Q: must be positive semi-definite")
    if not (np.isfinite(r) and r > 0):
        raise ValueError(f"R: must be a finite number > 0, got {r!r}")
    b = model.B.reshape(n, 1)
    x = solve_discrete_are(model.A, b, q, np.array([[r]]))
    k = np.linalg.solve(np.array([[r]]) + b.T @ x @ b, b.T @ x @ model.A)
    return -k[0]


class LQRController(Controller):
    """State feedback on the delayed measurement, u = K y.

    Args:
        setup: its gain is ``setup.gains.K_lqr``, its saturation ``setup.u_max``.
    """

    name = "lqr"

    def __init__(self, setup: ControllerSetup) -> None:
        self._design(setup.gains.K_lqr, setup.u_max)

    @classmethod
    def from_gain(cls, gain: np.ndarray, u_max: float | None = None) -> LQRController:
        """The LQR of a bare gain.

        Args:
            gain: (1, n) or (n,) gain K.
            u_max: steering saturation [rad] (None: unsaturated).
        """
        return cls._designed(gain, u_max)  # type: ignore[return-value]

    def _design(self, gain: np.ndarray, u_max: float | None) -> None:
        k = np.asarray(gain, dtype=float).reshape(-1)
        super().__init__(k.size)
        self.K = gain_row(gain, k.size)
        self.u_max = u_max

    def step(self, k: int, y: np.ndarray, stamp: int) -> float:
        """u(k) = K y; 0 before the first packet."""
        if stamp < 0:
            self.output_delay = -1
            return 0.0
        self.output_delay = k - stamp
        u = float(self.K @ y)
        if self.u_max is not None:
            u = min(max(u, -self.u_max), self.u_max)
        return u
