"""Sweeps of a platoon and its string-stability boundary, h against delay (docs/platoon.md)."""

import math
from pathlib import Path

import pandas as pd
import pytest

from testbed.analysis.platoon_boundary import analytic_boundary, measure_boundary, with_delay
from testbed.cli import main
from testbed.config.io import SCENARIOS_DIR

SINE = SCENARIOS_DIR / "platoon-sine.toml"
STEP = SCENARIOS_DIR / "platoon-step.toml"
TWO = ["--set", "platoon.followers=2"]


def test_a_grid_over_h_writes_one_platoon_run_and_row_per_point_and_resumes(tmp_path, capsys):
    out = tmp_path / "sw"
    args = ["sweep", str(SINE), *TWO, "--grid", "platoon.time_gap=0.8,0.9,1.1", "--seeds", "1",
            "--workers", "1", "--no-progress", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    summary = pd.read_csv(out / "summary.csv")
    assert len(summary) == 3 and set(summary["status"]) == {"ok"}
    assert list(summary["time_gap"]) == [0.8, 0.9, 1.1]
    for col in ("worst_amplification", "min_gap", "collisions", "amplification_2"):
        assert summary[col].notna().all(), col
    assert "mean_abs_y_L" not in summary  # a platoon's summary holds a platoon's metrics
    # The amplification falls as h grows; below the analytic 1.003 s it is above 1.
    amp = summary["worst_amplification"].to_list()
    assert amp[0] > amp[1] > 1.0 > amp[2]
    for row in summary.itertuples():
        run = Path(row.run_dir)
        assert run.parent.name == "cacc" and (run / "platoon.csv").is_file()
    # Read off the grid: unstable at 0.9 s, stable at 1.1 s, at a loop delay of 4 steps.
    boundary = pd.read_csv(out / "boundary.csv")
    assert boundary[["delay_steps", "h", "h_low"]].values.tolist() == [[4, 1.1, 0.9]]
    assert abs(boundary["h_analytic"].iloc[0] - 1.003) < 1e-3
    for name in ("grid.csv", "grid.md", "grid.png", "summary.md", "boundary.png"):
        assert (out / name).is_file(), name
    capsys.readouterr()
    assert main(args) == 0  # the same sweep again: every run resumed
    again = pd.read_csv(out / "summary.csv")
    assert again["resumed"].all()
    assert again["worst_amplification"].to_list() == summary["worst_amplification"].to_list()


def test_the_measured_boundary_at_one_delay_is_within_10_percent_of_the_analytic(tmp_path, capsys):
    out = tmp_path / "b"
    args = ["platoon-boundary", str(SINE), *TWO, "--delays", "2", "--tol", "0.02",
            "--format", "svg", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    text = capsys.readouterr().out
    assert f"results: {out / 'boundary.csv'}" in text
    table = pd.read_csv(out / "boundary.csv")
    assert table["delay_steps"].tolist() == [4]
    h, h_low, analytic = table[["h", "h_low", "h_analytic"]].iloc[0]
    assert abs(h / analytic - 1.0) <= 0.10
    assert h - h_low <= 0.02 + 1e-12 and h_low < h
    assert (out / "boundary.svg").is_file() and (out / "boundary.md").is_file()


def test_compare_draws_a_boundary_per_variant_in_one_figure(tmp_path, capsys):
    out = tmp_path / "cmp"
    args = ["platoon-boundary", str(SINE), *TWO, "--set", "duration=60", "--delays", "0,2",
            "--tol", "0.02", "--compare", "platoon.compensation=false,true",
            "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "compensation=true" in text and f"results: {out / 'boundary.csv'}" in text
    table = pd.read_csv(out / "boundary.csv")
    assert table["variant"].tolist() == ["compensation=false"] * 2 + ["compensation=true"] * 2
    plain = table[table["variant"] == "compensation=false"].set_index("delay_steps")["h"]
    predictive = table[table["variant"] == "compensation=true"].set_index("delay_steps")["h"]
    # With no delay the two are one controller; at 2 + 2 steps the prediction lowers h.
    assert abs(plain[0] - predictive[0]) <= 0.02 and predictive[4] < 0.9 * plain[4]
    assert (out / "boundary.png").is_file()


def test_with_jittered_delays_the_cloud_gap_needs_a_longer_time_gap_than_the_radar():
    # Each link uniform on 1 … 3 steps: the cloud pairs two packets of different ages.
    sets = ["platoon.followers=2", "duration=60"]
    h = {}
    for gap in ("cloud", "radar"):
        sc = with_delay(str(SINE), [*sets, f"platoon.gap={gap}"], 1, jitter=2)
        assert sc.network.uplink.delay.low == 1 and sc.network.uplink.delay.high == 3
        h[gap] = measure_boundary(sc, 1.0, 0.05)[0]
    assert h["radar"] < 0.8 * h["cloud"]


def test_the_boundary_search_widens_its_bracket_when_the_guess_is_far():
    sc = with_delay(str(SINE), ["platoon.followers=2", "duration=60"], 1)
    h, h_low, runs = measure_boundary(sc, 0.3, 0.05)  # analytic 0.796 s, far above 1.3 × 0.3
    assert h_low < h <= h_low + 0.05 and 0.5 < h < 1.2 and runs > 4
    assert analytic_boundary(sc, [2])["h"].iloc[0] == pytest.approx(0.796, abs=1e-3)


@pytest.mark.parametrize(
    "args, words",
    [
        (["platoon-boundary", "linear-sim"], ["platoon"]),
        (["platoon-boundary", str(SINE), "--delays", "-1"], ["--delays", ">= 0"]),
        (["platoon-boundary", str(SINE), "--delays", "1,x"], ["--delays"]),
        (["platoon-boundary", str(SINE), "--tol", "0"], ["--tol", "> 0"]),
        (["platoon-boundary", str(SINE), "--set", "network.uplink.delay.low=3"],
         ["network.uplink.delay.low", "--delays"]),
        (["platoon-boundary", str(SINE), "--set", "platoon.time_gap=-1"], ["platoon.time_gap"]),
        (["platoon-boundary", str(SINE), "--compare", "network.downlink.delay.low=1,2"],
         ["--compare network.downlink.delay.low", "--delays"]),
        (["platoon-boundary", str(SINE), "--compare", "platoon.gap=cloud,lidar"],
         ["--compare", "platoon.gap", "lidar", "radar"]),
        (["platoon-boundary", str(SINE), "--set", "platoon.gap=radar", "--compare",
          "platoon.gap=cloud,radar"], ["--set", "--compare", "platoon.gap"]),
        (["platoon-boundary", str(SINE), "--compare", "platoon.gap"], ["--compare", "KEY=V1"]),
        (["platoon-boundary", str(SINE), "--jitter", "-1"], ["--jitter"]),
        (["platoon-boundary", str(SINE), "--set", "platoon.followers=1"],
         ["platoon.followers", "2 or more"]),
        (["platoon-boundary", str(SINE), "--set", "platoon.time_gap=1"],
         ["--set platoon.time_gap", "bisects"]),
        (["platoon-boundary", str(SINE), "--compare", "platoon.time_gap=0.5,0.6"],
         ["--compare platoon.time_gap", "bisects"]),
        (["platoon-boundary", str(SINE), "--compare", "platoon.gap=cloud,cloud"],
         ["--compare platoon.gap", "twice"]),
        (["sweep", str(SINE), "linear-sim", "--seeds", "1"], ["platoon", "only"]),
        (["sweep", str(SINE), "--grid", "platoon.time_gap=0.8,0", "--seeds", "1"],
         ["platoon.time_gap"]),
    ],
)  # fmt: skip
def test_bad_input_is_exit_2_with_one_message_and_nothing_written(tmp_path, capsys, args, words):
    out = tmp_path / "o"
    assert main([*args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    for w in words:
        assert w in err, (w, err)
    assert not out.exists()


def test_the_analytic_boundary_grows_with_the_delay():
    from testbed.config import load_scenario

    h = analytic_boundary(load_scenario(str(SINE)), [0, 4, 8])["h"].tolist()
    assert [round(x, 3) for x in h] == [0.551, 1.003, 1.395]
    assert all(math.isfinite(x) for x in h)


def test_the_bench_row_measures_the_five_vehicle_platoon():
    from testbed.bench.platoon import rows

    wall, rtf, suv = rows(quick=True)
    assert wall.unit == "ms" and wall.value > 0 and wall.ok is None
    assert "MuJoCo" in wall.how and "5 point-mass vehicles" in wall.how
    assert rtf.value == pytest.approx(30.0 / (wall.value / 1e3))
    # The MuJoCo platoon's goal: its loop against five times one SUV's (the figure, not timed).
    assert suv.unit == "x" and suv.target == "<= 1.3 x" and suv.value > 0
    assert suv.ok == (suv.value <= 1.3) and "5 SUVs" in suv.name


def test_compare_over_the_loops_own_keys_gives_each_variant_its_analytic_boundary(tmp_path):
    out = tmp_path / "lag"
    args = ["platoon-boundary", str(SINE), *TWO, "--set", "duration=60", "--delays", "2",
            "--tol", "0.05", "--compare", "platoon.actuator_lag=0.1,0.3",
            "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    table = pd.read_csv(out / "boundary.csv").set_index("variant")
    assert table.loc["actuator_lag=0.1", "h_analytic"] == pytest.approx(1.003, abs=1e-3)
    assert table.loc["actuator_lag=0.3", "h_analytic"] == pytest.approx(1.387, abs=1e-3)
    assert (abs(table["error"]) <= 0.10).all()  # each measured against its own loop


def test_a_delay_with_no_stable_time_gap_is_a_result_not_a_failure(tmp_path, capsys):
    out = tmp_path / "far"
    args = ["platoon-boundary", str(SINE), *TWO, "--set", "duration=60", "--delays", "40",
            "--tol", "0.05", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    assert "no string-stable h up to 10 s" in capsys.readouterr().out
    row = pd.read_csv(out / "boundary.csv").iloc[0]
    assert math.isnan(row["h"]) and row["h_low"] == 10.0 and math.isnan(row["h_analytic"])
