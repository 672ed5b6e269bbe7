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
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from controllers.base import TELEMETRY_NAME, Controller
from testbed.network.channel import Channel, ChannelConfig
from testbed.network.clock import ClockConfig
from testbed.plant.base import Plant
from testbed.plant.lateral_model import STATE_NAMES_4
from testbed.sim.speed import SpeedSetup

__all__ = ["DIVERGENCE_LIMIT", "RunLog", "assemble_frame", "run_closed_loop"]

DIVERGENCE_LIMIT = 5.0  # [m] |y_L| beyond this is a lost vehicle, not a tracking error


@dataclass(frozen=True)
class RunLog:
    """The record of one closed-loop run.

    Attributes:
        frame: one row per control step; columns ``step``, ``time`` [s], the true state
            ``beta, r, psi_L, y_L``, the measurement the controller used ``meas_*`` with its
            stamp ``meas_stamp`` and delay ``d_O`` [steps], the controller's prediction for
            the actuation instant ``pred_*``, the true delay ``d_O_true`` [steps] (``d_O`` is
            what the controller read from the stamp; they differ by the clock offset), the
            command ``u_cmd`` [rad], the applied command
            ``u_applied`` [rad] with its stamp ``cmd_stamp`` and delay ``d_I`` [steps], the
            step ``cmd_applied_step`` at which this step's command first reached the actuator
            (-1 if never; with ``apply = "arrival"`` the command at the period's first physics
            step, the packet log has the instants within the period), the road-wheel angle
            after the actuator ``steer`` [rad], the planned
            ``curvature`` [1/m], the world pose ``pos_x, pos_y`` [m], ``yaw`` [rad], and
            ``controller_us``, the wall time of the controller's step [µs]; then one column
            ``tel_<name>`` per name of the controller's ``telemetry_names`` (NaN where it
            published none).
        meta: scenario, controller, seed, diverged, divergence step, plant warning, …
        uplink: the uplink's packet log (see :meth:`testbed.network.channel.Channel.log`).
        downlink: the downlink's packet log.
    """

    frame: pd.DataFrame
    meta: dict[str, Any] = field(default_factory=dict)
    uplink: pd.DataFrame | None = None
    downlink: pd.DataFrame | None = None

    def to_pandas(self) -> pd.DataFrame:
        """The per-step frame, with ``meta`` in ``attrs``."""
        df = self.frame.copy()
        df.attrs.update(self.meta)
        return df

    @property
    def diverged(self) -> bool:
        """Whether the run stopped on divergence or a numerical failure."""
        return bool(self.meta.get("diverged", False))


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

    true = np.full((n_steps, 4), np.nan)
    meas = np.full((n_steps, 4), np.nan)
    pred = np.full((n_steps, 4), np.nan)
    pose = np.full((n_steps, 3), np.nan)
    ints = np.full((n_steps, 5), -1, dtype=np.int64)  # meas_stamp, d_O, cmd_stamp, d_I, d_O_true
    floats = np.full((n_steps, 4), np.nan)  # u_cmd, u_applied, steer, controller_us
    wall = time.perf_counter
    tel_names = tuple(controller.telemetry_names)
    bad = [t for t in tel_names if not TELEMETRY_NAME.match(str(t))]
    if bad or len(set(tel_names)) != len(tel_names):
        raise ValueError(f"telemetry_names: must be distinct identifiers, got {list(tel_names)}")
    tel = np.full((n_steps, len(tel_names)), np.nan)
    diverged = failed = False
    stop_reason = ""
    last = n_steps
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
        t0 = wall()
        if speed is None:
            u = controller.step(k, y, told)
        else:
            u, accel = lon.step(k, y, up.payload[stamp, 4:6] if stamp >= 0 else None, told)
        floats[k, 3] = (wall() - t0) * 1e6
        pred[k, idx] = controller.prediction
        if tel_names:
            published = controller.telemetry
            for j, name in enumerate(tel_names):
                tel[k, j] = published.get(name, np.nan)
        extra = floats[k, 3] * 1e-6 if measured else 0.0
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
        if stamp >= 0:
            meas[k] = up.payload[stamp, :4]
        d_true = k - stamp if stamp >= 0 else -1
        ints[k] = (stamp, k - told if stamp >= 0 else -1, cmd, k - cmd if cmd >= 0 else -1, d_true)
        floats[k, :3] = (u, u_applied, plant.steering_applied)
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

    telemetry = {name: tel[:, j] for j, name in enumerate(tel_names)}
    frame = assemble_frame(true, meas, pred, pose, ints, floats, curvature, dt, last, telemetry)
    if speed is not None:
        for name, column in lon.columns(last).items():
            frame[name] = column
    info = {
        "controller": controller.name,
        "seed": int(seed),
        "dt": float(dt),
        "n_steps_planned": int(n_steps),
        "n_steps": int(last),
        "diverged": diverged,
        "stop_reason": stop_reason,
        "plant_warning": plant.warning or "",
        "plant_failed": failed,
        "state_indices": [int(i) for i in idx],
    }
    info.update(meta or {})
    return RunLog(frame, info, up.log(), down.log())


