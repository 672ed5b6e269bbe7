"""CCL gain design: gains (K, L) that satisfy Lemma 1, and the largest delay range they cover.

Gain design (El Ghaoui, Oustry, Ait Rami 1997): with X = P⁻¹ the congruence diag(I, I, P⁻¹, I) of
Lemma 1 is linear in (P, X, K̃, L); the non-convex X = P⁻¹ is replaced by [P I; I X] ⪰ 0 and the
iteration min trace(X_k P + P_k X), which reaches 2N exactly when X = P⁻¹.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, get_args

import cvxpy as cp
import numpy as np

from controllers.base import DelayBounds
from controllers.stability.lemma1 import Certificate, certify
from controllers.stability.ranges import DelayRanges, Uncertainty, _check_model, _matrix
from controllers.stability.theorem1 import _blocks, _prune, _terms

__all__ = [
    "Axis",
    "Design",
    "DesignInfeasible",
    "RangeDesign",
    "design_ccl",
    "design_largest_range",
]

# Which told bound a range design widens: h2^I (in) or h2^O (out).
Axis = Literal["in", "out"]


@dataclass(frozen=True)
class Design:
    """Result of the CCL gain design.

    Attributes:
        K: (m, n) gain of u = K S⁻¹ Ẑ.
        L: (n, n) observer gain.
        certificate: the analysis certificate of (K, L) (re-solved, not the design LMI).
        iterations: CCL iterations run.
        history: trace(X_k P + P_k X) - 2N per iteration (0 ⇔ X = P⁻¹).
    """

    K: np.ndarray
    L: np.ndarray
    certificate: Certificate
    iterations: int
    history: tuple[float, ...]


class DesignInfeasible(RuntimeError):
    """No gains came out of the design: its LMI is infeasible, or the solver failed."""


def design_ccl(
    A: np.ndarray,
    B: np.ndarray,
    bounds: DelayRanges,
    unc: Uncertainty | None = None,
    *,
    beta: float = 0.999,
    K0: np.ndarray | None = None,
    L0: np.ndarray | None = None,
    max_iter: int = 30,
    gain_bound: float = 50.0,
) -> Design:
    """Gains K, L satisfying Lemma 1 (identity multipliers) by cone complementarity linearisation.

    The LMI of Lemma 1 after the congruence diag(I, I, P⁻¹, I),

        [-β²P 0 Āᵀ C̄ᵀ; 0 -I B̄ᵀ D̄ᵀ; Ā B̄ -X 0; C̄ D̄ 0 -I] ≺ 0,  [P I; I X] ⪰ 0,

    is linear in (P, X, K, L) since Ā, B̄, C̄ are affine in K (through K and K S⁻¹) and L. CCL
    iterates min trace(X_k P + P_k X) over it; each iterate's gains are certified by
    :func:`certify` and the first certified one is returned.

    Args:
        A: (n, n) invertible state matrix.
        B: (n,) or (n, m) input matrix.
        bounds: delay bounds [steps].
        unc: model uncertainty, None for none.
        beta: decay rate imposed in the design LMI.
        K0: (m, n) gain that fixes which channels exist (default: a small stabilising guess).
        L0: (n, n) observer gain for the same purpose.
        max_iter: CCL iterations.
        gain_bound: bound on the entries of K and L (keeps the iteration away from huge gains).

    Raises:
        ValueError: for bad input (names the argument and what is allowed).
        DesignInfeasible: when the design LMI itself is infeasible, or the solver fails on the
            first CCL step.
    """
    if isinstance(max_iter, bool) or not isinstance(max_iter, int | np.integer) or max_iter < 1:
        raise ValueError(f"max_iter: must be an integer >= 1, got {max_iter!r}")
    if not (np.isfinite(beta) and 0 < beta <= 1):
        raise ValueError(f"beta: must be a decay rate in (0, 1], got {beta!r}")
    if not (np.isfinite(gain_bound) and gain_bound > 0):
        raise ValueError(f"gain_bound: must be > 0, got {gain_bound!r}")
    A, B = _check_model(A, B)
    n, m = B.shape
    unc = Uncertainty.none(n, m) if unc is None else unc
    K0 = -0.1 * np.ones((m, n)) if K0 is None else _matrix(K0, "K0", (m, n))
    L0 = 0.5 * np.eye(n) if L0 is None else _matrix(L0, "L0", (n, n))
    Kv = cp.Variable((m, n))
    Lv = cp.Variable((n, n))
    cons = [cp.abs(Kv) <= gain_bound, cp.abs(Lv) <= gain_bound]
    structure = []
    for d in bounds.output.delays:
        t = _terms(A, B, bounds, unc, d)
        A_num, Bc, Cr, Dd, lay = _blocks(t, unc, bounds.tau, K0, K0 @ t.Sinv, L0)
        states, keep = _prune(A_num, Bc, Cr, Dd, [c for c, _, _ in lay])
        A_rows, Bc, Cr, Dd, lay = _blocks(t, unc, bounds.tau, Kv, Kv @ t.Sinv, Lv)
        structure.append((A_rows, Bc, Cr, Dd, states, keep))
    N = sum((n, n, m, n)[s] for s in structure[0][4])
    P = cp.Variable((N, N), symmetric=True)
    X = cp.Variable((N, N), symmetric=True)
    cons += [cp.bmat([[P, np.eye(N)], [np.eye(N), X]]) >> 0]
    for A_rows, Bc, Cr, Dd, states, keep in structure:
        Ab = cp.bmat([[A_rows[r][s] for s in states] for r in states])
        if not keep:  # τ = 0 without uncertainty: no channel, Lemma 1 is plain Lyapunov
            Mx = cp.bmat([[-(beta**2) * P, Ab.T], [Ab, -X]])
            cons.append(0.5 * (Mx + Mx.T) << -1e-7 * np.eye(2 * N))
            continue
        Bb = cp.bmat([[Bc[c][r] for c in keep] for r in states])
        Cb = cp.bmat([[Cr[c][s] for s in states] for c in keep])
        Db = np.block([[Dd[(r, c)] for c in keep] for r in keep])
        nw, ny = Db.shape[1], Db.shape[0]
        Mx = cp.bmat(
            [
                [-(beta**2) * P, np.zeros((N, nw)), Ab.T, Cb.T],
                [np.zeros((nw, N)), -np.eye(nw), Bb.T, Db.T],
                [Ab, Bb, -X, np.zeros((N, ny))],
                [Cb, Db, np.zeros((ny, N)), -np.eye(ny)],
            ]
        )
        cons.append(0.5 * (Mx + Mx.T) << -1e-7 * np.eye(Mx.shape[0]))
    Pk = cp.Parameter((N, N), symmetric=True)
    Xk = cp.Parameter((N, N), symmetric=True)
    prob = cp.Problem(cp.Minimize(cp.trace(Xk @ P + Pk @ X)), cons)
    start = cp.Problem(cp.Minimize(cp.trace(P + X)), cons)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        start.solve(solver=cp.CLARABEL)
    if start.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        raise DesignInfeasible(f"the design LMI is infeasible at beta = {beta} ({start.status})")
    history: list[float] = []
    last = None
    for it in range(1, max_iter + 1):
        Pk.value, Xk.value = _sym(P.value), _sym(X.value)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            prob.solve(solver=cp.CLARABEL)
        if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            break
        history.append(float(prob.value) - 2 * N)
        K, L = np.array(Kv.value), np.array(Lv.value)
        cert = certify(A, B, K, L, bounds, unc, diagnose=False)
        last = Design(K, L, cert, it, tuple(history))
        if cert.certified:
            return last
    if last is None:
        raise DesignInfeasible("the CCL iteration's solver failed on its first step")
    return last


def _sym(M: np.ndarray) -> np.ndarray:
    return 0.5 * (M + M.T)


@dataclass(frozen=True)
class RangeDesign:
    """Result of :func:`design_largest_range`.

    Attributes:
        design: the certified design of the largest range found (None when even the start failed).
        bounds: the delay ranges it is certified for (None likewise).
        tried: (h2, certified) per candidate, in the order tried.
    """

    design: Design | None
    bounds: DelayRanges | None
    tried: tuple[tuple[int, bool], ...]


def design_largest_range(
    A: np.ndarray,
    B: np.ndarray,
    bounds: DelayRanges,
    unc: Uncertainty | None = None,
    *,
    axis: Axis = "in",
    h2_max: int,
    progress: Callable[[int, bool], None] | None = None,
    **ccl: object,
) -> RangeDesign:
    """Gains certified for the largest h2^I (or h2^O) in [bounds' h2, h2_max], by bisection.

    Every candidate runs :func:`design_ccl` from the same start; a candidate counts only if the
    analysis certificate of its gains holds. The bisection assumes that a range which CCL cannot
    certify is not certified by any larger one (nested ranges are harder); it starts from the given
    bounds, which must themselves be certified for a result.

    Args:
        A: (n, n) invertible state matrix.
        B: (n,) or (n, m) input matrix.
        bounds: the smallest ranges the gains must cover [steps].
        unc: model uncertainty, None for none.
        axis: ``in`` to widen h2^I, ``out`` to widen h2^O.
        h2_max: largest h2 tried [steps].
        progress: called with (h2, certified) after each candidate.
        **ccl: passed to :func:`design_ccl` (beta, K0, L0, max_iter, gain_bound).

    Raises:
        ValueError: for an axis other than in/out, or h2_max below the bounds' h2.
    """
    if axis not in get_args(Axis):
        raise ValueError(f"axis: got {axis!r}; allowed: {', '.join(get_args(Axis))}")
    lo_h2 = (bounds.input if axis == "in" else bounds.output).high
    if isinstance(h2_max, bool) or not isinstance(h2_max, int | np.integer) or h2_max < lo_h2:
        h2 = "h2^I" if axis == "in" else "h2^O"
        raise ValueError(
            f"h2_max: must be an integer >= the bounds' {h2} = {lo_h2}, got {h2_max!r}"
        )

    def widen(h2: int) -> DelayRanges:
        if axis == "in":
            return DelayRanges(bounds.output, DelayBounds(bounds.input.low, h2))
        return DelayRanges(DelayBounds(bounds.output.low, h2), bounds.input)

    tried: list[tuple[int, bool]] = []

    def attempt(h2: int) -> Design | None:
        try:
            des = design_ccl(A, B, widen(h2), unc, **ccl)  # type: ignore[arg-type]
        except DesignInfeasible:  # the design LMI itself is infeasible: not certified
            des = None
        ok = des is not None and des.certificate.certified
        tried.append((h2, ok))
        if progress is not None:
            progress(h2, ok)
        return des if ok else None

    best = attempt(lo_h2)
    if best is None:
        return RangeDesign(None, None, tuple(tried))
    best_h2, hi = lo_h2, int(h2_max) + 1  # invariant: best_h2 certified, hi not (or untried end)
    while hi - best_h2 > 1:
        mid = (best_h2 + hi) // 2
        got = attempt(mid)
        if got is None:
            hi = mid
        else:
            best, best_h2 = got, mid
    return RangeDesign(best, widen(best_h2), tuple(tried))
