"""Watch the SUV drive a run: an MP4 rendered offscreen, or MuJoCo's own viewer.

Both replay the run's log through the MuJoCo SUV scene (the model the plant runs, with its own
visual geoms; the joint configuration per step is :func:`testbed.review.car.car_joints`), one
frame per control step, so a run of either plant can be watched. The road's dashed lane lines,
edge lines and verges come from :func:`testbed.review.world.road_scene` and are added to the
rendered scene as visual-only geoms (the physics model is not touched).

* :func:`render_video` — offscreen ``mujoco.Renderer`` (``MUJOCO_GL=egl`` unless set; ``osmesa``
  works too), a chase camera behind the car, an overlay with the time, y_L, the delays and a
  strip chart of y_L, on request the ghost cars at the delayed and predicted states (outlines
  in their colours, named in the panel); encoded H.264 by the ``imageio-ffmpeg`` package's
  ffmpeg.
* :func:`watch` — ``mujoco.viewer.launch_passive``, synced once per control step at real time.

``MUJOCO_GL`` is read by MuJoCo when it is first imported: :func:`select_gl` sets it, and the
``testbed run`` command calls it before anything imports MuJoCo.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from testbed.outputs import write_file

__all__ = ["VideoStats", "gl_problem", "render_video", "select_gl", "watch"]

_MARKING = (0.95, 0.95, 0.95, 1.0)
_GRASS = (0.30, 0.45, 0.22, 1.0)
_LINE_HALF_WIDTH = {"solid": 0.1, "dash": 0.075, "reference": 0.06}
_REFERENCE_STEP = 2.0  # [m] length of the reference line's boxes
_NEAR = 90.0  # [m] road drawn around the car in a frame
# The text panel's opacity: dark enough that the road's markings do not show through it.
_PANEL_ALPHA = 200
# The strip chart's time ticks [s]: the first that puts at most five across the run.
_TIME_TICKS = (1.0, 2.0, 5.0, 10.0, 20.0, 30.0, 60.0, 120.0, 300.0, 600.0, 1800.0, 3600.0)
# x264's preset. ffmpeg encodes beside the renderer on the same cores: ultrafast takes under half
# the CPU of veryfast (a quarter of the default, medium) at 960x540, for 2.6 times the file size
# (about 7 MB for 20 s), measured.
_PRESET = "ultrafast"


def select_gl(backend: str = "egl") -> str:
    """Set ``MUJOCO_GL`` (unless the user set it) before MuJoCo is imported; returns it."""
    return os.environ.setdefault("MUJOCO_GL", backend)


def gl_problem(width: int = 64, height: int = 48) -> str | None:
    """Why an offscreen OpenGL context cannot be made here, or None when it can.

    Creates a tiny renderer on an empty model (in this process: call it after
    :func:`select_gl`).
    """
    try:
        import mujoco

        model = mujoco.MjModel.from_xml_string(
            f'<mujoco><visual><global offwidth="{width}" offheight="{height}"/></visual>'
            '<worldbody><geom type="box" size="1 1 1"/></worldbody></mujoco>'
        )
        with mujoco.Renderer(model, height, width) as renderer:
            renderer.update_scene(mujoco.MjData(model))
            renderer.render()
    except Exception as exc:  # no display, no EGL/OSMesa library, no device
        return f"MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!s}: {type(exc).__name__}: {exc}"
    return None


@dataclass(frozen=True)
class VideoStats:
    """What :func:`render_video` wrote.

    Attributes:
        file: the MP4.
        frames: number of frames.
        fps: frames per second (the control rate: real time).
        seconds: wall time of rendering and encoding [s].
    """

    file: Path
    frames: int
    fps: float
    seconds: float


def _road_boxes(path: Any, xy: np.ndarray) -> np.ndarray:
    """Flat boxes of the markings, the verges and the reference path (m, 8).

    Columns: centre x, y, z, half-length, half-width, half-height, yaw, kind (0 marking, 1 grass,
    2 reference).
    """
    from testbed.review.world import driven_anchors, road_scene, stations

    scene = road_scene(path, xy, reach=40.0)
    rows = []

    def segments(line: np.ndarray, half_w: float, z: float, kind: int, every: int) -> None:
        pts = line[::every] if len(line) > every else line
        if len(pts) < 2:
            pts = line[[0, -1]]
        a, b = pts[:-1], pts[1:]
        mid, d = (a + b) / 2, b - a
        length = np.hypot(d[:, 0], d[:, 1]) / 2
        yaw = np.arctan2(d[:, 1], d[:, 0])
        for m, hl, y in zip(mid, length, yaw, strict=True):
            overlap = 0.02 if kind != 1 else 0.0  # lines join without a gap
            rows.append((m[0], m[1], z, hl + overlap, half_w, 0.006, y, kind))

    for line in scene.solid:
        segments(line, _LINE_HALF_WIDTH["solid"], 0.014, 0, 8)
    for dash in scene.dashes:
        segments(dash[[0, -1]], _LINE_HALF_WIDTH["dash"], 0.014, 0, 1)
    for left, right in scene.grass:
        centre = (left + right) / 2
        half_w = float(np.median(np.hypot(*(right - left).T))) / 2
        segments(centre, half_w, 0.006, 1, 12)
    # The reference path over the same range, a line in its colour a little above the markings.
    s_driven = stations(path, driven_anchors(path, xy))
    if np.any(np.isfinite(s_driven)):
        lo, hi = np.nanmin(s_driven) - 40.0, np.nanmax(s_driven) + 40.0
        keep = (path.s >= lo) & (path.s <= hi)
        if np.count_nonzero(keep) >= 2:
            ds = float(np.mean(np.diff(path.s))) or 1.0
            every = max(1, round(_REFERENCE_STEP / ds))
            line = np.column_stack([path.x[keep], path.y[keep]])
            segments(line, _LINE_HALF_WIDTH["reference"], 0.02, 2, every)
    return np.array(rows) if rows else np.zeros((0, 8))


class _RoadBoxes:
    """The road's boxes (:func:`_road_boxes`) as MuJoCo wants them, converted once."""

    def __init__(self, boxes: np.ndarray) -> None:
        self.centre = np.ascontiguousarray(boxes[:, 0:3])
        self.size = np.ascontiguousarray(boxes[:, 3:6])
        c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
        zero, one = np.zeros(len(boxes)), np.ones(len(boxes))
        self.mat = np.column_stack([c, -s, zero, s, c, zero, zero, zero, one])
        from testbed.review.palette import MEANINGS

        reference = (*(c / 255 for c in MEANINGS["reference"]), 1.0)
        colours = np.array([_MARKING, _GRASS, reference], np.float32)
        self.rgba = colours[boxes[:, 7].astype(int)]

    def add(self, scene: Any, centre: np.ndarray) -> None:
        """Add the boxes within :data:`_NEAR` of ``centre`` (2,) to a scene's extra geoms."""
        import mujoco

        # Shadow maps and reflections cost most of a software-rendered frame (0.7 s of 1 s at
        # 960x540 under llvmpipe, measured); the road's markings give depth enough.
        scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        d = self.centre[:, :2] - centre
        near = np.flatnonzero(np.hypot(d[:, 0], d[:, 1]) < _NEAR)
        box = mujoco.mjtGeom.mjGEOM_BOX
        for j in near[: max(scene.maxgeom - scene.ngeom, 0)]:
            mujoco.mjv_initGeom(
                scene.geoms[scene.ngeom], box, self.size[j], self.centre[j], self.mat[j],
                self.rgba[j],
            )  # fmt: skip
            scene.ngeom += 1


