"""A platoon through the cloud: a leader and N CACC followers on the point-mass plant.

The loop is the fleet's loop (:func:`testbed.sim.stages.run_stages`) with the same stage
classes where they fit and platoon stages where the lateral ones do not (docs/platoon.md):

1. :class:`PlatoonSensor` (one stage shared by every vehicle) samples the
   :class:`~testbed.plant.longitudinal.PointMassPlatoon` at t_k: each vehicle's packet
   [x, v, a, u, gap, gap_rate] (:data:`controllers.base.PLATOON_PACKET`), the radar's gap and
   closing rate measured on board;
2. each vehicle's :class:`~testbed.sim.stages.Uplink` sends it over its own channel and delivers
   the freshest packet that has arrived (the stamp gives d^O);
3. each follower's :class:`FollowerCloud` hands its controller the predecessor's latest
   delivered packet and its stamp (:meth:`controllers.base.Controller.observe_predecessor`),
   then asks for u(k) from its own; the leader's :class:`LeaderDrive` follows the planned speed
   on board (no network in its loop);
4. each follower's :class:`~testbed.sim.stages.Downlink` and
   :class:`~testbed.sim.stages.Actuator` carry the command to its actuator (zero-order hold);
5. :class:`PlatoonStep` (shared) advances every vehicle one control period.

With a ``[platoon.cell]`` side, every vehicle's channel of that side passes one shared cell: the
fleet's :class:`~testbed.sim.fleet_stages.CellUplink` / :class:`~testbed.sim.fleet_stages.
CellDownlink` in place of the vehicles' own stages of that side (:func:`_platoon_channels`).

A gap ≤ 0 is the collision event: the run ends after that step, every vehicle's outcome says
so (stop reason ``collision: …``), nothing raises. :func:`platoon_metrics` measures string
stability as the literature does: per follower the gap error e_i = d_i − r − h·v_i, its
ℓ2 norm over the run, the amplification ‖e_i‖₂ / ‖e_{i−1}‖₂ (followers 2 … N) and the worst,
the minimum gap and the minimum time-to-collision.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pandas as pd

from controllers.base import (
    PLATOON_PACKET,
    Controller,
    ControllerSetup,
    DelayBounds,
    GainMatrices,
    LinearModelData,
    PlatoonData,
)
from controllers.cacc import CACC_NAMES
from controllers.registry import (
    ControllerReferenceError,
    construct,
    load_class,
    parse_reference,
)
from testbed.config.io import load_scenario
from testbed.config.platoon import CACC_ALLOWED, STEERING_ON_BOARD, PlatoonConfig
from testbed.config.schema import Scenario
from testbed.errors import BadInput
from testbed.network.cell import SharedCell
from testbed.network.channel import Channel
from testbed.outputs import atomic_dir
from testbed.plant.longitudinal import LONGITUDINAL_STATES, PointMassPlatoon, point_mass_matrices
from testbed.plant.road import ReferencePath
from testbed.sim import build
from testbed.sim.experiment import check_run_target, controller_source, default_run_dir
from testbed.sim.failure import check_command, failure_message, failure_report
from testbed.sim.fleet import cell_stats
from testbed.sim.fleet_stages import CellChannel, CellDownlink, CellUplink, FleetMember
from testbed.sim.stages import (
    Actuator,
    Downlink,
    Outcome,
    Signals,
    Stage,
    Uplink,
    VehicleLoop,
    run_stages,
)

__all__ = [
    "FollowerCloud",
    "LeaderDrive",
    "PlatoonRecord",
    "PlatoonResult",
    "PlatoonSensor",
    "PlatoonStep",
    "follower_setup",
    "leader_plan",
    "measured_boundary",
    "platoon_controller_label",
    "platoon_controller_source",
    "platoon_metrics",
    "platoon_road",
    "platoon_spacing",
    "platoon_table",
    "run_platoon",
    "run_platoon_scenario",
]

_N_PACKET = len(PLATOON_PACKET)


class PlatoonRecord:
    """One vehicle's timeseries (the arrays the shared stage classes write into).

    Attributes:
        true: (n, 3) its true [x, v, a] at t_k.
        gap: (n,) its true gap to the predecessor [m] (NaN for the leader).
        meas: (n, 4) [x, v, a, u] of the packet the cloud used; meas_stamp, d_O, d_O_true its
            stamp and age (-1 before the first).
        u_cmd: (n,) the command computed at k [m/s^2]; u_applied: the one applied at k;
            cmd_stamp, d_I the applied command's stamp and age.
        tel: (n, m) the controller's telemetry.
    """

    def __init__(self, n: int, telemetry_names: tuple[str, ...] = ()) -> None:
        self.true = np.full((n, 3), np.nan)
        self.gap = np.full(n, np.nan)
        self.meas = np.full((n, 4), np.nan)
        self.meas_stamp = np.full(n, -1, dtype=np.int64)
        self.d_O = np.full(n, -1, dtype=np.int64)
        self.d_O_true = np.full(n, -1, dtype=np.int64)
        self.u_cmd = np.full(n, np.nan)
        self.u_applied = np.full(n, np.nan)
        self.cmd_stamp = np.full(n, -1, dtype=np.int64)
        self.d_I = np.full(n, -1, dtype=np.int64)
        self.telemetry_names = telemetry_names
        self.tel = np.full((n, len(telemetry_names)), np.nan)


class PlatoonSensor(Stage):
    """Samples every vehicle of the platoon at t_k (one stage shared by all of them).

    Args:
        platoon: the vehicles.
        signals: each vehicle's signals, leader first.
        records: each vehicle's record.
        lateral: append each car's measured [β, r, ψ_L, y_L] to its packet (the cars steered
            from the cloud).
    """

    def __init__(
        self,
        platoon: PlatoonPlant,
        signals: list[Signals],
        records: list[PlatoonRecord],
        lateral: bool = False,
    ) -> None:
        self.platoon, self.signals, self.records = platoon, signals, records
        self._gaps, self._rates = np.full(len(signals), np.nan), np.full(len(signals), np.nan)
        self.lateral = lateral

    def step(self, k: int) -> None:
        """Sample at t_k: true states into the records, the packets into the signals."""
        p = self.platoon
        z, u = p.z, p.u
        gaps, rates = self._gaps, self._rates  # NaN for the leader, which has no gap
        gaps[1:], rates[1:] = p.gaps(), p.gap_rates()
        for i, (s, rec) in enumerate(zip(self.signals, self.records, strict=True)):
            rec.true[k] = z[i]
            rec.gap[k] = gaps[i]
            s.packet = np.array([z[i, 0], z[i, 1], z[i, 2], u[i], gaps[i], rates[i]])
        if self.lateral:  # the cars steered from the cloud send their measured lateral state
            measured = p.measure_lateral()
            for s, m in zip(self.signals, measured, strict=True):
                s.packet = np.concatenate([s.packet, m])


class FollowerCloud(Stage):
    """A follower's controller in the cloud: its predecessor's packet first, then u(k).

    Args:
        controller: the follower's controller (a CACC).
        signals: the follower's signals.
        predecessor: the predecessor's signals (its freshest delivered packet this step).
        rec: the follower's record.
    """

    def __init__(
        self,
        controller: Controller,
        signals: Signals,
        predecessor: Signals,
        rec: PlatoonRecord,
        steering: CloudSteering | None = None,
    ) -> None:
        self.controller, self.s, self.pre, self.rec = controller, signals, predecessor, rec
        self.steering = steering

    def step(self, k: int) -> None:
        """Compute and record u(k)."""
        pre, s, c = self.pre, self.s, self.controller
        packet = None
        if pre.told >= 0:
            packet = pre.y.copy()
            packet.setflags(write=False)
        c.observe_predecessor(packet, pre.told)
        u = c.step(k, s.y, s.told)
        if not isinstance(u, float):
            u = check_command(u, c, k, what="the acceleration command [m/s^2]")
        s.u = self.rec.u_cmd[k] = u
        if self.steering is not None:
            self.steering.command(k, s.y, s.told)
        if self.rec.telemetry_names:
            row = self.rec.tel[k]
            for j, name in enumerate(self.rec.telemetry_names):
                row[j] = c.telemetry.get(name, np.nan)


class CloudSteering:
    """A car's lateral controller in the cloud (``platoon.steering`` names it; MuJoCo only).

    It reads the car's measured [β, r, ψ_L, y_L] after the platoon packet's fields in the
    delivered packet and steers over the car's delayed links: its command travels with the
    acceleration command in one downlink packet and is applied with it.

    Args:
        controller: the lateral controller (reset already).
        n_steps: the run's steps.

    Attributes:
        cmd: (n_steps,) the steering command computed at each step [rad].
        applied: (n_steps,) the one applied at each step [rad] (0 before the first).
    """

    def __init__(self, controller: Controller, n_steps: int) -> None:
        self.controller = controller
        self.seen = _N_PACKET + np.arange(4 - controller.n_states, 4)
        self.cmd = np.full(n_steps, np.nan)
        self.applied = np.zeros(n_steps)
        if controller.needs_oracle:
            controller.attach_oracle(self.applied)

    def command(self, k: int, y: np.ndarray, told: int) -> None:
        """Steering of step k from the freshest delivered packet (``told`` its stamp)."""
        c = self.controller
        u = c.step(k, y[self.seen], told)
        if not isinstance(u, float):
            u = check_command(u, c, k)
        self.cmd[k] = u


class SteeringDownlink(Downlink):
    """The downlink of a car steered from the cloud: [acceleration, steering] in one packet."""

    def __init__(self, channel: Channel, signals: Signals, steering: CloudSteering) -> None:
        super().__init__(channel, signals)
        self.steering = steering

    def step(self, k: int) -> None:
        """Send both commands stamped k, deliver the freshest packet that has arrived."""
        self.channel.send(k, (self.s.u, self.steering.cmd[k]), self.s.extra)
        self.s.cmd = self.channel.deliver(k)


class SteeringActuator(Actuator):
    """Applies the freshest packet's steering, and its acceleration but for the leader's.

    Args:
        channel: the downlink.
        signals: the car's signals.
        rec: its record.
        steering: its cloud steering (``applied`` is written here).
        accel: apply the packet's acceleration (False for the leader, which drives on board).
    """

    def __init__(
        self,
        channel: Channel,
        signals: Signals,
        rec: PlatoonRecord,
        steering: CloudSteering,
        accel: bool = True,
    ) -> None:
        super().__init__(channel, signals, rec, np.zeros(len(rec.u_cmd)))  # type: ignore[arg-type]
        self.steering, self.accel = steering, accel

    def step(self, k: int) -> None:
        """Apply at k."""
        cmd = self.s.cmd
        if self.accel:
            super().step(k)
        elif cmd >= 0:
            self.cmd_stamp[k], self.d_i[k] = cmd, k - cmd
        self.steering.applied[k] = float(self.payload[cmd, 1]) if cmd >= 0 else 0.0


class LeaderDrive(Stage):
    """The leader's on-board speed loop: u = a_ref + k_v (v_ref − v), applied at once.

    Args:
        platoon: the point masses (the leader's true speed).
        signals: the leader's signals.
        rec: the leader's record.
        v_ref: (n,) its planned speed [m/s].
        a_ref: (n,) its planned acceleration [m/s^2].
        gain: k_v [1/s].
        steering: its steering from the cloud (None: on board).
    """

    def __init__(
        self,
        platoon: PlatoonPlant,
        signals: Signals,
        rec: PlatoonRecord,
        v_ref: np.ndarray,
        a_ref: np.ndarray,
        gain: float,
        steering: CloudSteering | None = None,
    ) -> None:
        self.platoon, self.s, self.rec = platoon, signals, rec
        self.v_ref, self.a_ref, self.gain = v_ref, a_ref, gain
        self.steering = steering

    def step(self, k: int) -> None:
        """The leader's command of step k, applied over the period."""
        u = float(self.a_ref[k] + self.gain * (self.v_ref[k] - self.platoon.z[0, 1]))
        s = self.s
        s.u = s.u_applied = self.rec.u_cmd[k] = self.rec.u_applied[k] = u
        if self.steering is not None:
            self.steering.command(k, s.y, s.told)


class PlatoonStep(Stage):
    """Advances every vehicle one control period with its applied command (shared).

    Args:
        platoon: the vehicles.
        signals: each vehicle's signals, leader first.
        steering: each car's cloud steering (None: the cars steer on board).
    """

    def __init__(
        self,
        platoon: PlatoonPlant,
        signals: list[Signals],
        steering: list[CloudSteering] | None = None,
    ) -> None:
        self.platoon, self.signals, self.steering = platoon, signals, steering

    def step(self, k: int) -> None:
        """Advance from t_k to t_{k+1}."""
        u = np.array([s.u_applied for s in self.signals])
        if self.steering is None:
            self.platoon.step(u)
        else:
            self.platoon.step(u, np.array([c.applied[k] for c in self.steering]))


@dataclass
class _PlatoonVehicle(VehicleLoop):
    """A platoon vehicle's stages; it stops at the platoon's collision or a non-finite state."""

    index: int = 0
    platoon: PlatoonPlant | None = None

    def stopped(self, k: int, u: float) -> Outcome | None:
        """The outcome if the run must stop after step ``k``, else None."""
        p = self.platoon
        assert p is not None
        if p.collision is not None:
            hits = ", ".join(
                f"follower {j} hit vehicle {i} at step {e['step']}"
                for e in p.events()
                for i, j in [e["vehicles"]]
            )
            return Outcome(k + 1, False, f"collision: {hits}")
        x, v, a = p.z[self.index]
        if not (math.isfinite(x) and math.isfinite(v) and math.isfinite(a) and math.isfinite(u)):
            return Outcome(k + 1, True, f"non-finite value at step {k}")
        fault = p.fault(self.index)
        if fault is not None:
            return Outcome(k + 1, True, fault)
        return None


class PlatoonPlant(Protocol):
    """What the platoon's loop needs of its vehicles' physics (point masses or MuJoCo SUVs).

    Attributes:
        z: (N, 3) the true [x, v, a] of every vehicle now, x its front bumper along the road.
        u: (N,) the commands applied over the last period [m/s^2].
        collision: (step, follower) of the first collision, None while there is none.
        length: L, the vehicles' length [m].
    """

    z: np.ndarray
    u: np.ndarray
    collision: tuple[int, int] | None
    length: float

    def gaps(self) -> np.ndarray:
        """(N − 1,) the followers' gaps x_{i−1} − x_i − L [m]."""
        ...

    def gap_rates(self) -> np.ndarray:
        """(N − 1,) the followers' closing rates v_{i−1} − v_i [m/s]."""
        ...

    def step(self, u: np.ndarray, steering: np.ndarray | None = None) -> None:
        """Advance one control period with every vehicle's applied command (N,) [m/s^2].

        ``steering`` (N,) [rad]: each car's applied steering from the cloud (None: on board).
        """
        ...

    def measure_lateral(self) -> np.ndarray:
        """(N, 4) every car's measured [β, r, ψ_L, y_L] now (the cloud-steered cars')."""
        ...

    def curvature_ahead(self, distance: np.ndarray) -> np.ndarray:
        """(N, len(distance)) the road's curvature ``distance`` [m] ahead of each car's start."""
        ...

    def fault(self, index: int) -> str | None:
        """Why vehicle ``index`` cannot go on, else None."""
        ...

    def warnings(self) -> list[str]:
        """The plant's numerical trouble since the start, one line each."""
        ...

    def events(self) -> list[dict[str, Any]]:
        """The run's events so far: the collision (``kind``, ``vehicles``, ``step``, ``t``)."""
        ...

    def columns(self, n: int) -> dict[str, np.ndarray]:
        """Per-step columns of its own over the first ``n`` steps: name → (n, N) array."""
        ...


def platoon_length(scenario: Scenario) -> float:
    """L [m]: ``platoon.length`` for the point masses, the SUV's own on the MuJoCo plant."""
    if scenario.plant.kind == "mujoco":
        return float(scenario.plant.vehicle.body.length)
    return _platoon(scenario).length


def platoon_spacing(scenario: Scenario) -> float:
    """The distance [m] between consecutive front bumpers at the start: L + r + h·v_0."""
    pc, v0 = _platoon(scenario), float(leader_plan(scenario)[0][0])
    return platoon_length(scenario) + pc.standstill + pc.time_gap * v0


def platoon_road(scenario: Scenario, spacing: float | None = None) -> ReferencePath:
    """The road of a MuJoCo platoon: long enough for the leader, who starts the platoon ahead.

    The last follower starts at ``road.initial_s``, the leader ``followers × spacing`` further.

    Args:
        scenario: a ``[platoon]`` scenario.
        spacing: the start's bumper-to-bumper spacing [m] (None: :func:`platoon_spacing`).
    """
    pc = _platoon(scenario)
    spacing = platoon_spacing(scenario) if spacing is None else spacing
    lead = build.initial(scenario).s + pc.followers * spacing
    r = scenario.road
    return build.road(dataclasses.replace(scenario, road=dataclasses.replace(r, initial_s=lead)))


def leader_plan(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """The leader's planned (speed [m/s], acceleration [m/s^2]) per step (n_steps + 1 each).

    The ``[speed]`` profile's plan (``plant.speed`` held without one), plus the table's
    excitation: v += A (1 − cos 2π (t − t_0) / P) from t_0 on (a sine on an offset whose
    acceleration starts at 0).
    """
    pc, dt, n = _platoon(scenario), scenario.network.control_period, scenario.n_steps + 1
    plan = build.speed_plan(scenario)
    if plan is None:
        v = np.full(n, float(scenario.plant.speed))
        a = np.zeros(n)
    else:
        v, a = np.array(plan.v[:n], dtype=float), np.array(plan.a[:n], dtype=float)
    if pc.sine_amplitude > 0:
        t = np.arange(n) * dt - pc.sine_start
        w = 2.0 * math.pi / pc.sine_period
        on = t >= 0
        v[on] += pc.sine_amplitude * (1.0 - np.cos(w * t[on]))
        a[on] += pc.sine_amplitude * w * np.sin(w * t[on])
    return v, a


def _platoon(scenario: Scenario) -> PlatoonConfig:
    if scenario.platoon is None:
        raise BadInput("this scenario has no [platoon] table", key=("platoon",))
    return scenario.platoon


def follower_setup(scenario: Scenario, index: int) -> ControllerSetup:
    """What follower ``index`` (>= 1) is built with (the controllers.base contract)."""
    pc, dt = _platoon(scenario), scenario.network.control_period
    phi, gam = point_mass_matrices(pc.told_lag, dt)
    c = scenario.controller
    return ControllerSetup(
        model=LinearModelData(phi, gam, np.zeros(3)),
        control_period=dt,
        output_bounds=c.output_bounds or DelayBounds(0, 0),
        input_bounds=c.input_bounds or DelayBounds(0, 0),
        gains=GainMatrices(np.zeros(3), np.zeros(3), np.zeros((3, 3)), "none"),
        state_names=LONGITUDINAL_STATES,
        index=index,
        platoon=PlatoonData(
            predecessor=index - 1,
            time_gap=pc.time_gap,
            standstill=pc.standstill,
            length=platoon_length(scenario),
            gap=pc.gap,
            actuator_lag=pc.told_lag,
        ),
    )


def _controller(scenario: Scenario, index: int) -> Controller:
    pc = _platoon(scenario)
    setup = follower_setup(scenario, index)
    if pc.controller and pc.controller not in CACC_NAMES:
        try:
            ref = parse_reference(pc.controller)
            return construct(load_class(ref), setup, dict(scenario.controller.options), ref.label)
        except ControllerReferenceError as exc:
            message = str(exc).removeprefix("controller: ")
            if "unknown controller" in message:  # its list is the lateral controllers'
                message = f"unknown CACC {pc.controller!r}; allowed: {CACC_ALLOWED}"
            raise BadInput(message, key=("platoon", "controller")) from None
    return CACC_NAMES[pc.cacc](setup, kp=pc.kp, kd=pc.kd)


def platoon_controller_label(scenario: Scenario) -> str:
    """The followers' controller's name (``cacc``, ``cacc-predictive`` or a plug-in's label).

    It builds follower 1's controller, and the cloud's steering controller if
    ``platoon.steering`` names one, so a reference that does not load or build fails here.

    Raises:
        BadInput: no ``[platoon]``; a ``platoon.controller`` or ``platoon.steering`` that
            cannot be built.
    """
    if _platoon(scenario).cloud_steering:
        _steering_controller(scenario)
    return _controller(scenario, 1).name


def _steering_controller(scenario: Scenario) -> Controller:
    """A fresh ``platoon.steering`` controller (:func:`testbed.sim.build.controller`).

    Raises:
        BadInput: at ``platoon.steering``: a controller that cannot be built.
    """
    try:
        return build.controller(scenario, _platoon(scenario).steering)
    except BadInput as exc:  # its message names the file and "controller": say which key
        message = str(exc).split("controller: ", 1)[-1]
        raise BadInput(
            f"{message}; or {STEERING_ON_BOARD!r} (on board)",
            key=("platoon", "steering"),
            source=scenario.source or scenario.name,
        ) from None


def platoon_controller_source(ref: str) -> str:
    """The digest of the file defining a ``platoon.controller`` reference's class."""
    return controller_source(parse_reference(ref).ref)


def _cloud_steering(
    scenario: Scenario, platoon: PlatoonPlant, v_ref: np.ndarray
) -> list[CloudSteering]:
    """Each car's lateral controller in the cloud, ``platoon.steering``, reset for the run.

    Each is built as a single vehicle's (:func:`testbed.sim.build.controller`: the
    ``[controller]`` model, gains and told bounds) and given the curvature ahead of its car
    along the leader's planned distance.

    Raises:
        BadInput: at ``platoon.steering``: a controller that cannot be built.
    """
    pc, n, dt = _platoon(scenario), scenario.n_steps, scenario.network.control_period
    distance = np.concatenate([[0.0], np.cumsum(v_ref[: n - 1]) * dt])
    curvature = platoon.curvature_ahead(distance)
    out = []
    for i in range(pc.followers + 1):
        c = _steering_controller(scenario)
        c.reset(n, np.asarray(curvature[i], dtype=float))
        out.append(CloudSteering(c, n))
    return out


def _plant(scenario: Scenario, speed: float, spacing: float, seed: int) -> PlatoonPlant:
    """The platoon's vehicles at their reference gaps, all at ``speed`` [m/s]."""
    pc, size, dt = (
        _platoon(scenario),
        _platoon(scenario).followers + 1,
        scenario.network.control_period,
    )
    if scenario.plant.kind != "mujoco":
        return PointMassPlatoon(
            -spacing * np.arange(size), np.full(size, speed), pc.actuator_lag, dt, pc.length
        )
    # MuJoCo is imported only for a platoon of SUVs (the point masses' runs start faster).
    from testbed.sim.platoon_mujoco import MujocoPlatoon

    # Each car's sensor noise: the third stream of its vehicle's (the first two its channels').
    seeds = [
        int(ss.spawn(3)[2].generate_state(1)[0]) for ss in np.random.SeedSequence(seed).spawn(size)
    ]
    return MujocoPlatoon(scenario, speed, spacing, seeds, scenario.n_steps)


@dataclass
class PlatoonResult:
    """A platoon run: every vehicle's record and outcome, and the metrics.

    Attributes:
        records: leader first.
        outcomes: one per vehicle.
        metrics: :func:`platoon_metrics`.
        n_steps: the steps run.
        columns: the plant's own per-step columns (:meth:`PlatoonPlant.columns`).
        loop_seconds: the closed loop's wall time [s] (the build excluded; not a metric, so
            that the same seed gives the same ``metrics``).
        error_report: the text of ``error.log`` when a stage raised (the message, then the
            traceback), else empty.
    """

    records: list[PlatoonRecord]
    outcomes: list[Outcome]
    metrics: dict[str, Any]
    n_steps: int
    columns: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    loop_seconds: float = math.nan
    error_report: str = ""


@np.errstate(all="ignore")
def run_platoon(scenario: Scenario, seed: int | None = None) -> PlatoonResult:
    """Build and run a scenario's platoon (nothing written).

    Vehicle i's channels draw from ``SeedSequence(seed).spawn(N + 1)[i]`` (uplink, downlink);
    on a ``[platoon.cell]`` they pass its shared cells (:func:`_platoon_channels`), and
    ``metrics["cell"]`` holds each cell's figures as a fleet's (utilisation, queue p50 / p99).

    Raises:
        BadInput: no ``[platoon]``; a controller reference that cannot be built.
    """
    pc = _platoon(scenario)
    seed = scenario.seed if seed is None else seed
    dt, n = scenario.network.control_period, scenario.n_steps
    size = pc.followers + 1
    v_ref, a_ref = leader_plan(scenario)
    v0 = float(v_ref[0])
    spacing = platoon_spacing(scenario)
    platoon = _plant(scenario, v0, spacing, seed)
    steering = _cloud_steering(scenario, platoon, v_ref) if pc.cloud_steering else None
    signals = [Signals(_N_PACKET) for _ in range(size)]
    controllers = [None] + [_controller(scenario, i) for i in range(1, size)]
    records = [PlatoonRecord(n, () if c is None else tuple(c.telemetry_names)) for c in controllers]
    sensor = PlatoonSensor(platoon, signals, records, lateral=steering is not None)
    plant_step = PlatoonStep(platoon, signals, steering)
    links = _platoon_channels(scenario, seed, signals, records, steering)
    vehicles = []
    for i in range(size):
        s, rec = signals[i], records[i]
        uplink = links.uplinks[i]
        c = controllers[i]
        steer = None if steering is None else steering[i]
        owners = (c,) if steer is None else (c, steer.controller)
        if c is None and steer is None:
            stages = (
                sensor, uplink, LeaderDrive(platoon, s, rec, v_ref, a_ref, pc.leader_gain),
                Stage(), Stage(), plant_step,
            )  # fmt: skip
        elif c is None:
            stages = (
                sensor, uplink, LeaderDrive(platoon, s, rec, v_ref, a_ref, pc.leader_gain, steer),
                links.downlinks[i], links.actuators[i], plant_step,
            )  # fmt: skip
        else:
            c.reset(n)
            stages = (
                sensor, uplink, FollowerCloud(c, s, signals[i - 1], rec, steer),
                links.downlinks[i], links.actuators[i], plant_step,
            )  # fmt: skip
        vehicles.append(
            _PlatoonVehicle(stages, s, None, math.inf, owners, index=i, platoon=platoon)  # type: ignore[arg-type]
        )
    t0 = time.perf_counter()
    outcomes = run_stages(vehicles, n)
    loop_seconds = time.perf_counter() - t0
    last = min(o.last for o in outcomes)
    error = report = ""
    for i, (o, v) in enumerate(zip(outcomes, vehicles, strict=True)):
        if o.error is not None:  # a controller raised: the steps before it are kept
            error = failure_message(o.error, o.last - 1, v.owners)[0]
            last = o.last - 1
            context = f"{scenario.name}, vehicle {i}, seed {seed}: failed at step {last} of {n}"
            report = failure_report(error, o.error, context)
    metrics = platoon_metrics(records, pc, dt, max(last, 1), platoon)
    metrics.update(
        scenario=scenario.name,
        seed=int(seed),
        controller=controllers[1].name,
        controller_ref=pc.controller or None,
        gap=pc.gap,
        time_gap=pc.time_gap,
        followers=pc.followers,
        plant=scenario.plant.kind,
        warnings=platoon.warnings(),
        events=platoon.events(),
        n_steps_planned=int(n),
        n_steps=int(last),
        stop_reason=next((o.stop_reason for o in outcomes if o.stop_reason), ""),
        status="error" if error else "diverged" if any(o.diverged for o in outcomes) else "ok",
    )
    if error:
        metrics["error"] = error
    if links.cells:
        metrics["cell"] = {
            side: cell_stats(stage.cell, stage.waits, max(last, 1) * dt)  # type: ignore[arg-type]
            for side, stage in links.cells.items()
        }
    columns = platoon.columns(last)
    if steering is not None:
        columns["steer_cmd"] = np.stack([c.cmd[:last] for c in steering], axis=1)
        metrics["steering"] = steering[0].controller.name
        # How often each car's packets were older than what its steering controller is told
        # (a predictor-observer uses none of those: docs/platoon.md, "Steering from the cloud").
        told = scenario.controller.output_bounds.high, scenario.controller.input_bounds.high
        for name, side, bound in (("d_O", "output", told[0]), ("d_I", "input", told[1])):
            metrics[f"steering_{side}_beyond_told"] = [
                float(np.mean(getattr(rec, name)[:last] > bound)) for rec in records
            ]
    if "y_L" in columns:  # each car's lane keeping: its preview offset from the road
        y_l = np.abs(columns["y_L"][:last])
        metrics["mean_abs_y_L"] = [float(v) for v in np.mean(y_l, axis=0)]
        metrics["max_abs_y_L"] = [float(v) for v in np.max(y_l, axis=0)]
    return PlatoonResult(records, outcomes, metrics, last, columns, loop_seconds, report)


@dataclass
class _PlatoonLinks:
    """Every vehicle's channels and the stages that carry them (:func:`_platoon_channels`).

    Attributes:
        channels: each vehicle's (uplink, downlink), leader first.
        uplinks: each vehicle's uplink stage (its own, or the shared cell's).
        downlinks: each vehicle's downlink stage (the leader's unused).
        actuators: each vehicle's actuator (the leader's unused).
        cells: the shared cells' stages by side (``uplink``, ``downlink``); empty without one.
    """

    channels: list[tuple[Channel | CellChannel, Channel | CellChannel]]
    uplinks: list[Stage]
    downlinks: list[Stage]
    actuators: list[Stage]
    cells: dict[str, CellUplink | CellDownlink]


_CELL_KEY = 0x706C6174  # the spawn key of the platoon's own streams ("plat")
_CELL_STREAMS = ("uplink_background", "downlink_background", "uplink_order", "downlink_order")


def _cell_rng(seed: int, name: str) -> np.random.Generator:
    """One of the cells' own streams of the run's seed (no vehicle draws from it)."""
    key = (_CELL_KEY, _CELL_STREAMS.index(name))
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=key))


