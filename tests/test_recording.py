"""Rerun recordings: written from a real closed-loop run, read back from the .rrd file."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from controllers.base import ControllerSetup, DelayBounds, GainMatrices, LinearModelData
from controllers.registry import build_controller
from testbed.bench.recording import bench_write
from testbed.network.channel import ChannelConfig
from testbed.network.delays import Uniform
from testbed.params import load_gains, load_vehicle
from testbed.plant.base import InitialCondition, SensorNoise
from testbed.plant.lateral_model import STATE_NAMES_4, LateralModel
from testbed.plant.linear import LinearPlant
from testbed.plant.road import lane_change
from testbed.review.identities import identity_color
from testbed.review.palette import MEANINGS, VIEWER_BACKGROUND, contrast_ratio
from testbed.review.recording import (
    blueprint_layout,
    read_blueprint_contents,
    read_blueprint_views,
    read_recording_summary,
    read_series_colors,
    recording_id,
    spawn_viewer,
    write_recording,
)
from testbed.sim.loop import RunLog, run_closed_loop

N_STEPS = 100
PATH = lane_change()


def _run(
    n_states: int = 4,
    n_steps: int = N_STEPS,
    seed: int = 3,
    divergence_limit: float = 5.0,
    controller: str = "proposed",
    gain_scale: float = 1.0,
    delay: tuple[tuple[int, int], tuple[int, int]] = ((4, 7), (3, 5)),
) -> RunLog:
    vehicle = load_vehicle("hatchback" if n_states == 4 else "cs55")
    gains = load_gains("paper-sim" if n_states == 4 else "paper-field")
    model = LateralModel.from_params(vehicle.lateral, n_states=n_states)
    plant = LinearPlant(model, PATH, SensorNoise(), InitialCondition(1.0), vehicle.lateral.l_s)
    setup = ControllerSetup(
        LinearModelData.of(model),
        model.dt,
        DelayBounds(4, 7),
        DelayBounds(3, 5),
        GainMatrices(gains.K_lqr * gain_scale, gains.K, gains.L),
        state_names=STATE_NAMES_4[-n_states:],
    )
    ctrl = build_controller(controller, setup)
    return run_closed_loop(
        plant,
        ctrl,
        ChannelConfig(Uniform(*delay[0], unit="steps")),
        ChannelConfig(Uniform(*delay[1], unit="steps")),
        n_steps,
        seed=seed,
        divergence_limit=divergence_limit,
        meta={
            "scenario": "test-lane-change",
            "told_output_bounds": [4, 7],
            "told_input_bounds": [3, 5],
        },
    )


@pytest.fixture(scope="module")
def run4() -> RunLog:
    return _run()


@pytest.fixture(scope="module")
def rrd4(run4: RunLog, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("rec") / "recording.rrd"
    return write_recording(run4, PATH, out, load_vehicle("hatchback"))


def _temporal(file: Path, entity: str) -> dict[str, np.ndarray]:
    """The timelines and the first data column of an entity's temporal chunks."""
    parts: dict[str, list[np.ndarray]] = {}
    for chunk in RrdReader(file).stream().to_chunks():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        for field, column in zip(batch.schema, batch.columns, strict=True):
            kind = (field.metadata or {}).get(b"rerun:kind")
            if kind == b"index":
                values = column.cast(pa.int64()) if field.name == "sim_time" else column
                parts.setdefault(field.name, []).append(values.to_numpy())
            elif kind == b"data":
                # One instance per row: (n, 1, ...) → (n, ...).
                flat = np.asarray(column.to_pylist(), dtype=float)[:, 0]
                parts.setdefault(field.name.split(":")[-1], []).append(flat)
    out = {k: np.concatenate(v) for k, v in parts.items()}
    order = np.argsort(out["step"], kind="stable")
    return {k: v[order] for k, v in out.items()}


def _n_measured(df: pd.DataFrame) -> int:
    stamp = df.cmd_stamp.to_numpy()
    ok = stamp >= 0
    return int(np.count_nonzero(df.meas_stamp.to_numpy()[stamp[ok]] >= 0))


def _n_predicted(df: pd.DataFrame, state: str) -> int:
    return int(((df.cmd_applied_step >= 0) & df[f"pred_{state}"].notna()).sum())


def _content(file: Path) -> list[tuple[str, bool, pa.Table]]:
    """The recording's chunks without Rerun's time-based row and chunk ids."""
    items = []
    for chunk in RrdReader(file).stream().to_chunks():
        batch = chunk.to_record_batch()
        keep = [i for i, f in enumerate(batch.schema) if "RowId" not in f.name]
        table = pa.Table.from_batches([batch]).select(keep).replace_schema_metadata(None)
        items.append((chunk.entity_path, chunk.is_static, table))
    return sorted(items, key=lambda item: (item[0], item[1]))


def _logged(pattern: str, summary: dict[str, int]) -> bool:
    """Whether an entity (or, for ``path/**``, any entity under ``path``) is in the file."""
    if pattern.endswith("/**"):
        root = "/" + pattern[:-3]
        return any(e == root or e.startswith(root + "/") for e in summary)
    return f"/{pattern}" in summary


def test_every_entity_the_blueprint_shows_is_in_the_file(run4: RunLog, rrd4: Path) -> None:
    summary = read_recording_summary(rrd4)
    shown = read_blueprint_contents(rrd4)
    layout = blueprint_layout(run4)
    expected = {p for paths in layout.values() for p in paths}
    # The blueprint written into the file is the layout, and everything it shows was logged.
    assert set(shown) == expected
    missing = [p for p in shown if not _logged(p, summary)]
    assert not missing
    delays = {"Delays: d^O, uplink [steps]", "Delays: d^I, downlink [steps]"}
    assert {"World", "Run", "Steering [rad]", *delays} <= set(layout)
    assert "Events" not in layout  # nothing happened in this run
    # One view per state on each time line, with actual, delayed and predicted overlaid.
    for s in STATE_NAMES_4:
        kinds = ("actual", "delayed", "predicted")
        ref = [f"states/{s}/reference"] if s in ("y_L", "psi_L") else []
        assert ref + [f"states/{s}/{k}" for k in kinds] in layout.values()
        assert [*ref, f"states/{s}/actual", *(f"controller/{s}/{k}" for k in kinds[1:])] in (
            layout.values()
        )


