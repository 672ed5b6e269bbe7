"""The closed loop: the one place where plant, channels and controller meet.

One control cycle k (docs/architecture.md §2):

1. the sensor samples the plant at t_k, adds noise, stamps the packet with k → uplink;
2. the uplink delivers what arrives at k; the controller holds the freshest packet;
3. the controller computes u(k) from it (d_k^O = k − stamp is known) and stamps it with k;
4. the downlink delivers what arrives at k; the actuator applies the freshest command it holds
   (zero-order hold, 0 before the first), so d_k^I = k − stamp(applied);
5. the plant integrates one control period with the applied command.

The stages are :mod:`testbed.sim.stages`; this module builds them for a vehicle
(:func:`build_vehicle`) and runs one or several vehicles (:func:`run_closed_loop`,
:func:`run_vehicles`). The loop knows nothing of which controller it runs. A run stops early
when the lateral offset exceeds the divergence limit or a state turns non-finite; that is
recorded, never raised.

With a :class:`~testbed.sim.speed.SpeedSetup` the speed follows a plan (docs/speed.md): the sensor
packet also carries the measured [v, a_x], the curvature preview is taken along the planned
distance, the lateral command fades out at low measured speed, and either the plant's speed
hold follows the planned speed on board or a cloud speed controller's acceleration demand
travels with the steering command in the same downlink packet.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from controllers.base import Controller
from testbed.network.channel import Channel, ChannelConfig
from testbed.network.clock import ClockConfig
from testbed.plant.base import Plant
from testbed.sim.failure import RunError, failure_message, failure_report
from testbed.sim.recorder import Recorder, RunLog
from testbed.sim.speed import SpeedSetup
from testbed.sim.stages import (
    Actuator,
    Cloud,
    Downlink,
    PlantStep,
    Sensor,
    Signals,
    SpeedCloud,
    Uplink,
    VehicleLoop,
    run_stages,
)

__all__ = [
    "DIVERGENCE_LIMIT",
    "LoopVehicle",
    "RunError",
    "RunLog",
    "build_vehicle",
    "run_closed_loop",
    "run_vehicles",
]

DIVERGENCE_LIMIT = 5.0  # [m] |y_L| beyond this is a lost vehicle, not a tracking error


@dataclass
class LoopVehicle:
    """One vehicle made ready for the loop: its stages and what its log is made of.

    Attributes:
        loop: its stages, signals and stop conditions.
        controller: its lateral controller.
        plant: its plant.
        recorder: its timeseries.
        uplink: its sensor → cloud channel.
        downlink: its cloud → actuator channel.
        seen: which of [β, r, ψ_L, y_L] the controller sees.
        seed: the seed its noise and channels draw from.
        meta: extra metadata for its log.
    """

    loop: VehicleLoop
    controller: Controller
    plant: Plant
    recorder: Recorder
    uplink: Channel
    downlink: Channel
    seen: np.ndarray
    seed: int
    meta: dict[str, Any]


def build_vehicle(
    plant: Plant,
    controller: Controller,
    uplink: ChannelConfig,
    downlink: ChannelConfig,
    n_steps: int,
    seed: int = 0,
    divergence_limit: float = DIVERGENCE_LIMIT,
    state_indices: tuple[int, ...] | None = None,
    meta: dict[str, Any] | None = None,
    speed: SpeedSetup | None = None,
    clock: ClockConfig | None = None,
    channel_types: tuple[Callable[..., Any], Callable[..., Any]] = (Channel, Channel),
) -> LoopVehicle:
    """One vehicle's stages for ``n_steps`` control steps.

    Resets the plant and the controller, draws the channels' delays from the seed's streams.

    Args:
        plant: the plant (linear or MuJoCo).
        controller: any controller; one that ``needs_oracle`` is handed the applied inputs.
        uplink: sensor → cloud channel (output delay).
        downlink: cloud → actuator channel (input delay).
        n_steps: number of control steps.
        seed: the run's seed; sensor noise and both channels draw from streams spawned from it.
        divergence_limit: |y_L| [m] beyond which the run stops and is flagged diverged.
        state_indices: which of [β, r, ψ_L, y_L] the controller sees (default: the last
            ``controller.n_states``).
        meta: extra metadata to keep with the log.
        speed: the speed plan and its control; None for the plant's constant speed.
        clock: offset and drift of the cloud's clock against the vehicle's (none by default).
        channel_types: what makes the uplink and the downlink (a fleet's shared cell gives its
            own, :class:`testbed.sim.fleet_stages.CellChannel`, drawing what a
            :class:`Channel` draws).
    """
    if n_steps <= 0:
        raise ValueError(f"n_steps: must be > 0, got {n_steps}")
    noise_ss, up_ss, down_ss = np.random.SeedSequence(seed).spawn(3)
    plant.reset(int(noise_ss.generate_state(1)[0]))
    dt = plant.dt
    profiled = speed is not None
    make_up, make_down = channel_types
    up = make_up(
        uplink, n_steps, np.random.default_rng(up_ss), payload_size=6 if profiled else 4, dt=dt
    )
    by_arrival = downlink.apply == "arrival"
    if by_arrival and profiled:
        raise ValueError("downlink.apply: 'arrival' is not available with a speed profile")
    down = make_down(
        downlink, n_steps, np.random.default_rng(down_ss), payload_size=2 if profiled else 1,
        dt=dt, substeps=plant.substeps if by_arrival else 1,
    )  # fmt: skip
    seen = np.array(
        state_indices if state_indices is not None else range(4 - controller.n_states, 4)
    )
    if speed is None:
        stations = plant.station() + plant.speed * dt * np.arange(n_steps)
    else:
        speed.check(n_steps, dt)
        stations = plant.station() + speed.plan.s[:n_steps]
    curvature = np.asarray(plant.path.curvature_at(stations), dtype=float)
    controller.reset(n_steps, curvature)
    lon = speed.start(controller, n_steps, plant) if speed is not None else None
    applied = np.zeros(n_steps)
    if controller.needs_oracle:
        controller.attach_oracle(applied)
    speed_columns = None if lon is None else (lon.v_ref, lon.a_ref)
    rec = Recorder(n_steps, dt, curvature, controller.telemetry_names, speed_columns)
    if lon is not None:
        lon.record(rec)
    s = Signals(len(seen))
    measured = downlink.compute == "measured"
    cloud = (
        Cloud(controller, s, rec, seen, measured)
        if lon is None
        else SpeedCloud(lon, controller, s, rec, seen, measured)
    )
    stages = (
        Sensor(plant, s, rec, longitudinal=profiled),
        Uplink(up, s, rec, seen, dt, clock, longitudinal=profiled),
        cloud,
        Downlink(down, s, by_arrival, with_accel=profiled),
        Actuator(down, s, rec, applied, by_arrival, with_accel=profiled),
        PlantStep(plant, s, rec, by_arrival, lon),
    )
    owners = (controller, plant, None if speed is None else speed.controller)
    loop = VehicleLoop(stages, s, plant, divergence_limit, owners)
    return LoopVehicle(loop, controller, plant, rec, up, down, seen, int(seed), dict(meta or {}))


# A controller that overflows (long delays, absurd gains) is detected below as a non-finite
# command and recorded; numpy's RuntimeWarnings on the way there are noise on the terminal.
@np.errstate(all="ignore")
def run_vehicles(vehicles: list[LoopVehicle], n_steps: int) -> list[RunLog]:
    """Run the vehicles through one loop for ``n_steps`` control steps; one log each.

    Vehicles with channels of their own run as each would alone: the same timeseries, bit for
    bit.

    Raises:
        RunError: a stage raised; it carries the raising vehicle's partial log (steps 0 … k,
            status error, the user's file and line).
    """
    outcomes = run_stages([v.loop for v in vehicles], n_steps)
    logs = []
    for v, outcome in zip(vehicles, outcomes, strict=True):
        info = _info(v, n_steps, outcome.last, outcome.diverged, outcome.stop_reason)
        info["plant_failed"] = outcome.failed
        exc = outcome.error
        if exc is None:
            logs.append(
                RunLog(v.recorder.frame(outcome.last), info, v.uplink.log(), v.downlink.log())
            )
            continue
        k = outcome.last - 1
        message, where = failure_message(exc, k, v.loop.owners)
        info.update(error=message, error_step=k, plant_failed=False)
        context = f"{info['controller']}, seed {v.seed}: failed at step {k} of {n_steps}"
        report = failure_report(message, exc, context)
        log = RunLog(v.recorder.frame(k + 1), info, v.uplink.log(), v.downlink.log(), report)
        raise RunError(message, log, k, where) from exc
    return logs


def run_closed_loop(
    plant: Plant,
    controller: Controller,
    uplink: ChannelConfig,
    downlink: ChannelConfig,
    n_steps: int,
    **options: Any,
) -> RunLog:
    """Run the closed loop of one vehicle for ``n_steps`` control steps.

    Args:
        plant: the plant (linear or MuJoCo).
        controller: any controller; one that ``needs_oracle`` is handed the applied inputs.
        uplink: sensor → cloud channel (output delay).
        downlink: cloud → actuator channel (input delay).
        n_steps: number of control steps.
        **options: ``seed``, ``divergence_limit``, ``state_indices``, ``meta``, ``speed``,
            ``clock``, as :func:`build_vehicle` takes them.

    Returns:
        The run's :class:`RunLog`.

    Raises:
        RunError: the controller, the plant or a stage raised at step k; the error carries
            the log of steps 0 … k.
    """
    vehicle = build_vehicle(plant, controller, uplink, downlink, n_steps, **options)
    return run_vehicles([vehicle], n_steps)[0]


def _info(
    v: LoopVehicle, n_steps: int, last: int, diverged: bool, stop_reason: str
) -> dict[str, Any]:
    """A vehicle's RunLog metadata."""
    info = {
        "controller": v.controller.name,
        "seed": v.seed,
        "dt": float(v.plant.dt),
        "n_steps_planned": int(n_steps),
        "n_steps": int(last),
        "diverged": diverged,
        "stop_reason": stop_reason,
        "plant_warning": v.plant.warning or "",
        "plant_failed": False,
        "state_indices": [int(i) for i in v.seen],
    }
    info.update(v.meta)
    return info
