"""The SUV's own visual geoms, and their poses at every step of a run, without MuJoCo.

The geoms are the run's car: :func:`testbed.plant.suv_shape.car_shape` of the run's parameter
set, the shape the MuJoCo plant is built from (boxes and cylinders of the model's visual group,
each with its body, its pose in the body's frame and its material's colour). The physics model
is not compiled for a recording. The poses are the SUV's kinematic chain (chassis → knuckle →
wheel, ``assets/suv/suv.xml``) evaluated for a joint configuration built from the RunLog:

* chassis: the logged CG position and yaw, at the CG's static height, rolled by the parameter
  set's roll gradient times the lateral acceleration V r (V from the logged positions);
* suspension: each knuckle slides so that its wheel stays on the ground under that roll;
* steering: the logged road-wheel angle, split into the left and right angles by Ackermann;
* wheel spin: the distance driven over the wheel radius.

The RunLog holds no body roll of its own, so the roll is this steady-state estimate on either
plant (it is a picture of the run, not a measurement). :func:`car_joints` puts the same
configuration into a MuJoCo model's joint positions, for the video, which renders the model.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from testbed.params import VehicleParams
from testbed.plant.suv_shape import CORNERS, car_shape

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


@dataclass(frozen=True)
class CarGeometry:
    """The visual geoms of the SUV, grouped by the body that carries them.

    Attributes:
        bodies: names of the bodies with visual geoms (``chassis``, ``wheel_fl``, …).
        geoms: per body, a list of (name, kind ``box``/``cylinder``, size (3,), pos (3,),
            quat (4,) w-first, rgba (4,) in 0…1) in the body's frame; MuJoCo sizes (box
            half-sizes; cylinder radius and half-length).
    """

    bodies: tuple[str, ...]
    geoms: dict[str, list[tuple[str, str, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]]


def car_geometry(vehicle: VehicleParams) -> CarGeometry:
    """The SUV's visual geoms for a parameter set (:func:`testbed.plant.suv_shape.car_shape`).

    Args:
        vehicle: the parameter set.
    """
    shape = car_shape(vehicle)
    geoms = {
        body: [(g.name, g.kind, g.size, g.pos, g.quat, g.rgba) for g in shape.geoms[body]]
        for body in shape.bodies
    }
    return CarGeometry(shape.bodies, geoms)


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
class _Configuration:
    """The SUV's joints at each step with a finite pose (module docstring), per corner fl…rr."""

    steps: np.ndarray  # (n,)
    xy: np.ndarray  # (n, 2) [m]
    quat: np.ndarray  # (n, 4) chassis, w first
    roll: np.ndarray  # (n,) [rad]
    suspension: np.ndarray  # (n, 4) knuckle slide along the chassis z [m]
    steer: np.ndarray  # (n, 4) knuckle angle about z [rad] (0 at the rear)
    spin: np.ndarray  # (n,) wheel angle about its y [rad]


def _configuration(
    vehicle: VehicleParams,
    xy: np.ndarray,
    yaw: np.ndarray,
    yaw_rate: np.ndarray,
    steer: np.ndarray,
    dt: float,
) -> _Configuration:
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
    angles = np.zeros((len(steps), 4))
    angles[:, 0] = np.arctan2(wb * tan_d, wb - half_t * tan_d)
    angles[:, 1] = np.arctan2(wb * tan_d, wb + half_t * tan_d)
    rest = body.wheel_radius - body.cg_height  # wheel centre below the CG [m]
    tracks = {"f": body.track_front, "r": body.track_rear}
    slide = np.zeros((len(steps), 4))
    for i, c in enumerate(CORNERS):
        y_w = (1.0 if c[1] == "l" else -1.0) * tracks[c[0]] / 2
        # The knuckle slides along the rolled chassis z so that the wheel centre stays at its
        # rest height above the ground.
        slide[:, i] = (rest - y_w * np.sin(roll)) / np.cos(roll) - rest
    quat = chassis_quaternion(yaw, roll)
    return _Configuration(steps, xy, quat, roll, slide, angles, driven / body.wheel_radius)


