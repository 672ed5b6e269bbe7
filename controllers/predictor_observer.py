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

Two formulations compute the same commands in exact arithmetic (derivation:
``docs/predictor-observer-numerics.md``):

- ``formulation="state"``: the observer's state is x̂(k) = Ẑ(k) − Φ − Ψ, the
  estimate of the plant's current state. Since Z̄ − Ẑ = x̄ − x̂ (the Φ and Ψ terms cancel), the
  observer is x̂(k+1) = (A − L) x̂ + L x̄(k) + ½ B (u(k−h1) + u(k−h2)) + P ρ(k), with the same L,
  and the predicted actuation-time state S⁻¹ Ẑ = N⁻¹ [2 A^{h2} x̂ + Σ_j Σ A^{h2−h_j+m−1} B u(k−m)
  + …] with N = A^{h2−h1} + I. Only non-negative powers of A appear (and N⁻¹, whose eigenvalues
  lie in [½, 1) for a model with real non-negative eigenvalues): nothing grows with the delay.
- ``formulation="paper"``: the paper's coordinates Z, with A^{-h}. For a stiff model these
  powers explode (‖A^{-8}‖ ≈ 1.2e11 for the CS55's 3-state model at T_c = 50 ms) and the
  cancellation of the huge Φ terms in Z̄ − Ẑ loses every digit: on the CS55 it diverges from
  d = 13 under constant delays where the state formulation predicts to round-off. It is kept
  to show the difference; ``state`` is the default.

Everything but y and the input history depends only on d, so one matrix per d ∈ [0, h2^O]
is precomputed for each term: a control step is a handful of small matrix-vector products.

The controller as a linear system (public attributes, both formulations; the observer state ξ
is x̂ for ``state`` and Ẑ for ``paper``). With the windows u_w = [u(k−M) … u(k−1)] (oldest
first, M = ``window``), a_w the same window of the inputs actually applied (González only) and
ρ_w = [ρ(k−h2^O) … ρ(k+h2^I)] (``curvature_window`` entries):

    estimate  ξ̄(k)   = E_y[d] y + E_u[d] u_w + E_a[d] a_w + E_ρ[d] ρ_w           (x̄ or Z̄)
    predicted X̂(k)   = Π_ξ ξ + Π_u u_w + Π_ρ ρ_w                           (= S⁻¹ Ẑ, both)
    command   u(k)    = sat(c_ξ ξ + c_u u_w + c_ρ ρ_w)
    observer  ξ(k+1)  = A ξ + L (ξ̄ − ξ) + M_u u_w + m_0 u(k) + M_ρ ρ_w    (d ∈ [0, h2^O])
                      = A ξ + M_u u_w + m_0 u(k) + M_ρ ρ_w                  (otherwise)

with E_y = ``estimate_output``, E_u = ``estimate_inputs``, E_a = ``estimate_applied``,
E_ρ = ``estimate_curvature`` (each indexed by d), Π = ``prediction_state`` / ``_inputs`` /
``_curvature``, c = ``command_state`` / ``_inputs`` / ``_curvature``, M_u = ``model_inputs``,
m_0 = ``model_now``, M_ρ = ``model_curvature``. For ``paper``: M_u = 0, m_0 = F, M_ρ ρ_w = G_ρ.

Lost packets: the freshest held packet grows older, and d can exceed h2^O. Such a packet is
outside the range the gains were designed and certified for, so the observer does not correct
with it: it runs open loop on its model until a packet within the bound arrives. The observer
is initialised from the first usable packet (ξ := ξ̄), not from zero, so that no transient of
A − L (whose slowest mode is ≈ 0.995 per step for Table 2) has to decay first; until then the
command is 0.
"""

from __future__ import annotations

from typing import Literal, get_args

import numpy as np

from controllers.base import Controller, ControllerSetup, DelayBounds, LinearModelData, gain_row

__all__ = [
    "FORMULATIONS",
    "ControlLaw",
    "Formulation",
    "GonzalezController",
    "PredictorObserver",
]

ControlLaw = Literal["s-inverse", "literal"]
Formulation = Literal["paper", "state"]
FORMULATIONS: tuple[str, ...] = get_args(Formulation)


class PredictorObserver(Controller):
    """The proposed predictor-observer controller: output delay measured, input delay bounded.

    Built as ``PredictorObserver(setup, law=..., formulation=...)`` from a
    :class:`~controllers.base.ControllerSetup` (its model, gains K and L, told bounds and
    ``u_max``), or from bare matrices by :meth:`from_gains`, whose arguments are these:

    Args:
        model: the nominal discrete model (A, B, P).
        K: (1, n) state-feedback gain.
        L: (n, n) observer gain.
        output_bounds: [h1^O, h2^O] [steps].
        input_bounds: [h1^I, h2^I] [steps].
        law: ``s-inverse`` (u = K S⁻¹ Ẑ) or ``literal`` (u = K Ẑ, unstable; for demonstration).
        u_max: steering saturation [rad] applied to the command (None: unsaturated).
        formulation: ``state`` (observer on the current state, no A^{-h}; the default) or
            ``paper`` (the paper's Z coordinates, ill conditioned at long delays).

    Attributes:
        formulation: the formulation in use.
        window: M, the length of the command window u(k−M) … u(k−1).
        curvature_window: the length of the curvature window ρ(k−h2^O) … ρ(k+h2^I).
        S_inv: (n, n) S⁻¹ = 2 (A^{h2−h1} + I)⁻¹ A^{h2} (formed without A^{-h} for ``state``).
        KS: (n,) the gain acting on Ẑ (K S⁻¹; K for the literal law).
        S, F: (n, n), (n,) the paper's S and F = S B; ``paper`` formulation only.
        estimate_output, estimate_inputs, estimate_applied, estimate_curvature: (h2^O+1, n, ·)
            the maps of the estimate ξ̄ (module docstring), indexed by d.
        prediction_state, prediction_inputs, prediction_curvature: the maps of X̂ = S⁻¹ Ẑ.
        command_state, command_inputs, command_curvature: the command's rows (before
            saturation).
        model_inputs, model_now, model_curvature: the observer's model terms.
    """

    name = "proposed"

    def __init__(
        self,
        setup: ControllerSetup,
        law: ControlLaw = "s-inverse",
        formulation: Formulation = "state",
    ) -> None:
        g = setup.gains
        self._design(
            setup.model,
            g.K,
            g.L,
            setup.output_bounds,
            setup.input_bounds,
            law,
            setup.u_max,
            formulation,
        )

    @classmethod
    def from_gains(
        cls,
        model: LinearModelData,
        K: np.ndarray,
        L: np.ndarray,
        output_bounds: DelayBounds,
        input_bounds: DelayBounds,
        law: ControlLaw = "s-inverse",
        u_max: float | None = None,
        formulation: Formulation = "state",
    ) -> PredictorObserver:
        """The controller of bare matrices (the arguments of the class docstring)."""
        return cls._designed(  # type: ignore[return-value]
            model, K, L, output_bounds, input_bounds, law, u_max, formulation
        )

    def _design(
        self,
        model: LinearModelData,
        K: np.ndarray,
        L: np.ndarray,
        output_bounds: DelayBounds,
        input_bounds: DelayBounds,
        law: ControlLaw,
        u_max: float | None,
        formulation: Formulation,
    ) -> None:
        n = model.n
        super().__init__(n)
        if law not in get_args(ControlLaw):
            raise ValueError(f"law: must be one of {', '.join(get_args(ControlLaw))}, got {law!r}")
        if formulation not in FORMULATIONS:
            raise ValueError(
                f"formulation: must be one of {', '.join(FORMULATIONS)}, got {formulation!r}"
            )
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
        self.formulation = formulation
        self._oracle: np.ndarray | None = None
        d_max, h2 = output_bounds.high, input_bounds.high
        self._m = max(d_max + h2, 1)
        self._r_len = d_max + h2 + 1
        self.window = self._m
        self.curvature_window = self._r_len
        if formulation == "paper":
            self._precompute_paper()
        else:
            self._precompute_state()

    # -- shared pieces -----------------------------------------------------------------------

    def _u_col(self, m: int) -> int:
        """Column of u(k − m) in the command window."""
        return self._m - m

    def _estimate_maps(self, a_pow: list[np.ndarray]) -> None:
        """x̄(k) from y = x(k − d): the maps E_y, E_u, E_a, E_ρ without the Φ, Ψ terms."""
        b, p, n = self.model.B, self.model.P, self.model.n
        h = (self.input_bounds.low, self.input_bounds.high)
        d_max = self.output_bounds.high
        m_len, r_len = self._m, self._r_len
        e_y = np.empty((d_max + 1, n, n))
        e_u = np.zeros((d_max + 1, n, m_len))
        e_a = np.zeros((d_max + 1, n, m_len))
        e_r = np.zeros((d_max + 1, n, r_len))
        for d in range(d_max + 1):
            e_y[d] = a_pow[d]
            for q in range(1, d + 1):  # curvature over the last d steps
                e_r[d, :, d_max - q] += a_pow[q - 1] @ p
            if self.needs_oracle:
                for m in range(1, d + 1):  # Ω: the inputs actually applied at k-m
                    e_a[d, :, self._u_col(m)] = a_pow[m - 1] @ b
            else:
                for hj in h:  # Ω̄: the inputs applied if the delay were h1, or h2
                    for m in range(hj + 1, d + hj + 1):
                        e_u[d, :, self._u_col(m)] += 0.5 * (a_pow[m - hj - 1] @ b)
        self.estimate_output, self.estimate_inputs = e_y, e_u
        self.estimate_applied, self.estimate_curvature = e_a, e_r

    # -- the state formulation (no A^{-h}) ---------------------------------------------------

    def _precompute_state(self) -> None:
        a, b, p, n = self.model.A, self.model.B, self.model.P, self.model.n
        h1, h2 = self.input_bounds.low, self.input_bounds.high
        d_max = self.output_bounds.high
        m_len, r_len = self._m, self._r_len
        a_pow = [np.linalg.matrix_power(a, i) for i in range(d_max + h2 + 2)]
        self._estimate_maps(a_pow)
        # S⁻¹ A^{-i} = 2 N⁻¹ A^{h2-i},  N = A^{h2-h1} + I  (S = ½ A^{-h2} N).
        n_mat = a_pow[h2 - h1] + np.eye(n)
        self.S_inv = 2.0 * np.linalg.solve(n_mat, a_pow[h2])
        pred_u = np.zeros((n, m_len))
        pred_r = np.zeros((n, r_len))
        for hj in (h1, h2):
            for m in range(1, hj + 1):  # S⁻¹ ½ A^{m-hj-1} B u(k-m)
                pred_u[:, self._u_col(m)] += a_pow[h2 - hj + m - 1] @ b
            for i in range(hj):  # S⁻¹ ½ A^{-i-1} P ρ(k+i)
                pred_r[:, d_max + i] += a_pow[h2 - i - 1] @ p
        self.prediction_state = self.S_inv
        self.prediction_inputs = np.linalg.solve(n_mat, pred_u)
        self.prediction_curvature = np.linalg.solve(n_mat, pred_r)
        if self.law == "s-inverse":
            self.KS = self.K @ self.S_inv
            self.command_state = self.KS
            self.command_inputs = self.K @ self.prediction_inputs
            self.command_curvature = self.K @ self.prediction_curvature
        else:  # u = K Ẑ = K (x̂ + Φ + Ψ): the literal law itself carries A^{-i}
            a_inv = np.linalg.inv(a)
            a_neg = [np.linalg.matrix_power(a_inv, i) for i in range(h2 + 2)]
            phi = np.zeros((n, m_len))
            psi = np.zeros((n, r_len))
            for hj in (h1, h2):
                for m in range(1, hj + 1):
                    phi[:, self._u_col(m)] += 0.5 * (a_neg[hj - m + 1] @ b)
                for i in range(hj):
                    psi[:, d_max + i] += 0.5 * (a_neg[i + 1] @ p)
            self.KS = self.K.copy()
            self.command_state = self.KS
            self.command_inputs = self.K @ phi
            self.command_curvature = self.K @ psi
        # The observer's model: x(k+1) = A x + ½ B (u(k-h1) + u(k-h2)) + P ρ(k).
        self.model_inputs = np.zeros((n, m_len))
        self.model_now = np.zeros(n)
        for hj in (h1, h2):
            if hj == 0:
                self.model_now = self.model_now + 0.5 * b
            else:
                self.model_inputs[:, self._u_col(hj)] += 0.5 * b
        self.model_curvature = np.zeros((n, r_len))
        self.model_curvature[:, d_max] = p
        # Fast step: [X̂; u] in one set of products, and L ξ̄ + model terms premultiplied.
        self._pred_x = np.vstack([self.prediction_state, self.command_state])
        self._pred_u = np.vstack([self.prediction_inputs, self.command_inputs])
        self._pred_r = np.vstack([self.prediction_curvature, self.command_curvature])
        self._la_d = self.L @ self.estimate_output
        self._lw_u = self.L @ self.estimate_inputs + self.model_inputs
        self._lw_a = self.L @ self.estimate_applied
        self._lw_r = self.L @ self.estimate_curvature + self.model_curvature
        self._a_minus_l = a - self.L
        self._has_now = bool(self.model_now.any())

    def _step_state(self, k: int, y: np.ndarray, d: int, usable: bool) -> float:
        m = self._m
        u_win = self._u_pad[k : k + m]
        r_win = self._rho_pad[k : k + self._r_len]
        x_hat = self._z
        out = self._pred_x @ x_hat + self._pred_u @ u_win + self._pred_r @ r_win
        u = float(out[-1])
        if self.u_max is not None:
            u = min(max(u, -self.u_max), self.u_max)
        self.prediction = out[:-1]
        if usable:
            x_next = (
                self._a_minus_l @ x_hat
                + self._la_d[d] @ y
                + self._lw_u[d] @ u_win
                + self._lw_r[d] @ r_win
            )
            if self.needs_oracle:
                x_next += self._lw_a[d] @ self._ua_pad[k : k + m]
        else:
            x_next = self.model.A @ x_hat + self.model_inputs @ u_win + self.model_curvature @ r_win
        if self._has_now:
            x_next += self.model_now * u
        self._z = x_next
        self._u_pad[m + k] = u
        return u

    # -- the paper's formulation (Z = S x(k + d^I), with A^{-h}) ----------------------------

    def _precompute_paper(self) -> None:
        a, b, p, n = self.model.A, self.model.B, self.model.P, self.model.n
        h = (self.input_bounds.low, self.input_bounds.high)
        d_max = self.output_bounds.high
        a_inv = np.linalg.inv(a)
        a_pow = [np.linalg.matrix_power(a, i) for i in range(d_max + max(h) + 2)]
        a_neg = [np.linalg.matrix_power(a_inv, i) for i in range(max(h) + 2)]
        self.S = 0.5 * (a_neg[h[0]] + a_neg[h[1]])
        try:
            self.S_inv = np.linalg.inv(self.S)
        except np.linalg.LinAlgError:
            self.S_inv = np.full((n, n), np.nan)
        if not np.all(np.isfinite(self.S_inv)):
            raise ValueError(
                f"formulation: 'paper' cannot be used with input bounds [{h[0]}, {h[1]}] on this "
                "model: S = (A^-h1 + A^-h2)/2 is singular in float64; use formulation 'state'"
            )
        self.F = self.S @ b
        self.KS = self.K @ self.S_inv if self.law == "s-inverse" else self.K.copy()
        self._g_rho = 0.5 * np.column_stack([a_neg[h[0]] @ p, a_neg[h[1]] @ p])
        m_len, r_len = self._m, self._r_len
        u_col = self._u_col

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
        # The same controller through the public maps of the module docstring.
        self.estimate_output, self.estimate_inputs = self._a_d, self._w_u
        self.estimate_applied, self.estimate_curvature = self._w_a, self._w_r
        self.prediction_state = self.S_inv
        self.prediction_inputs = np.zeros((n, m_len))
        self.prediction_curvature = np.zeros((n, r_len))
        self.command_state = self.KS
        self.command_inputs = np.zeros(m_len)
        self.command_curvature = np.zeros(r_len)
        self.model_inputs = np.zeros((n, m_len))
        self.model_now = self.F
        self.model_curvature = np.zeros((n, r_len))
        for j, hj in enumerate(h):  # G_ρ(k) = ½ Σ_j A^{-h_j} P ρ(k + h_j)
            self.model_curvature[:, d_max + hj] += self._g_rho[:, j]

    def _step_paper(self, k: int, y: np.ndarray, d: int, usable: bool) -> float:
        m = self._m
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

    # -- the loop ------------------------------------------------------------------------------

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
        if self.formulation == "paper":
            rho_ahead = np.concatenate([self._curvature, np.full(h2 + 1, self._curvature[-1])])
            lo, hi = self.input_bounds.low, self.input_bounds.high
            self._g = (
                np.column_stack([rho_ahead[lo : lo + n_steps], rho_ahead[hi : hi + n_steps]])
                @ self._g_rho.T
            )
        self._z = np.zeros(self.n_states)
        self._initialised = False

    def _zbar(self, d: int, y: np.ndarray, k: int) -> np.ndarray:
        """ξ̄(k): the estimate (x̄ or Z̄, by formulation) from y = x(k - d)."""
        u_win = self._u_pad[k : k + self._m]
        r_win = self._rho_pad[k : k + self._r_len]
        z = (
            self.estimate_output[d] @ y
            + self.estimate_inputs[d] @ u_win
            + self.estimate_curvature[d] @ r_win
        )
        if self.needs_oracle:
            z += self.estimate_applied[d] @ self._ua_pad[k : k + self._m]
        return z

    def step(self, k: int, y: np.ndarray, stamp: int) -> float:
        """u(k) from the freshest packet; updates the observer to step k + 1."""
        d = k - stamp if stamp >= 0 else -1
        self.output_delay = d
        if self.needs_oracle and k >= 1:
            self._ua_pad[self._m + k - 1] = self._oracle[k - 1]  # type: ignore[index]
        usable = 0 <= d <= self.output_bounds.high
        if usable and not self._initialised:
            self._z = self._zbar(d, y, k)
            self._initialised = True
        if not self._initialised:
            return 0.0
        if self.formulation == "paper":
            return self._step_paper(k, y, d, usable)
        return self._step_state(k, y, d, usable)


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
