"""Exact check of a switched-loop certificate: rational arithmetic from the stored data, no solver.

A certificate of the switched loop (:mod:`controllers.stability.switched_lmi`) claims, for one
Lyapunov matrix P (or one per mode) and a rate β < 1,

    P ≻ 0   and   β² P_i − M_iᵀ P_j M_i ≻ 0   for every mode i (and every j: mode-dependent),

so that ‖ξ(k)‖_P <= β^k ‖ξ(0)‖_P under every delay sequence within the bounds. This module checks
that claim without trusting the tool that found it: it reads the numbers as the exact rationals
their decimal text denotes, rebuilds every mode matrix M_i itself from what the proof is about
(the model A, B, the gains K, L, the delay bounds, the control law and the formulation; its own
small construction, independent of :mod:`controllers.stability.switched` and of the
controller's float matrices), and decides positive definiteness by Sylvester's criterion: every
leading principal minor > 0, the minors computed by Bareiss's fraction-free elimination on the
matrix scaled to integers (each pivot of Bareiss's elimination is a leading principal minor).
No solver, no floating point, no eigenvalue is used anywhere here.

The loop (linear plant x(k+1) = A x(k) + B a(k) equal to the controller's model, the paper's
delay-line model y(k) = x(k − d^O_k), a(k) = u(k − d^I_k), curvature 0, no saturation) in the
state the certificate uses (``docs/certificate.md``, "Reduction"):

    ξ(k) = [x(k),  ε(k−1) … ε(k−h2^O),  observer,  u(k−1) … u(k−h2^I)],   N = 2n + h2^O + h2^I,
    ε(t) = ½ (u(t − h1^I) + u(t − h2^I)) − a(t),

with x̄(k) = A^d y(k) + Ω̄ = x(k) + Σ_{i<d} A^i B ε(k−1−i) the estimate from y(k) = x(k − d),
the observer x̂(k+1) = (A − L) x̂ + L x̄ + ½ B (u(k−h1^I) + u(k−h2^I)) (formulation ``state``;
``paper`` holds Ẑ = x̂ + Φ instead, a change of coordinates) and

    u(k) = K N⁻¹ [2 A^{h2} x̂ + Σ_j Σ_{m=1}^{h_j} A^{h2−h_j+m−1} B u(k−m)],  N = A^{h2−h1} + I

(``s-inverse``, u = K S⁻¹ Ẑ), or u(k) = K Ẑ = K (x̂ + Φ) (``literal``),
Φ = ½ Σ_j Σ_{m=1}^{h_j} A^{m−h_j−1} B u(k−m).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from math import lcm
from typing import get_args

from controllers.predictor_observer import ControlLaw, Formulation

__all__ = [
    "FORMAT",
    "MAX_CHECKS",
    "MAX_STATES",
    "ExactCheck",
    "ProofData",
    "check_proof",
    "decimal_text",
    "decode",
    "encode",
    "leading_minors_positive",
    "mode_matrices",
    "rational_text",
    "size_refusal",
    "state_size",
]

# The size limit of an exact check: the switched certificate's own limit
# (controllers.stability.switched_lmi.MAX_STATES, MAX_BLOCKS), so that every certificate the tool
# writes can be checked. The paper-sim bounds (N = 20, 12 inequalities) take about 2 s; the cost
# of one inequality grows about as N^5 (N^3 operations on integers of about N times the digits).
MAX_STATES = 40
MAX_CHECKS = 200  # matrix inequalities: modes (common P) or modes² (mode-dependent)

FORMAT = "testbed switched-loop proof 1"

# The names only (the checker builds its matrices itself, not with the controller's code).
LAWS = get_args(ControlLaw)
FORMULATIONS = get_args(Formulation)

Matrix = list[list[Fraction]]


def state_size(n: int, output_high: int, input_high: int) -> int:
    """N = 2n + h2^O + h2^I, the size of ξ."""
    return 2 * n + output_high + input_high


@dataclass(frozen=True)
class ProofData:
    """What a switched-loop certificate is about, and its Lyapunov matrices, as exact rationals.

    Attributes:
        A: (n, n) the controller's discrete model and the plant.
        B: (n,) its input vector [1/rad per step].
        K: (n,) the state-feedback gain.
        L: (n, n) the observer gain.
        output_delay: (h1^O, h2^O) [steps].
        input_delay: (h1^I, h2^I) [steps].
        law: ``s-inverse`` or ``literal``.
        formulation: ``state`` or ``paper`` (the coordinates of the observer state).
        P: the Lyapunov matrices, each (N, N): one (common) or one per mode (mode-dependent).
        beta: the claimed decay rate per step.
    """

    A: tuple[tuple[Fraction, ...], ...]
    B: tuple[Fraction, ...]
    K: tuple[Fraction, ...]
    L: tuple[tuple[Fraction, ...], ...]
    output_delay: tuple[int, int]
    input_delay: tuple[int, int]
    law: str
    formulation: str
    P: tuple[tuple[tuple[Fraction, ...], ...], ...]
    beta: Fraction

    def __post_init__(self) -> None:
        n = len(self.A)
        if n < 1 or any(len(row) != n for row in self.A):
            raise ValueError(f"A: must be a square matrix, got {n} rows")
        for name, vec in (("B", self.B), ("K", self.K)):
            if len(vec) != n:
                raise ValueError(f"{name}: must have {n} entries (A is {n} x {n}), got {len(vec)}")
        if len(self.L) != n or any(len(row) != n for row in self.L):
            raise ValueError(f"L: must be {n} x {n} like A")
        for name, (low, high) in (
            ("output_delay", self.output_delay),
            ("input_delay", self.input_delay),
        ):
            if not (isinstance(low, int) and isinstance(high, int) and 0 <= low <= high):
                raise ValueError(f"{name}: must be integers 0 <= h1 <= h2, got [{low}, {high}]")
        if self.law not in LAWS:
            raise ValueError(f"law: got {self.law!r}; allowed: {', '.join(LAWS)}")
        if self.formulation not in FORMULATIONS:
            raise ValueError(
                f"formulation: got {self.formulation!r}; allowed: {', '.join(FORMULATIONS)}"
            )
        N = self.size
        if len(self.P) not in (1, self.n_modes):
            raise ValueError(
                f"P: must hold 1 matrix (common) or {self.n_modes} (one per mode), "
                f"got {len(self.P)}"
            )
        for i, p in enumerate(self.P):
            if len(p) != N or any(len(row) != N for row in p):
                raise ValueError(f"P[{i}]: must be {N} x {N} (N = 2n + h2^O + h2^I)")
        if not 0 < self.beta:
            raise ValueError(f"beta: must be > 0, got {self.beta}")

    @classmethod
    def of_floats(
        cls,
        A: Sequence[Sequence[float]],
        B: Sequence[float],
        K: Sequence[float],
        L: Sequence[Sequence[float]],
        output_delay: tuple[int, int],
        input_delay: tuple[int, int],
        law: str,
        formulation: str,
        P: Sequence[Sequence[Sequence[float]]],
        beta: float,
    ) -> ProofData:
        """The data of float64 values (e.g. a certificate the tool found).

        Each value is taken as the rational its shortest decimal denotes (:func:`decimal_text`),
        which reads back as the same float64.

        Args:
            A: (n, n) the model.
            B: (n,) or (n, 1) its input vector.
            K: (n,) or (1, n) the state-feedback gain.
            L: (n, n) the observer gain.
            output_delay: (h1^O, h2^O) [steps].
            input_delay: (h1^I, h2^I) [steps].
            law: ``s-inverse`` or ``literal``.
            formulation: ``state`` or ``paper``.
            P: the Lyapunov matrices, each (N, N).
            beta: the claimed rate.
        """

        def flat(v) -> list[float]:
            out: list[float] = []
            for x in v:
                out.extend(flat(x) if isinstance(x, Sequence) or hasattr(x, "__len__") else [x])
            return out

        def vec(v) -> tuple[Fraction, ...]:
            return tuple(Fraction(decimal_text(x)) for x in flat(v))

        def mat(m) -> tuple[tuple[Fraction, ...], ...]:
            return tuple(vec(r) for r in m)

        return cls(
            A=mat(A),
            B=vec(B),
            K=vec(K),
            L=mat(L),
            output_delay=(int(output_delay[0]), int(output_delay[1])),
            input_delay=(int(input_delay[0]), int(input_delay[1])),
            law=law,
            formulation=formulation,
            P=tuple(mat(p) for p in P),
            beta=Fraction(decimal_text(beta)),
        )

    @property
    def n(self) -> int:
        """Number of plant states."""
        return len(self.A)

    @property
    def size(self) -> int:
        """N, the dimension of ξ."""
        return state_size(self.n, self.output_delay[1], self.input_delay[1])

    @property
    def modes(self) -> list[tuple[int, int]]:
        """The delay pairs (d^O, d^I), d^O outer, as the certificate orders its P."""
        (o1, o2), (i1, i2) = self.output_delay, self.input_delay
        return [(d_o, d_i) for d_o in range(o1, o2 + 1) for d_i in range(i1, i2 + 1)]

    @property
    def n_modes(self) -> int:
        """Number of delay pairs."""
        (o1, o2), (i1, i2) = self.output_delay, self.input_delay
        return (o2 - o1 + 1) * (i2 - i1 + 1)

    @property
    def n_checks(self) -> int:
        """Matrix inequalities to decide besides P ≻ 0: modes × number of P."""
        return self.n_modes * len(self.P)


# -- small exact linear algebra -------------------------------------------------------------------


def _matmul(a: Sequence[Sequence[Fraction]], b: Sequence[Sequence[Fraction]]) -> Matrix:
    cols = list(zip(*b, strict=True))
    return [
        [sum((x * y for x, y in zip(row, col, strict=True)), Fraction(0)) for col in cols]
        for row in a
    ]


def _matvec(a: Sequence[Sequence[Fraction]], v: Sequence[Fraction]) -> list[Fraction]:
    return [sum((x * y for x, y in zip(row, v, strict=True)), Fraction(0)) for row in a]


def _vecmat(v: Sequence[Fraction], a: Sequence[Sequence[Fraction]]) -> list[Fraction]:
    return [
        sum((x * y for x, y in zip(v, col, strict=True)), Fraction(0))
        for col in zip(*a, strict=True)
    ]


def _eye(n: int) -> Matrix:
    return [[Fraction(int(i == j)) for j in range(n)] for i in range(n)]


def _inverse(a: Sequence[Sequence[Fraction]]) -> Matrix:
    """Gauss–Jordan inverse in exact arithmetic.

    Raises:
        ValueError: when the matrix is singular.
    """
    n = len(a)
    work = [list(row) + e for row, e in zip(a, _eye(n), strict=True)]
    for c in range(n):
        pivot = next((r for r in range(c, n) if work[r][c] != 0), None)
        if pivot is None:
            raise ValueError("the matrix is singular")
        work[c], work[pivot] = work[pivot], work[c]
        inv = 1 / work[c][c]
        work[c] = [x * inv for x in work[c]]
        for r in range(n):
            if r != c and work[r][c] != 0:
                f = work[r][c]
                work[r] = [x - f * y for x, y in zip(work[r], work[c], strict=True)]
    return [row[n:] for row in work]


def _integer_scaled(a: Sequence[Sequence[Fraction]]) -> tuple[list[list[int]], int]:
    """(D a, D) with D > 0 the least common denominator: a = (D a) / D, D a integer."""
    den = 1
    for row in a:
        for x in row:
            den = lcm(den, x.denominator)
    return [[x.numerator * (den // x.denominator) for x in row] for row in a], den


def leading_minors_positive(a: Sequence[Sequence[int]]) -> int:
    """Sylvester's criterion for an integer symmetric matrix, by Bareiss elimination.

    Bareiss's fraction-free elimination keeps every entry an integer, and its k-th pivot is the
    k-th leading principal minor; a symmetric matrix is positive definite exactly when all are
    > 0. The elimination keeps the matrix symmetric, so only its upper triangle is updated, and
    it stops at the first minor that is not > 0.

    Args:
        a: (N, N) a symmetric integer matrix (the caller symmetrises; only the upper triangle
            is read).

    Returns:
        N when every leading principal minor is > 0 (positive definite), else the 0-based index
        k of the first leading minor (of order k + 1) that is <= 0.
    """
    N = len(a)
    m = [list(row[i:]) for i, row in enumerate(a)]  # m[i][j - i] = a[i][j], j >= i
    prev = 1
    for k in range(N):
        mk = m[k]
        pk = mk[0]
        if pk <= 0:
            return k
        for i in range(k + 1, N):
            f = mk[i - k]  # a[k][i] = a[i][k]
            mi = m[i]
            # a[i][j] for j >= i; a[k][j] is mk[j - k]: exact division (Sylvester's identity)
            off = i - k
            m[i] = [(pk * x - f * mk[off + t]) // prev for t, x in enumerate(mi)]
        prev = pk
    return N


# -- the mode matrices ----------------------------------------------------------------------------


def _powers(a: Matrix, count: int) -> list[Matrix]:
    out = [_eye(len(a))]
    for _ in range(count - 1):
        out.append(_matmul(out[-1], a))
    return out


def mode_matrices(data: ProofData) -> list[tuple[tuple[int, int], Matrix]]:
    """Every M(d^O, d^I) of the loop in ξ (module docstring), in exact arithmetic.

    Returns:
        ((d^O, d^I), M (N, N)) per delay pair, d^O outer, d^I inner.

    Raises:
        ValueError: when N = A^{h2−h1} + I (s-inverse) or A (literal) is singular.
    """
    n, A, B, K, L = data.n, [list(r) for r in data.A], list(data.B), list(data.K), data.L
    h = data.output_delay[1]
    h1, h2 = data.input_delay
    N = data.size
    X, E, Z, U = 0, n, n + h, 2 * n + h  # first index of each block
    a_pow = _powers(A, max(h, h2) + 1)
    b_pow = [_matvec(p, B) for p in a_pow]  # A^i B

    # Φ(k) = Σ_m φ_m u(k−m): the paper's Z − x̂ (the literal law and the paper coordinates).
    phi = [[Fraction(0)] * n for _ in range(h2 + 1)]  # phi[m], m = 1 … h2
    if data.law == "literal" or data.formulation == "paper":
        a_inv_pow = _powers(_inverse(A), h2 + 2)
        for hj in (h1, h2):
            for m in range(1, hj + 1):
                col = _matvec(a_inv_pow[hj - m + 1], B)
                phi[m] = [p + q / 2 for p, q in zip(phi[m], col, strict=True)]

    # u(k) = c_x x̂ + Σ_m c_m u(k−m)
    c_m = [Fraction(0)] * (h2 + 1)
    if data.law == "s-inverse":
        spread = a_pow[h2 - h1]
        n_inv = _inverse([[a + int(i == j) for j, a in enumerate(r)] for i, r in enumerate(spread)])
        kn = _vecmat(K, n_inv)
        c_x = [2 * x for x in _vecmat(kn, a_pow[h2])]
        for hj in (h1, h2):
            for m in range(1, hj + 1):
                c_m[m] += sum(
                    (x * y for x, y in zip(kn, b_pow[h2 - hj + m - 1], strict=True)), Fraction(0)
                )
    else:
        c_x = list(K)
        for m in range(1, h2 + 1):
            c_m[m] = sum((x * y for x, y in zip(K, phi[m], strict=True)), Fraction(0))

    def unit(i: int) -> list[Fraction]:
        row = [Fraction(0)] * N
        row[i] = Fraction(1)
        return row

    r_u = [Fraction(0)] * N
    r_u[Z : Z + n] = c_x
    for m in range(1, h2 + 1):
        r_u[U + m - 1] = c_m[m]

    def command(j: int) -> list[Fraction]:
        """The row of u(k − j) in ξ, 0 <= j <= h2^I."""
        return r_u if j == 0 else unit(U + j - 1)

    u_bar = [(p + q) / 2 for p, q in zip(command(h1), command(h2), strict=True)]
    out = []
    for d_o, d_i in data.modes:
        a_row = command(d_i)
        M = [[Fraction(0)] * N for _ in range(N)]
        for r in range(n):  # x(k+1) = A x(k) + B a(k)
            M[X + r] = [B[r] * v for v in a_row]
            for c in range(n):
                M[X + r][X + c] += A[r][c]
        if h:  # ε(k) = ū(k) − a(k), then the history shifts
            M[E] = [p - q for p, q in zip(u_bar, a_row, strict=True)]
            for i in range(1, h):
                M[E + i] = unit(E + i - 1)
        for r in range(n):  # x̂(k+1) = (A − L) x̂ + L (x + Σ_{i<d} A^i B ε(k−1−i)) + B ū(k)
            row = [B[r] * v for v in u_bar]
            for c in range(n):
                row[Z + c] += A[r][c] - L[r][c]
                row[X + c] += L[r][c]
            for i in range(d_o):
                row[E + i] += sum((L[r][c] * b_pow[i][c] for c in range(n)), Fraction(0))
            M[Z + r] = row
        if h2:  # u(k), then the history shifts
            M[U] = list(r_u)
            for i in range(1, h2):
                M[U + i] = unit(U + i - 1)
        out.append(((d_o, d_i), M))
    if data.formulation == "paper":  # Ẑ = x̂ + Φ: M ↦ V M V⁻¹
        V, V_inv = _eye(N), _eye(N)
        for m in range(1, h2 + 1):
            for r in range(n):
                V[Z + r][U + m - 1] = phi[m][r]
                V_inv[Z + r][U + m - 1] = -phi[m][r]
        out = [(mode, _matmul(_matmul(V, M), V_inv)) for mode, M in out]
    return out


# -- the check ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ExactCheck:
    """The verdict of an exact check.

    Attributes:
        proven: True exactly when β < 1, every P_i ≻ 0 and every β² P_i − M_iᵀ P_j M_i ≻ 0.
        beta: the claimed rate (as written).
        n_states: N.
        n_modes: number of delay pairs.
        n_checks: matrix inequalities to decide besides P ≻ 0.
        n_decided: of those, how many were decided (fewer when the check stopped at a failure).
        failures: one line per inequality found not to hold (empty when proven).
        seconds: wall time [s].
    """

    proven: bool
    beta: Fraction
    n_states: int
    n_modes: int
    n_checks: int
    n_decided: int
    failures: tuple[str, ...]
    seconds: float


def size_refusal(n_states: int, n_checks: int) -> str | None:
    """Why a check of this size is refused (None when it is within the limit)."""
    if n_states <= MAX_STATES and n_checks <= MAX_CHECKS:
        return None
    return (
        f"the exact check would decide {n_checks} matrix inequalities of size N = {n_states}; "
        f"the limit is N <= {MAX_STATES} and at most {MAX_CHECKS} inequalities"
    )


def _symmetric_integer(p: Sequence[Sequence[Fraction]]) -> tuple[list[list[int]], int]:
    """The exact symmetric part ½ (P + Pᵀ), scaled to integers: (D P_s, D)."""
    N = len(p)
    sym = [[(p[i][j] + p[j][i]) / 2 for j in range(N)] for i in range(N)]
    return _integer_scaled(sym)


def _congruence(m: list[list[int]], p: list[list[int]]) -> list[list[int]]:
    """mᵀ p m for integer matrices, p symmetric (the result is symmetric: half computed)."""
    N = len(m)
    cols = list(zip(*m, strict=True))
    pm_cols = [[sum(map(_mul, row, col)) for row in p] for col in cols]  # column c of p m
    out = [[0] * N for _ in range(N)]
    for i in range(N):
        ci = cols[i]
        for j in range(i, N):
            out[i][j] = out[j][i] = sum(map(_mul, ci, pm_cols[j]))
    return out


def _mul(x: int, y: int) -> int:
    return x * y


def check_proof(
    data: ProofData,
    progress: Callable[[int, int], None] | None = None,
    *,
    all_failures: bool = False,
) -> ExactCheck:
    """Decide the certificate's claim exactly (module docstring).

    Args:
        data: the certificate's data.
        progress: called with (done, total) after each matrix inequality.
        all_failures: decide every inequality even after one failed (default: stop at the
            first failure, which settles the verdict).

    Returns:
        The verdict; ``failures`` names each inequality found not to hold.

    Raises:
        ValueError: when the check exceeds the size limit (:func:`size_refusal`), or the model
            matrix the law inverts is singular.
    """
    refusal = size_refusal(data.size, data.n_checks)
    if refusal:
        raise ValueError(refusal)
    t0 = time.perf_counter()
    failures: list[str] = []
    total, done = data.n_checks, 0

    def verdict() -> ExactCheck:
        return ExactCheck(
            proven=not failures,
            beta=data.beta,
            n_states=data.size,
            n_modes=data.n_modes,
            n_checks=total,
            n_decided=done,
            failures=tuple(failures),
            seconds=time.perf_counter() - t0,
        )

    if not data.beta < 1:
        failures.append(f"beta = {rational_text(data.beta)} is not < 1: no decay is claimed")
        if not all_failures:
            return verdict()
    scaled_p = [_symmetric_integer(p) for p in data.P]
    common = len(scaled_p) == 1
    for i, (p_int, _) in enumerate(scaled_p):
        k = leading_minors_positive(p_int)
        if k < data.size:
            name = "P" if common else f"P_{i}"
            failures.append(
                f"{name} > 0 fails: {name} is not positive definite (its leading principal "
                f"minor of order {k + 1} is <= 0)"
            )
            if not all_failures:
                return verdict()
    b_num, b_den = data.beta.numerator, data.beta.denominator
    for i, ((d_o, d_i), M) in enumerate(mode_matrices(data)):
        m_int, d_m = _integer_scaled(M)
        pi_int, d_pi = scaled_p[0 if common else i]
        for j, (pj_int, d_pj) in enumerate(scaled_p):
            # (b_den² D_Pi D_M² D_Pj) (β² P_i − M_iᵀ P_j M_i), every factor > 0: same signature.
            left = b_num * b_num * d_m * d_m * d_pj
            right = b_den * b_den * d_pi
            mpm = _congruence(m_int, pj_int)
            q = [
                [left * a - right * c for a, c in zip(prow, mrow, strict=True)]
                for prow, mrow in zip(pi_int, mpm, strict=True)
            ]
            k = leading_minors_positive(q)
            done += 1
            if k < data.size:
                cond = "beta^2 P - M^T P M" if common else f"beta^2 P_{i} - M^T P_{j} M"
                failures.append(
                    f"mode (d^O, d^I) = ({d_o}, {d_i}): {cond} > 0 fails (its leading principal "
                    f"minor of order {k + 1} is <= 0)"
                )
                if not all_failures:
                    return verdict()
            if progress is not None:
                progress(done, total)
    return verdict()


# -- the file format ------------------------------------------------------------------------------


def rational_text(x: Fraction) -> str:
    """A rational as text that reads back exactly (``Fraction(text) == x``).

    The shortest decimal (as Python writes floats) when one denotes it, else the terminating
    decimal, else p/q.
    """
    if x.denominator == 1:
        return str(x.numerator)
    short = repr(float(x)) if abs(x) < 1e300 else ""
    if short and Fraction(short) == x:
        return short
    den, twos, fives = x.denominator, 0, 0
    while den % 2 == 0:
        den, twos = den // 2, twos + 1
    while den % 5 == 0:
        den, fives = den // 5, fives + 1
    if den != 1:
        return f"{x.numerator}/{x.denominator}"
    places = max(twos, fives)
    digits = str(abs(x.numerator) * (10**places // x.denominator)).rjust(places + 1, "0")
    sign = "-" if x < 0 else ""
    if not places:
        return sign + digits
    return f"{sign}{digits[:-places]}.{digits[-places:]}".rstrip("0").rstrip(".")


def decimal_text(x: float) -> str:
    """The shortest decimal that reads back as the float64 ``x`` (Python's repr).

    The rational it denotes is what a certificate stores for ``x``.

    Raises:
        ValueError: when ``x`` is not finite.
    """
    x = float(x)
    if x != x or x in (float("inf"), float("-inf")):
        raise ValueError(f"not a finite number: {x}")
    return repr(x)


def encode(data: ProofData, **extra: object) -> dict:
    """JSON-ready record of the proof's data (numbers as text that :func:`decode` reads exactly).

    Args:
        data: the proof's data.
        **extra: further keys of the record (informational: the checker does not read them).
    """

    def vec(v: Sequence[Fraction]) -> list[str]:
        return [rational_text(x) for x in v]

    def mat(m: Sequence[Sequence[Fraction]]) -> list[list[str]]:
        return [vec(r) for r in m]

    return {
        "format": FORMAT,
        **extra,
        "A": mat(data.A),
        "B": vec(data.B),
        "K": vec(data.K),
        "L": mat(data.L),
        "output_delay": list(data.output_delay),
        "input_delay": list(data.input_delay),
        "law": data.law,
        "formulation": data.formulation,
        "beta": rational_text(data.beta),
        "P": [mat(p) for p in data.P],
    }


def _number(x: object, where: str) -> Fraction:
    """The exact rational a JSON number or a text ("0.25", "1/3", "-2e-5") denotes."""
    if isinstance(x, bool) or not isinstance(x, (int, str, Fraction)):
        raise ValueError(f'{where}: must be a number written as text (e.g. "0.25" or "1/3")')
    try:
        return Fraction(x)
    except (ValueError, ZeroDivisionError):
        raise ValueError(f"{where}: {x!r} is not a finite rational number") from None


def _vector(x: object, where: str) -> tuple[Fraction, ...]:
    if not isinstance(x, list):
        raise ValueError(f"{where}: must be a list of numbers")
    return tuple(_number(v, f"{where}[{i}]") for i, v in enumerate(x))


def _matrix(x: object, where: str) -> tuple[tuple[Fraction, ...], ...]:
    if not isinstance(x, list) or not x:
        raise ValueError(f"{where}: must be a non-empty list of rows")
    return tuple(_vector(r, f"{where}[{i}]") for i, r in enumerate(x))


def _delays(x: object, where: str) -> tuple[int, int]:
    if (
        not isinstance(x, list)
        or len(x) != 2
        or not all(isinstance(v, int) and not isinstance(v, bool) for v in x)
    ):
        raise ValueError(f"{where}: must be two integers [h1, h2] (steps)")
    return int(x[0]), int(x[1])


def decode(obj: object) -> ProofData:
    """The proof's data from a record written by :func:`encode`.

    Numbers may be text or JSON numbers (read with ``json.loads(..., parse_float=Fraction)``
    they stay exact too).

    Raises:
        ValueError: naming the key, when a key is missing or malformed, or the sizes disagree.
    """
    if not isinstance(obj, dict):
        raise ValueError("must be a JSON object")
    if obj.get("format") != FORMAT:
        raise ValueError(f"format: got {obj.get('format')!r}; allowed: {FORMAT!r}")
    keys = ("A", "B", "K", "L", "output_delay", "input_delay", "law", "formulation", "beta")
    missing = [k for k in (*keys, "P") if k not in obj]
    if missing:
        raise ValueError(f"{missing[0]}: missing (the proof needs {', '.join(missing)})")
    p = obj["P"]
    if not isinstance(p, list) or not p:
        raise ValueError("P: must be a non-empty list of matrices")
    return ProofData(
        A=_matrix(obj["A"], "A"),
        B=_vector(obj["B"], "B"),
        K=_vector(obj["K"], "K"),
        L=_matrix(obj["L"], "L"),
        output_delay=_delays(obj["output_delay"], "output_delay"),
        input_delay=_delays(obj["input_delay"], "input_delay"),
        law=str(obj["law"]),
        formulation=str(obj["formulation"]),
        P=tuple(_matrix(m, f"P[{i}]") for i, m in enumerate(p)),
        beta=_number(obj["beta"], "beta"),
    )