def _platoon_channels(
    scenario: Scenario,
    seed: int,
    signals: list[Signals],
    records: list[PlatoonRecord],
    steering: list[CloudSteering] | None = None,
) -> _PlatoonLinks:
    """Every vehicle's uplink and downlink, through the ``[platoon.cell]`` sides it has.

    Vehicle i's channels draw from ``SeedSequence(seed).spawn(N + 1)[i]`` (uplink, downlink),
    a cell or none. On a cell side every vehicle's channel is a
    :class:`~testbed.sim.fleet_stages.CellChannel` (the same draws, its delay model the
    propagation part) and one shared stage (:class:`~testbed.sim.fleet_stages.CellUplink`,
    :class:`~testbed.sim.fleet_stages.CellDownlink`) takes the place of every vehicle's own
    on that side: all the vehicles tick at once, each step in an order drawn afresh. The
    uplink cell carries every vehicle's packet, the downlink cell the followers' commands (the
    leader drives on board). The cells' background and orders draw from streams of the seed
    no vehicle uses (:func:`_cell_rng`).

    With ``steering`` (each car's, leader first) the packets also carry each car's measured
    lateral state up and its steering down, the leader's downlink too (its steering).
    """
    net, dt, n = scenario.network, scenario.network.control_period, scenario.n_steps
    cells = _platoon(scenario).cell
    up_side = cells.uplink if cells is not None else None
    down_side = cells.downlink if cells is not None else None
    make_up = CellChannel if up_side is not None else Channel
    make_down = CellChannel if down_side is not None else Channel
    size_up = _N_PACKET + (4 if steering is not None else 0)
    seen = np.arange(size_up)
    out = _PlatoonLinks([], [], [], [], {})
    for i, ss in enumerate(np.random.SeedSequence(seed).spawn(len(signals))):
        up_ss, down_ss = ss.spawn(2)
        s, rec = signals[i], records[i]
        up = make_up(net.uplink, n, np.random.default_rng(up_ss), payload_size=size_up, dt=dt)
        down = make_down(
            net.downlink, n, np.random.default_rng(down_ss), dt=dt,
            payload_size=1 if steering is None else 2,
        )  # fmt: skip
        out.channels.append((up, down))
        out.uplinks.append(Uplink(up, s, rec, seen, dt, net.clock))  # type: ignore[arg-type]
        if steering is None:
            out.downlinks.append(Downlink(down, s))  # type: ignore[arg-type]
            out.actuators.append(Actuator(down, s, rec, np.zeros(n)))  # type: ignore[arg-type]
        else:
            out.downlinks.append(SteeringDownlink(down, s, steering[i]))  # type: ignore[arg-type]
            out.actuators.append(
                SteeringActuator(down, s, rec, steering[i], accel=i > 0)  # type: ignore[arg-type]
            )
    if up_side is None and down_side is None:
        return out
    members = [
        FleetMember(0.0, s, up, down, own_up, Stage(), own_down)  # type: ignore[arg-type]
        for s, (up, down), own_up, own_down in zip(
            signals, out.channels, out.uplinks, out.downlinks, strict=True
        )
    ]
    if up_side is not None:
        cell = SharedCell(up_side.cell, _cell_rng(seed, "uplink_background"), True)
        shared_up = CellUplink(
            cell, members, dt, up_side.packet_bytes, _cell_rng(seed, "uplink_order")
        )
        out.uplinks = [shared_up] * len(members)
        out.cells["uplink"] = shared_up
    if down_side is not None:
        cell = SharedCell(down_side.cell, _cell_rng(seed, "downlink_background"), True)
        shared_down = CellDownlink(
            cell, members, dt, down_side.packet_bytes, _cell_rng(seed, "downlink_order")
        )
        if steering is None:
            shared_down.live.remove(0)  # the leader sends itself no command
        out.downlinks = [shared_down] * len(members)
        out.cells["downlink"] = shared_down
    return out


