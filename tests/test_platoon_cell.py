"""A platoon on a shared cell: every vehicle's packets through one queue per direction."""

import json

import numpy as np
import pandas as pd
import pytest

from testbed.cli import main
from testbed.config import load_scenario
from testbed.config.io import SCENARIOS_DIR
from testbed.config.overrides import parse_assignments
from testbed.sim.platoon import run_platoon, run_platoon_scenario

CELL = SCENARIOS_DIR / "platoon-cell.toml"
SINE = SCENARIOS_DIR / "platoon-sine.toml"
DT = 0.05
PACKET_BITS = 8 * 432  # a datagram (docs/protocol.md), the cells' packet_bytes by default


def _scenario(path=CELL, *settings):
    return load_scenario(str(path), parse_assignments(list(settings), "--set"))


def _same_records(a, b):
    assert a.n_steps == b.n_steps
    for ra, rb in zip(a.records, b.records, strict=True):
        for name in ("true", "gap", "meas", "meas_stamp", "d_O", "d_I", "u_cmd", "u_applied"):
            assert np.array_equal(getattr(ra, name), getattr(rb, name), equal_nan=True), name


@pytest.mark.parametrize(
    "delays",
    [
        [],
        [
            "network.uplink.delay={kind='uniform',low=1,high=4,unit='steps'}",
            "network.downlink.delay={kind='uniform',low=1,high=4,unit='steps'}",
        ],
    ],
)
def test_an_idle_cell_of_infinite_rate_is_the_platoon_without_one_bit_for_bit(delays):
    alone = run_platoon(_scenario(SINE, "duration=40", *delays))
    cells = ["platoon.cell.uplink={rate=inf}", "platoon.cell.downlink={rate=inf}"]
    shared = run_platoon(_scenario(SINE, "duration=40", *delays, *cells))
    _same_records(alone, shared)
    assert "cell" not in alone.metrics and set(shared.metrics["cell"]) == {"uplink", "downlink"}
    assert {k: v for k, v in shared.metrics.items() if k != "cell"} == alone.metrics
    n, size = alone.n_steps, len(alone.records)
    # The uplink carries every vehicle's packet, the downlink the followers' commands only.
    assert shared.metrics["cell"]["uplink"]["sent"] == size * n
    assert shared.metrics["cell"]["downlink"]["sent"] == (size - 1) * n


def test_the_cell_raises_the_delays_as_its_load_grows(tmp_path):
    rates = (1e5, 5e5, 6.2e5)
    metrics = []
    for r in rates:
        sc = _scenario(CELL, "duration=60", f"platoon.cell.uplink.background.rate={r}")
        _, out = run_platoon_scenario(sc, out_dir=tmp_path / f"r{r:g}")
        metrics.append(json.loads((out / "metrics.json").read_text()))
    up = [m["cell"]["uplink"] for m in metrics]
    util = [c["utilisation"] for c in up]
    assert util[0] < util[1] < util[2] < 1.0
    for c, r in zip(up, rates, strict=True):
        # The cell's busy time is the platoon's five packets a step and the background's bits.
        offered = (5 * PACKET_BITS / DT + r) / 1e6
        assert c["utilisation"] == pytest.approx(offered, rel=0.03)
        assert c["dropped"] == 0 and c["queue_p50"] <= c["queue_p99"]
    assert up[0]["queue_p99"] < up[2]["queue_p99"]
    assert up[0]["wait_mean_s"] < up[1]["wait_mean_s"] < up[2]["wait_mean_s"]
    d_o = [np.mean(m["mean_d_O"]) for m in metrics]
    assert d_o[0] < d_o[1] < d_o[2]
    assert d_o[2] > d_o[0] + 0.5  # half a step more on average at 97 % of the cell
    # Every packet waits in the cell a little, so it arrives a tick after its propagation: at the
    # lightest load d^O is the 1-step propagation plus that one, as d^I through the idle downlink.
    assert d_o[0] == pytest.approx(2.0, abs=0.01)
    assert all(m["mean_d_I"] == [2.0] * 4 for m in metrics)
    down = metrics[0]["cell"]["downlink"]
    assert down["utilisation"] == pytest.approx(4 * PACKET_BITS / DT / 1e6, rel=1e-9)
    # More delay, more amplification: stable at the lightest load, not at the heaviest.
    amp = [m["worst_amplification"] for m in metrics]
    assert amp[0] < 1.0 < amp[2]


