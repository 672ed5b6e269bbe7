"""Configuration tables read and written from their dataclasses' own fields."""

from __future__ import annotations

import dataclasses
import re
import textwrap
import tomllib
from dataclasses import dataclass, field
from typing import Any, Literal

import pytest

import testbed.config.schema as schema
from testbed.config.io import scenario_from_dict
from testbed.errors import BadInput
from testbed.tables import from_table, table_keys, to_table, toml_field


@dataclass(frozen=True)
class Wheel:
    radius: float = 0.3
    spokes: int = 5

    def __post_init__(self) -> None:
        if self.radius <= 0:
            raise ValueError(f"radius: must be > 0 m, got {self.radius}")


@dataclass(frozen=True)
class Limits:
    points: tuple[tuple[float, float], ...]
    scale: float = 1.0


def _upper(value: Any, where: str, context: Any) -> str:
    if not isinstance(value, str):
        raise BadInput(f"{where}: must be a name, got {value!r}")
    return value.upper()


@dataclass(frozen=True)
class Cart:
    name: str
    mode: Literal["a", "b"] = "a"
    mass: float = 10.0
    cap: float | None = None
    size: tuple[float, float] = (1.0, 2.0)
    tags: tuple[str, ...] = ()
    extra: dict[str, Any] = field(default_factory=dict)
    wheel: Wheel = field(default_factory=Wheel)
    label: str = field(default="x", metadata=toml_field(parse=_upper, dump=str.lower))
    limits: Limits | None = field(default=None, metadata=toml_field(flatten={"points": "curve"}))
    origin: str = field(default="", metadata=toml_field(skip=True))


def test_keys_types_and_nesting_come_from_the_fields():
    cart = from_table(
        Cart,
        {
            "name": "c",
            "mass": 3,
            "cap": 2,
            "size": [3, 4],
            "tags": ["p", "q"],
            "wheel": {"spokes": 7},
            "label": "ab",
            "curve": [[0, 1], [1, 2]],
        },
        origin="here",
    )
    assert cart.mass == 3.0 and isinstance(cart.mass, float) and cart.cap == 2.0
    assert cart.size == (3.0, 4.0) and cart.tags == ("p", "q")
    assert cart.wheel == Wheel(spokes=7) and cart.label == "AB" and cart.origin == "here"
    assert cart.limits == Limits(((0.0, 1.0), (1.0, 2.0)))
    assert table_keys(Cart) == (
        "cap", "curve", "extra", "label", "mass", "mode", "name", "scale", "size", "tags", "wheel"
    )  # fmt: skip


def test_to_table_reads_back_and_leaves_out_what_is_empty():
    cart = Cart(name="c", label="AB", limits=Limits(((0.0, 1.0),), scale=2.0))
    table = to_table(cart)
    assert table == {
        "name": "c",
        "mode": "a",
        "mass": 10.0,
        "size": [1.0, 2.0],
        "wheel": {"radius": 0.3, "spokes": 5},
        "label": "ab",
        "curve": [[0.0, 1.0]],
        "scale": 2.0,
    }
    assert from_table(Cart, table) == cart


@pytest.mark.parametrize(
    ("table", "message"),
    [
        (
            {"name": "c", "colour": 1},
            "cart.colour: unknown key; allowed keys are cap, curve, extra",
        ),
        ({}, "cart.name: missing required key"),
        ({"name": 3}, "cart.name: must be a string, got 3"),
        ({"name": "c", "mass": True}, "cart.mass: must be a number, got True"),
        ({"name": "c", "size": [1]}, "cart.size: must be a list of 2 numbers, got [1]"),
        ({"name": "c", "tags": ["p", 2]}, "cart.tags[1]: must be a string, got 2"),
        ({"name": "c", "extra": 1}, "cart.extra: must be a table, got 1"),
        ({"name": "c", "wheel": {"spokes": 1.5}}, "cart.wheel.spokes: must be an integer"),
        ({"name": "c", "wheel": {"radius": -1}}, "cart.wheel.radius: must be > 0 m, got -1.0"),
        ({"name": "c", "wheel": 2}, "cart.wheel: must be a table, got int"),
        ({"name": "c", "label": 1}, "cart.label: must be a name, got 1"),
        ({"name": "c", "scale": 2.0}, "cart.curve: missing required key"),
        ({"name": "c", "curve": [[0, 1, 2]]}, "cart.curve[0]: must be a list of 2 numbers"),
        ({"name": "c", "origin": "x"}, "cart.origin: unknown key"),
        ({"name": "c", "mode": "c"}, "cart.mode: got 'c'; allowed: a, b"),
        ({"name": "c", "mode": 1}, "cart.mode: got 1; allowed: a, b"),
    ],
)
def test_bad_values_name_their_dotted_key(table, message):
    with pytest.raises(BadInput) as err:
        from_table(Cart, table, "cart")
    assert str(err.value).startswith(message), str(err.value)


def test_a_field_with_no_toml_form_is_a_programming_error():
    @dataclass(frozen=True)
    class Odd:
        when: complex = 1j

    with pytest.raises(TypeError, match=r"Odd\.when: no TOML form"):
        from_table(Odd, {})


def _example_document() -> str:
    doc = schema.__doc__
    block = doc.split("of the same shape::\n", 1)[1].split("\nWith a profile", 1)[0]
    return textwrap.dedent(block)


def _all_keys(cls: type, prefix: str = "") -> list[str]:
    """Every dotted key a scenario file allows (tables given by hooks count as one key)."""
    from testbed.tables import _specs

    keys = []
    for key in table_keys(cls):
        spec = next((s for s in _specs(cls) if s.key == key), None)
        kind = spec.kind if spec is not None else None
        if spec is not None and spec.parse is None and dataclasses.is_dataclass(kind):
            keys += _all_keys(kind, f"{prefix}{key}.")
        else:
            keys.append(prefix + key)
    return keys


def test_the_documented_example_is_a_valid_scenario_naming_every_key():
    text = _example_document()
    scenario = scenario_from_dict(tomllib.loads(text), "example.toml")
    assert scenario.speed.profile is not None and scenario.controller.schedule is not None
    missing = [
        key
        for key in _all_keys(schema.Scenario)
        if not re.search(rf"(^|[\s{{,#]){re.escape(key.rsplit('.', 1)[-1])}\s*=", text, re.M)
        and f"[{key}]" not in text
    ]
    assert not missing, f"keys the schema docstring's example does not show: {missing}"


def test_an_error_keeps_its_key_path_and_file_apart_from_its_text(tmp_path):
    from testbed.config.io import load_scenario

    path = tmp_path / "sc.toml"
    path.write_text("[plant]\nspeed = 99\n[network.clock]\noffset = 0.0\n")
    with pytest.raises(BadInput) as err:
        load_scenario(path)
    assert err.value.key == ("plant", "speed") and err.value.source == str(path)
    assert err.value.detail == "must be in (0, 60] m/s, got 99.0"
    path.write_text('[speed]\nprofile = [[0, 5], [4, -1]]\n[plant]\nkind = "mujoco"\n')
    with pytest.raises(BadInput) as err:
        load_scenario(path)
    assert err.value.key == ("speed", "profile[1]")  # a domain class's ValueError, keyed
    path.write_text("[plant]\nvehicle = { lateral = { mass = 1 } }\n")
    with pytest.raises(BadInput) as err:
        load_scenario(path)
    assert err.value.key == ("plant", "vehicle", "lateral", "mass")
