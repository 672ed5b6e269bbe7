"""The exact closed loop as a switched linear system ξ(k+1) = M(d^O_k, d^I_k) ξ(k).

The loop of a linear plant x(k+1) = A_p x(k) + B_p a(k), the predictor-observer (ρ = 0, no
saturation, after its first usable packet) and the paper's delay-line model (y(k) = x(k - d^O_k),
applied command a(k) = u(k - d^I_k)) is linear in a finite history for every delay pair. Its state
is chosen to hold only what the loop reads:

    ξ(k) = [x(k - h2^O),  a(k-1) … a(k-h2^O),  Ẑ(k),  u(k-1) … u(k-h2^O-h2^I)]

of size 2n + 2 h2^O + h2^I (27 for the paper-sim bounds). The state history x(k-1) … x(k-h2^O)
that the observer reads is not stored: every x(k - j), j <= h2^O, is A_p^{h2^O - j} x(k - h2^O)
plus the applied commands since, so storing the scalar applied commands a instead of n-vectors
saves (n - 1) h2^O states and needs no inverse of A_p. The command history is the controller's
own window: its Ω̄ reads back to u(k - h2^O - h2^I).

M is assembled from the controller's public matrices (K S⁻¹ as ``KS``, F, L and its nominal
model) and its prediction weights Z̄ = A^d y + Σ_m W_d[m] u(k-m) (+ the applied inputs for
González), so the system certifies the law that runs; tests replay
:func:`testbed.sim.loop.run_closed_loop` through it. The plant (A_p, B_p) may differ from the
controller's model (robustness over a parameter box).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.predictor_observer import PredictorObserver
from controllers.stability.ranges import DelayRanges

__all__ = ["SwitchedLoop", "prediction_weights", "switched_loop"]


@dataclass(frozen=True)
class SwitchedLoop:
    """ξ(k+1) = M_i ξ(k), one M_i per (delay pair, plant).

    Attributes:
        matrices: (n_modes, N, N) the M_i.
        modes: (d^O, d^I) of each M_i [steps].
        plant_index: index of the plant of each M_i in the list it was built for.
        bounds: the delay ranges covered.
        n: number of plant states.
        state: name → slice of ξ: ``x_old`` x(k - h2^O), ``applied`` a(k-1) …, ``z_hat`` Ẑ(k),
            ``commands`` u(k-1) ….
        x_now: (n_plants, n, N) the map ξ(k) → x(k) of each plant.
        u_now: (N,) the map ξ(k) → u(k).
    """

    matrices: np.ndarray
    modes: tuple[tuple[int, int], ...]
    plant_index: tuple[int, ...]
    bounds: DelayRanges
    n: int
    state: dict[str, slice]
    x_now: np.ndarray
    u_now: np.ndarray

    @property
    def size(self) -> int:
        """Dimension N of ξ."""
        return self.matrices.shape[1]

    def mode_of(self, d_out: int, d_in: int, plant: int = 0) -> int:
        """Index of the M_i of a delay pair (and plant)."""
        for i, (mode, p) in enumerate(zip(self.modes, self.plant_index, strict=True)):
            if mode == (d_out, d_in) and p == plant:
                return i
        raise ValueError(
            f"delay pair: ({d_out}, {d_in}) is outside d^O in [{self.bounds.h1_out}, "
            f"{self.bounds.h2_out}], d^I in [{self.bounds.h1_in}, {self.bounds.h2_in}]"
        )


def prediction_weights(ctl: PredictorObserver, d: int) -> tuple[np.ndarray, np.ndarray]:
    """Z̄ - A^d y of the controller as weights on the commands and the applied inputs.

    Args:
        ctl: the controller.
        d: output delay d^O [steps].

    Returns:
        W_u (n, M) and W_a (n, h2^O): column m - 1 multiplies u(k - m), resp. a(k - m).
        W_a is zero unless the controller uses the exact Ω (González).
    """
    a, b = np.asarray(ctl.model.A), np.asarray(ctl.model.B)
    n = a.shape[0]
    h1, h2 = ctl.input_bounds.low, ctl.input_bounds.high
    big = ctl.output_bounds.high + h2
    a_inv = np.linalg.inv(a)
    w_u = np.zeros((n, max(big, 1)))
    w_a = np.zeros((n, max(ctl.output_bounds.high, 1)))
    for hj in (h1, h2):
        for m in range(1, hj + 1):  # Φ_k(h_j): u(k - h_j + i), i = h_j - m
            w_u[:, m - 1] += 0.5 * (np.linalg.matrix_power(a_inv, hj - m + 1) @ b)
    if ctl.needs_oracle:
        for m in range(1, d + 1):  # Ω: the inputs actually applied
            w_a[:, m - 1] = np.linalg.matrix_power(a, m - 1) @ b
    else:
        for hj in (h1, h2):  # Ω̄: the inputs applied if the delay were h_j
            for m in range(hj + 1, d + hj + 1):
                w_u[:, m - 1] += 0.5 * (np.linalg.matrix_power(a, m - hj - 1) @ b)
    return w_u, w_a


def switched_loop(
    ctl: PredictorObserver,
    plants: list[tuple[np.ndarray, np.ndarray]] | None = None,
) -> SwitchedLoop:
    """Assemble M(d^O, d^I) of the controller's loop for every delay pair in its bounds.

    With the controller's own model as the plant (the default) the smaller realization of
    :func:`_nominal_loop` is used; other plants use the general one.

    Args:
        ctl: the predictor-observer (proposed or González) as it runs: its bounds, gains and law.
        plants: (A_p (n, n), B_p (n,)) of each plant; default the controller's own model.

    Returns:
        The switched system, modes ordered by plant, then d^O, then d^I.

    Raises:
        ValueError: when a plant does not match the controller's state count.
    """
    if plants is None:
        return _nominal_loop(ctl)
    return _general_loop(ctl, plants)


def _nominal_loop(ctl: PredictorObserver) -> SwitchedLoop:
    """The loop with the controller's model as the plant, in the smallest exact state.

    With A_p = A, A^d x(k-d) = x(k) - Σ_{i<d} A^i B a(k-1-i), and the Ω̄ part of Z̄ is
    Σ_{i<d} A^i B ū(k-1-i), ū(t) = ½ (u(t-h1^I) + u(t-h2^I)). So
    Z̄ = x(k) + Φ + Σ_{i<d} A^i B ε(k-1-i) with the scalar input-delay error
    ε(t) = ū(t) - a(t), and the state

        ξ(k) = [x(k),  ε(k-1) … ε(k-h2^O),  Ẑ(k),  u(k-1) … u(k-h2^I)]

    has 2n + h2^O + h2^I entries (20 for the paper-sim bounds). For González (exact Ω) the ε
    terms cancel and are left out.
    """
    A = np.asarray(ctl.model.A, dtype=float)
    B = np.asarray(ctl.model.B, dtype=float).reshape(-1)
    n = A.shape[0]
    bounds = DelayRanges.from_bounds(ctl.output_bounds, ctl.input_bounds)
    h1, h2 = bounds.h1_in, bounds.h2_in
    h = 0 if ctl.needs_oracle else bounds.h2_out
    X, E = slice(0, n), slice(n, n + h)
    Z = slice(n + h, 2 * n + h)
    U = slice(2 * n + h, 2 * n + h + h2)
    N = 2 * n + h + h2
    ks = np.asarray(ctl.KS, dtype=float).reshape(-1)
    f = np.asarray(ctl.F, dtype=float).reshape(-1)
    L = np.asarray(ctl.L, dtype=float)
    r_u = np.zeros(N)
    r_u[Z] = ks

    def command(j: int) -> np.ndarray:  # row of u(k - j), j >= 0
        if j == 0:
            return r_u
        e = np.zeros(N)
        e[U.start + j - 1] = 1.0
        return e

    w_u, _ = prediction_weights(ctl, 0)  # Φ only: the Ω̄ part is carried by ε
    base = np.zeros((n, N))  # Z̄ without the ε terms
    base[:, X] = np.eye(n)
    base[:, U] = w_u[:, :h2]
    a_pow_b = [np.linalg.matrix_power(A, i) @ B for i in range(max(h, 1))]
    u_bar = 0.5 * (command(h1) + command(h2))
    mats, modes = [], []
    for d_out in bounds.output_delays:
        zbar = base.copy()
        for i in range(min(d_out, h)):  # ε(k-1-i)
            zbar[:, E.start + i] += a_pow_b[i]
        z_next = L @ zbar + np.outer(f, r_u)
        z_next[:, Z] += A - L
        for d_in in range(h1, h2 + 1):
            applied = command(d_in)
            M = np.zeros((N, N))
            M[X, X] = A
            M[X] += np.outer(B, applied)
            if h:
                M[E.start] = u_bar - applied
                for i in range(1, h):
                    M[E.start + i, E.start + i - 1] = 1.0
            M[Z] = z_next
            if h2:
                M[U.start] = r_u
                for i in range(1, h2):
                    M[U.start + i, U.start + i - 1] = 1.0
            mats.append(M)
            modes.append((d_out, d_in))
    x_now = np.zeros((1, n, N))
    x_now[0][:, X] = np.eye(n)
    return SwitchedLoop(
        matrices=np.array(mats),
        modes=tuple(modes),
        plant_index=(0,) * len(modes),
        bounds=bounds,
        n=n,
        state={"x": X, "delay_error": E, "z_hat": Z, "commands": U},
        x_now=x_now,
        u_now=r_u,
    )


def _general_loop(
    ctl: PredictorObserver, plants: list[tuple[np.ndarray, np.ndarray]]
) -> SwitchedLoop:
    """The loop with any plants (A_p, B_p), in the state of the module docstring."""
    A = np.asarray(ctl.model.A, dtype=float)
    n = A.shape[0]
    bounds = DelayRanges.from_bounds(ctl.output_bounds, ctl.input_bounds)
    h, big = bounds.h2_out, bounds.h2_out + bounds.h2_in
    X, Aa = slice(0, n), slice(n, n + h)
    Z = slice(n + h, 2 * n + h)
    U = slice(2 * n + h, 2 * n + h + big)
    N = 2 * n + h + big
    ks = np.asarray(ctl.KS, dtype=float).reshape(-1)
    f = np.asarray(ctl.F, dtype=float).reshape(-1)
    L = np.asarray(ctl.L, dtype=float)
    a_minus_l = A - L

    def unit(j: int) -> np.ndarray:
        e = np.zeros(N)
        e[j] = 1.0
        return e

    r_u = np.zeros(N)
    r_u[Z] = ks  # u(k) = K S⁻¹ Ẑ(k) (the law's gain on Ẑ)

    def command(j: int) -> np.ndarray:  # row of u(k - j), j >= 0
        return r_u if j == 0 else unit(U.start + j - 1)

    weights = {d: prediction_weights(ctl, d) for d in bounds.output_delays}
    a_pow = [np.linalg.matrix_power(A, j) for j in range(h + 1)]
    mats, modes, owner, x_now = [], [], [], []
    for p_idx, (ap, bp) in enumerate(plants):
        ap = np.asarray(ap, dtype=float)
        bp = np.asarray(bp, dtype=float).reshape(-1)
        if ap.shape != (n, n) or bp.shape != (n,):
            raise ValueError(
                f"plants[{p_idx}]: must be A ({n}, {n}) and B ({n},) like the controller's "
                f"model, got {ap.shape}, {bp.shape}"
            )
        ap_pow = [np.linalg.matrix_power(ap, j) for j in range(h + 1)]

        def x_back(d: int, ap_pow=ap_pow, bp=bp) -> np.ndarray:  # (n, N): ξ → x(k - d)
            T = np.zeros((n, N))
            T[:, X] = ap_pow[h - d]
            for i in range(h - d):  # a(k - d - 1 - i) sits at Aa.start + d + i
                T[:, Aa.start + d + i] += ap_pow[i] @ bp
            return T

        x_now.append(x_back(0))
        for d_out in bounds.output_delays:
            w_u, w_a = weights[d_out]
            zbar = a_pow[d_out] @ x_back(d_out)
            zbar[:, U] += w_u[:, :big]
            if h:
                zbar[:, Aa] += w_a[:, :h]
            z_next = L @ zbar + np.outer(f, r_u)
            z_next[:, Z] += a_minus_l
            for d_in in range(bounds.h1_in, bounds.h2_in + 1):
                M = np.zeros((N, N))
                applied = command(d_in)
                if h:
                    M[X, X] = ap
                    M[X, Aa.start + h - 1] += bp  # x(k+1-h2) = A_p x(k-h2) + B_p a(k-h2)
                    M[Aa.start] = applied
                    for i in range(1, h):
                        M[Aa.start + i, Aa.start + i - 1] = 1.0
                else:
                    M[X, X] = ap
                    M[X] += np.outer(bp, applied)
                M[Z] = z_next
                if big:
                    M[U.start] = r_u
                    for i in range(1, big):
                        M[U.start + i, U.start + i - 1] = 1.0
                mats.append(M)
                modes.append((d_out, d_in))
                owner.append(p_idx)
    return SwitchedLoop(
        matrices=np.array(mats),
        modes=tuple(modes),
        plant_index=tuple(owner),
        bounds=bounds,
        n=n,
        state={"x_old": X, "applied": Aa, "z_hat": Z, "commands": U},
        x_now=np.array(x_now),
        u_now=r_u,
    )