def test_at_the_lightest_load_the_cell_is_one_step_more_each_way():
    # Every packet waits (behind the others, or for its own transmission) and so reaches its
    # receiver a tick after its 1-step propagation; at this load none waits a whole period: the
    # platoon of sine.toml at h = 1.2 s with 2 + 2 constant steps, bit for bit.
    light = run_platoon(_scenario(CELL, "duration=60", "platoon.cell.uplink.background.rate=1e5"))
    plain = run_platoon(_scenario(SINE, "duration=60", "platoon.time_gap=1.2"))
    assert 0 < light.metrics["cell"]["uplink"]["wait_mean_s"] < DT
    _same_records(plain, light)


def test_the_cells_draw_from_streams_of_their_own():
    base = run_platoon(_scenario(CELL, "duration=20"))
    again = run_platoon(_scenario(CELL, "duration=20"))
    _same_records(base, again)
    other = run_platoon(_scenario(CELL, "duration=20"), seed=7)
    assert other.metrics["cell"]["uplink"] != base.metrics["cell"]["uplink"]
    # A vehicle's own draws do not depend on the cell: with a random propagation delay and the
    # cell idle at infinite rate, the delays are the platoon's alone.
    uniform = "network.uplink.delay={kind='uniform',low=1,high=4,unit='steps'}"
    alone = run_platoon(_scenario(SINE, "duration=20", uniform))
    on_cell = run_platoon(_scenario(SINE, "duration=20", uniform, "platoon.cell.uplink={rate=inf}"))
    _same_records(alone, on_cell)


@pytest.mark.parametrize(
    "setting, key",
    [
        ("platoon.cell.uplink.rate=-1", "platoon.cell.uplink.rate"),
        ("platoon.cell.downlink.rate=0", "platoon.cell.downlink.rate"),
        ("platoon.cell.uplink.background.kind=burst", "platoon.cell.uplink.background.kind"),
        ("platoon.cell.uplink.background.rate=-5", "platoon.cell.uplink.background.rate"),
        ("platoon.cell.uplink.limit_bytes=100", "platoon.cell.uplink.limit_bytes"),
        ("platoon.cell.uplink.packet_bytes=0", "platoon.cell.uplink.packet_bytes"),
        ("platoon.cell.sideways={rate=1e6}", "platoon.cell.sideways"),
        ("network.uplink.rule=delay-line", "network.uplink.rule"),
    ],
)
def test_bad_cell_input_is_exit_2_naming_the_key(tmp_path, capsys, setting, key):
    out = tmp_path / "r"
    assert main(["run", str(CELL), "--set", setting, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert key in err, err
    assert not out.exists()


def test_a_platoon_and_a_fleet_are_still_not_both(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["run", str(CELL), "--set", "fleet.size=2", "--out", str(out)]) == 2
    assert "[platoon] or [fleet]" in capsys.readouterr().err and not out.exists()


def test_a_grid_over_the_cells_load_writes_one_row_per_point_and_resumes(tmp_path, capsys):
    out = tmp_path / "sw"
    args = ["sweep", str(CELL), "--set", "duration=30",
            "--grid", "platoon.cell.uplink.background.rate=1e5,4e5,6e5", "--seeds", "1",
            "--workers", "1", "--no-progress", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    summary = pd.read_csv(out / "summary.csv")
    assert len(summary) == 3 and set(summary["status"]) == {"ok"}
    for col in ("worst_amplification", "string_stable", "amplification_4", "mean_d_O_4",
                "cell_uplink_utilisation", "cell_uplink_queue_p50", "cell_uplink_queue_p99",
                "cell_downlink_utilisation"):  # fmt: skip
        assert summary[col].notna().all(), col
    assert summary["cell_uplink_utilisation"].is_monotonic_increasing
    grid = pd.read_csv(out / "grid.csv")
    assert len(grid) == 3
    assert grid["platoon.cell.uplink.background.rate"].tolist() == [1e5, 4e5, 6e5]
    table = (out / "grid.md").read_text()
    for name in ("worst_amplification_median", "mean_d_O_median", "cell_uplink_utilisation"):
        assert name in table, name
    assert (out / "grid.png").is_file() and (out / "summary.md").is_file()
    capsys.readouterr()
    assert main(args) == 0  # the same sweep again: every run read back
    again = pd.read_csv(out / "summary.csv")
    assert again["resumed"].all()
    assert again["cell_uplink_utilisation"].tolist() == summary["cell_uplink_utilisation"].tolist()


def test_testbed_run_prints_the_cells_figures_and_writes_them(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["run", str(CELL), "--set", "duration=10", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    metrics = json.loads((out / "metrics.json").read_text())
    up = metrics["cell"]["uplink"]
    assert f"uplink cell utilisation {up['utilisation']:.3f}" in " ".join(text.split())
    assert "downlink cell queue p50 / p99" in text and "mean d^O per follower" in text
    assert main(["run", str(SINE), "--set", "duration=10", "--out", str(tmp_path / "s")]) == 0
    assert "utilisation" not in capsys.readouterr().out
