"""The predictor-observers' two formulations against each other and against an exact oracle.

See docs/predictor-observer-numerics.md: the ``state`` formulation computes the paper's commands
without forming A^{-h}; ``paper`` is the paper's arithmetic.
"""

import dataclasses

import numpy as np
import pytest
from exact_predictor_observer import ExactPaperObserver, Recorder, relative_error

from controllers import DelayBounds, LinearModelData
from controllers.predictor_observer import GonzalezController, PredictorObserver
from testbed.config import load_scenario, shipped_scenarios
from testbed.network.channel import ChannelConfig
from testbed.network.delays import Constant, Sum, Uniform
from testbed.params import load_gains, load_vehicle
from testbed.plant.base import InitialCondition, SensorNoise
from testbed.plant.lateral_model import STATE_NAMES_4, LateralModel
from testbed.plant.linear import LinearPlant
from testbed.plant.road import lane_change
from testbed.sim import build
from testbed.sim.experiment import simulate
from testbed.sim.loop import run_closed_loop

VEHICLES = {"cs55": ("paper-field", 3), "hatchback": ("paper-sim", 4)}
CLASSES = {"proposed": PredictorObserver, "gonzalez": GonzalezController}


def U(low: int, high: int) -> Uniform:
    return Uniform(low, high, unit="steps")


def C(steps: int) -> Constant:
    return Constant(steps, unit="steps")


def SUM(*parts) -> Sum:
    return Sum(parts)


NOISE = SensorNoise((0.0035, 0.0017, 0.0017, 0.02))  # the shipped scenarios' sensor


def _run(vehicle, name, up, down, formulation, n_steps=600, noise=None, seed=0, record=False):
    """A closed-loop run on the linear plant of the controller's own model (lane change)."""
    gains, n = VEHICLES[vehicle]
    p, g = load_vehicle(vehicle).lateral, load_gains(gains)
    nominal = LateralModel.from_params(p, n_states=n)
    plant = LinearPlant(
        LateralModel.from_params(p, n_states=n),
        lane_change(),
        noise or SensorNoise.none(),
        InitialCondition(offset=1.0),
        preview_distance=p.l_s,
    )
    controller = CLASSES[name].from_gains(
        LinearModelData.of(nominal),
        g.K,
        g.L,
        DelayBounds(*up.bounds),
        DelayBounds(*down.bounds),
        formulation=formulation,
    )
    wrapped = Recorder(controller) if record else controller
    log = run_closed_loop(
        plant,
        wrapped,
        ChannelConfig(up, rule="delay-line"),
        ChannelConfig(down, rule="delay-line"),
        n_steps,
        seed=seed,
        state_indices=nominal.state_indices,
    )
    return log, wrapped, nominal


def _relative_prediction_error(log, n):
    """max over states of |prediction − true state at actuation| / max |state| over the run."""
    f, names = log.frame, list(STATE_NAMES_4)[4 - n :]
    k = f.index[(f.cmd_applied_step >= 0)]
    k = k[f.cmd_applied_step[k] < len(f)]
    pred = f.loc[k, [f"pred_{s}" for s in names]].to_numpy()
    true = f.loc[f.cmd_applied_step[k], names].to_numpy()
    scale = np.max(np.abs(f[names].to_numpy()), axis=0)
    return float(np.max(np.nanmax(np.abs(pred - true), axis=0) / scale))


@pytest.mark.parametrize("name", ["proposed", "gonzalez"])
@pytest.mark.parametrize("vehicle", ["cs55", "hatchback"])
def test_constant_delays_up_to_40_steps_predict_exactly_and_track(vehicle, name):
    # Noiseless, d^O = d^I = d told [d, d]: in exact arithmetic the prediction is exact, so the
    # loop is the delay-free one, shifted; only the open-loop start grows with d.
    mean_y = []
    for d in range(1, 41):
        log, _, nominal = _run(vehicle, name, C(d), C(d), "state")
        assert not log.diverged and len(log.frame) == 600, f"d = {d}"
        assert _relative_prediction_error(log, nominal.A.shape[0]) < 1e-6, f"d = {d}"
        mean_y.append(float(np.mean(np.abs(log.frame.y_L))))
    inc = np.diff(mean_y)
    assert np.all(inc > 0)
    assert np.max(np.abs(np.diff(inc))) < 0.1 * np.median(inc)  # smooth: no jump anywhere


def test_the_papers_formulation_fails_on_the_cs55_where_the_state_one_does_not():
    # The measurement, reproduced: constant d = 13 on the CS55.
    paper, _, _ = _run("cs55", "proposed", C(13), C(13), "paper")
    state, _, _ = _run("cs55", "proposed", C(13), C(13), "state")
    assert np.mean(np.abs(paper.frame.y_L)) > 5 * np.mean(np.abs(state.frame.y_L))
    # From d = 30, S is singular in float64: the paper's formulation is refused, by name.
    with pytest.raises(ValueError, match=r"formulation: 'paper' cannot be used .* 'state'"):
        _run("cs55", "proposed", C(30), C(30), "paper", n_steps=5)


