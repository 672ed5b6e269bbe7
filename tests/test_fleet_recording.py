"""A fleet run's recording.rrd: every car, the fleet panel, the per-vehicle plots, read back."""

import json

import numpy as np
import pandas as pd
import pytest
from rerun.chunk import RrdReader

from testbed.cli import main
from testbed.review.fleet_recording import car_label, worst_vehicle, write_fleet_recording
from testbed.review.identities import identity_color
from testbed.review.recording import (
    read_blueprint_views,
    read_recording_summary,
    read_series_colors,
)

FLEET_TOML = """
name = "fleet-rec"
duration = 3.0
controllers = ["proposed"]
[plant]
kind = "linear"
[network.uplink]
delay = { kind = "uniform", low = 1, high = 3 }
rule = "freshest"
[network.downlink]
delay = 1
rule = "freshest"
[fleet]
size = 5
spacing = 15.0
[fleet.cell.uplink]
rate = 2e6
limit_packets = 50
background = { kind = "poisson", rate = 2e5 }
[fleet.server]
cores = 1
policy = "fifo"
compute = { kind = "constant", value = 0.004 }
[[fleet.vehicle]]
index = 3
offset = 2.0
"""
N, STEPS = 5, 60  # 3 s at 0.05 s


def _panel(file):
    for chunk in RrdReader(file).stream().to_chunks():
        if chunk.entity_path == "/fleet/info":
            batch = chunk.to_record_batch()
            return batch.column("TextDocument:text").to_pylist()[-1][0]
    raise AssertionError("no /fleet/info")


@pytest.fixture(scope="module")
def fleet_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("fleet-rec")
    path = root / "fleet.toml"
    path.write_text(FLEET_TOML)
    out = root / "run"
    assert main(["run", str(path), "--out", str(out), "--seed", "1"]) == 0
    return root, path, out


def test_a_fleet_run_writes_one_recording_with_every_car(fleet_run):
    _, _, out = fleet_run
    m = json.loads((out / "metrics.json").read_text())
    assert m["recording"] == "written"
    rows = read_recording_summary(out / "recording.rrd")
    for i in range(N):
        v = car_label(i)
        # Each car's SUV body posed at every step, its map footprint, trail and y_L plot.
        assert rows[f"/world/cars/{v}/car/chassis"] == STEPS
        assert rows[f"/world/cars/{v}/trajectory"] == STEPS
        assert rows[f"/world/cars/{v}/tag"] == STEPS
        assert rows[f"/map/cars/{v}/car"] == STEPS
        assert rows[f"/map/cars/{v}/path"] == 1
        assert rows[f"/fleet/y_L/{v}"] == STEPS
    # Ghosts are off for a fleet; no single-car entities.
    assert not [e for e in rows if "/ghost/" in e]
    assert not [e for e in rows if e.startswith(("/world/car/", "/map/car/", "/states/"))]
    assert "/map/car" not in rows
    # The delays over the fleet: the largest and the median at every step with a sample.
    d_o = [pd.read_csv(out / "vehicles" / str(i) / "timeseries.csv")["d_O"] for i in range(N)]
    sampled = int(np.any(np.column_stack(d_o) >= 0, axis=1).sum())
    assert rows["/fleet/d_O/max"] == rows["/fleet/d_O/median"] == sampled > STEPS - 5
    assert rows["/fleet/d_I/max"] == rows["/fleet/d_I/median"] > STEPS - 5
    worst = worst_vehicle(
        [json.loads((out / "vehicles" / str(i) / "metrics.json").read_text()) for i in range(N)]
    )
    assert worst == 3  # the one started 2 m off its path
    assert f"/fleet/d_O/{car_label(worst)}" in rows
    # Identity colours in order, cycling past four.
    colours = read_series_colors(out / "recording.rrd")
    for i in range(N):
        assert colours[f"fleet/y_L/{car_label(i)}"] == identity_color(i)
    assert colours["fleet/y_L/v4"] == colours["fleet/y_L/v0"]
    # The World view follows the fleet-worst car; the panel, the plots are in the blueprint.
    views = read_blueprint_views(out / "recording.rrd")
    assert views["World"]["eye"] == "/world/cars/v3/car/chassis/boxes"
    assert views["Fleet"]["kind"] == "TextDocument"
    assert {"d^O over the fleet, uplink [steps]", "d^I over the fleet, downlink [steps]"} <= set(
        views
    )
    text = _panel(out / "recording.rrd")
    assert "fleet of 5" in text
    cell = m["cell"]["uplink"]
    assert f"utilisation **{cell['utilisation']:.3f}**" in text
    assert f"late commands **{m['server']['late_commands']}** of {m['server']['jobs']}" in text
    assert "collisions **0**" in text
    assert f"**{car_label(worst)}**" in text
    worst_mean = m["vehicles"]["mean_abs_y_L"]["worst"]
    assert f"| mean \\|y_L\\| [m] | {worst_mean:.4f} |" in text


