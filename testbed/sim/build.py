"""A run's objects from its scenario: the one place a :class:`~testbed.config.Scenario` is built.

A scenario is data (:mod:`testbed.config.schema`): the file's tables, validated. What a run is
made of comes from it here: the road (:func:`road`), the speed plan (:func:`speed_plan`), the
plant (:func:`plant`), what every controller is given (:func:`controller_setup`), the
controllers (:func:`controller`) and the cloud's speed controller (:func:`speed_controller`).
:func:`check` builds what a scenario's validity depends on (a user's road, a controller
reference, the paper formulation's conditioning) so that bad input is found before any work;
every command that runs a scenario calls it once, right after loading.

The road and the speed plan are built once per scenario object and kept with it (a waypoint
road's spline fit takes about 0.5 s); pickling a scenario drops them.
"""

from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from controllers.base import (
    Controller,
    ControllerSetup,
    GainMatrices,
    LinearModelData,
    RoadPreview,
    SpeedData,
    VehicleData,
)
from controllers.longitudinal import SpeedController, make_speed_controller
from controllers.registry import (
    SCHEDULED_CONTROLLERS,
    ControllerRef,
    ControllerReferenceError,
    accepted_options,
    build_controller,
    load_class,
    parse_reference,
)
from testbed.config import Scenario
from testbed.errors import BadInput
from testbed.plant.base import InitialCondition, Plant
from testbed.plant.lateral_model import LateralModel
from testbed.plant.plants import PLANTS, PlantSetup, build_plant
from testbed.plant.road import PATHS, ReferencePath, road_of
from testbed.plant.speed_profile import SpeedPlan
from testbed.plant.tracks import path_from_segments, path_from_waypoints, read_waypoints
from testbed.tables import keyed

__all__ = [
    "check",
    "controller",
    "controller_model",
    "controller_setup",
    "curvature_limit",
    "initial",
    "plant",
    "plant_setup",
    "road",
    "road_preview",
    "speed_controller",
    "speed_plan",
    "start_station",
]

# The path is built this much longer than the nominal distance of a run, so a vehicle that runs
# a little ahead (or looks l_s ahead) still projects onto it.
_PATH_MARGIN = 60.0  # [m]
_PATH_MIN_LENGTH = 200.0  # [m]


def _kept(scenario: Scenario, name: str, make: Any) -> Any:
    """``make()`` built once per scenario object (kept in its ``__dict__``, not pickled)."""
    held = scenario.__dict__
    if name not in held:
        held[name] = make()
    return held[name]


def speed_plan(scenario: Scenario) -> SpeedPlan | None:
    """The planned speed per control step, one more than the run's; None without a profile."""

    def make() -> SpeedPlan | None:
        p = scenario.speed.profile
        return None if p is None else p.plan(scenario.network.control_period, scenario.n_steps + 1)

    return _kept(scenario, "_speed_plan", make)


def _distance(scenario: Scenario) -> float:
    """The run's planned distance [m]."""
    plan = speed_plan(scenario)
    return scenario.plant.speed * scenario.duration if plan is None else float(plan.s[-1])


def road(scenario: Scenario) -> ReferencePath:
    """The reference path, long enough for the run.

    The segments, a waypoint CSV, or the road function ``[road] path`` names (a shipped road or
    a user's: :func:`testbed.plant.road.road_of`).

    Raises:
        BadInput: at ``road.path``: a user's road function that fails or returns too little.
    """

    def make() -> ReferencePath:
        needed = scenario.road.initial_s + _distance(scenario) + _PATH_MARGIN
        total = max(_PATH_MIN_LENGTH, float(math.ceil(needed)))
        r = scenario.road
        if r.segments:
            pieces = tuple(tuple(sorted(p.items())) for p in r.segments)
            return _segments_path(pieces, total)
        if r.path.endswith(".csv"):
            csv = Path(r.path)
            stat = csv.stat() if csv.is_file() else None
            key = (stat.st_mtime_ns, stat.st_size) if stat else None
            return _waypoint_path(r.path, key, total, r.closed)
        try:
            return road_of(r.path, total)
        except BadInput as exc:
            raise exc.within("road") from None

    return _kept(scenario, "_road", make)


