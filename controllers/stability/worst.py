"""The other side of the bracket: delay sequences that make the switched loop decay slowest.

For a periodic sequence of modes σ_1 … σ_p, ρ(M_{σ_p} ⋯ M_{σ_1})^{1/p} is a lower bound on the
joint spectral radius; a value above 1 is a delay sequence under which the loop grows. The search
is

1. exhaustive over every period p <= ``period`` (words up to rotation: the first letter is the
   smallest), with branch and bound: in a norm ‖·‖ where every mode has ‖M_i‖ <= b, a prefix Π of
   length l cannot lead to a product of length L with ρ^{1/L} above the best found when
   (‖Π‖ b^{L-l})^{1/L} is not; the norm is the certificate's ‖·‖_P when one is given;
2. local search for longer periods up to ``local_period``: from the best word tiled to the length
   and from random words, change one letter at a time while ρ^{1/p} grows.

With several plants the sequence keeps one plant (parameters do not switch).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from controllers.stability.switched import SwitchedLoop

__all__ = ["WorstSequence", "worst_sequence"]


@dataclass(frozen=True)
class WorstSequence:
    """The slowest-decaying periodic delay sequence found.

    Attributes:
        rho: ρ(product)^{1/p} of the sequence: the joint spectral radius is at least this.
        sequence: the (d^O, d^I) pairs of one period, in the order they act.
        plant: index of the plant it was found for.
        exhaustive_period: every period up to this one was searched exhaustively.
        local_period: longest period tried by local search (0: none).
        n_products: products whose spectral radius was computed.
        seconds: wall time [s].
    """

    rho: float
    sequence: tuple[tuple[int, int], ...]
    plant: int
    exhaustive_period: int
    local_period: int
    n_products: int
    seconds: float

    @property
    def period(self) -> int:
        """Length of the sequence."""
        return len(self.sequence)

    def describe(self, limit: int = 12) -> str:
        """The sequence as text, e.g. ``(4,3) (7,5)`` (shortened past ``limit`` pairs)."""
        pairs = [f"({o},{i})" for o, i in self.sequence]
        more = f" … ({len(pairs)} pairs)" if len(pairs) > limit else ""
        return " ".join(pairs[:limit]) + more


def _radius(products: np.ndarray) -> np.ndarray:
    return np.abs(np.linalg.eigvals(products)).max(axis=-1)


def _exhaustive(T: np.ndarray, period: int, best: float, best_word: tuple[int, ...]):
    """Branch and bound over words up to ``period`` letters in the (transformed) modes T."""
    m = T.shape[0]
    b = float(np.linalg.norm(T, 2, axis=(1, 2)).max())
    n_eval = 0

    def bounded(norms: np.ndarray, length: int) -> np.ndarray:
        """Prefixes whose extensions may still beat ``best`` at some length <= period."""
        keep = np.zeros(len(norms), dtype=bool)
        with np.errstate(divide="ignore"):
            ln = np.log(np.maximum(norms, 1e-300))
        for L in range(length + 1, period + 1):
            keep |= (ln + (L - length) * np.log(b)) / L > np.log(best) + 1e-12
        return keep

    # frontier: words (k, l) and their products Π = T_{w_l} ⋯ T_{w_1} (k, N, N)
    words = np.arange(m)[:, None]
    prods = T.copy()
    chunk = 4096
    for length in range(2, period + 1):
        keep = bounded(np.linalg.norm(prods, 2, axis=(1, 2)), length - 1)
        words, prods = words[keep], prods[keep]
        last = length == period
        new_w, new_p = [], []
        for c in range(m):  # append letter c >= the first letter (one rotation per necklace)
            parents = np.flatnonzero(words[:, 0] <= c)
            for s in range(0, len(parents), chunk):
                sel = parents[s : s + chunk]
                kids = T[c] @ prods[sel]
                r = _radius(kids) ** (1.0 / length)
                n_eval += len(kids)
                j = int(np.argmax(r))
                if r[j] > best:
                    best, best_word = float(r[j]), (*(int(w) for w in words[sel[j]]), c)
                if not last:  # the last level is only evaluated, never stored
                    new_w.append(np.hstack([words[sel], np.full((len(sel), 1), c)]))
                    new_p.append(kids)
        if last or not new_w:
            break
        words, prods = np.vstack(new_w), np.concatenate(new_p)
    return best, best_word, n_eval


def _primitive(word: tuple[int, ...]) -> tuple[int, ...]:
    """The shortest root r of a word w = r^k (same ρ^{1/p})."""
    p = len(word)
    for q in range(1, p):
        if p % q == 0 and word == word[:q] * (p // q):
            return word[:q]
    return word


def _product(T: np.ndarray, word: np.ndarray) -> np.ndarray:
    out = np.eye(T.shape[1])
    for w in word:
        out = T[w] @ out
    return out


def _local(T: np.ndarray, word: np.ndarray, max_sweeps: int = 50) -> tuple[float, np.ndarray, int]:
    """Coordinate ascent on ρ(product)^{1/p}, one letter at a time."""
    p, m = len(word), T.shape[0]
    word = word.copy()
    n_eval = 0
    cur = float(_radius(_product(T, word)[None])[0]) ** (1.0 / p)
    for _ in range(max_sweeps):
        improved = False
        for i in range(p):
            # ρ(Suf T_c Pre) = ρ(T_c Pre Suf): one product per position, m candidates.
            pre = _product(T, word[:i])
            suf = _product(T, word[i + 1 :])
            cand = np.einsum("cij,jk->cik", T, pre @ suf)
            r = _radius(cand) ** (1.0 / p)
            n_eval += m
            c = int(np.argmax(r))
            if r[c] > cur * (1 + 1e-12) and c != word[i]:
                word[i], cur, improved = c, float(r[c]), True
        if not improved:
            break
    return cur, word, n_eval


def worst_sequence(
    loop: SwitchedLoop,
    *,
    period: int = 6,
    local_period: int = 0,
    restarts: int = 4,
    P: np.ndarray | None = None,
    seed: int = 0,
) -> WorstSequence:
    """Search delay sequences for the largest ρ(product)^{1/p}.

    Args:
        loop: the switched system.
        period: exhaustive search over every period up to this [steps].
        local_period: local search for the periods period+1 … local_period (0: none).
        restarts: random starting words per period of the local search (besides the tiled best).
        P: (N, N) a Lyapunov matrix (e.g. a certificate's) whose norm prunes the exhaustive search;
            default the identity.
        seed: seed of the random starts.

    Returns:
        The worst sequence found.

    Raises:
        ValueError: for a period < 1, a local period below zero, or restarts < 0.
    """
    for name, value, low in (("period", period, 1), ("local_period", local_period, 0)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
            raise ValueError(f"{name}: must be an integer >= {low}, got {value!r}")
    if isinstance(restarts, bool) or not isinstance(restarts, int) or restarts < 0:
        raise ValueError(f"restarts: must be an integer >= 0, got {restarts!r}")
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    if P is None:
        R, Rinv = np.eye(loop.size), np.eye(loop.size)
    else:
        R = np.linalg.cholesky(0.5 * (P + P.T)).T  # ‖ξ‖_P = ‖R ξ‖
        Rinv = np.linalg.inv(R)
    overall = (-1.0, (), 0)
    n_eval = 0
    for plant in sorted(set(loop.plant_index)):
        idx = np.array([i for i, p in enumerate(loop.plant_index) if p == plant])
        T = np.einsum("ij,mjk,kl->mil", R, loop.matrices[idx], Rinv)
        r1 = _radius(T)
        n_eval += len(T)
        j = int(np.argmax(r1))
        best, word, k = _exhaustive(T, period, float(r1[j]), (j,))
        n_eval += k
        for p in range(period + 1, local_period + 1):
            starts = [np.resize(np.array(word), p)]
            starts += [rng.integers(0, len(T), size=p) for _ in range(restarts)]
            for s in starts:
                r, w, k = _local(T, s)
                n_eval += k
                if r > best:
                    best, word = r, tuple(int(x) for x in w)
        if best > overall[0]:
            overall = (best, tuple(int(idx[w]) for w in word), plant)
    rho, word, plant = overall
    word = _primitive(word)
    return WorstSequence(
        rho=float(rho),
        sequence=tuple(loop.modes[w] for w in word),
        plant=int(plant),
        exhaustive_period=int(period),
        local_period=int(max(local_period, 0) if local_period > period else 0),
        n_products=int(n_eval),
        seconds=time.perf_counter() - t0,
    )
