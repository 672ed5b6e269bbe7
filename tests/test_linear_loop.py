"""The paper's loop on the linear plant: known answers and the paper's ordering."""

import numpy as np
import pytest

from controllers import ControllerSetup, DelayBounds, GainMatrices, LinearModelData
from controllers.registry import build_controller
from testbed.network.channel import ChannelConfig
from testbed.network.delays import Constant, Uniform
from testbed.params import load_gains, load_vehicle
from testbed.plant.base import InitialCondition, SensorNoise
from testbed.plant.lateral_model import STATE_NAMES_4, LateralModel
from testbed.plant.linear import LinearPlant
from testbed.plant.road import lane_change, straight
from testbed.sim.loop import run_closed_loop

TRUE = list(STATE_NAMES_4)
PRED = [f"pred_{s}" for s in STATE_NAMES_4]


def _run(
    name,
    vehicle="hatchback",
    gains="paper-sim",
    n_states=4,
    speed=None,
    uplink=Uniform(4, 7, unit="steps"),
    downlink=Uniform(3, 5, unit="steps"),
    bounds_out=None,
    bounds_in=None,
    noise=None,
    path=None,
    seed=0,
    n_steps=400,
    rule="delay-line",
    plant_states=4,
):
    p = load_vehicle(vehicle).lateral
    g = load_gains(gains)
    nominal = LateralModel.from_params(p, v=speed, n_states=n_states)
    plant = LinearPlant(
        LateralModel.from_params(p, v=speed, n_states=plant_states),
        path if path is not None else straight(),
        noise if noise is not None else SensorNoise(),
        InitialCondition(offset=1.0),
        preview_distance=p.l_s,
    )
    setup = ControllerSetup(
        LinearModelData.of(nominal),
        nominal.dt,
        bounds_out or DelayBounds(*uplink.bounds),
        bounds_in or DelayBounds(*downlink.bounds),
        GainMatrices(g.K_lqr, g.K, g.L),
        state_names=tuple(nominal.state_names),
    )
    controller = build_controller(name, setup)
    return run_closed_loop(
        plant,
        controller,
        ChannelConfig(uplink, rule=rule),
        ChannelConfig(downlink, rule=rule),
        n_steps,
        seed=seed,
        state_indices=nominal.state_indices,
    )


def _prediction_error(log, start=10):
    """max |prediction - true state at the step the command reached the actuator|."""
    f = log.frame
    k = f.index[(f.cmd_applied_step >= 0) & (f.step >= start)]
    k = k[f.cmd_applied_step[k] < len(f)]
    pred = f.loc[k, PRED].to_numpy()
    true = f.loc[f.cmd_applied_step[k], TRUE].to_numpy()
    return np.nanmax(np.abs(pred - true), axis=0)


@pytest.mark.parametrize("rule", ["freshest", "delay-line"])
@pytest.mark.parametrize(("d_out", "d_in"), [(5, 4), (7, 3), (4, 5)])
def test_known_answer_predictions_are_exact_with_constant_delays(rule, d_out, d_in):
    logs = {
        name: _run(
            name,
            uplink=Constant(d_out, unit="steps"),
            downlink=Constant(d_in, unit="steps"),
            bounds_out=DelayBounds(4, 7),
            noise=SensorNoise.none(),
            path=lane_change(),
            rule=rule,
        )
        for name in ("proposed", "gonzalez")
    }
    for log in logs.values():
        assert not log.diverged
        assert np.max(_prediction_error(log)) < 1e-9
    # Same prediction, same commands.
    np.testing.assert_allclose(
        logs["proposed"].frame.u_cmd, logs["gonzalez"].frame.u_cmd, rtol=0, atol=1e-12
    )


