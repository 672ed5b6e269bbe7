"""``testbed capacity`` and sweeps of fleets (docs/fleet.md), on the linear plant."""

import json
import math

import pandas as pd
import pytest

from testbed.cli import main

PACKET_BYTES = 432  # the fleet's default packet size (docs/protocol.md)
PERIOD = 0.05  # [s] one packet per vehicle per period
RATE = 587_520.0  # [bit/s]: N* = 8.5
N_STAR = RATE / (8 * PACKET_BYTES * (1 / PERIOD))

# d^O: propagation 3..6 steps + one step for the cell (any transmission time > 0 puts a packet on
# the next tick), told [4, 7]; d^I on the vehicles' own channels, told [3, 5].
FLEET_TOML = f"""
name = "cap-test"
duration = 2.0
seed = 0
controllers = ["proposed"]

[plant]
kind = "linear"
vehicle = "hatchback"
speed = 5.0

[road]
path = "straight"
initial_offset = 1.0

[network]
control_period = {PERIOD}

[network.uplink]
delay = {{ kind = "uniform", low = 3, high = 6 }}
rule = "freshest"

[network.downlink]
delay = {{ kind = "uniform", low = 3, high = 5 }}
rule = "freshest"

[controller]
model = "hatchback"
n_states = 4
gains = "paper-sim"
output_bounds = [4, 7]
input_bounds = [3, 5]

[fleet]
size = 8

[fleet.cell.uplink]
rate = {RATE}
"""


@pytest.fixture
def scenario(tmp_path):
    path = tmp_path / "fleet.toml"
    path.write_text(FLEET_TOML)
    return path


def _run(*argv):
    return main([*map(str, argv), "--workers", "1", "--no-progress"])


def test_capacity_finds_the_analytic_saturation(scenario, tmp_path, capsys):
    assert 6 <= N_STAR <= 10
    out = tmp_path / "cap"
    assert _run("capacity", scenario, "--grid", "fleet.size=4,6,7,8,9,10,12", "--seeds", 3,
                "--out", out) == 0  # fmt: skip
    text = capsys.readouterr().out
    table = pd.read_csv(out / "capacity.csv")
    passes = table.set_index("fleet.size")
    engineering = max(n for n in passes.index if passes.loc[:n, "engineering"].all())
    certified = max(n for n in passes.index if passes.loc[:n, "certified"].all())
    assert abs(engineering - N_STAR) <= 1 and abs(certified - N_STAR) <= 1
    assert certified <= engineering
    assert f"engineering capacity: fleet.size = {engineering}" in text
    assert f"certified capacity: fleet.size = {certified}" in text
    assert f"results in {out}" in text
    # Past saturation the queue grows: d^O leaves its bound and tracking degrades.
    assert passes.loc[12, "p99_d_O"] > passes.loc[12, "told_h2_O"] == 7
    assert passes.loc[12, "worst_y_median"] > passes.loc[4, "worst_y_median"]
    assert (out / "capacity.png").stat().st_size > 0 and (out / "capacity.md").is_file()
    summary = pd.read_csv(out / "summary.csv")
    assert len(summary) == 7 * 3 and set(summary["seed"]) == {0, 1, 2}
    # Run again: every run is resumed, the same capacity.
    assert _run("capacity", scenario, "--grid", "fleet.size=4,6,7,8,9,10,12", "--seeds", 3,
                "--out", out, "--format", "svg") == 0  # fmt: skip
    assert f"engineering capacity: fleet.size = {engineering}" in capsys.readouterr().out
    assert pd.read_csv(out / "summary.csv")["resumed"].all()
    assert (out / "capacity.svg").is_file()


def test_capacity_over_the_cell_rate_is_the_smallest_rate(scenario, tmp_path, capsys):
    # 8 vehicles saturate the cell at 8 · 8 · 432 / 0.05 = 552 960 bit/s.
    rates = "4e5,5e5,5.6e5,6e5,8e5"
    out = tmp_path / "rate"
    assert _run("capacity", scenario, "--grid", f"fleet.cell.uplink.rate={rates}", "--seeds", 2,
                "--out", out) == 0  # fmt: skip
    text = capsys.readouterr().out
    assert "engineering capacity: fleet.cell.uplink.rate = 560000" in text
    table = pd.read_csv(out / "capacity.csv").set_index("fleet.cell.uplink.rate")
    assert not table.loc[5e5, "engineering"] and table.loc[5.6e5:, "certified"].all()