@dataclass(frozen=True)
class CarJoints:
    """The SUV's joint configuration at each step with a finite pose.

    Attributes:
        steps: (n,) the steps.
        qpos: (n, nq) MuJoCo joint positions of the model given to :func:`car_joints`.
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
    model: Any,
) -> CarJoints:
    """The MuJoCo joint positions that put the SUV at each logged pose (module docstring).

    Args:
        vehicle: the parameter set (roll gradient, wheelbase, track, wheel radius, CG height).
        xy: (n, 2) CG positions [m].
        yaw: (n,) yaw [rad].
        yaw_rate: (n,) yaw rate r [rad/s] (NaN taken as 0).
        steer: (n,) road-wheel angle of the bicycle model [rad] (NaN taken as 0).
        dt: control period [s].
        model: a ``mujoco.MjModel`` with the SUV's joints (the video's scene, say).
    """
    import mujoco

    conf = _configuration(vehicle, xy, yaw, yaw_rate, steer, dt)

    def adr(joint: str) -> int:
        return int(model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)])

    qpos = np.tile(model.qpos0, (len(conf.steps), 1))
    root = adr("root")
    qpos[:, root : root + 2] = conf.xy
    qpos[:, root + 2] = vehicle.body.cg_height
    qpos[:, root + 3 : root + 7] = conf.quat
    qpos[:, adr("steer_fl")] = conf.steer[:, 0]
    qpos[:, adr("steer_fr")] = conf.steer[:, 1]
    for i, c in enumerate(CORNERS):
        qpos[:, adr(f"spin_{c}")] = conf.spin
        qpos[:, adr(f"suspension_{c}")] = conf.suspension[:, i]
    return CarJoints(conf.steps, qpos, conf.roll)


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n, 4) Hamilton products a b of w-first quaternions."""
    aw, ax, ay, az = a.T
    bw, bx, by, bz = b.T
    return np.column_stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(n, 3) vectors v (n, 3) rotated by the w-first unit quaternions q (n, 4)."""
    w, u = q[:, :1], q[:, 1:]
    t = 2 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def _axis_quat(angle: np.ndarray, axis: int) -> np.ndarray:
    """(n, 4) w-first rotations by ``angle`` (n,) about the frame's x, y or z axis."""
    q = np.zeros((len(angle), 4))
    q[:, 0] = np.cos(angle / 2)
    q[:, 1 + axis] = np.sin(angle / 2)
    return q


def car_poses(
    vehicle: VehicleParams,
    xy: np.ndarray,
    yaw: np.ndarray,
    yaw_rate: np.ndarray,
    steer: np.ndarray,
    dt: float,
) -> CarPoses:
    """The bodies' world poses at each step with a finite pose (arguments of :func:`car_joints`).

    The kinematic chain of the shape (:mod:`testbed.plant.suv_shape`): the chassis at the CG on
    its free joint; each knuckle at its corner, slid along the chassis z and, at the front,
    turned about it; each wheel at its knuckle, spun about its y.
    """
    shape = car_shape(vehicle)
    conf = _configuration(vehicle, xy, yaw, yaw_rate, steer, dt)
    n = len(conf.steps)
    chassis_pos = np.column_stack([conf.xy, np.full(n, shape.cg_height)])
    bodies: dict[str, tuple[np.ndarray, np.ndarray]] = {"chassis": (chassis_pos, conf.quat)}
    spin = _axis_quat(conf.spin, 1)
    for i, c in enumerate(CORNERS):
        local = np.tile(shape.corner_pos[i], (n, 1))
        local[:, 2] += conf.suspension[:, i]
        knuckle_pos = chassis_pos + _rotate(conf.quat, local)
        knuckle_quat = _qmul(conf.quat, _axis_quat(conf.steer[:, i], 2))
        bodies[f"wheel_{c}"] = (knuckle_pos, _qmul(knuckle_quat, spin))
    position = np.stack([bodies[b][0] for b in shape.bodies], axis=1)
    quaternion = np.stack([bodies[b][1] for b in shape.bodies], axis=1)
    return CarPoses(conf.steps, position, quaternion[..., [1, 2, 3, 0]], conf.roll)
