"""Scenario files: the shipped ones load and round-trip; bad ones are rejected by name."""

import tomllib

import numpy as np
import pytest
import tomli_w

from controllers.registry import CONTROLLER_NAMES
from testbed.config import (
    Scenario,
    load_scenario,
    scenario_from_dict,
    shipped_scenarios,
)
from testbed.network.delays import Sum
from testbed.plant.lateral_model import LateralModel
from testbed.plant.linear import LinearPlant
from testbed.sim import build

EXPECTED = {
    "paper-sim",
    "paper-sim-near-zero",
    "paper-field",
    "paper-field-no-added",
    "iso-dlc",
    "linear-sim",
}


def test_every_issue_scenario_is_shipped():
    assert EXPECTED <= set(shipped_scenarios())


@pytest.mark.parametrize("name", sorted(shipped_scenarios()))
def test_shipped_scenario_round_trips_through_its_resolved_toml(name, tmp_path):
    s = load_scenario(name)
    f = tmp_path / "resolved.toml"
    f.write_text(s.to_toml())
    again = load_scenario(f)
    assert again.to_dict() == s.to_dict()
    # The resolved file is self-contained: vehicles and gains are written inline.
    doc = tomllib.loads(f.read_text())
    assert isinstance(doc["plant"]["vehicle"], dict)
    assert isinstance(doc["controller"]["gains"], dict)
    assert set(s.controllers) <= set(CONTROLLER_NAMES)
    assert build.road(s).length >= s.road.initial_s + s.plant.speed * s.duration


def test_paper_scenarios_hold_the_papers_numbers():
    sim = load_scenario("paper-sim")
    assert (sim.plant.vehicle.name, sim.plant.speed, sim.network.control_period, sim.n_steps) == (
        "hatchback",
        5.0,
        0.05,
        400,
    )
    assert sim.network.uplink.delay.step_bounds() == (
        4,
        7,
    ) and sim.network.downlink.delay.step_bounds() == (3, 5)
    assert sim.network.uplink.rule == sim.network.downlink.rule == "delay-line"
    assert (sim.controller.output_bounds.low, sim.controller.output_bounds.high) == (4, 7)
    assert (sim.controller.input_bounds.low, sim.controller.input_bounds.high) == (3, 5)
    assert {"lqr", "mpc", "gonzalez", "proposed"} <= set(sim.controllers)
    assert sim.road.initial_offset == 1.0 and sim.road.path == "lane-change"
    near = load_scenario("paper-sim-near-zero")
    assert (
        near.network.uplink.delay.step_bounds()
        == near.network.downlink.delay.step_bounds()
        == (1, 1)
    )
    field = load_scenario("paper-field")
    assert (field.plant.vehicle.name, field.plant.speed, field.controller.n_states) == (
        "cs55",
        3.5,
        3,
    )
    # Table 5: inherent + added.
    assert isinstance(
        field.network.uplink.delay, Sum
    ) and field.network.uplink.delay.step_bounds() == (6, 7)
    assert field.network.downlink.delay.step_bounds() == (4, 8)
    assert field.controller.gains.name == "paper-field"
    bare = load_scenario("paper-field-no-added")
    assert bare.network.uplink.delay.step_bounds() == (
        1,
        1,
    ) and bare.network.downlink.delay.step_bounds() == (
        2,
        6,
    )
    assert load_scenario("linear-sim").plant.kind == "linear"


def test_controller_model_and_builders():
    s = load_scenario("paper-field")
    m = build.controller_model(s)
    ref = LateralModel.from_params(s.controller.model.lateral, dt=0.05, v=3.5, n_states=3)
    np.testing.assert_array_equal(m.A, ref.A)
    assert m.state_indices == (1, 2, 3)
    for name in CONTROLLER_NAMES:
        assert build.controller(s, name).n_states == 3
    lin = build.plant(s.with_overrides(plant_kind="linear"))
    assert isinstance(lin, LinearPlant) and lin.dt == 0.05 and lin.speed == 3.5


def test_with_overrides_revalidates():
    s = load_scenario("paper-sim")
    short = s.with_overrides(seed=4, duration=1.0, plant_kind="linear")
    assert (short.seed, short.n_steps, short.plant.kind) == (4, 20, "linear")
    assert s.n_steps == 400  # the original is unchanged
    with pytest.raises(ValueError, match=r"kind.*allowed: mujoco, linear"):
        s.with_overrides(plant_kind="carsim")
    with pytest.raises(ValueError, match="duration"):
        s.with_overrides(duration=-1.0)


def _doc(name="paper-sim"):
    return load_scenario(name).to_dict()


def _write(tmp_path, doc, name="bad.toml"):
    f = tmp_path / name
    f.write_text(tomli_w.dumps(doc))
    return f


def _edit(doc, keys, value):
    d = doc
    for k in keys[:-1]:
        d = d[k]
    if value is _DELETE:
        del d[keys[-1]]
    else:
        d[keys[-1]] = value
    return doc


_DELETE = object()

