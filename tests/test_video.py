"""Watching a run: one video frame rendered offscreen, and the MP4 written by testbed run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

# MuJoCo reads MUJOCO_GL when it is first imported: the rendering runs in a fresh process.
_PROBE = """
import json, sys
from testbed.review.video import gl_problem, select_gl
select_gl(sys.argv[1])
print(json.dumps({"problem": gl_problem()}))
"""


def _gl_backend() -> tuple[str | None, str]:
    """The first offscreen backend that works here (None if none does), and why not."""
    problem = ""
    for backend in ("egl", "osmesa"):
        env = {**os.environ, "MUJOCO_GL": backend}
        done = subprocess.run(
            [sys.executable, "-c", _PROBE, backend], capture_output=True, text=True, env=env,
            timeout=120,
        )  # fmt: skip
        if done.returncode == 0:
            problem = json.loads(done.stdout.strip().splitlines()[-1])["problem"]
            if problem is None:
                return backend, ""
        else:
            problem = done.stderr.strip().splitlines()[-1] if done.stderr.strip() else "crashed"
    return None, problem


@pytest.fixture(scope="module")
def gl() -> str:
    backend, problem = _gl_backend()
    if backend is None:
        pytest.skip(f"no offscreen OpenGL context here ({problem}); .ci/run installs EGL/OSMesa")
    return backend


def test_testbed_run_writes_a_video_of_the_suv(gl: str, tmp_path: Path) -> None:
    out = tmp_path / "run"
    video = tmp_path / "car.mp4"
    # With EGL working, as a user runs it: MUJOCO_GL unset (the command chooses EGL itself).
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    if gl != "egl":
        env["MUJOCO_GL"] = gl
    done = subprocess.run(
        [sys.executable, "-m", "testbed.cli", "run", "paper-sim", "-c", "lqr", "--duration",
         "1.0", "--out", str(out), "--no-rerun", "--video", str(video), "--video-ghosts"],
        capture_output=True, text=True, env=env, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-800:]
    assert video.is_file() and video.stat().st_size > 10_000
    assert f"open it with: xdg-open {video}" in done.stdout
    import imageio_ffmpeg

    frames, _ = imageio_ffmpeg.count_frames_and_secs(str(video))
    assert frames == 20  # one per control step of 1 s at 20 Hz


def test_one_frame_shows_the_car_on_the_road_with_the_overlay(gl: str, tmp_path: Path) -> None:
    script = f"""
import numpy as np, sys
from testbed.review.video import first_frame, select_gl
select_gl({gl!r})
from testbed.config import load_scenario
from testbed.sim import build
from testbed.sim.experiment import run_scenario
s = load_scenario("linear-sim").with_overrides(duration=1.0)
r = run_scenario(s, "lqr", 0, write=False)
img = first_frame(r.runlog, build.road(s), s.plant.vehicle, 10, 320, 180)
np.save({str(tmp_path / "frame.npy")!r}, img)
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          env={**os.environ, "MUJOCO_GL": gl}, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr[-800:]
    img = np.load(tmp_path / "frame.npy")
    assert img.shape == (180, 320, 3)
    # The car's red body is in the middle of the picture, seen from behind.
    centre = img[60:150, 110:210].reshape(-1, 3).astype(int)
    red = (centre[:, 0] > 120) & (centre[:, 1] < 80) & (centre[:, 2] < 80)
    assert np.count_nonzero(red) > 100
    # The overlay's dark panel at the top left, with light text on it.
    panel = img[2:60, 2:90].reshape(-1, 3).astype(int)
    assert np.median(panel.sum(axis=1)) < 200 and np.max(panel.sum(axis=1)) > 500


def test_overlay_is_drawn_from_static_parts_and_the_text_of_each_frame() -> None:
    from types import SimpleNamespace

    from testbed.review.video import _Overlay

    n = 40
    k = np.arange(n, dtype=float)
    columns = {
        "time": 0.05 * k,
        "y_L": 0.5 * np.sin(k / 6),
        "pred_y_L": 0.5 * np.sin(k / 6 + 0.1),
        "d_O": np.full(n, 5.0),
        "d_I": np.where(k % 2 == 0, 3.0, -1.0),
        "cmd_applied_step": k + 3,
    }
    replay = SimpleNamespace(columns=columns, joints=SimpleNamespace(steps=np.arange(n)))
    overlay = _Overlay(replay, "scenario · controller · seed 0", 320, 180)
    frames = {}
    for i in (5, 30):
        frame = np.full((180, 320, 3), 128, dtype=np.uint8)
        overlay.draw(frame, i)
        frames[i] = frame.astype(int)
    (panel_rows, panel_cols), (chart_rows, chart_cols) = (part[0] for part in overlay.static)
    for frame in frames.values():
        # The panels darken what is under them; the text on them is light; the rest is as
        # rendered.
        for rows, cols in ((panel_rows, panel_cols), (chart_rows, chart_cols)):
            box = frame[rows, cols].sum(axis=2)
            assert np.median(box) < 3 * 128 * 0.5 and box.max() > 600
        outside = frame.copy()
        outside[panel_rows, panel_cols] = outside[chart_rows, chart_cols] = 128
        assert np.all(outside == 128)
    # The title and the chart's curves are the same in every frame; the time, the delays
    # and the time cursor change.
    title_rows = slice(0, overlay.pad + overlay.line_h)
    assert np.array_equal(frames[5][title_rows, panel_cols], frames[30][title_rows, panel_cols])
    assert not np.array_equal(frames[5][panel_rows, panel_cols], frames[30][panel_rows, panel_cols])
    for i, frame in frames.items():
        x = chart_cols.start + int(i / (n - 1) * overlay.cw)
        assert frame[chart_rows, x].sum(axis=1).min() > 3 * 150


