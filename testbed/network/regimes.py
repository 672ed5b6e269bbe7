"""The forward–backward pass of a two-state Markov-modulated delay sequence (compiled).

:func:`forward_backward` is the E-step of the Baum–Welch fit of
:class:`testbed.network.delays.MarkovModulated` in ``testbed network fit``: given each packet's
log density in each state and the chain's transition probabilities (p = P(good → bad),
r = P(bad → good), starting in the stationary distribution, as the model does), it returns the
posterior state probabilities, the expected transition counts and the log-likelihood of the
whole sequence. Scaled recursions (each step normalised), compiled with numba: a Python loop
would take about a second per pass over 10^5 packets.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["forward_backward"]


@numba.njit(cache=True)
def _pass(logb: np.ndarray, p: float, r: float) -> tuple[np.ndarray, np.ndarray, float]:
    n = logb.shape[0]
    a = np.array([[1.0 - p, p], [r, 1.0 - r]])
    alpha = np.empty((n, 2))
    b = np.empty((n, 2))
    scale = np.empty(n)
    loglik = 0.0
    for t in range(n):
        m = max(logb[t, 0], logb[t, 1])
        b[t, 0] = math.exp(logb[t, 0] - m)
        b[t, 1] = math.exp(logb[t, 1] - m)
        if t == 0:
            f0 = r / (p + r) * b[t, 0]
            f1 = p / (p + r) * b[t, 1]
        else:
            f0 = (alpha[t - 1, 0] * a[0, 0] + alpha[t - 1, 1] * a[1, 0]) * b[t, 0]
            f1 = (alpha[t - 1, 0] * a[0, 1] + alpha[t - 1, 1] * a[1, 1]) * b[t, 1]
        s = f0 + f1
        alpha[t, 0] = f0 / s
        alpha[t, 1] = f1 / s
        scale[t] = s
        loglik += math.log(s) + m
    post = np.empty((n, 2))
    trans = np.zeros((2, 2))
    g0, g1 = 1.0, 1.0  # beta at t, scaled
    for t in range(n - 1, -1, -1):
        q0, q1 = alpha[t, 0] * g0, alpha[t, 1] * g1
        post[t, 0] = q0 / (q0 + q1)
        post[t, 1] = q1 / (q0 + q1)
        if t == 0:
            break
        for i in range(2):
            for j in range(2):
                gj = g0 if j == 0 else g1
                trans[i, j] += alpha[t - 1, i] * a[i, j] * b[t, j] * gj / scale[t]
        n0 = (a[0, 0] * b[t, 0] * g0 + a[0, 1] * b[t, 1] * g1) / scale[t]
        n1 = (a[1, 0] * b[t, 0] * g0 + a[1, 1] * b[t, 1] * g1) / scale[t]
        g0, g1 = n0, n1
    return post, trans, loglik


def forward_backward(logb: np.ndarray, p: float, r: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Posterior states, expected transitions and log-likelihood of a two-state sequence.

    Args:
        logb: (n, 2) log density of each packet's delay in the good (0) and bad (1) state.
        p: P(good → bad) per packet, in (0, 1).
        r: P(bad → good) per packet, in (0, 1).

    Returns:
        ``post`` (n, 2) P(state | all delays), ``trans`` (2, 2) expected number of
        transitions i → j, and the log-likelihood of the sequence.
    """
    return _pass(np.ascontiguousarray(logb, dtype=np.float64), float(p), float(r))