@lru_cache(maxsize=16)
def _waypoint_path(
    file: str, _stamp: tuple[int, int] | None, total: float, closed: bool | None
) -> ReferencePath:
    """A waypoint file's path, fitted once per file version and length (the fit takes ~0.5 s)."""
    x, y = read_waypoints(file)
    try:
        return path_from_waypoints(x, y, name=Path(file).stem, total=total, closed=closed)
    except ValueError as exc:
        raise BadInput(f"{file}: {exc}", key=("road", "path")) from None


@lru_cache(maxsize=16)
def _segments_path(pieces: tuple[tuple[tuple[str, Any], ...], ...], total: float) -> ReferencePath:
    return path_from_segments([dict(p) for p in pieces], name="segments", total=total)


def start_station(scenario: Scenario) -> float:
    """``road.initial_s`` [m]; on a circuit, taken within the lap (modulo its length)."""
    return float(road(scenario).wrap(scenario.road.initial_s))


def initial(scenario: Scenario) -> InitialCondition:
    """Initial offset, heading and station (on a circuit, the station within its lap)."""
    r = scenario.road
    return InitialCondition(r.initial_offset, r.initial_heading, start_station(scenario))


def controller_model(scenario: Scenario) -> LateralModel:
    """The controllers' nominal discrete model: controller.model at plant.speed, T_c."""
    c = scenario.controller
    return LateralModel.from_params(
        c.model.lateral, dt=scenario.network.control_period, v=scenario.plant.speed,
        n_states=c.n_states,
    )  # fmt: skip


def plant_setup(scenario: Scenario) -> PlantSetup:
    """What the scenario's plant is built from (:class:`~testbed.plant.plants.PlantSetup`).

    With a speed profile the vehicle starts at the plan's first speed; a cloud speed controller
    drives it through the drive/brake actuator (``drive``) instead of the plant's speed hold.
    """
    p, plan, sc = scenario.plant, speed_plan(scenario), scenario.speed
    return PlantSetup(
        vehicle=p.vehicle,
        road=road(scenario),
        speed=p.speed if plan is None else float(plan.v[0]),
        control_period=scenario.network.control_period,
        noise=scenario.noise,
        initial=initial(scenario),
        physics_step=p.physics_step,
        tyre=p.tyre,
        drive=None if plan is None or sc.control == "vehicle" else sc.drive,
        plan=plan,
    )


def plant(scenario: Scenario) -> Plant:
    """A fresh plant of the scenario's kind (call ``reset(seed)`` before use).

    Every plant, built-in or a user's, is ``PLANTS.resolve(kind)(setup)``
    (:func:`testbed.plant.plants.build_plant`) with the setup of :func:`plant_setup`.

    Raises:
        BadInput: at ``plant.kind``: a user's plant that cannot be built (its message shown).
    """
    setup = plant_setup(scenario)
    try:
        return build_plant(scenario.plant.kind, setup)
    except BadInput as exc:
        raise exc.within("plant") from None


def speed_controller(scenario: Scenario) -> SpeedController | None:
    """A fresh cloud speed controller; None when the plant holds the speed (or no profile)."""
    sc = scenario.speed
    if not scenario.profiled or sc.control == "vehicle":
        return None
    d = sc.drive
    options = {"kp": sc.kp, "ki": sc.ki} if sc.control == "pi" else {}
    return make_speed_controller(
        sc.control,
        scenario.network.control_period,
        scenario.controller.input_bounds,
        d.max_accel,
        d.max_decel,
        time_constant=d.time_constant,
        **options,
    )


