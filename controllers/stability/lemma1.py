"""Lemma 1's LMI on Theorem 1's interconnection: one P for all d^O, decay-rate bisection, re-check.

Lemma 1 certifies robust stability with decay rate β if one P > 0 satisfies

    [-β²P  0   ĀᵀP  C̄ᵀ]
    [ *   -I   B̄ᵀP  D̄ᵀ]  < 0      for every d^O ∈ [h1^O, h2^O].
    [ *    *   -P    0 ]
    [ *    *    *   -I ]

Every feasible answer of the solver is re-checked with eigvalsh before it counts.

Beyond the paper (off by default): ``multipliers="diagonal"`` replaces the identity scalings of
Lemma 1 by one scalar λ_c > 0 per channel (valid because every Δ_c is a full block: λ_c Δ_c =
Δ_c λ_c). It removes the dependence on how γ is split between E and H.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from typing import Literal

import cvxpy as cp
import numpy as np

from controllers.predictor_observer import ControlLaw
from controllers.stability.ranges import DelayRanges, Uncertainty, _check_model
from controllers.stability.theorem1 import (
    _CHANNELS,
    Interconnection,
    drop_unread_states,
    interconnection,
    restrict,
)

__all__ = ["Certificate", "certify", "lemma1_matrix", "recheck", "solve_feasibility"]

Multipliers = Literal["identity", "diagonal"]


def lemma1_matrix(
    ic: Interconnection, P: np.ndarray, beta: float, lam: np.ndarray | None = None
) -> np.ndarray:
    """Lemma 1's matrix (symmetric, size 2N + n_w + n_y); negative definite ⇔ the LMI holds.

    Args:
        ic: the interconnection of one d^O.
        P: (N, N) the Lyapunov matrix.
        beta: decay rate.
        lam: (n_channels,) channel multipliers; None for the identity (the paper's Lemma 1).
    """
    nw, ny = ic.B_bar.shape[1], ic.C_bar.shape[0]
    Lw, Ly = _multiplier_diag(ic, lam)
    N = ic.A_bar.shape[0]
    M = np.zeros((2 * N + nw + ny,) * 2)
    a, b, c = slice(0, N), slice(N, N + nw), slice(N + nw, 2 * N + nw)
    d = slice(2 * N + nw, 2 * N + nw + ny)
    M[a, a] = -(beta**2) * P
    M[b, b] = -np.diag(Lw)
    M[c, c] = -P
    M[d, d] = -np.diag(Ly)
    M[a, c] = ic.A_bar.T @ P
    M[a, d] = ic.C_bar.T * Ly
    M[b, c] = ic.B_bar.T @ P
    M[b, d] = ic.D_bar.T * Ly
    return np.triu(M) + np.triu(M, 1).T


def _multiplier_diag(ic: Interconnection, lam: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    nw, ny = ic.B_bar.shape[1], ic.C_bar.shape[0]
    if lam is None:
        return np.ones(nw), np.ones(ny)
    Lw, Ly = np.empty(nw), np.empty(ny)
    for ch, value in zip(ic.channels, lam, strict=True):
        Lw[ch.w], Ly[ch.y] = value, value
    return Lw, Ly


@dataclass(frozen=True)
class Certificate:
    """Verdict of Theorem 1 + Lemma 1.

    Attributes:
        certified: True only if an LMI solution passed the numerical re-check.
        beta: smallest certified decay rate (NaN when not certified).
        margin: 1 - β (0 when not certified): how much contraction per step is left.
        reason: one line saying why.
        max_eig: largest eigenvalue of Lemma 1's matrix over all d^O with the returned P (negative
            when certified; NaN when no solution).
        P: (N, N) Lyapunov matrix of the certified β, or None.
        multipliers: channel multipliers (ones for the identity), or None.
        spectral_radius: max over d^O of ρ(Ā): no β below it can be certified.
        mu: per d^O, the μ_i used.
        channels: per d^O, the names of the kept channels.
        n_solves: number of LMI solves.
        seconds: wall time [s].
    """

    certified: bool
    beta: float
    margin: float
    reason: str
    max_eig: float
    P: np.ndarray | None
    multipliers: np.ndarray | None
    spectral_radius: float
    mu: dict[int, dict[str, float]]
    channels: dict[int, tuple[str, ...]]
    n_solves: int
    seconds: float

    def summary(self) -> str:
        """One human-readable line."""
        if self.certified:
            return (
                f"CERTIFIED: decay rate beta = {self.beta:.4f} (margin {self.margin:.4f}), "
                f"max eig of Lemma 1 matrix {self.max_eig:.2e}; {self.reason}"
            )
        return f"NOT CERTIFIED: {self.reason}"


class _LmiProblem:
    """Lemma 1 for all d^O with one P, decay rate as a cvxpy parameter (built once, solved often).

    The solved form is the Schur complement of Lemma 1 with respect to its last two blocks,
    [ĀᵀPĀ - β²P + C̄ᵀΛC̄, ĀᵀPB̄ + C̄ᵀΛD̄; *, B̄ᵀPB̄ + D̄ᵀΛD̄ - Λ] ⪯ -εI: equivalent for P ≻ 0, Λ ≻ 0,
    and about half the size.
    """

    def __init__(self, ics: list[Interconnection], multipliers: Multipliers, eps: float) -> None:
        self.ics = ics
        N = ics[0].A_bar.shape[0]
        names = sorted({ch.name for ic in ics for ch in ic.channels}, key=_CHANNELS.index)
        self.names = names
        self.P = cp.Variable((N, N), symmetric=True)
        self.b2 = cp.Parameter(nonneg=True)
        self.lam = cp.Variable(len(names)) if multipliers == "diagonal" else None
        cons = [self.P >> eps * np.eye(N)]
        if self.lam is not None:
            cons.append(self.lam >= 1e-6)
        for ic in ics:
            Ab, Bb, Cb, Db = ic.A_bar, ic.B_bar, ic.C_bar, ic.D_bar
            nw, ny = Bb.shape[1], Cb.shape[0]
            if self.lam is None:
                Ly = np.eye(ny)
                Lw = np.eye(nw)
                CL, DL = Cb.T @ Cb, Db.T @ Db
                CD = Cb.T @ Db
            else:
                idx = [names.index(ch.name) for ch in ic.channels]
                Ty = np.zeros((ny, len(names)))
                Tw = np.zeros((nw, len(names)))
                for ch, j in zip(ic.channels, idx, strict=True):
                    Ty[ch.y, j] = 1.0
                    Tw[ch.w, j] = 1.0
                Ly = cp.diag(Ty @ self.lam)
                Lw = cp.diag(Tw @ self.lam)
                CL, DL, CD = Cb.T @ Ly @ Cb, Db.T @ Ly @ Db, Cb.T @ Ly @ Db
            M11 = Ab.T @ self.P @ Ab - self.b2 * self.P + CL
            M12 = Ab.T @ self.P @ Bb + CD
            M22 = Bb.T @ self.P @ Bb + DL - Lw
            M = cp.bmat([[M11, M12], [M12.T, M22]])
            M = 0.5 * (M + M.T)
            cons.append(M << -eps * np.eye(N + nw))
        self.problem = cp.Problem(cp.Minimize(0), cons)
        self.n_solves = 0

    def solve(self, beta: float) -> tuple[np.ndarray, np.ndarray | None] | None:
        self.b2.value = beta**2
        self.n_solves += 1
        if not solve_feasibility(self.problem) or self.P.value is None:
            return None
        lam = None if self.lam is None else np.asarray(self.lam.value, dtype=float)
        return np.asarray(self.P.value, dtype=float), lam


def solve_feasibility(problem: cp.Problem) -> bool:
    """Solve an LMI feasibility problem with Clarabel; True when the solver found a point.

    "Inaccurate" answers count as found: they are not trusted blindly, every caller re-checks
    the matrices it gets with eigvalsh.
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            problem.solve(solver=cp.CLARABEL)
    except cp.SolverError:
        return False
    return problem.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)


