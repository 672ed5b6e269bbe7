"""The SUV's visual body: boxes and cylinders that look like an SUV, sized by a parameter set.

Every geom here is visual only: no mass (``density="0"``), no contacts (``contype`` and
``conaffinity`` 0), MuJoCo group 2; the bodies' inertias are explicit (:mod:`testbed.plant.suv`),
so the shape of the body never changes the physics. The geoms are declared in
``assets/suv/suv.xml`` with nominal sizes; :func:`visual_geoms` gives each one's pose and size for
a parameter set, and :func:`testbed.plant.suv.shape_spec` writes them into the model.

The body (chassis frame: origin at the CG at static ride height, x forward, y left, z up; the
ground at z = −cg_height):

* a lower body from bumper to bumper, from the sill to the belt line, in five pieces that leave
  an arch over each wheel (centre, nose, tail, over-arch panels), inner wheel-house panels so
  that the arches are not see-through, bumpers and a grille;
* a glasshouse on the belt line, a slanted windscreen in front of it and a roof on top, door
  mirrors on the sides;
* head lights and tail lights on the front and rear faces;
* per wheel: the tyre, a rim and two crossed spokes (so that the wheel's spin shows), on the
  outer side of the tyre.

Every piece touches the one it sits on: nothing floats.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from testbed.params import VehicleParams

__all__ = ["CHASSIS_GEOMS", "MATERIALS", "WHEEL_GEOMS", "VisualGeom", "material_of", "visual_geoms"]

CHASSIS_GEOMS = (
    "body_centre",
    "body_nose",
    "body_tail",
    "arch_top_front",
    "arch_top_rear",
    "wheelhouse_front",
    "wheelhouse_rear",
    "bumper_front",
    "bumper_rear",
    "grille",
    "glasshouse",
    "windscreen",
    "roof",
    "mirror_left",
    "mirror_right",
    "headlight_left",
    "headlight_right",
    "taillight_left",
    "taillight_right",
)
# Per wheel, suffixed _fl, _fr, _rl, _rr; ``wheel_<c>_visual`` is the tyre.
WHEEL_GEOMS = ("rim", "spoke_a", "spoke_b")


@dataclass(frozen=True)
class VisualGeom:
    """One visual geom's placement in its body's frame.

    Attributes:
        pos: (3,) centre [m].
        size: (3,) MuJoCo size: box half-sizes, or cylinder (radius, half-length, 0) [m].
        quat: (4,) orientation (w, x, y, z).
    """

    pos: tuple[float, float, float]
    size: tuple[float, float, float]
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


def _box(x0: float, x1: float, y0: float, y1: float, z0: float, z1: float) -> VisualGeom:
    return VisualGeom(
        ((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2),
        ((x1 - x0) / 2, (y1 - y0) / 2, (z1 - z0) / 2),
    )


def _quat_y(angle: float) -> tuple[float, float, float, float]:
    return (math.cos(angle / 2), 0.0, math.sin(angle / 2), 0.0)


def visual_geoms(vehicle: VehicleParams) -> dict[str, VisualGeom]:
    """Pose and size of every visual geom for a parameter set.

    Args:
        vehicle: the parameter set (``body.length``, ``width``, ``height``, ``wheel_radius``,
            ``wheel_width``, ``cg_height``, tracks; ``lateral.l_f``, ``l_r``).

    Returns:
        Geom name → placement in its body's frame: the chassis geoms of :data:`CHASSIS_GEOMS`
        in the chassis frame, and ``<name>_<corner>`` of :data:`WHEEL_GEOMS` in the wheel's.
    """
    b, lat = vehicle.body, vehicle.lateral
    length, width, height = b.length, b.width, b.height
    r, w = b.wheel_radius, b.wheel_width
    ground = -b.cg_height
    xc = (lat.l_f - lat.l_r) / 2
    front, rear = xc + length / 2, xc - length / 2
    half_w = width / 2
    sill = ground + 0.85 * r
    belt = ground + 0.58 * height
    roof_top = ground + height
    arch = 1.15 * r  # half-length of a wheel arch along x
    arch_top = ground + 2 * r + 0.06
    inner = min(b.track_front, b.track_rear) / 2 - w / 2 - 0.03
    g: dict[str, VisualGeom] = {}
    x_front, x_rear = lat.l_f, -lat.l_r
    g["body_centre"] = _box(x_rear + arch, x_front - arch, -half_w, half_w, sill, belt)
    g["body_nose"] = _box(x_front + arch, front, -half_w, half_w, sill, belt)
    g["body_tail"] = _box(rear, x_rear - arch, -half_w, half_w, sill, belt)
    for axle, x in (("front", x_front), ("rear", x_rear)):
        g[f"arch_top_{axle}"] = _box(x - arch, x + arch, -half_w, half_w, arch_top, belt)
        g[f"wheelhouse_{axle}"] = _box(x - arch, x + arch, -inner, inner, sill, arch_top)
    g["bumper_front"] = _box(
        front - 0.2, front + 0.05, -half_w + 0.04, half_w - 0.04, sill - 0.06, sill + 0.16
    )
    g["bumper_rear"] = _box(
        rear - 0.05, rear + 0.2, -half_w + 0.04, half_w - 0.04, sill - 0.06, sill + 0.16
    )
    g["grille"] = _box(
        front - 0.02, front + 0.015, -0.28 * width, 0.28 * width, sill + 0.2, belt - 0.08
    )
    # Glasshouse: from above the rear overhang to the windscreen's foot.
    bonnet = min(0.27 * length, 1.3)
    glass_front = front - bonnet - 0.5
    glass_rear = rear + 0.12
    glass_half = half_w - 0.07
    g["glasshouse"] = _box(glass_rear, glass_front, -glass_half, glass_half, belt, roof_top - 0.06)
    g["roof"] = _box(
        glass_rear, glass_front, -glass_half + 0.02, glass_half - 0.02, roof_top - 0.06, roof_top
    )
    # Windscreen: a slab from the glasshouse's top front edge down to the bonnet at its foot.
    # (up to the glasshouse's top: the roof covers the join)
    dx, dz = 0.5, roof_top - 0.06 - belt
    slope = math.atan2(dz, dx)
    half_len = 0.5 * math.hypot(dx, dz)
    g["windscreen"] = VisualGeom(
        (
            glass_front + dx / 2 - 0.02 * math.sin(slope),
            0.0,
            belt + dz / 2 - 0.02 * math.cos(slope),
        ),
        (half_len, glass_half, 0.02),
        _quat_y(slope),
    )
    mirror_x = glass_front + 0.35
    for side, sign in (("left", 1.0), ("right", -1.0)):
        y0, y1 = sorted((sign * (half_w - 0.05), sign * (half_w + 0.13)))
        g[f"mirror_{side}"] = _box(
            mirror_x - 0.06, mirror_x + 0.06, y0, y1, belt - 0.04, belt + 0.1
        )
        ly0, ly1 = sorted((sign * (half_w - 0.06), sign * (half_w - 0.36)))
        g[f"headlight_{side}"] = _box(
            front - 0.02, front + 0.015, ly0, ly1, belt - 0.14, belt - 0.03
        )
        ty0, ty1 = sorted((sign * (half_w - 0.03), sign * (half_w - 0.25)))
        g[f"taillight_{side}"] = _box(rear - 0.015, rear + 0.02, ty0, ty1, belt - 0.2, belt - 0.02)
    # Wheels: the rim and spokes on the tyre's outer face (y > 0 is outward on the left).
    spin_axis = (math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0)  # cylinder z → wheel y
    for corner in ("fl", "fr", "rl", "rr"):
        out = 1.0 if corner[1] == "l" else -1.0
        g[f"rim_{corner}"] = VisualGeom(
            (0.0, out * w / 4, 0.0), (0.62 * r, w / 4 + 0.012, 0.0), spin_axis
        )
        spoke_y = out * (w / 2 + 0.012)
        g[f"spoke_a_{corner}"] = VisualGeom((0.0, spoke_y, 0.0), (0.6 * r, 0.008, 0.07 * r))
        g[f"spoke_b_{corner}"] = VisualGeom((0.0, spoke_y, 0.0), (0.07 * r, 0.008, 0.6 * r))
    return {
        k: VisualGeom(
            tuple(map(float, v.pos)), tuple(map(float, v.size)), tuple(map(float, v.quat))
        )
        for k, v in g.items()
    }


# The material of each geom (``assets/suv/suv.xml``); per-wheel geoms by their prefix.
MATERIALS = {
    "bumper": "trim",
    "wheelhouse": "trim",
    "grille": "trim",
    "glasshouse": "glass",
    "windscreen": "glass",
    "mirror": "body",
    "headlight": "headlight",
    "taillight": "taillight",
    "rim": "rim",
    "spoke": "rim",
}


def material_of(name: str) -> str:
    """The material a visual geom is drawn with (``body`` unless :data:`MATERIALS` says)."""
    return next((m for prefix, m in MATERIALS.items() if name.startswith(prefix)), "body")


def xml_snippet(vehicle: VehicleParams) -> str:
    """The ``<geom>`` lines of the nominal model (how ``assets/suv/suv.xml`` was written)."""
    lines = []
    for name, geom in visual_geoms(vehicle).items():
        fmt = " ".join(f"{v:.4g}" for v in geom.size)
        pos = " ".join(f"{v:.4g}" for v in geom.pos)
        quat = (
            ""
            if geom.quat == (1.0, 0.0, 0.0, 0.0)
            else (' quat="' + " ".join(f"{v:.7g}" for v in geom.quat) + '"')
        )
        kind = ' type="cylinder"' if name.startswith("rim") else ""
        lines.append(
            f'<geom name="{name}" class="visual"{kind} material="{material_of(name)}" '
            f'size="{fmt}" pos="{pos}"{quat}/>'
        )
    return "\n".join(lines)