# The ghosts' outline: the car's lower body (with its bumpers) and its cabin, each a box of
# edges. A see-through solid ghost stacks its 33 geoms' opacity into an orange car that hides
# the real one (1.2 m apart at 5 m/s with 5 steps of delay); edges leave it in view.
_OUTLINE_PARTS = (("body_", "bumper_"), ("glasshouse", "roof"))
# [px]. Lines, unlit: the meaning's own colour, and no measurable render time (capsules 2.5 cm
# thick added 5.7 ms to a 13.7 ms frame at 960x540, measured).
_OUTLINE_WIDTH = 3.0
# The 12 edges of a box, as pairs of its 8 corners (corner k: bit 0 x, bit 1 y, bit 2 z).
_BOX_EDGES = [(a, a | bit) for bit in (1, 2, 4) for a in range(8) if not a & bit]


def _outline(vehicle: Any) -> np.ndarray:
    """The edges (m, 2, 3) [m] of the car's outline at rest, from the point at CG height."""
    from testbed.review.recording import rest_geoms

    geoms = [g for g in rest_geoms(vehicle) if g[1] == "box"]
    edges = []
    for prefixes in _OUTLINE_PARTS:
        part = [g for g in geoms if g[0].startswith(prefixes)]
        if not part:
            continue
        corners = []
        for _, _, size, pos, quat, _ in part:
            signs = np.array([[(k >> b & 1) * 2 - 1 for b in range(3)] for k in range(8)])
            local = signs * np.asarray(size, dtype=float)
            w, u = float(quat[0]), np.asarray(quat[1:], dtype=float)
            rotated = local + 2.0 * np.cross(u, np.cross(u, local) + w * local)
            corners.append(rotated + np.asarray(pos, dtype=float))
        pts = np.vstack(corners)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        box = np.array([[(hi if k >> b & 1 else lo)[b] for b in range(3)] for k in range(8)])
        edges += [(box[a], box[b]) for a, b in _BOX_EDGES]
    return np.array(edges, dtype=float).reshape(-1, 2, 3)


