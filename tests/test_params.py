import math

import numpy as np
import pytest

from testbed.params import (
    GainSet,
    gains_from_dict,
    load_gains,
    load_vehicle,
    vehicle_from_dict,
)


def _hatchback_dict():
    return {
        "name": "x",
        "lateral": {
            "l_f": 1.1, "l_r": 1.25, "l_s": 2.5, "m": 850.8, "I_z": 750.0,
            "v": 5.0, "c_f": 35696.0, "c_r": 32299.0,
        },
    }  # fmt: skip


def test_shipped_sets_carry_the_paper_tables():
    hatch = load_vehicle("hatchback").lateral
    assert (hatch.l_f, hatch.l_r, hatch.l_s, hatch.m, hatch.I_z) == (1.1, 1.25, 2.5, 850.8, 750.0)
    assert (hatch.v, hatch.c_f, hatch.c_r) == (5.0, 35696.0, 32299.0)
    cs55 = load_vehicle("cs55").lateral
    assert (cs55.l_f, cs55.l_r, cs55.l_s, cs55.m, cs55.I_z) == (1.17, 1.48, 3.0, 1570.0, 2700.0)
    assert (cs55.v, cs55.c_f, cs55.c_r) == (3.5, 121100.0, 199831.0)
    sim = load_gains("paper-sim")
    assert sim.n_states == 4 and sim.K.shape == (1, 4) and sim.L.shape == (4, 4)
    np.testing.assert_allclose(sim.K_lqr[0], [-0.0309, -0.0210, -0.5149, -0.1810])
    field = load_gains("paper-field")
    assert field.n_states == 3 and field.L.shape == (3, 3)
    np.testing.assert_array_equal(field.K, field.K_lqr)


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("c_f", -1.0, "c_f: must be a finite number > 0"),
        ("m", math.nan, "m: must be a finite number > 0"),
        ("I_z", math.inf, "I_z: must be a finite number > 0"),
        ("l_s", -0.5, "l_s: must be a finite number >= 0"),
        ("v", "fast", "v: must be a number"),
    ],
)
def test_bad_vehicle_value_names_the_key(key, value, match):
    data = _hatchback_dict()
    data["lateral"][key] = value
    with pytest.raises(ValueError, match=match):
        vehicle_from_dict(data, "bad.toml")


def test_unknown_and_missing_vehicle_keys_are_named():
    data = _hatchback_dict()
    data["lateral"]["c_z"] = 1.0
    with pytest.raises(ValueError, match=r"bad.toml: lateral.c_z: unknown key; allowed keys are"):
        vehicle_from_dict(data, "bad.toml")
    data = _hatchback_dict()
    del data["lateral"]["c_r"]
    with pytest.raises(ValueError, match=r"lateral.c_r: missing required key"):
        vehicle_from_dict(data, "bad.toml")
    data = _hatchback_dict()
    data["colour"] = "red"
    with pytest.raises(ValueError, match="colour: unknown key"):
        vehicle_from_dict(data, "bad.toml")


def test_missing_file_and_unknown_set_are_reported(tmp_path):
    with pytest.raises(ValueError, match=r"nope\.toml: file not found"):
        load_vehicle(tmp_path / "nope.toml")
    with pytest.raises(ValueError, match=r"shipped sets are .*cs55.*hatchback"):
        load_vehicle("limousine")


def test_gain_of_the_wrong_shape_names_the_field():
    with pytest.raises(ValueError, match=r"K: must have shape \(1, 4\), got \(1, 3\)"):
        GainSet(4, np.zeros(4), np.zeros(3), np.eye(4))
    with pytest.raises(ValueError, match=r"L: must have shape \(3, 3\)"):
        GainSet(3, np.zeros(3), np.zeros(3), np.eye(4))
    with pytest.raises(ValueError, match="K_lqr: every entry must be finite"):
        GainSet(3, [0.0, np.nan, 0.0], np.zeros(3), np.eye(3))
    with pytest.raises(ValueError, match="n_states: must be 3 or 4"):
        GainSet(5, np.zeros(5), np.zeros(5), np.eye(5))
    with pytest.raises(ValueError, match=r"g\.toml: gain: unknown key"):
        gains_from_dict({"n_states": 3, "K_lqr": [0, 0, 0], "K": [0, 0, 0], "gain": 1}, "g.toml")


@pytest.mark.parametrize(("name", "speed"), [("iso-dlc-10mps", 10.0), ("long-delay-cs55", 3.5)])
def test_generated_gain_set_follows_its_recipe(name, speed):
    from controllers import LinearModelData
    from controllers.lqr import dlqr_gain
    from testbed.plant.lateral_model import LateralModel

    g = load_gains(name)
    model = LateralModel.from_params(load_vehicle("cs55").lateral, dt=0.05, v=speed, n_states=3)
    k = dlqr_gain(LinearModelData.of(model), np.array([0.0, 1.0, 0.1]), 30.0)
    np.testing.assert_allclose(g.K[0], k, rtol=1e-5)
    np.testing.assert_allclose(g.L, model.A - 0.7 * np.eye(3), atol=1e-6)
    assert np.max(np.abs(np.linalg.eigvals(model.A + np.outer(model.B, k)))) < 1
