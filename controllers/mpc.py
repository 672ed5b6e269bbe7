"""Model predictive control: the paper's comparison MPC and its delay-aware variant.

The paper's MPC (Table 3, Simulink MPC Toolbox) takes the delayed measurement as the current
state. Its cost over the prediction horizon N_p with control horizon N_c (the input held after
it, "move blocking") is

    J = Σ_{i=1}^{N_p} ‖W_y x(k+i)‖² + Σ_{i=0}^{N_p-1} (w_u u(k+i))²,   |u| ≤ u_max,

with the Toolbox's convention that the weights multiply the outputs before squaring (so Q =
diag(W_y)², R = w_u²) and the input weighted against a nominal 0 over the whole horizon. The
curvature of the planned path enters the prediction over the horizon (preview).

The problem is built once in cvxpy, DPP-parametrised in the initial state and the curvature
preview, and solved with OSQP warm-started from the previous solution: a step only writes
the parameters' values (``backend="cvxpy"``). cvxpy re-stuffs its sparse matrices on every
solve (≈ 1 ms here), so the default backend (``backend="osqp"``) hands the same QP, condensed
once to ½ uᵀ H u + (M_x x0 + M_ρ ρ)ᵀ u with |u| ≤ u_max, to a persistent OSQP solver and only
updates its linear term each step (≈ 25 µs, `testbed bench`); the tests check that both backends
agree, and that the condensed plan minimises the cost of a plain forward simulation.

The delay-aware variant is the baseline a practitioner would pick (Autoware's lateral MPC
predicts its initial state over the known delay): the delayed measurement is propagated over
d^O plus the mid-range input delay h̄ with the inputs it logged (each taken as applied h̄ steps
after it was sent), and the MPC starts from that predicted state.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np
from scipy import sparse

from controllers.base import Controller, ControllerSetup, DelayBounds, LinearModelData

__all__ = ["Backend", "DelayAwareMPC", "MPCConfig", "MPCController"]

# The QP solver behind the MPC: OSQP directly, or through CVXPY (a cross-check).
Backend = Literal["osqp", "cvxpy"]


@dataclass(frozen=True)
class MPCConfig:
    """MPC design parameters (defaults: the paper's Table 3).

    Attributes:
        output_weights: per-state weights W_y (n,) (Table 3: [0.05, 0.1, 0.1, 0.2]).
        input_weight: w_u (Table 3: 1).
        prediction_horizon: N_p [steps] (Table 3: 15).
        control_horizon: N_c [steps], input held after it (Table 3: 3).
        u_max: input bound |δ| ≤ u_max [rad] (Table 3: 0.2).
    """

    output_weights: tuple[float, ...] = (0.05, 0.1, 0.1, 0.2)
    input_weight: float = 1.0
    prediction_horizon: int = 15
    control_horizon: int = 3
    u_max: float = 0.2

    def __post_init__(self) -> None:
        w = tuple(float(x) for x in self.output_weights)
        if not w or not all(np.isfinite(x) and x >= 0 for x in w):
            raise ValueError(f"output_weights: must be finite numbers >= 0, got {w}")
        object.__setattr__(self, "output_weights", w)
        if not (np.isfinite(self.input_weight) and self.input_weight > 0):
            raise ValueError(f"input_weight: must be > 0, got {self.input_weight!r}")
        if not (isinstance(self.prediction_horizon, int) and self.prediction_horizon >= 1):
            raise ValueError(
                f"prediction_horizon: must be an integer >= 1, got {self.prediction_horizon!r}"
            )
        if not (
            isinstance(self.control_horizon, int)
            and 1 <= self.control_horizon <= self.prediction_horizon
        ):
            raise ValueError(
                "control_horizon: must be an integer in [1, prediction_horizon], "
                f"got {self.control_horizon!r}"
            )
        if not (np.isfinite(self.u_max) and self.u_max > 0):
            raise ValueError(f"u_max: must be > 0 rad, got {self.u_max!r}")

    def for_states(self, n: int) -> MPCConfig:
        """The config with weights for an n-state model (3 states drop β's weight)."""
        w = self.output_weights
        if len(w) == n:
            return self
        if len(w) == 4 and n == 3:
            return MPCConfig(
                w[1:], self.input_weight, self.prediction_horizon, self.control_horizon, self.u_max
            )
        raise ValueError(f"output_weights: need {n} weights for a {n}-state model, got {len(w)}")


class MPCController(Controller):
    """The paper's MPC on the delayed measurement.

    Args:
        setup: its model is ``setup.model``.
        mpc: the design parameters (the scenario's ``[controller.mpc]``; Table 3 by default).
        backend: ``osqp`` (the condensed QP in a persistent OSQP solver) or ``cvxpy`` (the
            DPP-parametrised cvxpy problem solved with OSQP through cvxpy).
    """

    name = "mpc"

    def __init__(
        self,
        setup: ControllerSetup,
        mpc: MPCConfig | None = None,
        backend: Backend = "osqp",
    ) -> None:
        self._design(setup.model, mpc, backend)

    @classmethod
    def from_model(
        cls,
        model: LinearModelData,
        config: MPCConfig | None = None,
        backend: Backend = "osqp",
    ) -> MPCController:
        """The MPC of a bare model (arguments as for the constructor)."""
        return cls._designed(model, config, backend)  # type: ignore[return-value]

    def _design(
        self,
        model: LinearModelData,
        config: MPCConfig | None,
        backend: Backend,
    ) -> None:
        n = model.n
        super().__init__(n)
        if backend not in get_args(Backend):
            raise ValueError(f"backend: got {backend!r}; allowed: {', '.join(get_args(Backend))}")
        self.model = model
        self.config = (config or MPCConfig()).for_states(n)
        self.backend = backend
        self._build()

    def _build(self) -> None:
        a, b, p, n = self.model.A, self.model.B, self.model.P, self.model.n
        cfg = self.config
        n_p, n_c = cfg.prediction_horizon, cfg.control_horizon
        # Condensed prediction X = Φ x0 + Γ T u + Γ_ρ ρ over i = 1..N_p.
        phi = np.zeros((n_p * n, n))
        gamma = np.zeros((n_p * n, n_p))
        a_pow = [np.linalg.matrix_power(a, i) for i in range(n_p + 1)]
        for i in range(n_p):
            phi[i * n : (i + 1) * n] = a_pow[i + 1]
            for j in range(i + 1):
                gamma[i * n : (i + 1) * n, j] = a_pow[i - j] @ b
        gamma_rho = np.zeros_like(gamma)
        for i in range(n_p):
            for j in range(i + 1):
                gamma_rho[i * n : (i + 1) * n, j] = a_pow[i - j] @ p
        blocking = np.zeros((n_p, n_c))
        for j in range(n_p):
            blocking[j, min(j, n_c - 1)] = 1.0
        w = np.tile(np.asarray(cfg.output_weights), n_p)
        if self.backend == "cvxpy":
            import cvxpy as cp  # only this backend needs it (about 0.8 s to import)

            self._x0 = cp.Parameter(n, name="x0")
            self._rho = cp.Parameter(n_p, name="rho")
            self._u = cp.Variable(n_c, name="u")
            wx = np.diag(w)
            states = (
                wx @ phi @ self._x0 + wx @ gamma_rho @ self._rho + (wx @ gamma @ blocking) @ self._u
            )
            cost = cp.sum_squares(states) + cfg.input_weight**2 * cp.sum_squares(blocking @ self._u)
            self._problem = cp.Problem(cp.Minimize(cost), [cp.abs(self._u) <= cfg.u_max])
            if not self._problem.is_dpp():
                raise RuntimeError("mpc: problem is not DPP")
        self._n_p = n_p
        # The same QP condensed: cost = uᵀ (GᵀW²G + w_u² TᵀT) u + 2 (W²G)ᵀ (Φ x0 + Γ_ρ ρ) u + c.
        g = gamma @ blocking
        w2 = np.diag(w**2)
        hess = 2.0 * (g.T @ w2 @ g + cfg.input_weight**2 * blocking.T @ blocking)
        self._q_x = 2.0 * g.T @ w2 @ phi
        self._q_rho = 2.0 * g.T @ w2 @ gamma_rho
        import osqp  # imported where it is used: loading a scenario needs neither solver

        self._osqp = osqp.OSQP()
        self._osqp.setup(
            P=sparse.csc_matrix(np.triu(hess)),
            q=np.zeros(n_c),
            A=sparse.identity(n_c, format="csc"),
            l=np.full(n_c, -cfg.u_max),
            u=np.full(n_c, cfg.u_max),
            verbose=False,
            warm_starting=True,
            polishing=False,
            eps_abs=1e-7,
            eps_rel=1e-7,
        )

    def reset(self, n_steps: int, curvature: np.ndarray | None = None) -> None:
        """Prepare a run; the curvature preview is padded with its last value."""
        super().reset(n_steps, curvature)
        self._rho_pad = np.concatenate([self._curvature, np.full(self._n_p, self._curvature[-1])])
        self._last_u = 0.0

    def solve(self, x0: np.ndarray, start: int) -> float:
        """First input of the optimal plan from state ``x0`` with preview from step ``start``."""
        start = min(start, len(self._rho_pad) - self._n_p)
        rho = self._rho_pad[start : start + self._n_p]
        if self.backend == "osqp":
            self._osqp.update(q=self._q_x @ x0 + self._q_rho @ rho)
            result = self._osqp.solve(raise_error=False)
            u = result.x if result.info.status_val in (1, 2) else None
        else:
            import cvxpy as cp

            self._x0.value = x0
            self._rho.value = rho
            try:
                self._problem.solve(solver=cp.OSQP, warm_start=True)
            except cp.error.SolverError:
                return self._last_u
            u = self._u.value
        if u is None or not np.isfinite(u[0]):
            return self._last_u  # a failed solve holds the previous command
        return float(np.clip(u[0], -self.config.u_max, self.config.u_max))

    def initial_state(self, k: int, y: np.ndarray, d: int) -> tuple[np.ndarray, int]:
        """The state the plan starts from and the step its preview starts at."""
        return y, k

    def step(self, k: int, y: np.ndarray, stamp: int) -> float:
        """u(k): the first input of the plan from the (delayed) measurement."""
        if stamp < 0:
            self.output_delay = -1
            return 0.0
        d = k - stamp
        self.output_delay = d
        x0, start = self.initial_state(k, y, d)
        u = self.solve(x0, max(start, 0))
        self._last_u = u
        return u


class DelayAwareMPC(MPCController):
    """MPC from the delayed measurement propagated over d^O + h̄ with the logged inputs.

    Args:
        setup: its model is ``setup.model``; the prediction assumes the mid-range delay h̄ of
            ``setup.input_bounds`` and is precomputed up to d^O = h2^O of
            ``setup.output_bounds`` (a staler packet is propagated as if it were that old).
        mpc: the design parameters, as for :class:`MPCController`.
        backend: as for :class:`MPCController`.
    """

    name = "mpc-delay-aware"

    def __init__(
        self,
        setup: ControllerSetup,
        mpc: MPCConfig | None = None,
        backend: Backend = "osqp",
    ) -> None:
        max_output_delay = max(setup.output_bounds.high, 1)
        self._design(setup.model, setup.input_bounds, mpc, max_output_delay, backend)

    @classmethod
    def from_model(  # type: ignore[override]
        cls,
        model: LinearModelData,
        input_bounds: DelayBounds,
        config: MPCConfig | None = None,
        max_output_delay: int = 20,
        backend: Backend = "osqp",
    ) -> DelayAwareMPC:
        """The delay-aware MPC of a bare model and input-delay bounds."""
        return cls._designed(model, input_bounds, config, max_output_delay, backend)  # type: ignore[return-value]

    def _design(  # type: ignore[override]
        self,
        model: LinearModelData,
        input_bounds: DelayBounds,
        config: MPCConfig | None,
        max_output_delay: int,
        backend: Backend,
    ) -> None:
        super()._design(model, config, backend)
        self.h_bar = input_bounds.mean
        a, b, p = model.A, model.B, model.P
        self._d_max = max_output_delay
        horizon = self._d_max + self.h_bar
        a_pow = [np.linalg.matrix_power(a, i) for i in range(horizon + 1)]
        self._a_pow = np.array(a_pow)
        # x(k+h̄) = A^{d+h̄} y + Σ_{t=k-d}^{k+h̄-1} A^{k+h̄-1-t} (B u(t-h̄) + P ρ(t)).
        self._gb = np.array([a_pow[j] @ b for j in range(horizon)])  # (horizon, n)
        self._gp = np.array([a_pow[j] @ p for j in range(horizon)])

    def reset(self, n_steps: int, curvature: np.ndarray | None = None) -> None:
        """Prepare a run."""
        super().reset(n_steps, curvature)
        pad = self._d_max + self.h_bar
        self._u_pad = np.zeros(pad + n_steps)
        self._rho_hist = np.concatenate(
            [np.full(pad, self._curvature[0]), self._curvature, np.full(pad, self._curvature[-1])]
        )
        self._pad = pad

    def initial_state(self, k: int, y: np.ndarray, d: int) -> tuple[np.ndarray, int]:
        """x̂(k + h̄) from y = x(k − d) and the logged inputs."""
        d = min(d, self._d_max)
        h = self.h_bar
        span = d + h  # steps t = k-d … k+h-1, weight A^{k+h-1-t} = _gb[span-1-i]
        t0 = k - d
        pad = self._pad
        u_seq = self._u_pad[pad + t0 - h : pad + t0 - h + span]
        rho_seq = self._rho_hist[pad + t0 : pad + t0 + span]
        x = self._a_pow[span] @ y
        if span:
            x = x + u_seq @ self._gb[span - 1 :: -1] + rho_seq @ self._gp[span - 1 :: -1]
        self.prediction = x
        return x, k + h

    def step(self, k: int, y: np.ndarray, stamp: int) -> float:
        """u(k) from the predicted state at the actuation instant."""
        u = super().step(k, y, stamp)
        self._u_pad[self._pad + k] = u
        return u
