"""A platoon run's recording.rrd, read back: entities, colours, values, the blueprint.

A MuJoCo platoon (5 s of ``platoon-suv``) and a point-mass one (10 s of
``platoon-sine``), both through ``testbed run``.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from rerun.chunk import RrdReader

from testbed.cli import main
from testbed.config.io import SCENARIOS_DIR
from testbed.review.fleet_recording import car_label
from testbed.review.identities import identity_color
from testbed.review.platoon_recording import (
    D_VIEW,
    E_VIEW,
    LEADER_COLOR,
    vehicle_color,
    vehicle_name,
    write_platoon_recording,
)
from testbed.review.recording import (
    read_blueprint_views,
    read_recording_summary,
    read_series_colors,
    read_series_names,
)

ROOT = Path(__file__).resolve().parents[1]
SUV = SCENARIOS_DIR / "platoon-suv.toml"
SINE = SCENARIOS_DIR / "platoon-sine.toml"
N = 5  # the leader and four followers


@pytest.fixture(scope="module")
def suv(tmp_path_factory):
    out = tmp_path_factory.mktemp("suv") / "run"
    assert main(["run", str(SUV), "--out", str(out), "--set", "duration=5"]) == 0
    return out


@pytest.fixture(scope="module")
def sine(tmp_path_factory):
    out = tmp_path_factory.mktemp("sine") / "run"
    assert main(["run", str(SINE), "--out", str(out), "--set", "duration=10"]) == 0
    return out


def _table(out: Path) -> pd.DataFrame:
    return pd.read_csv(out / "platoon.csv")


def _scalars(file: Path, entity: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(steps, sim_time [s], values) of an entity's Scalars rows, in step order."""
    steps, times, values = [], [], []
    for chunk in RrdReader(file).stream().to_chunks():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        steps += batch.column("step").to_pylist()
        times += [t.total_seconds() for t in batch.column("sim_time").to_pylist()]
        values += [v[0] for v in batch.column("Scalars:scalars").to_pylist()]
    order = np.argsort(steps, kind="stable")
    return (np.asarray(steps)[order], np.asarray(times)[order],
            np.asarray(values, dtype=float)[order])  # fmt: skip


def _panel(file: Path) -> str:
    for chunk in RrdReader(file).stream().to_chunks():
        if chunk.entity_path == "/platoon/info":
            return chunk.to_record_batch().column("TextDocument:text").to_pylist()[-1][0]
    raise AssertionError("no /platoon/info")


@pytest.mark.parametrize("which", ["suv", "sine"])
def test_the_series_are_platoon_csv(which, request):
    out = request.getfixturevalue(which)
    rrd = out / "recording.rrd"
    m = json.loads((out / "metrics.json").read_text())
    assert m["recording"] == "written"
    table = _table(out)
    scenario_h, r = m["time_gap"], 2.0  # r: the examples' standstill gap (the default)
    n = m["n_steps"]
    for i in range(N):
        g = table[table["vehicle"] == i].sort_values("time")
        v = car_label(i)
        steps, times, values = _scalars(rrd, f"/platoon/speed/{v}")
        assert list(steps) == list(range(n))
        np.testing.assert_allclose(times, g["time"].to_numpy(), rtol=0, atol=1e-9)
        np.testing.assert_array_equal(values, g["v"].to_numpy())
        np.testing.assert_array_equal(_scalars(rrd, f"/platoon/accel/{v}")[2], g["u_applied"])
        for leaf, column in (("u_cmd", "u_cmd"), ("u_applied", "u_applied"), ("a", "a")):
            np.testing.assert_array_equal(_scalars(rrd, f"/vehicles/{v}/accel/{leaf}")[2],
                                          g[column].to_numpy())  # fmt: skip
        for d in ("d_O", "d_I"):
            col = g[d].to_numpy()
            steps, _, values = _scalars(rrd, f"/vehicles/{v}/delays/{d}")
            np.testing.assert_array_equal(steps, np.flatnonzero(col >= 0))
            np.testing.assert_array_equal(values, col[col >= 0])
        if i == 0:
            assert f"/platoon/gap_error/{v}" not in read_recording_summary(rrd)
            assert not np.any(g["d_I"].to_numpy() >= 0)  # the leader drives on board
            continue
        gap, speed = g["gap"].to_numpy(), g["v"].to_numpy()
        np.testing.assert_array_equal(_scalars(rrd, f"/vehicles/{v}/gap/gap")[2], gap)
        np.testing.assert_allclose(_scalars(rrd, f"/vehicles/{v}/gap/reference")[2],
                                   r + scenario_h * speed, rtol=1e-12)  # fmt: skip
        e = _scalars(rrd, f"/platoon/gap_error/{v}")[2]
        np.testing.assert_allclose(e, gap - r - scenario_h * speed, rtol=0, atol=1e-12)
        assert np.max(np.abs(e)) > 1e-3  # the leader's sine reaches every follower
    if which == "suv":
        for i in range(N):
            g = table[table["vehicle"] == i].sort_values("time")
            y = _scalars(rrd, f"/platoon/y_L/{car_label(i)}")[2]
            np.testing.assert_array_equal(y, g["y_L"].to_numpy())