class _Ghosts:
    """The ghost cars at the delayed and predicted states, as outlines in their colours.

    The poses are the recording's (:func:`testbed.review.recording.ghost_poses`): at a step a
    ghost stands at its latest pose, and it is not drawn before its state first exists. Each
    is the outline of the car's body and cabin (:func:`_outline`), lines in its meaning's
    colour, so that the car under it keeps its own colours.
    """

    def __init__(self, runlog: Any, path: Any, vehicle: Any) -> None:
        from testbed.review.palette import MEANINGS
        from testbed.review.recording import ghost_poses

        self.poses = ghost_poses(runlog, path, vehicle.lateral.l_s)
        self.edges = _outline(vehicle)
        self.height = float(vehicle.body.cg_height)
        self.rgba = {
            kind: np.array([*(c / 255 for c in MEANINGS[kind]), 1.0], np.float32)
            for kind in self.poses
        }

    def at(self, step: int) -> dict[str, tuple[np.ndarray, float]]:
        """Each ghost's position (2,) [m] and yaw [rad] at ``step``; none before it exists."""
        out = {}
        for kind, (steps, pos, yaw) in self.poses.items():
            k = int(np.searchsorted(steps, step, side="right")) - 1
            if k >= 0:
                out[kind] = (pos[k], float(yaw[k]))
        return out

    def world_edges(self, step: int) -> dict[str, np.ndarray]:
        """Each ghost's outline (m, 2, 3) in the world [m] at ``step``."""
        out = {}
        for kind, (xy, yaw) in self.at(step).items():
            c, s = math.cos(yaw), math.sin(yaw)
            rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            out[kind] = self.edges @ rz.T + (xy[0], xy[1], self.height)
        return out

    def add(self, scene: Any, step: int) -> None:
        """Add the ghosts at ``step`` to a scene's extra geoms (as room allows)."""
        import mujoco

        line = mujoco.mjtGeom.mjGEOM_LINE
        size, eye = np.zeros(3), np.eye(3).ravel()
        for kind, edges in self.world_edges(step).items():
            for a, b in edges[: max(scene.maxgeom - scene.ngeom, 0)]:
                geom = scene.geoms[scene.ngeom]
                mujoco.mjv_initGeom(geom, line, size, a, eye, self.rgba[kind])
                mujoco.mjv_connector(geom, line, _OUTLINE_WIDTH, a, b)
                scene.ngeom += 1


class _Replay:
    """The scene model and the joint configuration of every step of a run."""

    def __init__(self, runlog: Any, path: Any, vehicle: Any) -> None:
        import mujoco

        from testbed.plant import suv
        from testbed.review.car import car_joints

        self.model = suv.build_model(vehicle, path=path)
        self.data = mujoco.MjData(self.model)
        df = runlog.frame
        self.columns = {
            c: df[c].to_numpy(dtype=float)
            for c in ("time", "y_L", "pred_y_L", "d_O", "d_I", "cmd_applied_step")
        }
        xy = df[["pos_x", "pos_y"]].to_numpy(dtype=float)
        yaw = df["yaw"].to_numpy(dtype=float)
        self.dt = float(runlog.meta.get("dt") or 0.05)
        self.joints = car_joints(
            vehicle, xy, yaw, df["r"].to_numpy(float), df["steer"].to_numpy(float), self.dt,
            self.model,
        )  # fmt: skip
        self.xy, self.yaw = xy, yaw
        self.boxes = _RoadBoxes(_road_boxes(path, xy))
        self.option = mujoco.MjvOption()
        self.option.geomgroup[1] = 0  # the scene's straight markings: replaced by the road's
        self.option.geomgroup[3] = 0  # the tyres' contact ellipsoids
        self.chassis = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "chassis")

    def pose(self, i: int) -> None:
        import mujoco

        self.data.qpos[:] = self.joints.qpos[i]
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)