# (what is wrong, the edit, text that must appear in the message besides the file name)
BAD = [
    (
        "unknown top key",
        (("velocity",), 5.0),
        ["velocity", "unknown key", "allowed keys", "duration"],
    ),
    (
        "unknown nested key",
        (("network", "uplink", "dealy"), 3),
        ["network.uplink.dealy", "unknown key", "apply, compute, delay, duplicate, loss, rule"],
    ),
    (
        "h1 > h2",
        (("network", "uplink", "delay"), {"kind": "uniform", "low": 7, "high": 4}),
        ["network.uplink.delay", "low <= high"],
    ),
    (
        "told bounds h1 > h2",
        (("controller", "input_bounds"), [5, 3]),
        ["controller.input_bounds", "h1 <= h2"],
    ),
    (
        "unknown controller",
        (("controllers",), ["lqr", "pid"]),
        ["controllers", "'pid'", "allowed: lqr, mpc, mpc-delay-aware, gonzalez, proposed"],
    ),
    ("wrong type", (("duration",), "20"), ["duration", "must be a number"]),
    ("wrong type nested", (("plant", "speed"), [5]), ["plant.speed", "must be a number"]),
    ("out of range", (("plant", "speed"), -5.0), ["plant.speed", "(0, 60]"]),
    ("bad plant kind", (("plant", "kind"), "carsim"), ["plant.kind", "mujoco, linear"]),
    ("bad rule", (("network", "downlink", "rule"), "newest"), ["rule", "freshest, delay-line"]),
    ("bad path", (("road", "path"), "monaco"), ["road.path", "lane-change"]),
    ("loss >= 1", (("network", "uplink", "loss"), 1.0), ["network.uplink.loss", "[0, 1)"]),
    ("n_states", (("controller", "n_states"), 3), ["controller.gains", "4 states"]),
    ("physics step", (("plant", "physics_step"), 0.003), ["plant.physics_step", "multiple"]),
    ("seed", (("seed",), -1), ["seed", ">= 0"]),
    ("noise", (("noise", "std"), [0.1, 0.1]), ["noise.std", "4 numbers"]),
    (
        "mpc key",
        (("controller", "mpc", "horizon"), 3),
        ["controller.mpc.horizon", "control_horizon"],
    ),
    ("vehicle key", (("plant", "vehicle", "lateral", "mass"), 3.0), ["lateral.mass", "I_z"]),
    (
        "missing delay",
        (("network", "uplink", "delay"), _DELETE),
        ["network.uplink.delay", "missing"],
    ),
    (
        "told h2^O below every delay",
        (("controller", "output_bounds"), [1, 2]),
        ["controller.output_bounds", "no packet would ever be usable", "h2^O >= 4"],
    ),
    ("unknown gain set", (("controller", "gains"), "paper-x"), ["controller.gains", "paper-sim"]),
    (
        "unknown formulation",
        (("controller", "formulation"), "exact"),
        ["controller.formulation", "'exact'", "allowed: paper, state"],
    ),
]


@pytest.mark.parametrize(("what", "edit", "expect"), BAD, ids=[b[0] for b in BAD])
def test_bad_scenario_names_file_key_and_allowed(tmp_path, what, edit, expect):
    f = _write(tmp_path, _edit(_doc(), *edit))
    with pytest.raises(ValueError) as info:
        build.check(load_scenario(f))  # as every command does before any work
    msg = str(info.value)
    assert msg.startswith(str(f)), msg
    for text in expect:
        assert text in msg, (text, msg)


def test_paper_formulation_where_s_is_singular_in_float64_is_refused_by_name(tmp_path):
    doc = _edit(_doc("paper-field"), ("controller", "input_bounds"), [30, 30])
    assert load_scenario(_write(tmp_path, doc)).controller.formulation == "state"  # the default
    doc["controller"]["formulation"] = "paper"
    f = _write(tmp_path, doc)
    with pytest.raises(ValueError) as info:
        build.check(load_scenario(f))
    msg = str(info.value)
    assert msg.startswith(f"{f}: controller.formulation: 'paper' cannot be used"), msg
    assert "[30, 30]" in msg and "use formulation 'state'" in msg
    doc["controller"]["formulation"] = "state"
    assert load_scenario(_write(tmp_path, doc)).controller.formulation == "state"


def test_missing_file_and_unknown_name(tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(ValueError, match=r"nope\.toml: scenario file not found"):
        load_scenario(missing)
    with pytest.raises(ValueError, match=r"no-such.*shipped scenarios are .*paper-sim"):
        load_scenario("no-such")


def test_invalid_toml_names_file(tmp_path):
    f = tmp_path / "broken.toml"
    f.write_text("name = \n")
    with pytest.raises(ValueError, match=r"broken\.toml: not valid TOML"):
        load_scenario(f)


def test_minimal_file_takes_defaults_and_relative_vehicle_path(tmp_path):
    vehicles = tmp_path / "sets"
    vehicles.mkdir()
    car = load_scenario("paper-sim").to_dict()["plant"]["vehicle"]
    car["name"] = "my-car"
    car["lateral"]["m"] = 900.0
    (vehicles / "car.toml").write_text(tomli_w.dumps(car))
    f = tmp_path / "mine.toml"
    f.write_text('controllers = ["lqr"]\n[plant]\nkind = "linear"\nvehicle = "sets/car.toml"\n')
    s = load_scenario(f)
    assert (
        s.name == "mine" and s.plant.vehicle.name == "my-car" and s.plant.vehicle.lateral.m == 900.0
    )
    assert s.controller.model.name == "hatchback"  # the nominal model stays the shipped one
    assert isinstance(s, Scenario) and s.duration == 20.0 and s.seeds == 10


def test_bad_vehicle_reference_names_it(tmp_path):
    doc = _doc()
    doc["plant"]["vehicle"] = "sets/none.toml"
    f = _write(tmp_path, doc)
    with pytest.raises(ValueError, match=r"none\.toml: file not found"):
        load_scenario(f)
    doc["plant"]["vehicle"] = "limousine"
    f = _write(tmp_path, doc)
    with pytest.raises(ValueError, match=r"plant.vehicle: limousine.*shipped sets are cs55, hatch"):
        load_scenario(f)


def test_scenario_from_dict_rejects_sum_with_bounds():
    doc = _doc("paper-field")
    doc["network"]["uplink"]["delay"]["low"] = 3
    with pytest.raises(ValueError, match=r"network\.uplink\.delay\.low: unknown key"):
        scenario_from_dict(doc, "x.toml")