_GHOST_FRAMES = """
import json, sys
import mujoco, numpy as np
from testbed.review.video import select_gl
select_gl(sys.argv[1])
from testbed.config import load_scenario
from testbed.review import video
from testbed.sim import build
from testbed.sim.experiment import run_scenario
s = load_scenario("linear-sim").with_overrides(duration=1.5)
r = run_scenario(s, "proposed", 0, write=False)
path, vehicle, W, H = build.road(s), s.plant.vehicle, 480, 270
out = {}
for step in (4, 20):
    for ghosts in (False, True):
        img = video.first_frame(r.runlog, path, vehicle, step, W, H, ghosts=ghosts)
        np.save(f"{sys.argv[2]}/frame-{step}-{int(ghosts)}.npy", img)
# Where the ghosts' outlines are in the picture: their edges through the chase camera.
replay = video._Replay(r.runlog, path, vehicle)
ghosts = video._Ghosts(r.runlog, path, vehicle)
with video._renderer(replay, W, H, 0) as renderer:
    cam = mujoco.MjvCamera()
    replay.pose(20)
    video._chase_camera(cam, replay.xy[20], float(replay.yaw[20]))
    renderer.update_scene(replay.data, camera=cam, scene_option=replay.option)
    c = renderer.scene.camera[0]
    pos, fwd, up = np.array(c.pos), np.array(c.forward), np.array(c.up)
    near, top, bottom, centre = c.frustum_near, c.frustum_top, c.frustum_bottom, c.frustum_center
    half = c.frustum_width or (top - bottom) / 2 * W / H
t = np.linspace(0.0, 1.0, 40)[:, None]
pixels = {}
for kind, edges in ghosts.world_edges(20).items():
    v = np.vstack([a + t * (b - a) for a, b in edges]) - pos
    z = v @ fwd
    u = (v @ np.cross(fwd, up) * near / z - (centre - half)) / (2 * half) * W
    w = (top - v @ up * near / z) / (top - bottom) * H
    pixels[kind] = np.column_stack([u, w]).tolist()
panel = video._Overlay(replay, video._title(r.runlog.meta), W, H, tuple(ghosts.poses)).panel
print(json.dumps({"first": {k: int(v[0][0]) for k, v in ghosts.poses.items()}, "pixels": pixels,
                  "panel": panel}))
"""


def test_ghosts_in_the_video_are_drawn_where_their_states_put_them(gl: str, tmp_path: Path) -> None:
    from testbed.review.palette import MEANINGS

    done = subprocess.run([sys.executable, "-c", _GHOST_FRAMES, gl, str(tmp_path)],
                          capture_output=True, text=True, env={**os.environ, "MUJOCO_GL": gl},
                          timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr[-800:]
    info = json.loads(done.stdout.strip().splitlines()[-1])
    frames = {
        (step, g): np.load(tmp_path / f"frame-{step}-{g}.npy").astype(int)
        for step in (4, 20)
        for g in (0, 1)
    }
    h, w = frames[20, 0].shape[:2]
    x1, y1 = info["panel"][2], info["panel"][3]
    scene = np.ones((h, w), bool)
    scene[: y1 + 1, : x1 + 1] = False  # the overlay's panel, with the ghosts' key in it
    # Before the first command's measurement arrived there is no ghost: the scene is the same.
    assert min(info["first"].values()) > 4
    assert np.array_equal(frames[4, 0][scene], frames[4, 1][scene])
    # At step 20 the frames differ in the scene, and only along the ghosts' projected edges.
    changed = (np.abs(frames[20, 1] - frames[20, 0]).sum(axis=2) > 30) & scene
    near = np.zeros((h, w), bool)
    for kind, points in info["pixels"].items():
        mine = np.zeros((h, w), bool)
        for u, v in np.rint(points).astype(int):
            mine[max(v - 4, 0) : v + 5, max(u - 4, 0) : u + 5] = True
        near |= mine
        # Each ghost in its meaning's colour, along its own edges.
        dist = np.linalg.norm(frames[20, 1] - np.array(MEANINGS[kind]), axis=2)
        assert np.count_nonzero(changed & mine & (dist < 60)) > 100, kind
    assert np.count_nonzero(changed) > 500
    assert np.count_nonzero(changed & ~near) <= 0.01 * np.count_nonzero(changed)
    # The panel names the ghosts, each in its colour, on a line the frame without has not.
    key = (slice(y1 - 20, y1 + 1), slice(0, x1 + 1))
    for kind in ("delayed", "predicted"):
        dist = np.linalg.norm(frames[20, 1][key] - np.array(MEANINGS[kind]), axis=2)
        assert np.count_nonzero(dist < 60) > 10, kind
    assert not np.array_equal(frames[20, 1][key], frames[20, 0][key])