def test_row_counts_follow_the_run(run4: RunLog, rrd4: Path) -> None:
    df = run4.frame
    n = len(df)
    assert n == N_STEPS
    summary = read_recording_summary(rrd4)
    for name in ("world/car/chassis", "world/car/wheel_fl", "world/trajectory", "steering/steer"):
        assert summary[f"/{name}"] == n
    for s in STATE_NAMES_4:
        assert summary[f"/states/{s}/actual"] == n
        # Actuator time: only steps whose command was computed from a measurement, and only
        # predictions whose command reached the actuator.
        assert summary[f"/states/{s}/delayed"] == _n_measured(df)
        assert summary[f"/states/{s}/predicted"] == _n_predicted(df, s)
        assert summary[f"/controller/{s}/delayed"] == int(np.count_nonzero(df.meas_stamp >= 0))
        assert summary[f"/controller/{s}/predicted"] == int(df[f"pred_{s}"].notna().sum())
    assert summary["/delays/d_O/d_O"] == int(np.count_nonzero(df.d_O >= 0))
    assert summary["/delays/d_I/d_I"] == int(np.count_nonzero(df.d_I >= 0))
    for static in ("world/reference", "world/road/edges", "world/road/lanes", "world/road/surface"):
        assert summary[f"/{static}"] == 1


def test_states_are_aligned_on_the_actuator_time_line(run4: RunLog, rrd4: Path) -> None:
    df = run4.frame
    pred = _temporal(rrd4, "/states/y_L/predicted")
    # The prediction made at step k is drawn at the step its command reached the actuator.
    made = np.flatnonzero((df.cmd_applied_step.to_numpy() >= 0) & df.pred_y_L.notna().to_numpy())
    applied_at = df.cmd_applied_step.to_numpy()[made]
    np.testing.assert_array_equal(pred["step"], np.sort(applied_at))
    np.testing.assert_array_equal(
        pred["scalars"], df.pred_y_L.to_numpy()[made][np.argsort(applied_at)]
    )
    # The measurement drawn at step j is the one behind the command applied at j.
    meas = _temporal(rrd4, "/states/psi_L/delayed")
    j = meas["step"]
    assert len(j) == _n_measured(df) > 0
    stamps = df.cmd_stamp.to_numpy()[j]
    np.testing.assert_array_equal(meas["scalars"], df.meas_psi_L.to_numpy()[stamps])
    # On that time line the delayed measurement lags: its stamp is d_I + d_O steps back.
    assert np.all(j - stamps >= 3)
    # sim_time is the step's time in nanoseconds.
    np.testing.assert_allclose(meas["sim_time"] * 1e-9, df.time.to_numpy()[j], atol=1e-9)


def _static(file: Path, entity: str) -> pa.RecordBatch:
    return next(
        c.to_record_batch()
        for c in RrdReader(file).stream().to_chunks()
        if c.entity_path == entity and c.is_static
    )


