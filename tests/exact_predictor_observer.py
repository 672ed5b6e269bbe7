"""An exact-arithmetic oracle of the paper's predictor-observer, for the tests.

It evaluates the paper's equations literally, in the paper's coordinates Z with the powers
A^{-h} (eqs. ``ctl_u_eq``, ``z_pre_dyn``, ``y_est``, ``omega_est``, ``z_def``, with the law
u = K S⁻¹ Ẑ and the curvature terms of ``controllers/predictor_observer.py``), in decimal
floating point with ``prec`` significant digits. Every float64 input (A, B, P, K, L, y, the
commands) is converted exactly (``Decimal(float)`` is exact), so the only error is the rounding
at ``prec`` digits, amplified by the A^{-h} terms: ȳ = y + A^{-d}(Φ + …) holds A^{-d} A^{-h}
products (≈ 1e110 for the CS55 at d = h = 40), so by default ``prec`` is 40 digits more than
three times the digits of the largest ‖A^{-i}‖, which
``test_the_oracle_is_exact_to_far_below_the_tolerances`` checks by re-running at more digits.

The oracle is driven by a recorded run (:class:`Recorder`): at every step it is given the same
packet (y, stamp) as the controller under test and the same command history (the commands that
controller sent), so it computes the true value of the paper's equations on the same inputs,
one step at a time, without compounding differences through the loop.
"""

from __future__ import annotations

from decimal import Decimal, localcontext

import numpy as np

from controllers.base import Controller

__all__ = ["ExactPaperObserver", "Recorder", "relative_error"]

Vec = list[Decimal]
Mat = list[list[Decimal]]


def _dec(x: np.ndarray) -> list:
    """A float array as nested lists of exact Decimals."""
    if np.ndim(x) == 0:
        return Decimal(float(x))
    return [_dec(v) for v in x]


def _matmul(a: Mat, b: Mat) -> Mat:
    cols = list(zip(*b, strict=True))
    return [[sum((x * y for x, y in zip(row, col, strict=True)), Decimal(0)) for col in cols]
            for row in a]  # fmt: skip


def _matvec(a: Mat, v: Vec) -> Vec:
    return [sum((x * y for x, y in zip(row, v, strict=True)), Decimal(0)) for row in a]


def _axpy(acc: Vec, s: Decimal, v: Vec) -> None:
    for i, x in enumerate(v):
        acc[i] += s * x


def _add(a: Vec, b: Vec) -> Vec:
    return [x + y for x, y in zip(a, b, strict=True)]


def _sub(a: Vec, b: Vec) -> Vec:
    return [x - y for x, y in zip(a, b, strict=True)]


def _inv(a: Mat) -> Mat:
    """Gauss-Jordan inverse with partial pivoting."""
    n = len(a)
    m = [row[:] + [Decimal(int(i == j)) for j in range(n)] for i, row in enumerate(a)]
    for c in range(n):
        p = max(range(c, n), key=lambda r: abs(m[r][c]))
        m[c], m[p] = m[p], m[c]
        piv = m[c][c]
        m[c] = [x / piv for x in m[c]]
        for r in range(n):
            if r != c and m[r][c] != 0:
                f = m[r][c]
                m[r] = [x - f * y for x, y in zip(m[r], m[c], strict=True)]
    return [row[n:] for row in m]


