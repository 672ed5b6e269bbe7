"""A run's Rerun recording (``.rrd``), written after the run from its RunLog.

Everything is logged columnar (``send_columns``), one call per entity, so a run of a few
hundred steps records in a fraction of a second and never needs a viewer. Two timelines:
``step`` (sequence, the control step) and ``sim_time`` (duration [s]).

Entities (paths without the leading ``/`` that Rerun adds):

* ``world/road/edges``, ``world/road/lanes`` — the twin four-lane road's markings (static);
* ``world/reference`` — the reference path (static); ``world/trajectory`` — the driven CG
  path (static, the whole run);
* ``world/vehicle`` — the chassis pose (``Transform3D`` per step from ``pos_x, pos_y, yaw``)
  and ``world/vehicle/body``, a static box of the vehicle's body dimensions;
* ``states/<s>/{actual,measured,predicted}`` for ``s`` in β, r, ψ_L, y_L — on the actuator's
  time line as the paper's Fig. 7: at step ``j`` the true state, the delayed measurement the
  command applied at ``j`` was computed from (the ``meas_*`` row of ``cmd_stamp[j]``), and the
  prediction made for this instant (the ``pred_*`` row ``k`` with ``cmd_applied_step[k] == j``);
* ``controller/<s>/{measured,predicted}`` — the same on the controller's time line (row ``k``
  as the controller saw and predicted it at step ``k``);
* ``delays/d_O``, ``delays/d_I`` [steps]; ``steering/u_cmd``, ``steering/u_applied``,
  ``steering/steer`` [rad].

A series with no finite value (β of a 3-state controller's prediction, say) is not logged,
and the default blueprint shows only what was logged (:func:`blueprint_layout`). Reading back:
:func:`read_recording_summary` (rows per entity) and :func:`read_blueprint_contents` (what the
file's blueprint shows); :func:`spawn_viewer` opens a file.

Determinism: the recording id and name derive from the run's metadata, no recording
properties with wall-clock start times are sent, and the blueprint's view and container ids
derive from their names. Rerun still stamps every row and chunk with a time-based id (TUID)
and gives the blueprint store a random id, so two files of one RunLog are identical in
content (``rerun rrd compare`` passes) but not byte for byte.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import uuid
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from testbed.config.params import BodyParams, VehicleParams
from testbed.plant.lateral_model import STATE_NAMES_4
from testbed.plant.road import ReferencePath
from testbed.sim.loop import RunLog

__all__ = [
    "REQUIRED_COLUMNS",
    "SERIES_COLORS",
    "STATE_LABELS",
    "blueprint_layout",
    "read_blueprint_contents",
    "read_recording_summary",
    "recording_id",
    "spawn_viewer",
    "write_recording",
]

STATE_LABELS = {"beta": "β [rad]", "r": "r [rad/s]", "psi_L": "ψ_L [rad]", "y_L": "y_L [m]"}
SERIES_COLORS = {
    "actual": (40, 40, 40),
    "measured": (230, 120, 20),
    "predicted": (30, 110, 220),
    "d_O": (200, 60, 60),
    "d_I": (60, 140, 60),
    "u_cmd": (30, 110, 220),
    "u_applied": (230, 120, 20),
    "steer": (40, 40, 40),
}
REQUIRED_COLUMNS = (
    "step",
    "time",
    *STATE_NAMES_4,
    *(f"meas_{s}" for s in STATE_NAMES_4),
    *(f"pred_{s}" for s in STATE_NAMES_4),
    "d_O",
    "d_I",
    "u_cmd",
    "u_applied",
    "steer",
    "cmd_stamp",
    "cmd_applied_step",
    "pos_x",
    "pos_y",
    "yaw",
)
# A fixed namespace so that blueprint ids are the same on every machine and run.
_ID_NAMESPACE = uuid.UUID("5b0f6a52-43d1-4c1e-9a8e-7d5a2b1c9e30")


def recording_id(runlog: RunLog, application_id: str = "testbed") -> str:
    """A recording id that is a function of the run's metadata only.

    Args:
        runlog: the run.
        application_id: the Rerun application id.

    Returns:
        ``<controller>-seed<seed>-<12 hex digits of the metadata's SHA-256>``.
    """
    meta = runlog.meta
    canonical = json.dumps(
        {"application_id": application_id, **meta}, sort_keys=True, default=str
    ).encode()
    digest = hashlib.sha256(canonical).hexdigest()[:12]
    controller = str(meta.get("controller", "run"))
    return f"{controller}-seed{meta.get('seed', 0)}-{digest}"


def _series(step: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop non-finite samples; keep the steps in increasing order."""
    keep = np.isfinite(values)
    order = np.argsort(step[keep], kind="stable")
    return step[keep][order], values[keep][order]


