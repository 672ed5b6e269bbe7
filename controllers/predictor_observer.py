"""The predictor-observer controllers: the paper's proposed one and González et al. 2019.

Both estimate Artstein's reduced state (eq. ``z_def``)

    Z(k) = x(k) + Φ_k(h1) + Φ_k(h2) + Ψ_k,
    Φ_k(h) = ½ Σ_{i=0}^{h-1} A^{-i-1} B u(k-h+i),   Ψ_k = ½ Σ_j Σ_{i=0}^{h_j-1} A^{-i-1} P ρ(k+i),

which for a constant input delay h1 = h2 = h equals A^{-h} x(k+h): the state at the moment the
command computed now reaches the actuator, scaled back by A^{-h}. The term Ψ_k carries the
planned path curvature ρ (known to the cloud in advance) the same way the Φ terms carry the
inputs; with ρ = 0 everything is the paper's equations. The observer (eq. ``z_pre_dyn`` with
C = I) is

    Ẑ(k+1) = A Ẑ(k) + F u(k) + G_ρ(k) + L (Z̄(k) − Ẑ(k)),   F = S B,  S = ½ (A^{-h1} + A^{-h2}),
    G_ρ(k) = ½ Σ_j A^{-h_j} P ρ(k + h_j),

where Z̄(k) = A^{d} y(k) + [inputs and curvature over the last d steps] + Φ + Ψ is the prediction
of Z(k) from the measurement y(k) = x(k − d), d = d_k^O known from the packet's stamp. The
proposed controller knows the input delay only by its bounds, so the inputs that acted over the
last d steps are estimated by averaging the two bounds (Ω̄, eq. ``omega_est``). González et al.
use the exact Ω from the inputs actually applied, which only a simulator can hand them: their
controller takes that input explicitly as an oracle (:meth:`Controller.attach_oracle`).

Control law: u(k) = K S⁻¹ Ẑ(k) (the default, ``law="s-inverse"``): S⁻¹ Ẑ is the predicted state
at the actuation instant, and A + F K S⁻¹ = S (A + B K) S⁻¹ has the eigenvalues of A + B K.
Read literally, the paper's u = K Ẑ (``law="literal"``) is unstable with the paper's gains
(an eigenvalue of modulus ≈ 9.6 for Table 1/2); it is kept to demonstrate that pitfall.

Everything but y and the input history depends only on d, so one matrix per d ∈ [0, h2^O]
is precomputed for each term: a control step is a handful of small matrix-vector products.

Lost packets: the freshest held packet grows older, and d can exceed h2^O. Such a packet is
outside the range the gains were designed and certified for, so the observer does not correct
with it: it runs open loop on its model (Ẑ(k+1) = A Ẑ + F u + G_ρ) until a packet within the
bound arrives. The observer is initialised from the first usable packet (Ẑ := Z̄), not from
zero, so that no transient of A − L (whose slowest mode is ≈ 0.995 per step for Table 2) has to
decay first; until then the command is 0.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from controllers.base import Controller, DelayBounds, LinearModelData, gain_row

ControlLaw = Literal["s-inverse", "literal"]


class PredictorObserver(Controller):
    """The proposed predictor-observer controller: output delay measured, input delay bounded.

    Args:
        model: the nominal discrete model (A, B, P).
        K: (1, n) state-feedback gain.
        L: (n, n) observer gain.
        output_bounds: [h1^O, h2^O] [steps].
        input_bounds: [h1^I, h2^I] [steps].
        law: ``s-inverse`` (u = K S⁻¹ Ẑ) or ``literal`` (u = K Ẑ, unstable; for demonstration).
        u_max: steering saturation [rad] applied to the command (None: unsaturated).
    """

    name = "proposed"

    def __init__(
        self,
        model: LinearModelData,
        K: np.ndarray,
        L: np.ndarray,
        output_bounds: DelayBounds,
        input_bounds: DelayBounds,
        law: ControlLaw = "s-inverse",
        u_max: float | None = None,
    ) -> None:
        n = model.n
        super().__init__(n)
        if law not in ("s-inverse", "literal"):
            raise ValueError(f"law: must be 's-inverse' or 'literal', got {law!r}")
        l_gain = np.array(L, dtype=float)
        if l_gain.shape != (n, n) or not np.all(np.isfinite(l_gain)):
            raise ValueError(f"L: must be a finite ({n}, {n}) matrix, got shape {l_gain.shape}")
        if u_max is not None and not (np.isfinite(u_max) and u_max > 0):
            raise ValueError(f"u_max: must be > 0 rad or None, got {u_max!r}")
        self.model = model
        self.K = gain_row(K, n)
        self.L = l_gain
        self.output_bounds = output_bounds
        self.input_bounds = input_bounds
        self.law = law
        self.u_max = u_max
        self._oracle: np.ndarray | None = None
        self._precompute()

    def _precompute(self) -> None:
        a, b, p, n = self.model.A, self.model.B, self.model.P, self.model.n
        h = (self.input_bounds.low, self.input_bounds.high)
        d_max = self.output_bounds.high
        a_inv = np.linalg.inv(a)
        a_pow = [np.linalg.matrix_power(a, i) for i in range(d_max + max(h) + 2)]
        a_neg = [np.linalg.matrix_power(a_inv, i) for i in range(max(h) + 2)]
        self.S = 0.5 * (a_neg[h[0]] + a_neg[h[1]])
        self.S_inv = np.linalg.inv(self.S)
        self.F = self.S @ b
        self.KS = self.K @ self.S_inv if self.law == "s-inverse" else self.K.copy()
        self._g_rho = 0.5 * np.column_stack([a_neg[h[0]] @ p, a_neg[h[1]] @ p])
        # History windows, oldest first: u(k-M) … u(k-1) and ρ(k-D) … ρ(k+h2).
        m_hist = d_max + h[1]
        self._m = max(m_hist, 1)
        self._r_len = d_max + h[1] + 1
        m_len, r_len = self._m, self._r_len

        def u_col(m: int) -> int:  # column of u(k - m) in the input window
            return m_len - m

        phi = np.zeros((n, m_len))
        for hj in h:
            for m in range(1, hj + 1):
                phi[:, u_col(m)] += 0.5 * (a_neg[hj - m + 1] @ b)
        psi = np.zeros((n, r_len))
        for hj in h:
            for i in range(hj):
                psi[:, d_max + i] += 0.5 * (a_neg[i + 1] @ p)

        self._a_d = np.empty((d_max + 1, n, n))
        self._w_u = np.empty((d_max + 1, n, m_len))
        self._w_a = np.zeros((d_max + 1, n, m_len))
        self._w_r = np.empty((d_max + 1, n, r_len))
        for d in range(d_max + 1):
            w_u = phi.copy()
            w_r = psi.copy()
            for q in range(1, d + 1):  # x(k) from x(k-d): curvature over the last d steps
                w_r[:, d_max - q] += a_pow[q - 1] @ p
            if self.needs_oracle:
                for m in range(1, d + 1):  # Ω: the inputs actually applied at k-m
                    self._w_a[d, :, u_col(m)] = a_pow[m - 1] @ b
            else:
                for hj in h:  # Ω̄: the inputs applied if the delay were h1, or h2
                    for m in range(hj + 1, d + hj + 1):
                        w_u[:, u_col(m)] += 0.5 * (a_pow[m - hj - 1] @ b)
            self._a_d[d] = a_pow[d]
            self._w_u[d] = w_u
            self._w_r[d] = w_r
        # The observer only ever needs L Z̄: premultiply once.
        self._la_d = self.L @ self._a_d
        self._lw_u = self.L @ self._w_u
        self._lw_a = self.L @ self._w_a
        self._lw_r = self.L @ self._w_r
        self._a_minus_l = a - self.L

    def reset(self, n_steps: int, curvature: np.ndarray | None = None) -> None:
        """Clear the observer and the input history for a run of ``n_steps`` steps."""
        super().reset(n_steps, curvature)
        d_max, h2 = self.output_bounds.high, self.input_bounds.high
        self._u_pad = np.zeros(self._m + n_steps)
        self._ua_pad = np.zeros(self._m + n_steps)
        # Before the start the road is taken as it begins; past the end, as it ends.
        self._rho_pad = np.concatenate(
            [
                np.full(d_max, self._curvature[0]),
                self._curvature,
                np.full(h2 + 1, self._curvature[-1]),
            ]
        )
        rho_ahead = np.concatenate([self._curvature, np.full(h2 + 1, self._curvature[-1])])
        lo, hi = self.input_bounds.low, self.input_bounds.high
        self._g = (
            np.column_stack([rho_ahead[lo : lo + n_steps], rho_ahead[hi : hi + n_steps]])
            @ self._g_rho.T
        )
        self._z = np.zeros(self.n_states)
        self._initialised = False

    def _zbar(self, d: int, y: np.ndarray, k: int) -> np.ndarray:
        """Z̄(k): the prediction of Z(k) from y = x(k - d)."""
        u_win = self._u_pad[k : k + self._m]
        r_win = self._rho_pad[k : k + self._r_len]
        z = self._a_d[d] @ y + self._w_u[d] @ u_win + self._w_r[d] @ r_win
        if self.needs_oracle:
            z += self._w_a[d] @ self._ua_pad[k : k + self._m]
        return z

    def step(self, k: int, y: np.ndarray, stamp: int) -> float:
        """u(k) from the freshest packet; updates Ẑ(k) → Ẑ(k+1)."""
        d = k - stamp if stamp >= 0 else -1
        self.output_delay = d
        m = self._m
        if self.needs_oracle and k >= 1:
            self._ua_pad[m + k - 1] = self._oracle[k - 1]  # type: ignore[index]
        usable = 0 <= d <= self.output_bounds.high
        if usable and not self._initialised:
            self._z = self._zbar(d, y, k)
            self._initialised = True
        if not self._initialised:
            return 0.0
        z = self._z
        u = float(self.KS @ z)
        if self.u_max is not None:
            u = min(max(u, -self.u_max), self.u_max)
        self.prediction = self.S_inv @ z
        if usable:
            z_next = (
                self._a_minus_l @ z
                + self._la_d[d] @ y
                + self._lw_u[d] @ self._u_pad[k : k + m]
                + self._lw_r[d] @ self._rho_pad[k : k + self._r_len]
            )
            if self.needs_oracle:
                z_next += self._lw_a[d] @ self._ua_pad[k : k + m]
        else:
            z_next = self.model.A @ z
        z_next += self.F * u + self._g[k]
        self._z = z_next
        self._u_pad[m + k] = u
        return u


class GonzalezController(PredictorObserver):
    """González et al. 2019: the same predictor-observer with the exact Ω.

    It needs the inputs actually applied at the actuator over the last d^O steps, i.e. the
    true input delays: the loop hands them over through :meth:`attach_oracle`.
    """

    name = "gonzalez"
    needs_oracle = True

    def attach_oracle(self, applied_inputs: np.ndarray) -> None:
        """The array of applied inputs by step; entry k-1 must be set before step k."""
        self._oracle = applied_inputs

    def step(self, k: int, y: np.ndarray, stamp: int) -> float:
        """As the proposed controller, with Ω from the oracle."""
        if self._oracle is None:
            raise RuntimeError("gonzalez: attach_oracle(applied_inputs) must be called first")
        return super().step(k, y, stamp)
