import numpy as np
import pytest

from testbed.plant.base import SensorNoise
from testbed.plant.mujoco.plant import MujocoPlant
from testbed.plant.road import straight
from testbed.plant.suv import layout
from testbed.plant.tyre import (
    TyreParams,
    combined_forces,
    low_speed_weight,
    param_array,
    spin_mode_radius,
    steady_slip,
    transient_slip_step,
    tyre_step,
)


def _axles(vehicle):
    loads = layout(vehicle).wheel_load
    lat, mu = vehicle.lateral, vehicle.body.mu
    front = TyreParams.for_axle(lat.c_f, 2 * loads[0], mu)
    rear = TyreParams.for_axle(lat.c_r, 2 * loads[2], mu)
    return (front, lat.c_f), (rear, lat.c_r)


def _fy(p: TyreParams, alpha, kappa=0.0, fz=None):
    alpha = np.atleast_1d(np.asarray(alpha, dtype=float))
    n = alpha.size
    kappa = np.full(n, kappa, dtype=float)
    fz = np.full(n, p.fz0 if fz is None else fz, dtype=float)
    return combined_forces(alpha, kappa, fz, param_array([p] * n))


@pytest.mark.parametrize("name", ["hatchback", "cs55"])
def test_axle_cornering_stiffness_at_static_load_matches_set(name, request):
    vehicle = request.getfixturevalue(name)
    for p, c_axle in _axles(vehicle):
        eps = 1e-5
        _, fy = _fy(p, [eps, -eps])
        stiffness_two_wheels = 2 * (fy[0] - fy[1]) / (2 * eps)
        assert stiffness_two_wheels == pytest.approx(c_axle, rel=1e-4)


def test_lateral_force_is_odd_and_saturates_near_mu_fz(cs55):
    (p, _), _ = _axles(cs55)
    alpha = np.linspace(-0.5, 0.5, 201)
    _, fy = _fy(p, alpha)
    np.testing.assert_allclose(fy, -fy[::-1], atol=1e-9)
    peak = np.max(np.abs(fy))
    assert 0.95 * p.mu * p.fz0 < peak <= p.mu * p.fz0 * (1 + 1e-12)
    # Linear at small slip, far from linear at large slip.
    k = float(p.cornering_stiffness(p.fz0))
    _, fy_small = _fy(p, 1e-4)
    assert fy_small[0] == pytest.approx(k * 1e-4, rel=1e-4)
    assert abs(fy[-1]) < 0.5 * k * alpha[-1]


def test_longitudinal_force_stiffness_and_peak(cs55):
    (p, _), _ = _axles(cs55)
    kappa = np.linspace(-1, 1, 401)
    fx, _ = combined_forces(np.zeros(401), kappa, np.full(401, p.fz0), param_array([p] * 401))
    fx_small, _ = combined_forces(
        np.zeros(1), np.full(1, 1e-5), np.full(1, p.fz0), param_array([p])
    )
    slope = fx_small[0] / 1e-5
    assert slope == pytest.approx(p.p_kx * p.fz0, rel=1e-3)
    assert np.max(np.abs(fx)) == pytest.approx(p.mu * p.fz0, rel=0.02)


def test_combined_slip_stays_inside_the_friction_circle(cs55):
    (p, _), _ = _axles(cs55)
    a, k = np.meshgrid(np.linspace(-0.4, 0.4, 41), np.linspace(-0.6, 0.6, 41))
    a, k = a.ravel(), k.ravel()
    fx, fy = combined_forces(a, k, np.full(a.size, p.fz0), param_array([p] * a.size))
    assert np.max(np.hypot(fx, fy)) <= p.mu * p.fz0 * (1 + 1e-12)
    # Braking or driving takes lateral grip away, and cornering takes longitudinal grip away.
    _, fy_pure = _fy(p, 0.05)
    _, fy_braking = _fy(p, 0.05, kappa=-0.1)
    assert abs(fy_braking[0]) < 0.9 * abs(fy_pure[0])
    fx_pure, _ = combined_forces(np.zeros(1), np.full(1, 0.05), np.full(1, p.fz0), param_array([p]))
    fx_turn, _ = combined_forces(
        np.full(1, 0.1), np.full(1, 0.05), np.full(1, p.fz0), param_array([p])
    )
    assert abs(fx_turn[0]) < 0.9 * abs(fx_pure[0])


