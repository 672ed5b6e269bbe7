"""The MuJoCo SUV's own visual geoms, and their poses at every step of a run.

The geoms are the compiled model's (``assets/suv/suv.xml`` shaped by the run's parameter set,
:func:`testbed.plant.suv.build_model`): boxes and cylinders of MuJoCo group 2, each with its
body, its pose in the body's frame and its material's colour. The poses come from MuJoCo's
forward kinematics (``mj_kinematics``) of a joint configuration built from the RunLog:

* chassis: the logged CG position and yaw, at the CG's static height, rolled by the parameter
  set's roll gradient times the lateral acceleration V r (V from the logged positions);
* suspension: each knuckle slides so that its wheel stays on the ground under that roll;
* steering: the logged road-wheel angle, split into the left and right angles by Ackermann;
* wheel spin: the distance driven over the wheel radius.

The RunLog holds no body roll of its own, so the roll is this steady-state estimate on either
plant (it is a picture of the run, not a measurement).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import mujoco
import numpy as np

from testbed.config.params import VehicleParams
from testbed.plant import suv

__all__ = [
    "CarGeometry",
    "CarJoints",
    "CarPoses",
    "car_geometry",
    "car_joints",
    "car_poses",
    "chassis_quaternion",
]

GRAVITY = 9.81
VISUAL_GROUP = 2
_BOX, _CYLINDER = int(mujoco.mjtGeom.mjGEOM_BOX), int(mujoco.mjtGeom.mjGEOM_CYLINDER)


@dataclass(frozen=True)
class CarGeometry:
    """The visual geoms of the SUV, grouped by the body that carries them.

    Attributes:
        model: the compiled MuJoCo model (for forward kinematics).
        bodies: names of the bodies with visual geoms (``chassis``, ``wheel_fl``, …).
        body_ids: (n_bodies,) their MuJoCo body ids.
        geoms: per body, a list of (name, kind ``box``/``cylinder``, size (3,), pos (3,),
            quat (4,) w-first, rgba (4,) in 0…1) in the body's frame; MuJoCo sizes (box
            half-sizes; cylinder radius and half-length).
    """

    model: mujoco.MjModel
    bodies: tuple[str, ...]
    body_ids: np.ndarray
    geoms: dict[str, list[tuple[str, str, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]]


@functools.lru_cache(maxsize=8)
def car_geometry(vehicle: VehicleParams) -> CarGeometry:
    """The SUV's visual geoms for a parameter set (cached: the model compiles once).

    Args:
        vehicle: the parameter set.
    """
    model = suv.build_model(vehicle)
    geoms: dict[str, list] = {}
    for g in range(model.ngeom):
        if model.geom_group[g] != VISUAL_GROUP or model.geom_type[g] not in (_BOX, _CYLINDER):
            continue
        body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[g]))
        mat = int(model.geom_matid[g])
        rgba = model.mat_rgba[mat].copy() if mat >= 0 else model.geom_rgba[g].copy()
        kind = "box" if model.geom_type[g] == _BOX else "cylinder"
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}"
        geoms.setdefault(body, []).append(
            (name, kind, model.geom_size[g].copy(), model.geom_pos[g].copy(),
             model.geom_quat[g].copy(), rgba)
        )  # fmt: skip
    bodies = tuple(geoms)
    ids = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in bodies])
    return CarGeometry(model, bodies, ids, geoms)


@dataclass(frozen=True)
class CarPoses:
    """World poses of the bodies with visual geoms, one row per step.

    Attributes:
        steps: (n,) the steps with a finite pose.
        position: (n, n_bodies, 3) body origins [m].
        quaternion: (n, n_bodies, 4) orientations, x-y-z-w (Rerun's order).
        roll: (n,) chassis roll [rad], positive left side up.
    """

    steps: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray
    roll: np.ndarray


def chassis_quaternion(yaw: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """(n, 4) w-first quaternions of yaw about z then roll about the body's x."""
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    return np.column_stack([cy * cr, cy * sr, sy * sr, sy * cr])


def _speed(xy: np.ndarray, dt: float) -> np.ndarray:
    if len(xy) < 2 or not dt > 0:
        return np.zeros(len(xy))
    return np.hypot(*np.gradient(xy, dt, axis=0).T)


@dataclass(frozen=True)
class CarJoints:
    """The SUV's joint configuration at each step with a finite pose.

    Attributes:
        steps: (n,) the steps.
        qpos: (n, nq) MuJoCo joint positions of :func:`car_geometry`'s model.
        roll: (n,) chassis roll [rad], positive left side up.
    """

    steps: np.ndarray
    qpos: np.ndarray
    roll: np.ndarray


def car_joints(
    vehicle: VehicleParams,
    xy: np.ndarray,
    yaw: np.ndarray,
    yaw_rate: np.ndarray,
    steer: np.ndarray,
    dt: float,
    model: mujoco.MjModel | None = None,
) -> CarJoints:
    """The joint positions that put the SUV at each logged pose (module docstring).

    Args:
        vehicle: the parameter set (roll gradient, wheelbase, track, wheel radius, CG height).
        xy: (n, 2) CG positions [m].
        yaw: (n,) yaw [rad].
        yaw_rate: (n,) yaw rate r [rad/s] (NaN taken as 0).
        steer: (n,) road-wheel angle of the bicycle model [rad] (NaN taken as 0).
        dt: control period [s].
        model: a model with the SUV's joints (the scene with the road, say); the car's own
            when None.
    """
    model = model if model is not None else car_geometry(vehicle).model
    body, lat = vehicle.body, vehicle.lateral
    xy, yaw = np.asarray(xy, dtype=float), np.asarray(yaw, dtype=float)
    ok = np.all(np.isfinite(xy), axis=1) & np.isfinite(yaw)
    steps = np.flatnonzero(ok)
    xy, yaw = xy[ok], yaw[ok]
    r = np.nan_to_num(np.asarray(yaw_rate, dtype=float)[ok])
    delta = np.nan_to_num(np.asarray(steer, dtype=float)[ok])
    roll = np.radians(body.roll_gradient) * _speed(xy, dt) * r / GRAVITY
    driven = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])[: len(xy)]
    wb, half_t = lat.wheelbase, body.track_front / 2
    tan_d = np.tan(delta)

    def adr(joint: str) -> int:
        return int(model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)])

    qpos = np.tile(model.qpos0, (len(steps), 1))
    root = adr("root")
    qpos[:, root] = xy[:, 0]
    qpos[:, root + 1] = xy[:, 1]
    qpos[:, root + 2] = body.cg_height
    qpos[:, root + 3 : root + 7] = chassis_quaternion(yaw, roll)
    qpos[:, adr("steer_fl")] = np.arctan2(wb * tan_d, wb - half_t * tan_d)
    qpos[:, adr("steer_fr")] = np.arctan2(wb * tan_d, wb + half_t * tan_d)
    rest = body.wheel_radius - body.cg_height  # wheel centre below the CG [m]
    tracks = {"f": body.track_front, "r": body.track_rear}
    for c in suv.CORNERS:
        qpos[:, adr(f"spin_{c}")] = driven / body.wheel_radius
        y_w = (1.0 if c[1] == "l" else -1.0) * tracks[c[0]] / 2
        # The knuckle slides along the rolled chassis z so that the wheel centre stays at its
        # rest height above the ground.
        qpos[:, adr(f"suspension_{c}")] = (rest - y_w * np.sin(roll)) / np.cos(roll) - rest
    return CarJoints(steps, qpos, roll)


def car_poses(
    vehicle: VehicleParams,
    xy: np.ndarray,
    yaw: np.ndarray,
    yaw_rate: np.ndarray,
    steer: np.ndarray,
    dt: float,
) -> CarPoses:
    """The bodies' world poses at each step with a finite pose (arguments of :func:`car_joints`)."""
    geo = car_geometry(vehicle)
    model = geo.model
    data = mujoco.MjData(model)
    joints = car_joints(vehicle, xy, yaw, yaw_rate, steer, dt, model)
    n = len(joints.steps)
    # Only MuJoCo's forward kinematics per step; the bodies are picked out once at the end.
    xpos = np.empty((n, model.nbody, 3))
    xquat = np.empty((n, model.nbody, 4))
    for i, qpos in enumerate(joints.qpos):
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        xpos[i] = data.xpos
        xquat[i] = data.xquat
    ids = geo.body_ids
    return CarPoses(joints.steps, xpos[:, ids], xquat[:, ids][..., [1, 2, 3, 0]], joints.roll)
