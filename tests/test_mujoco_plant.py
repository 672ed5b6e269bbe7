import math
from dataclasses import replace

import numpy as np
import pytest

from testbed.plant.base import InitialCondition, Plant, SensorNoise
from testbed.plant.lateral_model import continuous_matrices
from testbed.plant.mujoco import MujocoPlant, SpeedHold, SteeringActuator, Timing
from testbed.plant.road import lane_change, straight

G = 9.81


def _plant(vehicle, speed, path=None, **kw):
    kw.setdefault("noise", SensorNoise.none())
    kw.setdefault("initial", InitialCondition(offset=0.0))
    return MujocoPlant(vehicle, path if path is not None else straight(400.0), speed, **kw)


def _steady(plant, delta, seconds):
    """Mean [β, r] and lateral acceleration v·r over the last second of a steering step."""
    plant.reset(0)
    rows = []
    for _ in range(round(seconds / plant.dt)):
        plant.step(delta)
        x = plant.state()
        rows.append((x[0], x[1], plant.forward_speed() * x[1]))
    tail = np.array(rows[-round(1.0 / plant.dt) :])
    return tail.mean(axis=0)


def test_implements_the_plant_protocol(cs55):
    plant = _plant(cs55, 3.5)
    assert isinstance(plant, Plant)
    assert plant.dt == 0.05 and plant.speed == 3.5


@pytest.mark.parametrize(
    ("name", "speed", "delta"),
    [
        ("hatchback", 5.0, 0.02),
        ("cs55", 3.5, 0.03),
        ("hatchback", 15.0, 0.008),
        ("cs55", 15.0, 0.008),
    ],
)
def test_linear_range_steady_state_matches_the_paper_model(name, speed, delta, request):
    vehicle = request.getfixturevalue(name)
    a, b, _ = continuous_matrices(vehicle.lateral, speed)
    beta_ss, r_ss = -np.linalg.solve(a[:2, :2], b[:2]) * delta
    beta, r, a_y = _steady(_plant(vehicle, speed), delta, 5.0)
    assert a_y < 0.15 * vehicle.body.mu * G, "the step is not in the linear range"
    assert r == pytest.approx(r_ss, rel=0.10)
    assert beta == pytest.approx(beta_ss, rel=0.10)


@pytest.mark.parametrize("name", ["hatchback", "cs55"])
def test_lateral_acceleration_saturates_near_mu_g_in_both_tyre_modes(name, request):
    vehicle = request.getfixturevalue(name)
    mu_g = vehicle.body.mu * G
    speed, wb = 15.0, vehicle.lateral.wheelbase
    deltas = (0.004, 0.06, 0.1, 0.14, 0.3)
    peaks, small = {}, {}
    for mode in ("magic-formula", "native"):
        plant = _plant(vehicle, speed, tyre_mode=mode)
        a_y = [_steady(plant, d, 3.0)[2] for d in deltas]
        assert plant.warning is None
        peaks[mode] = max(a_y)
        small[mode] = a_y[0]
        # Saturation: the largest steering gets nowhere near its linear share.
        assert a_y[-1] < 0.5 * (deltas[-1] / deltas[0]) * a_y[0]
        assert max(a_y) < 1.02 * mu_g
    assert 0.75 * mu_g < peaks["magic-formula"]
    assert 0.6 * mu_g < peaks["native"]
    # In the linear range MuJoCo's friction is no tyre: it rolls like a kinematic bicycle (no
    # slip angles), while the Magic Formula tyres follow the paper's cornering stiffnesses.
    kinematic = speed**2 * deltas[0] / wb
    a, b, _ = continuous_matrices(vehicle.lateral, speed)
    linear = speed * (-np.linalg.solve(a[:2, :2], b[:2]) * deltas[0])[1]
    assert small["native"] == pytest.approx(kinematic, rel=0.05)
    assert small["magic-formula"] == pytest.approx(linear, rel=0.05)


def _roll(quat: np.ndarray) -> float:
    w, x, y, z = quat
    return math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))


