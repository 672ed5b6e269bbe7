"""The MuJoCo SUV, shaped from a vehicle parameter set through ``mujoco.MjSpec``.

``assets/suv/suv.xml`` is one model with nominal dimensions; :func:`build_model` loads the scene
that includes it and rewrites what a parameter set decides: total mass, yaw inertia about the CG,
CG position (l_f, l_r, height), track widths, wheel radius and width, spin inertia, suspension
rates, anti-roll bar rates, steering range and the tyre contact mode. The whole vehicle's CG
is put at the chassis frame's origin, so the free joint's position is the CG's.

Mass layout: each corner carries ``wheel_mass`` of unsprung mass, 30 % on the knuckle (hub
carrier, brake) and 70 % on the spinning wheel; the chassis carries the rest. The chassis's own
inertia is solved for so that the compiled vehicle's yaw inertia about its CG equals ``I_z``;
its roll and pitch inertias are fixed fractions (0.3, 0.9) of its yaw inertia, typical of a
passenger car and within the triangle inequality.

Roll: the springs are set by the heave frequency; an anti-roll bar per axle (a fixed tendon,
length q_left − q_right) adds the roll stiffness that the set's ``roll_gradient`` asks for beyond
the springs', split between the axles by ``roll_stiffness_front_share`` (:func:`roll_stiffness`;
the derivation is in ``assets/suv/README.md``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from testbed.params import ASSETS, VehicleParams
from testbed.plant.road import ReferencePath
from testbed.plant.suv_shape import CORNERS, corner_positions
from testbed.plant.suv_visual import visual_geoms
from testbed.plant.tyre import TYRE_MODES, TyreMode

__all__ = [
    "CORNERS",
    "GRAVITY",
    "SCENE_XML",
    "SUV_DIR",
    "Layout",
    "RollStiffness",
    "build_fleet_model",
    "build_model",
    "car_prefix",
    "compile_spec",
    "hull_box",
    "layout",
    "roll_stiffness",
    "shape_spec",
    "spring_rates",
]

SUV_DIR = ASSETS / "suv"
SCENE_XML = SUV_DIR / "scene.xml"
GRAVITY = 9.81  # [m/s^2], MuJoCo's default |g|


_KNUCKLE_SHARE = 0.3
_ROLL_FRACTION = 0.3
_PITCH_FRACTION = 0.9
# The steering servo turns the knuckles to the actuator model's angle; the actuator model alone
# is the documented steering dynamics, so the servo is as stiff as the physics step allows:
# natural frequency ω = 2 / h, critically damped. Its damping is implicit (implicitfast), which
# keeps semi-implicit Euler stable up to ω h = 2 + 2√2, and at ω h = 2 the knuckles reach each
# step's target in that step (measured lag < 0.1 ms at 1, 2 and 5 ms steps; a 30 Hz servo lagged
# ≈ 9 ms, docs/identification.md).
_STEER_SERVO_OMEGA_STEP = 2.0
_STEER_SERVO_ZETA = 1.0


@dataclass(frozen=True)
class Layout:
    """Where the mass of the vehicle sits, derived from a parameter set.

    Attributes:
        corner_pos: (4, 3) wheel centres relative to the CG at static ride height [m],
            order fl, fr, rl, rr.
        chassis_mass: sprung mass [kg].
        chassis_com: (3,) chassis CG relative to the vehicle CG [m].
        chassis_inertia: (3,) principal inertia of the chassis about its own CG [kg m^2].
        knuckle_mass: one knuckle [kg].
        wheel_mass: one spinning wheel [kg].
        wheel_inertia: (3,) principal inertia of one wheel, spin about y [kg m^2].
        knuckle_inertia: (3,) principal inertia of one knuckle [kg m^2].
        sprung_corner_load: (4,) static load of each suspension spring [N].
        wheel_load: (4,) static normal load of each tyre [N].
    """

    corner_pos: np.ndarray
    chassis_mass: float
    chassis_com: np.ndarray
    chassis_inertia: np.ndarray
    knuckle_mass: float
    wheel_mass: float
    wheel_inertia: np.ndarray
    knuckle_inertia: np.ndarray
    sprung_corner_load: np.ndarray
    wheel_load: np.ndarray


def layout(vehicle: VehicleParams) -> Layout:
    """Distribute a parameter set's mass over chassis, knuckles and wheels.

    Raises:
        ValueError: naming the key when the set cannot be realised (unsprung mass heavier than
            the car, a yaw inertia smaller than the wheels alone give, a CG below the axles).
    """
    lat, body = vehicle.lateral, vehicle.body
    m_corner = body.wheel_mass
    m_chassis = lat.m - 4 * m_corner
    if m_chassis <= 0.2 * lat.m:
        raise ValueError(
            f"body.wheel_mass: four wheels of {m_corner} kg leave too little sprung mass "
            f"for m = {lat.m} kg"
        )
    if body.cg_height <= body.wheel_radius * 4 * m_corner / lat.m:
        raise ValueError(f"body.cg_height: {body.cg_height} m is too low for the wheel radius")
    r, w = body.wheel_radius, body.wheel_width
    corner_pos = corner_positions(vehicle)
    # The chassis CG balances the unsprung masses so that the vehicle CG is at the origin.
    chassis_com = -m_corner * corner_pos.sum(axis=0) / m_chassis
    m_k, m_w = _KNUCKLE_SHARE * m_corner, (1 - _KNUCKLE_SHARE) * m_corner
    i_spin = body.wheel_inertia
    i_wheel_diam = 0.5 * i_spin + m_w * w**2 / 12
    wheel_inertia = np.array([i_wheel_diam, i_spin, i_wheel_diam])
    i_k = 0.4 * m_k * (0.4 * r) ** 2
    knuckle_inertia = np.full(3, i_k)
    unsprung_yaw = np.sum(m_corner * (corner_pos[:, 0] ** 2 + corner_pos[:, 1] ** 2))
    unsprung_yaw += 4 * (i_wheel_diam + i_k)
    i_zz = lat.I_z - unsprung_yaw - m_chassis * (chassis_com[0] ** 2 + chassis_com[1] ** 2)
    if i_zz <= 0.05 * lat.I_z:
        raise ValueError(
            f"lateral.I_z: {lat.I_z} kg m^2 is smaller than the wheels alone contribute "
            f"({unsprung_yaw:.0f} kg m^2)"
        )
    chassis_inertia = np.array([_ROLL_FRACTION * i_zz, _PITCH_FRACTION * i_zz, i_zz])
    wb = lat.wheelbase
    front_sprung = m_chassis * (lat.l_r + chassis_com[0]) / wb
    rear_sprung = m_chassis - front_sprung
    sprung = GRAVITY * np.array([front_sprung, front_sprung, rear_sprung, rear_sprung]) / 2
    front_total = lat.m * lat.l_r / wb
    wheel_load = (
        GRAVITY * np.array([front_total, front_total, lat.m - front_total, lat.m - front_total]) / 2
    )
    return Layout(
        corner_pos=corner_pos,
        chassis_mass=m_chassis,
        chassis_com=chassis_com,
        chassis_inertia=chassis_inertia,
        knuckle_mass=m_k,
        wheel_mass=m_w,
        wheel_inertia=wheel_inertia,
        knuckle_inertia=knuckle_inertia,
        sprung_corner_load=sprung,
        wheel_load=wheel_load,
    )


@dataclass(frozen=True)
class RollStiffness:
    """Roll stiffness of the SUV about its roll axis (the ground: slide-joint suspension).

    Attributes:
        total: roll stiffness the set's roll gradient needs, springs and bars [N m/rad].
        springs: (2,) roll stiffness of the front and rear springs, k t² / 2 [N m/rad].
        bars: (2,) roll stiffness of the front and rear anti-roll bars [N m/rad].
        bar_rates: (2,) stiffness of the front and rear bar tendons, bars / t² [N/m].
        spring_rates: (4,) suspension spring rates fl, fr, rl, rr [N/m].
    """

    total: float
    springs: np.ndarray
    bars: np.ndarray
    bar_rates: np.ndarray
    spring_rates: np.ndarray


def spring_rates(vehicle: VehicleParams, lay: Layout | None = None) -> np.ndarray:
    """Suspension spring rates (4,) fl, fr, rl, rr [N/m], from the set's heave frequency.

    Each corner's rate puts its sprung mass (the chassis's static load on it) at
    ``suspension_frequency``.
    """
    lay = lay if lay is not None else layout(vehicle)
    omega = 2 * np.pi * vehicle.body.suspension_frequency
    return lay.sprung_corner_load / GRAVITY * omega**2


def roll_stiffness(vehicle: VehicleParams, lay: Layout | None = None) -> RollStiffness:
    """The anti-roll bar rates that give the set's roll gradient (derivation: the SUV README).

    The knuckles slide along the chassis z axis, so the roll axis is at the ground and the
    lateral inertial force of every mass, sprung and unsprung, rolls the chassis: in steady
    cornering K φ = m h a_y + m g h φ, so K = m g h (1 + 1 / G) for a gradient G [rad per g].

    Raises:
        ValueError: naming ``body.roll_gradient`` when the springs alone roll less than asked, or
            ``body.roll_stiffness_front_share`` when an axle's springs give more than its share.
    """
    body, lat = vehicle.body, vehicle.lateral
    k = spring_rates(vehicle, lay)
    tracks = np.array([body.track_front, body.track_rear])
    springs = np.array([k[0] + k[1], k[2] + k[3]]) * (tracks / 2) ** 2
    mgh = lat.m * GRAVITY * body.cg_height
    gradient = np.radians(body.roll_gradient)
    total = mgh * (1 + 1 / gradient)
    if total <= springs.sum():
        softest = np.degrees(mgh / (springs.sum() - mgh))
        raise ValueError(
            f"body.roll_gradient: {body.roll_gradient} deg/g needs a car softer in roll than "
            f"its springs alone (suspension_frequency {body.suspension_frequency} Hz); anti-roll "
            f"bars only stiffen, so it must be < {softest:.2f} deg/g"
        )
    share = body.roll_stiffness_front_share
    bars = np.array([share, 1 - share]) * total - springs
    if np.any(bars < 0):
        low, high = springs[0] / total, 1 - springs[1] / total
        raise ValueError(
            f"body.roll_stiffness_front_share: {share} leaves an axle stiffer in roll from its "
            f"springs alone than its share; allowed for this set: [{low:.3f}, {high:.3f}]"
        )
    return RollStiffness(
        total=float(total),
        springs=springs,
        bars=bars,
        bar_rates=bars / tracks**2,
        spring_rates=k,
    )


def _load_spec(scene: Path) -> mujoco.MjSpec:
    try:
        return mujoco.MjSpec.from_file(str(scene))
    except Exception as exc:  # MuJoCo raises ValueError or its own error types
        raise ValueError(f"{scene}: MJCF failed to load: {exc}") from None


def shape_spec(
    spec: mujoco.MjSpec,
    vehicle: VehicleParams,
    tyre_mode: TyreMode = "magic-formula",
    physics_step: float = 0.002,
    path: ReferencePath | None = None,
) -> None:
    """Rewrite an SUV spec in place for a parameter set.

    Args:
        spec: a spec holding the bodies, joints, geoms and actuators of ``suv.xml``.
        vehicle: the parameter set.
        tyre_mode: ``magic-formula`` (frictionless contacts; the plant applies tyre forces) or
            ``native`` (MuJoCo's own friction, condim 3, with the set's μ).
        physics_step: MuJoCo time step [s].
        path: redraw the scene's lane markings (if present) along this path.
    """
    if tyre_mode not in TYRE_MODES:
        raise ValueError(f"tyre_mode: got {tyre_mode!r}; allowed: {', '.join(TYRE_MODES)}")
    body = vehicle.body
    lay = layout(vehicle)
    spec.option.timestep = physics_step

    chassis = _need(spec.body("chassis"), "body", "chassis")
    chassis.pos = [0.0, 0.0, body.cg_height]
    chassis.explicitinertial = True
    chassis.mass = lay.chassis_mass
    chassis.ipos = lay.chassis_com
    chassis.iquat = [1.0, 0.0, 0.0, 0.0]
    chassis.inertia = lay.chassis_inertia
    # The visual body (massless, no contacts): placed and sized by the set.
    for name, placement in visual_geoms(vehicle).items():
        geom = _need(spec.geom(name), "geom", name)
        geom.pos = placement.pos
        geom.size = placement.size
        geom.quat = placement.quat
    hull = _need(spec.geom("hull"), "geom", "hull")
    hull.pos, hull.size = hull_box(vehicle)
    roll = roll_stiffness(vehicle, lay)
    for name, rate in zip(("antiroll_front", "antiroll_rear"), roll.bar_rates, strict=True):
        bar = _need(spec.tendon(name), "tendon", name)
        bar.stiffness = [float(rate), 0.0, 0.0]
        bar.springlength = [0.0, 0.0]
    steer_inertia = lay.knuckle_inertia[2] + lay.wheel_inertia[2]
    w_servo = _STEER_SERVO_OMEGA_STEP / physics_step
    kp = steer_inertia * w_servo**2
    kv = 2 * _STEER_SERVO_ZETA * steer_inertia * w_servo
    steer_range = 1.3 * body.steer_max
    for i, c in enumerate(CORNERS):
        knuckle = _need(spec.body(f"knuckle_{c}"), "body", f"knuckle_{c}")
        knuckle.pos = lay.corner_pos[i]
        knuckle.explicitinertial = True
        knuckle.mass = lay.knuckle_mass
        knuckle.inertia = lay.knuckle_inertia
        wheel = _need(spec.body(f"wheel_{c}"), "body", f"wheel_{c}")
        wheel.explicitinertial = True
        wheel.mass = lay.wheel_mass
        wheel.inertia = lay.wheel_inertia

        sprung_mass = lay.sprung_corner_load[i] / GRAVITY
        k = roll.spring_rates[i]
        susp = _need(spec.joint(f"suspension_{c}"), "joint", f"suspension_{c}")
        susp.stiffness = [k, 0.0, 0.0]
        susp.damping = [2 * body.suspension_damping_ratio * np.sqrt(k * sprung_mass), 0.0, 0.0]
        # Preload: the spring carries its static load at zero joint position.
        susp.springref = -lay.sprung_corner_load[i] / k
        susp.range = [-body.suspension_travel, body.suspension_travel]

        tyre = _need(spec.geom(f"tyre_{c}"), "geom", f"tyre_{c}")
        tyre.size = [body.wheel_radius, body.wheel_width / 2, body.wheel_radius]
        if tyre_mode == "native":
            tyre.condim = 3
            tyre.friction = [body.mu, 0.005, 0.0001]
        else:
            tyre.condim = 1
        _need(spec.geom(f"wheel_{c}_visual"), "geom", f"wheel_{c}_visual").size = [
            body.wheel_radius,
            body.wheel_width / 2,
            0.0,
        ]
        _need(spec.site(f"touch_{c}"), "site", f"touch_{c}").size = [
            1.1 * body.wheel_radius,
            0.0,
            0.0,
        ]

        if c in ("fl", "fr"):
            _need(spec.joint(f"steer_{c}"), "joint", f"steer_{c}").range = [
                -steer_range,
                steer_range,
            ]
            act = _need(spec.actuator(f"steer_{c}"), "actuator", f"steer_{c}")
            act.ctrlrange = [-steer_range, steer_range]
            # A position servo: force = kp (ctrl - q) - kv q̇.
            act.gainprm[0] = kp
            act.biasprm[:3] = [0.0, -kp, -kv]

    road = _find_geom(spec, "road")
    if road is not None:
        road.condim = 3 if tyre_mode == "native" else 1
        road.friction = [body.mu, 0.005, 0.0001]
    if path is not None:
        _draw_markings(spec, path)


def hull_box(vehicle: VehicleParams) -> tuple[list[float], list[float]]:
    """The collision hull in the chassis frame: (centre, half-sizes) [m].

    The body's bounding box: bumper to bumper, side to side, from the sill (0.85 wheel radii
    above the ground, as the visual body's) to the roof.
    """
    b, lat = vehicle.body, vehicle.lateral
    ground = -b.cg_height
    sill, roof = ground + 0.85 * b.wheel_radius, ground + b.height
    centre = [(lat.l_f - lat.l_r) / 2, 0.0, (sill + roof) / 2]
    return centre, [b.length / 2, b.width / 2, (roof - sill) / 2]


def _need(element: object, kind: str, name: str) -> object:
    if element is None:
        raise KeyError(f"no {kind} named {name!r}")
    return element


def _find_geom(spec: mujoco.MjSpec, name: str) -> mujoco.MjsGeom | None:
    return next((g for g in spec.geoms if g.name == name), None)


def _draw_markings(spec: mujoco.MjSpec, path: ReferencePath) -> None:
    markings = path.lane_markings()
    for geom in list(spec.geoms):
        key = geom.name.replace("_", "/", 1)
        if geom.name.startswith(("right_", "left_")) and key not in markings:
            geom.rgba = [0.0, 0.0, 0.0, 0.0]  # a road that follows the path has one carriageway
    for key, line in markings.items():
        geom = _find_geom(spec, key.replace("/", "_"))
        if geom is None:
            continue
        if np.ptp(line[:, 1]) > 1e-9:
            # The scene's markings are straight boxes; a curved one is drawn in the recording.
            geom.rgba = [0.0, 0.0, 0.0, 0.0]
            continue
        x0, x1 = float(line[0, 0]), float(line[-1, 0])
        geom.pos = [(x0 + x1) / 2, float(line[0, 1]), geom.pos[2]]
        geom.size = [(x1 - x0) / 2, geom.size[1], geom.size[2]]


def compile_spec(spec: mujoco.MjSpec, source: str | Path) -> mujoco.MjModel:
    """Compile a spec; a failure is a ValueError naming ``source`` and MuJoCo's message."""
    try:
        return spec.compile()
    except Exception as exc:  # MuJoCo raises ValueError or its own error types
        raise ValueError(f"{source}: MJCF failed to compile: {exc}") from None