def controller_setup(scenario: Scenario) -> ControllerSetup:
    """What every controller is built with (the controllers.base contract)."""
    c, g = scenario.controller, scenario.controller.gains
    dt = scenario.network.control_period
    model = controller_model(scenario)
    lat, body = c.model.lateral, c.model.body
    plan = speed_plan(scenario)
    sched = c.schedule
    schedule = ()
    if sched is not None:
        schedule = tuple(
            (
                float(v),
                LinearModelData.of(LateralModel.from_params(lat, dt=dt, v=v, n_states=c.n_states)),
                GainMatrices(p.K_lqr, p.K, p.L, sched.name),
            )
            for v, p in zip(sched.speeds, sched.points, strict=True)
        )
    return ControllerSetup(
        model=LinearModelData.of(model),
        control_period=dt,
        output_bounds=c.output_bounds,
        input_bounds=c.input_bounds,
        gains=GainMatrices(g.K_lqr, g.K, g.L, g.name),
        u_max=c.u_max,
        state_names=tuple(model.state_names),
        vehicle=VehicleData(
            l_f=lat.l_f,
            l_r=lat.l_r,
            preview_distance=lat.l_s,
            mass=lat.m,
            yaw_inertia=lat.I_z,
            c_f=lat.c_f,
            c_r=lat.c_r,
            steer_max=body.steer_max,
            steer_rate_max=body.steer_rate_max,
        ),
        speed=SpeedData(
            scenario.plant.speed,
            None if plan is None else plan.v[: scenario.n_steps],
            tuple(scenario.speed.fade),
        ),
        road=road_preview(scenario),
        schedule=schedule,
    )


def road_preview(scenario: Scenario, spacing: float = 0.25, horizon: float = 50.0) -> RoadPreview:
    """The road ahead as the controllers are given it, over the run's planned distance.

    On a circuit the samples run on lap after lap (and cover one lap at least), and the
    preview knows the lap's length (``RoadPreview.lap_length``).

    Args:
        scenario: the scenario.
        spacing: ds between samples [m].
        horizon: how far past the run's planned end the samples reach [m].
    """
    path = road(scenario)
    start = start_station(scenario)
    reach = _distance(scenario) + horizon
    if path.lap_length is not None:
        reach = max(reach, path.lap_length)
    s = start + spacing * np.arange(math.ceil(reach / spacing) + 1)
    return RoadPreview(
        spacing=spacing,
        start=start,
        horizon=horizon,
        x=np.interp(s, path.s, path.x),
        y=np.interp(s, path.s, path.y),
        heading=np.interp(s, path.s, path.heading),
        curvature=path.curvature_at(s),
        lap_length=path.lap_length,
    )


def controller(scenario: Scenario, name: str) -> Controller:
    """A fresh controller by name or reference, with the scenario's model, gains, bounds.

    Every controller, built-in or a user's, is built the same way: ``Class(setup, **options)``
    (controllers.registry.build_controller). A built-in is given the ``[controller]`` keys its
    constructor names (``law``, ``formulation``, ``mpc``); a user's class the
    ``[controller.options]`` table. With a gain schedule, ``lqr`` and ``proposed`` are the
    speed-scheduled classes (:mod:`controllers.scheduled`); the other controllers keep the
    fixed gains and model.

    Raises:
        BadInput: an unknown name, a reference that cannot be loaded, an option its class
            does not take, or a constructor that raises (its message shown).
    """
    try:
        ref = parse_reference(name)
        if ref.is_builtin and scenario.controller.schedule is not None:
            ref = parse_reference(SCHEDULED_CONTROLLERS.get(ref.ref, ref.ref))
            ref = ControllerRef(name, "builtin", ref.target, ref.attribute)
        c = scenario.controller
        if ref.is_builtin:  # each takes the [controller] keys its constructor names
            names, _, _ = accepted_options(load_class(ref))
            given = {"law": c.law, "formulation": c.formulation, "mpc": c.mpc}
            options = {k: v for k, v in given.items() if k in names}
        else:
            options = scenario.controller_options(ref)
        return build_controller(ref, controller_setup(scenario), options, ref.label)
    except ControllerReferenceError as exc:
        raise BadInput(f"{_origin_of(scenario, str(exc))}: {exc}") from None


