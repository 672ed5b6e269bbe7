"""Metrics of a run: known answers on hand-made RunLogs, and on real runs."""

import math

import numpy as np
import pandas as pd
import pytest

from testbed.config import load_scenario
from testbed.plant.lateral_model import STATE_NAMES_4
from testbed.sim.experiment import run_scenario
from testbed.sim.loop import RunLog
from testbed.sim.metrics import TIMING_KEYS, compute_metrics, prediction_errors


def _frame(y, psi, pred_y=None, applied=None, us=None):
    n = len(y)
    f = {"step": np.arange(n), "time": 0.05 * np.arange(n)}
    f["beta"] = np.zeros(n)
    f["r"] = np.zeros(n)
    f["psi_L"] = np.asarray(psi, float)
    f["y_L"] = np.asarray(y, float)
    for s in STATE_NAMES_4:
        f[f"pred_{s}"] = np.full(n, np.nan)
    if pred_y is not None:
        f["pred_y_L"] = np.asarray(pred_y, float)
    f["u_cmd"] = np.full(n, 0.1)
    f["steer"] = np.linspace(-0.2, 0.1, n)
    f["d_O"] = np.array([-1] + [4] * (n - 1))
    f["d_I"] = np.array([-1, -1] + [3] * (n - 2))
    f["cmd_applied_step"] = np.asarray(applied if applied is not None else [-1] * n)
    f["controller_us"] = np.asarray(us if us is not None else np.arange(1, n + 1), float)
    return pd.DataFrame(f)


def test_tracking_metrics_known_answers():
    log = RunLog(_frame([1.0, -1.0, 2.0, -2.0], [0.1, -0.3, 0.0, 0.0]), {"n_steps_planned": 10})
    m = compute_metrics(log)
    assert m["mean_abs_y_L"] == pytest.approx(1.5)
    assert m["mean_abs_psi_L"] == pytest.approx(0.1)
    assert m["max_abs_y_L"] == pytest.approx(2.0)
    assert m["rms_y_L"] == pytest.approx(math.sqrt(2.5))
    assert m["controller_step_us_median"] == pytest.approx(2.5)
    assert m["n_steps"] == 4 and m["n_steps_planned"] == 10
    assert m["mean_d_O"] == pytest.approx(4.0) and m["max_d_I"] == 3  # -1 = nothing yet
    assert m["max_abs_steer"] == pytest.approx(0.2)
    assert m["diverged"] is False and m["stop_reason"] == ""
    # No controller prediction (LQR): None, not NaN, so metrics.json stays valid JSON.
    assert m["pred_rms_y_L"] is None and m["pred_n"] == 0


def test_prediction_error_is_taken_at_the_actuation_instant():
    y = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
    # Predictions made at step 0 and 1 for the states at steps 3 and 5; the command of step 2
    # never reached the actuator, its prediction is not counted.
    pred = [3.5, 4.0, 99.0, np.nan, np.nan, np.nan]
    applied = [3, 5, -1, -1, -1, -1]
    log = RunLog(_frame(y, np.zeros(6), pred, applied), {})
    err = prediction_errors(log.frame)
    np.testing.assert_allclose(err["y_L"], [0.5, -1.0])
    m = compute_metrics(log)
    assert m["pred_rms_y_L"] == pytest.approx(math.sqrt((0.25 + 1.0) / 2))
    assert m["pred_n"] == 2 and m["pred_rms_beta"] is None


def test_divergence_and_nan_are_reported():
    log = RunLog(
        _frame([1.0, np.nan], [0.0, np.nan]),
        {"diverged": True, "stop_reason": "non-finite value at step 1", "plant_warning": "x"},
    )
    m = compute_metrics(log)
    assert m["diverged"] is True and m["stop_reason"].startswith("non-finite")
    assert m["mean_abs_y_L"] == pytest.approx(1.0) and m["plant_warning"] == "x"
    empty = compute_metrics(RunLog(_frame([0.0, 0.0], [0.0, 0.0]).iloc[:0], {}))
    assert empty["diverged"] is True and empty["mean_abs_y_L"] is None


def test_metrics_of_a_real_run_match_its_timeseries():
    s = load_scenario("linear-sim").with_overrides(duration=5.0)
    lqr = run_scenario(s, "lqr", 1, write=False)
    po = run_scenario(s, "proposed", 1, write=False)
    y = lqr.runlog.frame["y_L"].to_numpy()
    assert lqr.metrics["mean_abs_y_L"] == pytest.approx(np.mean(np.abs(y)))
    assert lqr.metrics["pred_rms_y_L"] is None
    # The predictor-observer on the exact linear model predicts the actuation-instant offset
    # far better than the delayed measurement does (the delay spans 7-12 steps here).
    f = po.runlog.frame
    k = np.flatnonzero(f["cmd_applied_step"].to_numpy() >= 0)
    j = f["cmd_applied_step"].to_numpy()[k]
    stale = f["meas_y_L"].to_numpy()[k] - f["y_L"].to_numpy()[j]
    stale_rms = np.sqrt(np.nanmean(stale**2))
    assert po.metrics["pred_n"] > 50
    assert po.metrics["pred_rms_y_L"] < 0.5 * stale_rms
    assert set(TIMING_KEYS) >= {"controller_step_us_median"}
