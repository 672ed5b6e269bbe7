"""Scenario keys from the command line (``--set``, ``--grid``) and ``testbed scenario show|copy``.

Each case as a user meets it: the command, its exit code, its one-line message (the option, the
key, what is allowed) and what is left on disk.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pandas as pd
import pytest

from testbed.cli import main
from testbed.config import load_scenario
from testbed.config.io import SCENARIOS_DIR
from testbed.sim.grid import expand_grid

SMITH = "examples/smith-controller/smith_controller/smith.py:SmithPredictor"
FAST = ["--duration", "2", "--no-rerun"]


def _err(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err  # one line, no traceback
    return err


def test_set_changes_the_run_and_scenario_toml_records_it(tmp_path, capsys):
    plain, changed = tmp_path / "plain", tmp_path / "set"
    assert main(["run", "linear-sim", *FAST, "--out", str(plain)]) == 0
    argv = ["run", "linear-sim", *FAST, "--out", str(changed), "--set", "plant.speed=7",
            "--set", "controller.output_bounds=[4,8]", "--set", "network.uplink.duplicate=0.2",
            "--set", "network.uplink.rule=freshest"]  # fmt: skip
    assert main(argv) == 0
    written = tomllib.loads((changed / "scenario.toml").read_text())
    assert written["plant"]["speed"] == 7.0
    assert written["controller"]["output_bounds"] == [4, 8]
    assert written["network"]["uplink"]["duplicate"] == 0.2  # a key the file leaves out
    assert tomllib.loads((plain / "scenario.toml").read_text())["plant"]["speed"] != 7.0
    m0 = json.loads((plain / "metrics.json").read_text())
    m1 = json.loads((changed / "metrics.json").read_text())
    assert m0["mean_abs_y_L"] != m1["mean_abs_y_L"]
    # The recorded scenario.toml runs again to the same numbers: it holds the set values.
    again = tmp_path / "again"
    assert main(["run", str(changed / "scenario.toml"), *FAST, "--out", str(again)]) == 0
    assert json.loads((again / "metrics.json").read_text())["mean_abs_y_L"] == m1["mean_abs_y_L"]


def test_set_creates_a_missing_table_and_opens_a_referenced_set():
    s = load_scenario(
        "linear-sim",
        ["network.clock.offset=0.1", "plant.vehicle.lateral.c_f=40000", "road.path=iso-dlc"],
    )
    assert s.network.clock.offset == 0.1
    assert s.plant.vehicle.lateral.c_f == 40000.0
    assert s.road.path == "iso-dlc"  # a bare word is a string


@pytest.mark.parametrize(
    ("setting", "expect"),
    [
        ("plant.bogus=1", "--set plant.bogus=1: plant.bogus: unknown key; allowed keys are kind"),
        ("plant.speed=fast", "--set plant.speed=fast: plant.speed: must be a number, got 'fast'"),
        ("plant.speed=99", "--set plant.speed=99: plant.speed: must be in (0, 60] m/s"),
        ("controller.output_bounds=[8,4]", "--set controller.output_bounds=[8,4]: controller."),
        ("plant.speed", "--set plant.speed: must be KEY=VALUE"),
        ("plant..speed=1", "--set plant..speed=1: must be KEY=VALUE with KEY a dotted"),
        ("plant.speed.x=1", "--set plant.speed.x=1: plant.speed is 5.0 in the scenario, not a"),
    ],
)
def test_a_bad_set_is_exit_2_naming_set_and_writes_nothing(tmp_path, capsys, setting, expect):
    out = tmp_path / "o"
    assert main(["run", "linear-sim", "--set", setting, "--out", str(out)]) == 2
    err = _err(capsys)
    assert err.startswith(f"testbed run: error: {expect}"), err
    assert ".toml" not in err  # the option is named, not the shipped scenario file
    assert not out.exists()


def test_a_bad_controller_option_names_set_in_every_command(tmp_path, capsys):
    bad = ["--set", "controller.options.bogus=1"]
    want = "--set controller.options.bogus=1: controller.options.bogus: not an option of Smith"
    assert main(["check-controller", SMITH, *bad]) == 2
    assert want in _err(capsys)
    out = tmp_path / "o"
    assert main(["run", "linear-sim", "-c", SMITH, *bad, "--out", str(out)]) == 2
    assert want in _err(capsys)
    assert main(["sweep", "linear-sim", "--controllers", SMITH, *bad, "--out", str(out)]) == 2
    assert want in _err(capsys)
    assert not out.exists()
    # --option is gone: one way to give an option
    assert main(["check-controller", SMITH, "--option", "gain=K"]) == 2
    assert "unrecognized arguments: --option" in _err(capsys)


def test_set_reaches_certify_and_design(tmp_path, capsys):
    assert main(["certify", "paper-sim", "--set", "controller.output_bounds=[4]"]) == 2
    err = _err(capsys)
    assert err.startswith("testbed certify: error: --set controller.output_bounds=[4]: "), err
    assert "must be two integers [h1, h2]" in err
    assert main(["design", "paper-sim", "--set", "plant.speed=0", "--out", str(tmp_path)]) == 2
    assert "--set plant.speed=0: plant.speed: must be in (0, 60]" in _err(capsys)
    assert main(["certify", "--set", "plant.speed=7"]) == 2
    assert "give a SCENARIO" in _err(capsys)


def test_the_same_key_in_set_and_grid_is_exit_2(tmp_path, capsys):
    out = tmp_path / "o"
    argv = ["sweep", "linear-sim", "--set", "plant.speed=6", "--grid", "plant.speed=5,7",
            "--out", str(out)]  # fmt: skip
    assert main(argv) == 2
    assert "--set plant.speed: given in both --set and --grid" in _err(capsys)
    assert not out.exists()


def test_a_relative_path_in_set_is_taken_from_the_working_directory(tmp_path, monkeypatch):
    x = [float(i) for i in range(0, 400, 5)]
    pd.DataFrame({"x": x, "y": [0.0] * len(x)}).to_csv(tmp_path / "line.csv", index=False)
    monkeypatch.chdir(tmp_path)
    s = load_scenario("linear-sim", ["road.path=line.csv"])
    assert s.road.path == str((tmp_path / "line.csv").resolve())


# -- --grid: any key of the schema (issue 26, row 9) --------------------------------------------


def test_grid_sweeps_keys_the_file_leaves_at_their_default(tmp_path, capsys):
    for spec, read in [
        ("network.uplink.duplicate=0,0.1", lambda s: s.network.uplink.duplicate),
        ("network.downlink.apply=arrival,tick", lambda s: s.network.downlink.apply),
        ("controller.u_max=0.3,0.5", lambda s: s.controller.u_max),
    ]:
        points = expand_grid("paper-sim-loss", [spec])
        key, values = spec.split("=")
        assert [read(p.scenario) for p in points] == [
            v if v.isalpha() else float(v) for v in values.split(",")
        ], key
    out = tmp_path / "g"
    argv = ["sweep", "paper-sim-loss", "--grid", "network.uplink.duplicate=0,0.1", "--set",
            "plant.kind=linear", "--set", "network.downlink.apply=tick", "--controllers", "lqr",
            "--seeds", "1", "--duration", "1", "--workers", "1", "--no-rerun", "--no-progress",
            "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    grid = pd.read_csv(out / "grid.csv")
    assert sorted(grid["network.uplink.duplicate"]) == [0, 0.1]
    ran = tomllib.loads(
        (out / "paper-sim-loss.g1" / "lqr" / "seed-0" / "scenario.toml").read_text()
    )
    assert ran["network"]["uplink"]["duplicate"] == 0.1 and ran["plant"]["kind"] == "linear"


# -- a scenario named '..' (issue 26, row 3) ------------------------------------------------------


@pytest.mark.parametrize("how", ["name key", "file name", "set"])
def test_a_scenario_named_dot_dot_is_exit_2_and_nothing_leaves_out(tmp_path, capsys, how):
    body = 'duration = 1.0\n[plant]\nkind = "linear"\n'
    if how == "name key":
        f = tmp_path / "sc.toml"
        f.write_text('name = ".."\n' + body)
    else:
        f = tmp_path / "...toml"  # its stem is '..'
        f.write_text(body if how == "file name" else 'name = "ok"\n' + body)
    extra = ["--set", "name=.."] if how == "set" else []
    out = tmp_path / "out"
    argv = ["sweep", str(f), *extra, "--seeds", "1", "--no-rerun", "--out", str(out)]
    assert main(argv) == 2
    err = _err(capsys)
    assert "name: must be at most 100 letters" in err and "not '.' or '..'" in err, err
    assert ("--set name=..: " in err) == (how == "set")
    assert not out.exists() and not (tmp_path / "lqr").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [f.name]


# -- a schedule that is a directory (issue 26, row 11) --------------------------------------------


def test_a_schedule_that_is_a_directory_names_the_file_the_key_and_what_is_allowed(
    tmp_path, capsys
):
    d = tmp_path / "schedules"
    d.mkdir()
    f = tmp_path / "sc.toml"
    f.write_text(f'[plant]\nkind = "linear"\n[controller]\nschedule = "{d}"\n')
    out = tmp_path / "o"
    assert main(["run", str(f), "--out", str(out)]) == 2
    err = _err(capsys)
    assert err.startswith(f"testbed run: error: {f}: controller.schedule: {d}: is a directory;")
    assert "allowed: a schedule TOML file" in err and "shipped schedule's name" in err
    assert not out.exists()
    assert main(["run", "linear-sim", "--set", f"controller.schedule={d}", "--out", str(out)]) == 2
    assert _err(capsys).startswith(f"testbed run: error: --set controller.schedule={d}: ")


# -- testbed scenario show | copy -----------------------------------------------------------------


def test_scenario_show_prints_the_shipped_file(capsys):
    assert main(["scenario", "show", "paper-sim"]) == 0
    assert capsys.readouterr().out == (SCENARIOS_DIR / "paper-sim.toml").read_text()
    assert main(["scenario", "show", "paper-sim", "--resolved", "--set", "plant.speed=7"]) == 0
    shown = tomllib.loads(capsys.readouterr().out)
    assert shown["plant"]["speed"] == 7.0 and "uplink" in shown["network"]
    assert main(["scenario", "show", "nope"]) == 2
    assert "nope: no such scenario file or shipped scenario; shipped scenarios are" in _err(capsys)


def test_scenario_copy_of_cellular_trace_runs_from_another_directory(tmp_path, capsys, monkeypatch):
    (tmp_path / "here").mkdir()
    (tmp_path / "elsewhere").mkdir()
    assert main(["scenario", "copy", "cellular-trace", str(tmp_path / "here")]) == 0
    copied = tmp_path / "here" / "cellular-trace.toml"
    printed = capsys.readouterr().out
    assert "../../assets/traces/cellular-synthetic.csv -> /" in printed
    text = copied.read_text()
    assert "../../assets" not in text and text.startswith("# Beyond the paper")  # comments kept
    monkeypatch.chdir(tmp_path / "elsewhere")
    assert load_scenario(copied) == load_scenario("cellular-trace")
    argv = ["run", "../here/cellular-trace.toml", "--duration", "1", "--no-rerun", "--out", "o"]
    assert main(argv) == 0
    metrics = json.loads(Path("o/metrics.json").read_text())
    assert metrics["status"] == "ok" and metrics["n_steps"] == 20
    # an existing copy is not replaced without --force; nothing else is written
    assert main(["scenario", "copy", "cellular-trace", str(copied)]) == 2
    assert "exists; give another DEST or --force" in _err(capsys)
    assert main(["scenario", "copy", "cellular-trace", str(copied), "--force"]) == 0
    assert main(["scenario", "copy", "cellular-trace", "x.txt"]) == 2
    assert "not a directory and not a .toml file" in _err(capsys)
    assert sorted(p.name for p in Path().iterdir()) == ["o"]


def test_scenario_copy_rewrites_a_users_relative_references(tmp_path, capsys):
    src = tmp_path / "mine"
    src.mkdir()
    x = [float(i) for i in range(0, 400, 5)]
    pd.DataFrame({"x": x, "y": [0.0] * len(x)}).to_csv(src / "road.csv", index=False)
    vehicles = Path("testbed/assets/vehicles/hatchback.toml").resolve()
    (src / "car.toml").write_text(vehicles.read_text())
    (src / "sc.toml").write_text(
        'name = "mine"\nduration = 1.0\n[plant]\nkind = "linear"\nvehicle = "car.toml"\n'
        '[road]\npath = "road.csv"  # a straight line\n'
    )
    dest = tmp_path / "copy.toml"
    assert main(["scenario", "copy", str(src / "sc.toml"), str(dest)]) == 0
    doc = tomllib.loads(dest.read_text())
    assert doc["road"]["path"] == str((src / "road.csv").resolve())
    assert doc["plant"]["vehicle"] == str((src / "car.toml").resolve())
    assert "# a straight line" in dest.read_text()
    assert load_scenario(dest) == load_scenario(src / "sc.toml")


def test_a_run_directory_never_leaves_the_sweep_directory(tmp_path):
    from testbed.errors import BadInput
    from testbed.sim.sweep import run_dir_for

    assert run_dir_for(tmp_path, "a.g1", "lqr", 3) == tmp_path / "a.g1" / "lqr" / "seed-3"
    for scenario, label in [("..", "lqr"), (".", "lqr"), ("a", ".."), ("a", "x/../../y")]:
        with pytest.raises(BadInput, match="must be a plain file name"):
            run_dir_for(tmp_path, scenario, label, 0)


@pytest.mark.parametrize(
    ("argv", "expect"),
    [
        (
            ["run", "linear-sim", "--set", "duration=3", "--duration", "2"],
            "--set duration=3: --duration sets the same key; give one of them",
        ),
        (["run", "linear-sim", "--set", "plant.kind=linear", "--plant", "mujoco"], "--plant"),
        (["sweep", "linear-sim", "--set", "seeds=2", "--seeds", "3"], "--set seeds=2: --seeds"),
        (
            ["sweep", "linear-sim", "--set", "controllers=[lqr]", "--controllers", "mpc"],
            "--set controllers=[lqr]: --controllers sets the same key",
        ),
    ],
)
def test_a_set_and_an_option_of_the_same_key_is_exit_2(tmp_path, capsys, argv, expect):
    out = tmp_path / "o"
    assert main([*argv, "--out", str(out)]) == 2
    assert expect in _err(capsys)
    assert not out.exists()


def test_name_and_description_are_text_not_paths():
    s = load_scenario("linear-sim", ["description=see notes.csv", "name=try.toml"])
    assert s.name == "try.toml" and s.description == "see notes.csv"


def test_the_order_of_the_settings_does_not_change_which_error_is_told():
    from testbed.errors import BadInput

    control, profile = "speed.control=pi", "speed.profile=[[0, 20], [10, 22]]"
    messages = []
    for settings in ([control, profile], [profile, control]):
        with pytest.raises(BadInput) as caught:
            load_scenario("platoon-sine", settings)
        messages.append(str(caught.value))
    # The whole document's error (a platoon's leader drives on board), named by its key's --set.
    assert messages[0] == messages[1]
    assert messages[0].startswith(f"--set {control}: speed.control:"), messages[0]