def _chase_camera(cam: Any, xy: np.ndarray, heading: float) -> None:
    import mujoco

    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    ahead = 1.5
    cam.lookat[:] = (xy[0] + ahead * math.cos(heading), xy[1] + ahead * math.sin(heading), 0.9)
    cam.distance = 11.0
    # Behind and a little to the left: the car's side and its wheels show.
    cam.azimuth = math.degrees(heading) - 22.0
    cam.elevation = -14.0


def _font(size: int) -> Any:
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow without FreeType sizes
        return ImageFont.load_default()


class _Overlay:
    """The overlay of every frame: a panel with the time, y_L and the delays, and a strip chart.

    What does not change from frame to frame (the panels, the title, the chart's curves and
    caption) is drawn once, by Pillow, on a black and on a white copy of its box: drawing blends
    linearly with what is under it, so that box of a frame becomes ``frame * k / 255 + c`` (c the
    black copy, k the white one less it), a few NumPy operations. Only the changing text and
    the chart's time cursor are drawn per frame.
    """

    def __init__(
        self, replay: _Replay, title: str, width: int, height: int, ghosts: tuple[str, ...] = ()
    ) -> None:
        from testbed.review.palette import MEANINGS

        cols = replay.columns
        self.replay = replay
        w, h = width, height
        self.big, small = _font(max(14, h // 28)), _font(max(12, h // 36))
        self.pad = pad = 10
        self.line_h = line_h = int(self.big.size * 1.3) if hasattr(self.big, "size") else 22
        self.colors = [MEANINGS["actual"], MEANINGS["d_O"], MEANINGS["d_I"]]
        # The panel, top left: the title, four lines that change, and with the ghosts their key;
        # wide enough for the title and the key (neither is cut at the panel's edge).
        key_text = "outlines: " + ", ".join(ghosts) if ghosts else ""
        widest = max(self.big.getlength(t) for t in (title, key_text, "d^O = 10 steps"))
        panel_w = min(max(int(w * 0.3), int(widest) + 2 * pad), w - 1)
        self.panel = (0, 0, panel_w, pad * 2 + line_h * (6 if ghosts else 5))

        def panel(draw: Any) -> None:
            draw.rectangle((0, 0, self.panel[2], self.panel[3]), fill=(0, 0, 0, _PANEL_ALPHA))
            draw.text((pad, pad), title, fill=(235, 235, 235, 255), font=self.big)
            if ghosts:
                x, y = float(pad), pad + 5 * line_h
                light = (235, 235, 235)
                key = [("outlines: ", light)]
                for k, kind in enumerate(ghosts):
                    key += [(", ", light)] if k else []
                    key.append((kind, MEANINGS[kind]))
                for text, color in key:
                    draw.text((x, y), text, fill=(*color, 255), font=self.big)
                    x += draw.textlength(text, font=self.big)

        # The strip chart of y_L over the whole run, bottom right: a title band (its key: the
        # series' names in their colours), the plot, a time axis band under it.
        y_all, pred = cols["y_L"], cols["pred_y_L"]
        cw, ch = int(w * 0.34), int(h * 0.2)
        x0, y0 = w - cw - pad, h - ch - pad
        self.chart = (x0, y0, x0 + cw, y0 + ch)
        finite = y_all[np.isfinite(y_all)]
        span = max(float(np.max(np.abs(finite))) if finite.size else 1.0, 0.05) * 1.1
        self.n = n = max(len(y_all) - 1, 1)
        self.cw = cw
        small_h = int(small.size * 1.25) if hasattr(small, "size") else 14
        top, bottom = small_h + 6, ch - small_h - 4  # the plot's rows within the chart
        mid, half = (top + bottom) / 2, max((bottom - top) / 2, 1.0)
        times = np.asarray(cols["time"], dtype=float)
        duration = float(times[-1]) if len(times) and np.isfinite(times[-1]) else 0.0

        def to_px(k: np.ndarray, v: np.ndarray) -> list[tuple[float, float]]:
            return list(zip(k / n * cw, mid - v / span * half, strict=True))

        def chart(draw: Any) -> None:
            # Opaque: the scene's lines (the reference, a lane dash) must not look like data.
            draw.rectangle((0, 0, cw, ch), fill=(0, 0, 0, 255))
            zero = to_px(np.array([0, n]), np.zeros(2))
            draw.line(zero, fill=(*MEANINGS["reference"], 255), width=1)
            good = np.isfinite(y_all)
            ks = np.arange(len(y_all))
            # The actual wide, the prediction on top of it, narrower: both show where they meet.
            draw.line(to_px(ks[good], y_all[good]), fill=(*MEANINGS["actual"], 255), width=3)
            applied = cols["cmd_applied_step"]
            ok = (applied >= 0) & np.isfinite(pred)
            if np.count_nonzero(ok) > 1:
                order = np.argsort(applied[ok])
                draw.line(to_px(applied[ok][order], pred[ok][order]),
                          fill=(*MEANINGS["predicted"], 255), width=2)  # fmt: skip
            # The title band over the curves, so that no curve runs through the title.
            draw.rectangle((0, 0, cw, top - 2), fill=(0, 0, 0, 255))
            x = 6.0
            light = (220, 220, 220)
            for text, color in (
                ("y_L actual", MEANINGS["actual"]),
                (", ", light),
                ("predicted", MEANINGS["predicted"]),
                (f" [m], ±{span:.2f} m", light),
            ):
                draw.text((x, 3), text, fill=(*color, 255), font=small)
                x += draw.textlength(text, font=small)
            # The time axis: a tick and its time in seconds, at most about five.
            if duration > 0:
                step = next((d for d in _TIME_TICKS if duration / d <= 5), _TIME_TICKS[-1])
                for t in np.arange(0.0, duration + 1e-9, step):
                    px = t / duration * cw
                    draw.line([(px, bottom), (px, bottom + 3)], fill=(*light, 255), width=1)
                    label = f"{t:g} s"
                    tw = draw.textlength(label, font=small)
                    lx = min(max(px - tw / 2, 2.0), cw - tw - 2)
                    draw.text((lx, bottom + 3), label, fill=(*light, 255), font=small)

        self.static = [
            (self._slices(box, w, h), *_blend_terms(box, draw))
            for box, draw in ((self.panel, panel), (self.chart, chart))
        ]

    @staticmethod
    def _slices(box: tuple[int, int, int, int], w: int, h: int) -> tuple[slice, slice]:
        # Pillow's rectangles include their last row and column.
        return slice(box[1], min(box[3] + 1, h)), slice(box[0], min(box[2] + 1, w))

    def draw(self, frame: np.ndarray, i: int) -> None:
        """Draw the overlay of frame ``i`` on ``frame`` (height, width, 3) uint8, in place."""
        from PIL import Image, ImageDraw

        for (rows, cols), k, c in self.static:
            box = frame[rows, cols]
            box[:] = (box * k[: box.shape[0], : box.shape[1]] + 127) // 255 + c[
                : box.shape[0], : box.shape[1]
            ]
        v = self.replay.columns
        step = int(self.replay.joints.steps[i])
        d_o, d_i = int(v["d_O"][step]), int(v["d_I"][step])
        lines = [
            (f"t = {v['time'][step]:.2f} s", (235, 235, 235)),
            (f"y_L = {float(v['y_L'][step]):+.3f} m", self.colors[0]),
            (f"d^O = {d_o if d_o >= 0 else '-'} steps", self.colors[1]),
            (f"d^I = {d_i if d_i >= 0 else '-'} steps", self.colors[2]),
        ]
        rows, cols = self.static[0][0]
        img = Image.fromarray(frame[rows, cols])
        draw = ImageDraw.Draw(img, "RGBA")
        for k, (text, color) in enumerate(lines, start=1):
            draw.text((self.pad, self.pad + k * self.line_h), text, fill=(*color, 255),
                      font=self.big)  # fmt: skip
        frame[rows, cols] = np.asarray(img)
        # The time cursor: a see-through white line across the chart.
        rows, cols = self.static[1][0]
        x = int(step / self.n * self.cw) + cols.start  # Pillow truncates, as it drew it
        if x < frame.shape[1]:
            line = frame[rows, x]
            line[:] = (line.astype(np.uint16) * 95 + 255 * 160 + 127) // 255


def _blend_terms(box: tuple[int, int, int, int], draw: Any) -> tuple[np.ndarray, np.ndarray]:
    """(k, c) (rows, cols, 3) uint16 of what ``draw`` does to a box: ``frame * k / 255 + c``."""
    from PIL import Image, ImageDraw

    size = (box[2] - box[0] + 1, box[3] - box[1] + 1)
    drawn = []
    for base in (0, 255):
        img = Image.new("RGB", size, (base, base, base))
        draw(ImageDraw.Draw(img, "RGBA"))
        drawn.append(np.asarray(img).astype(np.int32))
    black, white = drawn
    k = np.clip(white - black, 0, 255).astype(np.uint16)
    return k, black.astype(np.uint16)


def _title(meta: dict[str, Any]) -> str:
    return f"{meta.get('scenario', '')} · {meta.get('controller', '')} · seed {meta.get('seed', 0)}"


def _renderer(replay: _Replay, width: int, height: int, samples: int) -> Any:
    """An offscreen renderer of the replay's scene with ``samples`` per pixel of anti-aliasing."""
    import mujoco

    replay.model.vis.quality.offsamples = samples
    # An offscreen buffer of the frame's size: a larger one is cleared every frame for nothing
    # (a sixth of llvmpipe's render time at 960x540 in a 1280x720 buffer, measured).
    replay.model.vis.global_.offwidth, replay.model.vis.global_.offheight = width, height
    try:
        return mujoco.Renderer(replay.model, height, width)
    except Exception as exc:
        raise RuntimeError(
            f"no offscreen OpenGL context (MUJOCO_GL={os.environ.get('MUJOCO_GL', '')}): {exc}"
        ) from None


def render_video(
    runlog: Any,
    path: Any,
    vehicle: Any,
    out_file: Path | str,
    width: int = 960,
    height: int = 540,
    max_frames: int | None = None,
    samples: int = 0,
    ghosts: bool = False,
) -> VideoStats:
    """Render a run to an MP4, one frame per control step (real time).

    One renderer, scene, overlay and frame buffer serve every frame: per frame the car is posed,
    the scene updated, rendered into the buffer, the overlay's changing text drawn on it and
    the buffer written to ffmpeg's pipe as it is (H.264, x264's ``ultrafast`` preset, yuv420p).

    Args:
        runlog: the run (:class:`testbed.sim.loop.RunLog`).
        path: its reference path.
        vehicle: its vehicle parameter set.
        out_file: the ``.mp4`` to write (its directory must exist); written under a temporary
            name and renamed at the end.
        width: frame width [px] (≤ 1280, the scene's offscreen buffer).
        height: frame height [px] (≤ 720).
        max_frames: render only the first frames (tests).
        samples: multisample anti-aliasing per pixel, 0 to 16 (0: none; 4 smooths the edges
            but makes a software-rendered frame, llvmpipe, about three times as slow).
        ghosts: also draw the ghost cars at the delayed and predicted states (as the
            recording's World view does), each from the first step its state exists at.

    Raises:
        ValueError: for a directory that does not exist, a frame larger than the buffer or
            samples out of range.
        RuntimeError: when no OpenGL context can be made (the reason is in the message).
    """
    import imageio_ffmpeg
    import mujoco

    out_file = Path(out_file)
    if not out_file.parent.is_dir():
        raise ValueError(f"{out_file}: directory {out_file.parent} does not exist")
    if not (16 <= width <= 1280 and 16 <= height <= 720) or width % 2 or height % 2:
        raise ValueError(f"video size: {width}x{height}; allowed: even, up to 1280x720")
    if not 0 <= samples <= 16:
        raise ValueError(f"samples: {samples}; allowed: 0 to 16")
    t0 = time.perf_counter()
    replay = _Replay(runlog, path, vehicle)
    n = (
        len(replay.joints.steps)
        if max_frames is None
        else min(max_frames, len(replay.joints.steps))
    )
    fps = 1.0 / replay.dt
    renderer = _renderer(replay, width, height, samples)
    ghost_cars = _Ghosts(runlog, path, vehicle) if ghosts else None
    kinds = tuple(ghost_cars.poses) if ghost_cars is not None else ()
    overlay = _Overlay(replay, _title(runlog.meta), width, height, kinds)
    cam = mujoco.MjvCamera()
    frame = np.empty((height, width, 3), dtype=np.uint8)

    def write(tmp: Path) -> None:
        heading = float(replay.yaw[replay.joints.steps[0]]) if n else 0.0
        writer = imageio_ffmpeg.write_frames(
            str(tmp), (width, height), fps=fps, codec="libx264", pix_fmt_out="yuv420p",
            quality=7, macro_block_size=2, ffmpeg_log_level="error",
            output_params=["-preset", _PRESET],
        )  # fmt: skip
        writer.send(None)
        for i in range(n):
            replay.pose(i)
            step = replay.joints.steps[i]
            # The chase camera follows the heading smoothly (a 0.5 s lag), not every wobble.
            heading += (float(replay.yaw[step]) - heading) * min(1.0, replay.dt / 0.5)
            _chase_camera(cam, replay.xy[step], heading)
            renderer.update_scene(replay.data, camera=cam, scene_option=replay.option)
            if ghost_cars is not None:
                ghost_cars.add(renderer.scene, step)
            replay.boxes.add(renderer.scene, replay.xy[step])
            renderer.render(out=frame)
            overlay.draw(frame, i)
            writer.send(frame)
        writer.close()

    try:
        write_file(out_file, write)
    finally:
        renderer.close()
    return VideoStats(out_file, n, fps, time.perf_counter() - t0)


def first_frame(
    runlog: Any,
    path: Any,
    vehicle: Any,
    step: int,
    width: int = 960,
    height: int = 540,
    samples: int = 0,
    ghosts: bool = False,
) -> np.ndarray:
    """One frame (height, width, 3) at ``step`` as :func:`render_video` draws it (docs, tests)."""
    import mujoco

    replay = _Replay(runlog, path, vehicle)
    i = int(np.searchsorted(replay.joints.steps, step))
    i = min(i, len(replay.joints.steps) - 1)
    renderer = _renderer(replay, width, height, samples)
    with renderer:
        heading = float(replay.yaw[replay.joints.steps[i]])
        cam = mujoco.MjvCamera()
        replay.pose(i)
        _chase_camera(cam, replay.xy[replay.joints.steps[i]], heading)
        renderer.update_scene(replay.data, camera=cam, scene_option=replay.option)
        ghost_cars = _Ghosts(runlog, path, vehicle) if ghosts else None
        if ghost_cars is not None:
            ghost_cars.add(renderer.scene, int(replay.joints.steps[i]))
        replay.boxes.add(renderer.scene, replay.xy[replay.joints.steps[i]])
        image = renderer.render()
    kinds = tuple(ghost_cars.poses) if ghost_cars is not None else ()
    _Overlay(replay, _title(runlog.meta), width, height, kinds).draw(image, i)
    return image


def watch(runlog: Any, path: Any, vehicle: Any, speed: float = 1.0) -> str | None:
    """Replay a run in MuJoCo's viewer, synced once per control step; None, or why not.

    Args:
        runlog: the run.
        path: its reference path.
        vehicle: its vehicle parameter set.
        speed: playback speed (1 = real time).
    """
    import sys

    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        return "no display (DISPLAY and WAYLAND_DISPLAY unset)"
    import mujoco
    import mujoco.viewer

    replay = _Replay(runlog, path, vehicle)
    try:
        viewer = mujoco.viewer.launch_passive(replay.model, replay.data)
    except Exception as exc:
        return f"the MuJoCo viewer did not start: {exc}"
    with viewer:
        viewer.opt.geomgroup[1] = 0
        viewer.opt.geomgroup[3] = 0
        viewer.cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        viewer.cam.trackbodyid = replay.chassis
        viewer.cam.distance, viewer.cam.elevation = 12.0, -18.0
        start = time.perf_counter()
        for i in range(len(replay.joints.steps)):
            if not viewer.is_running():
                break
            with viewer.lock():
                replay.pose(i)
                viewer.user_scn.ngeom = 0
                replay.boxes.add(viewer.user_scn, replay.xy[replay.joints.steps[i]])
            viewer.sync()
            wait = start + (i + 1) * replay.dt / speed - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
    return None
