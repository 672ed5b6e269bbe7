"""`testbed run` and `testbed list`: run directories, bad input, determinism, failures."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w
from rerun.chunk import RrdReader

from testbed.cli import main
from testbed.config import load_scenario, shipped_scenarios
from testbed.plant.linear import LinearPlant
from testbed.sim import build
from testbed.sim.experiment import run_scenario
from testbed.sim.loop import RunLog
from testbed.sim.metrics import TIMING_KEYS

METRIC_KEYS = {
    "mean_abs_y_L",
    "mean_abs_psi_L",
    "max_abs_y_L",
    "rms_y_L",
    "diverged",
    "controller_step_us_median",
    "stop_reason",
    "plant_warning",
    "n_steps",
    "pred_rms_y_L",
}
REPO = Path(__file__).resolve().parent.parent


def _bad_files(tmp_path: Path) -> dict[str, tuple[Path, list[str]]]:
    doc = load_scenario("linear-sim").to_dict()
    cases = {}

    def write(name, edit, expect):
        d = json.loads(json.dumps(doc))
        edit(d)
        f = tmp_path / f"{name}.toml"
        f.write_text(tomli_w.dumps(d))
        cases[name] = (f, expect)

    write("unknown-key", lambda d: d["road"].update(lane=2), ["road.lane", "allowed keys"])
    write(
        "h1-above-h2",
        lambda d: d["network"]["downlink"].update(delay={"kind": "uniform", "low": 5, "high": 3}),
        ["network.downlink.delay", "h1 <= h2"],
    )
    write(
        "unknown-controller",
        lambda d: d.update(controllers=["lqr", "no-such-controller"]),
        ["controllers", "'no-such-controller'", "allowed: lqr, mpc"],
    )
    write("wrong-type", lambda d: d["network"].update(control_period="50ms"), ["control_period"])
    cases["missing-file"] = (tmp_path / "missing.toml", ["scenario file not found"])
    return cases


def test_bad_scenarios_exit_2_name_the_problem_and_leave_nothing(tmp_path, capsys):
    cases = _bad_files(tmp_path)
    before = set(tmp_path.iterdir())
    for name, (f, expect) in cases.items():
        out = tmp_path / f"out-{name}"
        assert main(["run", str(f), "--controller", "lqr", "--out", str(out)]) == 2, name
        err = capsys.readouterr().err
        assert str(f) in err, (name, err)
        for text in expect:
            assert text in err, (name, text, err)
        assert not out.exists()
    assert set(tmp_path.iterdir()) == before  # no run directory, no temporary left behind


def test_bad_scenario_via_the_console_script(tmp_path):
    f = _bad_files(tmp_path)["unknown-key"][0]
    exe = Path(sys.executable).with_name("testbed")
    out = tmp_path / "out"
    proc = subprocess.run(
        [str(exe), "run", str(f), "--out", str(out)], capture_output=True, text=True, check=False
    )
    assert proc.returncode == 2
    assert str(f) in proc.stderr and "road.lane" in proc.stderr and "allowed keys" in proc.stderr
    assert not out.exists()


def test_unknown_controller_option_is_exit_2(tmp_path, capsys):
    code = main(["run", "linear-sim", "--controller", "pid", "--out", str(tmp_path / "o")])
    assert code == 2
    err = capsys.readouterr().err
    assert "'pid'" in err and "proposed" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_short_linear_run_writes_the_run_directory(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(
        [
            "run",
            "linear-sim",
            "--controller",
            "proposed",
            "--seed",
            "2",
            "--duration",
            "3",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert "mean_abs_y_L" in printed and str(out) in printed
    assert {p.name for p in out.iterdir()} == {
        "scenario.toml",
        "timeseries.csv",
        "metrics.json",
        "recording.rrd",
    }
    metrics = json.loads((out / "metrics.json").read_text())
    assert METRIC_KEYS <= set(metrics)
    assert metrics["status"] == "ok" and metrics["seed"] == 2 and metrics["recording"] == "written"
    ts = pd.read_csv(out / "timeseries.csv")
    assert len(ts) == 60 == metrics["n_steps"]
    for col in (
        "time",
        "y_L",
        "meas_y_L",
        "d_O",
        "pred_y_L",
        "u_cmd",
        "u_applied",
        "d_I",
        "pos_x",
        "yaw",
    ):
        assert col in ts.columns
    assert metrics["mean_abs_y_L"] == pytest.approx(ts["y_L"].abs().mean())
    assert any(c.entity_path for c in RrdReader(out / "recording.rrd").stream().to_chunks())
    # The resolved scenario reproduces the run on its own.
    again = run_scenario(out / "scenario.toml", "proposed", write=False)
    pd.testing.assert_frame_equal(
        again.runlog.frame.drop(columns="controller_us"),
        ts.drop(columns="controller_us"),
        check_dtype=False,
    )


def test_mujoco_run_no_rerun(tmp_path):
    out = tmp_path / "mj"
    assert (
        main(
            [
                "run",
                "paper-sim",
                "-c",
                "proposed",
                "--duration",
                "2",
                "--no-rerun",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert not (out / "recording.rrd").exists()
    m = json.loads((out / "metrics.json").read_text())
    assert m["plant"] == "mujoco" and m["n_steps"] == 40 and m["status"] == "ok"
    assert m["recording"].startswith("skipped")


def _comparable(metrics):
    return {k: v for k, v in metrics.items() if k not in TIMING_KEYS}


@pytest.mark.parametrize("controller", ["mpc", "proposed"])
def test_same_seed_same_numbers(tmp_path, controller):
    s = load_scenario("linear-sim").with_overrides(duration=4.0)
    a = run_scenario(s, controller, 5, tmp_path / "a", rerun=False)
    b = run_scenario(s, controller, 5, tmp_path / "b", rerun=False)
    c = run_scenario(s, controller, 6, write=False)
    assert _comparable(a.metrics) == _comparable(b.metrics)
    fa = pd.read_csv(tmp_path / "a" / "timeseries.csv").drop(columns="controller_us")
    fb = pd.read_csv(tmp_path / "b" / "timeseries.csv").drop(columns="controller_us")
    pd.testing.assert_frame_equal(fa, fb)
    assert c.metrics["mean_abs_y_L"] != a.metrics["mean_abs_y_L"]


def test_out_dir_guarding(tmp_path):
    s = load_scenario("linear-sim").with_overrides(duration=1.0)
    precious = tmp_path / "precious"
    precious.mkdir()
    (precious / "thesis.tex").write_text("x")
    with pytest.raises(ValueError, match="not a run directory"):
        run_scenario(s, "lqr", 0, precious, rerun=False)
    assert [p.name for p in precious.iterdir()] == ["thesis.tex"]
    # A previous run's directory is replaced whole.
    run = tmp_path / "run"
    run_scenario(s, "lqr", 0, run, rerun=False)
    (run / "stale.txt").write_text("old")
    run_scenario(s, "lqr", 1, run, rerun=False)
    assert not (run / "stale.txt").exists()
    assert json.loads((run / "metrics.json").read_text())["seed"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["precious", "run"]


def test_default_run_dir_under_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = run_scenario(
        load_scenario("linear-sim").with_overrides(duration=1.0), "lqr", 3, rerun=False
    )
    assert r.out_dir.parent == Path("runs")
    assert r.out_dir.name.endswith("-linear-sim-lqr-s3") and (r.out_dir / "metrics.json").exists()


class _ExplodingPlant(LinearPlant):
    def step(self, steering):
        if self._k == 7:
            raise RuntimeError("solver blew up")
        super().step(steering)


class _NaNPlant(LinearPlant):
    def step(self, steering):
        super().step(steering)
        if self._k == 5:
            self._x = self._x * np.nan


_original_build = build.plant


def _with_plant(monkeypatch, cls):
    def make(scenario):
        p = _original_build(scenario)
        return cls(p.model, p.path, p.noise, p.initial, p.preview_distance)

    monkeypatch.setattr(build, "plant", make)


def test_plant_exception_is_recorded_not_raised(tmp_path, monkeypatch):
    _with_plant(monkeypatch, _ExplodingPlant)
    s = load_scenario("linear-sim").with_overrides(duration=1.0)
    r = run_scenario(s, "proposed", 0, tmp_path / "boom")
    m = json.loads((tmp_path / "boom" / "metrics.json").read_text())
    assert m["status"] == "error" and m["diverged"] is True
    assert "RuntimeError: solver blew up" in m["error"]
    assert not r.ok and main(["run", "linear-sim", "--out", str(tmp_path / "b2")]) == 1


def test_nan_stops_the_run_and_is_flagged(tmp_path, monkeypatch):
    _with_plant(monkeypatch, _NaNPlant)
    s = load_scenario("linear-sim").with_overrides(duration=1.0)
    r = run_scenario(s, "lqr", 0, tmp_path / "nan", rerun=True)
    assert r.metrics["status"] == "diverged" and r.metrics["diverged"] is True
    assert "non-finite" in r.metrics["stop_reason"] and r.metrics["n_steps"] < 20
    json.loads((tmp_path / "nan" / "metrics.json").read_text())  # strict JSON, no NaN
    assert isinstance(r.runlog, RunLog)


def test_list_prints_scenarios_controllers_and_sets(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for name in [
        *shipped_scenarios(),
        "mpc-delay-aware",
        "gonzalez",
        "cs55",
        "hatchback",
        "paper-field",
        "[4,7] delay-line",
    ]:
        assert name in out


def test_spawn_without_display_is_a_message(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    if sys.platform in ("darwin", "win32"):
        pytest.skip("a display is always assumed on this platform")
    out = tmp_path / "sp"
    assert (
        main(["run", "linear-sim", "-c", "lqr", "--duration", "1", "--spawn", "--out", str(out)])
        == 0
    )
    assert "no display" in capsys.readouterr().err
    assert os.path.exists(out / "recording.rrd")