def _scalar_series(runlog: RunLog) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every scalar entity → (steps (n,), values (n,)), only those with a finite sample."""
    df = runlog.frame
    n = len(df)
    step = np.arange(n, dtype=np.int64)
    cmd_stamp = df["cmd_stamp"].to_numpy(dtype=np.int64)
    applied_at = df["cmd_applied_step"].to_numpy(dtype=np.int64)
    used = (cmd_stamp >= 0) & (cmd_stamp < n)
    reached = (applied_at >= 0) & (applied_at < n)
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for s in STATE_NAMES_4:
        actual = df[s].to_numpy(dtype=float)
        meas = df[f"meas_{s}"].to_numpy(dtype=float)
        pred = df[f"pred_{s}"].to_numpy(dtype=float)
        out[f"states/{s}/actual"] = _series(step, actual)
        out[f"states/{s}/measured"] = _series(step[used], meas[cmd_stamp[used]])
        out[f"states/{s}/predicted"] = _series(applied_at[reached], pred[reached])
        out[f"controller/{s}/measured"] = _series(step, meas)
        out[f"controller/{s}/predicted"] = _series(step, pred)
    for name in ("d_O", "d_I"):
        d = df[name].to_numpy(dtype=float)
        out[f"delays/{name}"] = _series(step, np.where(d >= 0, d, np.nan))
    for name in ("u_cmd", "u_applied", "steer"):
        out[f"steering/{name}"] = _series(step, df[name].to_numpy(dtype=float))
    return {k: v for k, v in out.items() if len(v[0]) > 0}


def _view_id(name: str) -> uuid.UUID:
    return uuid.uuid5(_ID_NAMESPACE, name)


def _with_id(part: Any, name: str) -> Any:
    # Blueprint parts get a random uuid4 on construction; a name-derived one keeps the
    # blueprint's content the same from one file to the next.
    part.id = _view_id(name)
    return part


def _blueprint(layout: dict[str, list[str]]) -> rrb.Blueprint:
    """The default blueprint: the world on the left, the time series on the right."""
    views: dict[str, Any] = {}
    for title, contents in layout.items():
        if title == "World":
            views[title] = _with_id(
                rrb.Spatial3DView(name=title, origin="world", contents=contents), title
            )
        else:
            views[title] = _with_id(
                rrb.TimeSeriesView(name=title, origin="/", contents=contents), title
            )
    actuator = [v for t, v in views.items() if t.startswith("Actuator time")]
    controller = [v for t, v in views.items() if t.startswith("Controller time")]
    signals = [v for t, v in views.items() if t.startswith(("Delays", "Steering"))]
    tabs = []
    if actuator:
        tabs.append(_with_id(rrb.Grid(*actuator, *signals, name="Actuator time"), "tab:actuator"))
    if controller:
        tabs.append(_with_id(rrb.Grid(*controller, name="Controller time"), "tab:controller"))
    right = _with_id(rrb.Tabs(*tabs), "tabs") if tabs else None
    parts = [views["World"]] + ([right] if right is not None else [])
    root = _with_id(rrb.Horizontal(*parts, column_shares=[2, 3][: len(parts)]), "root")
    return rrb.Blueprint(root, collapse_panels=False)


def blueprint_layout(runlog: RunLog) -> dict[str, list[str]]:
    """What the default blueprint shows: view title → entity paths (without leading ``/``).

    Args:
        runlog: the run.

    Returns:
        ``World``, one view per state on each time line, ``Delays [steps]`` and
        ``Steering [rad]``; a view is left out when none of its series has a finite sample.
    """
    logged = set(_scalar_series(runlog))
    layout: dict[str, list[str]] = {"World": _world_entities(runlog)}
    for s in STATE_NAMES_4:
        for prefix, title in (("states", "Actuator time"), ("controller", "Controller time")):
            kinds = ("actual", "measured", "predicted")
            paths = [f"{prefix}/{s}/{k}" for k in kinds]
            if prefix == "controller":
                # The true state belongs on both time lines: it is the same series.
                paths[0] = f"states/{s}/actual"
            paths = [p for p in paths if p in logged]
            if paths:
                layout[f"{title}: {STATE_LABELS[s]}"] = paths
    for title, prefix, names in (
        ("Delays [steps]", "delays", ("d_O", "d_I")),
        ("Steering [rad]", "steering", ("u_cmd", "u_applied", "steer")),
    ):
        paths = [f"{prefix}/{n}" for n in names if f"{prefix}/{n}" in logged]
        if paths:
            layout[title] = paths
    return layout


def _pose(runlog: RunLog) -> tuple[np.ndarray, np.ndarray]:
    """World CG positions (n, 2) [m] and yaw (n,) [rad]."""
    df = runlog.frame
    return df[["pos_x", "pos_y"]].to_numpy(dtype=float), df["yaw"].to_numpy(dtype=float)


def _world_entities(runlog: RunLog) -> list[str]:
    """The world entities a run logs: the trajectory needs two poses, the vehicle one."""
    xy, yaw = _pose(runlog)
    finite = np.all(np.isfinite(xy), axis=1)
    entities = ["world/road/edges", "world/road/lanes", "world/reference", "world/vehicle/body"]
    if np.count_nonzero(finite) >= 2:
        entities.append("world/trajectory")
    if np.any(finite & np.isfinite(yaw)):
        entities.append("world/vehicle")
    return entities


def _check(runlog: RunLog) -> None:
    missing = [c for c in REQUIRED_COLUMNS if c not in runlog.frame.columns]
    if missing:
        raise ValueError(f"runlog.frame: missing columns {', '.join(missing)}")
    if len(runlog.frame) == 0:
        raise ValueError("runlog.frame: no rows; a recording needs at least one step")


def _polylines(lines: Iterable[np.ndarray], z: float = 0.0) -> list[np.ndarray]:
    return [np.column_stack([ln[:, 0], ln[:, 1], np.full(len(ln), z)]) for ln in lines]


def _log_world(
    rec: rr.RecordingStream,
    runlog: RunLog,
    path: ReferencePath,
    body: BodyParams,
    times: np.ndarray,
) -> None:
    markings = path.lane_markings()
    edges = [v for k, v in sorted(markings.items()) if "/edge_" in k]
    lanes = [v for k, v in sorted(markings.items()) if "/lane_" in k]
    static: list[tuple[str, Any]] = [
        (
            "world/road/edges",
            rr.LineStrips3D(_polylines(edges), colors=(235, 235, 235), radii=0.08),
        ),
        (
            "world/road/lanes",
            rr.LineStrips3D(_polylines(lanes), colors=(200, 200, 120), radii=0.05),
        ),
        (
            "world/reference",
            rr.LineStrips3D(
                _polylines([np.column_stack([path.x, path.y])], z=0.02),
                colors=(30, 110, 220),
                radii=0.06,
            ),
        ),
        (
            "world/vehicle/body",
            rr.Boxes3D(
                half_sizes=[(body.length / 2, body.width / 2, body.height / 2)],
                centers=[(0.0, 0.0, body.height / 2)],
                colors=(220, 60, 40),
                fill_mode="solid",
            ),
        ),
    ]
    xy, yaw = _pose(runlog)
    finite = np.all(np.isfinite(xy), axis=1)
    if np.count_nonzero(finite) >= 2:
        static.append(
            (
                "world/trajectory",
                rr.LineStrips3D(_polylines([xy[finite]], z=0.04), colors=(220, 60, 40), radii=0.05),
            )
        )
    for entity, archetype in static:
        rec.log(entity, archetype, static=True)
    ok = finite & np.isfinite(yaw)
    half = yaw[ok] / 2
    quat = np.column_stack([np.zeros_like(half), np.zeros_like(half), np.sin(half), np.cos(half)])
    translation = np.column_stack([xy[ok], np.zeros(np.count_nonzero(ok))])
    if np.any(ok):
        rec.send_columns(
            "world/vehicle",
            indexes=_index(np.flatnonzero(ok), times),
            columns=rr.Transform3D.columns(translation=translation, quaternion=quat),
        )


def _index(steps: np.ndarray, times: np.ndarray) -> list[rr.TimeColumn]:
    """The two timelines for rows at ``steps`` (n,); ``times`` (n_steps,) [s] per step."""
    return [
        rr.TimeColumn("step", sequence=steps),
        rr.TimeColumn("sim_time", duration=times[steps]),
    ]


def _log_series(
    rec: rr.RecordingStream, series: dict[str, tuple[np.ndarray, np.ndarray]], times: np.ndarray
) -> None:
    for entity, (steps, values) in series.items():
        kind = entity.rsplit("/", 1)[-1]
        label = kind if not entity.startswith("controller/") else f"{kind} (at step k)"
        rec.log(
            entity,
            rr.SeriesLines(colors=SERIES_COLORS.get(kind, (120, 120, 120)), names=label),
            static=True,
        )
        rec.send_columns(
            entity, indexes=_index(steps, times), columns=rr.Scalars.columns(scalars=values)
        )


def write_recording(
    runlog: RunLog,
    path: ReferencePath,
    out_file: Path,
    vehicle: VehicleParams | None = None,
    application_id: str = "testbed",
) -> Path:
    """Write a run's Rerun recording, with its default blueprint.

    The file appears complete or not at all: it is written next to ``out_file`` under a
    temporary name and renamed at the end.

    Args:
        runlog: the run (any length ≥ 1, 3- or 4-state, early-stopped or not).
        path: the reference path the run followed.
        out_file: the ``.rrd`` to write; its directory must exist.
        vehicle: for the body box's dimensions (a mid-size SUV's when None).
        application_id: Rerun application id; recordings with one id share a blueprint.

    Returns:
        ``out_file``.

    Raises:
        ValueError: when the RunLog lacks a column, has no rows, or the directory is missing.
    """
    _check(runlog)
    out_file = Path(out_file)
    if not out_file.parent.is_dir():
        raise ValueError(f"{out_file}: directory {out_file.parent} does not exist")
    body = vehicle.body if vehicle is not None else BodyParams()
    times = runlog.frame["time"].to_numpy(dtype=float)
    series = _scalar_series(runlog)
    layout = blueprint_layout(runlog)
    meta = runlog.meta
    name = (
        " · ".join(str(meta[k]) for k in ("scenario", "controller") if meta.get(k) is not None)
        + f" · seed {meta.get('seed', 0)}"
    )
    # Rerun creates the file itself (with the usual permissions); the name is private to us.
    tmp = out_file.with_name(f".{out_file.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        # No properties: they carry the wall-clock start time, which would differ per file.
        rec = rr.RecordingStream(
            application_id, recording_id=recording_id(runlog, application_id), send_properties=False
        )
        rec.save(tmp, default_blueprint=_blueprint(layout))
        rec.send_recording_name(name)
        _log_world(rec, runlog, path, body, times)
        _log_series(rec, series, times)
        rec.flush()
        rec.disconnect()
        os.replace(tmp, out_file)
    finally:
        tmp.unlink(missing_ok=True)
    return out_file


def read_recording_summary(file: Path | str) -> dict[str, int]:
    """Rows per entity of a recording file (its first recording store).

    Args:
        file: an ``.rrd`` file.

    Returns:
        Entity path (as Rerun writes it, with a leading ``/``) → number of rows on the
        timelines over all its chunks; for an entity with static data only, its number of
        static rows (1 when logged once). Rerun's own ``/__properties`` entities are left out.

    Raises:
        ValueError: when the file does not exist or holds no recording.
    """
    file = Path(file)
    if not file.is_file():
        raise ValueError(f"{file}: no such recording file")
    reader = RrdReader(file)
    if not reader.recordings():
        raise ValueError(f"{file}: holds no recording store")
    temporal: dict[str, int] = {}
    static: dict[str, int] = {}
    for chunk in reader.stream().to_chunks():
        entity = chunk.entity_path
        if entity.startswith("/__"):
            continue
        target = static if chunk.is_static else temporal
        target[entity] = target.get(entity, 0) + chunk.num_rows
    # A series' static style row is not one of its samples: count it only when the entity
    # has nothing on the timelines.
    rows = {e: temporal.get(e, n) for e, n in static.items()} | temporal
    return dict(sorted(rows.items()))


def read_blueprint_contents(file: Path | str) -> list[str]:
    """The entity-path expressions the file's blueprint views show (e.g. ``+ /states/r/actual``).

    Args:
        file: an ``.rrd`` file written by :func:`write_recording`.

    Returns:
        Sorted, de-duplicated query expressions of all views of the first blueprint store.

    Raises:
        ValueError: when the file does not exist or holds no blueprint.
    """
    file = Path(file)
    if not file.is_file():
        raise ValueError(f"{file}: no such recording file")
    reader = RrdReader(file)
    blueprints = reader.blueprints()
    if not blueprints:
        raise ValueError(f"{file}: holds no blueprint store")
    exprs: set[str] = set()
    for chunk in reader.stream(store=blueprints[0]).to_chunks():
        batch = chunk.to_record_batch()
        for field, column in zip(batch.schema, batch.columns, strict=True):
            if field.name.endswith(":query"):
                for row in column.to_pylist():
                    exprs.update(row or [])
    return sorted(exprs)


def spawn_viewer(file: Path | str) -> bool:
    """Open a recording in the Rerun viewer, in the background.

    Args:
        file: the ``.rrd`` to open.

    Returns:
        True when the viewer was started; False, with the reason on stderr, when there is no
        display or no ``rerun`` executable.

    Raises:
        ValueError: when the file does not exist.
    """
    file = Path(file)
    if not file.is_file():
        raise ValueError(f"{file}: no such recording file")
    exe = Path(sys.executable).with_name("rerun")
    viewer = str(exe) if exe.is_file() else shutil.which("rerun")
    if viewer is None:
        print("spawn: no `rerun` executable next to Python or on PATH", file=sys.stderr)
        return False
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        print(
            f"spawn: no display (DISPLAY and WAYLAND_DISPLAY unset); open it elsewhere with "
            f"`rerun {file}`",
            file=sys.stderr,
        )
        return False
    try:
        subprocess.Popen(
            [viewer, str(file)],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
    except OSError as err:
        print(f"spawn: could not start {viewer}: {err}", file=sys.stderr)
        return False
    return True
