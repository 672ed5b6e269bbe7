"""The closed loop: the one place where plant, channels and controller meet.

One control cycle k (docs/architecture.md §2):

1. the sensor samples the plant at t_k, adds noise, stamps the packet with k → uplink;
2. the uplink delivers what arrives at k; the controller holds the freshest packet;
3. the controller computes u(k) from it (d_k^O = k − stamp is known) and stamps it with k;
4. the downlink delivers what arrives at k; the actuator applies the freshest command it holds
   (zero-order hold, 0 before the first), so d_k^I = k − stamp(applied);
5. the plant integrates one control period with the applied command.

The loop knows nothing of which controller it runs. A run stops early when the lateral offset
exceeds the divergence limit or a state turns non-finite; that is recorded, never raised.

With a :class:`~testbed.sim.speed.SpeedSetup` the speed follows a plan (docs/speed.md): the sensor
packet also carries the measured [v, a_x], the curvature preview is taken along the planned
distance, the lateral command fades out at low measured speed, and either the plant's speed
hold follows the planned speed on board or a cloud speed controller's acceleration demand
travels with the steering command in the same downlink packet.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from controllers.base import Controller
from testbed.network.channel import Channel, ChannelConfig
from testbed.network.clock import ClockConfig
from testbed.plant.base import Plant
from testbed.sim.failure import RunError, check_command, failure_message, failure_report
from testbed.sim.recorder import Recorder, RunLog
from testbed.sim.speed import SpeedSetup

__all__ = ["DIVERGENCE_LIMIT", "RunError", "RunLog", "run_closed_loop"]

DIVERGENCE_LIMIT = 5.0  # [m] |y_L| beyond this is a lost vehicle, not a tracking error


# A controller that overflows (long delays, absurd gains) is detected below as a non-finite
# command and recorded; numpy's RuntimeWarnings on the way there are noise on the terminal.
@np.errstate(all="ignore")
def run_closed_loop(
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
) -> RunLog:
    """Run the closed loop for ``n_steps`` control steps.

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

    Returns:
        The run's :class:`RunLog`.
    """
    if n_steps <= 0:
        raise ValueError(f"n_steps: must be > 0, got {n_steps}")
    noise_ss, up_ss, down_ss = np.random.SeedSequence(seed).spawn(3)
    plant.reset(int(noise_ss.generate_state(1)[0]))
    dt = plant.dt
    profiled = speed is not None
    up = Channel(
        uplink, n_steps, np.random.default_rng(up_ss), payload_size=6 if profiled else 4, dt=dt
    )
    by_arrival = downlink.apply == "arrival"
    substeps = 1
    if by_arrival:
        if not hasattr(plant, "step_commands"):
            raise ValueError(
                "downlink.apply: 'arrival' needs a plant with physics steps (the MuJoCo plant)"
            )
        if profiled:
            raise ValueError("downlink.apply: 'arrival' is not available with a speed profile")
        substeps = int(plant.substeps)  # type: ignore[attr-defined]
    down = Channel(
        downlink, n_steps, np.random.default_rng(down_ss), payload_size=2 if profiled else 1,
        dt=dt, substeps=substeps,
    )  # fmt: skip
    measured = downlink.compute == "measured"
    clock = clock if clock is not None and clock.active else None
    idx = np.array(
        state_indices if state_indices is not None else range(4 - controller.n_states, 4)
    )
    if speed is None:
        stations = plant.station() + plant.speed * dt * np.arange(n_steps)
    else:
        speed.check(n_steps, dt)
        stations = plant.station() + speed.plan.s[:n_steps]
    curvature = np.asarray(plant.path.curvature_at(stations), dtype=float)
    controller.reset(n_steps, curvature)
    if speed is not None:
        lon = speed.start(controller, n_steps, plant)
    applied_inputs = np.zeros(n_steps)
    if controller.needs_oracle:
        controller.attach_oracle(applied_inputs)
    rec = Recorder(
        n_steps,
        dt,
        curvature,
        controller.telemetry_names,
        None if speed is None else (lon.v_ref, lon.a_ref),
    )
    if speed is not None:
        lon.record(rec)
    # The recorder's columns as locals: one store per value and step.
    true, meas, pred, pose, tel = rec.true, rec.meas, rec.pred, rec.pose, rec.tel
    meas_stamp, d_o, d_o_true, cmd_stamp, d_i = (
        rec.meas_stamp, rec.d_O, rec.d_O_true, rec.cmd_stamp, rec.d_I,
    )  # fmt: skip
    u_cmd, u_applied_col, steer, controller_us = (
        rec.u_cmd, rec.u_applied, rec.steer, rec.controller_us,
    )  # fmt: skip
    tel_names = rec.telemetry_names
    wall = time.perf_counter
    diverged = failed = False
    stop_reason = ""
    last = n_steps
    k = 0
    try:
        for k in range(n_steps):
            x = plant.state()
            true[k] = x
            pose[k] = plant.pose()
            if speed is None:
                up.send(k, plant.measure())
            else:
                up.send(k, np.concatenate([plant.measure(), plant.measure_longitudinal()]))
            stamp = up.deliver(k)
            y = up.payload[stamp, idx] if stamp >= 0 else np.zeros(len(idx))
            told = stamp
            if clock is not None and stamp >= 0:
                # The stamp is in the vehicle's clock: the cloud reads the age off its own.
                told = min(k, max(0, stamp - clock.steps_ahead(stamp * dt, dt)))
            if stamp >= 0:
                meas[k] = up.payload[stamp, :4]
                meas_stamp[k], d_o[k], d_o_true[k] = stamp, k - told, k - stamp
            t0 = wall()
            if speed is None:
                u = controller.step(k, y, told)
                if not isinstance(u, float):
                    u = check_command(u, controller, k)
            else:
                u, accel = lon.step(k, y, up.payload[stamp, 4:6] if stamp >= 0 else None, told)
            us = (wall() - t0) * 1e6
            controller_us[k] = us
            u_cmd[k] = u
            pred[k, idx] = controller.prediction
            if tel_names:
                published = controller.telemetry
                for j, name in enumerate(tel_names):
                    tel[k, j] = published.get(name, np.nan)
            extra = us * 1e-6 if measured else 0.0
            down.send(k, u if speed is None else (u, accel), extra)
            if by_arrival:
                held = down.deliver_period(k)
                commands = np.where(held >= 0, down.payload[np.maximum(held, 0), 0], 0.0)
                cmd = int(held[0])
                u_applied = float(commands[0])
                applied_inputs[k] = u_applied
                plant.step_commands(commands)  # type: ignore[attr-defined]
            else:
                cmd = down.deliver(k)
                u_applied = float(down.payload[cmd, 0]) if cmd >= 0 else 0.0
                applied_inputs[k] = u_applied
                if speed is None:
                    plant.step(u_applied)
                else:
                    a_applied = float(down.payload[cmd, 1]) if cmd >= 0 else 0.0
                    lon.actuate(plant, k, u_applied, a_applied, accel)
            if cmd >= 0:
                cmd_stamp[k], d_i[k] = cmd, k - cmd
            u_applied_col[k] = u_applied
            steer[k] = plant.steering_applied
            if not (np.all(np.isfinite(x)) and np.isfinite(u)):
                diverged, stop_reason, last = True, f"non-finite value at step {k}", k + 1
                break
            if abs(x[3]) > divergence_limit:
                diverged, last = True, k + 1
                stop_reason = f"|y_L| > {divergence_limit} m at step {k}"
                break
            if plant.failed:
                diverged, stop_reason, last, failed = True, str(plant.warning), k + 1, True
                break
            if plant.warning is not None and "non-finite" in plant.warning:
                diverged, stop_reason, last = True, plant.warning, k + 1
                break
    except Exception as exc:
        owners = (controller, plant, None if speed is None else speed.controller)
        message, where = failure_message(exc, k, owners)
        info = _info(
            controller, seed, dt, n_steps, k + 1, True, f"error at step {k}", plant, idx, meta
        )
        info.update(error=message, error_step=k)
        context = f"{info['controller']}, seed {seed}: failed at step {k} of {n_steps}"
        report = failure_report(message, exc, context)
        log = RunLog(rec.frame(k + 1), info, up.log(), down.log(), report)
        raise RunError(message, log, k, where) from exc

    info = _info(controller, seed, dt, n_steps, last, diverged, stop_reason, plant, idx, meta)
    info["plant_failed"] = failed
    return RunLog(rec.frame(last), info, up.log(), down.log())


def _info(
    controller: Controller,
    seed: int,
    dt: float,
    n_steps: int,
    last: int,
    diverged: bool,
    stop_reason: str,
    plant: Plant,
    idx: np.ndarray,
    meta: dict[str, Any] | None,
) -> dict[str, Any]:
    """The RunLog's metadata."""
    info = {
        "controller": controller.name,
        "seed": int(seed),
        "dt": float(dt),
        "n_steps_planned": int(n_steps),
        "n_steps": int(last),
        "diverged": diverged,
        "stop_reason": stop_reason,
        "plant_warning": plant.warning or "",
        "plant_failed": False,
        "state_indices": [int(i) for i in idx],
    }
    info.update(meta or {})
    return info
