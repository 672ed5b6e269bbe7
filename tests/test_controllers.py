import numpy as np
import pytest

from controllers import ControllerSetup, DelayBounds, GainMatrices, LinearModelData
from controllers.lqr import LQRController, dlqr_gain
from controllers.mpc import MPCConfig, MPCController
from controllers.predictor_observer import PredictorObserver
from controllers.registry import build_controller
from testbed.params import load_gains, load_vehicle
from testbed.plant.lateral_model import LateralModel


@pytest.fixture(scope="module")
def sim():
    model = LinearModelData.of(LateralModel.from_params(load_vehicle("hatchback").lateral))
    return model, load_gains("paper-sim")


def _setup(model, g, output=(4, 7), input=(3, 5)):
    return ControllerSetup(
        model, 0.05, DelayBounds(*output), DelayBounds(*input), GainMatrices(g.K_lqr, g.K, g.L)
    )


def test_s_inverse_law_keeps_the_eigenvalues_of_a_plus_bk(sim):
    model, g = sim
    c = PredictorObserver.from_gains(
        model, g.K, g.L, DelayBounds(4, 7), DelayBounds(3, 5), formulation="paper"
    )
    a_f = model.A + np.outer(c.F, c.KS)
    a_bk = model.A + np.outer(model.B, g.K[0])
    np.testing.assert_allclose(
        np.sort_complex(np.linalg.eigvals(a_f)), np.sort_complex(np.linalg.eigvals(a_bk)), atol=1e-9
    )
    assert np.max(np.abs(np.linalg.eigvals(a_bk))) < 1


def test_literal_law_is_the_unstable_pitfall_of_the_notes(sim):
    model, g = sim
    c = PredictorObserver.from_gains(
        model, g.K, g.L, DelayBounds(4, 7), DelayBounds(3, 5), law="literal", formulation="paper"
    )
    rho = np.max(np.abs(np.linalg.eigvals(model.A + np.outer(c.F, c.KS))))
    assert rho == pytest.approx(9.58, abs=0.01)


def test_dlqr_gain_solves_the_riccati_equation(sim):
    model, _ = sim
    k = dlqr_gain(model, np.array([0.0, 0.0, 1.0, 1.0]), 10.0)
    assert np.max(np.abs(np.linalg.eigvals(model.A + np.outer(model.B, k)))) < 1
    # A gain from a larger input weight is gentler.
    k_soft = dlqr_gain(model, np.array([0.0, 0.0, 1.0, 1.0]), 1000.0)
    assert np.linalg.norm(k_soft) < np.linalg.norm(k)


def test_mpc_respects_the_input_bound_and_steers_back(sim):
    model, _ = sim
    mpc = MPCController.from_model(model)
    mpc.reset(10)
    u_far = mpc.step(0, np.array([0.0, 0.0, 0.0, 20.0]), 0)  # 20 m left of the path
    assert u_far == pytest.approx(-0.2, abs=1e-4)
    mpc.reset(10)
    u_near = mpc.step(0, np.array([0.0, 0.0, 0.0, 0.1]), 0)
    assert -0.2 < u_near < 0.0


def test_controllers_output_zero_until_the_first_packet(sim):
    model, g = sim
    for name in ("lqr", "mpc", "mpc-delay-aware", "proposed"):
        c = build_controller(name, _setup(model, g))
        c.reset(5)
        assert c.step(0, np.zeros(4), -1) == 0.0
        assert c.output_delay == -1


def test_gonzalez_refuses_to_run_without_its_oracle(sim):
    model, g = sim
    c = build_controller("gonzalez", _setup(model, g))
    c.reset(5)
    with pytest.raises(RuntimeError, match="attach_oracle"):
        c.step(0, np.zeros(4), 0)


