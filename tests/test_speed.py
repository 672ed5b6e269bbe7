"""Speed profiles, the drive/brake actuator and speed control from the cloud (docs/speed.md)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controllers.base import DelayBounds
from controllers.fade import fade_factor
from controllers.longitudinal import SpeedMPC, SpeedPI
from testbed.cli import main
from testbed.config import load_scenario
from testbed.config.io import scenario_from_dict
from testbed.errors import BadInput
from testbed.plant.speed_profile import SpeedProfile
from testbed.sim import build
from testbed.sim.experiment import run_scenario

# The bounds docs/speed.md states for the cloud speed PI under paper-sim's delays [m/s]: stop and
# go, and the ramp with the fixed 5 m/s lateral gains (whose weaving at 15 m/s costs speed).
SPEED_ERROR_BOUND = 0.3
RAMP_FIXED_GAINS_BOUND = 0.5


def _doc(speed: dict) -> dict:
    return {"controllers": ["proposed"], "speed": speed}


@pytest.mark.parametrize(
    ("speed", "key"),
    [
        ({"profile": [[0, 5], [4, -1]]}, "speed.profile[1]: speed must be >= 0"),
        ({"profile": [[0, 5], [4, 6], [4, 7]]}, "speed.profile[2]: time must increase"),
        ({"profile": [[0, 5], [10, 4], [5, 3]], "basis": "distance"}, "speed.profile[2]"),
        ({"profile": [[0, 5], [1, 15]]}, "speed.profile[1]: the segment from profile[0] needs 10"),
        ({"profile": [[0, 5], [5, 15]], "accel_max": 4.0}, "speed.accel_max: 4 m/s^2 is beyond"),
        ({"profile": [[0, 5], [10, 0], [20, 5]], "basis": "distance"}, "speed.profile[1]"),
        ({"profile": [[0, 5]], "control": "cruise"}, "speed.control: got 'cruise'"),
        ({"profile": [[0, 5]], "fade": [2, 1]}, "speed.fade"),
        ({"profile": [[0, 5]], "drive": {"max_decel": -1}}, "speed.drive.max_decel"),
        ({"profile": [[0, 5]], "gears": 5}, "speed.gears: unknown key"),
        ({"basis": "time"}, "speed.profile: missing required key"),
    ],
)
def test_bad_speed_tables_name_their_key(speed, key):
    with pytest.raises(BadInput, match=None) as err:
        scenario_from_dict(_doc(speed), "bad.toml")
    assert str(err.value).startswith("bad.toml: ") and key in str(err.value)


def test_a_profile_needs_the_mujoco_plant():
    doc = _doc({"profile": [[0, 5], [5, 10]]}) | {"plant": {"kind": "linear"}}
    with pytest.raises(BadInput, match=r"speed\.profile: a speed profile needs plant\.kind"):
        scenario_from_dict(doc, "bad.toml")


def test_bad_profile_file_exits_2_naming_the_key(tmp_path, capsys):
    f = tmp_path / "neg.toml"
    f.write_text('controllers = ["proposed"]\n[speed]\nprofile = [[0, 5], [3, -2]]\n')
    assert main(["run", str(f), "-c", "proposed", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "neg.toml" in err and "speed.profile[1]" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_the_plan_keeps_the_jerk_limit_and_reaches_every_point():
    for profile in (
        SpeedProfile(((0, 5), (4, 5), (9, 15)), "time", accel_max=2.0, jerk_max=2.0),
        SpeedProfile(((0, 5), (15, 5), (90, 15)), "distance", accel_max=2.0, jerk_max=1.0),
        SpeedProfile(((0, 5), (4, 5), (7, 0), (10, 0), (14, 8)), "time", jerk_max=2.0),
    ):
        plan = profile.plan(0.05, 600)
        jerk = np.diff(plan.a) / 0.05
        assert np.abs(jerk).max() <= profile.jerk_max * 1.01
        assert plan.v.min() >= 0 and plan.a.max() <= profile.accel_max * 1.01
        assert plan.a.min() >= -profile.decel_max * 1.01
        assert np.allclose(np.diff(plan.s), 0.05 * plan.v[:-1], atol=0.05 * 0.5)
        assert plan.v[-1] == pytest.approx(profile.points[-1][1], abs=1e-6)
    stop = profile.plan(0.05, 400)
    assert np.all(stop.v[(stop.t > 7.8) & (stop.t < 9.2)] == 0)  # standing still 7.8..9.2 s


def test_fade():
    assert [fade_factor(v, (0.5, 1.5)) for v in (0.0, 0.5, 1.0, 1.5, 9.0)] == [0, 0, 0.5, 1, 1]


def test_speed_controllers_follow_the_plan_feed_forward_when_the_error_is_nil():
    plan = SpeedProfile(((0, 5), (4, 5), (9, 15)), "time").plan(0.05, 300)
    for ctl in (
        SpeedPI(0.05, DelayBounds(3, 5), 3.0, 6.0, time_constant=0.0),
        SpeedMPC(0.05, DelayBounds(3, 5), 3.0, 6.0, time_constant=0.0, rate_weight=0.0),
    ):
        ctl.reset(300, plan.v, plan.a)
        for k in range(121):  # measured exactly on plan, 6 steps late; k = 120 is in the ramp
            stamp = k - 6
            a = ctl.step(k, float(plan.v[stamp]), float(plan.a[stamp]), stamp) if k >= 6 else 0
        assert a == pytest.approx(plan.a[120 + 4], abs=0.05), ctl.name


@pytest.mark.parametrize("control", ["pi", "mpc"])
def test_stop_and_go_comes_to_rest_and_drives_on_with_the_steering_faded(control, tmp_path):
    sc = load_scenario("stop-and-go")
    sc = dataclasses.replace(sc, speed=dataclasses.replace(sc.speed, control=control))
    r = run_scenario(sc, "proposed", seed=1, write=False)
    f, m = r.runlog.frame, r.metrics
    assert m["status"] == "ok" and m["plant_warning"] == ""
    standing = (f.time > 8.0) & (f.time < 9.2)  # the plan moves again from ≈ 9.5 s
    assert f.v[standing].abs().max() < 0.03  # at rest
    assert (f.steer_fade[standing] == 0).all() and (f.u_cmd[standing] == 0).all()
    assert np.isfinite(f[["beta", "r", "psi_L", "y_L", "u_cmd"]].to_numpy()).all()
    assert m["speed_error_max"] < SPEED_ERROR_BOUND
    assert f.v.iloc[-1] == pytest.approx(8.0, abs=0.2)
    assert m["mean_abs_y_L_7.5-12.5"] is not None and m["max_abs_y_L"] < 1.5


def test_the_cloud_speed_pi_keeps_the_ramp_within_the_stated_bound():
    # 5 -> 15 m/s on the MuJoCo plant with paper-sim's delays; the ramp ends at ≈ 10.6 s.
    sc = load_scenario("speed-ramp").with_overrides(duration=12.0)
    r = run_scenario(sc, "proposed", seed=2, write=False)
    f = r.runlog.frame
    assert r.metrics["status"] == "ok"
    assert f.v_ref.max() > 14.5 and r.metrics["speed_error_max"] < RAMP_FIXED_GAINS_BOUND
    # The demand travelled with the steering: the applied pair is the one sent at cmd_stamp.
    got = f.cmd_stamp >= 0
    sent = f.cmd_stamp[got].to_numpy()
    assert np.array_equal(f.a_applied[got].to_numpy(), f.a_cmd.to_numpy()[sent])
    assert np.array_equal(f.u_applied[got].to_numpy(), f.u_cmd.to_numpy()[sent])


def test_constant_speed_scenarios_have_no_speed_columns_or_keys():
    sc = load_scenario("paper-sim")
    assert not sc.profiled and "speed" not in sc.to_dict()
    r = run_scenario(sc.with_overrides(duration=1.0), "proposed", seed=0, write=False)
    assert "v_ref" not in r.runlog.frame and "speed_error_mean" not in r.metrics


# --- gain scheduling across speed --------------------------------------------------------------


def _scheduled(name: str = "speed-ramp-scheduled"):
    return load_scenario(name)


def test_a_schedule_of_one_repeated_design_gives_the_fixed_controllers_commands():
    from controllers.base import LinearModelData
    from controllers.predictor_observer import PredictorObserver
    from controllers.scheduled import ScheduledPredictorObserver
    from testbed.plant.lateral_model import LateralModel

    sc = load_scenario("paper-sim")
    model = LinearModelData.of(build.controller_model(sc))
    g = sc.controller.gains

    def design(m):
        return PredictorObserver.from_gains(
            m,
            g.K,
            g.L,
            sc.controller.output_bounds,
            sc.controller.input_bounds,
            formulation="state",
        )

    fixed = design(model)
    other = LinearModelData.of(LateralModel.from_params(sc.plant.vehicle.lateral, 0.05, v=9.0))
    sched = ScheduledPredictorObserver.from_designs(
        np.array([5.0, 9.0]), [design(model), design(other)]
    )
    rng = np.random.default_rng(0)
    curv = 0.01 * np.sin(np.arange(200) / 20)
    fixed.reset(200, curv)
    sched.reset(200, curv)
    sched.set_speed_plan(np.full(200, 5.0))  # at the grid's first point: weight 0 on the other
    for k in range(200):
        stamp = k - int(rng.integers(4, 8))
        y = rng.normal(size=4) * 0.1
        sched.observe_speed(5.0)
        assert sched.step(k, y, stamp) == pytest.approx(fixed.step(k, y, stamp), abs=1e-12)


def test_the_scheduled_controller_blends_the_designs_around_the_speed():
    from controllers.scheduled import locate

    grid = np.array([5.0, 7.5, 10.0, 12.5, 15.0])
    assert locate(grid, 8.75) == (1, 0.5)
    assert locate(grid, 3.0) == (0, 0.0) and locate(grid, 20.0) == (3, 1.0)


def test_the_shipped_schedule_is_certified_at_every_point_and_covers_the_ramp():
    sc = _scheduled()
    s = sc.controller.schedule
    assert s is not None and s.speeds == (5.0, 7.5, 10.0, 12.5, 15.0) and all(s.certified)
    assert all(0 < d < 1 for d in s.decay)
    again = scenario_from_dict(sc.to_dict(), "resolved.toml")
    assert again.to_dict() == sc.to_dict()


def test_a_grid_that_does_not_cover_the_profile_is_bad_input(tmp_path, capsys):
    doc = load_scenario("speed-ramp-scheduled").to_dict()
    doc["speed"]["profile"] = [[0.0, 5.0], [15.0, 5.0], [160.0, 18.0]]
    with pytest.raises(BadInput, match=r"controller\.schedule: the grid 5-15 m/s .* 5-18 m/s"):
        scenario_from_dict(doc, "bad.toml")
    f = tmp_path / "bad.toml"
    import tomli_w

    f.write_text(tomli_w.dumps(doc))
    assert main(["run", str(f), "-c", "proposed", "--out", str(tmp_path / "o")]) == 2
    assert "controller.schedule" in capsys.readouterr().err


def test_scheduled_proposed_beats_the_fixed_5_mps_gains_on_the_ramp():
    # MuJoCo plant, paper-sim's delays, 5 -> 15 m/s through the lane change. The full 10 seeds
    # over 20 s are in docs/speed.md (`testbed sweep speed-ramp speed-ramp-scheduled ...`); here
    # 3 seeds over 16 s, long enough for 15 m/s (from ≈ 10.6 s).
    fixed = load_scenario("speed-ramp").with_overrides(duration=16.0)
    sched = _scheduled().with_overrides(duration=16.0)
    ys = {}
    for sc in (fixed, sched):
        ms = [run_scenario(sc, "proposed", seed=s, write=False).metrics for s in range(3)]
        ys[sc.name] = np.mean([m["mean_abs_y_L"] for m in ms])
        if sc is sched:
            assert not any(m["diverged"] for m in ms)
            assert max(m["speed_error_max"] for m in ms) < SPEED_ERROR_BOUND
            assert all(m["mean_abs_y_L_12.5-17.5"] is not None for m in ms)
    assert ys["speed-ramp-scheduled"] < 0.7 * ys["speed-ramp"]


def test_design_over_a_speed_grid_writes_a_schedule_with_a_verdict_per_point(tmp_path):
    import json

    from testbed.config.schedule import load_schedule

    out = tmp_path / "grid"
    code = main(["design", "paper-sim", "--speeds", "5,10", "--recipe", "30", "--out", str(out)])
    s = load_schedule(out / "schedule.toml")
    verdicts = json.loads((out / "certificate.json").read_text())["points"]
    assert s.speeds == (5.0, 10.0) and [p["speed"] for p in verdicts] == [5.0, 10.0]
    assert list(s.certified) == [p["certified"] for p in verdicts]
    assert s.certified[0]  # the recipe at 5 m/s holds (docs/speed.md)
    assert code == (0 if all(s.certified) else 1)
    assert main(["design", "paper-sim", "--speeds", "10,5", "--out", str(tmp_path / "b")]) == 2
