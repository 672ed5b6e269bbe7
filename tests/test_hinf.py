import numpy as np
import pytest

from controllers.hinf import fir_hinf_norm


@pytest.mark.parametrize(
    ("taps", "expected"),
    [
        ([0.0, 0.5, 0.5, 1.0], 2.0),  # non-negative taps: peak at ω = 0, the sum
        ([1.0, -1.0], 2.0),  # 1 - z^-1: peak 2 at ω = π
        ([1.0, 0.3, -1.0], np.sqrt(4.09)),  # e^{-jω}(0.3 + 2j sin ω): peak at ω = π/2
        ([1.0, 0.5, 1.0], 2.5),
        ([1.0, -0.5, 1.0], 2.5),  # |−0.5 − 2| at ω = π
    ],
)
def test_scalar_fir_closed_form(taps, expected):
    assert fir_hinf_norm(np.array(taps)) == pytest.approx(expected, rel=1e-10)


def test_interior_peak_off_grid():
    # |1 + a z^-1 + z^-2| = |a + 2 cos ω|: peak |a| + 2 at ω = 0 or π; a random interior-peaked
    # filter: 1 + 2cos(ω - φ) type, checked against a 10^6-point grid.
    rng = np.random.default_rng(3)
    taps = rng.normal(size=7)
    w = np.linspace(0, np.pi, 1_000_001)
    ref = np.abs(np.exp(-1j * np.outer(w, np.arange(7))) @ taps).max()
    got = fir_hinf_norm(taps)
    assert got >= ref - 1e-12
    assert got == pytest.approx(ref, rel=1e-9)


def test_matrix_fir_closed_form():
    M = np.array([[3.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    taps = np.zeros((3, 3, 2))
    taps[2] = M  # M z^-2: σ_max(M) at every frequency
    assert fir_hinf_norm(taps) == pytest.approx(3.0, rel=1e-12)
    col = np.zeros((2, 2, 1))
    col[0, 0, 0] = 1.0
    col[1, 1, 0] = 1.0  # [1; z^-1]: norm sqrt(2) everywhere
    assert fir_hinf_norm(col) == pytest.approx(np.sqrt(2), rel=1e-12)


def test_zero_and_empty():
    assert fir_hinf_norm(np.zeros(4)) == 0.0
    assert fir_hinf_norm(np.zeros((0, 2, 1))) == 0.0
