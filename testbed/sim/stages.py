"""The stages of a control cycle, and the loop that runs them.

One control step k of one vehicle is six stages (docs/architecture.md §2), each an object with
one method per step, :meth:`Stage.step`, that does nothing by default:

1. :class:`Sensor` samples the plant at t_k (true state, pose, noisy measurement);
2. :class:`Uplink` sends the packet stamped k and delivers the freshest one that has arrived;
   the cloud reads its age d_k^O off the stamp (through its own clock when it runs apart);
3. :class:`Cloud` computes the command u(k) from it (lateral, and with a speed plan the
   acceleration demand, :class:`SpeedCloud`);
4. :class:`Downlink` sends the command stamped k and delivers the freshest one that has arrived
   (at the tick, or at every physics step with ``apply = "arrival"``);
5. :class:`Actuator` holds the freshest command it has (zero-order hold, 0 before the first),
   so d_k^I = k − stamp(applied);
6. :class:`PlantStep` integrates one control period with it.

The stages of a vehicle hand each other its :class:`Signals`; what a stage records goes into the
vehicle's :class:`~testbed.sim.recorder.Recorder`. Options are a stage's own (which stage class
is chosen, what it is built with), never branches of the loop: :func:`run_stages` calls the
stages in order, vehicle after vehicle within each stage, checks every vehicle's stop conditions
and nothing else. N vehicles are N lists of stages; a stage shared by all of them (a cell) is
one object in their place. The real-time vehicle (:mod:`testbed.sim.realtime`) runs the same
stages with the cloud stage replaced by its UDP side.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controllers.base import Controller
from testbed.network.channel import Channel
from testbed.network.clock import ClockConfig
from testbed.plant.base import Plant
from testbed.sim.failure import check_command
from testbed.sim.recorder import Recorder

__all__ = [
    "Actuator",
    "Cloud",
    "Downlink",
    "Outcome",
    "PlantStep",
    "Sensor",
    "Signals",
    "SpeedCloud",
    "Stage",
    "StopRun",
    "Uplink",
    "VehicleLoop",
    "WatchdogActuator",
    "run_stages",
]


class Signals:
    """What one vehicle's stages hand each other within a control step.

    Attributes:
        x: (4,) the true state [β, r, ψ_L, y_L] sampled at t_k.
        packet: the sensor packet sent at k ([β, r, ψ_L, y_L], then [v, a_x] with a speed plan).
        stamp: the step the freshest delivered measurement was sampled at (-1: none yet).
        told: its stamp as the cloud reads it (its own clock), so d_k^O = k − told.
        y: the states the controller sees, from that measurement (zeros before the first).
        lon: [v, a_x] of that measurement (speed plans), None before the first.
        u: the steering command computed at k [rad].
        u_step: the step whose measurement that command answers (k in process; over UDP the
            cloud's freshest command may answer an earlier one; -1: none yet).
        silent: control steps since the vehicle last received a valid command (0 in process).
        accel: the acceleration demand computed at k [m/s^2] (NaN without a speed controller).
        extra: compute time added to the command's downlink delay [s].
        cmd: the stamp of the command the actuator applies at k (-1: none yet).
        held: the stamps held at each physics step of period k (``apply = "arrival"``).
        u_applied: the steering demand the actuator applies at k [rad].
        a_applied: the acceleration demand it applies [m/s^2] (speed controllers).
        commands: the steering demand of each physics step of period k (``"arrival"``).
    """

    __slots__ = (
        "a_applied",
        "accel",
        "cmd",
        "commands",
        "extra",
        "held",
        "lon",
        "packet",
        "silent",
        "stamp",
        "told",
        "u",
        "u_applied",
        "u_step",
        "x",
        "y",
    )  # fmt: skip

    def __init__(self, n_seen: int) -> None:
        self.x = np.zeros(4)
        self.packet: np.ndarray = np.zeros(4)
        self.stamp = self.told = self.cmd = self.u_step = -1
        self.silent = 0
        self.y = np.zeros(n_seen)
        self.lon: np.ndarray | None = None
        self.u = self.extra = self.u_applied = self.a_applied = 0.0
        self.accel = math.nan
        self.held = np.full(1, -1, dtype=np.int64)
        self.commands = np.zeros(1)


class StopRun(Exception):
    """Raised by a stage to end the run at the current step k (steps 0 … k-1 are kept).

    For what ends a run from outside the plant and the controller: an interruption, a lost
    link. The message is the run's stop reason.

    Args:
        reason: the run's stop reason.
        tag: what the caller of :func:`run_stages` is told besides (its :class:`Outcome`'s
            ``stopped_by``), e.g. the end reason a link announces.
    """

    def __init__(self, reason: str, tag: Any = None) -> None:
        super().__init__(reason)
        self.tag = tag


class Stage:
    """One part of a vehicle's control cycle; every hook does nothing by default.

    A stage shared by several vehicles (a cell, a server) is one object in each of their
    lists; :func:`run_stages` calls its :meth:`step` once per control step, and tells it when
    one of its vehicles leaves the run (:meth:`vehicle_stopped`).

    Attributes:
        raising: set by a shared stage whose step raised in one vehicle's part: that vehicle's
            index (None: the vehicle the stage was called for).
    """

    raising: int | None = None

    def step(self, k: int) -> None:
        """Do this stage's part of control step ``k``."""

    def vehicle_stopped(self, index: int, k: int) -> None:
        """Vehicle ``index`` (its position in the run) left the run after step ``k``."""


class Sensor(Stage):
    """Samples the plant: the true state and pose into the record, the noisy packet out.

    Args:
        plant: the vehicle's plant.
        signals: the vehicle's signals.
        rec: the vehicle's recorder.
        longitudinal: append the measured [v, a_x] to the packet (speed plans).
    """

    def __init__(self, plant: Any, signals: Signals, rec: Recorder, longitudinal: bool = False):
        self.plant, self.s, self.true, self.pose = plant, signals, rec.true, rec.pose
        self.longitudinal = longitudinal

    def step(self, k: int) -> None:
        """Sample at t_k."""
        plant, s = self.plant, self.s
        s.x = x = plant.state()
        self.true[k] = x
        self.pose[k] = plant.pose()
        if self.longitudinal:
            s.packet = np.concatenate([plant.measure(), plant.measure_longitudinal()])
        else:
            s.packet = plant.measure()


class Uplink(Stage):
    """Sensor → cloud: sends the packet stamped k, delivers the freshest that has arrived.

    Args:
        channel: the uplink.
        signals: the vehicle's signals.
        rec: the vehicle's recorder.
        seen: which of [β, r, ψ_L, y_L] the controller sees.
        dt: the control period T_c [s].
        clock: the cloud's clock against the vehicle's (None: the same clock).
        longitudinal: the packet carries [v, a_x] after the four states.
    """

    def __init__(
        self,
        channel: Channel,
        signals: Signals,
        rec: Recorder,
        seen: np.ndarray,
        dt: float,
        clock: ClockConfig | None = None,
        longitudinal: bool = False,
    ) -> None:
        self.channel, self.s, self.seen, self.dt = channel, signals, seen, dt
        self.clock = clock if clock is not None and clock.active else None
        self.longitudinal = longitudinal
        self.meas, self.meas_stamp, self.d_o, self.d_o_true = (
            rec.meas, rec.meas_stamp, rec.d_O, rec.d_O_true,
        )  # fmt: skip

    def step(self, k: int) -> None:
        """Send at k, deliver at k."""
        up, s = self.channel, self.s
        up.send(k, s.packet)
        s.stamp = stamp = up.deliver(k)
        if stamp < 0:
            s.told, s.y = stamp, np.zeros(len(self.seen))
            if self.longitudinal:
                s.lon = None
            return
        row = up.payload[stamp]
        s.y = row[self.seen]
        told = stamp
        if self.clock is not None:
            # The stamp is in the vehicle's clock: the cloud reads the age off its own.
            dt = self.dt
            told = min(k, max(0, stamp - self.clock.steps_ahead(stamp * dt, dt)))
        s.told = told
        if self.longitudinal:
            s.lon = row[4:6]
        self.meas[k] = row[:4]
        self.meas_stamp[k], self.d_o[k], self.d_o_true[k] = stamp, k - told, k - stamp


class Cloud(Stage):
    """The cloud's lateral controller: u(k) from the freshest measurement and its stamp.

    Args:
        controller: the lateral controller.
        signals: the vehicle's signals.
        rec: the vehicle's recorder (command, prediction, telemetry, compute time).
        seen: which of [β, r, ψ_L, y_L] the controller sees (and predicts).
        measured: add the controller's measured compute time to the command's downlink delay
            (``compute = "measured"``).
    """

    def __init__(
        self,
        controller: Controller,
        signals: Signals,
        rec: Recorder,
        seen: np.ndarray,
        measured: bool = False,
    ) -> None:
        self.controller, self.s, self.seen, self.measured = controller, signals, seen, measured
        # The states seen as a slice when they are consecutive (the last n_states, the usual
        # case): a store through a slice costs less than one through an index array.
        first, last = int(seen[0]), int(seen[-1])
        consecutive = list(seen) == list(range(first, last + 1))
        self.seen_at: slice | np.ndarray = slice(first, last + 1) if consecutive else seen
        self.u_cmd, self.pred, self.controller_us = rec.u_cmd, rec.pred, rec.controller_us
        self.tel, self.tel_names = rec.tel, rec.telemetry_names
        self.wall = time.perf_counter

    def command(self, k: int) -> float:
        """The steering command of step k [rad]."""
        s = self.s
        u = self.controller.step(k, s.y, s.told)
        return u if isinstance(u, float) else check_command(u, self.controller, k)

    def step(self, k: int) -> None:
        """Compute and record u(k)."""
        t0 = self.wall()
        u = self.command(k)
        us = (self.wall() - t0) * 1e6
        self.controller_us[k] = us
        self.u_cmd[k] = u
        controller = self.controller
        self.pred[k, self.seen_at] = controller.prediction
        if self.tel_names:
            published, row = controller.telemetry, self.tel[k]
            for j, name in enumerate(self.tel_names):
                row[j] = published.get(name, np.nan)
        s = self.s
        s.u = u
        s.extra = us * 1e-6 if self.measured else 0.0


class SpeedCloud(Cloud):
    """The cloud with a speed plan: steering (faded at low speed) and the acceleration demand.

    Args:
        speed: the run's speed side (:meth:`testbed.sim.speed.SpeedSetup.start`).
        *args: as :class:`Cloud`.
    """

    def __init__(self, speed: Any, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.speed = speed

    def command(self, k: int) -> float:
        """The steering command of step k [rad]; the demand goes into the signals."""
        s = self.s
        u, s.accel = self.speed.step(k, s.y, s.lon, s.told)
        return u


class Downlink(Stage):
    """Cloud → actuator: sends the command stamped k, delivers the freshest that has arrived.

    Args:
        channel: the downlink.
        signals: the vehicle's signals.
        by_arrival: deliver at every physics step of the period (``apply = "arrival"``;
            the channel made with the plant's substeps), not only at the tick.
        with_accel: the packet carries the acceleration demand after the steering command.
        with_step: the packet carries the step the command answers after the steering
            command (:attr:`Signals.u_step`; over UDP, where that is not always k).
    """

    def __init__(
        self,
        channel: Channel,
        signals: Signals,
        by_arrival: bool = False,
        with_accel: bool = False,
        with_step: bool = False,
    ) -> None:
        self.channel, self.s, self.by_arrival = channel, signals, by_arrival
        self.with_accel, self.with_step = with_accel, with_step

    def step(self, k: int) -> None:
        """Send at k, deliver at k."""
        down, s = self.channel, self.s
        if self.with_step:
            down.send(k, (s.u, s.u_step), s.extra)
        else:
            down.send(k, (s.u, s.accel) if self.with_accel else s.u, s.extra)
        if self.by_arrival:
            s.held = held = down.deliver_period(k)
            s.cmd = int(held[0])
        else:
            s.cmd = down.deliver(k)


class Actuator(Stage):
    """The zero-order hold: the freshest delivered command, 0 before the first.

    Args:
        channel: the downlink whose packets it reads.
        signals: the vehicle's signals.
        rec: the vehicle's recorder.
        applied: (n_steps,) the applied steering demand of each step, kept for a controller
            that is handed the applied inputs (``needs_oracle``).
        by_arrival: a command per physics step (``apply = "arrival"``).
        with_accel: also apply the packet's acceleration demand.
    """

    def __init__(
        self,
        channel: Channel,
        signals: Signals,
        rec: Recorder,
        applied: np.ndarray,
        by_arrival: bool = False,
        with_accel: bool = False,
    ) -> None:
        self.payload, self.s, self.applied = channel.payload, signals, applied
        self.by_arrival, self.with_accel = by_arrival, with_accel
        self.cmd_stamp, self.d_i, self.u_applied = rec.cmd_stamp, rec.d_I, rec.u_applied

    def step(self, k: int) -> None:
        """Apply at k."""
        s, payload = self.s, self.payload
        cmd = s.cmd
        if self.by_arrival:
            held = s.held
            s.commands = np.where(held >= 0, payload[np.maximum(held, 0), 0], 0.0)
            u = float(s.commands[0])
        else:
            u = float(payload[cmd, 0]) if cmd >= 0 else 0.0
            if self.with_accel:
                s.a_applied = float(payload[cmd, 1]) if cmd >= 0 else 0.0
        s.u_applied = self.applied[k] = self.u_applied[k] = u
        if cmd >= 0:
            self.cmd_stamp[k], self.d_i[k] = cmd, k - cmd


class WatchdogActuator(Actuator):
    """The vehicle's actuator when its commands come over a real link (docs/realtime.md).

    The packet carries the step its command answers (:class:`Downlink` ``with_step``). After
    ``watchdog_periods`` steps without a valid command the link is lost: the steering demand,
    held until then, returns to straight at ``ramp`` per step; after ``give_up_periods`` more
    the run ends (:class:`StopRun`).

    Args:
        channel: the downlink whose packets it reads.
        signals: the vehicle's signals (:attr:`Signals.silent` says how long the link is quiet).
        rec: the vehicle's recorder.
        watchdog_periods: quiet steps after which the link is lost.
        give_up_periods: steps of lost link after which the run ends.
        ramp: how far the demand returns to straight per step [rad].
        last_heard: returns the step the last valid command was received at (for the message).

    Attributes:
        lost_at: the first step the link was lost at (-1: never).
        losses: how many times it was lost.
    """

    def __init__(
        self,
        channel: Channel,
        signals: Signals,
        rec: Recorder,
        watchdog_periods: int,
        give_up_periods: int,
        ramp: float,
        last_heard: Callable[[], int],
    ) -> None:
        super().__init__(channel, signals, rec, np.zeros(len(rec.u_applied)))
        self.watchdog, self.give_up, self.ramp = watchdog_periods, give_up_periods, ramp
        self.last_heard = last_heard
        self.lost_at, self.losses, self.in_loss = -1, 0, False

    def step(self, k: int) -> None:
        """Apply at k, or fall back to straight when the link is lost."""
        s, payload = self.s, self.payload
        held = s.cmd
        cmd = int(payload[held, 1]) if held >= 0 else -1
        if s.silent > self.watchdog:
            if not self.in_loss:
                self.in_loss, self.losses = True, self.losses + 1
                self.lost_at = k if self.lost_at < 0 else self.lost_at
            # The demand held so far returns to straight at the fallback rate.
            u = s.u_applied
            u, cmd = float(np.sign(u) * max(abs(u) - self.ramp, 0.0)), -1
            if s.silent > self.watchdog + self.give_up:
                raise StopRun(f"loss of link: no valid command since step {self.last_heard()}")
        else:
            self.in_loss = False
            u = float(payload[held, 0]) if cmd >= 0 else 0.0
        s.u_applied = self.u_applied[k] = u
        if cmd >= 0:
            self.cmd_stamp[k], self.d_i[k] = cmd, k - cmd


class PlantStep(Stage):
    """Integrates one control period with the applied commands.

    Args:
        plant: the vehicle's plant.
        signals: the vehicle's signals.
        rec: the vehicle's recorder.
        by_arrival: a steering demand per physics step (``Plant.step_commands``).
        speed: the run's speed side, which moves the plant's speed target or applies the
            acceleration demand (None at constant speed).
    """

    def __init__(
        self,
        plant: Plant,
        signals: Signals,
        rec: Recorder,
        by_arrival: bool = False,
        speed: Any = None,
    ) -> None:
        self.plant, self.s, self.steer = plant, signals, rec.steer
        self.by_arrival, self.speed = by_arrival, speed

    def step(self, k: int) -> None:
        """Advance the plant from t_k to t_{k+1}."""
        plant, s = self.plant, self.s
        if self.speed is not None:
            self.speed.actuate(plant, k, s.u_applied, s.a_applied, s.accel)
        elif self.by_arrival:
            plant.step_commands(s.commands)
        else:
            plant.step(s.u_applied)
        self.steer[k] = plant.steering_applied


@dataclass
class Outcome:
    """How a vehicle's run ended.

    Attributes:
        last: the steps run (its record's length).
        diverged: it stopped on divergence or a numerical failure.
        stop_reason: why it stopped early ("" when it ran to the end).
        failed: the plant broke down (a void run).
        error: the exception a stage raised (the run stopped at step ``last - 1``).
        stopped_by: the :class:`StopRun` a stage raised (the run stopped at step ``last``).
    """

    last: int
    diverged: bool = False
    stop_reason: str = ""
    failed: bool = False
    error: BaseException | None = None
    stopped_by: StopRun | None = None


@dataclass
class VehicleLoop:
    """One vehicle in the loop: its stages in cycle order, and what stops it.

    Attributes:
        stages: its six stages (sensor, uplink, cloud, downlink, actuator, plant); a stage
            shared by several vehicles is the same object in each one's list.
        signals: what its stages hand each other.
        plant: its plant (for the stop conditions).
        divergence_limit: |y_L| [m] beyond which it stops, flagged diverged.
        owners: the objects whose code it runs (controller, plant, speed controller): the
            user's frames of an exception are looked for in their packages.
    """

    stages: Sequence[Stage]
    signals: Signals
    plant: Plant
    divergence_limit: float
    owners: tuple[Any, ...] = field(default_factory=tuple)

    def stopped(self, k: int, u: float) -> Outcome | None:
        """The outcome if the vehicle must stop after step ``k``, else None."""
        x, plant = self.signals.x, self.plant
        # The sum of the four states is finite exactly when each is, unless it overflows: then
        # the full check decides (a quarter of numpy's isfinite-and-all, per step).
        if not (math.isfinite(x[0] + x[1] + x[2] + x[3]) and math.isfinite(u)) and not (
            np.all(np.isfinite(x)) and np.isfinite(u)
        ):
            return Outcome(k + 1, True, f"non-finite value at step {k}")
        if abs(x[3]) > self.divergence_limit:
            return Outcome(k + 1, True, f"|y_L| > {self.divergence_limit} m at step {k}")
        if plant.failed:
            return Outcome(k + 1, True, str(plant.warning), failed=True)
        warning = plant.warning
        if warning is not None and "non-finite" in warning:
            return Outcome(k + 1, True, warning)
        return None


def run_stages(vehicles: Sequence[VehicleLoop], n_steps: int) -> list[Outcome]:
    """Run the vehicles' stages for ``n_steps`` control steps.

    Within a step every vehicle's sensor runs before any vehicle's uplink, and so on: a stage
    shared by the vehicles sees all of their packets of the step. A vehicle that stops
    (diverged, plant failure) leaves the loop; the others go on. A stage that raises
    :class:`StopRun` at step k ends the run of every vehicle there (k steps kept, the stop
    reason its message); any other exception ends it too, the raising vehicle's outcome
    carrying it (k + 1 steps kept, the step it raised in included).

    Args:
        vehicles: the vehicles, each with the same number of stages.
        n_steps: control steps to run.

    Returns:
        One :class:`Outcome` per vehicle, in order.
    """
    outcomes: list[Outcome | None] = [None] * len(vehicles)
    live = list(range(len(vehicles)))

    def calls() -> tuple[list[Callable[[int], None]], list[int]]:
        depth = len(vehicles[live[0]].stages)
        order, seen = [], set()
        for j in range(depth):
            for i in live:
                stage = vehicles[i].stages[j]
                if id(stage) not in seen:  # a shared stage runs once per step
                    seen.add(id(stage))
                    order.append((stage.step, i))
        return [c for c, _ in order], [i for _, i in order]

    steps, whose = calls()
    k = j = 0
    try:
        for k in range(n_steps):
            for j, stage_step in enumerate(steps):  # noqa: B007 (j names the raising stage)
                stage_step(k)
            ended = False
            for i in live:
                v = vehicles[i]
                outcome = v.stopped(k, v.signals.u)
                if outcome is not None:
                    outcomes[i], ended = outcome, True
            if ended:
                for i in [i for i in live if outcomes[i] is not None]:
                    for stage in {id(st): st for st in vehicles[i].stages}.values():
                        stage.vehicle_stopped(i, k)
                live = [i for i in live if outcomes[i] is None]
                if not live:
                    break
                steps, whose = calls()
    except StopRun as stop:
        for i in live:
            outcomes[i] = Outcome(k, stop_reason=str(stop), stopped_by=stop)
        live = []
    except Exception as exc:
        for i in live:
            outcomes[i] = Outcome(k + 1, True, f"error at step {k}")
        raising = getattr(steps[j], "__self__", None)
        culprit = getattr(raising, "raising", None)
        outcomes[whose[j] if culprit is None else culprit] = Outcome(
            k + 1, True, f"error at step {k}", error=exc
        )
        live = []
    for i in live:
        outcomes[i] = Outcome(n_steps)
    return [o for o in outcomes if o is not None]
