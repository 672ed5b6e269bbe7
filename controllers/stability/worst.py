"""The other side of the bracket: delay sequences that make the switched loop decay slowest.

For a periodic sequence of modes σ_1 … σ_p, ρ(M_{σ_p} ⋯ M_{σ_1})^{1/p} is a lower bound on the
joint spectral radius; a value above 1 is a delay sequence under which the loop grows. The search
is

1. exhaustive over every period p <= ``period`` (words up to rotation: the first letter is the
   smallest), with branch and bound (Gripenberg's, with a relative tolerance δ): in a norm ‖·‖
   (the certificate's ‖·‖_P when one is given), a prefix Π of length l with first letter a
   cannot lead to a product of length L with ρ^{1/L} above best·(1 + δ) when
   (‖Π‖ b_a^{L-l})^{1/L} is not, b_a = max_{c >= a} ‖M_c‖ (the letters to come are >= a);
   δ = 0 is exact. max_i ‖M_i‖ is itself an upper bound on the joint spectral radius: once it is
   within δ of the best found, the bracket is closed and the search stops;
2. local search for longer periods up to ``local_period``: from the best word tiled to the length
   and from random words, change one letter at a time while ρ^{1/p} grows.

With several plants the sequence keeps one plant (parameters do not switch).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from controllers.stability.switched import SwitchedLoop

__all__ = ["MAX_FRONTIER_BYTES", "WorstSequence", "search_refusal", "worst_sequence"]

# The exhaustive search keeps the products of every word one letter short of ``period`` (when
# nothing is pruned): Σ_{j<=m} j^{period-2} words (first letter the smallest) of N × N floats,
# twice while they are joined. Their worst case is limited (the paper-sim bounds at period 6:
# 60 710 products of 20 × 20, 0.39 GB).
MAX_FRONTIER_BYTES = 1 << 30


def frontier_bytes(n_modes: int, n_states: int, period: int) -> int:
    """Peak memory of the products the exhaustive search stores, when nothing is pruned [bytes].

    The words of period - 1 letters, Σ_{j<=m} j^{period-2}, each an N × N float64 product,
    twice (the level's pieces and their concatenation); nothing for a period below 3.
    """
    if period < 3:
        return 0
    words = sum(j ** (period - 2) for j in range(1, n_modes + 1))
    return 2 * words * n_states * n_states * 8


def search_refusal(n_modes: int, n_states: int, period: int) -> str | None:
    """Why an exhaustive search to ``period`` is refused (None when within the limit).

    Args:
        n_modes: the delay pairs of one plant.
        n_states: N.
        period: the period asked for.
    """
    need = frontier_bytes(n_modes, n_states, period)
    if need <= MAX_FRONTIER_BYTES:
        return None
    fits = max(
        (p for p in range(1, period) if frontier_bytes(n_modes, n_states, p) <= MAX_FRONTIER_BYTES),
        default=1,
    )
    return (
        f"the exhaustive search to period {period} over {n_modes} modes of N = {n_states} may "
        f"hold {need / 2**30:.3g} GB of products; the limit is {MAX_FRONTIER_BYTES / 2**30:g} GB "
        f"(period <= {fits} here)"
    )


@dataclass(frozen=True)
class WorstSequence:
    """The slowest-decaying periodic delay sequence found.

    Attributes:
        rho: ρ(product)^{1/p} of the sequence: the joint spectral radius is at least this.
        sequence: the (d^O, d^I) pairs of one period, in the order they act.
        plant: index of the plant it was found for.
        exhaustive_period: every period up to this one is covered by the exhaustive search: no
            sequence of such a period has ρ^{1/p} above ``rho``·(1 + ``tol``).
        local_period: longest period tried by local search (0: none).
        n_products: products whose spectral radius was computed.
        seconds: wall time [s].
        tol: the relative tolerance δ of the exhaustive search (0: exact, up to a float slack
            of 1e-12).
        upper: an upper bound on the joint spectral radius, the largest ‖M_i‖ in the norm the
            search prunes with (‖·‖_P: the certificate's β without its float margin).
        bracket_closed: ``upper`` <= ``rho``·(1 + ``tol``): the joint spectral radius is in
            [``rho``, ``upper``], so no sequence of any period does better than ``upper``.
        searched_period: the longest period whose products were formed; below
            ``exhaustive_period`` when the search stopped early (the bracket closed, or the bound
            pruned every longer word).
    """

    rho: float
    sequence: tuple[tuple[int, int], ...]
    plant: int
    exhaustive_period: int
    local_period: int
    n_products: int
    seconds: float
    tol: float = 0.0
    upper: float = float("inf")
    bracket_closed: bool = False
    searched_period: int = 0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.tol) and self.tol >= 0):
            raise ValueError(f"tol: must be a finite number >= 0, got {self.tol!r}")
        if not self.rho <= self.upper:
            raise ValueError(f"upper: must be >= rho = {self.rho!r}, got {self.upper!r}")
        if not 0 <= self.searched_period <= self.exhaustive_period:
            raise ValueError(
                f"searched_period: must be in [0, {self.exhaustive_period}], "
                f"got {self.searched_period!r}"
            )

    @property
    def search(self) -> str:
        """What the exhaustive part established: ``exhaustive``, ``within tol``, ``bracket closed``.

        ``exhaustive``: no sequence of period <= ``exhaustive_period`` beats ``rho`` (up to 1e-12);
        ``within tol``: none beats ``rho``·(1 + ``tol``); ``bracket closed``: the joint spectral
        radius itself is at most ``upper`` <= ``rho``·(1 + ``tol``) (any period).
        """
        if self.bracket_closed:
            return "bracket closed"
        return "exhaustive" if self.tol <= _FLOAT_SLACK else "within tol"

    def claim(self) -> str:
        """One line saying what the search established, for the command's output."""
        p, tol = self.exhaustive_period, f"{max(self.tol, _FLOAT_SLACK):.3g}"
        if self.bracket_closed:
            gap = self.upper / self.rho - 1.0 if self.rho > 0 else 0.0  # 0: nilpotent modes
            stop = (
                f"the exhaustive search stopped after period {self.searched_period}"
                if self.searched_period < p
                else f"exhaustive to period {p}"
            )
            text = (
                f"bracket closed: the joint spectral radius is in [{self.rho:.6f}, "
                f"{self.upper:.6f}] (relative width {gap:.1e} <= tol {tol}), so no sequence of "
                f"any period has rho^(1/p) above {self.upper:.6f}; {stop}"
            )
        elif self.search == "exhaustive":
            text = f"exhaustive to period {p}: no sequence of period <= {p} does better"
        else:
            text = (
                f"exhaustive to period {p} within tol {tol}: no sequence of period <= {p} has "
                f"rho^(1/p) above {self.rho:.6f} x (1 + {tol})"
            )
        if self.local_period:
            text += f"; local search for periods {p + 1} to {self.local_period}"
        return text

    @property
    def period(self) -> int:
        """Length of the sequence."""
        return len(self.sequence)

    def describe(self, limit: int = 12) -> str:
        """The sequence as text, e.g. ``(4,3) (7,5)`` (shortened past ``limit`` pairs)."""
        pairs = [f"({o},{i})" for o, i in self.sequence]
        more = f" … ({len(pairs)} pairs)" if len(pairs) > limit else ""
        return " ".join(pairs[:limit]) + more


_FLOAT_SLACK = 1e-12  # relative: a bound within this of the best prunes (float rounding)


def _ln(x: np.ndarray | float) -> np.ndarray:
    """The natural logarithm, 0 (a nilpotent product) taken as 1e-300 rather than -inf."""
    return np.log(np.maximum(x, 1e-300))


def _radius(products: np.ndarray) -> np.ndarray:
    return np.abs(np.linalg.eigvals(products)).max(axis=-1)


def _exhaustive(
    T: np.ndarray,
    period: int,
    best: float,
    best_word: tuple[int, ...],
    tol: float,
    progress: Callable[[str], None] | None = None,
) -> tuple[float, tuple[int, ...], int, int]:
    """Branch and bound over words up to ``period`` letters in the (transformed) modes T.

    A prefix is pruned when no extension of it up to ``period`` letters can have ρ^{1/L} above
    best·(1 + tol); the search stops as soon as max_i ‖T_i‖ (an upper bound on the joint
    spectral radius) is itself within that slack of the best found.

    Returns:
        The best ρ^{1/L} and its word, the number of spectral radii computed, and the longest
        word length whose products were formed (below ``period`` when it stopped early).
    """
    m = T.shape[0]
    ln_norm = _ln(np.linalg.norm(T, 2, axis=(1, 2)))
    slack = max(float(np.log1p(tol)), _FLOAT_SLACK)
    # A word's letters are >= its first (one rotation per necklace): after a first letter a the
    # letters to come are bounded by the largest ‖T_c‖ over c >= a.
    ext = np.maximum.accumulate(ln_norm[::-1])[::-1]
    n_eval, searched = 0, 1

    def beats(ln_bound: np.ndarray) -> np.ndarray:
        return ln_bound > _ln(best) + slack

    # frontier: words (k, l), their products Π = T_{w_l} ⋯ T_{w_1} (k, N, N) and a bound on
    # ln ‖Π‖ (the exact norm is computed only for prefixes the bound alone does not prune)
    words = np.arange(m)[:, None]
    prods = T.copy()
    ln_prod = ln_norm.copy()
    exact = True
    chunk = 4096
    last_line = time.perf_counter()
    for length in range(2, period + 1):
        if ext[0] <= _ln(best) + slack:
            break  # max ‖T_i‖ <= best·(1 + tol): nothing longer can do better
        prefix = length - 1

        def promising(ln_p: np.ndarray, first: np.ndarray, prefix: int = prefix) -> np.ndarray:
            # (ln ‖Π‖ + (L - l) e) / L is monotone in L: the ends of (l, period] suffice
            e = ext[first]
            return beats(
                np.maximum((ln_p + e) / (prefix + 1), (ln_p + (period - prefix) * e) / period)
            )

        keep = promising(ln_prod, words[:, 0])
        words, prods, ln_prod = words[keep], prods[keep], ln_prod[keep]
        if not exact:
            ln_prod = _ln(np.linalg.norm(prods, 2, axis=(1, 2)))
            keep = promising(ln_prod, words[:, 0])
            words, prods, ln_prod = words[keep], prods[keep], ln_prod[keep]
        if len(words) == 0:
            break
        searched = length
        last = length == period
        new_w, new_p, new_ln = [], [], []
        for c in range(m):  # append letter c >= the first letter (one rotation per necklace)
            if progress is not None and time.perf_counter() - last_line > 5.0:
                last_line = time.perf_counter()
                progress(
                    f"worst search: period {length} of {period}, last letter {c + 1} of {m}, "
                    f"{n_eval} products"
                )
            parents = np.flatnonzero(words[:, 0] <= c)
            for s in range(0, len(parents), chunk):
                sel = parents[s : s + chunk]
                kids = T[c] @ prods[sel]
                ln_kid = ln_norm[c] + ln_prod[sel]  # ρ(kid) <= ‖T_c‖ ‖Π‖
                need = np.flatnonzero(beats(ln_kid / length))
                if len(need):
                    r = _radius(kids[need]) ** (1.0 / length)
                    n_eval += len(need)
                    j = int(np.argmax(r))
                    if r[j] > best:
                        best = float(r[j])
                        best_word = (*(int(w) for w in words[sel[need[j]]]), c)
                if not last:  # the last level is only evaluated, never stored
                    new_w.append(np.hstack([words[sel], np.full((len(sel), 1), c)]))
                    new_p.append(kids)
                    new_ln.append(ln_kid)
        if progress is not None:
            last_line = time.perf_counter()
            progress(
                f"worst search: period {length} of {period} searched, {n_eval} products, "
                f"best rho^(1/p) {best:.6f}"
            )
        if last or not new_w:
            break
        words, prods, ln_prod = np.vstack(new_w), np.concatenate(new_p), np.concatenate(new_ln)
        exact = False
    return best, best_word, n_eval, searched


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
    tol: float = 0.0,
    progress: Callable[[str], None] | None = None,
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
        tol: relative tolerance δ of the exhaustive search: a prefix is pruned when no extension
            of it can have ρ^{1/p} above best·(1 + δ), and the search stops when max_i ‖M_i‖
            (in that norm, an upper bound on the joint spectral radius) is within it of the best;
            0 is exact.
        progress: called with one line after each period of the exhaustive search.

    Returns:
        The worst sequence found, with what the search established (:attr:`WorstSequence.search`).

    Raises:
        ValueError: for a period < 1, a local period below zero, restarts < 0, a tolerance
            that is not a finite number >= 0, or a search beyond the memory limit
            (:func:`search_refusal`).
    """
    for name, value, low in (("period", period, 1), ("local_period", local_period, 0)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
            raise ValueError(f"{name}: must be an integer >= {low}, got {value!r}")
    if isinstance(restarts, bool) or not isinstance(restarts, int) or restarts < 0:
        raise ValueError(f"restarts: must be an integer >= 0, got {restarts!r}")
    if (
        isinstance(tol, bool)
        or not isinstance(tol, int | float)
        or not (np.isfinite(tol) and tol >= 0)
    ):
        raise ValueError(f"tol: must be a finite number >= 0, got {tol!r}")
    per_plant = max(loop.plant_index.count(p) for p in set(loop.plant_index))
    refusal = search_refusal(per_plant, loop.size, period)
    if refusal:
        raise ValueError(f"period: {refusal}")
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    if P is None:
        R, Rinv = np.eye(loop.size), np.eye(loop.size)
    else:
        R = np.linalg.cholesky(0.5 * (P + P.T)).T  # ‖ξ‖_P = ‖R ξ‖
        Rinv = np.linalg.inv(R)
    overall = (-1.0, (), 0)
    n_eval, upper, searched = 0, 0.0, 0
    for plant in sorted(set(loop.plant_index)):
        idx = np.array([i for i, p in enumerate(loop.plant_index) if p == plant])
        T = np.einsum("ij,mjk,kl->mil", R, loop.matrices[idx], Rinv)
        upper = max(upper, float(np.linalg.norm(T, 2, axis=(1, 2)).max()))
        r1 = _radius(T)
        n_eval += len(T)
        j = int(np.argmax(r1))
        best, word, k, depth = _exhaustive(T, period, float(r1[j]), (j,), float(tol), progress)
        n_eval += k
        searched = max(searched, depth)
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
    upper = max(upper, rho)  # ρ^{1/p} <= max ‖M_i‖ exactly; this only guards the rounding
    slack = max(float(np.log1p(tol)), _FLOAT_SLACK)
    return WorstSequence(
        rho=float(rho),
        sequence=tuple(loop.modes[w] for w in word),
        plant=int(plant),
        exhaustive_period=int(period),
        local_period=int(max(local_period, 0) if local_period > period else 0),
        n_products=int(n_eval),
        seconds=time.perf_counter() - t0,
        tol=float(tol),
        upper=upper,
        bracket_closed=bool(_ln(upper) <= _ln(rho) + slack),
        searched_period=int(searched),
    )
