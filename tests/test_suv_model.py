from pathlib import Path

import mujoco
import numpy as np
import pytest

from testbed.params import ASSETS, vehicle_from_dict
from testbed.plant import suv
from testbed.plant.base import InitialCondition, SensorNoise
from testbed.plant.mujoco.plant import MujocoPlant
from testbed.plant.road import LANE_WIDTH, lane_change

SCENES = sorted(ASSETS.glob("**/scene.xml"))


def _composite(model: mujoco.MjModel) -> tuple[float, np.ndarray, float]:
    """Total mass, CG (3,) and yaw inertia about the CG of the compiled model at qpos0."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    mass = model.body_mass[1:]
    com = data.xipos[1:]
    total = float(mass.sum())
    cg = (mass[:, None] * com).sum(axis=0) / total
    i_zz = 0.0
    for b in range(1, model.nbody):
        rot = data.ximat[b].reshape(3, 3)
        inertia = rot @ np.diag(model.body_inertia[b]) @ rot.T
        dx, dy = data.xipos[b, :2] - cg[:2]
        i_zz += inertia[2, 2] + model.body_mass[b] * (dx * dx + dy * dy)
    return total, cg, i_zz


def _preview_steering(state: np.ndarray) -> float:
    # A plain preview-point controller, enough to drive the lane change.
    return float(-0.08 * state[3] - 0.6 * state[2])


def test_there_is_a_scene():
    assert SCENES, "no scene.xml under assets/"


@pytest.mark.parametrize("scene", SCENES, ids=lambda p: str(p.relative_to(ASSETS)))
@pytest.mark.parametrize(("name", "speed"), [("hatchback", 5.0), ("cs55", 3.5)])
@pytest.mark.parametrize("tyre_mode", ["magic-formula", "native"])
def test_every_scene_steps_a_20s_lane_change_without_warning(
    scene: Path, name, speed, tyre_mode, request
):
    vehicle = request.getfixturevalue(name)
    path = lane_change()
    plant = MujocoPlant(
        vehicle,
        path,
        speed,
        SensorNoise.none(),
        InitialCondition(offset=0.0),
        tyre_mode=tyre_mode,
        scene=scene,
    )
    plant.reset(0)
    for _ in range(round(20.0 / plant.dt)):
        plant.step(_preview_steering(plant.measure()))
        assert plant.warning is None, plant.warning
    assert np.all(np.isfinite(plant.data.qpos)) and np.all(np.isfinite(plant.data.qvel))
    assert plant.data.warning.number.sum() == 0
    # It drove the lane change: one lane to the left, on the path, at the scenario speed.
    x, y, _ = plant.pose()
    assert x > 0.9 * speed * 20.0
    assert abs(y - LANE_WIDTH) < 0.3
    assert plant.forward_speed() == pytest.approx(speed, rel=0.02)


@pytest.mark.parametrize("name", ["hatchback", "cs55"])
def test_mass_yaw_inertia_cg_and_geometry_match_the_set(name, request):
    vehicle = request.getfixturevalue(name)
    lat, body = vehicle.lateral, vehicle.body
    model = suv.build_model(vehicle)
    total, cg, i_zz = _composite(model)
    assert total == pytest.approx(lat.m, rel=0.01)
    assert i_zz == pytest.approx(lat.I_z, rel=0.01)
    assert cg[2] == pytest.approx(body.cg_height, rel=0.01)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    wheel = {c: data.xpos[model.body(f"wheel_{c}").id] - cg for c in suv.CORNERS}
    assert wheel["fl"][0] == pytest.approx(lat.l_f, abs=1e-3)
    assert wheel["rr"][0] == pytest.approx(-lat.l_r, abs=1e-3)
    assert wheel["fl"][1] - wheel["fr"][1] == pytest.approx(body.track_front, abs=1e-6)
    assert wheel["rl"][1] - wheel["rr"][1] == pytest.approx(body.track_rear, abs=1e-6)
    np.testing.assert_allclose(model.geom("tyre_fl").size[[0, 2]], body.wheel_radius)


@pytest.mark.parametrize("name", ["hatchback", "cs55"])
def test_static_axle_loads_follow_lf_lr(name, request):
    vehicle = request.getfixturevalue(name)
    lat = vehicle.lateral
    plant = MujocoPlant(vehicle, lane_change(), 0.0, SensorNoise.none())
    loads = plant.wheel_loads()
    weight = lat.m * suv.GRAVITY
    assert loads.sum() == pytest.approx(weight, rel=0.01)
    assert loads[:2].sum() / weight == pytest.approx(lat.l_r / lat.wheelbase, rel=0.02)
    assert loads[2:].sum() / weight == pytest.approx(lat.l_f / lat.wheelbase, rel=0.02)
    # The springs are preloaded for this load: the car rests near zero suspension travel.
    travel = [plant.data.joint(f"suspension_{c}").qpos[0] for c in suv.CORNERS]
    assert np.max(np.abs(travel)) < 0.1 * vehicle.body.suspension_travel


def _as_dict(vehicle) -> dict:
    from dataclasses import asdict

    return {"name": vehicle.name, "lateral": asdict(vehicle.lateral), "body": asdict(vehicle.body)}


@pytest.mark.parametrize(
    ("table", "key", "value"),
    [
        ("lateral", "c_f", None),
        ("lateral", "c_f", -1.0),
        ("lateral", "I_z", 10.0),
        ("body", "wheel_mass", 400.0),
        ("body", "wheel_radius", 0.0),
        ("body", "roll_gradient", 0.0),
        # Softer than the CS55's springs alone (9.6 deg/g): no anti-roll bar can give it.
        ("body", "roll_gradient", 12.0),
        ("body", "roll_stiffness_front_share", 1.0),
        # The front springs alone give 32 % of the roll stiffness of 5 deg/g.
        ("body", "roll_stiffness_front_share", 0.2),
    ],
)
def test_bad_parameter_set_names_the_key(cs55, table, key, value):
    data = _as_dict(cs55)
    if value is None:
        del data[table][key]
    else:
        data[table][key] = value
    with pytest.raises(ValueError, match=rf"{table}\.{key}"):
        suv.build_model(vehicle_from_dict(data, "bad.toml"))


def test_mjcf_that_fails_to_compile_names_the_file_and_mujoco_message(cs55, broken_scene):
    with pytest.raises(ValueError) as err:
        suv.build_model(cs55, broken_scene)
    message = str(err.value)
    assert str(broken_scene) in message
    assert "no_such_joint" in message
    assert "failed to compile" in message


def test_mjcf_that_is_not_an_suv_names_the_file(cs55, not_an_suv_scene):
    with pytest.raises(ValueError, match=r"box_scene\.xml.*chassis"):
        suv.build_model(cs55, not_an_suv_scene)


def test_mjcf_that_does_not_parse_names_the_file(cs55, tmp_path):
    path = tmp_path / "garbled.xml"
    path.write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(ValueError, match=r"garbled\.xml.*failed to load"):
        suv.build_model(cs55, path)


@pytest.mark.parametrize("name", ["cs55", "hatchback"])
def test_visual_body_is_massless_contactless_and_in_one_piece(name):
    from testbed.params import load_vehicle
    from testbed.plant.suv_visual import CHASSIS_GEOMS

    vehicle = load_vehicle(name)
    model = suv.build_model(vehicle)
    lay = suv.layout(vehicle)
    chassis = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "chassis")
    # The visual geoms change neither mass nor contacts: the body masses are the layout's.
    assert model.body_mass[chassis] == pytest.approx(lay.chassis_mass)
    visual = [g for g in range(model.ngeom) if model.geom_group[g] == 2]
    assert len(visual) >= 30
    assert not np.any(model.geom_contype[visual]) and not np.any(model.geom_conaffinity[visual])
    # No floating parts: every chassis box touches another one (boxes in the chassis frame,
    # the slanted windscreen by its bounding box), and together they form one piece.
    boxes = {}
    for n in CHASSIS_GEOMS:
        g = model.geom(n)
        rot = bool(np.any(np.abs(np.array(g.quat[1:])) > 1e-9))
        half = np.array(g.size) + (0.05 if rot else 0.0)
        boxes[n] = (np.array(g.pos) - half, np.array(g.pos) + half)

    def touch(a, b, tol=1e-6):
        return bool(
            np.all(boxes[a][0] <= boxes[b][1] + tol) and np.all(boxes[b][0] <= boxes[a][1] + tol)
        )

    seen, todo = {"body_centre"}, ["body_centre"]
    while todo:
        a = todo.pop()
        for b in boxes:
            if b not in seen and touch(a, b):
                seen.add(b)
                todo.append(b)
    assert seen == set(boxes)
    # The glasshouse stands on the belt line (the cabin used to float 0.3 m above the body).
    glass, lower = model.geom("glasshouse"), model.geom("body_centre")
    assert glass.pos[2] - glass.size[2] == pytest.approx(lower.pos[2] + lower.size[2], abs=1e-9)
    # The wheels sit in their arches: the arch is wider and higher than the tyre.
    arch = model.geom("arch_top_front")
    assert arch.size[0] > vehicle.body.wheel_radius
    assert arch.pos[2] - arch.size[2] > 2 * vehicle.body.wheel_radius - vehicle.body.cg_height
