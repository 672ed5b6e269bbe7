"""Quadratic Lyapunov certificate of the switched loop: a bound β on its joint spectral radius.

For ξ(k+1) = M_{σ(k)} ξ(k) with σ(k) any sequence of modes (delay pairs, and plants for the
robust variant), ``common`` seeks one P ≻ 0 with

    M_iᵀ P M_i ⪯ β² P   for every mode i,

so ‖ξ(k)‖_P <= β^k ‖ξ(0)‖_P under every delay sequence: the joint spectral radius is at most β.
``mode-dependent`` (Daafouz, Riedinger, Iung 2002) lets P depend on the mode the loop is in,

    M_iᵀ P_j M_i ⪯ β² P_i   for every pair of modes (i, j),

with V(k) = ξ(k)ᵀ P_{σ(k)} ξ(k); it holds whenever a common P does and may hold where none does.
β is bisected between the largest spectral radius of the M_i (no smaller β is possible) and 1;
each P the solver returns lowers the top of the bracket to its own tight β (a generalised
eigenvalue), and every answer is re-checked with eigvalsh before it counts.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, get_args

import cvxpy as cp
import numpy as np

from controllers.stability.lemma1 import solve_feasibility
from controllers.stability.switched import SwitchedLoop

__all__ = [
    "MAX_BLOCKS",
    "MAX_STATES",
    "SwitchedCertificate",
    "certify_switched",
    "recheck_switched",
    "size_refusal",
    "tight_beta",
]

Lyapunov = Literal["common", "mode-dependent"]

# The size limit of the LMI (an interior-point solve costs about blocks × (N(N+1)/2)^3): the
# paper-sim bounds are N = 20 with 12 blocks (common) or 144 (mode-dependent), 1-40 s per solve
# on 2 shared cores; N = 29 with 39 blocks takes about 12 s per solve.
MAX_STATES = 40
MAX_BLOCKS = 200  # matrix inequalities: modes (common P) or modes² (mode-dependent)


def size_refusal(n_states: int, n_modes: int, lyapunov: str = "common") -> str | None:
    """Why an LMI of this size is refused (None when it is within the limit).

    Args:
        n_states: N, the dimension of ξ.
        n_modes: number of M_i.
        lyapunov: ``common`` (n_modes inequalities) or ``mode-dependent`` (n_modes²).
    """
    blocks = n_modes if lyapunov == "common" else n_modes * n_modes
    if n_states <= MAX_STATES and blocks <= MAX_BLOCKS:
        return None
    return (
        f"the switched system has N = {n_states} states and {n_modes} modes "
        f"({blocks} matrix inequalities of size {n_states} for a {lyapunov} P); the limit is "
        f"N <= {MAX_STATES} and at most {MAX_BLOCKS} inequalities"
    )


@dataclass(frozen=True)
class SwitchedCertificate:
    """Verdict of the switched-loop certificate.

    Attributes:
        certified: True only if an LMI solution with β < 1 passed the re-check.
        beta: the smallest certified β (NaN when not certified): ‖ξ(k)‖ decays at least as β^k.
        reason: one line saying why.
        lyapunov: ``common`` or ``mode-dependent``.
        max_eig: largest eigenvalue of the re-checked LMI matrices at β, scaled by ‖P‖ (negative
            when certified, NaN when no solution).
        P: (n_P, N, N) the Lyapunov matrices (one for ``common``), or None.
        spectral_radius: max over modes of ρ(M_i): no β below it can be certified.
        worst_mode: the mode index of that spectral radius.
        n_states: N, the dimension of ξ.
        n_modes: number of M_i (delay pairs × plants).
        n_solves: LMI solves.
        seconds: wall time [s].
    """

    certified: bool
    beta: float
    reason: str
    lyapunov: str
    max_eig: float
    P: np.ndarray | None
    spectral_radius: float
    worst_mode: int
    n_states: int
    n_modes: int
    n_solves: int
    seconds: float

    def summary(self) -> str:
        """One human-readable line."""
        if self.certified:
            return (
                f"CERTIFIED (switched loop, {self.lyapunov} P): every delay sequence within the "
                f"bounds decays at least as beta^k, beta = {self.beta:.5f}; {self.reason}"
            )
        return f"NOT CERTIFIED (switched loop, {self.lyapunov} P): {self.reason}"


def tight_beta(mats: np.ndarray, P: np.ndarray) -> float:
    """The smallest β for which a given P satisfies the LMI (generalised eigenvalues).

    Args:
        mats: (n_modes, N, N).
        P: (1, N, N) common or (n_modes, N, N) mode-dependent, positive definite.
    """
    best = 0.0
    chol = [np.linalg.cholesky(0.5 * (p + p.T)) for p in P]
    for i, M in enumerate(mats):
        Ri = np.linalg.inv(chol[0] if len(P) == 1 else chol[i])
        for Pj in P:
            Q = Ri @ M.T @ Pj @ M @ Ri.T
            best = max(best, float(np.linalg.eigvalsh(0.5 * (Q + Q.T)).max()))
    return float(np.sqrt(best))


def recheck_switched(mats: np.ndarray, P: np.ndarray, beta: float) -> float:
    """Largest eigenvalue of M_iᵀ P_j M_i - β² P_i (all pairs) and of -P_i, scaled by max ‖P_i‖.

    Args:
        mats: (n_modes, N, N).
        P: (1, N, N) common or (n_modes, N, N) mode-dependent.
        beta: decay rate.

    Returns:
        A number < 0 exactly when every inequality holds strictly in floating point.
    """
    P = 0.5 * (P + np.transpose(P, (0, 2, 1)))
    scale = max(1.0, float(np.abs(P).max()))
    worst = float(max(np.linalg.eigvalsh(-p).max() for p in P))
    for i, M in enumerate(mats):
        Pi = P[0] if len(P) == 1 else P[i]
        for Pj in P:
            Q = M.T @ Pj @ M - beta**2 * Pi
            worst = max(worst, float(np.linalg.eigvalsh(0.5 * (Q + Q.T)).max()))
    return worst / scale


class _Lmi:
    """The LMI in β² as a cvxpy parameter: built once, solved at each bisection step."""

    def __init__(self, mats: np.ndarray, lyapunov: Lyapunov, eps: float) -> None:
        n_m, N = mats.shape[0], mats.shape[1]
        n_p = 1 if lyapunov == "common" else n_m
        self.P = [cp.Variable((N, N), symmetric=True) for _ in range(n_p)]
        self.b2 = cp.Parameter(nonneg=True)
        eye = np.eye(N)
        cons = [p >> eye for p in self.P]  # fixes the scale of the homogeneous problem
        for i, M in enumerate(mats):
            Pi = self.P[0 if n_p == 1 else i]
            for Pj in self.P:
                Q = M.T @ Pj @ M - self.b2 * Pi
                cons.append(0.5 * (Q + Q.T) << -eps * eye)
        self.problem = cp.Problem(cp.Minimize(0), cons)
        self.n_solves = 0

    def solve(self, beta: float) -> np.ndarray | None:
        self.b2.value = beta**2
        self.n_solves += 1
        if not solve_feasibility(self.problem):
            return None
        if any(p.value is None for p in self.P):
            return None
        return np.array([np.asarray(p.value, dtype=float) for p in self.P])


def certify_switched(
    loop: SwitchedLoop,
    *,
    lyapunov: Lyapunov = "common",
    beta_tol: float = 2e-4,
    max_solves: int = 6,
    eps: float = 1e-9,
    progress: Callable[[str], None] | None = None,
) -> SwitchedCertificate:
    """Bound the joint spectral radius of the switched loop by a quadratic Lyapunov function.

    Args:
        loop: the switched system (:func:`controllers.stability.switched.switched_loop`).
        lyapunov: ``common`` (one P) or ``mode-dependent`` (one P per mode).
        beta_tol: bisection tolerance on β.
        max_solves: at most this many LMI solves (each costs seconds for N = 20).
        eps: strictness of the LMIs (P ⪰ I fixes the scale).
        progress: called with one line after each LMI solve.

    Returns:
        The certificate. ``certified`` is True only when the LMI is feasible at some β <= 1 and
        the returned P passes :func:`recheck_switched` at ``beta``: the smallest β found by the
        bisection (to ``beta_tol`` or ``max_solves``), each accepted step re-checked.

    Raises:
        ValueError: for an unknown ``lyapunov``, a tolerance outside (0, 0.1], or a system
            beyond the size limit (:func:`size_refusal`).
    """
    if lyapunov not in get_args(Lyapunov):
        raise ValueError(f"lyapunov: got {lyapunov!r}; allowed: {', '.join(get_args(Lyapunov))}")
    refusal = size_refusal(loop.size, len(loop.matrices), lyapunov)
    if refusal:
        raise ValueError(refusal)
    if not (np.isfinite(beta_tol) and 0 < beta_tol <= 0.1):
        raise ValueError(f"beta_tol: must be in (0, 0.1], got {beta_tol!r}")
    t0 = time.perf_counter()
    mats = loop.matrices
    radii = np.array([np.abs(np.linalg.eigvals(M)).max() for M in mats])
    worst_mode = int(np.argmax(radii))
    rho = float(radii[worst_mode])

    def result(ok, beta, reason, P=None, max_eig=float("nan"), n_solves=0):
        return SwitchedCertificate(
            certified=ok,
            beta=beta if ok else float("nan"),
            reason=reason,
            lyapunov=lyapunov,
            max_eig=max_eig,
            P=P,
            spectral_radius=rho,
            worst_mode=worst_mode,
            n_states=loop.size,
            n_modes=len(mats),
            n_solves=n_solves,
            seconds=time.perf_counter() - t0,
        )

    if rho >= 1.0:
        d_o, d_i = loop.modes[worst_mode]
        return result(
            False,
            np.nan,
            f"the constant delay pair d^O = {d_o}, d^I = {d_i} is unstable on its own "
            f"(spectral radius {rho:.5f})",
        )
    lmi = _Lmi(mats, lyapunov, eps)

    def feasible(beta: float):
        t_solve = time.perf_counter()
        P = lmi.solve(beta)
        got = None
        if P is not None:
            # The P found at this β is often good for a smaller one: its own tight β.
            tight = min(beta, tight_beta(mats, P) * (1 + 1e-6))
            for b in (tight, beta):
                worst = recheck_switched(mats, P, b)
                if worst < 0:
                    got = P, worst, b
                    break
        if progress is not None:
            verdict = "infeasible" if got is None else f"feasible, tight beta {got[2]:.6f}"
            progress(
                f"LMI solve {lmi.n_solves} (at most {max_solves}) at beta = {beta:.6f}: "
                f"{verdict} ({time.perf_counter() - t_solve:.1f} s)"
            )
        return got

    # Bisection on [ρ, 1]; each feasible answer lowers the top to its P's own tight β.
    lo, hi, best = rho, 1.0, None
    mid = 0.5 * (lo + hi)
    while lmi.n_solves < max_solves:
        got = feasible(mid)
        if got is None:
            lo = mid
            if best is None and mid < 1.0:
                mid = 1.0  # is there any certificate at all?
                continue
            if best is None:
                break
        else:
            best, hi = got, got[2]
        if hi - lo <= beta_tol:
            break
        mid = 0.5 * (lo + hi)
    if best is None:
        return result(
            False,
            np.nan,
            f"no {lyapunov} quadratic Lyapunov function at beta = 1 for {len(mats)} modes "
            f"(N = {loop.size}; largest spectral radius {rho:.5f})",
            n_solves=lmi.n_solves,
        )
    P, worst, hi = best
    return result(
        True,
        hi,
        f"{len(mats)} modes ({loop.bounds.describe()}"
        f"{'' if len(set(loop.plant_index)) == 1 else f', {len(set(loop.plant_index))} plants'}"
        f"), N = {loop.size}, largest spectral radius {rho:.5f}, re-checked by eigvalsh",
        P=P,
        max_eig=worst,
        n_solves=lmi.n_solves,
    )