def _blocking_channels(
    ics: list[Interconnection], names: list[str], multipliers: Multipliers, eps: float
) -> list[str]:
    """Channels that make Lemma 1 infeasible at β = 1 on their own (diagnosis of a failure)."""
    out = []
    for name in names:
        sub = drop_unread_states([restrict(ic, {name}) for ic in ics])
        prob = _LmiProblem(sub, multipliers, eps)
        if prob.solve(1.0) is None:
            out.append(name)
    return out


def recheck(
    ics: list[Interconnection], P: np.ndarray, beta: float, lam_by_name: dict[str, float] | None
) -> float:
    """Largest eigenvalue over all d^O of Lemma 1's matrix, scaled by its norm (< 0 ⇔ holds)."""
    P = 0.5 * (P + P.T)
    worst = float(np.linalg.eigvalsh(-P).max())  # P must be positive definite too
    worst /= max(1.0, np.abs(P).max())
    for ic in ics:
        lam = (
            None if lam_by_name is None else np.array([lam_by_name[ch.name] for ch in ic.channels])
        )
        M = lemma1_matrix(ic, P, beta, lam)
        worst = max(worst, float(np.linalg.eigvalsh(M).max()) / max(1.0, np.abs(M).max()))
    return worst


def certify(
    A: np.ndarray,
    B: np.ndarray,
    K: np.ndarray,
    L: np.ndarray,
    bounds: DelayRanges,
    unc: Uncertainty | None = None,
    *,
    law: ControlLaw = "s-inverse",
    multipliers: Multipliers = "identity",
    beta_tol: float = 1e-3,
    eps: float = 1e-7,
    diagnose: bool = True,
) -> Certificate:
    """Check Theorem 1 + Lemma 1 for given gains and delay bounds; bisect the decay rate.

    Args:
        A: (n, n) discrete state matrix (invertible); a model object with attributes A, B is also
            accepted in place of A (B then None).
        B: (n,) or (n, m) input matrix.
        K: (m, n) controller gain (law u = K S⁻¹ Ẑ unless ``law="literal"``).
        L: (n, n) observer gain.
        bounds: delay bounds [steps].
        unc: model uncertainty; None for none.
        law: ``s-inverse`` (default) or ``literal``.
        multipliers: ``identity`` (the paper's Lemma 1) or ``diagonal`` (one scalar per channel).
        beta_tol: bisection tolerance on β.
        eps: strictness of the LMIs.
        diagnose: on failure, find the channels that are infeasible alone (one more LMI solve
            per channel; the design's inner loop turns it off).

    Returns:
        The certificate. ``certified`` is True only when the LMI is feasible at β = 1 (with the
        strictness ``eps``) and the returned P passes the numerical re-check; ``beta`` is then
        the smallest decay rate found by bisection (to ``beta_tol``), each accepted step
        re-checked too.
    """
    t0 = time.perf_counter()
    if B is None and hasattr(A, "A") and hasattr(A, "B"):
        A, B = A.A, A.B
    A, B = _check_model(A, B)
    n, m = B.shape
    unc = Uncertainty.none(n, m) if unc is None else unc
    ics = [interconnection(A, B, K, L, bounds, unc, d, law) for d in bounds.output.delays]
    ho = bounds.output
    mu = {ic.d_out: ic.mu for ic in ics}
    chans = {ic.d_out: tuple(ch.name for ch in ic.channels) for ic in ics}
    rho = max(float(np.abs(np.linalg.eigvals(ic.A_bar)).max()) for ic in ics)

    def result(ok: bool, beta: float, reason: str, sol=None, max_eig=float("nan"), prob=None):
        P, lam = (None, None) if sol is None else sol
        return Certificate(
            certified=ok,
            beta=beta if ok else float("nan"),
            margin=1.0 - beta if ok else 0.0,
            reason=reason,
            max_eig=max_eig,
            P=P,
            multipliers=None
            if sol is None
            else (np.ones(len(ics[0].channels)) if lam is None else lam),
            spectral_radius=rho,
            mu=mu,
            channels=chans,
            n_solves=0 if prob is None else prob.n_solves,
            seconds=time.perf_counter() - t0,
        )

    if rho >= 1.0:
        return result(
            False,
            np.nan,
            f"Ā has spectral radius {rho:.4f} >= 1 for some d^O: the nominal loop is unstable",
        )
    prob = _LmiProblem(ics, multipliers, eps)

    def feasible(beta: float):
        sol = prob.solve(beta)
        if sol is None:
            return None
        P, lam = sol
        lam_by = None if lam is None else dict(zip(prob.names, lam, strict=True))
        worst = recheck(ics, P, beta, lam_by)
        if worst >= 0:
            return None
        lam_ch = None if lam is None else np.array([lam_by[ch.name] for ch in ics[0].channels])
        return (P, lam_ch), worst

    hi_beta = 1.0
    top = feasible(hi_beta)
    if top is None:
        alone = _blocking_channels(ics, prob.names, multipliers, eps) if diagnose else None
        why = (
            ""
            if alone is None
            else (
                f"; alone infeasible: {', '.join(alone)}"
                if alone
                else "; each channel alone is feasible"
            )
        )
        return result(
            False,
            np.nan,
            f"Lemma 1 LMI infeasible at beta = 1 for d^O in [{ho.low}, {ho.high}] "
            f"(spectral radius of Ā {rho:.4f}; channels {', '.join(prob.names)}{why})",
            prob=prob,
        )
    best, lo = top, rho
    while hi_beta - lo > beta_tol:
        mid = 0.5 * (lo + hi_beta)
        got = feasible(mid)
        if got is None:
            lo = mid
        else:
            hi_beta, best = mid, got
    (P, lam), worst = best
    return result(
        True,
        hi_beta,
        f"one P for all d^O in [{ho.low}, {ho.high}], re-checked by eigvalsh",
        sol=(P, lam),
        max_eig=worst,
        prob=prob,
    )