def _norm(e: np.ndarray, dt: float) -> float:
    return float(math.sqrt(float(np.sum(e * e)) * dt))


def platoon_metrics(
    records: list[PlatoonRecord],
    pc: PlatoonConfig,
    dt: float,
    n: int,
    platoon: PlatoonPlant | None = None,
) -> dict[str, Any]:
    """String stability of a run's first ``n`` steps (the module docstring).

    With ``platoon`` given, its gaps after the last step count for the minimum gap, and its
    collision (found after the last step recorded) for ``collisions``.

    Returns:
        ``gap_error_norm`` per follower (‖e_i‖₂ [m·s^½]), ``amplification`` per follower (None
        for follower 1, which has no follower ahead of it to compare with), ``worst_amplification``,
        ``string_stable`` (worst ≤ 1), ``min_gap`` [m] and which follower, ``min_ttc`` [s] (None
        when no follower ever closes in), ``collisions``, mean d^O and d^I per follower.
    """
    norms, mins, ttc, d_o, d_i = [], [], [], [], []
    for i in range(1, len(records)):
        rec, pre = records[i], records[i - 1]
        gap = rec.gap[:n]
        v = rec.true[:n, 1]
        e = gap - pc.standstill - pc.time_gap * v
        norms.append(_norm(e, dt))
        mins.append(float(np.min(gap)))
        closing = v - pre.true[:n, 1]
        fast = closing > 1e-9
        ttc.append(float(np.min(gap[fast] / closing[fast])) if np.any(fast) else math.inf)
        d_o.append(
            float(np.mean(rec.d_O[:n][rec.d_O[:n] >= 0])) if np.any(rec.d_O[:n] >= 0) else None
        )
        d_i.append(
            float(np.mean(rec.d_I[:n][rec.d_I[:n] >= 0])) if np.any(rec.d_I[:n] >= 0) else None
        )
    amp: list[float | None] = [None] + [
        (norms[j] / norms[j - 1]) if norms[j - 1] > 0 else math.inf for j in range(1, len(norms))
    ]
    worst = max((a for a in amp if a is not None), default=None)
    hit = False
    if platoon is not None:
        mins = [min(m, float(g)) for m, g in zip(mins, platoon.gaps(), strict=True)]
        hit = platoon.collision is not None  # the SUVs' hulls may touch at a gap along the road > 0
    j_min = int(np.argmin(mins))
    min_ttc = min(ttc)
    return {
        "gap_error_norm": norms,
        "amplification": amp,
        "worst_amplification": worst,
        "string_stable": None if worst is None else bool(worst <= 1.0),
        "min_gap": mins[j_min],
        "min_gap_follower": j_min + 1,
        "min_ttc": None if math.isinf(min_ttc) else min_ttc,
        "collisions": int(hit or min(mins) <= 0.0),
        "mean_d_O": d_o,
        "mean_d_I": d_i,
    }