def _exact(rec, nominal, name, up, down, prec=None):
    g = load_gains(VEHICLES["cs55" if nominal.A.shape[0] == 3 else "hatchback"][0])
    oracle = ExactPaperObserver(
        nominal.A, nominal.B, nominal.P, g.K, g.L, up.bounds, down.bounds,
        rec._curvature, name == "gonzalez", prec,
    )  # fmt: skip
    return oracle.run(rec)


CASES = {
    "paper-sim bounds": ("hatchback", U(4, 7), U(3, 5)),
    "paper-field bounds": ("cs55", SUM(C(1), U(5, 6)), SUM(U(2, 6), C(2))),
    "cs55 up to 40": ("cs55", U(30, 40), U(20, 40)),
    "hatchback up to 40": ("hatchback", U(35, 40), U(30, 40)),
}


@pytest.mark.parametrize("name", ["proposed", "gonzalez"])
@pytest.mark.parametrize("case", list(CASES))
def test_commands_agree_with_the_exact_oracle(case, name):
    vehicle, up, down = CASES[case]
    _, rec, nominal = _run(vehicle, name, up, down, "state", 300, NOISE, seed=3, record=True)
    u_exact, pred_exact = _exact(rec, nominal, name, up, down)
    assert np.max(np.abs(u_exact)) > 0.01  # a run that steers
    assert relative_error(rec.u, u_exact) < 1e-9
    started = ~np.isnan(pred_exact[:, 0])
    scale = np.max(np.abs(pred_exact[started]), axis=0)
    assert np.max(np.abs(rec.pred[started] - pred_exact[started]) / scale) < 1e-9


def test_each_formulations_error_against_the_oracle():
    # Where the paper's formulation is well conditioned (hatchback, h2^I = 5) both are exact to
    # round-off; at the field test's bounds (CS55, h2^I = 8, ‖A^-8‖ ≈ 1e11) the paper's loses
    # about ten digits, the state formulation none.
    errors = {}
    for case in ("paper-sim bounds", "paper-field bounds"):
        vehicle, up, down = CASES[case]
        for form in ("paper", "state"):
            _, rec, nominal = _run(vehicle, "proposed", up, down, form, 300, NOISE, 3, True)
            u_exact, _ = _exact(rec, nominal, "proposed", up, down)
            errors[case, form] = relative_error(rec.u, u_exact)
    assert errors["paper-sim bounds", "paper"] < 1e-12
    assert errors["paper-sim bounds", "state"] < 1e-12
    assert errors["paper-field bounds", "state"] < 1e-12
    assert errors["paper-field bounds", "paper"] > 1e-9  # the oracle sees the round-off


def test_the_oracle_is_exact_to_far_below_the_tolerances():
    vehicle, up, down = CASES["cs55 up to 40"]  # the worst conditioning: ‖A^-40‖ ≈ 3e55
    _, rec, nominal = _run(vehicle, "proposed", up, down, "state", 120, NOISE, 3, True)
    u_auto, _ = _exact(rec, nominal, "proposed", up, down)
    u_more, _ = _exact(rec, nominal, "proposed", up, down, prec=400)
    assert relative_error(u_auto, u_more) < 1e-30


def _paper_is_well_conditioned(sc):
    """The paper's round-off amplification ‖S⁻¹‖ max_i ‖A^{-i}‖ (i ≤ h2^I) below 1e3."""
    a = build.controller_model(sc).A
    h1, h2 = sc.controller.input_bounds.low, sc.controller.input_bounds.high
    a_neg = [np.linalg.matrix_power(np.linalg.inv(a), i) for i in range(h2 + 1)]
    s_inv = np.linalg.inv(0.5 * (a_neg[h1] + a_neg[h2]))
    return np.linalg.norm(s_inv, 2) * max(np.linalg.norm(m, 2) for m in a_neg) < 1e3


