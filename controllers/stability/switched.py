"""The exact closed loop as a switched linear system ξ(k+1) = M(d^O_k, d^I_k) ξ(k).

The loop of a linear plant x(k+1) = A_p x(k) + B_p a(k), the predictor-observer (ρ = 0, no
saturation, after its first usable packet) and the paper's delay-line model (y(k) = x(k - d^O_k),
applied command a(k) = u(k - d^I_k)) is linear in a finite history for every delay pair.

M is assembled from the controller's public matrices as a linear system (its ``estimate_*``,
``command_*`` and ``model_*`` maps, ``L``, ``window``; either formulation), so it certifies the
law that runs; tests replay :func:`testbed.sim.loop.run_closed_loop` through it. The general
state holds what the loop reads:

    ξ(k) = [x(k - h2^O),  a(k-1) … a(k-h2^O),  observer state,  u(k-1) … u(k-M)]

of size 2n + 2 h2^O + M (M = h2^O + h2^I: 27 for the paper-sim bounds). The state history
x(k-1) … x(k-h2^O) is not stored: every x(k - j), j <= h2^O, is A_p^{h2^O - j} x(k - h2^O) plus
the applied commands since, so the scalar applied commands replace n-vectors and no inverse of
A_p is needed. Any plant (A_p, B_p) may be used (robustness over a parameter box).

With the controller's model as the plant the system is projected onto
[x(k), ε(k-1) … ε(k-h2^O), observer state, u(k-1) … u(k-h2^I)], ε(t) = ½(u(t-h1^I) +
u(t-h2^I)) - a(t), of size 2n + h2^O + h2^I (20 for paper-sim; González 2n + h2^I): the estimate
reads the past only through these (A^d x(k-d) = x(k) - Σ_{i<d} A^i B a(k-1-i)). The projection T
is exact, T M_i = M̃_i T for every mode (checked), and what it drops is a part that flushes out
of the shift registers, so the joint spectral radius is unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.predictor_observer import PredictorObserver
from controllers.stability.ranges import DelayRanges

__all__ = ["SwitchedLoop", "loop_size", "switched_loop"]


def loop_size(n: int, bounds: DelayRanges, n_plants: int = 1) -> tuple[int, int]:
    """(N, number of modes) :func:`switched_loop` builds, known before building it.

    Args:
        n: plant states.
        bounds: the delay ranges.
        n_plants: 1 for the controller's own model (the reduced state), else the number of
            plants (the general state).

    Returns:
        N = 2n + h2^O + h2^I (reduced) or 2n + h2^O + max(h2^O + h2^I, 1) (general), and
        (delay pairs) × plants.
    """
    h_o, h_i = bounds.output.high, bounds.input.high
    modes = len(bounds.output.delays) * len(bounds.input.delays) * n_plants
    if n_plants == 1:
        return 2 * n + h_o + h_i, modes
    return 2 * n + h_o + max(h_o + h_i, 1), modes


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
        from_general: (N, N_general) the projection from the general state, when reduced.
    """

    matrices: np.ndarray
    modes: tuple[tuple[int, int], ...]
    plant_index: tuple[int, ...]
    bounds: DelayRanges
    n: int
    state: dict[str, slice]
    x_now: np.ndarray
    u_now: np.ndarray
    from_general: np.ndarray | None = None

    @property
    def size(self) -> int:
        """Dimension N of ξ."""
        return self.matrices.shape[1]

    def mode_of(self, d_out: int, d_in: int, plant: int = 0) -> int:
        """Index of the M_i of a delay pair (and plant)."""
        for i, (mode, p) in enumerate(zip(self.modes, self.plant_index, strict=True)):
            if mode == (d_out, d_in) and p == plant:
                return i
        raise ValueError(f"delay pair: ({d_out}, {d_in}) is outside {self.bounds.describe()}")


def switched_loop(
    ctl: PredictorObserver,
    plants: list[tuple[np.ndarray, np.ndarray]] | None = None,
    *,
    reduce: bool = True,
) -> SwitchedLoop:
    """Assemble M(d^O, d^I) of the controller's loop for every delay pair in its bounds.

    M is built from the controller's public linear-system matrices (its ``estimate_*``,
    ``command_*``, ``model_*`` maps, ``L`` and ``window``; either formulation) in the general
    state of the module docstring. With the controller's model as the only plant and
    ``reduce``, it is then projected onto the smaller state [x(k), ε history, observer state,
    u(k-1) … u(k-h2^I)] (:func:`_reduction`), which is exact when T M_i = M̃_i T for every mode
    (checked; otherwise the general system is returned).

    Args:
        ctl: the predictor-observer (proposed or González) as it runs: its bounds, gains, law and
            formulation.
        plants: (A_p (n, n), B_p (n,)) of each plant; default the controller's own model.
        reduce: project onto the smaller exact state when possible.

    Returns:
        The switched system, modes ordered by plant, then d^O, then d^I.

    Raises:
        ValueError: when a plant does not match the controller's state count.
    """
    nominal = plants is None
    A = np.asarray(ctl.model.A, dtype=float)
    B = np.asarray(ctl.model.B, dtype=float).reshape(-1)
    general = _general_loop(ctl, [(A, B)] if nominal else plants)
    if not (nominal and reduce):
        return general
    for with_error in (False, True) if ctl.needs_oracle else (True,):
        T, state = _reduction(ctl, general, with_error)
        Tp = np.linalg.pinv(T)
        # One mode at a time (not one einsum over all): bounded memory, interruptible.
        reduced = np.array([T @ M @ Tp for M in general.matrices])
        resid = max(
            float(np.abs(T @ M - R @ T).max()) / max(1.0, float(np.abs(M).max()))
            for M, R in zip(general.matrices, reduced, strict=True)
        )
        if resid < 1e-9:
            return SwitchedLoop(
                matrices=reduced,
                modes=general.modes,
                plant_index=general.plant_index,
                bounds=general.bounds,
                n=general.n,
                state=state,
                x_now=np.einsum("pij,jk->pik", general.x_now, Tp),
                u_now=general.u_now @ Tp,
                from_general=T,
            )
    return general