@pytest.mark.parametrize(("name", "gradient"), [("hatchback", None), ("cs55", None), ("cs55", 3.5)])
def test_steady_cornering_at_0_3g_rolls_by_the_configured_roll_gradient(name, gradient, request):
    vehicle = request.getfixturevalue(name)
    if gradient is not None:
        vehicle = replace(vehicle, body=replace(vehicle.body, roll_gradient=gradient))
    lat, speed = vehicle.lateral, 12.0
    # The steering of a 0.3 g steady turn on the linear model: a_y = v² δ / (L + K_us v²).
    k_us = lat.m * (lat.l_r * lat.c_r - lat.l_f * lat.c_f) / (lat.wheelbase * lat.c_f * lat.c_r)
    delta = 0.3 * G * (lat.wheelbase + k_us * speed**2) / speed**2
    plant = _plant(vehicle, speed)
    rows = []
    for _ in range(round(4.0 / plant.dt)):
        plant.step(delta)
        rows.append((plant.forward_speed() * plant.state()[1], _roll(plant.data.qpos[3:7])))
    assert plant.warning is None
    a_y, roll = np.mean(rows[-20:], axis=0)
    assert 0.25 * G < a_y < 0.35 * G
    # The body rolls out of the turn (left turn, right side down: positive roll about x).
    measured = math.degrees(roll) / (a_y / G)
    assert measured == pytest.approx(vehicle.body.roll_gradient, rel=0.15)


@pytest.mark.parametrize("name", ["hatchback", "cs55"])
def test_car_at_rest_with_zero_command_stays_put(name, request):
    vehicle = request.getfixturevalue(name)
    plant = _plant(vehicle, 0.0)
    x0, y0, yaw0 = plant.pose()
    for _ in range(round(10.0 / plant.dt)):
        plant.step(0.0)
    x1, y1, yaw1 = plant.pose()
    assert plant.warning is None
    assert math.hypot(x1 - x0, y1 - y0) < 0.01
    assert abs(yaw1 - yaw0) < 1e-3


def _trajectory(plant, seed, n=100):
    plant.reset(seed)
    out = []
    for k in range(n):
        y = plant.measure()
        plant.step(-0.1 * y[3] - 0.5 * y[2] + 0.02 * math.sin(0.3 * k))
        out.append(np.concatenate([y, plant.state(), plant.pose(), [plant.steering_applied]]))
    return np.array(out)


def test_same_seed_same_trajectory_to_the_bit(hatchback):
    kw = {"noise": SensorNoise(), "initial": InitialCondition(offset=1.0)}
    plant = MujocoPlant(hatchback, lane_change(), 5.0, **kw)
    first = _trajectory(plant, 7)
    again = _trajectory(plant, 7)
    other = _trajectory(MujocoPlant(hatchback, lane_change(), 5.0, **kw), 7)
    assert np.array_equal(first, again)
    assert np.array_equal(first, other)
    assert not np.array_equal(first, _trajectory(plant, 8))


def test_initial_condition_and_measurement_noise(cs55):
    ls = cs55.lateral.l_s
    initial = InitialCondition(offset=1.0, heading=0.05, s=10.0)
    plant = MujocoPlant(cs55, straight(200.0), 3.5, SensorNoise(), initial)
    x = plant.state()
    assert x[2] == pytest.approx(0.05, abs=1e-3)
    assert x[3] == pytest.approx(1.0 + ls * math.sin(0.05), abs=5e-3)
    assert plant.station() == pytest.approx(10.0, abs=0.01)
    assert plant.forward_speed() == pytest.approx(3.5, rel=1e-6)
    noise = np.array([plant.measure() - x for _ in range(4000)])
    np.testing.assert_allclose(noise.std(axis=0), SensorNoise().std, rtol=0.06)
    np.testing.assert_allclose(noise.mean(axis=0), 0.0, atol=0.1 * max(SensorNoise().std))


