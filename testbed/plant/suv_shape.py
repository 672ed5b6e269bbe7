"""The SUV's shape as plain data, for a parameter set: what the plant builds and the review draws.

The MuJoCo plant's model (:func:`testbed.plant.suv.build_model`) and the review's picture of the
car (:mod:`testbed.review.car`) read the shape from here, so a run's recording learns the car
from the run's parameter set without compiling the physics model:

* the body tree and the visual geoms' names, kinds and materials are those of
  ``assets/suv/suv.xml`` (read as XML, the file MuJoCo loads);
* each visual geom's pose and size for the set is :func:`testbed.plant.suv_visual.visual_geoms`
  (the tyre's own visual cylinder: the set's wheel radius and width);
* the knuckles sit at :func:`corner_positions`, the wheels at their knuckles' origin;
* the joints: the chassis on a free joint at the CG (static ride height ``cg_height`` above
  the ground); per corner a suspension slide along the chassis z, the front ones a steering
  hinge about z, then the wheel's spin hinge about its y.

``tests/test_car_shape.py`` checks all of it against the compiled model, geom by geom and body
pose by body pose through MuJoCo's forward kinematics.
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from testbed.params import ASSETS, VehicleParams
from testbed.plant.suv_visual import visual_geoms

__all__ = [
    "CORNERS",
    "SUV_XML",
    "VISUAL_GROUP",
    "CarShape",
    "ShapeGeom",
    "car_shape",
    "corner_positions",
]

SUV_XML = ASSETS / "suv" / "suv.xml"
CORNERS = ("fl", "fr", "rl", "rr")
VISUAL_GROUP = 2  # MuJoCo geom group of the visual body
_KINDS = ("box", "cylinder")


@dataclass(frozen=True)
class ShapeGeom:
    """One visual geom in its body's frame.

    Attributes:
        name: the geom's name in the model.
        kind: ``box`` or ``cylinder``.
        size: (3,) MuJoCo size: box half-sizes, or cylinder (radius, half-length, 0) [m].
        pos: (3,) centre in the body's frame [m].
        quat: (4,) orientation in the body's frame, w first, unit.
        rgba: (4,) its material's colour, 0…1.
    """

    name: str
    kind: str
    size: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    rgba: np.ndarray


@dataclass(frozen=True)
class CarShape:
    """The SUV's visual bodies and where they sit.

    Attributes:
        bodies: the bodies with visual geoms, in the model's order (``chassis``, ``wheel_fl``,
            ``wheel_fr``, ``wheel_rl``, ``wheel_rr``).
        geoms: body → its visual geoms, in the model's order.
        corner_pos: (4, 3) knuckle (wheel centre) positions in the chassis frame, order
            fl, fr, rl, rr [m].
        cg_height: the chassis frame's height above the ground at rest [m].
    """

    bodies: tuple[str, ...]
    geoms: dict[str, tuple[ShapeGeom, ...]]
    corner_pos: np.ndarray
    cg_height: float


def corner_positions(vehicle: VehicleParams) -> np.ndarray:
    """(4, 3) wheel centres relative to the CG at static ride height [m], order fl, fr, rl, rr."""
    lat, body = vehicle.lateral, vehicle.body
    z_w = body.wheel_radius - body.cg_height
    return np.array(
        [
            [lat.l_f, body.track_front / 2, z_w],
            [lat.l_f, -body.track_front / 2, z_w],
            [-lat.l_r, body.track_rear / 2, z_w],
            [-lat.l_r, -body.track_rear / 2, z_w],
        ]
    )


def _floats(text: str, n: int) -> np.ndarray:
    values = [float(v) for v in text.split()]
    return np.array((values + [0.0] * n)[:n])


@dataclass(frozen=True)
class _XmlGeom:
    name: str
    body: str
    kind: str
    material: str
    quat: np.ndarray


@functools.cache
def _xml_geoms(file: Path = SUV_XML) -> tuple[tuple[_XmlGeom, ...], dict[str, np.ndarray]]:
    """The visual geoms of the MJCF, in document order, and the materials' colours."""
    root = ET.parse(file).getroot()
    defaults: dict[str, dict[str, str]] = {}

    def read_defaults(node: ET.Element, inherited: dict[str, str]) -> None:
        for d in node.findall("default"):
            attrs = {**inherited, **(d.find("geom").attrib if d.find("geom") is not None else {})}
            defaults[d.get("class", "main")] = attrs
            read_defaults(d, attrs)

    for top in root.findall("default"):
        read_defaults(top, {})
    rgba = {m.get("name", ""): _floats(m.get("rgba", "1 1 1 1"), 4) for m in root.iter("material")}
    geoms: list[_XmlGeom] = []

    def walk(body: ET.Element, childclass: str) -> None:
        childclass = body.get("childclass", childclass)
        name = body.get("name", "")
        for g in body.findall("geom"):
            attrs = {**defaults.get(g.get("class", childclass), {}), **g.attrib}
            kind = attrs.get("type", "sphere")
            if int(attrs.get("group", "0")) != VISUAL_GROUP or kind not in _KINDS:
                continue
            quat = _floats(attrs.get("quat", "1 0 0 0"), 4)
            geoms.append(_XmlGeom(g.get("name", ""), name, kind, attrs.get("material", ""), quat))
        for child in body.findall("body"):
            walk(child, childclass)

    for body in root.find("worldbody").findall("body"):
        walk(body, "main")
    return tuple(geoms), rgba


@functools.lru_cache(maxsize=8)
def car_shape(vehicle: VehicleParams) -> CarShape:
    """The SUV's visual bodies and geoms for a parameter set (module docstring; cached)."""
    placed = visual_geoms(vehicle)
    xml, colours = _xml_geoms()
    body = vehicle.body
    tyre_size = np.array([body.wheel_radius, body.wheel_width / 2, 0.0])
    geoms: dict[str, list[ShapeGeom]] = {}
    for g in xml:
        if g.name in placed:
            p = placed[g.name]
            size, pos, quat = np.array(p.size), np.array(p.pos), np.array(p.quat)
        elif g.name.endswith("_visual"):  # the tyre's visual cylinder
            size, pos, quat = tyre_size.copy(), np.zeros(3), g.quat.copy()
        else:
            raise ValueError(f"{SUV_XML}: visual geom {g.name!r} has no placement")
        rgba = colours.get(g.material, np.ones(4)).copy()
        shape = ShapeGeom(g.name, g.kind, size, pos, quat / np.linalg.norm(quat), rgba)
        geoms.setdefault(g.body, []).append(shape)
    return CarShape(
        bodies=tuple(geoms),
        geoms={b: tuple(v) for b, v in geoms.items()},
        corner_pos=corner_positions(vehicle),
        cg_height=float(body.cg_height),
    )