def test_stale_packet_beyond_h2_is_not_used_for_correction(sim):
    model, g = sim
    c = PredictorObserver.from_gains(
        model, g.K, g.L, DelayBounds(4, 7), DelayBounds(3, 3), formulation="paper"
    )
    c.reset(40)
    y = np.array([0.0, 0.0, 0.0, 1.0])
    for k in range(4, 12):
        c.step(k, y, 4 if k < 10 else 2)  # at k >= 10 the held packet is 8 steps old
    z_before = c._z.copy()
    u = c.step(12, y * 100.0, 3)  # d = 9 > h2: a wild stale measurement must change nothing
    np.testing.assert_allclose(c._z, model.A @ z_before + c.F * u + c._g[12])
    assert c.output_delay == 9


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda m, g: LQRController.from_gain(np.zeros((2, 2))), "K: must have shape"),
        (
            lambda m, g: PredictorObserver.from_gains(
                m, g.K[:, :3], g.L, DelayBounds(4, 7), DelayBounds(3, 5)
            ),
            r"K: must have shape \(1, 4\)",
        ),
        (
            lambda m, g: PredictorObserver.from_gains(
                m, g.K, g.L[:3], DelayBounds(4, 7), DelayBounds(3, 5)
            ),
            r"L: must be a finite \(4, 4\) matrix",
        ),
        (lambda m, g: DelayBounds(5, 3), "need h1 <= h2"),
        (lambda m, g: DelayBounds(-1, 3), "delay bound must be >= 0"),
        (lambda m, g: MPCConfig(prediction_horizon=0), "prediction_horizon: must be an integer"),
        (lambda m, g: MPCConfig(control_horizon=20), "control_horizon: must be an integer in"),
        (lambda m, g: MPCConfig(u_max=float("nan")), "u_max: must be > 0"),
        (
            lambda m, g: LinearModelData(np.eye(2) * np.nan, np.ones(2), np.ones(2)),
            "A: every entry",
        ),
        (
            lambda m, g: build_controller("pid", _setup(m, g)),
            "controller: unknown controller 'pid'; allowed: lqr, mpc",
        ),
    ],
)
def test_bad_controller_input_names_the_field(sim, build, match):
    model, g = sim
    with pytest.raises(ValueError, match=match):
        build(model, g)


def test_condensed_osqp_backend_agrees_with_the_cvxpy_problem(sim):
    model, _ = sim
    fast, reference = (
        MPCController.from_model(model),
        MPCController.from_model(model, backend="cvxpy"),
    )
    n = 120
    rho = np.random.default_rng(1).normal(0.0, 0.02, n)
    fast.reset(n, rho)
    reference.reset(n, rho)
    rng = np.random.default_rng(0)
    saturated = 0
    for k in range(n):
        y = rng.normal(0.0, [0.05, 0.05, 0.1, 1.5])
        u_fast, u_ref = fast.step(k, y, k - 3), reference.step(k, y, k - 3)
        assert u_fast == pytest.approx(u_ref, abs=1e-5)
        saturated += abs(u_ref) > 0.2 - 1e-6
    assert saturated > 5  # the comparison covers the constrained case too


def test_mpc_plan_minimises_the_cost_of_a_plain_forward_simulation(sim):
    from scipy.optimize import minimize

    model, _ = sim
    cfg = MPCConfig()
    w = np.asarray(cfg.output_weights)

    def cost(plan, x0, rho):
        x, total = x0.copy(), 0.0
        for i in range(cfg.prediction_horizon):
            u = plan[min(i, cfg.control_horizon - 1)]
            x = model.A @ x + model.B * u + model.P * rho[i]
            total += np.sum((w * x) ** 2) + (cfg.input_weight * u) ** 2
        return total

    rng = np.random.default_rng(4)
    mpc = MPCController.from_model(model, cfg)
    for trial in range(8):
        x0 = rng.normal(0.0, [0.05, 0.05, 0.1, 2.0 if trial % 2 else 0.3])
        rho = rng.normal(0.0, 0.02, cfg.prediction_horizon)
        mpc.reset(cfg.prediction_horizon, rho)  # the planned curvature is the preview
        u_mpc = mpc.solve(x0, 0)
        best = minimize(
            cost, np.zeros(cfg.control_horizon), args=(x0, rho), method="L-BFGS-B",
            bounds=[(-cfg.u_max, cfg.u_max)] * cfg.control_horizon,
            options={"ftol": 1e-15, "gtol": 1e-12},
        )  # fmt: skip
        assert u_mpc == pytest.approx(best.x[0], abs=1e-5)
