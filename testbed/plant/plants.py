"""The plants by kind: what a plant is built from, and the registry of plants.

``[plant] kind`` names a member of :data:`PLANTS` (entry-point group ``testbed.plants``): a
built-in (``mujoco``, ``linear``), ``package.module:Class``, ``path/to/file.py:Class`` or the
name an installed package registers. Every plant, the built-ins as well as a user's, is made
the same way (:func:`build_plant`): the member is called with one :class:`PlantSetup`,
``Class(setup)``, and what it returns must have the members of the
:class:`~testbed.plant.base.Plant` protocol. A member may be a class or a function; the
built-ins are functions here, which import their plant when called (the MuJoCo plant compiles
its physics kernel on first use).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from testbed.errors import BadInput
from testbed.params import VehicleParams
from testbed.plant.base import InitialCondition, Plant, SensorNoise
from testbed.plant.road import ReferencePath
from testbed.registry import Registry

if TYPE_CHECKING:
    from testbed.plant.mujoco.actuators import DriveBrake
    from testbed.plant.speed_profile import SpeedPlan

__all__ = ["PLANTS", "PLANT_MEMBERS", "PlantSetup", "build_plant"]

# The plants: a kind (``[plant] kind``) -> a class or function called with a PlantSetup.
PLANTS = Registry("plant", "testbed.plants", home=__name__, member="Class")

# What a built plant must have: the Plant protocol's attributes and methods.
PLANT_MEMBERS: tuple[str, ...] = tuple(
    sorted(
        set(Plant.__annotations__)
        | {n for n, v in vars(Plant).items() if not n.startswith("_") and callable(v)}
        | {n for n, v in vars(Plant).items() if isinstance(v, property)}
    )
)


@dataclass(frozen=True)
class PlantSetup:
    """What every plant is built from (``Class(setup)``): plain data, from the scenario.

    Attributes:
        vehicle: the vehicle parameter set (``[plant] vehicle``): lateral model, body, tyres.
        road: the reference path, long enough for the run.
        speed: the longitudinal speed at the start [m/s] (``plant.speed``, or the speed plan's
            first speed).
        control_period: T_c [s]; one ``step`` advances exactly this much.
        noise: the sensor noise.
        initial: the initial offset, heading and station.
        physics_step: the physics time step [s] (``plant.physics_step``).
        tyre: the tyre force mode (``plant.tyre``).
        drive: the drive/brake actuator a cloud speed controller drives; None when the plant
            holds its speed itself.
        plan: the planned speed per control step (None: the constant ``speed``).
    """

    vehicle: VehicleParams
    road: ReferencePath
    speed: float
    control_period: float
    noise: SensorNoise
    initial: InitialCondition
    physics_step: float = 0.002
    tyre: str = "magic-formula"
    drive: DriveBrake | None = None
    plan: SpeedPlan | None = None


@PLANTS.register("mujoco")
def mujoco(setup: PlantSetup) -> Plant:
    """The MuJoCo SUV: tyre forces, steering actuator, speed hold or drive/brake."""
    from testbed.plant.mujoco.plant import MujocoPlant  # imported here: MuJoCo is heavy

    return MujocoPlant(
        vehicle=setup.vehicle,
        path=setup.road,
        speed=setup.speed,
        noise=setup.noise,
        initial=setup.initial,
        control_period=setup.control_period,
        physics_step=setup.physics_step,
        tyre_mode=setup.tyre,  # type: ignore[arg-type]
        drive=setup.drive,
    )


@PLANTS.register("linear")
def linear(setup: PlantSetup) -> Plant:
    """The paper's 4-state discrete lateral model at the plant's speed."""
    from testbed.plant.lateral_model import LateralModel
    from testbed.plant.linear import LinearPlant

    lat = setup.vehicle.lateral
    model = LateralModel.from_params(lat, dt=setup.control_period, v=setup.speed, n_states=4)
    return LinearPlant(
        model=model,
        path=setup.road,
        noise=setup.noise,
        initial=setup.initial,
        preview_distance=lat.l_s,
    )


@PLANTS.register("point-mass")
def point_mass(setup: PlantSetup) -> Plant:
    """The point masses of a ``[platoon]``: built by its own loop, not as one vehicle's plant."""
    raise BadInput(
        "the point masses are a [platoon]'s plant, run by testbed.sim.platoon "
        "(docs/platoon.md); allowed for one vehicle: mujoco, linear, or a plant of one's own",
        key=("kind",),
    )


def build_plant(kind: str, setup: PlantSetup) -> Plant:
    """A fresh plant of ``kind``: the member :data:`PLANTS` resolves it to, called with ``setup``.

    Args:
        kind: the ``[plant] kind`` (a ``file.py:Class`` with its file made absolute).
        setup: what the plant is built from.

    Raises:
        BadInput: at key ``kind``: a kind that resolves to nothing callable, a user's plant
            whose constructor raises, or one that lacks members of the Plant protocol.
    """
    make: Any = PLANTS.resolve(kind)
    if kind in PLANTS.builtins:
        return make(setup)  # the package's own: its errors are the package's
    name = f"{getattr(make, '__qualname__', make)!s}(setup)"
    try:
        plant = make(setup)
    except BadInput:
        raise
    except Exception as exc:
        text = " ".join(str(exc).split())
        raise BadInput(
            f"{kind!r}: {name} raised {type(exc).__name__}" + (f": {text}" if text else ""),
            key=("kind",),
        ) from None
    missing = [m for m in PLANT_MEMBERS if m not in dir(plant)]
    if missing:
        raise BadInput(
            f"{kind!r}: {name} returned a {type(plant).__name__}, which lacks "
            f"{', '.join(missing)} of the plant protocol testbed.plant.base.Plant "
            "(docs/extending.md)",
            key=("kind",),
        )
    return plant