def _origin_of(scenario: Scenario, message: str) -> str:
    """What an error building a controller names: a ``--set`` that caused it, or the file.

    The setting whose key the message starts with (``controller.options.gain: ...``); for a
    constructor that raised, the settings of what constructors are given (the options, the
    built-ins' ``law``, ``formulation``, ``mpc``); else the scenario's file.
    """
    head = message.split(":", 1)[0].strip()
    settings = scenario.settings
    named = [src for key, src in settings if head == key or head.startswith(key + ".")]
    if not named and "(setup, **options) raised" in message:
        given = ("controller.options", "controller.law", "controller.formulation")
        named = [
            src
            for key, src in settings
            if key.startswith(("controller.mpc", *given)) or key in ("controller", *given)
        ]
    return ", ".join(named) if named else (scenario.source or scenario.name)


def _curvature_limits(scenario: Scenario) -> tuple[float, float, float]:
    """The steering limit tan δ_max / wheelbase, the grip μ g / v² [1/m] and that v [m/s]."""
    lat, body = scenario.plant.vehicle.lateral, scenario.plant.vehicle.body
    steer = math.tan(body.steer_max) / lat.wheelbase
    speed = scenario.plant.speed
    plan = speed_plan(scenario)
    if plan is not None:
        speed = max(speed, float(np.max(plan.v)))
    return steer, body.mu * 9.81 / speed**2, speed


def curvature_limit(scenario: Scenario) -> float:
    """The sharpest curvature the scenario's vehicle can drive at its speed [1/m]."""
    steer, grip, _ = _curvature_limits(scenario)
    return min(steer, grip)


def _check_road(scenario: Scenario) -> None:
    """BadInput unless the vehicle can drive the road's curvature.

    A curvature beyond the steering limit (tan δ_max / wheelbase) or the grip at the scenario's
    speed (μ g / v²) is refused, naming where along the path.
    """
    lat, body = scenario.plant.vehicle.lateral, scenario.plant.vehicle.body
    steer, grip, speed = _curvature_limits(scenario)
    limit = min(steer, grip)
    path = road(scenario)
    i, kappa = path.sharpest()
    if not abs(kappa) <= limit:
        r = scenario.road
        which = r.path or "segments"
        sharp = (
            f"curvature {kappa:.3g} 1/m"
            if math.isfinite(kappa)
            else "an infinite curvature (the path turns back on itself)"
        )
        raise BadInput(
            f"{which}: {sharp} "
            f"at s = {path.s[i]:.1f} m is beyond what the vehicle can drive: "
            f"at most {limit:.3g} 1/m (steering {body.steer_max:g} rad on a "
            f"{lat.wheelbase:g} m wheelbase: {steer:.3g} 1/m; grip mu g at {speed:g} m/s: "
            f"{grip:.3g} 1/m)",
            key=("road", "segments" if r.segments else "path"),
        )


def check(scenario: Scenario) -> Scenario:
    """The checks of a scenario that need what it builds; it, unchanged, when it passes.

    A controller reference whose class cannot be loaded, the paper formulation of the
    predictor-observers where S = (A^-h1 + A^-h2)/2 is not invertible in float64, and a user's
    road (a bad waypoint file, a curve the vehicle cannot drive).

    Raises:
        BadInput: naming the key (``controllers``, ``controller.formulation``, ``road.path``,
            ``road.segments``) and the file.
    """
    try:
        _checks(scenario)
    except BadInput as exc:
        raise exc.from_source(scenario.source or scenario.name) from None
    return scenario


def _checks(scenario: Scenario) -> None:
    for name in scenario.controllers:
        ref = parse_reference(name)
        if not ref.is_builtin:
            try:
                load_class(ref)
            except ControllerReferenceError as exc:
                text = str(exc).removeprefix("controller: ")
                raise BadInput(text, key=("controllers",)) from None
    if scenario.controller.formulation == "paper" and {"proposed", "gonzalez"} & set(
        scenario.controllers
    ):
        from controllers.predictor_observer import PredictorObserver

        try:
            PredictorObserver(
                controller_setup(scenario), law=scenario.controller.law, formulation="paper"
            )
        except ValueError as exc:
            raise BadInput(keyed(exc).detail, key=("controller", "formulation")) from None
    if scenario.road.segments or scenario.road.path not in PATHS:  # a user's road
        _check_road(scenario)
    if scenario.plant.kind not in PLANTS.builtins:  # a user's plant: built once, to find its errors
        plant(scenario)
