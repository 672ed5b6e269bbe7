"""The vehicle and the cloud as two processes on loopback UDP, paced to the wall clock."""

from __future__ import annotations

import json

import pandas as pd

from testbed.cli import main
from testbed.review.recording import read_recording_summary
from testbed.sim.experiment import run_scenario


def test_paper_sim_over_udp_agrees_with_the_simulated_run(tmp_path, capsys):
    """Must show: the real-time run at speedup 4 completes, within 10 % of the simulation."""
    out = tmp_path / "udp"
    code = main(
        ["run", "paper-sim", "--controller", "proposed", "--transport", "udp",
         "--speedup", "4", "--seed", "1", "--out", str(out)]
    )  # fmt: skip
    printed = capsys.readouterr().out
    assert code == 0, printed
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "ok" and m["transport"] == "udp" and m["n_steps"] == 400
    sim_run = run_scenario("paper-sim", "proposed", seed=1, write=False)
    sim = sim_run.metrics
    assert abs(m["mean_abs_y_L"] - sim["mean_abs_y_L"]) <= 0.10 * sim["mean_abs_y_L"]

    # The directory is a run directory like the simulated one's, plus transport.csv.
    frame = pd.read_csv(out / "timeseries.csv")
    assert list(frame.columns) == list(sim_run.runlog.frame.columns)
    assert set(sim) <= set(m)
    assert read_recording_summary(out / "recording.rrd")
    transport = pd.read_csv(out / "transport.csv")
    assert len(transport) == 400
    # The measured loopback one-way delays, reported and printed (median, p99).
    for key in ("udp_up_ms_median", "udp_up_ms_p99", "udp_down_ms_median", "udp_down_ms_p99"):
        assert m[key] is not None and 0 < m[key] < 1000
    assert m["udp_up_ms_median"] <= m["udp_up_ms_p99"]
    assert "uplink one-way    median" in printed and f"wrote {out}" in printed
    assert m["rejected_total"] == 0
