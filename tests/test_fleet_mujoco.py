"""A fleet on the MuJoCo plant (docs/fleet.md): one model, one step for all cars, collisions."""

import dataclasses

import mujoco
import numpy as np
import pandas as pd
import pytest

from testbed.config import load_scenario
from testbed.config.fleet import FleetConfig, VehicleOverride
from testbed.config.overrides import parse_assignments
from testbed.errors import BadInput
from testbed.plant import suv
from testbed.plant.base import SpeedPlant
from testbed.sim.experiment import simulate
from testbed.sim.fleet import build_fleet, run_fleet


def _numbers(frame):
    """The frame without its wall-clock columns (the controller's compute time)."""
    return frame.drop(columns=[c for c in frame if c.startswith("controller_")])


def _fleet(duration, name="iso-dlc", **fleet):
    s = load_scenario(name, parse_assignments([f"duration={duration}"], "--set"))
    assert s.plant.kind == "mujoco"
    return s if not fleet else dataclasses.replace(s, fleet=FleetConfig(**fleet))


def test_the_fleet_is_one_model_with_a_car_body_per_vehicle():
    fleet = build_fleet(_fleet(1, size=3, spacing=20.0), None, 0)
    model = fleet.physics.physics.model
    alone = suv.build_model(fleet.scenario.plant.vehicle)
    cars = [i for i in range(1, model.nbody) if model.body_parentid[i] == 0]
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, i) for i in cars]
    assert names == ["car0/chassis", "car1/chassis", "car2/chassis"]
    assert model.nbody == 1 + 3 * (alone.nbody - 1) and model.nu == 3 * alone.nu
    assert all(v.loop.plant.model is model for v in fleet.vehicles)
    assert all(isinstance(v.loop.plant, SpeedPlant) for v in fleet.vehicles)
    # One shared plant stage in every vehicle's loop.
    assert all(fleet.physics in v.loop.stages for v in fleet.vehicles)
    # The cars stand where their scenarios put them: 20 m apart along the road.
    x = [v.loop.plant.pose()[0] for v in fleet.vehicles]
    np.testing.assert_allclose(np.diff(x), 20.0, atol=1e-9)


def test_the_hull_is_massless_and_touches_no_road_or_tyre():
    s = _fleet(1)
    model = suv.build_model(s.plant.vehicle)
    hull = model.geom("hull")
    assert model.geom_contype[hull.id] == model.geom_conaffinity[hull.id] == suv.HULL_CONTYPE
    others = [g for g in range(model.ngeom) if g != hull.id]
    assert not any(
        (model.geom_contype[g] & suv.HULL_CONTYPE) or (model.geom_conaffinity[g] & suv.HULL_CONTYPE)
        for g in others
    )
    # The chassis's inertia is explicit: the hull adds no mass.
    assert model.body_mass[model.body("chassis").id] == suv.layout(s.plant.vehicle).chassis_mass


@pytest.mark.parametrize(
    ("name", "controller"),
    [
        ("iso-dlc", "proposed"),
        ("iso-dlc", "lqr"),
        ("cellular-trace", "proposed"),  # commands applied on arrival: a demand per physics step
        ("stop-and-go", "proposed"),  # a speed plan: the cloud's drive/brake demand
    ],
)
def test_fleet_of_one_on_mujoco_is_the_vehicle_alone_bit_for_bit(name, controller):
    s = _fleet(1.5, name)
    alone, _ = simulate(s, controller, 4)
    fleet = run_fleet(dataclasses.replace(s, fleet=FleetConfig(size=1)), controller, 4)
    assert len(alone.frame) == s.n_steps
    pd.testing.assert_frame_equal(_numbers(fleet.logs[0].frame), _numbers(alone.frame))


def _mujoco_shipped() -> list[str]:
    """The shipped single-vehicle scenarios whose plant is the MuJoCo SUV."""
    from testbed.config.io import shipped_scenarios

    out = []
    for name in shipped_scenarios():
        sc = load_scenario(name)
        if sc.fleet is None and sc.platoon is None and sc.plant.kind == "mujoco":
            out.append(name)
    return out


@pytest.mark.parametrize("name", _mujoco_shipped())
def test_every_shipped_mujoco_scenario_as_a_fleet_of_one_is_bit_for_bit(name):
    # On its own plant, each of its controllers, 1 s (tests/test_fleet.py runs them all on the
    # linear plant for 5 s).
    s = _fleet(1.0, name)
    for controller in s.controllers:
        alone, _ = simulate(s, controller, 2)
        fleet = run_fleet(dataclasses.replace(s, fleet=FleetConfig(size=1)), controller, 2)
        pd.testing.assert_frame_equal(_numbers(fleet.logs[0].frame), _numbers(alone.frame))


def test_two_cars_driven_into_each_other_end_the_run_with_a_collision():
    # Vehicle 1 starts 3 m ahead, 3 m to the left (clear of vehicle 0), and steers onto the path.
    over = (VehicleOverride(index=1, offset=3.0),)
    s = _fleet(2, size=2, spacing=3.0, vehicles=over)
    result = run_fleet(s, "proposed", 4)
    (event,) = result.metrics["events"]
    assert event["kind"] == "collision" and event["vehicles"] == [0, 1]
    assert 0 < event["t"] < 2.0
    assert event["t"] == pytest.approx((event["step"] + 1) * s.network.control_period)
    assert result.error == ""  # a collision ends the run; it is no failure
    for log, m in zip(result.logs, result.vehicle_metrics, strict=True):
        assert len(log.frame) == event["step"] < s.n_steps
        assert m["stop_reason"].startswith("collision of vehicles 0 and 1 at t = ")


def test_cars_that_overlap_at_the_start_are_bad_input():
    with pytest.raises(BadInput, match="vehicles 0 and 1 overlap at the start") as err:
        build_fleet(_fleet(1, size=3, spacing=2.0), None, 0)
    assert err.value.key == ("fleet", "spacing")


def test_a_three_car_fleet_steps_without_mujoco_warnings():
    s = _fleet(1, size=3, spacing=20.0)
    result = run_fleet(s, "proposed", 4)
    physics = result.fleet.physics.physics
    assert physics.data.warning.number.sum() == 0
    assert result.metrics["events"] == [] and result.metrics["status"] == "ok"
    for log, m in zip(result.logs, result.vehicle_metrics, strict=True):
        assert len(log.frame) == s.n_steps
        assert not m.get("plant_warning") and not m["stop_reason"]
    # Every car moved along the road at the scenario's speed.
    for v in result.fleet.vehicles:
        assert v.loop.plant.forward_speed() == pytest.approx(s.plant.speed, rel=0.02)


def test_two_cars_side_by_side_in_two_lanes_do_not_collide():
    s = _fleet(1, size=2, lanes=2, lane_width=3.5)
    result = run_fleet(s, "proposed", 4)
    assert result.metrics["events"] == [] and result.metrics["status"] == "ok"
    a, b = (log.frame for log in result.logs)
    assert len(a) == len(b) == s.n_steps
    assert b["pos_y"].iloc[0] - a["pos_y"].iloc[0] == pytest.approx(3.5, abs=1e-6)
    assert b["pos_x"].iloc[0] == pytest.approx(a["pos_x"].iloc[0], abs=1e-6)
    for f in (a, b):  # each keeps its own lane
        assert np.max(np.abs(f["y_L"])) < 0.2
