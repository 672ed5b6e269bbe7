"""The code the documentation shows runs as shown."""

from __future__ import annotations

import contextlib
import io
import math
import re
from pathlib import Path

import pytest

from testbed.contracts import check_controller
from testbed.sim.sweep import run_sweep

ROOT = Path(__file__).resolve().parents[1]


def _python_blocks(doc: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", doc.read_text(), re.S)


def test_the_readmes_closed_loop_example_runs_and_tracks():
    (block,) = _python_blocks(ROOT / "README.md")
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(block, "README.md", "exec"), {"__name__": "readme"})
    mean_abs_y, diverged = out.getvalue().split()
    assert math.isfinite(float(mean_abs_y)) and 0 < float(mean_abs_y) < 0.5
    assert diverged == "False"


def _example(name: str, tmp_path: Path) -> Path:
    """The guide's example file ``name``: the python block whose first line is ``# name``."""
    (block,) = [
        b for b in _python_blocks(ROOT / "docs/extending.md") if b.startswith(f"# {name}\n")
    ]
    module = tmp_path / name
    module.write_text(block)
    return module


@pytest.mark.parametrize(
    ("name", "cls"), [("preview_pd.py", "PreviewPD"), ("pure_pursuit.py", "PurePursuit")]
)
def test_the_extending_guides_controllers_pass_the_contract_checks(tmp_path, name, cls):
    module = _example(name, tmp_path)
    report = check_controller(f"{module}:{cls}", duration=4.0)
    assert report.ok, report
    assert "tracks" in str(report)


def test_the_extending_guides_pd_tracks_paper_sim_no_worse_than_mpc(tmp_path):
    """The guide's claim: 10 seeds, none diverged, median mean |y_L| at most mpc's."""
    module = _example("preview_pd.py", tmp_path)
    summary = run_sweep(
        ["paper-sim"],
        [f"{module}:PreviewPD", "mpc"],
        10,
        tmp_path / "sweep",
        workers=1,
        progress=False,
    )
    by = summary.groupby("controller")
    assert not by.get_group("PreviewPD")["diverged"].any()
    pd_median = by.get_group("PreviewPD")["mean_abs_y_L"].median()
    assert pd_median <= by.get_group("mpc")["mean_abs_y_L"].median()
    assert pd_median < 0.2  # the guide says 0.119 m


def _toml_block(doc: Path, first_line: str) -> str:
    (block,) = [
        b
        for b in re.findall(r"```toml\n(.*?)```", doc.read_text(), re.S)
        if b.startswith(f"{first_line}\n")
    ]
    return block


def test_the_extending_guides_delay_model_is_used_like_a_builtin(tmp_path, capsys):
    """``spikes.py`` by file reference: its bounds told, --grid on its fields, network stats."""
    import tomllib

    import tomli_w

    from testbed.cli import main
    from testbed.config import load_scenario
    from testbed.sim.grid import expand_grid

    _example("spikes.py", tmp_path)
    guide = ROOT / "docs/extending.md"
    uplink = tomllib.loads(_toml_block(guide, "# wifi uplink"))["network"]["uplink"]
    doc = tomllib.loads((ROOT / "testbed/config/scenarios/linear-sim.toml").read_text())
    doc["name"] = "wifi"
    doc["network"]["uplink"] = uplink
    doc["controller"].pop("output_bounds")
    path = tmp_path / "wifi.toml"
    path.write_text(tomli_w.dumps(doc))
    s = load_scenario(path)
    told = s.controller.output_bounds
    assert (told.low, told.high) == (1, 3)  # the guide: told [1, 3]
    points = expand_grid(path, ["network.uplink.delay.p=0.05,0.2"])
    assert [p.scenario.network.uplink.delay.p for p in points] == [0.05, 0.2]
    assert main(["network", "stats", str(path), "--out", str(tmp_path / "stats")]) == 0
    rows = {line.split()[0]: line.split()[1:] for line in capsys.readouterr().out.splitlines()}
    text = guide.read_text()
    for key in ("mean", "p50", "p95", "p99"):
        assert f"{rows[key][0]} ms" in text, (key, rows[key])  # the figures the guide quotes
    # In whole steps the same file gives an exact channel (integer steps, no time axis).
    doc["network"]["uplink"]["delay"] = {"kind": "spikes.py:Spikes", "unit": "steps", "base": 1,
                                         "extra": 2}  # fmt: skip
    path.write_text(tomli_w.dumps(doc))
    steps = load_scenario(path).network.uplink
    assert steps.delay.exact and not steps.timed


def _linear_sim_with(where: Path, name: str, table: str, block: str) -> Path:
    """A copy of linear-sim with one table's keys from the guide's toml block ``block``."""
    import tomllib

    import tomli_w

    doc = tomllib.loads((ROOT / "testbed/config/scenarios/linear-sim.toml").read_text())
    doc["name"] = name
    doc[table].update(tomllib.loads(_toml_block(ROOT / "docs/extending.md", block))[table])
    path = where / f"{name}.toml"
    path.write_text(tomli_w.dumps(doc))
    return path


def _run_proposed(scenario: Path, out: Path) -> dict:
    import json

    from testbed.cli import main

    assert main(["run", str(scenario), "-c", "proposed", "--no-rerun", "--out", str(out)]) == 0
    return json.loads((out / "metrics.json").read_text())


def test_the_guides_road_function_is_the_road_of_the_run(tmp_path):
    _example("weave.py", tmp_path)
    from testbed.config import load_scenario
    from testbed.sim import build

    path = _linear_sim_with(tmp_path, "weave", "road", "# weave road")
    s = load_scenario(path)
    assert s.road.path == f"{tmp_path / 'weave.py'}:weave"  # made absolute from the file
    road = build.road(build.check(s))
    assert road.name == "weave" and road.markings == "follow"
    assert road.length >= 200.0
    i = round(50.0 / 0.05)  # half a weave after the 20 m straight: the full metre left
    assert road.x[i] == pytest.approx(50.0) and road.y[i] == pytest.approx(1.0)
    m = _run_proposed(path, tmp_path / "run")
    assert m["status"] == "ok" and not m["diverged"] and m["n_steps"] == 400
    assert m["mean_abs_y_L"] < 0.15


def test_the_guides_plant_runs_through_testbed_run_to_the_end(tmp_path):
    """The kinematic single-track vehicle: the 20 s of linear-sim, tracked like the linear one."""
    _example("bicycle.py", tmp_path)
    from testbed.config import load_scenario
    from testbed.plant.plants import PlantSetup
    from testbed.sim import build

    path = _linear_sim_with(tmp_path, "bike", "plant", "# bicycle plant")
    s = build.check(load_scenario(path))
    setup = build.plant_setup(s)
    assert isinstance(setup, PlantSetup) and setup.speed == 5.0 and setup.control_period == 0.05
    assert type(build.plant(s)).__name__ == "KinematicBicycle"
    m = _run_proposed(path, tmp_path / "run")
    assert m["status"] == "ok" and not m["diverged"] and m["n_steps"] == 400
    assert m["plant"] == f"{tmp_path / 'bicycle.py'}:KinematicBicycle"
    linear = _run_proposed(ROOT / "testbed/config/scenarios/linear-sim.toml", tmp_path / "linear")
    # No tyre slip against the paper's linear tyres: at 5 m/s the two track alike.
    assert m["mean_abs_y_L"] == pytest.approx(linear["mean_abs_y_L"], rel=0.2)
    # The run's scenario.toml names the plant by its absolute file: it loads again.
    again = load_scenario(tmp_path / "run" / "scenario.toml")
    assert again.plant.kind == s.plant.kind
