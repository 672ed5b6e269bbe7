"""Controllers by reference: files and modules outside the package, through run, sweep and API."""

import json
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w

from controllers.registry import (
    BUILTIN_CONTROLLERS,
    ControllerReferenceError,
    accepted_options,
    build_controller,
    load_class,
    parse_reference,
    unique_labels,
)
from testbed.cli import main
from testbed.config import load_scenario
from testbed.review.recording import read_blueprint_contents, read_recording_summary
from testbed.sim import build
from testbed.sim.experiment import run_scenario
from testbed.sim.sweep import plan_jobs

# An LQR written against the construction contract, with an option and telemetry.
CONTROLLER_SOURCE = '''
import numpy as np
from controllers.base import Controller, ControllerSetup


class ScaledLQR(Controller):
    """u = scale * K_lqr y on the delayed measurement."""

    telemetry_names = ("abs_u", "offset_seen")

    def __init__(self, setup: ControllerSetup, scale: float = 1.0):
        super().__init__(setup.n_states)
        self.K = setup.gains.K_lqr * scale
        self.u_max = setup.u_max

    def step(self, k, y, stamp):
        if stamp < 0:
            self.output_delay = -1
            self.telemetry["abs_u"] = 0.0
            return 0.0
        self.output_delay = k - stamp
        u = float(self.K @ y)
        self.telemetry["abs_u"] = abs(u)
        self.telemetry["offset_seen"] = float(y[-1])
        return u


class NotAController:
    pass


class Raises(Controller):
    def __init__(self, setup):
        raise RuntimeError("no gains for this vehicle")

    def step(self, k, y, stamp):
        return 0.0
'''


@pytest.fixture
def user_dir(tmp_path: Path) -> Path:
    d = tmp_path / "elsewhere"
    d.mkdir()
    (d / "my_controllers.py").write_text(CONTROLLER_SOURCE)
    return d


def _short_scenario(tmp_path: Path, **controller: object) -> Path:
    doc = load_scenario("linear-sim").to_dict()
    doc["duration"] = 4.0
    doc["controllers"] = ["lqr", "my_controllers.py:ScaledLQR"]
    doc["controller"].update(controller)
    path = tmp_path / "elsewhere" / "short.toml"
    path.write_text(tomli_w.dumps(doc))
    return path


def test_file_controller_runs_through_run_and_sweep_with_the_api_metrics(
    user_dir, tmp_path, monkeypatch, capsys
):
    scenario_file = _short_scenario(tmp_path, options={"scale": 0.9})
    ref = f"{user_dir / 'my_controllers.py'}:ScaledLQR"
    api = run_scenario(load_scenario(scenario_file), ref, seed=3, write=False)
    assert api.ok and api.metrics["controller"] == "ScaledLQR"

    monkeypatch.chdir(user_dir)  # the command line takes the file relative to the cwd
    assert (
        main(
            [
                "run",
                str(scenario_file),
                "-c",
                "my_controllers.py:ScaledLQR",
                "--seed",
                "3",
                "--out",
                str(tmp_path / "run"),
            ]
        )
        == 0
    )
    run_metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    sweep_out = tmp_path / "sweep"
    code = main(
        [
            "sweep",
            str(scenario_file),
            "--seeds",
            "4",
            "--no-rerun",
            "--no-progress",
            "--workers",
            "2",
            "--out",
            str(sweep_out),
        ]
    )
    assert code == 0
    summary = pd.read_csv(sweep_out / "summary.csv")
    mine = summary[(summary.controller == "ScaledLQR") & (summary.seed == 3)].iloc[0]
    for key in ("mean_abs_y_L", "mean_abs_psi_L", "max_abs_y_L", "rms_y_L"):
        assert run_metrics[key] == api.metrics[key] == mine[key]
    assert mine.controller_ref == ref
    assert (sweep_out / "linear-sim" / "ScaledLQR" / "seed-3" / "metrics.json").is_file()
    # The option reached the controller: scale 0.9 is not the built-in LQR.
    lqr = summary[(summary.controller == "lqr") & (summary.seed == 3)].iloc[0]
    assert mine.mean_abs_y_L != lqr.mean_abs_y_L
    # The run's scenario.toml holds the full reference, first, and reproduces the run.
    stored = load_scenario(tmp_path / "run" / "scenario.toml")
    assert stored.controllers[0] == ref
    again = run_scenario(stored, stored.controllers[0], seed=3, write=False)
    assert again.metrics["mean_abs_y_L"] == api.metrics["mean_abs_y_L"]