def build_model(
    vehicle: VehicleParams,
    scene: str | Path = SCENE_XML,
    tyre_mode: TyreMode = "magic-formula",
    physics_step: float = 0.002,
    path: ReferencePath | None = None,
) -> mujoco.MjModel:
    """Compile the SUV scene for a parameter set.

    Args:
        vehicle: the parameter set.
        scene: MJCF scene that includes (or is) the SUV model.
        tyre_mode: ``magic-formula`` or ``native``.
        physics_step: MuJoCo time step [s].
        path: redraw the lane markings along this path.

    Raises:
        ValueError: the parameter set cannot be realised (naming the key), or the MJCF fails to
            load or compile (naming the file and MuJoCo's message).
    """
    if not (np.isfinite(physics_step) and physics_step > 0):
        raise ValueError(f"physics_step: must be a finite step > 0 s, got {physics_step!r}")
    scene = Path(scene)
    spec = _load_spec(scene)
    try:
        shape_spec(spec, vehicle, tyre_mode, physics_step, path)
    except KeyError as exc:
        raise ValueError(f"{scene}: not an SUV model: {exc}") from None
    return compile_spec(spec, scene)


FLEET_SPACING = 10.0  # [m] between the cars' rest poses along y in a fleet's model
HULL_CONTYPE = 2  # the hulls' contype and conaffinity bit (the tyres and the road use bit 1)


