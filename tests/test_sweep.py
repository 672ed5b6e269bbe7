"""Sweeps: the sweep directory, failed runs, resume, Dask, the progress line, reports."""

from __future__ import annotations

import dataclasses
import io
import json
import os
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pandas as pd
import pytest

from testbed.config import load_scenario
from testbed.plant.road import lane_change
from testbed.review import report
from testbed.review.sweep_report import write_reports
from testbed.sim import sweep

DURATION = 2.0  # [s] 40 control steps: enough for the metrics, quick on the linear plant


@pytest.fixture(scope="module")
def tiny():
    return load_scenario("linear-sim").with_overrides(duration=DURATION)


@pytest.fixture(scope="module")
def swept(tiny, tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "s"
    summary = sweep.run_sweep([tiny], ["lqr", "proposed"], 2, out, workers=2, progress=False)
    write_reports(summary, out, {tiny.name: tiny})
    return out, summary


def _png_shape(path: Path) -> tuple[int, ...]:
    return mpimg.imread(path).shape


def test_sweep_writes_summary_figures_and_run_directories(swept):
    out, summary = swept
    assert list(summary[["controller", "seed"]].itertuples(index=False, name=None)) == [
        ("lqr", 0),
        ("lqr", 1),
        ("proposed", 0),
        ("proposed", 1),
    ]
    assert (summary["status"] == "ok").all()
    on_disk = pd.read_csv(out / "summary.csv")
    assert len(on_disk) == 4
    for col in sweep.HEADLINE_METRICS:
        assert col in on_disk.columns
    for r in on_disk.itertuples(index=False):
        run_dir = out / "linear-sim" / r.controller / f"seed-{r.seed}"
        metrics = json.loads((run_dir / "metrics.json").read_text())
        assert metrics["mean_abs_y_L"] == pytest.approx(r.mean_abs_y_L, rel=1e-12)
        assert (run_dir / "scenario.toml").is_file() and (run_dir / "timeseries.csv").is_file()
    for name in ("boxplot.png", "trajectories.png"):
        h, w, _ = _png_shape(out / name)
        assert h > 200 and w > 200
    assert "| linear-sim | proposed | 2 | 0 | 0 |" in (out / "summary.md").read_text()
    # Nothing half-written is left beside the outputs.
    assert not [p for p in out.rglob(".*") if p.is_file() or p.is_dir()]


def test_sweep_is_deterministic_against_a_single_run(swept, tiny, tmp_path):
    from testbed.sim.experiment import run_scenario

    _, summary = swept
    alone = run_scenario(tiny, "proposed", 1, tmp_path / "alone", rerun=False)
    row = summary[(summary["controller"] == "proposed") & (summary["seed"] == 1)].iloc[0]
    assert row["mean_abs_y_L"] == alone.metrics["mean_abs_y_L"]
    assert row["rms_y_L"] == alone.metrics["rms_y_L"]


def test_resume_skips_complete_runs_and_reruns_changed_scenarios(swept, tiny):
    out, first = swept
    metrics_file = out / "linear-sim" / "lqr" / "seed-0" / "metrics.json"
    before = metrics_file.stat().st_mtime_ns
    again = sweep.run_sweep([tiny], ["lqr", "proposed"], 3, out, workers=2, progress=False)
    assert len(again) == 6
    assert again["resumed"].sum() == 4
    assert not again.loc[again["seed"] == 2, "resumed"].any()
    assert metrics_file.stat().st_mtime_ns == before
    pd.testing.assert_series_equal(
        again.loc[again["seed"] < 2, "mean_abs_y_L"].reset_index(drop=True),
        first["mean_abs_y_L"].reset_index(drop=True),
    )
    # A run directory of another configuration (here: a longer duration) is not "complete".
    longer = tiny.with_overrides(duration=DURATION + 0.5)
    job = sweep.plan_jobs([longer], ["lqr"], [0], out)[0]
    assert sweep.completed_row(job) is None
    # Asking for a recording that the earlier sweep did not write runs it again.
    same = sweep.plan_jobs([tiny], ["lqr"], [0], out, rerun=True)[0]
    assert sweep.completed_row(same) is None
    assert sweep.completed_row(dataclasses.replace(same, rerun=False)) is not None


_CONST = """
from controllers.base import Controller


class Const(Controller):
    def __init__(self, setup, **options):
        super().__init__(setup.n_states)

    def step(self, k, y, stamp):
        return {u}
"""


def test_resume_runs_again_another_file_of_the_same_class_name_or_an_edited_file(tiny, tmp_path):
    for name, u in (("a", "0.0"), ("b", "0.01")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "ctl.py").write_text(_CONST.format(u=u))
    a, b = f"{tmp_path}/a/ctl.py:Const", f"{tmp_path}/b/ctl.py:Const"
    out = tmp_path / "sweep"
    first = sweep.run_sweep([tiny], [a], 1, out, workers=1, progress=False)
    second = sweep.run_sweep([tiny], [b], 1, out, workers=1, progress=False)
    assert not second["resumed"].any()  # b's class has a's name, not a's results
    assert second["mean_abs_y_L"][0] != first["mean_abs_y_L"][0]
    metrics = json.loads((Path(second["run_dir"][0]) / "metrics.json").read_text())
    assert metrics["controller_ref"] == b
    assert sweep.run_sweep([tiny], [b], 1, out, workers=1, progress=False)["resumed"].all()
    (tmp_path / "b" / "ctl.py").write_text(_CONST.format(u="0.02"))  # edited since
    third = sweep.run_sweep([tiny], [b], 1, out, workers=1, progress=False)
    assert not third["resumed"].any()
    assert third["mean_abs_u_cmd"][0] == pytest.approx(0.02)  # the edited code ran
    # One sweep with both: two labels, two directories.
    both = sweep.run_sweep([tiny], [a, b], 1, tmp_path / "both", workers=1, progress=False)
    assert both["controller"].nunique() == 2 and both["run_dir"].nunique() == 2


def test_a_failing_run_is_recorded_and_the_sweep_goes_on(tiny, tmp_path):
    out = tmp_path / "s"
    # A file where seed 1's run directory should go: that run cannot be written.
    blocker = sweep.run_dir_for(out, "linear-sim", "lqr", 1)
    blocker.parent.mkdir(parents=True)
    blocker.write_text("not a directory")
    summary = sweep.run_sweep([tiny], ["lqr"], 3, out, workers=2, progress=False)
    write_reports(summary, out, {tiny.name: tiny})
    by_seed = summary.set_index("seed")
    assert by_seed.loc[1, "status"] == "error"
    assert "BadInput" in by_seed.loc[1, "error"] and "not a directory" in by_seed.loc[1, "error"]
    assert (by_seed.loc[[0, 2], "status"] == "ok").all()
    assert np.isfinite(by_seed.loc[[0, 2], "mean_abs_y_L"]).all()
    table = report.summary_table(summary)
    assert table.loc[0, "failed"] == 1 and table.loc[0, "runs"] == 3
    assert (out / "boxplot.png").is_file() and (out / "trajectories.png").is_file()


def test_a_sweep_in_which_every_run_fails_still_reports(tiny, tmp_path):
    out = tmp_path / "all-fail"
    for seed in (0, 1):
        blocker = sweep.run_dir_for(out, "linear-sim", "lqr", seed)
        blocker.parent.mkdir(parents=True, exist_ok=True)
        blocker.write_text("not a directory")
    summary = sweep.run_sweep([tiny], ["lqr"], 2, out, workers=1, progress=False)
    write_reports(summary, out, {tiny.name: tiny})
    assert (summary["status"] == "error").all()
    assert summary["diverged"].all()  # a failed run never counts as a good one
    assert summary["mean_abs_y_L"].isna().all()
    assert (out / "summary.csv").is_file() and (out / "summary.md").is_file()
    assert (out / "boxplot.png").is_file()


def crash_on_seed_1(job: sweep.Job) -> dict:
    """A worker function that kills its process for one job (as a native crash would)."""
    if job.seed == 1:
        os._exit(3)
    return sweep.run_job(job)


def test_a_dying_worker_process_takes_only_its_own_job(tiny, tmp_path):
    jobs = sweep.plan_jobs([tiny], ["lqr"], 4, tmp_path)
    rows: dict[int, dict] = {}
    sweep._execute_local(jobs, 2, rows.__setitem__, fn=crash_on_seed_1)
    assert sorted(rows) == [0, 1, 2, 3]
    assert rows[1]["status"] == "error" and "died" in rows[1]["error"]
    assert all(rows[i]["status"] == "ok" for i in (0, 2, 3))


def test_dask_local_cluster_gives_the_same_numbers(swept, tiny, tmp_path):
    distributed = pytest.importorskip("distributed")
    _, local = swept
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        summary = sweep.run_sweep(
            [tiny],
            ["lqr", "proposed"],
            2,
            tmp_path / "d",
            scheduler=cluster.scheduler_address,
            progress=False,
        )
    assert (summary["status"] == "ok").all()
    assert (tmp_path / "d" / "linear-sim" / "proposed" / "seed-1" / "metrics.json").is_file()
    np.testing.assert_array_equal(summary["mean_abs_y_L"], local["mean_abs_y_L"])


def test_bad_input_raises_before_anything_is_written(tmp_path):
    out = tmp_path / "never"
    with pytest.raises(ValueError, match=r"unknown controller 'nope'.*allowed: lqr"):
        sweep.run_sweep(["linear-sim"], ["nope"], 1, out, progress=False)
    with pytest.raises(ValueError, match="no-such-scenario"):
        sweep.run_sweep(["no-such-scenario"], ["lqr"], 1, out, progress=False)
    with pytest.raises(ValueError, match="seeds"):
        sweep.run_sweep(["linear-sim"], ["lqr"], 0, out, progress=False)
    assert not out.exists()


def test_progress_line_counts_runs_failures_and_eta():
    stream = io.StringIO()
    bar = sweep.Progress(4, stream=stream)
    bar.update({"status": "ok"})
    bar.update({"status": "error"})
    line = bar.line()
    assert "2/4 runs" in line and "1 failed" in line and "ETA" in line
    bar.update({"status": "ok", "resumed": True})
    bar.update({"status": "ok"})
    assert "4/4 runs" in stream.getvalue().splitlines()[-1]


def _synthetic_summary() -> pd.DataFrame:
    rng = np.random.default_rng(1)
    rows = []
    for scenario, controllers in (("a", ("lqr", "proposed")), ("b", ("lqr",))):
        for c in controllers:
            for seed in range(5):
                rows.append(
                    {
                        "scenario": scenario,
                        "controller": c,
                        "seed": seed,
                        "status": "ok",
                        "error": "",
                        "diverged": c == "lqr" and seed == 0 and scenario == "a",
                        "mean_abs_y_L": float(seed + (10 if c == "lqr" else 0)),
                        "mean_abs_psi_L": rng.random(),
                    }
                )
    rows.append({**rows[0], "seed": 9, "status": "error", "error": "boom"})
    return pd.DataFrame(rows)


def test_summary_table_medians_iqr_and_counts():
    table = report.summary_table(_synthetic_summary())
    assert list(table["controller"]) == ["lqr", "proposed", "lqr"]
    first = table.iloc[0]
    assert (first["runs"], first["failed"], first["diverged"]) == (6, 1, 1)
    assert first["y_L_median"] == 12.0 and first["y_L_iqr"] == 2.0
    md = report.table_markdown(table)
    assert md.count("\n") == len(table) + 2
    assert "| a | lqr | 6 | 1 | 1 | 12.0000 | 2.0000 |" in md


def test_report_figures_from_frames(tmp_path):
    box = report.plot_boxplot(_synthetic_summary(), tmp_path / "box.png")
    t = np.arange(0, 10, 0.05)
    frames = [
        report.Trace(
            "a",
            c,
            0,
            pd.DataFrame({"time": t, "pos_x": 5 * t, "pos_y": k * 0.2 * np.sin(t), "y_L": t}),
        )
        for k, c in enumerate(("lqr", "proposed"))
    ]
    traj = report.plot_trajectories(frames, tmp_path / "traj.png", {"a": lane_change()})
    assert _png_shape(box)[0] > 200 and _png_shape(traj)[0] > 200
    with pytest.raises(ValueError, match="missing columns"):
        report.Trace("a", "lqr", 0, pd.DataFrame({"time": t}))


def test_sweep_command_exit_codes(tmp_path, capsys):
    from testbed.cli import main

    out = tmp_path / "cli"
    argv = ["sweep", "linear-sim", "--controllers", "lqr,gonzalez", "--seeds", "1"]
    argv += ["--duration", "1", "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "gonzalez" in printed and f"sweep directory: {out}" in printed
    assert len(pd.read_csv(out / "summary.csv")) == 2
    bad = tmp_path / "bad"
    assert main(["sweep", "linear-sim", "--controllers", "lqr,pid", "--out", str(bad)]) == 2
    assert "unknown controller 'pid'" in capsys.readouterr().err
    assert not bad.exists()


def test_trajectories_tell_overlapping_curves_apart_and_keep_legends_off_the_data():
    t = np.arange(0, 10, 0.05)
    small = 0.2 * np.exp(-t) * np.cos(t)

    def trace(controller, y, diverged=False):
        frame = pd.DataFrame({"time": t[: len(y)], "pos_x": 5 * t[: len(y)], "pos_y": y, "y_L": y})
        return report.Trace("a", controller, 0, frame, diverged=diverged)

    traces = [
        trace("proposed", small),
        trace("gonzalez", small),  # the same curve: only its markers tell it apart
        trace("lqr", 0.01 * np.exp(t[:150] * 0.8), diverged=True),
    ]
    fig = report.trajectories_figure(traces, {"a": lane_change()})
    ax_xy, ax_y = fig.axes
    lines = {ln.get_label(): ln for ln in ax_y.get_lines()}
    assert lines["proposed (seed 0)"].get_marker() != lines["gonzalez (seed 0)"].get_marker()
    assert lines["proposed (seed 0)"].get_markevery() != lines["gonzalez (seed 0)"].get_markevery()
    # Each legend to the right of its axes, over no data.
    fig.canvas.draw()
    for ax in (ax_xy, ax_y):
        legend = ax.get_legend().get_window_extent()
        assert legend.x0 > ax.get_window_extent().x1
    # The diverged run's stop is marked; its metres would flatten the others: symlog, linear
    # within the others' largest |y_L| (0.2 m).
    assert "where a diverged run stopped" in [h.get_label() for h in ax_xy.get_lines()]
    assert ax_y.get_yscale() == "symlog"
    assert ax_y.yaxis.get_transform().linthresh == 0.2
    assert "symlog" in ax_y.get_ylabel()
    # Past the four identity colours, a colour comes back with a dash.
    more = [trace(c, small + 0.01 * k) for k, c in enumerate(("a", "b", "c", "d", "e"))]
    fig = report.trajectories_figure(more, {"a": lane_change()})
    by = {ln.get_label(): ln for ln in fig.axes[1].get_lines()}
    assert by["a (seed 0)"].get_color() == by["e (seed 0)"].get_color()
    assert by["a (seed 0)"].get_linestyle() != by["e (seed 0)"].get_linestyle()
    # Without the diverged run: linear.
    fig = report.trajectories_figure(traces[:2], {"a": lane_change()})
    assert fig.axes[1].get_yscale() == "linear"