def test_capacity_over_the_server_cores_is_the_fewest_cores(scenario, tmp_path, capsys):
    # Six vehicles' 15 ms jobs a 50 ms period load one core to 1.8: two cores are the fewest.
    # An infinite cell adds no step to d^O (told [3, 6]); a finished job adds one to d^I.
    sets = [
        "fleet.size=6",
        "fleet.cell.uplink.rate=inf",
        "controller.output_bounds=[3,6]",
        'fleet.server.compute={kind="constant",value=0.015}',
        "controller.input_bounds=[4,6]",
    ]
    argv = [a for s in sets for a in ("--set", s)]
    out = tmp_path / "cores"
    assert _run("capacity", scenario, "--grid", "fleet.server.cores=1,2,3", "--seeds", 2, *argv,
                "--out", out) == 0  # fmt: skip
    text = capsys.readouterr().out
    assert "engineering capacity: fleet.server.cores = 2" in text
    assert "certified capacity: fleet.server.cores = 2" in text
    table = pd.read_csv(out / "capacity.csv").set_index("fleet.server.cores")
    assert table.loc[1, "p99_d_I"] > table.loc[1, "told_h2_I"] == 6


def test_a_sweep_over_the_fleet_size_writes_fleet_runs(scenario, tmp_path, capsys):
    out = tmp_path / "sw"
    argv = ("sweep", scenario, "--grid", "fleet.size=1,5,10", "--seeds", 2, "--out", out)
    assert _run(*argv) == 0
    summary = pd.read_csv(out / "summary.csv")
    assert len(summary) == 3 * 2
    assert list(summary["fleet_size"]) == [1, 1, 5, 5, 10, 10]
    for row in summary.itertuples():
        run = out / row.scenario / "proposed" / f"seed-{row.seed}"
        assert row.run_dir == str(run)
        metrics = json.loads((run / "metrics.json").read_text())
        fleet = pd.read_csv(run / "fleet.csv")
        assert sorted(p.name for p in (run / "vehicles").iterdir()) == sorted(
            str(i) for i in range(row.fleet_size)
        )
        assert len(fleet) == row.fleet_size == metrics["fleet_size"]
        # The row's metrics are the fleet's: the worst vehicle's under the metric's name.
        assert row.mean_abs_y_L == pytest.approx(fleet["mean_abs_y_L"].max())
        assert row.mean_abs_y_L_median == pytest.approx(fleet["mean_abs_y_L"].median())
        assert row.cell_uplink_sent == metrics["cell"]["uplink"]["sent"]
        assert not math.isnan(row.exceed_frac_d_O)
    assert (out / "grid.csv").is_file()
    # Resumed as single runs are: nothing runs again.
    assert _run(*argv) == 0
    assert pd.read_csv(out / "summary.csv")["resumed"].all()
    # A changed fleet is run again.
    assert _run(*argv, "--set", "fleet.phase=aligned") == 0
    assert not pd.read_csv(out / "summary.csv")["resumed"].any()


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (("--grid", "fleet.spacing=10,20"), "--grid fleet.spacing"),
        (("--grid", "fleet.size=0,4"), "--grid fleet.size"),
        (("--grid", "fleet.size=2.5,4"), "--grid fleet.size"),
        (("--grid", "fleet.size=4"), "--grid fleet.size"),
        (("--grid", "fleet.size=2,4", "--grid", "fleet.server.cores=1,2"), "--grid"),
        (("--grid", "fleet.cell.uplink.rate=0,1e6"), "--grid fleet.cell.uplink.rate"),
        (("--seeds", "0"), "--seeds"),
        (("--set", "fleet.size=0"), "fleet.size"),
    ],
)
def test_bad_input_is_exit_2_naming_the_option(scenario, tmp_path, capsys, argv, named):
    out = tmp_path / "bad"
    assert _run("capacity", scenario, *argv, "--out", out) == 2
    err = capsys.readouterr().err
    assert named in err and "Traceback" not in err
    assert not out.exists()


def test_a_scenario_without_a_fleet_is_exit_2(tmp_path, capsys):
    out = tmp_path / "bad"
    assert _run("capacity", "linear-sim", "--out", out) == 2
    assert "fleet" in capsys.readouterr().err
    assert not out.exists()


def test_the_shipped_lane_change_fleet_queues_past_its_told_bound():
    from testbed.config import load_scenario
    from testbed.config.overrides import parse_assignments
    from testbed.sim.fleet import run_fleet

    full = run_fleet(load_scenario("fleet-lane-change"), seed=0).metrics
    assert full["fleet_size"] == 20 and full["controller"] == "proposed"
    assert full["cell"]["uplink"]["utilisation"] > 0.99
    assert full["vehicles"]["exceed_frac_d_O"]["median"] > 0.05
    assert full["vehicles"]["max_d_O"]["worst"] > full["vehicles"]["told_h2_O"]["worst"] == 7
    assert full["vehicles"]["exceed_frac_d_I"]["worst"] == 0.0
    assert full["vehicles_diverged"] == 0
    # Half the fleet on the same cell stays within its bounds.
    half = load_scenario("fleet-lane-change", parse_assignments(["fleet.size=10"], "--set"))
    metrics = run_fleet(half, seed=0).metrics
    assert max(metrics["exceedance"]["O"]) == 0.0
    assert metrics["vehicles"]["mean_abs_y_L"]["worst"] < full["vehicles"]["mean_abs_y_L"]["worst"]