def test_no_rerun_writes_no_fleet_recording(fleet_run):
    root, path, _ = fleet_run
    out = root / "bare"
    assert main(["run", str(path), "--out", str(out), "--no-rerun"]) == 0
    assert not (out / "recording.rrd").exists()
    assert json.loads((out / "metrics.json").read_text())["recording"] == "skipped: --no-rerun"


def test_ghosts_on_request_and_a_fleet_of_one(tmp_path):
    from testbed.config import load_scenario
    from testbed.sim.fleet import run_fleet

    path = tmp_path / "fleet.toml"
    path.write_text(FLEET_TOML.replace("size = 5", "size = 2").replace("index = 3", "index = 1"))
    result = run_fleet(load_scenario(path), seed=0)
    write_fleet_recording(result, tmp_path / "g.rrd", ghosts=True)
    rows = read_recording_summary(tmp_path / "g.rrd")
    for v in ("v0", "v1"):
        assert rows[f"/world/cars/{v}/ghost/delayed"] > 0
        assert rows[f"/map/cars/{v}/ghost/predicted"] > 0
    one = tmp_path / "one.toml"
    one.write_text(FLEET_TOML.replace("size = 5", "size = 1").split("[[fleet.vehicle]]")[0])
    result = run_fleet(load_scenario(one), seed=0)
    write_fleet_recording(result, tmp_path / "one.rrd")
    rows = read_recording_summary(tmp_path / "one.rrd")
    assert rows["/world/cars/v0/car/chassis"] == STEPS
    assert read_series_colors(tmp_path / "one.rrd")["fleet/y_L/v0"] == identity_color(0)
    y = result.logs[0].frame["y_L"].to_numpy()
    assert np.all(np.isfinite(y))


def _scalars(file, entity):
    """Entity → (steps, values) of its Scalars rows, read back from the file."""
    steps, values = [], []
    for chunk in RrdReader(file).stream().to_chunks():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        steps += batch.column("step").to_pylist()
        values += [v[0] for v in batch.column("Scalars:scalars").to_pylist()]
    order = np.argsort(steps, kind="stable")
    return np.asarray(steps)[order], np.asarray(values, dtype=float)[order]


@pytest.mark.parametrize("chosen", [1, 3])
def test_a_chosen_cars_own_series_are_its_timeseries(fleet_run, chosen):
    _, _, out = fleet_run
    rrd = out / "recording.rrd"
    ts = pd.read_csv(out / "vehicles" / str(chosen) / "timeseries.csv")
    v = car_label(chosen)
    for s in ("y_L", "psi_L"):
        steps, values = _scalars(rrd, f"/vehicles/{v}/states/{s}/actual")
        assert list(steps) == list(range(STEPS))
        np.testing.assert_array_equal(values, ts[s].to_numpy())
        # The delayed measurement: the one behind the command applied at each step.
        steps, values = _scalars(rrd, f"/vehicles/{v}/states/{s}/delayed")
        stamp = ts["cmd_stamp"].to_numpy()
        used = np.flatnonzero(stamp >= 0)
        meas = ts[f"meas_{s}"].to_numpy()[stamp[used]]
        used, meas = used[np.isfinite(meas)], meas[np.isfinite(meas)]  # none before the first
        assert len(used) > STEPS - 10
        np.testing.assert_array_equal(steps, used)
        np.testing.assert_array_equal(values, meas)
        # The prediction, at the step its command was applied.
        steps, values = _scalars(rrd, f"/vehicles/{v}/states/{s}/predicted")
        at = ts["cmd_applied_step"].to_numpy()
        reached = np.flatnonzero((at >= 0) & (at < STEPS))
        pred = ts[f"pred_{s}"].to_numpy()[reached]
        reached, pred = reached[np.isfinite(pred)], pred[np.isfinite(pred)]
        order = np.argsort(at[reached], kind="stable")
        assert len(reached) > STEPS // 2  # freshest: a newer command overtakes some
        np.testing.assert_array_equal(steps, at[reached][order])
        np.testing.assert_array_equal(values, pred[order])
    for d in ("d_O", "d_I"):
        steps, values = _scalars(rrd, f"/vehicles/{v}/delays/{d}/{d}")
        col = ts[d].to_numpy()
        np.testing.assert_array_equal(steps, np.flatnonzero(col >= 0))
        np.testing.assert_array_equal(values, col[col >= 0])
    # Every car has its own series; the one-vehicle tab shows the fleet-worst car's.
    rows = read_recording_summary(rrd)
    for i in range(N):
        assert rows[f"/vehicles/{car_label(i)}/states/y_L/actual"] == STEPS
    views = read_blueprint_views(rrd)
    one = {k: w for k, w in views.items() if k.startswith("v3: ")}
    assert len(one) == 4
    assert sorted(c for w in one.values() for c in w["contents"]) == [
        "vehicles/v3/delays/d_I/**",
        "vehicles/v3/delays/d_O/**",
        "vehicles/v3/states/psi_L/**",
        "vehicles/v3/states/y_L/**",
    ]
