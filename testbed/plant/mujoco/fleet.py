"""N MuJoCo SUVs in one model: one ``mj_step`` for all, each car a plant of its own.

:class:`MujocoFleet` compiles one model with one SUV per car
(:func:`testbed.plant.suv.build_fleet_model`, names prefixed ``car<i>/``) and advances every car
in one call of the compiled kernel (:func:`testbed.plant.mujoco.kernel.advance_fleet`: per
physics step, every car's steering actuator, one ``mj_step1``, every car's drive torque and
tyre forces, one ``mj_step2``). Each car is a :class:`FleetCar`, a view of the shared model
with the interface of :class:`testbed.plant.MujocoPlant` (state, measure, pose, station, …).

A car's ``step`` only sets its command for the period; :meth:`MujocoFleet.advance` then moves
the physics one control period for all cars at once (in the loop: the shared stage
:class:`testbed.sim.fleet_plant.FleetPlantStep`, after every live car's command is set). A car
that left the run keeps its last command.

The SUV's collision hull (:func:`testbed.plant.suv.hull_box`) touches other cars' hulls only;
:meth:`MujocoFleet.collisions` lists the pairs of cars whose hulls are in contact after the last
period (a contact that begins and ends within one control period is not seen).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from testbed.params import VehicleParams
from testbed.plant import suv
from testbed.plant.base import InitialCondition, SensorNoise
from testbed.plant.mujoco import kernel
from testbed.plant.mujoco.actuators import DriveBrake, SpeedHold, SteeringActuator, Timing
from testbed.plant.mujoco.plant import _SETTLE_TIME, MujocoPlant
from testbed.plant.road import ReferencePath
from testbed.plant.tyre import N_PARAMS, TyreMode

__all__ = ["CarSetup", "FleetCar", "MujocoFleet"]


@dataclass(frozen=True)
class CarSetup:
    """One car of a fleet: what :class:`MujocoPlant` takes per car.

    Attributes:
        vehicle: parameter set.
        path: reference path.
        speed: scenario speed [m/s], >= 0.
        noise: sensor noise.
        initial: initial condition relative to the path.
        steering: steering actuator; from ``vehicle.body`` when None.
        speed_hold: drive-torque controller gains.
        drive: the drive/brake actuator; None for the speed hold.
        tyre_overrides: Magic Formula parameters to override for all wheels.
    """

    vehicle: VehicleParams
    path: ReferencePath
    speed: float
    noise: SensorNoise | None = None
    initial: InitialCondition | None = None
    steering: SteeringActuator | None = None
    speed_hold: SpeedHold | None = None
    drive: DriveBrake | None = None
    tyre_overrides: dict[str, float] | None = None


# A car's kernel arrays: attribute → the fleet's stacked array it is a row of.
_ROWS = ("_idx", "_par", "_tyre_p", "_damping", "_st", "_kappa", "_alpha", "_fz", "_commands")


class FleetCar(MujocoPlant):
    """Car ``index`` of a :class:`MujocoFleet`: a plant whose physics the fleet advances.

    Its kernel arrays are rows of the fleet's; its ``qpos`` / ``qvel`` are its slices of the
    shared ``MjData``. ``step`` and ``step_commands`` set the period's commands and wait for
    :meth:`MujocoFleet.advance`.
    """

    def __init__(self, fleet: MujocoFleet, index: int, setup: CarSetup) -> None:
        self._configure(
            setup.vehicle, setup.path, setup.speed, setup.noise, setup.initial,
            fleet.timing.control_period, fleet.timing.physics_step, fleet.tyre_mode,
            setup.steering, setup.speed_hold, setup.drive, setup.tyre_overrides,
        )  # fmt: skip
        self.fleet, self.index = fleet, index
        self.model, self.data = fleet.model, fleet.data
        self._pending: float | None = None
        self._attach(suv.car_prefix(index))
        self._bind()
        m = self.model
        self._bodies = np.flatnonzero(m.body_rootid == self._idx[kernel.I_CHASSIS])
        self._actuators = np.array(self._idx[[kernel.I_CTRL_FL, kernel.I_CTRL_FR]])

    def _bind(self) -> None:
        """Make the kernel arrays made so far rows of the fleet's (copying their values in)."""
        for name in (n for n in _ROWS if hasattr(self, n)):
            row = getattr(self.fleet, name)[self.index]
            row[...] = getattr(self, name)
            setattr(self, name, row)

    def _reset_internal(self, fz: np.ndarray) -> None:
        super()._reset_internal(fz)
        if hasattr(self, "fleet"):
            self._bind()

    def _reset_data(self) -> None:
        """This car's part of MuJoCo's state back to the model's (the others' untouched)."""
        m, d = self.model, self.data
        q, v = self._qslice, self._vslice
        d.qpos[q] = m.qpos0[q]
        d.qvel[v] = 0.0
        d.qacc_warmstart[v] = 0.0
        d.qfrc_applied[v] = 0.0
        d.xfrc_applied[self._bodies] = 0.0
        d.ctrl[self._actuators] = 0.0
        d.time = 0.0

    def _run(self, commands: np.ndarray) -> int:
        raise RuntimeError("a fleet's car is advanced by its fleet (MujocoFleet.advance)")

    def _run_period(self, steering: float) -> None:
        self._pending = steering  # the commands are in the fleet's row; the fleet advances

    @property
    def pending(self) -> bool:
        """Whether the car's commands for the next period are set."""
        return self._pending is not None


