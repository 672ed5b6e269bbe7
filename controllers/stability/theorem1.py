"""Theorem 1: the predictor-observer loop under bounded delays as a delay-free interconnection M_s.

Theorem 1 writes the closed loop of the uncertain plant with bounded time-varying delays
d^O ∈ [h1^O, h2^O], d^I ∈ [h1^I, h2^I] and the predictor-observer as a delay-free system M_s

    X̄(k+1) = Ā X̄(k) + B̄ W̄(k),   Ȳ(k) = C̄ X̄(k) + D̄ W̄(k),   W̄ = Δ̄ Ȳ,  ‖Δ̄‖ ≤ 1,

with X̄ = [Z(k), x(k-1), u(k-1), e(k)] of size 3n + m, and Δ̄ = diag(Δ, Δ_d, …, Δ_7) a stack of
unit-norm operators (model uncertainty, input-delay error, and the FIR filters whose H∞ norms are
the μ_i). Lemma 1 certifies robust stability with decay rate β if one P > 0 satisfies

    [-β²P  0   ĀᵀP  C̄ᵀ]
    [ *   -I   B̄ᵀP  D̄ᵀ]  < 0      for every d^O ∈ [h1^O, h2^O].
    [ *    *   -P    0 ]
    [ *    *    *   -I ]

The law is u = K S⁻¹ Ẑ with S = (A^{-h1^I} + A^{-h2^I}) / 2 (the paper's K is a gain on x; see
the notes), so the theorem is used with K replaced by K̃ = K S⁻¹; ``law="literal"`` uses K itself.

Resolutions of the printed matrices, each derived from the appendix (numbers refer to the list in
docs/certificate.md):

R1  Υ = ½ Σ_j Σ_{i=0}^{h_j-1} A^{-i-1} B. The printed upper limit h_j does not match Φ_k(h_j),
    whose sum ends at h_j - 1; Z = x + Φ_k(h1) + Φ_k(h2) needs the same limit.
R2  The appendix's F = (A^{-h1} + A^{-h2}) / 2 drops B; F = S B as in the main text.
R3  Ω_k - Ω̄_k = (τ/2) Σ_i A^{d-i-1} B w_d(k-d+i): the factor τ/2 of u(k-d^I) = ½Σu(k-h_j) +
    (τ/2) w_d is lost in the printed equation (omega_diff). Without it the error would not vanish
    for τ = 0.
R4  The printed ṽ = β2 B v and the claim w̃_d = Δ̃_d ṽ, ‖Δ̃_d‖ ≤ 1, do not follow (each w_d(k-d+i)
    is a different signal). We use instead w̃_d = G̃(z) w_d with G̃(z) = (τ/2) Σ_{s=1}^{d} A^{s-1} B
    z^{-s}, so ‖v → w̃_d‖ ≤ μ8 := ‖G̃‖∞. The channel's output is v (m rows, like the other v rows),
    its input w8 = w̃_d / μ8 (n rows).
R5  ep = Z - Z̄ is the Ω-estimation error *plus* the uncertainty part: ep = w̃_d + γ̃ Ẽ w_p. The
    paper puts w̃_d inside y_p, which would scale it by γ̃ and hide it when γ̃ = 0. Hence w̃_d enters
    the e-row of B̄ through L, and y_p holds only the uncertainty terms.
R6  y_p writes A^j H_B, β1 H_A, β3 H_A B: valid only for n-row H. The paper's averaged uncertainty
    is moved across the powers of A (its own assumption); we read the ep channel's structure as the
    state-space directions Ĥ_A = E H_A (n×n), Ĥ_B = E H_B (n×m): y_p ∈ R^n, Δ_p: R^n → R^{n_e}.
    With E = I (the default) this is exactly the paper's H.
R7  The first-order term of (A + ΔÃ)^{d-i-1}(B + ΔB̃) is (d-i-1) A^{d-i-2} ΔÃ B, not C¹_{d} …: the
    binomial coefficient of ep's B-terms is (d-i-1). It is kept inside the filters of μ4 and μ6
    (so D̄ holds -½μ4, -½μ6), and β3 = Σ_{i} (d-i-1) A^{d-i-2}.
R8  x(k-d) = x(k-1) - Σ_{f=1}^{d-1} q(k-f), so μ7 = ‖Σ_{f=1}^{d-1} z^{-f}‖∞ = d - 1 (printed: the
    sum from f = 0, i.e. d).
R9  Ȳ repeats "v(k)" for seven channels: they are the same m-vector; each feeds its own Δ_i
    (v → w_d and v → w1 are m×m; v → w2 … w6 and v → w8 are n×m); q → w7 is n×n.
R10 Channels whose input has no effect (all-zero columns of B̄ and D̄) or whose output is identically
    zero are dropped, repeatedly. This is exact (such a channel cannot change the trajectory) and it
    makes γ = γ̃ = 0, τ = 0 reduce to nominal stability of the two diagonal blocks.
R11 C = I (full-state output): the observer term L(A^d ȳ - C Ẑ) is dimensionally valid only then,
    and A^d C A^{-d} = I.

What is *not* changed: the paper's first-order neglect of products of uncertainties, its
averaging assumption (R6), and μ_i computed per fixed d^O with one common P for all d^O (a
switched-system reading of the time-varying filters). These make the certificate conditional on the
paper's model; docs/certificate.md compares it with simulation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from controllers.base import DelayBounds
from controllers.hinf import fir_hinf_norm
from controllers.predictor_observer import ControlLaw
from controllers.stability.ranges import DelayRanges, Uncertainty, _check_model, _matrix

__all__ = [
    "Channel",
    "Interconnection",
    "drop_unread_states",
    "interconnection",
    "predictor_scaling",
    "predictor_scaling_inv",
    "restrict",
]


@dataclass(frozen=True)
class Channel:
    """One uncertainty channel w = Δ_c y of the interconnection.

    Attributes:
        name: ``delta``, ``d``, ``d_tilde``, ``p`` or ``1`` … ``7`` (the w_i of the paper).
        y: slice of Ȳ feeding Δ_c.
        w: slice of W̄ it returns.
    """

    name: str
    y: slice
    w: slice


@dataclass(frozen=True)
class Interconnection:
    """Theorem 1's M_s for one output delay d^O.

    Attributes:
        d_out: the output delay d^O [steps].
        A_bar: (N, N), state [ζ = S⁻¹Z, x(k-1), u(k-1), e] (N = 3n + m) without the blocks
            dropped by R10.
        B_bar: (N, n_w).
        C_bar: (n_y, N).
        D_bar: (n_y, n_w).
        channels: the kept channels, in the paper's order.
        mu: the μ_i of this d^O (``mu1`` … ``mu8``) and the gain-free factors.
    """

    d_out: int
    A_bar: np.ndarray
    B_bar: np.ndarray
    C_bar: np.ndarray
    D_bar: np.ndarray
    channels: tuple[Channel, ...]
    mu: dict[str, float] = field(default_factory=dict)


def _mpow(A: np.ndarray, Ainv: np.ndarray, k: int) -> np.ndarray:
    return np.linalg.matrix_power(A, k) if k >= 0 else np.linalg.matrix_power(Ainv, -k)


def predictor_scaling(A: np.ndarray, input_bounds: DelayBounds) -> np.ndarray:
    """S = (A^{-h1^I} + A^{-h2^I}) / 2, (n, n): Z(k) ≈ S x(k + d^I), for d^I in [h1^I, h2^I]."""
    Ainv = np.linalg.inv(A)
    return 0.5 * (_mpow(A, Ainv, -input_bounds.low) + _mpow(A, Ainv, -input_bounds.high))


def predictor_scaling_inv(A: np.ndarray, input_bounds: DelayBounds) -> np.ndarray:
    """S⁻¹ = 2 A^{h2} (I + A^{h2-h1})⁻¹, computed without inverting the ill-conditioned S."""
    n = A.shape[0]
    h1, h2 = input_bounds.low, input_bounds.high
    return (
        2.0
        * np.linalg.matrix_power(A, h2)
        @ np.linalg.inv(np.eye(n) + np.linalg.matrix_power(A, h2 - h1))
    )


@dataclass(frozen=True)
class _Terms:
    """Gain-free blocks of M_s for one d^O (what the CCL design keeps fixed)."""

    n: int
    m: int
    A: np.ndarray
    B: np.ndarray
    F: np.ndarray
    S: np.ndarray
    Sinv: np.ndarray
    Upsilon: np.ndarray
    beta1: np.ndarray
    beta2: np.ndarray
    beta3: np.ndarray
    mu: dict[str, float]


def _terms(A: np.ndarray, B: np.ndarray, bounds: DelayRanges, unc: Uncertainty, d: int) -> _Terms:
    n, m = B.shape
    Ainv = np.linalg.inv(A)
    h = (bounds.input.low, bounds.input.high)
    pw = {k: _mpow(A, Ainv, k) for k in range(-h[1] - 2, d + h[1] + 2)}
    S = 0.5 * (pw[-h[0]] + pw[-h[1]])
    # S⁻¹ = 2 A^{h2} (I + A^{h2-h1})⁻¹: the bracket has eigenvalues in [1, 2], unlike S.
    Sinv = 2.0 * pw[h[1]] @ np.linalg.inv(np.eye(n) + pw[h[1] - h[0]])
    F = S @ B  # R2
    Upsilon = 0.5 * sum(pw[-i - 1] @ B for hj in h for i in range(hj))  # R1
    Upsilon = np.zeros((n, m)) + Upsilon
    Ha_hat = unc.E @ unc.H_A  # R6
    Hb_hat = unc.E @ unc.H_B
    beta1 = d * pw[d - 1] if d >= 1 else np.zeros((n, n))
    beta2 = sum((pw[j] for j in range(d)), np.zeros((n, n)))
    beta3 = sum((j * pw[j - 1] for j in range(1, d)), np.zeros((n, n)))  # R7

    # μ1: ½ Σ_j Σ_{f=1}^{h_j-1} z^{-f}
    t1 = np.zeros(max(h) + 1)
    for hj in h:
        t1[1:hj] += 0.5
    # μ2: ½ Σ_j Σ_{i=0}^{h_j-1} Σ_{f=1}^{h_j-i-1} A^{-i-1} B z^{-f}
    t2 = np.zeros((max(h) + 1, n, m))
    for hj in h:
        for i in range(hj):
            for f in range(1, hj - i):
                t2[f] += 0.5 * pw[-i - 1] @ B

    def ep_taps(hj: int, which: str) -> np.ndarray:
        taps = np.zeros((d + hj + 1, n, m))
        for i in range(d):
            coef = (
                pw[d - i - 1] @ Hb_hat if which == "B" else (d - i - 1) * pw[d - i - 2] @ Ha_hat @ B
            )
            for f in range(1, d + hj - i):
                taps[f] += coef
        return taps

    t8 = np.zeros((d + 1, n, m))
    for s in range(1, d + 1):
        t8[s] = 0.5 * bounds.tau * pw[s - 1] @ B  # R3, R4
    mu = {
        "mu1": fir_hinf_norm(t1),
        "mu2": fir_hinf_norm(t2),
        "mu3": fir_hinf_norm(ep_taps(h[0], "B")),
        "mu4": fir_hinf_norm(ep_taps(h[0], "A")),
        "mu5": fir_hinf_norm(ep_taps(h[1], "B")),
        "mu6": fir_hinf_norm(ep_taps(h[1], "A")),
        "mu7": float(max(d - 1, 0)),  # R8
        "mu8": fir_hinf_norm(t8),
    }
    return _Terms(n, m, A, B, F, S, Sinv, Upsilon, beta1, beta2, beta3, mu)


# Channel layout: (name, output size, input size) as functions of (n, m, q, p, n_e). R9.
_CHANNELS = ("delta", "d", "d_tilde", "p", "1", "2", "3", "4", "5", "6", "7")


def _layout(n: int, m: int, unc: Uncertainty) -> list[tuple[str, int, int]]:
    q, p = unc.H_A.shape[0], unc.E.shape[1]
    ne = unc.E_tilde.shape[1]
    sizes = {
        "delta": (q, p),
        "d": (m, m),
        "d_tilde": (m, n),
        "p": (n, ne),
        "1": (m, m),
        "2": (m, n),
        "3": (m, n),
        "4": (m, n),
        "5": (m, n),
        "6": (m, n),
        "7": (n, n),
    }
    return [(c, *sizes[c]) for c in _CHANNELS]


def _blocks(
    t: _Terms, unc: Uncertainty, tau: int, Kx: object, Kt: object, L: object
) -> tuple[list, dict, dict, dict, list[tuple[str, int, int]]]:
    """Block rows of Ā, B̄ columns, C̄ rows and D̄ blocks of Theorem 1 in coordinates ζ = S⁻¹Z.

    Z = S ζ is a change of state coordinates (it leaves Lemma 1's feasibility unchanged, with
    P_ζ = Sᵀ P_Z S), taken because S = (A^{-h1}+A^{-h2})/2 is badly conditioned when A has fast
    modes (cs55: cond(S) ≈ 1e11 for h^I ∈ [4, 8]) and S⁻¹(A + F K̃)S = A + B K is then exact.

    Args:
        t: the gain-free terms of one d^O.
        unc: the model uncertainty.
        tau: τ = h2^I - h1^I.
        Kx: (m, n) gain on ζ: u = Kx ζ̂ (K for the default law); array or cvxpy expression.
        Kt: (m, n) gain on Z: K̃ = Kx S⁻¹.
        L: (n, n) observer gain.
    """
    n, m = t.n, t.m
    lay = _layout(n, m, unc)
    mu = t.mu
    I_n, I_m = np.eye(n), np.eye(m)

    def zero(r: int, c: int) -> np.ndarray:
        return np.zeros((r, c))

    st = [n, n, m, n]  # ζ, x(k-1), u(k-1), e
    A_rows = [
        [t.A + t.B @ Kx, zero(n, n), zero(n, m), -(t.B @ Kt)],
        [t.S, zero(n, n), -t.Upsilon, zero(n, n)],
        [Kx, zero(m, n), zero(m, m), -Kt],
        [zero(n, n), zero(n, n), zero(n, m), t.A - L],  # R11
    ]
    g, gt = unc.gamma, unc.gamma_tilde
    Ha_hat, Hb_hat = unc.E @ unc.H_A, unc.E @ unc.H_B
    col = {name: wi for name, _, wi in lay}
    B_cols: dict[str, list] = {name: [zero(s, col[name]) for s in st] for name in col}
    B_cols["delta"][0] = g * t.Sinv @ unc.E
    B_cols["delta"][3] = g * unc.E
    B_cols["d"][0] = 0.5 * tau * t.Sinv @ t.B
    B_cols["d"][3] = 0.5 * tau * t.B
    B_cols["d_tilde"][3] = mu["mu8"] * L  # R4, R5
    B_cols["p"][3] = gt * (L @ unc.E_tilde)
    B_cols["2"][1] = mu["mu2"] * I_n
    q = unc.H_A.shape[0]
    v_row = [Kx, zero(m, n), -I_m, -Kt]
    C_rows: dict[str, list] = {
        "delta": [unc.H_A @ t.S, zero(q, n), unc.H_B - unc.H_A @ t.Upsilon, zero(q, n)],
        "p": [zero(n, n), t.beta1 @ Ha_hat, t.beta2 @ Hb_hat + t.beta3 @ Ha_hat @ t.B, zero(n, n)],
        "7": [t.S, -I_n, -t.Upsilon, zero(n, n)],
    }
    for name in ("d", "d_tilde", "1", "2", "3", "4", "5", "6"):
        C_rows[name] = v_row
    yrow = {name: yi for name, yi, _ in lay}
    D = {(r, c): zero(yrow[r], col[c]) for r in col for c in col}
    D[("delta", "d")] = 0.5 * tau * unc.H_B
    D[("delta", "1")] = -mu["mu1"] * unc.H_B
    D[("delta", "2")] = mu["mu2"] * unc.H_A
    for k in ("3", "4", "5", "6"):
        D[("p", k)] = -0.5 * mu[f"mu{k}"] * I_n  # R7
    D[("p", "7")] = -mu["mu7"] * (t.beta1 @ Ha_hat)  # R8
    D[("7", "2")] = mu["mu2"] * I_n
    return A_rows, B_cols, C_rows, D, lay


def _nz(x: object) -> bool:
    return not isinstance(x, np.ndarray) or bool(np.any(x))


def _prune(
    A_rows: list, B_cols: dict, C_rows: dict, D: dict, names: list[str]
) -> tuple[list[int], list[str]]:
    """State blocks and channels that can change the trajectory (R10).

    A channel is dropped when its input reaches no kept state or output, or its output is
    identically zero; a one-step-memory state block (zero diagonal block) is dropped when no other
    kept state and no kept output reads it (x(k-1) without model uncertainty). Both are exact:
    what is dropped cannot act on the rest.
    """
    keep, states = list(names), [0, 1, 2, 3]
    changed = True
    while changed:
        changed = False
        for c in list(keep):
            w_used = any(_nz(B_cols[c][s]) for s in states) or any(_nz(D[(r, c)]) for r in keep)
            y_live = any(_nz(C_rows[c][s]) for s in states) or any(_nz(D[(c, k)]) for k in keep)
            if not (w_used and y_live):
                keep.remove(c)
                changed = True
        for s in list(states):
            read = any(_nz(A_rows[r][s]) for r in states if r != s) or any(
                _nz(C_rows[c][s]) for c in keep
            )
            # Only a pure one-step memory (zero diagonal block) may go: it has no dynamics.
            if not read and not _nz(A_rows[s][s]):
                states.remove(s)
                changed = True
    return states, keep


def interconnection(
    A: np.ndarray,
    B: np.ndarray,
    K: np.ndarray,
    L: np.ndarray,
    bounds: DelayRanges,
    unc: Uncertainty,
    d_out: int,
    law: ControlLaw = "s-inverse",
) -> Interconnection:
    """Assemble Theorem 1's Ā, B̄, C̄, D̄ for one output delay.

    Args:
        A: (n, n) discrete state matrix (invertible).
        B: (n,) or (n, m) input matrix.
        K: (m, n) state-feedback gain of the law u = K S⁻¹ Ẑ.
        L: (n, n) observer gain.
        bounds: the delay bounds.
        unc: the model uncertainty.
        d_out: the output delay d^O [steps].
        law: ``s-inverse`` for u = K S⁻¹ Ẑ (default), ``literal`` for the paper's u = K Ẑ.

    Returns:
        The interconnection with the non-trivial channels only (R10).
    """
    A, B = _check_model(A, B)
    n, m = B.shape
    K = _matrix(K, "K", (m, n))
    L = _matrix(L, "L", (n, n))
    if unc.E.shape[0] != n or unc.H_B.shape[1] != m:
        raise ValueError(
            f"E, H_B: must have n = {n} rows and m = {m} columns, "
            f"got {unc.E.shape}, {unc.H_B.shape}"
        )
    t = _terms(A, B, bounds, unc, d_out)
    Kx, Kt = (K, K @ t.Sinv) if law == "s-inverse" else (K @ t.S, K)
    A_rows, B_cols, C_rows, D, lay = _blocks(t, unc, bounds.tau, Kx, Kt, L)
    states, keep = _prune(A_rows, B_cols, C_rows, D, [c for c, _, _ in lay])
    return _assemble_numeric(d_out, A_rows, B_cols, C_rows, D, lay, states, keep, t.mu)


def _assemble_numeric(d, A_rows, B_cols, C_rows, D, lay, states, keep, mu) -> Interconnection:
    size = {c: (yi, wi) for c, yi, wi in lay}
    A_bar = np.block([[A_rows[r][s] for s in states] for r in states])
    N = A_bar.shape[0]
    B_bar = (
        np.hstack([np.vstack([B_cols[c][s] for s in states]) for c in keep])
        if keep
        else np.zeros((N, 0))
    )
    C_bar = (
        np.vstack([np.hstack([C_rows[c][s] for s in states]) for c in keep])
        if keep
        else np.zeros((0, N))
    )
    D_bar = np.block([[D[(r, c)] for c in keep] for r in keep]) if keep else np.zeros((0, 0))
    chans, yo, wo = [], 0, 0
    for c in keep:
        yi, wi = size[c]
        chans.append(Channel(c, slice(yo, yo + yi), slice(wo, wo + wi)))
        yo, wo = yo + yi, wo + wi
    return Interconnection(d, A_bar, B_bar, C_bar, D_bar, tuple(chans), dict(mu))


def restrict(ic: Interconnection, names: set[str]) -> Interconnection:
    """The interconnection with only the named channels (the others' Δ set to 0)."""
    keep = [ch for ch in ic.channels if ch.name in names]
    ys = (
        np.concatenate([np.arange(ic.C_bar.shape[0])[ch.y] for ch in keep]).astype(int)
        if keep
        else np.zeros(0, int)
    )
    ws = (
        np.concatenate([np.arange(ic.B_bar.shape[1])[ch.w] for ch in keep]).astype(int)
        if keep
        else np.zeros(0, int)
    )
    chans, yo, wo = [], 0, 0
    for ch in keep:
        ny, nw = ch.y.stop - ch.y.start, ch.w.stop - ch.w.start
        chans.append(Channel(ch.name, slice(yo, yo + ny), slice(wo, wo + nw)))
        yo, wo = yo + ny, wo + nw
    return Interconnection(
        ic.d_out,
        ic.A_bar,
        ic.B_bar[:, ws],
        ic.C_bar[ys],
        ic.D_bar[np.ix_(ys, ws)],
        tuple(chans),
        ic.mu,
    )


def drop_unread_states(ics: list[Interconnection]) -> list[Interconnection]:
    """The interconnections without the state coordinates nothing reads, for every d^O alike.

    A coordinate is dropped when no state (itself included) and no output reads it, for any of
    the ``ics``, repeatedly, as in R10: a pure one-step memory such as x(k-1) once the channels
    that read it are gone (:func:`restrict`). Exact for Lemma 1: with P = diag(P_kept, εI) the
    dropped part contributes O(ε). It matters numerically: x(k-1) is written as S ζ − Υ u(k-1)
    with the A^{-h} terms (‖S‖ ≈ 1e11 for the CS55 at h^I ∈ [4, 8]), and kept as a dead state
    it makes the solver call infeasible a channel that has no effect at all.
    """
    states = np.arange(ics[0].A_bar.shape[0])
    while True:
        read = np.zeros(len(states), dtype=bool)
        for ic in ics:
            a_sub = ic.A_bar[np.ix_(states, states)]
            read |= np.any(a_sub != 0, axis=0) | np.any(ic.C_bar[:, states] != 0, axis=0)
        if read.all():
            break
        states = states[read]
    return [
        Interconnection(
            ic.d_out,
            ic.A_bar[np.ix_(states, states)],
            ic.B_bar[states],
            ic.C_bar[:, states],
            ic.D_bar,
            ic.channels,
            ic.mu,
        )
        for ic in ics
    ]
