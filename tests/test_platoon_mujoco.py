"""The platoon on the MuJoCo plant: five SUVs on the fleet's one model (docs/platoon.md).

The runs are 20–30 s of ``platoon-suv`` (each 1.5–2.5 s here).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from testbed.config import load_scenario
from testbed.config.io import SCENARIOS_DIR
from testbed.config.overrides import parse_assignments
from testbed.sim.platoon import run_platoon, run_platoon_scenario

ROOT = Path(__file__).resolve().parents[1]
SUV = SCENARIOS_DIR / "platoon-suv.toml"


def _scenario(*sets: str):
    return load_scenario(SUV, parse_assignments(list(sets), "--set"))


def _delay(steps: int) -> tuple[str, str]:
    return (f"network.uplink.delay.low={steps}", f"network.downlink.delay.low={steps}")


@pytest.fixture(scope="module")
def lane_change(tmp_path_factory):
    """30 s of the shipped example: every car through the lane change (written to disk)."""
    out = tmp_path_factory.mktemp("suv") / "run"
    result, target = run_platoon_scenario(_scenario("duration=30"), out_dir=out)
    return result, target


def test_the_whole_platoon_drives_the_lane_change_on_board(lane_change):
    result, _ = lane_change
    m = result.metrics
    assert m["status"] == "ok" and m["n_steps"] == 600 and m["plant"] == "mujoco"
    assert m["collisions"] == 0 and m["events"] == [] and m["warnings"] == []
    y = result.columns["world_y"]
    # The road shifts 3.75 m to the left between 150 and 250 m; every car ends in the new lane.
    assert y[0] == pytest.approx(np.zeros(5), abs=0.05)
    assert y[-1] == pytest.approx(np.full(5, 3.75), abs=0.05)
    assert np.nanmax(np.abs(result.columns["y_L"])) < 0.25
    # One behind the other, each near its reference gap r + h v = 2 + 0.8 v through the sine.
    for rec in result.records[1:]:
        error = rec.gap[:600] - 2.0 - 0.8 * rec.true[:600, 1]
        assert np.all(np.isfinite(error)) and np.max(np.abs(error)) < 1.0


def test_the_run_directory_has_every_cars_lateral_columns(lane_change):
    result, target = lane_change
    frame = pd.read_csv(target / "platoon.csv")
    assert {"world_x", "world_y", "yaw", "y_L", "steer", "gap", "u_applied"} <= set(frame)
    assert len(frame) == 5 * 600 and sorted(frame.vehicle.unique()) == [0, 1, 2, 3, 4]
    metrics = json.loads((target / "metrics.json").read_text())
    assert metrics["amplification"] == result.metrics["amplification"]


@pytest.mark.parametrize("gap", ["cloud", "radar"])
def test_string_stable_with_no_delay_and_not_at_four_steps_each_way(gap):
    # h = 0.8 s: the point masses' analytic boundary is 0.55 s with no delay, 1.40 s at 4 + 4.
    near = run_platoon(_scenario("duration=30", f"platoon.gap={gap}", *_delay(0))).metrics
    far = run_platoon(_scenario("duration=30", f"platoon.gap={gap}", *_delay(4))).metrics
    assert near["string_stable"] and near["worst_amplification"] < 0.97
    assert not far["string_stable"] and far["worst_amplification"] > 1.05
    assert near["collisions"] == far["collisions"] == 0


def test_compensation_makes_a_delayed_platoon_string_stable():
    # At 2 + 2 steps the plain CACC is unstable at h = 0.8 s; the predictive one is not.
    plain = run_platoon(_scenario("duration=30")).metrics
    predictive = run_platoon(_scenario("duration=30", "platoon.compensation=true")).metrics
    assert plain["controller"] == "cacc" and predictive["controller"] == "cacc-predictive"
    assert not plain["string_stable"] and predictive["string_stable"]


def test_a_string_unstable_platoon_that_collides_ends_with_the_collision_event():
    sets = (
        "duration=20", "platoon.time_gap=0.2", "platoon.standstill=0.5",
        "platoon.sine_amplitude=3", "platoon.sine_period=6", *_delay(8),
    )  # fmt: skip
    m = run_platoon(_scenario(*sets)).metrics
    assert m["collisions"] == 1 and m["status"] == "ok"
    (event,) = m["events"]
    assert event["kind"] == "collision" and event["vehicles"] == [0, 1]
    assert m["n_steps"] == event["step"] + 1 < m["n_steps_planned"]
    assert m["stop_reason"] == f"collision: follower 1 hit vehicle 0 at step {event['step']}"
    assert m["min_gap"] < 0.1  # the hulls touch when the gap along the road is about nil


def test_the_same_seed_gives_the_same_numbers():
    a = run_platoon(_scenario("duration=5"), seed=3)
    b = run_platoon(_scenario("duration=5"), seed=3)
    c = run_platoon(_scenario("duration=5"), seed=4)
    assert a.metrics["gap_error_norm"] == b.metrics["gap_error_norm"]
    assert np.array_equal(a.columns["y_L"], b.columns["y_L"])
    assert not np.array_equal(a.columns["y_L"], c.columns["y_L"])  # the sensor noise differs


def test_testbed_run_of_the_example_exits_0_and_says_where(tmp_path):
    out = tmp_path / "run"
    cli = [sys.executable, "-m", "testbed.cli", "run", str(SUV), "--set", "duration=3"]
    done = subprocess.run([*cli, "--out", str(out)], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert str(out) in done.stdout and (out / "platoon.csv").is_file()
    assert f"the figure: {out / 'platoon.png'}" in done.stdout and (out / "platoon.png").is_file()


def test_a_cacc_of_ones_own_drives_the_suvs_as_the_built_in_one(tmp_path):
    # A plug-in written from scratch against the contract: plain data in, a float out.
    src = tmp_path / "own.py"
    src.write_text(
        "from controllers.base import Controller\n"
        "class Own(Controller):\n"
        "    name = 'own-cacc'\n"
        "    def __init__(self, setup, **options):\n"
        "        super().__init__(setup.n_states)\n"
        "        p = setup.platoon\n"
        "        self.h, self.r, self.length = p.time_gap, p.standstill, p.length\n"
        "        self.pre = None\n"
        "    def observe_predecessor(self, packet, stamp):\n"
        "        self.pre = packet\n"
        "    def step(self, k, y, stamp):\n"
        "        if stamp < 0 or self.pre is None:\n"
        "            return 0.0\n"
        "        gap = float(self.pre[0] - y[0]) - self.length\n"
        "        e = gap - self.r - self.h * float(y[1])\n"
        "        return 0.2 * e + 0.7 * (float(self.pre[1] - y[1]) - self.h * float(y[2]))\n"
    )
    m = run_platoon(_scenario("duration=10", f"platoon.controller={src}:Own")).metrics
    assert m["controller"] == "own-cacc" and m["status"] == "ok" and m["collisions"] == 0
    assert m["min_gap"] > 9.0  # it keeps the SUVs apart through the sine


def test_steered_from_the_cloud_the_proposed_controller_keeps_the_lane_where_lqr_does_not():
    # 4 + 4 steps each way, h = 1.8 s (string stable): the lateral loop alone tells them apart.
    sets = ("duration=30", "platoon.time_gap=1.8", *_delay(4))
    runs = {
        st: run_platoon(_scenario(*sets, f"platoon.steering={st}")) for st in ("lqr", "proposed")
    }
    proposed, lqr = runs["proposed"].metrics, runs["lqr"].metrics
    assert proposed["steering"] == "proposed" and lqr["steering"] == "lqr"
    assert max(proposed["max_abs_y_L"]) < 0.3 and proposed["status"] == "ok"
    assert max(lqr["max_abs_y_L"]) > 0.9  # it swings across the lane after the lane change
    cols = runs["proposed"].columns
    assert cols["world_y"][-1] == pytest.approx(np.full(5, 3.75), abs=0.1)
    # The steering travels in the downlink packet with the acceleration: applied 4 steps late.
    steer = runs["proposed"].columns["steer_cmd"]
    assert steer.shape == (600, 5) and np.all(np.isfinite(steer))
    assert runs["proposed"].records[0].d_I[100] == 4  # the leader's steering comes down too


def test_a_steering_controller_that_does_not_exist_is_exit_2_before_any_work(tmp_path, capsys):
    from testbed.cli import main

    out = tmp_path / "o"
    args = ["run", str(SUV), "--set", "platoon.steering=nosuch", "--out", str(out)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "platoon.steering" in err and "nosuch" in err and "proposed" in err
    assert "Traceback" not in err and not out.exists()


def test_on_a_cell_the_steering_controller_must_be_told_the_cells_delay(tmp_path, capsys):
    from testbed.cli import main

    # One step of propagation each way; the uplink cell puts each packet a step later.
    sets = ["duration=5", "platoon.steering=proposed", "platoon.cell.uplink.rate=1e6",
            "network.uplink.delay.low=1", "network.downlink.delay.low=1"]  # fmt: skip
    untold = run_platoon(_scenario(*sets))
    assert min(untold.metrics["steering_output_beyond_told"]) > 0.9
    assert np.all(untold.columns["steer_cmd"] == 0.0)  # it used none of the packets: no steering
    told = run_platoon(_scenario(*sets, "controller.output_bounds=[2,2]"))
    assert max(told.metrics["steering_output_beyond_told"]) == 0.0
    assert np.all(np.abs(told.columns["steer_cmd"]).max(axis=0) > 0.0)
    args = ["run", str(SUV), *(x for s in sets for x in ("--set", s)), "--no-rerun"]
    assert main([*args, "--out", str(tmp_path / "r")]) == 0
    assert "controller.output_bounds" in capsys.readouterr().out  # the warning says what to set
