"""H∞ norms of finite-impulse-response (FIR) filters.

The μ_i of Theorem 1 are H∞ norms of FIR filters G(z) = Σ_f T_f z^{-f} (scalar for μ_1 and μ_7,
matrix-valued otherwise): the peak over frequency of the largest singular value of G(e^{jω}).

A FIR filter with real taps has |G(e^{-jω})| = |G(e^{jω})|, so [0, π] suffices. The peak is found on
a dense grid and then refined by a bounded scalar search around the best grid points: the
response is a trigonometric polynomial of degree ``n_taps``, so a grid of many points per
oscillation brackets every local maximum and the refinement converges to it to machine
precision.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize_scalar

__all__ = ["fir_hinf_norm", "fir_response"]


def _as_taps(taps: np.ndarray) -> np.ndarray:
    arr = np.asarray(taps, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None, None]
    elif arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.ndim != 3:
        raise ValueError(
            f"taps: must have shape (n_taps,), (n_taps, p) or (n_taps, p, m), got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError("taps: every entry must be finite")
    return arr


def fir_response(taps: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Frequency response of G(z) = Σ_f taps[f] z^{-f} at z = e^{jω}.

    Args:
        taps: (n_taps, p, m) real taps; tap f multiplies z^{-f}. (n_taps,) and (n_taps, p) are
            read as scalar and column filters.
        omega: (n_w,) frequencies [rad/sample].

    Returns:
        (n_w, p, m) complex response.
    """
    t = _as_taps(taps)
    phase = np.exp(-1j * np.outer(np.asarray(omega, dtype=float), np.arange(t.shape[0])))
    return np.einsum("wf,fpm->wpm", phase, t)


def _sigma_max(resp: np.ndarray) -> np.ndarray:
    _, p, m = resp.shape
    if p == 1 or m == 1:
        # One singular value: the Euclidean norm of the column or row.
        return np.sqrt(np.sum(np.abs(resp) ** 2, axis=(1, 2)))
    return np.linalg.svd(resp, compute_uv=False)[:, 0]


def fir_hinf_norm(taps: np.ndarray, points_per_tap: int = 32, refine: int = 4) -> float:
    """H∞ norm of a FIR filter: max over ω ∈ [0, π] of σ_max(G(e^{jω})).

    Args:
        taps: (n_taps, p, m) real taps (tap f multiplies z^{-f}); (n_taps,) for a scalar filter.
        points_per_tap: grid density: at least this many grid points per tap (the response
            oscillates at most n_taps times over [0, π]).
        refine: how many of the best grid points are refined by a bounded scalar search.

    Returns:
        The norm (>= 0); 0 for an empty or all-zero filter.
    """
    t = _as_taps(taps)
    if t.shape[0] == 0 or not np.any(t):
        return 0.0
    n_grid = max(256, points_per_tap * t.shape[0]) + 1
    grid = np.linspace(0.0, np.pi, n_grid)
    sig = _sigma_max(fir_response(t, grid))
    best = float(sig.max())
    step = grid[1] - grid[0]

    def neg_sigma(w: float) -> float:
        return -float(_sigma_max(fir_response(t, np.array([w])))[0])

    # Refine only local maxima of the grid; the ends are maxima when the slope points outwards.
    padded = np.concatenate([[-np.inf], sig, [-np.inf]])
    is_peak = (padded[1:-1] >= padded[:-2]) & (padded[1:-1] >= padded[2:])
    peaks = np.flatnonzero(is_peak)
    peaks = peaks[np.argsort(sig[peaks])[::-1][:refine]]
    for i in peaks:
        lo, hi = max(0.0, grid[i] - step), min(np.pi, grid[i] + step)
        res = minimize_scalar(
            neg_sigma, bounds=(lo, hi), method="bounded", options={"xatol": 1e-12}
        )
        best = max(best, -float(res.fun))
    return best