def _yaw(q: np.ndarray) -> np.ndarray:
    """Yaw of x-y-z-w quaternions (n, 4)."""
    x, y, z, w = q.T
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Vectors (n, 3) rotated by x-y-z-w quaternions (n, 4)."""
    u, w = q[:, :3], q[:, 3:]
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def test_car_is_the_mujoco_suv_posed_every_step(run4: RunLog, rrd4: Path) -> None:
    import mujoco

    from testbed.plant.suv import build_model

    vehicle = load_vehicle("hatchback")
    model = build_model(vehicle)
    chassis = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "chassis")
    visual = [
        g
        for g in range(model.ngeom)
        if model.geom_bodyid[g] == chassis
        and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
        and model.geom_group[g] == 2  # the visual geoms (group 3 is the collision hull)
    ]
    # The chassis's boxes are the model's own visual geoms, at their poses in the body.
    batch = _static(rrd4, "/world/car/chassis/boxes")
    half = np.asarray(batch.column("Boxes3D:half_sizes").to_pylist()[0])
    centers = np.asarray(batch.column("Boxes3D:centers").to_pylist()[0])
    np.testing.assert_allclose(half, model.geom_size[visual], rtol=1e-6)
    np.testing.assert_allclose(centers, model.geom_pos[visual], atol=1e-6)
    df = run4.frame
    pose = _temporal(rrd4, "/world/car/chassis")
    assert len(pose["step"]) == len(df)
    np.testing.assert_allclose(pose["translation"][:, :2], df[["pos_x", "pos_y"]], rtol=1e-6)
    np.testing.assert_allclose(pose["translation"][:, 2], vehicle.body.cg_height, rtol=1e-6)
    np.testing.assert_allclose(np.unwrap(_yaw(pose["quaternion"])), np.unwrap(df.yaw), atol=1e-6)
    # Every geom's world pose at every step: the chassis's pose applied to the geom's.
    world = pose["translation"][:, None, :] + np.stack(
        [_rotate(pose["quaternion"], np.broadcast_to(c, (len(df), 3))) for c in centers], axis=1
    )
    data = mujoco.MjData(model)
    from testbed.review.car import car_joints

    joints = car_joints(
        vehicle, df[["pos_x", "pos_y"]].to_numpy(), df.yaw.to_numpy(), df.r.to_numpy(),
        df.steer.to_numpy(), run4.meta["dt"], model,
    )  # fmt: skip
    for k in (0, len(df) // 2, len(df) - 1):
        data.qpos[:] = joints.qpos[k]
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(world[k], data.geom_xpos[visual], atol=1e-5)
    # The wheels stay on the ground, the body rolls with the lateral acceleration, and the
    # front wheels steer by the logged road-wheel angle.
    for c in ("fl", "fr", "rl", "rr"):
        wheel = _temporal(rrd4, f"/world/car/wheel_{c}")
        np.testing.assert_allclose(wheel["translation"][:, 2], vehicle.body.wheel_radius, atol=1e-3)
    fl = _temporal(rrd4, "/world/car/wheel_fl")["quaternion"]
    fr = _temporal(rrd4, "/world/car/wheel_fr")["quaternion"]

    def heading(q: np.ndarray) -> np.ndarray:
        # The axle (the wheel's y axis) does not turn with the spin.
        axle = _rotate(q, np.broadcast_to([0.0, 1.0, 0.0], (len(q), 3)))
        return np.unwrap(np.arctan2(-axle[:, 0], axle[:, 1]))

    steer = (heading(fl) + heading(fr)) / 2 - np.unwrap(df.yaw.to_numpy())
    busy = np.abs(df.steer.to_numpy()) > 0.01
    assert np.count_nonzero(busy) > 10
    np.testing.assert_allclose(steer[busy], df.steer.to_numpy()[busy], atol=0.02)


def test_ghosts_sit_at_the_delayed_and_predicted_states_on_the_path(
    run4: RunLog, rrd4: Path
) -> None:
    df = run4.frame
    l_s = load_vehicle("hatchback").lateral.l_s

    def placed(step: int, psi: float, y: float) -> tuple[float, float, float]:
        s = PATH.project(float(df.pos_x.iloc[step]), float(df.pos_y.iloc[step])).s
        x, yy, heading = PATH.pose_at(s, y - l_s * np.sin(psi))
        return x, yy, heading + psi

    pred = _temporal(rrd4, "/world/ghost/predicted")
    applied = df.cmd_applied_step.to_numpy()
    rows = np.flatnonzero((applied >= 0) & df.pred_y_L.notna().to_numpy())
    by_step = {int(applied[k]): k for k in rows}
    assert len(pred["step"]) == len(by_step) > 50
    for i, j in enumerate(pred["step"]):
        k = by_step[int(j)]
        x, y, yaw = placed(int(j), df.pred_psi_L.iloc[k], df.pred_y_L.iloc[k])
        np.testing.assert_allclose(pred["translation"][i, :2], [x, y], atol=1e-6)
        assert abs(_yaw(pred["quaternion"][i : i + 1])[0] - yaw) < 1e-6
    delayed = _temporal(rrd4, "/world/ghost/delayed")
    stamp = df.cmd_stamp.to_numpy()
    for i, j in enumerate(delayed["step"]):
        k = int(stamp[j])
        x, y, _ = placed(k, df.meas_psi_L.iloc[k], df.meas_y_L.iloc[k])
        np.testing.assert_allclose(delayed["translation"][i, :2], [x, y], atol=1e-6)
    # See-through, in the colours of their meaning; their shapes from the first step their
    # state exists at, not before.
    for kind, steps in (("delayed", delayed["step"]), ("predicted", pred["step"])):
        chunks = [
            c for c in RrdReader(rrd4).stream().to_chunks()
            if c.entity_path == f"/world/ghost/{kind}/boxes"
        ]  # fmt: skip
        assert len(chunks) == 1 and not chunks[0].is_static, kind
        batch = chunks[0].to_record_batch()
        assert batch.column("step").to_pylist() == [int(np.min(steps))] and np.min(steps) > 0
        packed = int(batch.column("Boxes3D:colors").to_pylist()[0][0])
        assert (packed >> 8 & 255, packed >> 16 & 255, packed >> 24 & 255) == (
            MEANINGS[kind][2],
            MEANINGS[kind][1],
            MEANINGS[kind][0],
        ) and (packed & 255) < 128


def test_road_is_drawn_only_over_the_driven_range(run4: RunLog, rrd4: Path) -> None:
    x = run4.frame.pos_x.to_numpy()
    for entity in ("/world/road/edges", "/world/road/lanes", "/world/reference"):
        strips = _static(rrd4, entity).column("LineStrips3D:strips").to_pylist()[0]
        xs = np.concatenate([np.asarray(s)[:, 0] for s in strips])
        assert xs.min() > x.min() - 45 and xs.max() < x.max() + 70, entity
    # Lane lines are dashed: many short strips, 6 m long at most.
    dashes = _static(rrd4, "/world/road/lanes").column("LineStrips3D:strips").to_pylist()[0]
    lengths = [np.sum(np.hypot(*np.diff(np.asarray(d)[:, :2], axis=0).T)) for d in dashes]
    assert len(dashes) > 10 and max(lengths) <= 6.0 + 1e-6


def test_same_runlog_gives_the_same_content(run4: RunLog, rrd4: Path, tmp_path: Path) -> None:
    again = write_recording(run4, PATH, tmp_path / "again.rrd", load_vehicle("hatchback"))
    first, second = _content(rrd4), _content(again)
    assert [(e, s) for e, s, _ in first] == [(e, s) for e, s, _ in second]
    for (entity, _, a), (_, _, b) in zip(first, second, strict=True):
        assert a.equals(b), entity
    assert read_blueprint_contents(rrd4) == read_blueprint_contents(again)
    ids = {RrdReader(f).recordings()[0].recording_id for f in (rrd4, again)}
    assert ids == {recording_id(run4)}
    # Rerun's own comparison (it ignores row ids) agrees.
    rerun = Path(sys.executable).with_name("rerun")
    done = subprocess.run(
        [str(rerun), "rrd", "compare", str(rrd4), str(again)], capture_output=True, timeout=60
    )
    assert done.returncode == 0, done.stderr.decode()[-500:]
    # Another seed is another recording.
    assert recording_id(_run(seed=4, n_steps=5)) != recording_id(run4)


def test_three_state_run_leaves_out_beta_predictions(tmp_path: Path) -> None:
    run = _run(n_states=3)
    assert run.frame.pred_beta.isna().all()
    out = write_recording(run, PATH, tmp_path / "three.rrd", load_vehicle("cs55"))
    summary = read_recording_summary(out)
    assert "/states/beta/predicted" not in summary
    assert "/controller/beta/predicted" not in summary
    assert summary["/states/y_L/predicted"] == _n_predicted(run.frame, "y_L") > 0
    shown = read_blueprint_contents(out)
    assert "states/beta/predicted" not in shown
    assert all(_logged(p, summary) for p in shown)


def test_diverged_runs_record_what_there_is(tmp_path: Path) -> None:
    # The initial 1 m offset is already beyond a 0.9 m limit: a one-step run.
    one = _run(divergence_limit=0.9)
    assert one.diverged and len(one.frame) == 1
    out = write_recording(one, PATH, tmp_path / "one.rrd")
    summary = read_recording_summary(out)
    assert summary["/world/car/chassis"] == 1
    assert summary["/states/y_L/actual"] == 1
    assert "/states/y_L/predicted" not in summary  # no command reached the actuator
    assert summary["/world/trajectory"] == 1
    assert all(_logged(p, summary) for p in read_blueprint_contents(out))
    # An LQR with three times its gain against 8-step delays each way oscillates out of the
    # lane and is stopped part-way.
    bad = _run(controller="lqr", gain_scale=3.0, delay=((8, 8), (8, 8)), n_steps=200)
    assert bad.diverged and 1 < len(bad.frame) < 200
    out = write_recording(bad, PATH, tmp_path / "bad.rrd")
    assert read_recording_summary(out)["/states/y_L/actual"] == len(bad.frame)


def test_bad_input_is_a_value_error_and_leaves_no_file(run4: RunLog, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="does not exist"):
        write_recording(run4, PATH, tmp_path / "nope" / "r.rrd")
    broken = RunLog(run4.frame.drop(columns=["cmd_applied_step"]), run4.meta)
    with pytest.raises(ValueError, match="cmd_applied_step"):
        write_recording(broken, PATH, tmp_path / "r.rrd")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match="no such recording"):
        read_recording_summary(tmp_path / "missing.rrd")


def test_spawn_viewer_without_display_says_why(
    rrd4: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert spawn_viewer(rrd4) is False
    assert "no display" in capsys.readouterr().err
    with pytest.raises(ValueError, match="no such recording"):
        spawn_viewer(rrd4.with_name("missing.rrd"))


def test_bench_rows_report_time_and_size(run4: RunLog) -> None:
    time_row, size_row = bench_write(run4, PATH, repeat=1)
    assert time_row.unit == "ms" and time_row.value > 0 and time_row.ok is not None
    assert size_row.unit == "KiB" and size_row.value > 10


def _text_log(file: Path) -> list[tuple[int, str, str]]:
    rows = []
    for chunk in RrdReader(file).stream().to_chunks():
        if chunk.entity_path != "/events" or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        steps = batch.column("step").to_pylist()
        texts = batch.column("TextLog:text").to_pylist()
        levels = batch.column("TextLog:level").to_pylist()
        rows += [(s, lv[0], t[0]) for s, t, lv in zip(steps, texts, levels, strict=True)]
    return sorted(rows)


def _panel(file: Path) -> str:
    chunk = next(c for c in RrdReader(file).stream().to_chunks() if c.entity_path == "/run/info")
    return chunk.to_record_batch().column("TextDocument:text").to_pylist()[0][0]


def test_blueprint_links_time_shows_legends_and_collapses_panels(rrd4: Path) -> None:
    views = read_blueprint_views(rrd4)
    panels = views.pop("panels")
    assert panels == {
        **dict.fromkeys(("blueprint_panel", "selection_panel", "time_panel"), "collapsed"),
        "timeline": "sim_time",
    }
    kinds = {name: v["kind"] for name, v in views.items()}
    assert kinds["World"] == "3D" and kinds["Run"] == "TextDocument"
    plots = {n: v for n, v in views.items() if v["kind"] == "TimeSeries"}
    assert "Actuator time: y_L [m]" in plots and len(plots) >= 8
    for name, view in plots.items():
        assert view["time_link"] == "LinkToGlobal", name
        assert view["legend_visible"] is True, name


def test_no_two_series_in_a_view_share_a_colour_and_all_stand_out(rrd4: Path) -> None:
    colors = read_series_colors(rrd4)
    views = read_blueprint_views(rrd4)
    views.pop("panels")
    checked = 0
    for name, view in views.items():
        if view["kind"] != "TimeSeries":
            continue
        shown = [colors[p] for p in view["contents"]]
        assert len(set(shown)) == len(shown), f"{name}: {shown}"
        for rgb in shown:
            assert contrast_ratio(rgb, VIEWER_BACKGROUND) >= 3.0, (name, rgb)
        checked += 1
    assert checked >= 8
    # One colour per meaning, on every view and time line.
    for kind in ("actual", "delayed", "predicted", "reference"):
        same = {rgb for p, rgb in colors.items() if p.endswith(f"/{kind}")}
        assert len(same) == 1, kind
    # Delays are points (one per step), not a line jumping between values; their told bounds
    # are lines.
    styles = {
        c.entity_path: c.to_record_batch().schema.names
        for c in RrdReader(rrd4).stream().to_chunks()
        if c.is_static and c.entity_path.startswith("/delays/")
    }
    assert set(styles) == {f"/delays/{d}/{k}" for d in ("d_O", "d_I") for k in (d, "bounds")}
    for entity, names in styles.items():
        kind = "SeriesLines:widths" if entity.endswith("bounds") else "SeriesPoints:markers"
        assert kind in names, entity


def test_divergence_is_an_event_at_its_step_and_in_the_panel(tmp_path: Path) -> None:
    bad = _run(controller="lqr", gain_scale=3.0, delay=((8, 8), (8, 8)), n_steps=200)
    assert bad.diverged
    out = write_recording(bad, PATH, tmp_path / "bad.rrd")
    last = len(bad.frame) - 1
    events = _text_log(out)
    assert events == [(last, "ERROR", f"diverged: {bad.meta['stop_reason']}; the run stops here")]
    marker = _temporal(out, "/states/y_L/events")
    np.testing.assert_array_equal(marker["step"], [last])
    np.testing.assert_allclose(marker["scalars"], [bad.frame.y_L.iloc[-1]])
    views = read_blueprint_views(out)
    assert views["Events"]["kind"] == "TextLog" and views["Events"]["contents"] == ["events"]
    assert "states/y_L/events" in views["Actuator time: y_L [m]"]["contents"]
    assert f"ERROR at step {last}" in _panel(out)


def test_plant_warning_is_an_event_at_the_step_it_names(run4: RunLog, tmp_path: Path) -> None:
    meta = {**run4.meta, "plant_warning": "MuJoCo warning 3 in the period ending at t = 1.234 s"}
    out = write_recording(RunLog(run4.frame, meta), PATH, tmp_path / "warn.rrd")
    step = int(1.234 // run4.meta["dt"])
    assert _text_log(out) == [(step, "WARN", f"plant warning: {meta['plant_warning']}")]


def test_run_panel_names_scenario_gains_bounds_and_metrics(tmp_path: Path) -> None:
    from testbed.config import load_scenario
    from testbed.review.panel import FIRST_BLOCK_LINES, FIRST_BLOCK_WIDTH
    from testbed.sim.experiment import run_scenario

    s = load_scenario("linear-sim").with_overrides(duration=1.0)
    result = run_scenario(s, "proposed", 0, tmp_path / "run")
    text = _panel(result.out_dir / "recording.rrd")
    ob, ib = s.controller.output_bounds, s.controller.input_bounds
    # The first block (up to the rule) says what the run is, each item on one short line.
    first, rest = text.split("\n---\n", 1)
    lines = [ln for ln in first.splitlines() if ln.strip()]
    assert len(lines) <= FIRST_BLOCK_LINES
    assert all(len(ln) <= FIRST_BLOCK_WIDTH for ln in lines), lines
    m, summary = result.metrics, s.summary()
    for item in (
        "# linear-sim · proposed · seed 0",
        f"**ok** ({s.n_steps} of {s.n_steps} steps, {s.duration:.1f} s)",
        f"law {s.controller.law}, formulation {s.controller.formulation}",
        f"vehicle {summary['vehicle']}, plant {summary['plant']}, {summary['speed']}",
        f"d^O (uplink): uniform [{s.network.uplink.delay.step_bounds()[0]}, ",
        f"d^I (downlink): uniform [{s.network.downlink.delay.step_bounds()[0]}, ",
        f"told h^O ∈ [{ob.low}, {ob.high}]",
        f"told h^I ∈ [{ib.low}, {ib.high}]",
        f"mean |y_L| {m['mean_abs_y_L']:.4f} m · max |y_L| {m['max_abs_y_L']:.4f} m · "
        f"mean |ψ_L| {m['mean_abs_psi_L']:.4f} rad",
    ):
        assert sum(item in ln for ln in lines) == 1, item
    # The rest: every metric, the gains.
    assert f"{s.controller.gains.K[0, 0]:.4g}" in rest and "K_lqr" in rest
    assert f"mean |y_L|: {m['mean_abs_y_L']:.4f} m" in rest


def _series_samples(file: Path, entity: str) -> dict[str, np.ndarray]:
    """Both timelines and the values (n, k) of an entity's temporal rows, in step order.

    A recording with the ``sim_time`` timeline only (a sweep's) is put in time order (its
    ``step`` is then the time [ns]).
    """
    steps, times, values = [], [], []
    for chunk in RrdReader(file).stream().to_chunks():
        if chunk.entity_path != f"/{entity}" or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        chunk_times = batch.column("sim_time").cast(pa.int64()).to_pylist()
        if "step" in batch.schema.names:
            steps += batch.column("step").to_pylist()
        else:
            steps += chunk_times
        times += chunk_times
        values += batch.column("Scalars:scalars").to_pylist()
    order = np.argsort(steps, kind="stable")
    return {
        "step": np.asarray(steps)[order],
        "sim_time": np.asarray(times)[order],
        "values": np.asarray(values, dtype=float)[order],
    }


def test_every_plot_has_a_legend_naming_each_series_by_meaning_and_unit(rrd4: Path) -> None:
    from testbed.review.recording import read_series_names

    names = read_series_names(rrd4)
    views = read_blueprint_views(rrd4)
    views.pop("panels")
    plots = {n: v for n, v in views.items() if v["kind"] == "TimeSeries"}
    assert len(plots) >= 10
    meanings = ("actual", "delayed", "predicted", "reference", "command", "applied", "told",
                "event", "d^O", "d^I")  # fmt: skip
    for title, view in plots.items():
        assert view["legend_visible"] is True, title
        for entity in view["contents"]:
            for name in names[entity]:
                assert re.search(r"\[(m|rad|rad/s|steps)\]$", name), (title, name)
                assert any(word in name for word in meanings), (title, name)
    assert names["states/y_L/actual"] == ["y_L actual [m]"]
    assert names["states/beta/predicted"] == ["β predicted [rad]"]
    assert names["controller/r/delayed"] == ["r delayed at step k [rad/s]"]
    assert names["steering/u_cmd"] == ["u command [rad]"]
    assert names["delays/d_O/bounds"] == ["h1^O, h2^O told [steps]"] * 2


def test_time_is_in_seconds_from_the_first_step(run4: RunLog, rrd4: Path) -> None:
    views = read_blueprint_views(rrd4)
    assert views.pop("panels")["timeline"] == "sim_time"
    t = run4.frame.time.to_numpy()
    end_ns = round(t[-1] * 1e9)
    for title, view in views.items():
        if view["kind"] == "TimeSeries":
            assert view["time_range"] == {"start": 0, "end": end_ns}, title
    actual = _series_samples(rrd4, "states/y_L/actual")
    np.testing.assert_array_equal(actual["sim_time"], np.round(t * 1e9).astype(np.int64))


def test_y_axes_hold_command_and_prediction_with_headroom(run4: RunLog, rrd4: Path) -> None:
    views = read_blueprint_views(rrd4)
    views.pop("panels")
    for title, view in views.items():
        if view["kind"] != "TimeSeries" or title.startswith("Telemetry"):
            continue
        lo, hi = view["y_range"]
        values = np.concatenate(
            [_series_samples(rrd4, e)["values"].ravel() for e in view["contents"]]
        )
        v_lo, v_hi = np.nanmin(values), np.nanmax(values)
        span = v_hi - v_lo
        # Every sample inside, a tenth of the span below and more above (for the legend).
        assert lo <= v_lo - 0.09 * span and hi >= v_hi + 0.09 * span, title
    steer = views["Steering [rad]"]["y_range"]
    assert steer[0] < np.nanmin(run4.frame.u_cmd) and steer[1] > np.nanmax(run4.frame.u_cmd)


def test_delays_are_apart_from_the_first_step_with_their_told_bounds(
    run4: RunLog, rrd4: Path
) -> None:
    views = read_blueprint_views(rrd4)
    n = len(run4.frame)
    for d, told in (("d_O", (4, 7)), ("d_I", (3, 5))):
        title = next(t for t in views if t.startswith("Delays: " + d.replace("_", "^")))
        assert views[title]["contents"] == [f"delays/{d}/bounds", f"delays/{d}/{d}"]
        bounds = _series_samples(rrd4, f"delays/{d}/bounds")
        np.testing.assert_array_equal(bounds["step"], [0, n - 1])
        np.testing.assert_array_equal(bounds["values"], [told, told])
        delay = _series_samples(rrd4, f"delays/{d}/{d}")
        expected = run4.frame[d].to_numpy()
        np.testing.assert_array_equal(delay["values"][:, 0], expected[expected >= 0])


def test_sweep_summary_has_every_run_on_one_time_line(tmp_path: Path) -> None:
    from testbed.cli import main
    from testbed.cli.view import recording_of

    out = tmp_path / "sweep"
    code = main(
        ["sweep", "linear-sim", "--controllers", "lqr,proposed", "--seeds", "2", "--duration",
         "1.0", "--out", str(out), "--no-rerun", "--no-progress", "--workers", "1",
         "--format", "svg"]
    )  # fmt: skip
    assert code == 0
    # Figures in the asked format (vector SVG), with their labels in mathtext.
    for name in ("boxplot.svg", "trajectories.svg"):
        assert (out / name).read_text().startswith("<?xml"), name
    assert not (out / "boxplot.png").exists()
    rrd = out / "summary.rrd"
    assert recording_of(out) == rrd
    summary = read_recording_summary(rrd)
    # Per controller the median and the 25–75th percentile band of every state, on seconds.
    for c in ("lqr", "proposed"):
        for state in ("y_L", "psi_L", "steer"):
            assert summary[f"/sweep/linear-sim/{state}/{c}/median"] == 20
            assert summary[f"/sweep/linear-sim/{state}/{c}/iqr"] == 20
    views = read_blueprint_views(rrd)
    assert views.pop("panels")["timeline"] == "sim_time"
    colors = read_series_colors(rrd)
    plots = {t: v for t, v in views.items() if v["kind"] == "TimeSeries"}
    assert set(plots) == {
        f"linear-sim: {p}"
        for p in ("y_L [m]", "ψ_L [rad]", "δ, road wheels [rad]", "d^O [steps]", "d^I [steps]")
    }
    for view in plots.values():
        assert view["time_link"] == "LinkToGlobal" and view["legend_visible"] is True
        assert all(contrast_ratio(colors[p], VIEWER_BACKGROUND) >= 3.0 for p in view["contents"])
    # One identity colour per controller; the zero line in the reference's.
    y_l = plots["linear-sim: y_L [m]"]["contents"]
    by_controller = {p.split("/")[3]: colors[p] for p in y_l if p.endswith("/median")}
    assert by_controller == {"lqr": identity_color(0), "proposed": identity_color(1)}
    assert colors["sweep/linear-sim/y_L/zero"] == MEANINGS["reference"]
    # The told bounds on the delay plots.
    assert "sweep/linear-sim/delays/d_O/bounds" in plots["linear-sim: d^O [steps]"]["contents"]


def _fake_run(root: Path, name: str, y: np.ndarray) -> Path:
    run = root / name
    run.mkdir(parents=True)
    n = len(y)
    pd.DataFrame({
        "step": np.arange(n), "time": 0.05 * np.arange(n), "y_L": y, "psi_L": 0.1 * y,
        "steer": 0.01 * y, "d_O": np.full(n, 5), "d_I": np.full(n, 3),
    }).to_csv(run / "timeseries.csv", index=False)  # fmt: skip
    return run


def test_sweep_summary_marks_diverged_runs_and_keeps_the_others_in_range(tmp_path: Path) -> None:
    from testbed.review.recording import read_series_names
    from testbed.review.summary_recording import write_summary_recording

    t = 0.05 * np.arange(100)
    rows = []
    for seed in range(3):
        good = 0.2 * np.exp(-t) * np.cos(3 * t + seed)
        rows.append(("s", "proposed", seed, False, _fake_run(tmp_path, f"p{seed}", good)))
    for seed in range(3):
        diverged = seed < 2
        y = 0.1 * np.exp(t) if diverged else 0.3 * np.cos(2 * t)
        y = y[: 60 + 10 * seed] if diverged else y  # stopped at |y_L| past its limit
        rows.append(("s", "lqr", seed, diverged, _fake_run(tmp_path, f"l{seed}", y)))
    summary = pd.DataFrame(rows, columns=["scenario", "controller", "seed", "diverged", "run_dir"])
    rrd = write_summary_recording(summary, tmp_path, "| table |", {"s": ((4, 7), (3, 5))})
    names = read_series_names(rrd)
    assert names["sweep/s/y_L/lqr/diverged"] == ["lqr 2/3 diverged, y_L [m]"] * 2
    # The median and its band: one legend entry.
    assert names["sweep/s/y_L/lqr/median"] == ["lqr median, IQR, 1 of 3 runs, y_L [m]"]
    assert names["sweep/s/y_L/proposed/iqr"] == ["proposed median, IQR, 3 runs, y_L [m]"] * 2
    for entity, entity_names in names.items():
        for name in entity_names:
            assert re.search(r"\[(m|rad|steps)\]$", name), (entity, name)
    views = read_blueprint_views(rrd)
    lo, hi = views["s: y_L [m]"]["y_range"]
    # The range is the runs that did not diverge (|y_L| ≤ 0.3 m), not the diverged ones' 2 m.
    assert -0.45 < lo < -0.3 and 0.3 < hi < 1.0
    # Each diverged run's stop is a cross, in view at the plot's edge.
    stops = _series_samples(rrd, "sweep/s/y_L/stops")
    np.testing.assert_allclose(stops["sim_time"] / 1e9, [t[59], t[69]])
    assert np.all(stops["values"] < hi) and np.all(stops["values"] > 0.9 * hi - 0.1 * lo)
    # The delays over the runs still going: to the end of the longest, not the first stop.
    d_o = _series_samples(rrd, "sweep/s/delays/d_O/median")
    np.testing.assert_allclose(d_o["sim_time"] / 1e9, t)
    assert np.all(d_o["values"] == 5)


def test_view_names_what_it_cannot_open(tmp_path: Path) -> None:
    from testbed.cli import main

    assert main(["view", str(tmp_path)]) == 2
    assert main(["view", str(tmp_path / "missing")]) == 2


def test_figures_are_300_dpi_png_or_vector_and_say_log_scale(tmp_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    from testbed.review.report import METRIC_LABELS, save_figure

    fig, ax = plt.subplots(figsize=(2, 1))
    ax.plot([0, 1], [0, 1])
    png = save_figure(fig, tmp_path / "f.png")
    assert round(Image.open(png).info["dpi"][0]) == 300
    fig, _ = plt.subplots()
    assert save_figure(fig, tmp_path / "f.pdf").read_bytes().startswith(b"%PDF")
    fig, _ = plt.subplots()
    with pytest.raises(ValueError, match="png, pdf, svg"):
        save_figure(fig, tmp_path / "f.jpg")
    assert METRIC_LABELS["mean_abs_y_L"] == r"mean $|y_L|$ [m]"


def test_top_down_map_shows_the_car_at_true_scale_and_ghosts_once_they_exist(
    run4: RunLog, rrd4: Path
) -> None:
    views = read_blueprint_views(rrd4)
    top = views["Top-down [m]"]
    assert top["kind"] == "2D"
    assert {"map/road/**", "map/reference", "map/path", "map/car"} <= set(top["contents"])
    df = run4.frame
    xy = df[["pos_x", "pos_y"]].to_numpy()
    # The view's bounds hold the driven path (the map's y is logged negated: y down in 2D).
    (x0, x1), (y0, y1) = top["bounds_2d"]["x_range"], top["bounds_2d"]["y_range"]
    assert x0 < xy[:, 0].min() and x1 > xy[:, 0].max()
    assert y0 < -xy[:, 1].max() and y1 > -xy[:, 1].min()
    # The car's footprint every step: the body's length and width, turned by the yaw.
    vehicle = load_vehicle("hatchback")
    rows = [c for c in RrdReader(rrd4).stream().to_chunks() if c.entity_path == "/map/car"]
    strips, steps = [], []
    for c in rows:
        if c.is_static:
            continue
        b = c.to_record_batch()
        steps += b.column("step").to_pylist()
        strips += [
            np.asarray(s[0], dtype=float) for s in b.column("LineStrips2D:strips").to_pylist()
        ]
    assert sorted(steps) == list(range(len(df)))
    j = int(np.argmax(np.abs(df.yaw.to_numpy())))
    poly = strips[steps.index(j)] * [1.0, -1.0]
    sides = np.hypot(*np.diff(poly, axis=0).T)
    np.testing.assert_allclose(sides, [vehicle.body.width, vehicle.body.length] * 2, rtol=1e-5)
    front = (poly[0] + poly[1]) / 2 - (poly[2] + poly[3]) / 2
    assert abs(np.arctan2(front[1], front[0]) - df.yaw.iloc[j]) < 1e-5
    # Ghost footprints from the first step their state exists at, as in the 3-D view.
    for kind in ("delayed", "predicted"):
        first = _temporal(rrd4, f"/world/ghost/{kind}")["step"].min()
        chunks = [
            c for c in RrdReader(rrd4).stream().to_chunks()
            if c.entity_path == f"/map/ghost/{kind}" and not c.is_static
        ]  # fmt: skip
        ghost_steps = np.concatenate(
            [c.to_record_batch().column("step").to_numpy() for c in chunks]
        )
        assert ghost_steps.min() == first > 0, kind
    # A grid in metres stands for the axes.
    grid = _static(rrd4, "/map/grid/labels")
    labels = grid.column("Points2D:labels").to_pylist()[0]
    assert any(lab.startswith("x ") and lab.endswith(" m") for lab in labels)
    assert "y -0 m" not in labels
    # The x labels in a row below every road line (no marking runs through them), in view.
    at = np.asarray(grid.column("Points2D:positions").to_pylist()[0], dtype=float)
    row = [-p[1] for p, lab in zip(at, labels, strict=True) if lab.startswith("x ")]
    lines = [
        np.asarray(s, dtype=float)
        for entity in ("/map/road/edges", "/map/road/lanes")
        for s in _static(rrd4, entity).column("LineStrips2D:strips").to_pylist()[0]
    ]
    lowest = min(-line[:, 1].max() for line in lines)
    assert max(row) < lowest - 1.0 and min(row) > -y1


# The World view's and the map's entities of one car, as a run's recording has always had them.
ONE_CAR_ENTITIES = {
    "/map/car", "/map/ghost/delayed", "/map/ghost/predicted", "/map/grid", "/map/grid/labels",
    "/map/path", "/map/preview/point", "/map/preview/y_L", "/map/reference", "/map/road/asphalt",
    "/map/road/edges", "/map/road/lanes", "/world/reference", "/world/road/edges",
    "/world/road/grass", "/world/road/lanes", "/world/road/surface", "/world/trajectory",
    "/world/preview/point", "/world/preview/y_L",
    *(f"/world/ghost/{k}{leaf}" for k in ("delayed", "predicted")
      for leaf in ("", "/boxes", "/cylinders")),
    "/world/car/chassis", "/world/car/chassis/boxes",
    *(f"/world/car/wheel_{w}{leaf}" for w in ("fl", "fr", "rl", "rr")
      for leaf in ("", "/boxes", "/cylinders")),
}  # fmt: skip


def _of_a_car(entity: str) -> bool:
    """Whether a World or map entity is a car's own (not the road, grid or reference)."""
    rest = entity.split("/", 2)[2]
    return rest.split("/")[0] in ("car", "cars", "ghost", "preview", "trajectory", "path")