def platoon_table(result: PlatoonResult, dt: float) -> pd.DataFrame:
    """One row per step and vehicle: the platoon's timeseries (``platoon.csv``)."""
    n = result.n_steps
    frames = []
    for i, rec in enumerate(result.records):
        frames.append(
            pd.DataFrame(
                {
                    "time": np.arange(n) * dt,
                    "vehicle": i,
                    "x": rec.true[:n, 0],
                    "v": rec.true[:n, 1],
                    "a": rec.true[:n, 2],
                    "gap": rec.gap[:n],
                    "u_cmd": rec.u_cmd[:n],
                    "u_applied": rec.u_applied[:n],
                    "d_O": rec.d_O[:n],
                    "d_I": rec.d_I[:n],
                    **{name: column[:n, i] for name, column in result.columns.items()},
                }
            )
        )
    return pd.concat(frames, ignore_index=True)


def run_platoon_scenario(
    scenario: Scenario | str | Path,
    seed: int | None = None,
    out_dir: Path | str | None = None,
    rerun: bool = False,
) -> tuple[PlatoonResult, Path]:
    """Run a scenario's platoon and write its run directory.

    The directory holds ``scenario.toml`` (resolved), ``metrics.json`` and ``platoon.csv``, and
    with ``rerun`` ``recording.rrd`` (:mod:`testbed.review.platoon_recording`); the directory
    appears complete or not at all. ``metrics["recording"]`` says whether the recording was
    written (``written``, ``skipped: …``, ``failed: …``; a failure keeps the run's numbers).

    Args:
        scenario: a :class:`Scenario` with ``[platoon]``, or a shipped name / TOML path.
        seed: the run's seed (None: the scenario's).
        out_dir: the run directory (default: under ``runs/``).
        rerun: also write the Rerun recording (``testbed run`` does unless ``--no-rerun``; a
            sweep's runs do not).

    Raises:
        BadInput: bad input, before anything is written.
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    seed = scenario.seed if seed is None else seed
    if scenario.seed != seed:
        scenario = scenario.with_overrides(seed=seed)
    platoon_controller_label(scenario)  # a controller that does not build: before any work
    label = "platoon"
    target = Path(out_dir) if out_dir is not None else default_run_dir(scenario, label, seed)
    check_run_target(target)
    t0 = time.perf_counter()
    result = run_platoon(scenario, seed)
    result.metrics["wall_time_s"] = time.perf_counter() - t0
    if scenario.platoon is not None and scenario.platoon.plugin:
        # What a sweep resumes against: the plug-in's file unchanged (testbed.sim.sweep).
        result.metrics["controller_source_sha256"] = platoon_controller_source(
            scenario.platoon.plugin
        )
    with atomic_dir(target) as tmp:
        (tmp / "scenario.toml").write_text(scenario.to_toml())
        table = platoon_table(result, scenario.network.control_period)
        table.to_csv(tmp / "platoon.csv", index=False)
        result.metrics["recording"] = _write_recording(result, scenario, tmp, rerun)
        with (tmp / "metrics.json").open("w") as fh:
            json.dump(_strict_json(result.metrics), fh, indent=2, allow_nan=False)
        if result.error_report:
            (tmp / "error.log").write_text(result.error_report)
    return result, target


def _strict_json(value: Any) -> Any:
    """``value`` with every non-finite float as None (JSON has no NaN or infinity)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _strict_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_strict_json(v) for v in value]
    return value