def test_proposed_prediction_error_stays_bounded_when_the_input_delay_varies():
    log = _run("proposed", noise=SensorNoise.none(), path=lane_change())
    exact = _run("gonzalez", noise=SensorNoise.none(), path=lane_change())
    err, err_exact = _prediction_error(log, start=40), _prediction_error(exact, start=40)
    # Not exact (the input delay is only known by its bounds) but small and bounded: the
    # lateral-offset prediction over 0.35-0.6 s is off by centimetres, not metres.
    assert 1e-6 < err[3] < 0.05
    assert np.all(np.isfinite(err))
    # González's exact Ω still leaves the input-delay part of the prediction uncertain.
    assert err_exact[3] < 0.05


def _mean_abs_y(name, seeds=range(10), **kw):
    out = []
    for seed in seeds:
        log = _run(name, seed=seed, **kw)
        out.append(np.inf if log.diverged else float(np.abs(log.frame.y_L).mean()))
    return np.array(out)


def _converged(log):
    tail = log.frame[log.frame.time >= 15.0]
    return not log.diverged and float(np.abs(tail.y_L).mean()) < 0.1


def test_the_papers_ordering_on_the_linear_plant():
    proposed = _mean_abs_y("proposed")
    gonzalez = _mean_abs_y("gonzalez")
    lqr = _mean_abs_y("lqr")
    mpc = _mean_abs_y("mpc", seeds=range(10))
    assert np.all(np.isfinite(proposed)) and np.all(np.isfinite(gonzalez))
    assert all(_converged(_run("proposed", seed=s)) for s in range(3))
    assert all(_converged(_run("gonzalez", seed=s)) for s in range(3))
    for baseline in (lqr, mpc):
        assert np.mean(baseline) >= 5 * np.mean(proposed)
    # Near-zero delay: LQR with one step each way converges.
    one = Constant(1, unit="steps")
    assert all(_converged(_run("lqr", uplink=one, downlink=one, seed=s)) for s in range(3))


@pytest.mark.parametrize("plant_states", [3, 4])
def test_field_configuration_proposed_at_least_as_good_as_lqr(plant_states):
    kw = dict(
        vehicle="cs55",
        gains="paper-field",
        n_states=3,
        speed=3.5,
        uplink=Uniform(6, 7, unit="steps"),
        downlink=Uniform(4, 8, unit="steps"),
        plant_states=plant_states,
    )
    proposed = _mean_abs_y("proposed", seeds=range(5), **kw)
    lqr = _mean_abs_y("lqr", seeds=range(5), **kw)
    assert np.all(np.isfinite(proposed))
    assert np.mean(proposed) <= np.mean(lqr)


def test_runs_are_deterministic():
    a = _run("proposed", seed=5)
    b = _run("proposed", seed=5)
    cols = [c for c in a.frame.columns if c != "controller_us"]
    assert a.frame[cols].equals(b.frame[cols])
    c = _run("proposed", seed=6)
    assert not a.frame[cols].equals(c.frame[cols])


def test_divergence_stops_the_run_and_is_flagged():
    log = _run("lqr", uplink=Uniform(6, 7, unit="steps"), downlink=Uniform(4, 8, unit="steps"),
               vehicle="cs55", gains="paper-field", n_states=3, speed=3.5)  # fmt: skip
    assert log.diverged
    assert len(log.frame) < 400
    assert "y_L" in log.meta["stop_reason"]
    assert abs(log.frame.y_L.iloc[-1]) > 5.0


@pytest.mark.parametrize("rule", ["freshest", "delay-line"])
def test_cmd_applied_step_is_the_first_step_each_command_reached_the_actuator(rule):
    log = _run("proposed", rule=rule, downlink=Uniform(0, 6, unit="steps"))
    f = log.frame
    first = {}
    for step, stamp in zip(f.step, f.cmd_stamp, strict=True):
        if stamp >= 0 and stamp not in first:
            first[stamp] = step
    expected = np.array([first.get(k, -1) for k in range(len(f))])
    np.testing.assert_array_equal(f.cmd_applied_step.to_numpy(), expected)
    if rule == "delay-line":
        assert np.any(np.diff(f.cmd_stamp[f.cmd_stamp >= 0]) < 0)  # reads did go back in time