def _entity_tables(file: Path) -> dict[tuple[str, bool], pa.Table]:
    """Per (entity, static): its chunks' rows in one table, without row ids, in step order."""
    parts: dict[tuple[str, bool], list[pa.Table]] = {}
    for entity, static, table in _content(file):
        parts.setdefault((entity, static), []).append(table)
    out = {}
    for key, tables in parts.items():
        table = pa.concat_tables(tables)
        out[key] = table if key[1] else table.sort_by("step")
    return out


def _world_of(cars: list[tuple[RunLog, str]], out: Path) -> Path:
    """A recording of only the World view and the map of ``cars`` (run, label) on PATH."""
    import rerun as rr

    from testbed.review import recording
    from testbed.review.world import road_scene

    runs = [(recording._Run(runlog), load_vehicle("hatchback"), label) for runlog, label in cars]
    xy = np.vstack([run.xy for run, _, _ in runs])
    rec = rr.RecordingStream("testbed", recording_id="cars", send_properties=False,
                             batcher_config=recording.deterministic_batcher())  # fmt: skip
    rec.save(out)
    recording._log_world(rec, runs, PATH, runs[0][0].f("time"), road_scene(PATH, xy))
    rec.disconnect()
    return out


def test_one_car_world_and_map_are_the_run_recordings_and_each_of_several_has_its_own(
    run4: RunLog, rrd4: Path, tmp_path: Path
) -> None:
    one = _entity_tables(rrd4)
    world = {k: v for k, v in one.items() if k[0].startswith(("/world", "/map"))}
    assert {entity for entity, _ in world} == ONE_CAR_ENTITIES
    # The World view and the map of the list of one car are the run recording's, row for row.
    alone = _entity_tables(_world_of([(run4, "a")], tmp_path / "one.rrd"))
    assert alone.keys() == world.keys()
    for key, table in world.items():
        assert alone[key].equals(table), key
    # Two cars: the road once; each car under its label, the values its recording has, in
    # its identity colour and named.
    other = _run(seed=4)
    two = _entity_tables(_world_of([(run4, "a"), (other, "b")], tmp_path / "two.rrd"))
    shared = {e for e, _ in two if not _of_a_car(e)}
    assert shared == {e for e in ONE_CAR_ENTITIES if not _of_a_car(e)}
    alone_b = _entity_tables(_world_of([(other, "b")], tmp_path / "b.rrd"))
    for i, (label, mine) in enumerate((("a", world), ("b", alone_b))):
        for (entity, static), table in mine.items():
            if not _of_a_car(entity):
                continue
            top, rest = entity.split("/", 2)[1:]
            theirs = two[(f"/{top}/cars/{label}/{rest}", static)]
            own = {"colors", "labels"}
            keep = [n for n in table.column_names if n.split(":")[-1] not in own]
            assert theirs.select(keep).equals(table.select(keep)), (label, entity)
            if static and rest in ("trajectory", "path", "car"):
                colour = theirs.column(
                    next(n for n in theirs.column_names if n.endswith(":colors"))
                ).to_pylist()[0][0]
                assert colour == int.from_bytes(bytes([*identity_color(i), 255]), "big")
                if rest != "trajectory":
                    names = theirs.column(
                        next(n for n in theirs.column_names if n.endswith(":labels"))
                    ).to_pylist()[0]
                    assert names[0].endswith(label), (label, entity)
    with pytest.raises(ValueError, match="car labels must differ"):
        _world_of([(run4, "a"), (other, "a")], tmp_path / "same.rrd")