@pytest.mark.parametrize("which", ["suv", "sine"])
def test_one_colour_and_one_name_per_vehicle(which, request):
    rrd = request.getfixturevalue(which) / "recording.rrd"
    colours, names = read_series_colors(rrd), read_series_names(rrd)
    assert vehicle_color(0) == LEADER_COLOR
    assert [vehicle_color(i) for i in range(1, N)] == [identity_color(k) for k in range(N - 1)]
    assert len({vehicle_color(i) for i in range(N)}) == N
    for i in range(N):
        v = car_label(i)
        groups = ["speed", "accel", "d_O"] + (["gap_error", "d_I"] if i else [])
        if which == "suv":
            groups.append("y_L")
        for group in groups:
            entity = f"platoon/{group}/{v}"
            assert colours[entity] == vehicle_color(i), entity
            assert names[entity][0].startswith(vehicle_name(i)), entity
    assert names["platoon/speed/v0"] == ["v0 leader"]
    assert names["platoon/gap_error/v3"][0].startswith("v3 follower 3, ‖e‖₂ ratio ")
    # Per vehicle the meanings' colours: the commanded, applied and true accelerations apart.
    from testbed.review.palette import MEANINGS

    assert colours["vehicles/v2/accel/u_cmd"] == MEANINGS["command"]
    assert colours["vehicles/v2/accel/u_applied"] == MEANINGS["applied"]
    assert colours["vehicles/v2/gap/reference"] == MEANINGS["reference"]
    if which == "suv":  # the cars, their footprints and trails in the same colours
        rows = read_recording_summary(rrd)
        for i in range(N):
            assert rows[f"/world/cars/{car_label(i)}/car/chassis"] == 100
            assert rows[f"/map/cars/{car_label(i)}/car"] == 100
        for chunk in RrdReader(rrd).stream().to_chunks():
            if chunk.is_static and chunk.entity_path.endswith("/trajectory"):
                packed = int(chunk.to_record_batch().column("Points3D:colors").to_pylist()[-1][0])
                rgb = ((packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255)
                i = int(chunk.entity_path.split("/")[3][1:])
                assert rgb == vehicle_color(i)


def test_the_suv_platoons_world_and_blueprint(suv):
    rrd = suv / "recording.rrd"
    rows = read_recording_summary(rrd)
    table = _table(suv)
    assert "/world/road/surface" in rows and "/world/reference" in rows
    for i in range(N):
        v = car_label(i)
        for part in ("car/chassis", "trajectory", "tag"):
            assert rows[f"/world/cars/{v}/{part}"] == 100, part
        assert rows[f"/map/cars/{v}/path"] == 1
    assert not [e for e in rows if "/ghost/" in e or e.startswith("/formation")]
    # The car stands where platoon.csv says (the chassis at its CG).
    g = table[table["vehicle"] == 2].sort_values("time")
    for chunk in RrdReader(rrd).stream().to_chunks():
        if chunk.entity_path == "/world/cars/v2/car/chassis" and not chunk.is_static:
            batch = chunk.to_record_batch()
            xyz = np.array(batch.column("Transform3D:translation").to_pylist()).reshape(-1, 3)
            steps = np.array(batch.column("step").to_pylist())
            np.testing.assert_allclose(xyz[:, 0], g["world_x"].to_numpy()[steps], atol=1e-5)
            np.testing.assert_allclose(xyz[:, 1], g["world_y"].to_numpy()[steps], atol=1e-5)
    views = read_blueprint_views(rrd)
    assert views["World"]["kind"] == "3D"
    assert views["World"]["eye"] == "/world/cars/v2/car/chassis/boxes"  # the middle car
    assert views["Top-down [m]"]["kind"] == "2D"
    assert views["Platoon"]["kind"] == "TextDocument"
    assert views[E_VIEW]["contents"] == ["platoon/gap_error/zero"] + [
        f"platoon/gap_error/v{i}" for i in range(1, N)
    ]
    assert "Lane keeping" not in views and "y_L, lane keeping [m]" in views
    plots = {k: w for k, w in views.items() if k != "panels" and w["kind"] == "TimeSeries"}
    # The overview (4), each follower's gaps (4), each vehicle's commands and delays (5 + 5),
    # the lane keeping (1).
    assert len(plots) == 4 + 4 + 5 + 5 + 1
    for name, w in plots.items():
        assert w["time_link"] == "LinkToGlobal", name
        assert w["time_range"]["end"] == pytest.approx(4.95e9), name  # ns on sim_time
        lo, hi = w["y_range"]
        assert lo < hi, name
    assert views[D_VIEW]["legend_visible"] is False
    assert views[E_VIEW]["legend_visible"] is True
    # One y range for every follower's gap plot (the amplitudes compare at a glance).
    assert len({w["y_range"] for k, w in plots.items() if ": gap d_" in k}) == 1
    assert views["panels"]["timeline"] == "sim_time"


def test_the_panel_says_whether_the_platoon_is_string_stable(suv, sine):
    for out, plant in (
        (suv, "MuJoCo, cs55 SUVs (L = 4.5 m), lane keeping on board"),
        (sine, "point masses (L = 4 m"),
    ):
        m = json.loads((out / "metrics.json").read_text())
        text = _panel(out / "recording.rrd")
        assert plant in text
        assert f"h = **{m['time_gap']:g} s**" in text and "gap source **cloud**" in text
        worst = m["worst_amplification"]
        assert f"**{worst:.4f}**" in text
        assert ("**not string stable**" if worst > 1 else "**string stable**") in text
        assert f"min gap **{m['min_gap']:.3f} m**" in text and "collisions **0**" in text
        for j, a in enumerate(m["amplification"][1:], start=2):
            assert f"| v{j} follower {j} | {m['gap_error_norm'][j - 1]:.4f} | {a:.4f}" in text


def test_the_point_mass_formation_strip(sine):
    rrd = sine / "recording.rrd"
    rows = read_recording_summary(rrd)
    assert rows["/formation/cars"] == rows["/formation/reference"] == 200
    assert not [e for e in rows if e.startswith(("/world", "/map"))]
    table = _table(sine)
    x = table.pivot(index="time", columns="vehicle", values="x").to_numpy()
    for chunk in RrdReader(rrd).stream().to_chunks():
        if chunk.entity_path == "/formation/cars" and not chunk.is_static:
            batch = chunk.to_record_batch()
            steps = np.array(batch.column("step").to_pylist())
            centers = np.array(batch.column("Boxes2D:centers").to_pylist())
            # Each box's front bumper (centre + L/2) at x_i − x_0.
            np.testing.assert_allclose(centers[:, :, 0] + 2.0, (x - x[:, :1])[steps], atol=1e-4)
    views = read_blueprint_views(rrd)
    formation = next(w for k, w in views.items() if k.startswith("Formation"))
    assert formation["kind"] == "2D" and formation["contents"] == ["formation/**"]
    assert "World" not in views and "Lane keeping" not in views


def test_a_collision_is_an_event(tmp_path):
    out = tmp_path / "crash"
    delay = "{kind='constant',low=6,unit='steps'}"
    sets = ["platoon.time_gap=0.2", "platoon.standstill=0.5", "platoon.sine_amplitude=5",
            f"network.uplink.delay={delay}", f"network.downlink.delay={delay}",
            "duration=30"]  # fmt: skip
    args = [x for s in sets for x in ("--set", s)]
    assert main(["run", str(SINE), "--out", str(out), *args]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["collisions"] == 1
    rrd = out / "recording.rrd"
    texts, steps = [], []
    for chunk in RrdReader(rrd).stream().to_chunks():
        if chunk.entity_path == "/events":
            batch = chunk.to_record_batch()
            texts += [t[0] for t in batch.column("TextLog:text").to_pylist()]
            steps += batch.column("step").to_pylist()
    (event,) = [e for e in m["events"] if e["kind"] == "collision"]
    a, b = event["vehicles"]
    assert texts == [f"collision: v{a} and v{b} touched at t = {event['t']:.2f} s"]
    assert steps == [min(event["step"], m["n_steps"] - 1)]
    assert "Events" in read_blueprint_views(rrd)
    assert "touched at t = " in _panel(rrd) and "collisions **1**" in _panel(rrd)


def test_no_rerun_and_the_run_directory_as_source(sine, tmp_path):
    out = tmp_path / "bare"
    assert main(["run", str(SINE), "--out", str(out), "--set", "duration=2", "--no-rerun"]) == 0
    assert not (out / "recording.rrd").exists()
    assert json.loads((out / "metrics.json").read_text())["recording"] == "skipped: --no-rerun"
    # The same recording from the run directory's files (the values as platoon.csv holds them).
    again = write_platoon_recording(sine, tmp_path / "again.rrd")
    assert read_recording_summary(again) == read_recording_summary(sine / "recording.rrd")
    first = _scalars(sine / "recording.rrd", "/platoon/gap_error/v4")[2]
    np.testing.assert_array_equal(_scalars(again, "/platoon/gap_error/v4")[2], first)
    with pytest.raises(ValueError, match="not a platoon's run directory"):
        write_platoon_recording(tmp_path, tmp_path / "x.rrd")
    # testbed view opens the run directory's recording.
    from testbed.cli.view import recording_of

    assert recording_of(sine) == sine / "recording.rrd"


def test_a_sweep_of_platoons_writes_no_recording(tmp_path):
    out = tmp_path / "sweep"
    code = main(["sweep", str(SINE), "--seeds", "1", "--out", str(out), "--set", "duration=2"])
    assert code == 0
    assert list(out.rglob("platoon.csv")) and not list(out.rglob("recording.rrd"))


def test_the_recording_imports_no_mujoco(suv, tmp_path):
    code = (
        "import sys\n"
        "from testbed.review.platoon_recording import write_platoon_recording\n"
        f"write_platoon_recording({str(suv)!r}, {str(tmp_path / 'r.rrd')!r})\n"
        "print('mujoco' in sys.modules, 'testbed.plant.suv' in sys.modules, "
        "'testbed.sim.platoon_mujoco' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False False False"
    assert read_recording_summary(tmp_path / "r.rrd")["/world/cars/v0/car/chassis"] == 100


def test_run_says_where_the_recording_is_and_spawn_needs_a_display(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    out = tmp_path / "r"
    assert main(["run", str(SINE), "--out", str(out), "--set", "duration=1", "--spawn"]) == 0
    said = capsys.readouterr()
    assert f"recording: {out / 'recording.rrd'}" in said.out
    assert f"open the recording with: testbed view {out}" in said.out
    assert "no display" in said.err


def test_a_platoon_steered_from_the_cloud(tmp_path):
    out = tmp_path / "cloud"
    sets = ["--set", "duration=2", "--set", "platoon.steering=lqr"]
    assert main(["run", str(SUV), "--out", str(out), *sets]) == 0
    rrd = out / "recording.rrd"
    assert "steered from the cloud by **lqr**" in _panel(rrd)
    # The leader's steering comes down its downlink too: its d^I is recorded.
    g = _table(out).query("vehicle == 0")
    steps, _, values = _scalars(rrd, "/platoon/d_I/v0")
    np.testing.assert_array_equal(values, g["d_I"].to_numpy()[steps])
    assert len(steps) > 30