class ExactPaperObserver:
    """The paper's predictor-observer (proposed or González) in ``prec``-digit decimals.

    Args:
        A, B, P: the controller's nominal model, (n, n), (n,), (n,).
        K: (n,) gain of u = K S⁻¹ Ẑ.
        L: (n, n) observer gain.
        output_bounds, input_bounds: (h1, h2) [steps].
        curvature: (n_steps,) planned curvature [1/m].
        exact_omega: True for González (Ω from the applied inputs), False for the proposed Ω̄.
        prec: significant decimal digits (None: from the conditioning, see the module text).
    """

    def __init__(
        self, A, B, P, K, L, output_bounds, input_bounds, curvature, exact_omega, prec=None
    ):
        if prec is None:
            a_inv = np.linalg.inv(np.asarray(A, dtype=float))
            top = max(output_bounds[1], input_bounds[1]) + 1
            growth = max(
                np.linalg.norm(np.linalg.matrix_power(a_inv, i), 2) for i in range(top + 1)
            )
            prec = 40 + 3 * int(np.ceil(np.log10(max(growth, 1.0))))
        self.prec = prec
        self.exact_omega = exact_omega
        self.h1o, self.h2o = output_bounds
        self.h1, self.h2 = input_bounds
        self.rho = [float(r) for r in curvature]
        with localcontext() as ctx:
            ctx.prec = prec
            self.A, self.L = _dec(np.asarray(A)), _dec(np.asarray(L))
            self.B, self.P, self.K = _dec(np.ravel(B)), _dec(np.ravel(P)), _dec(np.ravel(K))
            n = len(self.B)
            a_inv = _inv(self.A)
            eye = [[Decimal(int(i == j)) for j in range(n)] for i in range(n)]
            top = max(self.h2o, self.h2) + 2
            self.a_pow, self.a_neg = [eye], [eye]
            for _ in range(top):
                self.a_pow.append(_matmul(self.a_pow[-1], self.A))
                self.a_neg.append(_matmul(self.a_neg[-1], a_inv))
            half = Decimal("0.5")
            pairs = zip(self.a_neg[self.h1], self.a_neg[self.h2], strict=True)
            s = [[half * (x + y) for x, y in zip(r1, r2, strict=True)] for r1, r2 in pairs]
            self.S_inv = _inv(s)
            self.F = _matvec(s, self.B)
            self.KS = [sum((k * s_ij for k, s_ij in zip(self.K, col, strict=True)), Decimal(0))
                       for col in zip(*self.S_inv, strict=True)]  # fmt: skip
            self.a_neg_b = [_matvec(m, self.B) for m in self.a_neg]
            self.a_neg_p = [_matvec(m, self.P) for m in self.a_neg]
            self.a_pow_b = [_matvec(m, self.B) for m in self.a_pow]
            self.a_pow_p = [_matvec(m, self.P) for m in self.a_pow]
        self.n = n
        self.z: Vec | None = None

    def _rho(self, j: int) -> Decimal:
        return Decimal(self.rho[min(max(j, 0), len(self.rho) - 1)])

    def _u(self, hist: list[float], j: int) -> Decimal:
        return Decimal(hist[j]) if j >= 0 else Decimal(0)

    def _zbar(self, k: int, d: int, y: np.ndarray, u: list[float], ua: list[float]) -> Vec:
        """Z̄(k) = A^d ȳ(k), ȳ = y + A^{-d}(Φ(h1) + Φ(h2) + Ω̄ + Ψ + curvature of the last d)."""
        half, n = Decimal("0.5"), self.n
        acc = [Decimal(0)] * n
        for h in (self.h1, self.h2):  # Φ_k(h) = ½ Σ_{i<h} A^{-i-1} B u(k-h+i)
            for i in range(h):
                _axpy(acc, half * self._u(u, k - h + i), self.a_neg_b[i + 1])
            for i in range(h):  # Ψ_k = ½ Σ_j Σ_{i<h_j} A^{-i-1} P ρ(k+i)
                _axpy(acc, half * self._rho(k + i), self.a_neg_p[i + 1])
        inner = [Decimal(0)] * n  # Ω̄ (or Ω) and the curvature over the last d steps
        for i in range(d):
            if self.exact_omega:
                _axpy(inner, self._u(ua, k - d + i), self.a_pow_b[d - i - 1])
            else:
                for h in (self.h1, self.h2):
                    _axpy(inner, half * self._u(u, k - d + i - h), self.a_pow_b[d - i - 1])
            _axpy(inner, self._rho(k - d + i), self.a_pow_p[d - i - 1])
        ybar = _add(_dec(np.asarray(y)), _matvec(self.a_neg[d], _add(inner, acc)))
        return _matvec(self.a_pow[d], ybar)

    def run(self, rec: Recorder) -> tuple[np.ndarray, np.ndarray]:
        """The exact commands (before saturation) and predictions S⁻¹ Ẑ of a recorded run.

        Returns:
            (n_steps,) commands [rad] and (n_steps, n) predicted actuation-time states (zeros
            and NaN before the first usable packet).
        """
        n_steps = len(rec.u)
        u_out = np.zeros(n_steps)
        pred = np.full((n_steps, self.n), np.nan)
        self.z = None
        half = Decimal("0.5")
        with localcontext() as ctx:
            ctx.prec = self.prec
            for k in range(n_steps):
                d = k - rec.stamp[k] if rec.stamp[k] >= 0 else -1
                usable = 0 <= d <= self.h2o
                if usable and self.z is None:
                    self.z = self._zbar(k, d, rec.y[k], rec.u, rec.applied)
                if self.z is None:
                    continue
                z = self.z
                u_out[k] = float(sum((a * b for a, b in zip(self.KS, z, strict=True)), Decimal(0)))
                pred[k] = [float(v) for v in _matvec(self.S_inv, z)]
                u_k = Decimal(rec.u[k])  # the command the controller under test sent
                z_next = _matvec(self.A, z)
                _axpy(z_next, u_k, self.F)
                for h in (self.h1, self.h2):  # G_ρ(k) = ½ Σ_j A^{-h_j} P ρ(k + h_j)
                    _axpy(z_next, half * self._rho(k + h), self.a_neg_p[h])
                if usable:
                    zbar = self._zbar(k, d, rec.y[k], rec.u, rec.applied)
                    z_next = _add(z_next, _matvec(self.L, _sub(zbar, z)))
                self.z = z_next
        return u_out, pred


class Recorder(Controller):
    """Wraps a controller and records what it was given and what it sent, step by step."""

    def __init__(self, inner: Controller) -> None:
        super().__init__(inner.n_states)
        self.inner = inner
        self.name = inner.name
        self.needs_oracle = inner.needs_oracle

    def reset(self, n_steps: int, curvature: np.ndarray | None = None) -> None:
        super().reset(n_steps, curvature)
        self.inner.reset(n_steps, curvature)
        self.y = np.zeros((n_steps, self.n_states))
        self.stamp = np.full(n_steps, -1, dtype=int)
        self.u: list[float] = [0.0] * n_steps
        self.applied: list[float] = [0.0] * n_steps
        self.pred = np.full((n_steps, self.n_states), np.nan)
        self._applied_src = np.zeros(n_steps)

    def attach_oracle(self, applied_inputs: np.ndarray) -> None:
        self._applied_src = applied_inputs
        self.inner.attach_oracle(applied_inputs)

    def step(self, k: int, y: np.ndarray, stamp: int) -> float:
        if k >= 1:
            self.applied[k - 1] = float(self._applied_src[k - 1])
        u = self.inner.step(k, y, stamp)
        self.y[k], self.stamp[k], self.u[k] = y, stamp, u
        self.prediction = self.inner.prediction
        self.pred[k] = self.prediction
        self.output_delay = self.inner.output_delay
        return u


def relative_error(u: np.ndarray, u_exact: np.ndarray) -> float:
    """max |u − u*| / max |u*| over a run."""
    return float(np.max(np.abs(np.asarray(u) - u_exact)) / np.max(np.abs(u_exact)))