def test_both_formulations_give_the_same_commands_in_every_well_conditioned_shipped_scenario():
    checked = []
    for sc_name in shipped_scenarios():
        sc = load_scenario(sc_name)
        # The linear plant has one speed, and no physics steps to apply a command on arrival.
        if (
            sc.profiled
            or sc.platoon is not None  # a platoon's followers run a CACC
            or sc.network.downlink.apply == "arrival"
            or not _paper_is_well_conditioned(sc)
        ):
            continue
        sc = sc.with_overrides(plant_kind="linear", duration=15.0)
        sc = dataclasses.replace(sc, fleet=None)  # a fleet scenario: its vehicle 0 alone
        for name in set(sc.controllers) & {"proposed", "gonzalez"}:
            commands = []
            for form in ("paper", "state"):
                ctl = dataclasses.replace(sc.controller, formulation=form)
                log, error = simulate(dataclasses.replace(sc, controller=ctl), name, seed=0)
                assert error is None
                commands.append(log.frame.u_cmd.to_numpy())
            assert relative_error(commands[1], commands[0]) < 1e-12, (sc_name, name)
            checked.append(sc_name)
    assert {"paper-sim", "linear-sim", "paper-sim-loss"} <= set(checked)


@pytest.mark.parametrize("formulation", ["paper", "state"])
@pytest.mark.parametrize("name", ["proposed", "gonzalez"])
def test_the_documented_linear_system_is_what_a_step_computes(name, formulation):
    # The public maps (module docstring of controllers.predictor_observer) reproduce the step,
    # with a packet beyond h2^O (open loop) in the middle.
    model = LinearModelData.of(LateralModel.from_params(load_vehicle("hatchback").lateral))
    g = load_gains("paper-sim")
    c = CLASSES[name].from_gains(
        model, g.K, g.L, DelayBounds(4, 7), DelayBounds(0, 5), formulation=formulation
    )
    n_steps, rng = 60, np.random.default_rng(1)
    rho = np.linspace(0.0, 0.02, n_steps)
    applied = rng.normal(0.0, 0.05, n_steps)
    c.reset(n_steps, rho)
    if c.needs_oracle:
        c.attach_oracle(applied)
    m, d_max, h2 = c.window, 7, 5
    u_pad = np.zeros(m + n_steps)
    a_pad = np.concatenate([np.zeros(m), applied])
    r_pad = np.concatenate([np.full(d_max, rho[0]), rho, np.full(h2 + 1, rho[-1])])
    xi = None
    for k in range(n_steps):
        if k < 4:  # nothing has arrived yet
            assert c.step(k, np.zeros(4), -1) == 0.0
            continue
        d = 9 if 30 <= k < 34 else 4 + k % 4
        y = rng.normal(0.0, [0.01, 0.01, 0.02, 0.3])
        u = c.step(k, y, k - d)
        u_w, a_w, r_w = u_pad[k : k + m], a_pad[k : k + m], r_pad[k : k + c.curvature_window]
        if xi is None:
            xi = (c.estimate_output[d] @ y + c.estimate_inputs[d] @ u_w
                  + c.estimate_applied[d] @ a_w + c.estimate_curvature[d] @ r_w)  # fmt: skip
        u_doc = c.command_state @ xi + c.command_inputs @ u_w + c.command_curvature @ r_w
        x_pred = c.prediction_state @ xi + c.prediction_inputs @ u_w + c.prediction_curvature @ r_w
        assert u == pytest.approx(u_doc, rel=1e-12, abs=1e-15)
        np.testing.assert_allclose(c.prediction, x_pred, rtol=1e-10, atol=1e-13)
        nxt = model.A @ xi + c.model_inputs @ u_w + c.model_now * u + c.model_curvature @ r_w
        if d <= d_max:
            xi_bar = (c.estimate_output[d] @ y + c.estimate_inputs[d] @ u_w
                      + c.estimate_applied[d] @ a_w + c.estimate_curvature[d] @ r_w)  # fmt: skip
            nxt = nxt + c.L @ (xi_bar - xi)
        xi = nxt
        u_pad[m + k] = u
    np.testing.assert_allclose(c._z, xi, rtol=1e-9, atol=1e-12)


def test_long_delay_scenario_tracks_on_the_mujoco_plant_in_the_state_formulation():
    sc = load_scenario("long-delay")
    assert sc.plant.kind == "mujoco" and sc.plant.vehicle.name == "cs55"
    assert sc.controller.formulation == "state"
    assert sc.network.uplink.delay.step_bounds() == (
        10,
        16,
    ) and sc.network.downlink.delay.step_bounds() == (
        10,
        20,
    )
    log, error = simulate(sc, "proposed", seed=0)
    assert error is None and not log.diverged
    y = np.abs(log.frame.y_L.to_numpy())
    assert np.mean(y) < 0.3 and np.max(y[-100:]) < 0.1  # tracks, and settles on the lane
    paper = dataclasses.replace(sc.controller, formulation="paper")
    with np.errstate(all="ignore"):  # its observer overflows: the run stops as diverged
        short = dataclasses.replace(sc, controller=paper).with_overrides(duration=12.0)
        log, _ = simulate(short, "proposed", seed=0)
    assert log.diverged  # the paper's arithmetic at these delays