def _reduction(
    ctl: PredictorObserver, general: SwitchedLoop, with_error: bool
) -> tuple[np.ndarray, dict[str, slice]]:
    """T: general state → [x(k), ε(k-1) … ε(k-h2^O), observer, u(k-1) … u(k-h2^I)].

    ε(t) = ½ (u(t-h1^I) + u(t-h2^I)) - a(t) is the input-delay error; with the controller's
    model as plant, A^d x(k-d) = x(k) - Σ_{i<d} A^i B a(k-1-i), so the estimate depends on the
    past only through x(k), ε and the recent commands (González: ε cancels, ``with_error`` False).
    """
    n, b = general.n, general.bounds
    h, h1, h2 = b.output.high if with_error else 0, b.input.low, b.input.high
    g = general.state
    Ng = general.size
    N = 2 * n + h + h2
    X, E = slice(0, n), slice(n, n + h)
    Z = slice(n + h, 2 * n + h)
    U = slice(2 * n + h, N)
    T = np.zeros((N, Ng))
    T[X] = general.x_now[0]
    for i in range(h):  # ε(k-1-i) = ½ (u(k-1-i-h1) + u(k-1-i-h2)) - a(k-1-i)
        for hj in (h1, h2):
            T[E.start + i, g["commands"].start + i + hj] += 0.5
        T[E.start + i, g["applied"].start + i] -= 1.0
    T[Z, g["observer"]] = np.eye(n)
    for i in range(h2):
        T[U.start + i, g["commands"].start + i] = 1.0
    return T, {"x": X, "delay_error": E, "observer": Z, "commands": U}


def _general_loop(
    ctl: PredictorObserver, plants: list[tuple[np.ndarray, np.ndarray]]
) -> SwitchedLoop:
    """The loop with any plants (A_p, B_p), in the general state of the module docstring."""
    A = np.asarray(ctl.model.A, dtype=float)
    n = A.shape[0]
    bounds = DelayRanges(ctl.output_bounds, ctl.input_bounds)
    h, big = bounds.output.high, int(ctl.window)
    X, Aa = slice(0, n), slice(n, n + h)
    Z = slice(n + h, 2 * n + h)
    U = slice(2 * n + h, 2 * n + h + big)
    N = 2 * n + h + big
    L = np.asarray(ctl.L, dtype=float)

    def window(w: np.ndarray) -> np.ndarray:
        """Columns of a window map (oldest first, u(k-M) … u(k-1)) as u(k-1) … u(k-M)."""
        return np.asarray(w, dtype=float)[..., ::-1]

    r_u = np.zeros(N)  # u(k) = c_ξ ξ + c_u u_w (ρ = 0, no saturation)
    r_u[Z] = np.asarray(ctl.command_state, dtype=float).reshape(-1)
    r_u[U] = window(ctl.command_inputs).reshape(-1)

    def command(j: int) -> np.ndarray:  # row of u(k - j), j >= 0
        if j == 0:
            return r_u
        e = np.zeros(N)
        e[U.start + j - 1] = 1.0
        return e

    model_u = window(ctl.model_inputs)
    model_now = np.asarray(ctl.model_now, dtype=float).reshape(-1)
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
        for d_out in bounds.output.delays:
            est = np.asarray(ctl.estimate_output[d_out], dtype=float) @ x_back(d_out)
            est[:, U] += window(ctl.estimate_inputs[d_out])
            applied_w = window(ctl.estimate_applied[d_out])
            if np.any(applied_w[:, h:]):
                raise ValueError("controller: reads applied inputs older than h2^O")
            if h:
                est[:, Aa] += applied_w[:, :h]
            z_next = L @ est + np.outer(model_now, r_u)
            z_next[:, Z] += A - L
            z_next[:, U] += model_u
            for d_in in bounds.input.delays:
                M = np.zeros((N, N))
                applied = command(d_in)
                M[X, X] = ap
                if h:
                    M[X, Aa.start + h - 1] += bp  # x(k+1-h2) = A_p x(k-h2) + B_p a(k-h2)
                    M[Aa.start] = applied
                    for i in range(1, h):
                        M[Aa.start + i, Aa.start + i - 1] = 1.0
                else:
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
        state={"x_old": X, "applied": Aa, "observer": Z, "commands": U},
        x_now=np.array(x_now),
        u_now=r_u,
    )