def car_prefix(index: int) -> str:
    """The name prefix of car ``index``'s elements in a fleet's model."""
    return f"car{index}/"


def build_fleet_model(
    vehicles: list[VehicleParams],
    scene: str | Path = SCENE_XML,
    tyre_mode: TyreMode = "magic-formula",
    physics_step: float = 0.002,
    path: ReferencePath | None = None,
) -> mujoco.MjModel:
    """Compile one model holding one SUV per parameter set, each shaped by its own set.

    The scene's own car is taken out; each car is ``assets/suv/suv.xml`` shaped by its set
    (:func:`shape_spec`) and attached to the world under the prefix :func:`car_prefix` (its
    bodies, joints, geoms, sites, tendons, actuators and sensors), car i resting at y =
    ``FLEET_SPACING`` · i until the plant places it. Fleet-wide: the physics step, the tyre
    mode and the scene.

    Raises:
        ValueError: as :func:`build_model`.
    """
    if not vehicles:
        raise ValueError("vehicles: a fleet's model needs at least one car")
    if not (np.isfinite(physics_step) and physics_step > 0):
        raise ValueError(f"physics_step: must be a finite step > 0 s, got {physics_step!r}")
    scene = Path(scene)
    spec = _load_spec(scene)
    try:
        shape_spec(spec, vehicles[0], tyre_mode, physics_step, path)
        _remove_car(spec)
        car_file = _car_file(spec, scene)
        for i, vehicle in enumerate(vehicles):
            car = _load_spec(car_file)
            shape_spec(car, vehicle, tyre_mode, physics_step, None)
            frame = spec.worldbody.add_frame(pos=[0.0, FLEET_SPACING * i, 0.0])
            spec.attach(car, prefix=car_prefix(i), frame=frame)
    except KeyError as exc:
        raise ValueError(f"{scene}: not an SUV model: {exc}") from None
    return compile_spec(spec, scene)


def _car_file(spec: mujoco.MjSpec, scene: Path) -> Path:
    """The SUV's own MJCF beside the scene (``suv.xml``)."""
    car = scene.parent / "suv.xml"
    if not car.exists():
        raise KeyError(f"no SUV model {car} beside the scene")
    return car


def _remove_car(spec: mujoco.MjSpec) -> None:
    """Take the scene's own SUV out (its chassis subtree and what refers to it)."""
    for group in (spec.sensors, spec.actuators, spec.tendons):
        for element in list(group):
            spec.delete(element)
    spec.delete(_need(spec.body("chassis"), "body", "chassis"))