def test_steering_actuator_rate_limit_lag_and_dead_time(cs55):
    steering = SteeringActuator(rate_limit=0.5, time_constant=0.05, dead_time=0.1, max_angle=0.5)
    plant = _plant(cs55, 3.5, steering=steering)
    wb, half_track = cs55.lateral.wheelbase, cs55.body.track_front / 2
    applied, knuckles, targets = [], [], []
    for _ in range(20):
        plant.step(0.2)
        applied.append(plant.steering_applied)
        knuckles.append([plant.data.joint(f"steer_{c}").qpos[0] for c in ("fl", "fr")])
        t = math.tan(applied[-1])
        targets.append(
            [math.atan(wb * t / (wb - half_track * t)), math.atan(wb * t / (wb + half_track * t))]
        )
    applied = np.array(applied)
    # Nothing moves during the 0.1 s dead time (two control periods).
    assert applied[0] == 0.0 and applied[1] == 0.0
    # Then at most the rate limit, and the lag keeps it below the rate-limited ramp.
    assert np.all(np.diff(applied) <= 0.5 * plant.dt + 1e-12)
    assert 0.0 < applied[2] < 0.5 * plant.dt
    assert applied[-1] == pytest.approx(0.2, abs=0.01)
    # The knuckles are at the Ackermann angles of the actuator's output, lagging it by less
    # than one 2 ms physics step even on the rate-limited ramp.
    np.testing.assert_allclose(knuckles, np.array(targets), atol=0.5 * 0.002)
    # The knuckles follow through the Ackermann geometry: the inner (left) wheel steers more.
    left = plant.data.joint("steer_fl").qpos[0]
    right = plant.data.joint("steer_fr").qpos[0]
    assert left > 0.2 > right > 0.18


@pytest.mark.parametrize("speed", [0.3, 1.0, 3.5])
def test_wheel_spin_and_transient_slip_are_stable_at_2ms_at_low_speed(cs55, speed):
    """A disturbed wheel spin at low speed settles back instead of ringing up at the 2 ms step."""
    plant = _plant(cs55, speed, physics_step=0.002)
    rolling = speed / cs55.body.wheel_radius
    spin_dofs = [plant.model.joint(f"spin_{c}").dofadr[0] for c in ("fl", "fr", "rl", "rr")]
    plant.data.qvel[spin_dofs] = rolling * np.array([1.5, 0.5, 1.3, 0.7]) + 1.0
    peaks = []
    for _ in range(40):
        plant.step(0.0)
        kappa, _ = plant.tyre_slips()
        peaks.append(np.max(np.abs(kappa)))
    assert plant.warning is None
    assert np.max(peaks[20:]) < 1e-3
    assert np.max(peaks[-5:]) <= np.max(peaks[10:15]) + 1e-9
    np.testing.assert_allclose(
        plant.spin_rates(), plant.forward_speed() / cs55.body.wheel_radius, rtol=2e-3, atol=1e-3
    )


def test_numerical_trouble_is_reported_not_raised(cs55):
    plant = _plant(cs55, 3.5)
    plant.step(float("nan"))
    assert "steering" in plant.warning
    plant.reset(0)
    assert plant.warning is None
    plant.data.qvel[0] = np.nan
    plant.step(0.0)
    assert plant.warning is not None and "MuJoCo warning" in plant.warning


def test_configuration_is_validated(cs55):
    with pytest.raises(ValueError, match="integer multiple"):
        MujocoPlant(cs55, straight(), 3.5, control_period=0.05, physics_step=0.003)
    with pytest.raises(ValueError, match="speed"):
        MujocoPlant(cs55, straight(), -1.0)
    with pytest.raises(ValueError, match="tyre_mode"):
        MujocoPlant(cs55, straight(), 3.5, tyre_mode="brush")
    with pytest.raises(ValueError, match=r"steering\.rate_limit"):
        SteeringActuator(rate_limit=0.0)
    with pytest.raises(ValueError, match=r"speed_hold\.kp"):
        SpeedHold(kp=-1.0)
    assert Timing(0.05, 0.001).substeps == 50
    assert SteeringActuator.from_body(cs55.body).rate_limit == cs55.body.steer_rate_max


def test_mujoco_warnings_go_to_the_plant_not_to_a_log_file(cs55, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    plant = _plant(cs55, 3.5)
    plant.data.qvel[0] = np.nan
    plant.step(0.0)
    assert "Nan, Inf or huge value in QVEL" in plant.warning
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