def test_telemetry_lands_in_the_timeseries_and_the_recording(user_dir, tmp_path):
    scenario = load_scenario(_short_scenario(tmp_path))
    ref = f"{user_dir / 'my_controllers.py'}:ScaledLQR"
    result = run_scenario(scenario, ref, seed=0, out_dir=tmp_path / "run")
    frame = pd.read_csv(tmp_path / "run" / "timeseries.csv")
    np.testing.assert_allclose(frame["tel_abs_u"], frame["u_cmd"].abs())
    delivered = frame["meas_stamp"] >= 0
    np.testing.assert_array_equal(
        frame.loc[delivered, "tel_offset_seen"], frame.loc[delivered, "meas_y_L"]
    )
    rrd = result.out_dir / "recording.rrd"
    rows = read_recording_summary(rrd)
    assert rows["/telemetry/abs_u"] == len(frame)
    assert rows["/telemetry/offset_seen"] == int(delivered.sum())
    assert "telemetry/abs_u" in read_blueprint_contents(rrd)
    # A built-in controller publishes none: no telemetry columns.
    plain = run_scenario(scenario, "lqr", seed=0, write=False)
    assert not [c for c in plain.runlog.frame.columns if c.startswith("tel_")]


@pytest.mark.parametrize(
    ("ref", "expect"),
    [
        ("no_such_pkg_xyz.mod:Thing", "no module named 'no_such_pkg_xyz'"),
        ("my_controllers.py:Missing", "has no attribute 'Missing'; Controller classes there"),
        ("my_controllers.py:NotAController", "not a subclass of controllers.base.Controller"),
        ("my_controllers.py:Raises", "RuntimeError: no gains for this vehicle"),
        ("missing_file.py:X", "not found"),
        ("not a name!", "unknown controller"),
    ],
)
def test_bad_references_are_exit_2_one_line_nothing_written(
    ref, expect, user_dir, tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(user_dir)
    out = tmp_path / "o"
    assert main(["run", "linear-sim", "-c", ref, "--duration", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert expect in err and len(err.splitlines()) == 1 and "Traceback" not in err
    assert not out.exists()
    sweep_out = tmp_path / "s"
    assert (
        main(
            [
                "sweep",
                "linear-sim",
                "--controllers",
                f"lqr,{ref}",
                "--seeds",
                "1",
                "--no-progress",
                "--out",
                str(sweep_out),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert expect in err and len(err.splitlines()) == 1
    assert not sweep_out.exists()


def test_an_option_the_class_does_not_take_is_refused_by_name(user_dir, tmp_path, capsys):
    scenario_file = _short_scenario(tmp_path, options={"scale": 1.0, "horizon": 12})
    out = tmp_path / "o"
    code = main(
        [
            "run",
            str(scenario_file),
            "-c",
            f"{user_dir}/my_controllers.py:ScaledLQR",
            "--out",
            str(out),
        ]
    )
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert "controller.options.horizon" in err and "accepted: scale" in err
    assert not out.exists()


def test_options_per_controller_by_label(user_dir, tmp_path):
    scenario = load_scenario(_short_scenario(tmp_path, options={"ScaledLQR": {"scale": 0.5}}))
    ref = parse_reference(f"{user_dir}/my_controllers.py:ScaledLQR")
    assert scenario.controller_options(ref) == {"scale": 0.5}
    c = build.controller(scenario, ref.ref)
    np.testing.assert_allclose(c.K, 0.5 * scenario.controller.gains.K_lqr[0])


def test_module_reference_and_scenario_relative_file(user_dir, tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(user_dir))
    scenario = load_scenario(_short_scenario(tmp_path))
    # The scenario's file reference is taken relative to the scenario file, made absolute.
    assert scenario.controllers[1] == f"{user_dir / 'my_controllers.py'}:ScaledLQR"
    by_module = run_scenario(scenario, "my_controllers:ScaledLQR", seed=1, write=False)
    by_file = run_scenario(scenario, scenario.controllers[1], seed=1, write=False)
    assert by_module.metrics["mean_abs_y_L"] == by_file.metrics["mean_abs_y_L"]
    sys.modules.pop("my_controllers", None)


def test_labels_are_short_safe_and_distinct(tmp_path):
    a = parse_reference(f"{tmp_path}/a/x.py:Smith")
    b = parse_reference(f"{tmp_path}/b/x.py:Smith")
    lqr = parse_reference("lqr")
    mine = parse_reference("pkg.mod:lqr")
    labels = unique_labels([a, b, lqr, mine])
    assert labels["lqr"] == "lqr"
    assert len(set(labels.values())) == 4
    assert all(v.startswith("Smith-") for k, v in labels.items() if "Smith" in k)
    assert labels["pkg.mod:lqr"].startswith("lqr-")
    jobs = plan_jobs(["linear-sim"], ["lqr", "proposed"], 1, tmp_path / "sw")
    assert [j.controller_label for j in jobs] == ["lqr", "proposed"]


def test_registry_errors_name_the_problem(user_dir):
    with pytest.raises(ControllerReferenceError, match="is abstract; it must define step"):
        (user_dir / "abstract_one.py").write_text(
            "from controllers.base import Controller\nclass A(Controller):\n    pass\n"
        )
        load_class(parse_reference(f"{user_dir}/abstract_one.py:A"))
    with pytest.raises(ValueError, match="controllers: unknown controller 'no-such-controller'"):
        # A scenario is data: the reference is looked up where the run is built, before work.
        build.check(load_scenario("linear-sim").with_overrides(controllers=["no-such-controller"]))


def test_scenario_file_with_a_bad_reference_names_the_file(tmp_path, capsys):
    doc = load_scenario("linear-sim").to_dict()
    doc["controllers"] = ["lqr", "gone.py:X"]
    f = tmp_path / "bad.toml"
    f.write_text(tomli_w.dumps(doc))
    assert main(["run", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert str(f) in err and "controllers" in err and "not found" in err
    assert textwrap.dedent(err).count("\n") == 1


def test_the_bench_copy_of_lqr_is_the_built_in_by_another_route(tmp_path):
    from testbed.bench.references import COPY_CLASS, external_lqr_source, rows

    f = tmp_path / "lqr_copy.py"
    f.write_text(external_lqr_source())
    scenario = load_scenario("linear-sim").with_overrides(duration=5.0)
    copy = run_scenario(scenario, f"{f}:{COPY_CLASS}", seed=2, write=False)
    builtin = run_scenario(scenario, "lqr", seed=2, write=False)
    np.testing.assert_array_equal(copy.runlog.frame["u_cmd"], builtin.runlog.frame["u_cmd"])
    names = [r.name for r in rows(quick=True)]
    assert "external copy of lqr / built-in lqr, linear-plant run" in names
    assert "resolve a controller reference (file.py:Class, cold)" in names


@pytest.mark.parametrize("name", sorted(BUILTIN_CONTROLLERS))
def test_every_built_in_is_built_by_the_plug_in_path_and_steers_as_by_its_name(name, tmp_path):
    # The registry's class reference of a built-in, given as a user gives `package.module:Class`,
    # is the same controller as the name: the same class and the same commands on one input.
    sc = load_scenario("paper-sim")
    setup = build.controller_setup(sc)
    options = {"law": sc.controller.law, "formulation": sc.controller.formulation}
    options["mpc"] = sc.controller.mpc
    by_name = build.controller(sc, name)
    names, _, _ = accepted_options(type(by_name))
    by_ref = build_controller(
        BUILTIN_CONTROLLERS[name], setup, {k: v for k, v in options.items() if k in names}
    )
    assert type(by_ref) is type(by_name)
    n_steps = 30
    curvature = np.full(n_steps, 0.002)
    rng = np.random.default_rng(0)
    for c in (by_name, by_ref):
        c.reset(n_steps, curvature)
        if getattr(c, "needs_oracle", False):  # gonzalez: the applied inputs, as the loop gives
            c.attach_oracle(np.zeros(n_steps))
    for k in range(n_steps):
        y = rng.normal(0.0, [0.01, 0.02, 0.02, 0.3])
        stamp = k - 5 if k >= 5 else -1
        assert by_ref.step(k, y, stamp) == by_name.step(k, y, stamp)
