"""The review draws the run's car from the shape module, and it is the compiled model's car."""

import subprocess
import sys

import mujoco
import numpy as np
import pytest

from testbed.params import load_vehicle
from testbed.plant import suv
from testbed.plant.suv_shape import car_shape
from testbed.review.car import car_geometry, car_joints, car_poses

VEHICLES = ("hatchback", "cs55")


def _visual_geoms(model: mujoco.MjModel) -> dict[str, list[int]]:
    out: dict[str, list[int]] = {}
    kinds = (int(mujoco.mjtGeom.mjGEOM_BOX), int(mujoco.mjtGeom.mjGEOM_CYLINDER))
    for g in range(model.ngeom):
        if model.geom_group[g] == 2 and model.geom_type[g] in kinds:
            body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[g]))
            out.setdefault(body, []).append(g)
    return out


@pytest.mark.parametrize("name", VEHICLES)
def test_the_shape_is_the_compiled_models_geom_by_geom(name):
    vehicle = load_vehicle(name)
    model = suv.build_model(vehicle)
    shape = car_shape(vehicle)
    visual = _visual_geoms(model)
    assert shape.bodies == tuple(visual)
    for body, ids in visual.items():
        assert [g.name for g in shape.geoms[body]] == [
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in ids
        ]
        for geom, g in zip(shape.geoms[body], ids, strict=True):
            box = model.geom_type[g] == int(mujoco.mjtGeom.mjGEOM_BOX)
            assert geom.kind == ("box" if box else "cylinder"), geom.name
            np.testing.assert_allclose(geom.size, model.geom_size[g], atol=1e-12)
            np.testing.assert_allclose(geom.pos, model.geom_pos[g], atol=1e-12)
            np.testing.assert_allclose(geom.quat, model.geom_quat[g], atol=1e-7)
            np.testing.assert_allclose(geom.rgba, model.mat_rgba[model.geom_matid[g]], atol=1e-7)
    for i, c in enumerate(suv.CORNERS):
        knuckle = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"knuckle_{c}")
        np.testing.assert_allclose(shape.corner_pos[i], model.body_pos[knuckle], atol=1e-12)


@pytest.mark.parametrize("name", VEHICLES)
def test_the_poses_are_mujocos_forward_kinematics(name):
    vehicle = load_vehicle(name)
    model = suv.build_model(vehicle)
    data = mujoco.MjData(model)
    n, dt = 40, 0.05
    t = np.arange(n) * dt
    xy = np.column_stack([12.0 * t, 1.5 * np.sin(t)])
    yaw = 0.3 * np.sin(1.3 * t)
    r = np.gradient(yaw, dt)
    steer = 0.05 * np.sin(2.0 * t)
    xy[7] = np.nan  # a step without a pose is left out
    poses = car_poses(vehicle, xy, yaw, r, steer, dt)
    joints = car_joints(vehicle, xy, yaw, r, steer, dt, model)
    assert np.array_equal(poses.steps, joints.steps) and 7 not in poses.steps
    ids = [
        mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in car_geometry(vehicle).bodies
    ]
    assert np.ptp(poses.roll) > 0 and np.ptp(steer) > 0
    for i, qpos in enumerate(joints.qpos):
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(poses.position[i], data.xpos[ids], atol=1e-9)
        q = poses.quaternion[i][:, [3, 0, 1, 2]]  # x-y-z-w → w-first
        sign = np.sign(np.sum(q * data.xquat[ids], axis=1, keepdims=True))
        np.testing.assert_allclose(q * sign, data.xquat[ids], atol=1e-9)


def test_a_recording_neither_compiles_nor_imports_mujoco(tmp_path):
    code = (
        "import sys\n"
        "from testbed.config import load_scenario\n"
        "from testbed.sim.experiment import run_scenario\n"
        "s = load_scenario('linear-sim').with_overrides(duration=1.0)\n"
        f"r = run_scenario(s, 'lqr', 0, {str(tmp_path / 'run')!r}, rerun=True)\n"
        "assert r.metrics['recording'] == 'written', r.metrics['recording']\n"
        "print('mujoco' in sys.modules, 'testbed.plant.suv' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False False"