def _write_recording(result: PlatoonResult, scenario: Scenario, out: Path, rerun: bool) -> str:
    """Write the platoon's ``recording.rrd``; returns what happened, for metrics.json."""
    if not rerun:
        return "skipped: --no-rerun"
    if result.n_steps == 0:
        return "skipped: the run produced no steps"
    from testbed.review.platoon_recording import write_platoon_recording

    try:
        write_platoon_recording(result, out / "recording.rrd", scenario)
    except Exception as exc:  # a recording failure is reported, the run's numbers are kept
        return f"failed: {type(exc).__name__}: {exc}"
    return "written"


def measured_boundary(
    scenario: Scenario, low: float, high: float, tol: float = 0.01, seed: int | None = None
) -> float:
    """The smallest time gap h [s] in [low, high] whose run keeps every amplification ≤ 1.

    Bisection on ``platoon.time_gap`` (each probe one run of the scenario with that h, no
    collision allowed); assumes the amplification falls as h grows.

    Args:
        scenario: a platoon scenario (its excitation, delays, followers).
        low: a time gap that is string unstable [s].
        high: one that is string stable [s].
        tol: the bracket's width at which it stops [s].
        seed: the runs' seed (None: the scenario's).

    Raises:
        ValueError: ``low`` is stable already or ``high`` is not.
    """
    pc = _platoon(scenario)

    def stable(h: float) -> bool:
        sc = dataclasses.replace(scenario, platoon=dataclasses.replace(pc, time_gap=h))
        m = run_platoon(sc, seed).metrics
        return m["collisions"] == 0 and bool(m["string_stable"])

    if stable(low):
        raise ValueError(f"low: h = {low} s is string stable already")
    if not stable(high):
        raise ValueError(f"high: h = {high} s is not string stable")
    while high - low > tol:
        mid = 0.5 * (low + high)
        low, high = (low, mid) if stable(mid) else (mid, high)
    return high
