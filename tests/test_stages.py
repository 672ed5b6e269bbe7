"""The loop as stages: N vehicles through one loop, each as it runs alone."""

import numpy as np
import pandas as pd
import pytest

from controllers import ControllerSetup, DelayBounds, GainMatrices, LinearModelData
from controllers.base import Controller
from controllers.registry import build_controller
from testbed.network.channel import ChannelConfig
from testbed.network.delays import Constant, Uniform
from testbed.params import load_gains, load_vehicle
from testbed.plant.base import InitialCondition, SensorNoise
from testbed.plant.lateral_model import LateralModel
from testbed.plant.linear import LinearPlant
from testbed.plant.road import lane_change
from testbed.sim.loop import RunError, build_vehicle, run_closed_loop, run_vehicles
from testbed.sim.stages import Stage, StopRun

N = 300


def _numbers(frame):
    """The frame without its wall-clock columns (the controller's compute time)."""
    return frame.drop(columns=[c for c in frame if c.startswith("controller_")])


def _vehicle(name, offset, up, down, gains="paper-sim"):
    p = load_vehicle("hatchback").lateral
    model = LateralModel.from_params(p)
    plant = LinearPlant(model, lane_change(), SensorNoise(), InitialCondition(offset), p.l_s)
    g = load_gains(gains)
    setup = ControllerSetup(
        LinearModelData.of(model), model.dt, DelayBounds(*up.bounds), DelayBounds(*down.bounds),
        GainMatrices(g.K_lqr, g.K, g.L), state_names=tuple(model.state_names),
    )  # fmt: skip
    channels = ChannelConfig(up, rule="delay-line"), ChannelConfig(down, rule="delay-line")
    return plant, build_controller(name, setup), *channels


CASES = [
    ("proposed", 1.0, Uniform(4, 7, unit="steps"), Uniform(3, 5, unit="steps"), 3),
    ("mpc", -0.5, Uniform(2, 5, unit="steps"), Constant(2, unit="steps"), 8),
]


def test_two_vehicles_in_one_loop_run_as_each_alone():
    alone = [run_closed_loop(*_vehicle(*c[:4]), N, seed=c[4]) for c in CASES]
    together = run_vehicles([build_vehicle(*_vehicle(*c[:4]), N, seed=c[4]) for c in CASES], N)
    for one, both in zip(alone, together, strict=True):
        pd.testing.assert_frame_equal(_numbers(one.frame), _numbers(both.frame), check_exact=True)
        pd.testing.assert_frame_equal(one.uplink, both.uplink, check_exact=True)
        pd.testing.assert_frame_equal(one.downlink, both.downlink, check_exact=True)
        assert one.meta == both.meta
    # Two different runs, not one run twice.
    assert not np.array_equal(together[0].frame["y_L"], together[1].frame["y_L"])


def test_a_vehicle_that_diverges_leaves_the_loop_and_the_other_goes_on():
    # lqr ignores the delays: with d^O up to 12 steps it loses the vehicle.
    lost = ("lqr", 1.0, Uniform(10, 12, unit="steps"), Uniform(6, 8, unit="steps"), 0)
    alone = [run_closed_loop(*_vehicle(*c[:4]), N, seed=c[4]) for c in (lost, CASES[0])]
    assert alone[0].meta["diverged"] and alone[0].meta["n_steps"] < N
    together = run_vehicles(
        [build_vehicle(*_vehicle(*c[:4]), N, seed=c[4]) for c in (lost, CASES[0])], N
    )
    assert together[0].meta["stop_reason"] == alone[0].meta["stop_reason"]
    assert together[1].meta["n_steps"] == N and not together[1].meta["diverged"]
    for one, both in zip(alone, together, strict=True):
        pd.testing.assert_frame_equal(_numbers(one.frame), _numbers(both.frame), check_exact=True)


class _Raises(Controller):
    name = "raises"

    def step(self, k, y, stamp):
        if k == 40:
            raise ZeroDivisionError("on purpose")
        return 0.0


def test_the_raising_vehicle_is_the_one_whose_log_the_error_carries():
    plant, _, up, down = _vehicle(*CASES[0][:4])
    ok = build_vehicle(*_vehicle(*CASES[1][:4]), N, seed=1)
    bad = build_vehicle(plant, _Raises(4), up, down, N, seed=2)
    with pytest.raises(RunError) as err:
        run_vehicles([ok, bad], N)
    assert err.value.step == 40 and err.value.runlog.meta["controller"] == "raises"
    assert len(err.value.runlog.frame) == 41
    assert "ZeroDivisionError: on purpose at step 40" in str(err.value)
    assert "test_stages.py" in err.value.runlog.meta["error"]


class _Stop(Stage):
    def step(self, k):
        if k == 25:
            raise StopRun("interrupted")


def test_a_stage_ends_the_run_with_its_reason_and_the_steps_before():
    v = build_vehicle(*_vehicle(*CASES[0][:4]), N, seed=0)
    v.loop.stages = (_Stop(), *v.loop.stages)
    (log,) = run_vehicles([v], N)
    assert log.meta["n_steps"] == 25 and log.meta["stop_reason"] == "interrupted"
    assert len(log.frame) == 25 and not log.meta["diverged"]
    full = run_closed_loop(*_vehicle(*CASES[0][:4]), N, seed=0)
    # cmd_applied_step looks ahead (the step a command is first applied at): cut, it differs.
    kept = _numbers(full.frame.iloc[:25]).drop(columns="cmd_applied_step")
    pd.testing.assert_frame_equal(
        _numbers(log.frame).drop(columns="cmd_applied_step"), kept, check_exact=True
    )


class _Counter(Stage):
    """A stage both vehicles share: it counts its calls and the vehicles that left."""

    def __init__(self):
        self.calls, self.left = [], []

    def step(self, k):
        self.calls.append(k)

    def vehicle_stopped(self, index, k):
        self.left.append((index, k))


def test_a_shared_stage_runs_once_per_step_and_hears_of_a_vehicle_that_left():
    lost = ("lqr", 1.0, Uniform(10, 12, unit="steps"), Uniform(6, 8, unit="steps"), 0)
    shared = _Counter()
    vehicles = [build_vehicle(*_vehicle(*c[:4]), N, seed=c[4]) for c in (lost, CASES[0])]
    for v in vehicles:
        v.loop.stages = (shared, *v.loop.stages)
    logs = run_vehicles(vehicles, N)
    stop = logs[0].meta["n_steps"] - 1
    assert shared.calls == list(range(N)) and shared.left == [(0, stop)]
