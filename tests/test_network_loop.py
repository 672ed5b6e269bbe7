"""The emulator in the closed loop: apply = "arrival", clock offset, told bounds in metrics."""

import tomllib

import numpy as np
import pytest

from testbed.config.io import SCENARIOS_DIR, scenario_from_dict
from testbed.errors import BadInput
from testbed.sim.experiment import simulate
from testbed.sim.metrics import compute_metrics


def _doc(name: str) -> dict:
    with (SCENARIOS_DIR / f"{name}.toml").open("rb") as fh:
        return tomllib.load(fh)


def test_a_command_arriving_mid_period_acts_at_the_next_physics_step():
    doc = _doc("paper-sim")
    doc["duration"] = 1.5
    doc["network"]["downlink"] = {
        "delay": {"kind": "uniform", "unit": "s", "low": 0.06, "high": 0.14},
        "rule": "freshest",
    }
    doc["controller"]["input_bounds"] = [1, 3]
    tick = scenario_from_dict(doc)
    doc["network"]["downlink"]["apply"] = "arrival"
    arrival = scenario_from_dict(doc)
    log_t, err_t = simulate(tick, "proposed", 0)
    log_a, err_a = simulate(arrival, "proposed", 0)
    assert err_t is None and err_a is None
    dt, h = arrival.network.control_period, arrival.plant.physics_step
    down = log_a.downlink
    used = down[down.used].sort_values("applied_time")
    # On the packet log: each command is applied at the first physics step at or after its
    # arrival, not at the next control tick.
    np.testing.assert_allclose(used.applied_time, np.ceil(used.arrival_time / h - 1e-6) * h)
    phase = (used.applied_time / dt) % 1.0
    frame_a, frame_t = log_a.frame, log_t.frame
    u = frame_a.u_cmd.to_numpy()
    changes = u[used.send_step.to_numpy()] != np.concatenate(
        [[0.0], u[used.send_step.to_numpy()[:-1]]]
    )
    mid = used[(phase > 0.02) & (phase < 0.98) & changes]
    assert len(mid) > 5
    # The first command that acts mid-period (and not at a tick) and changes the demand: the
    # two runs agree up to that period, and the applied steering differs at its end.
    first = int(np.floor(mid.applied_time.iloc[0] / dt + 1e-9))
    np.testing.assert_array_equal(frame_a.steer[:first], frame_t.steer[:first])
    assert frame_a.steer[first] != frame_t.steer[first]
    # In the tick run the same command waits for the next tick.
    stamp = int(mid.send_step.iloc[0])
    tick_log = log_t.downlink
    tick_used = tick_log[(tick_log.send_step == stamp) & tick_log.used]
    if len(tick_used):
        assert tick_used.applied_time.iloc[0] == pytest.approx((first + 1) * dt)


def test_apply_arrival_on_the_linear_plant_is_refused():
    doc = _doc("linear-sim")
    doc["network"]["downlink"]["apply"] = "arrival"
    doc["network"]["downlink"]["rule"] = "freshest"
    with pytest.raises(BadInput, match=r"network\.downlink\.apply"):
        scenario_from_dict(doc)


@pytest.mark.parametrize("offset_steps", [2, -1])
def test_clock_offset_shows_in_the_logged_d_O(offset_steps):
    doc = _doc("linear-sim")
    doc["duration"] = 5.0
    doc["network"]["uplink"] = {"delay": {"kind": "uniform", "low": 3, "high": 6}}
    doc["network"]["clock"] = {"offset": offset_steps * 0.05}
    doc["controller"]["output_bounds"] = [2, 8]
    s = scenario_from_dict(doc)
    log, err = simulate(s, "lqr", 0)
    assert err is None
    # (A stamp from before the cloud's time zero reads as 0: those first rows are left out.)
    f = log.frame[(log.frame.d_O_true >= 0) & (log.frame.meas_stamp >= max(offset_steps, 0))]
    np.testing.assert_array_equal(f.d_O, f.d_O_true + offset_steps)
    assert s.to_dict()["network"]["clock"]["offset"] == pytest.approx(offset_steps * 0.05)


def test_metrics_report_delays_beyond_the_told_bounds():
    doc = _doc("linear-sim")
    doc["duration"] = 10.0
    doc["network"]["uplink"] = {
        "delay": {"kind": "gamma", "shape": 2.0, "scale": 0.05, "loc": 0.1},
        "rule": "freshest",
    }
    doc["controller"]["output_bounds"] = [2, 5]
    s = scenario_from_dict(doc)
    log, err = simulate(s, "proposed", 1)
    assert err is None
    m = compute_metrics(log)
    d = log.frame.d_O_true.to_numpy()
    d = d[d >= 0]
    assert m["told_h2_O"] == 5
    assert m["exceed_frac_d_O"] == pytest.approx(np.mean(d > 5))
    assert m["exceed_max_d_O"] == d.max() - 5 > 0
    assert m["exceed_frac_d_I"] == 0.0


def test_an_unbounded_delay_needs_told_bounds():
    doc = _doc("linear-sim")
    doc["network"]["uplink"] = {"delay": {"kind": "pareto", "shape": 2.0, "scale": 0.05}}
    doc["controller"].pop("output_bounds", None)
    with pytest.raises(
        BadInput, match=r"controller\.output_bounds: the uplink's delay is unbounded"
    ):
        scenario_from_dict(doc)


def test_measured_compute_time_delays_each_command_by_the_controller_step():
    doc = _doc("linear-sim")
    doc["duration"] = 2.0
    doc["network"]["downlink"] = {"delay": 2, "compute": "measured", "rule": "freshest"}
    doc["controller"]["input_bounds"] = [2, 4]
    s = scenario_from_dict(doc)
    log, err = simulate(s, "mpc", 0)
    assert err is None
    down = log.downlink
    extra = down.send_time.to_numpy() - np.arange(len(down)) * s.network.control_period
    np.testing.assert_allclose(extra, log.frame.controller_us.to_numpy() * 1e-6, rtol=1e-9)
    np.testing.assert_allclose(down.arrival_time, down.send_time + 2 * s.network.control_period)