def test_load_sensitivity_is_concave_and_zero_at_zero_load(cs55):
    (p, _), _ = _axles(cs55)
    k0, k2 = p.cornering_stiffness(p.fz0), p.cornering_stiffness(2 * p.fz0)
    # Doubling the load less than doubles the stiffness: load transfer loses axle grip.
    assert k0 < k2 < 2 * k0
    fx, fy = combined_forces(
        np.full(2, 0.1), np.full(2, 0.1), np.array([0.0, -100.0]), param_array([p, p])
    )
    assert np.all(fx == 0) and np.all(fy == 0)


def test_transient_slip_relaxes_to_steady_slip():
    sigma = np.array([0.4, 0.4])
    v_x = np.array([3.5, 15.0])
    v_y = np.array([-0.1, 0.3])
    slip = np.zeros(2)
    for _ in range(5000):
        transient_slip_step(slip, v_y, v_x, sigma, 0.002)
    _, alpha_ss = steady_slip(v_x, v_y, np.zeros(2), 0.3)
    np.testing.assert_allclose(slip, np.tan(alpha_ss), rtol=1e-9)
    # The lag is the relaxation length travelled: after σ/|v| the slip is ≈ 63 % built up.
    slip = np.zeros(2)
    steps = round(0.4 / 3.5 / 0.0002)
    for _ in range(steps):
        transient_slip_step(slip, v_y, v_x, sigma, 0.0002)
    assert slip[0] / (0.1 / 3.5) == pytest.approx(1 - np.exp(-1), abs=0.01)


def test_low_speed_weight_blends_smoothly():
    assert low_speed_weight(0.0, 1.0) == 1.0
    assert low_speed_weight(1.0, 1.0) == 0.0
    assert low_speed_weight(-0.5, 1.0) == pytest.approx(0.5)
    w = [low_speed_weight(v, 1.0) for v in np.linspace(0, 1.2, 121)]
    assert np.all(np.diff(w) <= 0) and np.max(np.abs(np.diff(w))) < 0.03


def test_standstill_tyre_is_a_damped_spring(cs55):
    """At rest a sideways push builds a restoring force, not a creeping slip angle."""
    (p, _), _ = _axles(cs55)
    params = param_array([p])
    damping = np.array([[500.0, 5000.0]])
    kappa_t, alpha_t = np.zeros(1), np.zeros(1)
    fx, fy = tyre_step(
        kappa_t,
        alpha_t,
        np.zeros(1),
        np.full(1, 0.01),
        np.zeros(1),
        0.35,
        np.full(1, p.fz0),
        params,
        damping,
        0.002,
    )
    assert fy[0] < 0 and fx[0] == 0
    # Damping plus the first step of carcass deflection.
    k = float(p.cornering_stiffness(p.fz0))
    assert alpha_t[0] == pytest.approx(-0.002 * 0.01 / p.sigma_alpha)
    assert fy[0] == pytest.approx(k * alpha_t[0] - 5000.0 * 0.01, rel=1e-3)


@pytest.mark.parametrize("name", ["hatchback", "cs55"])
def test_spin_slip_scheme_is_stable_at_the_physics_step_where_steady_slip_is_not(name, request):
    vehicle = request.getfixturevalue(name)
    body = vehicle.body
    (p, _), _ = _axles(vehicle)
    k_x = p.p_kx * p.fz0
    plant = MujocoPlant(vehicle, straight(50.0), 0.0, SensorNoise.none())
    damping = plant.low_speed_damping[0, 0]
    for speed in (0.0, 0.3, 1.0, 3.5, 5.0, 15.0, 40.0):
        rho = spin_mode_radius(
            speed,
            k_x,
            body.wheel_radius,
            body.wheel_inertia,
            p.sigma_kappa,
            0.002,
            damping,
            p.v_low,
        )
        assert rho < 1.0, (speed, rho)
    # Without the low-speed damping the standstill mode is only marginally stable.
    rho0 = spin_mode_radius(0.0, k_x, body.wheel_radius, body.wheel_inertia, p.sigma_kappa, 0.002)
    assert rho0 == pytest.approx(1.0, abs=1e-9)
    # The steady-slip model is stiff: its explicit step diverges at the paper's speeds.
    for speed in (3.5, 5.0):
        rho = spin_mode_radius(speed, k_x, body.wheel_radius, body.wheel_inertia, None, 0.002)
        assert rho > 1.0, (speed, rho)


@pytest.mark.parametrize(
    ("key", "value"), [("fz0", -1.0), ("mu", 0.0), ("sigma_kappa", 0.0), ("e_y", 1.5)]
)
def test_bad_tyre_parameter_names_the_key(key, value):
    kw = {"fz0": 4000.0, "p_ky1": 15.0, key: value}
    with pytest.raises(ValueError, match=f"tyre.{key}"):
        TyreParams(**kw)
