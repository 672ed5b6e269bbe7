"""Stability certificate of the predictor-observer loop (Theorem 1 + Lemma 1) and CCL gain design.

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

Beyond the paper (off by default): ``multipliers="diagonal"`` replaces the identity scalings of
Lemma 1 by one scalar λ_c > 0 per channel (valid because every Δ_c is a full block: λ_c Δ_c =
Δ_c λ_c). It removes the dependence on how γ is split between E and H.

Gain design (El Ghaoui, Oustry, Ait Rami 1997): with X = P⁻¹ the congruence diag(I, I, P⁻¹, I) of
Lemma 1 is linear in (P, X, K̃, L); the non-convex X = P⁻¹ is replaced by [P I; I X] ⪰ 0 and the
iteration min trace(X_k P + P_k X), which reaches 2N exactly when X = P⁻¹.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import cvxpy as cp
import numpy as np

from controllers.base import DelayBounds
from controllers.hinf import fir_hinf_norm

Law = Literal["predicted", "literal"]
Multipliers = Literal["identity", "diagonal"]


def _matrix(value: object, name: str, shape: tuple[int | None, int | None]) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be a numeric matrix") from None
    if arr.ndim == 1 and shape[0] == 1:
        arr = arr[None, :]
    if arr.ndim == 1 and shape[1] == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or any(
        s is not None and s != a for s, a in zip(shape, arr.shape, strict=True)
    ):
        want = tuple("*" if s is None else s for s in shape)
        raise ValueError(f"{name}: must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: every entry must be finite")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class DelayRanges:
    """Both delay ranges of Theorem 1: output (uplink) and input (downlink) [control steps].

    The controllers take each range as a :class:`controllers.base.DelayBounds` (low, high);
    :attr:`output`, :attr:`input` and :meth:`from_bounds` convert between the two forms.

    Attributes:
        h1_out: smallest output delay h1^O >= 0.
        h2_out: largest output delay h2^O >= h1^O.
        h1_in: smallest input delay h1^I >= 0.
        h2_in: largest input delay h2^I >= h1^I.
    """

    h1_out: int
    h2_out: int
    h1_in: int
    h2_in: int

    def __post_init__(self) -> None:
        for name in ("h1_out", "h2_out", "h1_in", "h2_in"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
                raise ValueError(f"{name}: must be an integer number of steps >= 0, got {value!r}")
            object.__setattr__(self, name, int(value))
        if self.h2_out < self.h1_out:
            raise ValueError(
                f"h2_out: must be >= h1_out = {self.h1_out} (bounds out of order), "
                f"got {self.h2_out}"
            )
        if self.h2_in < self.h1_in:
            raise ValueError(
                f"h2_in: must be >= h1_in = {self.h1_in} (bounds out of order), got {self.h2_in}"
            )

    @classmethod
    def from_bounds(cls, output: DelayBounds, input_: DelayBounds) -> DelayRanges:
        """The ranges of a controller's output and input :class:`DelayBounds`."""
        return cls(output.low, output.high, input_.low, input_.high)

    @property
    def output(self) -> DelayBounds:
        """[h1^O, h2^O] as the controllers take it."""
        return DelayBounds(self.h1_out, self.h2_out)

    @property
    def input(self) -> DelayBounds:
        """[h1^I, h2^I] as the controllers take it."""
        return DelayBounds(self.h1_in, self.h2_in)

    @property
    def tau(self) -> int:
        """Width of the input-delay range τ = h2^I - h1^I [steps]."""
        return self.h2_in - self.h1_in

    @property
    def output_delays(self) -> range:
        """Every output delay d^O the certificate must cover."""
        return range(self.h1_out, self.h2_out + 1)


@dataclass(frozen=True)
class Uncertainty:
    """Model uncertainty (ΔA, ΔB) = γ E Δ (H_A, H_B), ‖Δ‖ ≤ 1, and its averaged copy for ep.

    Attributes:
        E: (n, p) left structure.
        H_A: (q, n) right structure of ΔA.
        H_B: (q, m) right structure of ΔB.
        gamma: size γ >= 0.
        E_tilde: (n, n_e) left structure of the averaged uncertainty of the prediction error;
            None means the identity.
        gamma_tilde: its size γ̃ >= 0; None means γ.
    """

    E: np.ndarray
    H_A: np.ndarray
    H_B: np.ndarray
    gamma: float
    E_tilde: np.ndarray | None = None
    gamma_tilde: float | None = None

    def __post_init__(self) -> None:
        e = _matrix(self.E, "E", (None, None))
        n, p = e.shape
        ha = _matrix(self.H_A, "H_A", (None, n))
        hb = _matrix(self.H_B, "H_B", (ha.shape[0], None))
        if p != ha.shape[0] and p == 0:
            raise ValueError("E: must have at least one column")
        et = np.eye(n) if self.E_tilde is None else _matrix(self.E_tilde, "E_tilde", (n, None))
        et.setflags(write=False)
        for name, value in (("gamma", self.gamma), ("gamma_tilde", self.gamma_tilde)):
            if value is not None and (not np.isfinite(value) or value < 0):
                raise ValueError(f"{name}: must be a finite number >= 0, got {value!r}")
        object.__setattr__(self, "E", e)
        object.__setattr__(self, "H_A", ha)
        object.__setattr__(self, "H_B", hb)
        object.__setattr__(self, "E_tilde", et)
        object.__setattr__(self, "gamma", float(self.gamma))
        gt = self.gamma if self.gamma_tilde is None else self.gamma_tilde
        object.__setattr__(self, "gamma_tilde", float(gt))

    @classmethod
    def none(cls, n: int, m: int = 1) -> Uncertainty:
        """No model uncertainty (γ = γ̃ = 0) for an n-state, m-input model."""
        return cls(E=np.eye(n), H_A=np.zeros((n, n)), H_B=np.zeros((n, m)), gamma=0.0)

    @classmethod
    def from_directions(cls, dA: np.ndarray, dB: np.ndarray, band: float) -> Uncertainty:
        """Uncertainty (ΔA, ΔB) = δ·band·(dA, dB) for a scalar |δ| ≤ 1, widened to a full block.

        With E = I and (H_A, H_B) = (dA, dB), {Δ (dA, dB) : ‖Δ‖ ≤ 1} contains every δ (dA, dB)
        with |δ| ≤ 1 (take Δ = δ I), and E = I makes the averaged copy for ep exact (R6).

        Args:
            dA: (n, n) change of A per unit relative change of the uncertain parameter(s).
            dB: (n,) or (n, m) change of B.
            band: relative band, e.g. 0.1 for ±10 %.
        """
        dA = _matrix(dA, "dA", (None, None))
        dB = (
            _matrix(dB, "dB", (dA.shape[0], 1))
            if np.ndim(dB) == 1
            else _matrix(dB, "dB", (dA.shape[0], None))
        )
        return cls(E=np.eye(dA.shape[0]), H_A=dA, H_B=dB, gamma=float(band))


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