def assemble_frame(
    true: np.ndarray,
    meas: np.ndarray,
    pred: np.ndarray,
    pose: np.ndarray,
    ints: np.ndarray,
    floats: np.ndarray,
    curvature: np.ndarray,
    dt: float,
    last: int,
    telemetry: dict[str, np.ndarray] | None = None,
) -> pd.DataFrame:
    """The RunLog frame from the loop's per-step arrays (the first ``last`` rows).

    Args:
        true: (n, 4) true state [β, r, ψ_L, y_L].
        meas: (n, 4) the measurement the controller used.
        pred: (n, 4) the controller's prediction for the actuation instant.
        pose: (n, 3) world pose x [m], y [m], yaw [rad].
        ints: (n, 4) meas_stamp, d_O, cmd_stamp, d_I [steps] (-1: none), optionally a fifth
            column d_O_true (differs from d_O under a clock offset).
        floats: (n, 4) u_cmd [rad], u_applied [rad], steer [rad], controller_us [µs].
        curvature: (n,) the planned curvature [1/m].
        dt: control period [s].
        last: number of steps run.
        telemetry: the controller's telemetry, name → (n,) values (NaN where none), as
            columns ``tel_<name>``.
    """
    # The first step at which each command was applied (a delay-line read can return to an
    # older command later: only its first application counts).
    cmd_applied_step = np.full(len(true), -1, dtype=np.int64)
    stamps = ints[:last, 2]
    applied = np.flatnonzero(stamps >= 0)
    first_stamps, first_index = np.unique(stamps[applied], return_index=True)
    cmd_applied_step[first_stamps] = applied[first_index]
    columns: dict[str, np.ndarray] = {
        "step": np.arange(last),
        "time": np.arange(last) * dt,
    }
    for j, name in enumerate(STATE_NAMES_4):
        columns[name] = true[:last, j]
    for j, name in enumerate(STATE_NAMES_4):
        columns[f"meas_{name}"] = meas[:last, j]
    columns["meas_stamp"] = ints[:last, 0]
    columns["d_O"] = ints[:last, 1]
    # Without a clock offset (or a fifth column) the controller's d^O is the true one.
    columns["d_O_true"] = ints[:last, 4] if ints.shape[1] > 4 else ints[:last, 1]
    for j, name in enumerate(STATE_NAMES_4):
        columns[f"pred_{name}"] = pred[:last, j]
    columns["u_cmd"] = floats[:last, 0]
    columns["u_applied"] = floats[:last, 1]
    columns["cmd_stamp"] = ints[:last, 2]
    columns["d_I"] = ints[:last, 3]
    columns["cmd_applied_step"] = cmd_applied_step[:last]
    columns["steer"] = floats[:last, 2]
    columns["curvature"] = curvature[:last]
    columns["pos_x"] = pose[:last, 0]
    columns["pos_y"] = pose[:last, 1]
    columns["yaw"] = pose[:last, 2]
    columns["controller_us"] = floats[:last, 3]
    for name, values in (telemetry or {}).items():
        columns[f"tel_{name}"] = values[:last]
    return pd.DataFrame(columns)
