import numpy as np
import pytest
from scipy.signal import cont2discrete

from testbed.params import load_gains, load_vehicle
from testbed.plant.lateral_model import LateralModel, continuous_matrices


def test_zoh_matches_scipy_cont2discrete():
    p = load_vehicle("hatchback").lateral
    a_c, b_c, p_c = continuous_matrices(p)
    ad, bd, *_ = cont2discrete((a_c, np.column_stack([b_c, p_c]), np.eye(4), 0), 0.05, "zoh")
    model = LateralModel.from_params(p, dt=0.05)
    np.testing.assert_allclose(model.A, ad, atol=1e-12)
    np.testing.assert_allclose(model.B, bd[:, 0], atol=1e-12)
    np.testing.assert_allclose(model.P, bd[:, 1], atol=1e-12)


def test_paper_gains_give_the_closed_loop_eigenvalues_of_the_notes():
    # NOTES.md §1: Table 1 + Table 2 LQR at 5 m/s, and Table 4 + Table 6 (3 states) at 3.5 m/s.
    model = LateralModel.from_params(load_vehicle("hatchback").lateral)
    k = load_gains("paper-sim").K_lqr[0]
    eig = np.sort(np.abs(np.linalg.eigvals(model.A + np.outer(model.B, k))))
    np.testing.assert_allclose(eig, [0.319, 0.451, 0.938, 0.938], atol=1e-3)
    model3 = LateralModel.from_params(load_vehicle("cs55").lateral, n_states=3)
    k3 = load_gains("paper-field").K_lqr[0]
    eig3 = np.sort(np.abs(np.linalg.eigvals(model3.A + np.outer(model3.B, k3))))
    np.testing.assert_allclose(eig3, [0.040, 0.968, 0.968], atol=1e-3)


def test_three_state_model_drops_beta_row_and_column():
    p = load_vehicle("cs55").lateral
    a4, b4, p4 = continuous_matrices(p, n_states=4)
    a3, b3, p3 = continuous_matrices(p, n_states=3)
    np.testing.assert_array_equal(a3, a4[1:, 1:])
    np.testing.assert_array_equal(b3, b4[1:])
    np.testing.assert_array_equal(p3, p4[1:])
    model = LateralModel.from_params(p, n_states=3)
    assert model.state_names == ("r", "psi_L", "y_L")
    assert model.state_indices == (1, 2, 3)


def test_curvature_enters_heading_and_offset_with_the_speed():
    p = load_vehicle("hatchback").lateral
    _, _, p_c = continuous_matrices(p, v=7.0)
    np.testing.assert_allclose(p_c, [0.0, 0.0, -7.0, -7.0 * p.l_s])


def test_bad_speed_and_period_are_rejected():
    p = load_vehicle("hatchback").lateral
    with pytest.raises(ValueError, match="v: must be a finite speed > 0"):
        continuous_matrices(p, v=0.0)
    with pytest.raises(ValueError, match="dt: must be a finite period > 0"):
        LateralModel.from_params(p, dt=-0.05)
    with pytest.raises(ValueError, match="n_states: must be 3 or 4"):
        continuous_matrices(p, n_states=2)