class MujocoFleet:
    """N SUVs in one MuJoCo model, advanced together (see the module docstring).

    Args:
        cars: each car's setup, in index order.
        control_period: T_c [s].
        physics_step: MuJoCo step [s] (fleet-wide).
        tyre_mode: ``magic-formula`` or ``native`` (fleet-wide).
        scene: MJCF scene; its own car is replaced by the fleet's (lane markings of car 0's path).

    Attributes:
        cars: each car's plant.
        model: the fleet's one model.
        data: its one ``MjData``.
    """

    def __init__(
        self,
        cars: Sequence[CarSetup],
        control_period: float = 0.05,
        physics_step: float = 0.002,
        tyre_mode: TyreMode = "magic-formula",
        scene: str | Path = suv.SCENE_XML,
    ) -> None:
        if not cars:
            raise ValueError("cars: a fleet needs at least one car")
        self.timing = Timing(control_period, physics_step)
        self.tyre_mode = tyre_mode
        vehicles = [c.vehicle for c in cars]
        self.model = suv.build_fleet_model(vehicles, scene, tyre_mode, physics_step, cars[0].path)
        self.data = mujoco.MjData(self.model)
        n, steps = len(cars), self.timing.substeps
        self._idx = np.zeros((n, kernel.N_INT), dtype=np.int64)
        self._par = np.zeros((n, kernel.N_PAR))
        self._tyre_p = np.zeros((n, 4, N_PARAMS))
        self._damping = np.zeros((n, 4, 2))
        self._st = np.zeros((n, kernel.N_STATE))
        self._kappa, self._alpha, self._fz = np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 4))
        self._commands = np.zeros((n, steps))
        self.cars = [FleetCar(self, i, c) for i, c in enumerate(cars)]
        self._free = np.array([c._vslice.start for c in self.cars], dtype=np.int64)
        d, m = self.data, self.model
        self._entry = kernel.entry_points()
        self._views = (
            d.qvel, d.xpos, d.xmat, d.cvel, d.subtree_com, d.xfrc_applied, d.qfrc_applied,
            d.ctrl, d.sensordata,
        )  # fmt: skip
        # Each geom's car if it is a hull, else -1.
        self._hull_car = np.full(m.ngeom, -1, dtype=np.int64)
        for i in range(n):
            hull = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{suv.car_prefix(i)}hull")
            self._hull_car[hull] = i
        self._settle()
        for car in self.cars:
            car.reset(0)

    def __len__(self) -> int:
        return len(self.cars)

    def _run(self, commands: np.ndarray) -> int:
        return kernel.advance_fleet(
            self._entry[0], self._entry[1], self.model._address, self.data._address, commands,
            self.timing.physics_step, self._free, self._idx, self._par, self._st, self._kappa,
            self._alpha, self._fz, self._tyre_p, self._damping, *self._views,
        )  # fmt: skip

    def _settle(self) -> None:
        """Let every car settle at rest once, together (each apart from the others)."""
        mujoco.mj_resetData(self.model, self.data)
        targets = [car._settle_start() for car in self.cars]
        n = round(_SETTLE_TIME / self.timing.physics_step)
        self._run(np.zeros((len(self.cars), n)))
        for car, vref in zip(self.cars, targets, strict=True):
            car._settle_end(vref)

    def advance(self) -> None:
        """Move the physics one control period for every car, with the commands set.

        A car whose commands were not set this period (one that left the run) repeats its
        last period's.
        """
        bad = self._run(self._commands)
        for car in self.cars:
            if car._pending is not None:
                steering, car._pending = car._pending, None
                car._period_done(steering, bad)

    def collisions(self) -> list[tuple[int, int]]:
        """The pairs (i < j) of cars whose hulls touch after the last period."""
        d = self.data
        if d.ncon == 0:
            return []
        cars = self._hull_car[d.contact.geom[: d.ncon]]
        a, b = cars[:, 0], cars[:, 1]
        hit = (a >= 0) & (b >= 0) & (a != b)
        return sorted(
            {(int(min(i, j)), int(max(i, j))) for i, j in zip(a[hit], b[hit], strict=True)}
        )
