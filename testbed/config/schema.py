"""The scenario schema: a validated, frozen :class:`Scenario` and its tables.

Scenario files are read and written by :mod:`testbed.config.io`.

A scenario names one experiment: the plant, the road, the sensor noise, the two network
channels, the controllers and the gains they run with. Shipped scenarios live in
``testbed/config/scenarios/``; a user's scenario is any TOML file of the same shape::

    name = "paper-sim"          # [A-Za-z0-9_.-]+, default: the file's stem
    description = "..."
    duration = 20.0             # [s] simulated time of one run
    seed = 0                    # default seed of `testbed run`
    seeds = 10                  # default number of seeds of sweeps and `testbed reproduce`
    controllers = ["lqr", "mpc", "gonzalez", "proposed"]   # or references (below)
    divergence_limit = 5.0      # [m] |y_L| beyond which a run stops, flagged diverged

    [plant]
    kind = "mujoco"             # mujoco | linear | point-mass (a [platoon]'s)
    vehicle = "hatchback"       # shipped set (assets/vehicles), TOML path, or an inline table
    speed = 5.0                 # [m/s]
    tyre = "magic-formula"      # magic-formula | native (MuJoCo plant only)
    physics_step = 0.002        # [s]; the control period must be a whole multiple of it

    [road]
    path = "lane-change"        # lane-change | iso-dlc | iso-3888-2 | straight, or "track.csv"
                                # (columns x, y [m], waypoints; testbed.plant.tracks)
    # segments = [{ kind = "straight", length = 30 }, { kind = "clothoid", length = 20,
    #              curvature = 0.02 }, { kind = "arc", length = 40, curvature = 0.02 }]
    # closed = true             # a CSV circuit, driven lap after lap (default: when its last
                                # waypoint is its first)
    initial_offset = 1.0        # [m] CG offset from the path, positive left
    initial_heading = 0.0       # [rad] heading relative to the path
    initial_s = 0.0             # [m] arc length of the start

    [noise]
    std = [0.0035, 0.0017, 0.0017, 0.02]   # 1σ of [β, r, ψ_L, y_L] [rad, rad/s, rad, m]

    [network]
    control_period = 0.05       # [s] T_c

    [network.uplink]            # sensor → cloud (output delay d^O)
    delay = { kind = "uniform", low = 4, high = 7 }   # [steps], or a model in seconds, or a
                                # trace (testbed.network.spec, docs/network.md)
    loss = 0.0                  # packet loss probability [0, 1), or a gilbert-elliott table
    rule = "delay-line"         # freshest | delay-line (testbed.network.channel)
    duplicate = 0.0             # probability a packet is sent twice (freshest only)

    [network.downlink]          # cloud → actuator (input delay d^I)
    delay = { kind = "sum", parts = [{ kind = "constant", low = 2 },
                                     { kind = "uniform", low = 0, high = 4 }] }
    apply = "tick"              # tick | arrival (the next physics step; MuJoCo plant only)
    compute = { kind = "gamma", shape = 2.0, scale = 0.002 }  # optional; or "measured"

    [network.clock]             # optional: cloud clock minus vehicle clock
    offset = 0.0                # [s]
    drift = 0.0                 # [s/s]

    [controller]
    model = "hatchback"         # nominal vehicle the controllers predict with (name, path, table)
    n_states = 4                # 4: [β, r, ψ_L, y_L]; 3: [r, ψ_L, y_L]
    gains = "paper-sim"         # shipped gain set (assets/gains), TOML path, or inline table
    output_bounds = [4, 7]      # [h1^O, h2^O] the controllers are told; default: the uplink's
    input_bounds = [3, 5]       # [h1^I, h2^I]; default: the downlink's
    law = "s-inverse"           # s-inverse | literal (controllers.predictor_observer)
    formulation = "state"       # state | paper (docs/predictor-observer-numerics.md)
    u_max = 0.6                 # [rad] saturation of LQR and the predictor-observers (optional)
    schedule = "paper-sim-5-15" # optional: gains per speed (assets/schedules or a TOML path);
                                # lqr and proposed are then scheduled across speed (docs/speed.md)

    [controller.options]        # keyword arguments of the controllers given by reference
    horizon = 12                # (a sub-table named by a controller's label: for it alone)

    [controller.mpc]            # optional: controllers.mpc.MPCConfig fields (Table 3 defaults)
    output_weights = [0.05, 0.1, 0.1, 0.2]
    input_weight = 1.0
    prediction_horizon = 15
    control_horizon = 3
    u_max = 0.2

    [speed]                     # optional (docs/speed.md); without it, plant.speed throughout
    profile = [[0, 5], [4, 5], [9, 15]]   # [x, v]: x time [s] or distance [m], v [m/s]
    basis = "time"              # time | distance
    accel_max = 2.0             # [m/s^2] planned limits (within the drive's own)
    decel_max = 3.0             # [m/s^2]
    jerk_max = 2.0              # [m/s^3]
    control = "pi"              # vehicle (the plant's speed hold) | pi | mpc (from the cloud)
    kp = 0.8                    # [1/s]   pi only
    ki = 0.2                    # [1/s^2] pi only
    fade = [0.5, 1.5]           # [m/s] steering off below the first, on above the second

    [speed.drive]               # the drive/brake actuator of control = pi | mpc
    max_accel = 3.0             # [m/s^2]
    max_decel = 6.0             # [m/s^2]
    time_constant = 0.2         # [s]
    hold_speed = 0.2            # [m/s] the standstill damper reaches the full brake force here

    [fleet]                     # optional: N vehicles on one cloud, sharing cells and a server
    size = 1                    # (testbed.config.fleet, docs/fleet.md)

    # [platoon]                 # instead of [fleet], with plant.kind = "point-mass" or "mujoco":
    #                           # a leader and N CACC followers (testbed.config.platoon,
    #                           # docs/platoon.md)

With a profile, ``plant.speed`` is the speed the controllers' fixed model is made for; the
vehicle starts at the profile's first speed and follows the plan.

A controller is a built-in name or a reference (controllers.registry): ``package.module:Class``,
``path/to/file.py:Class`` or a name registered under the entry-point group
``testbed.controllers``; the class follows the construction contract of controllers.base and
gets :func:`testbed.sim.build.controller_setup` and its ``[controller.options]``.

Relative paths inside a scenario file are taken relative to that file. The keys a table allows
and their types are its dataclass's fields (:mod:`testbed.tables`; the fields holding a
reference say how they are read in :mod:`testbed.config.fields`), so a new field is a new key.
Every key is checked: an unknown key, a wrong type or a value out of range is a
:class:`~testbed.errors.BadInput` naming the file, the key and what is allowed.

:meth:`Scenario.to_dict` gives the *resolved* scenario, with the vehicle parameter sets and the
gains written inline, so the ``scenario.toml`` beside a run's output reproduces it on its own.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

from controllers.base import (
    DelayBounds,
)
from controllers.fade import DEFAULT_FADE, check_fade
from controllers.mpc import MPCConfig
from controllers.predictor_observer import ControlLaw, Formulation
from controllers.registry import (
    CONTROLLER_NAMES,
    ControllerRef,
    ControllerReferenceError,
    parse_reference,
    unique_labels,
)
from testbed.config.fields import (
    gains_table,
    read_channel,
    read_controllers,
    read_gains,
    read_plant_kind,
    read_road_path,
    read_schedule,
    read_vehicle,
    told_bounds_key,
)
from testbed.config.fleet import (
    FleetConfig,
    check_cell_channels,
    check_channels,
    fleet_to_dict,
)
from testbed.config.platoon import PlatoonConfig
from testbed.config.schedule import GainSchedule
from testbed.errors import BadInput
from testbed.network.channel import (
    DELAY_MAX,
    ChannelConfig,
    ReceiverRule,
    delay_bounds_steps,
)
from testbed.network.clock import ClockConfig
from testbed.network.delays import Constant
from testbed.network.spec import channel_to_dict
from testbed.network.trace import TraceReplay
from testbed.params import (
    GainSet,
    VehicleParams,
    load_gains,
    load_vehicle,
)
from testbed.plant.base import SensorNoise, TyreMode
from testbed.plant.lateral_model import StateCount
from testbed.plant.mujoco.actuators import DriveBrake
from testbed.plant.plants import PLANTS
from testbed.plant.road import PATHS, ROADS
from testbed.plant.speed_profile import SpeedProfile
from testbed.plant.tracks import (
    read_segments,
)
from testbed.tables import check_fields, key, keyed, to_table, toml_field

__all__ = [
    "FORMULATIONS",
    "LAWS",
    "PLANT_KINDS",
    "RULES",
    "SPEED_CONTROLS",
    "ControllerConfig",
    "NetworkConfig",
    "PlantConfig",
    "RoadConfig",
    "Scenario",
    "SpeedConfig",
    "SpeedControl",
]

# How the cloud's speed side works: the plant's own speed hold, or a controller over the network.
SpeedControl = Literal["vehicle", "pi", "mpc"]
# The allowed values of each, for listings and option choices (the Literal is the one list).
PLANT_KINDS: tuple[str, ...] = PLANTS.builtins  # the built-in plants (their registry's list)
SPEED_CONTROLS: tuple[str, ...] = get_args(SpeedControl)
LAWS: tuple[str, ...] = get_args(ControlLaw)
FORMULATIONS: tuple[str, ...] = get_args(Formulation)
RULES: tuple[str, ...] = get_args(ReceiverRule)
_NAME_RE = re.compile(r"^[A-Za-z0-9_.-]+$")
# Bounds of the settings a command line can also give (testbed/cli/options.py checks its options
# against the same numbers).
NAME_MAX = 100  # characters of a scenario name (it names run directories)
DURATION_MAX = 3600.0  # [s] of one run
SEED_MAX = 2**63 - 1  # the largest integer a TOML file (scenario.toml) holds
SEEDS_MAX = 10_000  # seeds of a sweep
HORIZON_MAX = 200  # [steps] MPC prediction horizon
SPEED_MAX = 60.0  # [m/s] of the vehicle
# The path is built this much longer than the nominal distance of a run, so a vehicle that runs
# a little ahead (or looks l_s ahead) still projects onto it.
_PATH_MARGIN = 60.0  # [m]
_PATH_MIN_LENGTH = 200.0  # [m]
DEFAULT_ROAD = "lane-change"  # the road of a scenario that names none


# ---------------------------------------------------------------------------------------------
# Configuration tables
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlantConfig:
    """The ``[plant]`` table.

    Attributes:
        kind: a plant of :data:`testbed.plant.plants.PLANTS`: ``mujoco`` (the MuJoCo SUV),
            ``linear`` (the paper's 4-state discrete model), ``point-mass`` (the longitudinal
            point masses with actuator lag of a ``[platoon]``), or a user's plant
            (``package.module:Class``, ``file.py:Class``, an entry point of
            ``testbed.plants``), built as ``Class(setup)``.
        vehicle: the plant's vehicle parameter set.
        speed: longitudinal speed [m/s].
        tyre: ``magic-formula`` or ``native`` tyre forces (MuJoCo plant only).
        physics_step: MuJoCo time step [s].
    """

    kind: str = key(
        "mujoco",
        doc="the MuJoCo SUV, the paper's 4-state linear model, a platoon's point masses, or a "
        "plant of one's own",
        form=f"one of {', '.join(PLANTS.builtins)}, or package.module:Class, file.py:Class, an "
        f"entry point of {PLANTS.group}",
        parse=read_plant_kind,
    )
    vehicle: VehicleParams = key(
        default_factory=lambda: load_vehicle("hatchback"),
        doc="the plant's vehicle parameter set (assets/vehicles)",
        form="vehicle set: name, TOML path or table",
        parse=read_vehicle,
    )
    speed: float = key(5.0, unit="m/s", range=f"(0, {SPEED_MAX:g}]", doc="longitudinal speed")
    tyre: TyreMode = key("magic-formula", doc="tyre forces (MuJoCo plant only)")
    physics_step: float = key(
        0.002, unit="s", range="(0, 0.05]", doc="MuJoCo time step; T_c a whole multiple of it"
    )

    def __post_init__(self) -> None:
        check_fields(self)
        if self.kind not in PLANTS.builtins:
            PLANTS.resolve(self.kind)  # a reference that does not load is refused here
        if not isinstance(self.vehicle, VehicleParams):
            raise BadInput("must be a vehicle parameter set", key=("vehicle",))


@dataclass(frozen=True)
class RoadConfig:
    """The ``[road]`` table.

    Attributes:
        path: name of a shipped reference path (:data:`testbed.plant.road.PATHS`), a CSV
            file of waypoints (columns ``x``, ``y`` [m]; :mod:`testbed.plant.tracks`), or a
            road function of one's own (``package.module:function``, ``file.py:function`` or
            an entry point of ``testbed.roads``: :data:`testbed.plant.road.ROADS`); "" with
            ``segments``. Neither given: :data:`DEFAULT_ROAD`.
        initial_offset: CG offset from the path at the start, positive left [m].
        initial_heading: heading relative to the path at the start [rad].
        initial_s: arc length of the start along the path [m].
        segments: the path as pieces ``{kind, length, curvature}`` (straight, arc, clothoid),
            instead of ``path``; empty for none (an empty list in a file is refused).
        closed: for a waypoint CSV, whether it is a circuit (its last waypoint joined to its
            first, driven lap after lap); None (the key left out): a circuit when its last
            waypoint is its first.
    """

    path: str = key(
        "",
        doc="the reference path (default: lane-change, or the segments)",
        form=f"one of {', '.join(PATHS)}, a waypoint CSV (columns x, y [m]), or a road "
        f"function: package.module:function, file.py:function, an entry point of {ROADS.group}",
        parse=read_road_path,
    )
    initial_offset: float = key(
        1.0, unit="m", range="[-4, 4]", doc="CG offset from the path at the start, positive left"
    )
    initial_heading: float = key(
        0.0, unit="rad", range="[-0.5, 0.5]", doc="heading relative to the path at the start"
    )
    initial_s: float = key(0.0, unit="m", range="[0, inf)", doc="arc length of the start")
    segments: tuple[dict[str, Any], ...] = key(
        (), doc="the path as straight / arc / clothoid pieces, instead of path", parse=read_segments
    )
    closed: bool | None = key(
        None, doc="a waypoint CSV is a circuit (default: its last waypoint is its first)"
    )

    def __post_init__(self) -> None:
        check_fields(self)
        object.__setattr__(self, "segments", tuple(self.segments))
        if self.segments:
            if self.path:
                raise BadInput("give either path or segments, not both", key=("segments",))
        elif not self.path:
            object.__setattr__(self, "path", DEFAULT_ROAD)
        if not self.segments and not (self.path in PATHS or self.path.endswith(".csv")):
            if ":" not in self.path and self.path not in ROADS.registered():
                raise BadInput(
                    f"got {self.path!r}; allowed: {', '.join(PATHS)}, a CSV file of waypoints "
                    f"(columns x, y), a road function (package.module:function, "
                    f"path/to/file.py:function, a name registered under {ROADS.group}) or "
                    "segments = [...]",
                    key=("path",),
                )
            ROADS.resolve(self.path)  # a reference that does not load is refused here
        if self.closed is not None and not self.path.endswith(".csv"):
            raise BadInput(
                f'only for a waypoint CSV (path = "….csv"), not for '
                f"{'segments' if self.segments else repr(self.path)}",
                key=("closed",),
            )


@dataclass(frozen=True)
class SpeedConfig:
    """The ``[speed]`` table.

    Attributes:
        profile: the reference speed; None for the constant ``plant.speed``.
        control: ``vehicle`` (the plant's own speed hold follows the plan on board), ``pi`` or
            ``mpc`` (a cloud speed controller over the delayed network).
        kp: the PI's proportional gain [1/s].
        ki: the PI's integral gain [1/s^2].
        fade: (v_off, v_on) [m/s] of the steering fade at low speed.
        drive: the drive/brake actuator of ``pi`` and ``mpc``.
    """

    profile: SpeedProfile | None = field(
        default=None, metadata=toml_field(flatten={"points": "profile"})
    )
    control: SpeedControl = key(
        "vehicle", doc="the plant's own speed hold, or a cloud speed controller (pi, mpc)"
    )
    kp: float = key(0.8, unit="1/s", range="[0, inf)", doc="the PI's proportional gain")
    ki: float = key(0.2, unit="1/s^2", range="[0, inf)", doc="the PI's integral gain")
    fade: tuple[float, float] = key(
        DEFAULT_FADE, unit="m/s", doc="steering off below the first speed, on above the second"
    )
    drive: DriveBrake = key(
        default_factory=DriveBrake, doc="the drive/brake actuator of control = pi | mpc"
    )

    def __post_init__(self) -> None:
        check_fields(self)
        object.__setattr__(self, "fade", check_fade(self.fade))
        p, d = self.profile, self.drive
        if p is not None:
            if p.accel_max > d.max_accel:
                raise BadInput(
                    f"{p.accel_max:g} m/s^2 is beyond the vehicle's drive limit "
                    f"drive.max_accel = {d.max_accel:g} m/s^2",
                    key=("accel_max",),
                )
            if p.decel_max > d.max_decel:
                raise BadInput(
                    f"{p.decel_max:g} m/s^2 is beyond the vehicle's brake limit "
                    f"drive.max_decel = {d.max_decel:g} m/s^2",
                    key=("decel_max",),
                )


@dataclass(frozen=True)
class NetworkConfig:
    """The ``[network]`` table.

    Attributes:
        control_period: T_c [s].
        uplink: sensor → cloud channel (output delay d^O).
        downlink: cloud → actuator channel (input delay d^I).
        clock: offset and drift of the cloud's clock against the vehicle's.
    """

    control_period: float = key(0.05, unit="s", range="(0, 1]", doc="T_c, the control period")
    uplink: ChannelConfig = key(
        default_factory=lambda: ChannelConfig(Constant(1, unit="steps")),
        doc="sensor → cloud channel (output delay d^O)",
        form="channel table (docs/network.md)",
        parse=read_channel,
        dump=channel_to_dict,
    )
    downlink: ChannelConfig = key(
        default_factory=lambda: ChannelConfig(Constant(1, unit="steps")),
        doc="cloud → actuator channel (input delay d^I)",
        form="channel table (docs/network.md)",
        parse=read_channel,
        dump=channel_to_dict,
    )
    clock: ClockConfig = key(
        default_factory=ClockConfig, doc="cloud clock minus vehicle clock: offset and drift"
    )

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("uplink", "downlink"):
            channel = getattr(self, name)
            if not isinstance(channel, ChannelConfig):
                raise BadInput("must be a channel configuration", key=(name,))
            high = self.bounds_steps(name)[1]
            if math.isfinite(high) and high > DELAY_MAX:
                raise BadInput(
                    f"largest delay must be <= {DELAY_MAX} steps, got {high}", key=(name, "delay")
                )
        for part in ("apply", "compute"):
            default = "tick" if part == "apply" else None
            if getattr(self.uplink, part) != default:
                raise BadInput(
                    "only the downlink has it (it is the actuator's)", key=("uplink", part)
                )

    def bounds_steps(self, name: str) -> tuple[int, float]:
        """(h1, h2) of channel ``name``'s effective delay [steps]; h2 may be inf."""
        return delay_bounds_steps(getattr(self, name), self.control_period)


@dataclass(frozen=True)
class ControllerConfig:
    """The ``[controller]`` table.

    Attributes:
        model: the nominal vehicle parameter set the controllers' linear model is built from.
        n_states: 4 ([β, r, ψ_L, y_L]) or 3 ([r, ψ_L, y_L]).
        gains: the gain set (its ``n_states`` must match).
        output_bounds: [h1^O, h2^O] the controllers are told, None for the uplink's bounds
            (a :class:`Scenario` resolves None: its ``controller`` always has both bounds).
        input_bounds: [h1^I, h2^I] the controllers are told, None for the downlink's bounds.
        law: the predictor-observers' control law.
        formulation: the predictor-observers' arithmetic: ``state`` (the default: the paper's
            commands computed without A^{-h}, exact to round-off at any delay) or ``paper``
            (the paper's coordinates Z with A^{-h}; see docs/predictor-observer-numerics.md).
        u_max: steering saturation of LQR and the predictor-observers [rad], None for none.
        mpc: MPC design parameters.
        schedule: gain sets on a speed grid; with it, ``lqr`` and ``proposed`` are scheduled
            across speed (``gains`` is then unused by them).
        options: the ``[controller.options]`` table: keyword arguments of the controllers given
            by reference (a sub-table named by a controller's label holds its own).
    """

    model: VehicleParams = key(
        default_factory=lambda: load_vehicle("hatchback"),
        doc="the nominal vehicle the controllers predict with",
        form="vehicle set: name, TOML path or table",
        parse=read_vehicle,
    )
    n_states: StateCount = key(4, doc="4: [β, r, ψ_L, y_L]; 3: [r, ψ_L, y_L]")
    gains: GainSet = key(
        default_factory=lambda: load_gains("paper-sim"),
        doc="the gains K_lqr, K, L (assets/gains; its n_states must match)",
        form="gain set: name, TOML path or table",
        parse=read_gains,
        dump=gains_table,
    )
    output_bounds: DelayBounds | None = told_bounds_key(
        "[h1^O, h2^O] the controllers are told (default: the uplink's)"
    )
    input_bounds: DelayBounds | None = told_bounds_key(
        "[h1^I, h2^I] the controllers are told (default: the downlink's)"
    )
    law: ControlLaw = key("s-inverse", doc="the predictor-observers' control law")
    formulation: Formulation = key(
        "state", doc="the predictor-observers' arithmetic (docs/predictor-observer-numerics.md)"
    )
    u_max: float | None = key(
        None, unit="rad", range="(0, 1.5]", doc="steering saturation of LQR and the observers"
    )
    mpc: MPCConfig = key(default_factory=MPCConfig, doc="MPC design parameters (Table 3)")
    schedule: GainSchedule | None = key(
        None,
        doc="gains per speed (assets/schedules): lqr and proposed scheduled across speed",
        form="schedule: name, TOML path or table",
        parse=read_schedule,
        dump=GainSchedule.to_dict,
    )
    options: dict[str, Any] = key(
        default_factory=dict, doc="keyword arguments of the controllers given by reference"
    )

    def __post_init__(self) -> None:
        check_fields(self)
        if not isinstance(self.options, dict) or not all(isinstance(k, str) for k in self.options):
            raise BadInput("must be a table of option names", key=("options",))
        if self.schedule is not None and self.schedule.n_states != self.n_states:
            raise BadInput(
                f"{self.schedule.name!r} is for {self.schedule.n_states} states, the "
                f"controller model has n_states = {self.n_states}",
                key=("schedule",),
            )
        if self.gains.n_states != self.n_states:
            raise BadInput(
                f"the gain set {self.gains.name!r} is for {self.gains.n_states} states, "
                f"the controller model has n_states = {self.n_states}",
                key=("gains",),
            )
        for name in ("output_bounds", "input_bounds"):
            told = getattr(self, name)
            if told is not None and told.high > DELAY_MAX:
                raise BadInput(f"h2 must be <= {DELAY_MAX} steps, got {told.high}", key=(name,))
        horizon = self.mpc.prediction_horizon
        if not 1 <= horizon <= HORIZON_MAX:  # MPCConfig refuses what is no integer >= 1
            raise BadInput(
                f"must be in [1, {HORIZON_MAX}], got {horizon}", key=("mpc", "prediction_horizon")
            )
        try:
            self.mpc.for_states(self.n_states)
        except ValueError as exc:
            raise keyed(exc).within("mpc") from None


def _speed_table(sc: SpeedConfig) -> dict[str, Any] | None:
    """The ``[speed]`` table; none without a profile (the default, constant ``plant.speed``)."""
    return to_table(sc) if sc.profile is not None else None


@dataclass(frozen=True, eq=False)
class Scenario:
    """One experiment, validated.

    Two scenarios are equal when their resolved forms (:meth:`to_dict`) are; that also makes a
    scenario hashable, though it holds gain matrices.

    Attributes:
        name: short name, used in run directory names.
        description: one paragraph on what it is and where its numbers come from.
        duration: simulated time of one run [s].
        seed: default seed of ``testbed run``.
        seeds: default number of seeds of sweeps and ``testbed reproduce``.
        controllers: the controllers the scenario compares (names of
            :data:`controllers.registry.CONTROLLER_NAMES`).
        plant: the ``[plant]`` table.
        road: the ``[road]`` table.
        noise: the sensor noise.
        network: the ``[network]`` table.
        controller: the ``[controller]`` table.
        divergence_limit: |y_L| [m] beyond which a run stops, flagged diverged.
        speed: the ``[speed]`` table.
        fleet: the ``[fleet]`` table (docs/fleet.md), None for one vehicle.
        platoon: the ``[platoon]`` table (docs/platoon.md), None for no platoon.
        source: the file the scenario was read from ("" when built in code); for messages.
        settings: the keys set from the command line, ``(key, "--set KEY=VALUE")`` each, so
            that an error found later (a controller option its class does not take) names the
            option, not the file.
    """

    name: str = key(doc="short name, used in run directory names (default: the file's stem)")
    description: str = key("", doc="what the scenario is and where its numbers come from")
    duration: float = key(
        20.0, unit="s", range=f"(0, {DURATION_MAX:g}]", doc="simulated time of one run"
    )
    seed: int = key(0, range=f"[0, {SEED_MAX}]", doc="default seed of testbed run")
    seeds: int = key(
        10, range=f"[1, {SEEDS_MAX}]", doc="default number of seeds of sweeps and reproduce"
    )
    controllers: tuple[str, ...] = key(
        ("lqr",),
        doc="the controllers compared (testbed list)",
        form="list of names or references (module:Class, file.py:Class)",
        parse=read_controllers,
    )
    plant: PlantConfig = key(default_factory=PlantConfig, doc="the plant")
    road: RoadConfig = key(default_factory=RoadConfig, doc="the road and the start on it")
    noise: SensorNoise = key(default_factory=SensorNoise, doc="the sensor noise")
    network: NetworkConfig = key(default_factory=NetworkConfig, doc="the two channels, T_c")
    controller: ControllerConfig = key(
        default_factory=ControllerConfig, doc="what the controllers are built with"
    )
    divergence_limit: float = key(
        5.0, unit="m", range="(0, 100]", doc="|y_L| beyond which a run stops, flagged diverged"
    )
    speed: SpeedConfig = key(
        default_factory=SpeedConfig, doc="the speed profile and its control", dump=_speed_table
    )
    fleet: FleetConfig | None = key(
        None,
        doc="N vehicles on one cloud: cells, server, overrides (docs/fleet.md)",
        dump=fleet_to_dict,
    )
    platoon: PlatoonConfig | None = key(
        None, doc="a leader and N CACC followers, point masses or SUVs (docs/platoon.md)"
    )
    source: str = field(default="", compare=False, metadata=toml_field(skip=True))
    settings: tuple[tuple[str, str], ...] = field(
        default=(), compare=False, metadata=toml_field(skip=True)
    )

    def __post_init__(self) -> None:
        if (
            not isinstance(self.name, str)
            or not _NAME_RE.match(self.name)
            or len(self.name) > NAME_MAX
            or self.name in (".", "..")
        ):
            raise BadInput(
                f"must be at most {NAME_MAX} letters, digits, '_', '.', '-' and a plain "
                f"file name, not '.' or '..' (it names run directories), got {self.name!r}",
                key=("name",),
            )
        if not isinstance(self.description, str):
            raise BadInput("must be a string", key=("description",))
        check_fields(self)
        controllers = tuple(self.controllers)
        if not controllers:
            raise BadInput(
                f"must name at least one of {', '.join(CONTROLLER_NAMES)} "
                "or a reference to a controller",
                key=("controllers",),
            )
        refs = []
        for c in controllers:
            try:
                refs.append(parse_reference(c))
            except ControllerReferenceError as exc:
                raise BadInput(_strip_key(exc), key=("controllers",)) from None
        controllers = tuple(r.ref for r in refs)
        if len(set(controllers)) != len(controllers):
            raise BadInput(
                f"each controller at most once, got {list(controllers)}", key=("controllers",)
            )
        object.__setattr__(self, "controllers", controllers)
        dt = self.network.control_period
        if self.duration < 2 * dt:
            raise BadInput(
                f"must cover at least two control periods ({2 * dt} s), got {self.duration}",
                key=("duration",),
            )
        if self.fleet is not None:  # each phase within the period, channels a cell can carry
            self.fleet.check(dt)
            check_channels(self.fleet, self.network)
        ratio = dt / self.plant.physics_step
        if self.plant.kind == "mujoco" and abs(ratio - round(ratio)) > 1e-6:
            raise BadInput(
                f"the control period {dt} s must be a whole multiple of it, "
                f"got {self.plant.physics_step} s",
                key=("plant", "physics_step"),
            )
        self._check_platoon()
        if self.speed.profile is not None and self.plant.kind == "linear":
            raise BadInput(
                "a speed profile needs plant.kind = 'mujoco' (the linear plant "
                "is the paper's model at one speed)",
                key=("speed", "profile"),
            )
        sched = self.controller.schedule
        if sched is not None:
            p = self.speed.profile
            fade_on = self.speed.fade[1]
            if p is None:
                low = high = self.plant.speed
            else:
                moving = p.speeds[p.speeds >= fade_on]
                low = float(moving.min()) if moving.size else fade_on
                low, high = max(low, fade_on), float(p.speeds.max())
            if not sched.covers(low, high):
                raise BadInput(
                    f"the grid {sched.speeds[0]:g}-{sched.speeds[-1]:g} m/s "
                    f"of {sched.name!r} does not cover the speeds {low:g}-{high:g} m/s driven "
                    "(above the steering fade); allowed: a grid spanning them",
                    key=("controller", "schedule"),
                )
        # The controllers are told bounds; by default the channels' own.
        ctl = self.controller
        if ctl.output_bounds is None or ctl.input_bounds is None:
            told = {}
            for told_key, name in (("output_bounds", "uplink"), ("input_bounds", "downlink")):
                lo, hi = self.network.bounds_steps(name)
                if getattr(ctl, told_key) is None and not math.isfinite(hi):
                    raise BadInput(
                        f"the {name}'s delay is unbounded; state the bounds the controllers are "
                        "told, [h1, h2] in steps",
                        key=("controller", told_key),
                    )
                told[told_key] = getattr(ctl, told_key) or DelayBounds(lo, int(hi))
            object.__setattr__(self, "controller", dataclasses.replace(ctl, **told))
        for name in ("uplink", "downlink"):
            model = getattr(self.network, name).delay
            if isinstance(model, TraceReplay):
                model.check_covers(self.duration, f"network.{name}.delay")
        if self.network.downlink.apply == "arrival" and self.plant.kind != "mujoco":
            raise BadInput(
                "'arrival' needs physics steps within the control "
                "period, which only the MuJoCo plant has; allowed with the linear plant: 'tick'",
                key=("network", "downlink", "apply"),
            )
        if self.network.downlink.apply == "arrival" and self.speed.profile is not None:
            raise BadInput(
                "'arrival' is not available with a [speed] profile yet; allowed: 'tick'",
                key=("network", "downlink", "apply"),
            )
        # A packet older than h2^O told to the predictor-observers is never used: if the uplink
        # cannot deliver a younger one, they would never start and the run would be u = 0.
        h1_up = self.network.bounds_steps("uplink")[0]
        told = self.controller.output_bounds
        if told is not None and h1_up > told.high:
            raise BadInput(
                f"h2^O = {told.high} is below the uplink's smallest "
                f"delay {h1_up}, so no packet would ever be usable; allowed: h2^O >= {h1_up}",
                key=("controller", "output_bounds"),
            )
        # What needs built objects (a user's road, a reference's class, the paper formulation's
        # conditioning) is checked by testbed.sim.build.check, before any work.

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Scenario):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash(self.to_toml())

    def __getstate__(self) -> dict[str, Any]:
        # What testbed.sim.build keeps with a scenario is rebuilt on demand: sweeps ship
        # scenarios to workers small.
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_")}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    # -- derived -------------------------------------------------------------------------------

    @property
    def n_steps(self) -> int:
        """Number of control steps of one run."""
        return round(self.duration / self.network.control_period)

    @property
    def profiled(self) -> bool:
        """Whether the speed follows a profile (a ``[speed]`` table with a profile)."""
        return self.speed.profile is not None

    def controller_labels(self) -> dict[str, str]:
        """Reference → label of the scenario's controllers (distinct labels)."""
        return unique_labels([parse_reference(c) for c in self.controllers])

    def controller_options(self, ref: ControllerRef) -> dict[str, Any]:
        """The ``[controller.options]`` a controller by reference is given.

        The table's entries are shared by every controller by reference, except the sub-tables
        named by one of the scenario's controller labels, which go to that controller alone.
        """
        options = self.controller.options
        labels = set(self.controller_labels().values()) | {ref.label}
        shared = {k: v for k, v in options.items() if not (isinstance(v, dict) and k in labels)}
        own = options.get(ref.label)
        if isinstance(own, dict):
            shared.update(own)
        return shared

    def _check_platoon(self) -> None:
        """Refuse a platoon on a plant that has none, and the point masses without one."""
        kind = self.plant.kind
        if self.platoon is None:
            if kind == "point-mass":
                raise BadInput(
                    "'point-mass' is the plant of a [platoon] (docs/platoon.md); without one "
                    "allowed: mujoco, linear",
                    key=("plant", "kind"),
                )
            return
        if kind not in ("point-mass", "mujoco"):
            what = "lateral only" if kind == "linear" else "not a platoon plant"
            raise BadInput(
                f"a [platoon] runs on the longitudinal point masses or the MuJoCo SUVs; {kind!r} "
                f"is {what}; allowed: point-mass, mujoco",
                key=("plant", "kind"),
            )
        if self.fleet is not None:
            raise BadInput(
                "a [platoon] is its own set of vehicles; allowed: [platoon] or [fleet], not both",
                key=("platoon",),
            )
        if self.speed.control != "vehicle":
            raise BadInput(
                "the platoon's leader follows the [speed] plan on board; allowed: 'vehicle'",
                key=("speed", "control"),
            )
        if self.platoon.cloud_steering and kind != "mujoco":
            raise BadInput(
                f"{self.platoon.steering!r}: a point mass has no steering; allowed: 'vehicle' "
                "(or a lateral controller on plant.kind = 'mujoco')",
                key=("platoon", "steering"),
            )
        if self.platoon.cell is not None:
            check_cell_channels(self.platoon.cell, self.network, "platoon")

    def with_overrides(
        self,
        *,
        seed: int | None = None,
        duration: float | None = None,
        plant_kind: str | None = None,
        controllers: tuple[str, ...] | list[str] | None = None,
        seeds: int | None = None,
        noise: SensorNoise | None = None,
    ) -> Scenario:
        """A copy with some fields changed (validated again)."""
        changes: dict[str, Any] = {}
        if seed is not None:
            changes["seed"] = seed
        if duration is not None:
            changes["duration"] = duration
        if seeds is not None:
            changes["seeds"] = seeds
        if controllers is not None:
            changes["controllers"] = tuple(controllers)
        if noise is not None:
            changes["noise"] = noise
        source = self.source or self.name
        if plant_kind is not None:
            try:
                changes["plant"] = dataclasses.replace(self.plant, kind=plant_kind)
            except ValueError as exc:
                raise keyed(exc).within("plant").from_source(source) from None
        if not changes:
            return self
        try:
            return dataclasses.replace(self, **changes)
        except ValueError as exc:
            raise keyed(exc).from_source(source) from None

    # -- resolved form -------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """The resolved scenario as a TOML-ready dict (vehicles and gains inline).

        ``scenario_from_dict(s.to_dict()) == s`` for every valid scenario.
        """
        return to_table(self)

    def to_toml(self) -> str:
        """The resolved scenario as TOML text."""
        import tomli_w

        return tomli_w.dumps(self.to_dict())

    def _speed_summary(self) -> str:
        p = self.speed.profile
        if p is None:
            return f"{self.plant.speed:g} m/s"
        return f"{p.speeds.min():g}-{p.speeds.max():g} m/s {self.speed.control}"

    def summary(self) -> dict[str, str]:
        """One-line fields for listings: plant, vehicle, speed, delays, controllers."""
        p, n = self.plant, self.network
        up, down = n.bounds_steps("uplink"), n.bounds_steps("downlink")
        out = {
            "name": self.name,
            "plant": p.kind + (f"/{p.tyre}" if p.kind == "mujoco" else ""),
            "vehicle": p.vehicle.name,
            "speed": self._speed_summary(),
            "d_O": f"[{up[0]},{up[1]:g}] {n.uplink.rule}",
            "d_I": f"[{down[0]},{down[1]:g}] {n.downlink.rule}",
            "path": "segments" if self.road.segments else Path(self.road.path).name,
            "controllers": ",".join(self.controller_labels().values()),
        }
        pc = self.platoon
        if pc is not None:  # its followers' CACC, not the lateral controllers
            steer = f", steered by {pc.steering}" if pc.cloud_steering else ""
            out["controllers"] = f"1 + {pc.followers} {pc.cacc}{steer}"
            if p.kind == "point-mass":  # no car, no road
                out["vehicle"], out["path"] = "-", "-"
        return out


# ---------------------------------------------------------------------------------------------
# Checks
# ---------------------------------------------------------------------------------------------


def _strip_key(exc: Exception) -> str:
    """A registry message without its leading ``controller:`` (the caller names the key)."""
    text = str(exc)
    return text.removeprefix("controller: ")