def _check_model(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    A = _matrix(A, "A", (None, None))
    n = A.shape[0]
    if A.shape != (n, n):
        raise ValueError(f"A: must be square, got {A.shape}")
    B = _matrix(B, "B", (n, 1)) if np.ndim(B) == 1 else _matrix(B, "B", (n, None))
    if np.linalg.cond(A) > 1e12:
        raise ValueError(
            "A: singular or nearly so (the predictor needs A^{-1}); check dt and the model"
        )
    return A, B


def _mpow(A: np.ndarray, Ainv: np.ndarray, k: int) -> np.ndarray:
    return np.linalg.matrix_power(A, k) if k >= 0 else np.linalg.matrix_power(Ainv, -k)


def predictor_scaling(A: np.ndarray, h1_in: int, h2_in: int) -> np.ndarray:
    """S = (A^{-h1^I} + A^{-h2^I}) / 2, (n, n): Z(k) ≈ S x(k + d^I)."""
    Ainv = np.linalg.inv(A)
    return 0.5 * (_mpow(A, Ainv, -h1_in) + _mpow(A, Ainv, -h2_in))


def predictor_scaling_inv(A: np.ndarray, h1_in: int, h2_in: int) -> np.ndarray:
    """S⁻¹ = 2 A^{h2} (I + A^{h2-h1})⁻¹, computed without inverting the ill-conditioned S."""
    n = A.shape[0]
    return (
        2.0
        * np.linalg.matrix_power(A, h2_in)
        @ np.linalg.inv(np.eye(n) + np.linalg.matrix_power(A, h2_in - h1_in))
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
    pw = {k: _mpow(A, Ainv, k) for k in range(-bounds.h2_in - 2, d + bounds.h2_in + 2)}
    h = (bounds.h1_in, bounds.h2_in)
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
    law: Law = "predicted",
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
        law: ``predicted`` for u = K S⁻¹ Ẑ (default), ``literal`` for the paper's u = K Ẑ.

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
    Kx, Kt = (K, K @ t.Sinv) if law == "predicted" else (K @ t.S, K)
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
        try:
            # "Inaccurate" answers are not trusted blindly: the caller re-checks every answer.
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                self.problem.solve(solver=cp.CLARABEL)
        except cp.SolverError:
            return None
        if self.problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or self.P.value is None:
            return None
        lam = None if self.lam is None else np.asarray(self.lam.value, dtype=float)
        return np.asarray(self.P.value, dtype=float), lam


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


def _blocking_channels(
    ics: list[Interconnection], names: list[str], multipliers: Multipliers, eps: float
) -> list[str]:
    """Channels that make Lemma 1 infeasible at β = 1 on their own (diagnosis of a failure)."""
    out = []
    for name in names:
        sub = [restrict(ic, {name}) for ic in ics]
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
    law: Law = "predicted",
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
        law: ``predicted`` (default) or ``literal``.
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
    ics = [interconnection(A, B, K, L, bounds, unc, d, law) for d in bounds.output_delays]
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
            f"Lemma 1 LMI infeasible at beta = 1 for d^O in [{bounds.h1_out}, {bounds.h2_out}] "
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
        f"one P for all d^O in [{bounds.h1_out}, {bounds.h2_out}], re-checked by eigvalsh",
        sol=(P, lam),
        max_eig=worst,
        prob=prob,
    )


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
    for d in bounds.output_delays:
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
    axis: Literal["in", "out"] = "in",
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
    if axis not in ("in", "out"):
        raise ValueError(f"axis: got {axis!r}; allowed: in, out")
    lo_h2 = bounds.h2_in if axis == "in" else bounds.h2_out
    if isinstance(h2_max, bool) or not isinstance(h2_max, int | np.integer) or h2_max < lo_h2:
        raise ValueError(f"h2_max: must be an integer >= h2_{axis} = {lo_h2}, got {h2_max!r}")

    def widen(h2: int) -> DelayRanges:
        if axis == "in":
            return DelayRanges(bounds.h1_out, bounds.h2_out, bounds.h1_in, h2)
        return DelayRanges(bounds.h1_out, h2, bounds.h1_in, bounds.h2_in)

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
