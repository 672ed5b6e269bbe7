"""The vehicle in real time, talking to a cloud controller in another process over UDP.

The plant, the emulated channels and the actuator, paced to the wall clock
(``docs/realtime.md``).

One control cycle k, starting at the wall-clock tick t_k = t_0 + k T_c / S (S = speedup):

1. the sensor samples the plant, the emulated uplink (the scenario's, with the run's seed)
   delivers the freshest sample, and the vehicle sends it as MEASUREMENT k;
2. the vehicle waits for COMMAND k up to budget · T_c / S after sending the measurement,
   receiving (and checking) every datagram that arrives; a command that misses its own
   cycle is taken at the cycle it arrives in;
3. the freshest command the vehicle holds enters the emulated downlink at k; the actuator
   applies what that delivers (zero-order hold, 0 before the first);
4. the watchdog: after ``watchdog_periods`` cycles without a valid command the link is lost:
   the steering demand, held until then, returns to straight at ``fallback_rate``; after
   ``give_up_periods`` more without one the run ends, marked failed;
5. the plant integrates one control period; the vehicle sleeps until t_{k+1}.

When every command makes its own cycle, the cloud's controller sees exactly what it sees in
the simulated loop (:mod:`testbed.sim.loop`), the same emulated delays and the same sensor
noise, so the run repeats the simulated one; each miss adds one step to that command's delay.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from testbed.config import Scenario
from testbed.network.channel import Channel
from testbed.network.udp import protocol as P
from testbed.network.udp.endpoint import REJECT_REASONS, VehicleEndpoint
from testbed.sim import build
from testbed.sim.recorder import Recorder, RunLog
from testbed.sim.stages import (
    Downlink,
    Outcome,
    PlantStep,
    Sensor,
    Signals,
    Stage,
    StopRun,
    Uplink,
    VehicleLoop,
    WatchdogActuator,
    run_stages,
)

__all__ = ["RealtimeConfig", "RealtimeRun", "check_realtime_scenario", "run_vehicle"]

# A run whose ticks started more than a period late more often than this share of its steps
# (and more than once) is marked late: a stray preemption is not, a flood that stalls it is.
_LATE_SHARE = 0.05


def check_realtime_scenario(scenario: Scenario) -> None:
    """:class:`BadInput` for a scenario the real-time transport cannot run yet."""
    from testbed.errors import BadInput

    if scenario.profiled:
        raise BadInput(
            f"{scenario.name}: [speed]: a speed profile cannot run over UDP yet (the packet "
            "format has the fields, the vehicle and cloud do not use them); run it with "
            "--transport sim"
        )
    down = scenario.network.downlink
    if getattr(down, "apply", "tick") != "tick":
        raise BadInput(
            f"{scenario.name}: network.downlink.apply: only 'tick' over UDP (the vehicle "
            f"applies commands at its control ticks), got {down.apply!r}"
        )
    if getattr(down, "compute", None) == "measured":
        raise BadInput(
            f"{scenario.name}: network.downlink.compute: 'measured' is for the simulated loop; "
            "over UDP the controller's real computing time is already on the path"
        )


@dataclass(frozen=True)
class RealtimeConfig:
    """How the vehicle keeps time and what it does without commands.

    Attributes:
        speedup: S, how many times faster than real time (1: real time).
        budget: the fraction of a period the vehicle waits for its cycle's command, (0, 0.9].
        watchdog_periods: cycles without a valid command after which the link is lost.
        fallback_rate: the rate at which the steering demand returns to straight once the
            link is lost [rad/s of simulated time].
        give_up_periods: cycles of lost link after which the run ends (marked failed).
        connect_timeout: how long the vehicle waits for the cloud's HELLO and READY [s].
        rt_priority: 1..99 to run the paced cycles under SCHED_FIFO at that priority (needs
            root or CAP_SYS_NICE; refused → default scheduling, said in the metrics), 0 for the
            default scheduler. On a loaded machine it is what keeps the ticks on time.
    """

    speedup: float = 1.0
    budget: float = 0.5
    watchdog_periods: int = 10
    fallback_rate: float = 0.1
    give_up_periods: int = 40
    connect_timeout: float = 60.0
    rt_priority: int = 0

    def __post_init__(self) -> None:
        from testbed.errors import BadInput

        if not (np.isfinite(self.speedup) and 0.01 <= self.speedup <= 1000):
            raise BadInput(f"--speedup: must be in [0.01, 1000], got {self.speedup}")
        if not (0.0 < self.budget <= 0.9):
            raise BadInput(f"--budget: must be in (0, 0.9] of a period, got {self.budget}")
        # Named by the options that set them (cli/options.py add_realtime).
        for name, flag in (("watchdog_periods", "--watchdog"), ("give_up_periods", "--give-up")):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise BadInput(f"{flag}: must be an integer >= 1 [periods], got {value}")
        if not (np.isfinite(self.fallback_rate) and self.fallback_rate > 0):
            raise BadInput(f"--fallback-rate: must be > 0 rad/s, got {self.fallback_rate}")
        if isinstance(self.rt_priority, bool) or self.rt_priority not in range(100):
            raise BadInput(f"--rt-priority: must be an integer in 0..99, got {self.rt_priority}")
        if not self.connect_timeout > 0:
            raise BadInput(f"--connect-timeout: must be > 0 s, got {self.connect_timeout}")


@dataclass(frozen=True)
class RealtimeRun:
    """What the vehicle measured.

    Attributes:
        runlog: the run's log, in the same shape as the simulated loop's.
        transport: one row per step: ``step``, ``late_ms`` (the tick's start after its
            schedule), the measurement's ``sent_ns``, the command's ``recv_ns`` (vehicle
            clock), ``cloud_recv_ns``, ``cloud_send_ns`` (cloud clock), ``up_ms``, ``down_ms``,
            ``rtt_ms``, ``cloud_ms``, ``lag_steps`` (the cycles the command k arrived after
            its own, -1 never).
        metrics: the transport's metrics (see :func:`transport_metrics`).
        status: ``ok``; ``late`` (it ran, but more than 5 % of its ticks, and more than one,
            started more than a period after their schedule, ``ticks_late``); ``failed``
            (loss of link, interrupted, no cloud); ``error`` (the cloud said its controller
            failed, ``error``).
    """

    runlog: RunLog
    transport: pd.DataFrame
    metrics: dict[str, Any]
    status: str


class _Session:
    """What the stages of one real-time run share: the link, the clock, how the run ends."""

    def __init__(self, endpoint: VehicleEndpoint, n: int, period_ns: int, budget_ns: int):
        self.endpoint, self.period_ns, self.budget_ns = endpoint, period_ns, budget_ns
        self.late_ns = np.zeros(n, dtype=np.int64)
        self.sent_ns = np.zeros(n, dtype=np.int64)
        self.t0 = 0
        self.info: dict[str, Any] = {"stop_reason": "", "diverged": False}
        self.end_reason = P.EndReason.ENDED_EARLY


class _Pacer(Stage):
    """Waits for the tick of step k; ends the run when asked to or when the cloud failed."""

    def __init__(self, session: _Session, stop: Callable[[], str]) -> None:
        self.session, self.stop = session, stop
        self.clock = time.monotonic_ns

    def step(self, k: int) -> None:
        """Wait for t_k = t_0 + k T_c / S."""
        session, clock = self.session, self.clock
        endpoint = session.endpoint
        tick = session.t0 + k * session.period_ns
        endpoint.poll(tick * 1e-9)
        while clock() < tick:  # select() may return a few µs early
            pass
        session.late_ns[k] = clock() - tick
        reason = self.stop()
        if reason:
            raise StopRun(reason, ("failed", P.EndReason.ENDED_EARLY))
        if endpoint.fault is not None:
            fault = endpoint.fault
            session.info["error"] = fault.error
            reason = f"the cloud's controller failed at step {fault.step}"
            raise StopRun(reason, ("error", P.EndReason.CLOUD_FAULT))


class _UdpCloud(Stage):
    """The cloud stage of a real-time run: the measurement out over UDP, the command back.

    The vehicle sends MEASUREMENT k and waits for COMMAND k up to the budget; the freshest
    command it holds (perhaps an earlier step's) is what enters the emulated downlink at k.
    """

    def __init__(self, session: _Session, plant: Any, signals: Signals, preview: np.ndarray):
        self.session, self.plant, self.s, self.preview = session, plant, signals, preview
        self.clock = time.monotonic_ns

    def step(self, k: int) -> None:
        """Send the measurement delivered at k, take the freshest command back."""
        session, s, plant = self.session, self.s, self.plant
        endpoint = session.endpoint
        endpoint.step = k
        session.sent_ns[k] = sent = self.clock()
        endpoint.send(
            P.encode_measurement(
                endpoint.session, k, int(sent), s.stamp, s.y, float(plant.speed),
                float("nan"), float(plant.station()), self.preview[k : k + P.PREVIEW_LEN],
                endpoint.sealer,
            )
        )  # fmt: skip
        endpoint.poll((sent + session.budget_ns) * 1e-9, want=k)
        ledger = endpoint.ledger
        f = ledger.freshest
        s.u, s.u_step = (float(ledger.steer[f]), f) if f >= 0 else (0.0, -1)
        endpoint.cycle = k + 1  # what arrives from now on enters the downlink next cycle
        heard = ledger.last_rx_cycle
        s.silent = k - heard if heard >= 0 else k + 1


@dataclass
class _RealtimeVehicle(VehicleLoop):
    """The vehicle's stop conditions over UDP: the cloud's verdict on a NaN command first."""

    session: _Session | None = None

    def stopped(self, k: int, u: float) -> Outcome | None:
        """The outcome if the run must stop after step ``k``."""
        session = self.session
        assert session is not None
        session.end_reason = P.EndReason.DIVERGED
        step = session.endpoint.no_command_step
        if step >= 0:
            # The controller's verdict, as the simulated loop gives it for a NaN command.
            session.end_reason = P.EndReason.NO_FINITE_COMMAND
            return Outcome(k + 1, True, f"non-finite value at step {step}")
        # The command may be NaN only through the flag above: check the state and the plant.
        return super().stopped(k, 0.0)


def run_vehicle(
    scenario: Scenario,
    seed: int,
    endpoint: VehicleEndpoint,
    config: RealtimeConfig,
    stop: Callable[[], str] = lambda: "",
    plant: Any = None,
) -> RealtimeRun:
    """Run the vehicle side of one real-time run.

    The stages are the simulated loop's (:mod:`testbed.sim.stages`: sensor, emulated uplink,
    emulated downlink, plant) with the cloud stage replaced by the UDP link, a pacer in front
    and the watchdog's actuator.

    Args:
        scenario: the scenario (plant, emulated channels, duration).
        seed: the run's seed (sensor noise and emulated channels, as in the simulated loop).
        endpoint: the bound socket.
        config: pacing and watchdog.
        stop: polled every cycle; a non-empty text (e.g. ``"interrupted (SIGTERM)"``) ends the
            run, marked failed, with that reason.
        plant: a plant already built from the scenario (built here when None).
    """
    check_realtime_scenario(scenario)
    n = scenario.n_steps
    dt = scenario.network.control_period
    plant = plant if plant is not None else build.plant(scenario)
    noise_ss, up_ss, down_ss = np.random.SeedSequence(seed).spawn(3)
    plant.reset(int(noise_ss.generate_state(1)[0]))
    up = Channel(scenario.network.uplink, n, np.random.default_rng(up_ss), payload_size=4, dt=dt)
    down = Channel(
        scenario.network.downlink, n, np.random.default_rng(down_ss), payload_size=2, dt=dt
    )
    station0 = plant.station()
    curvature = np.asarray(plant.path.curvature_at(station0 + plant.speed * dt * np.arange(n)))
    preview = np.concatenate([curvature, np.full(P.PREVIEW_LEN, curvature[-1])])
    welcome = P.Welcome(n, P.PREVIEW_LEN, dt, float(plant.speed), float(station0), config.speedup)
    period_ns = round(dt / config.speedup * 1e9)
    session = _Session(endpoint, n, period_ns, int(period_ns * config.budget))
    info = session.info

    rec = Recorder(n, dt, curvature)
    status = "ok"
    last = 0
    if not endpoint.handshake(welcome, config.connect_timeout, lambda: bool(stop())):
        reason = stop() or f"no cloud controller within {config.connect_timeout:g} s"
        if not stop() and (
            endpoint.rejected["wrong_version"] or endpoint.rejected["unauthenticated"]
        ):
            reason += (
                "; datagrams of another protocol version or key came (a key on one side only, "
                "or not the same key?)"
            )
        info["stop_reason"], status = reason, "failed"
    else:
        s = Signals(4)
        ledger = endpoint.ledger
        actuator = WatchdogActuator(
            down, s, rec, config.watchdog_periods, config.give_up_periods,
            config.fallback_rate * dt, lambda: ledger.last_rx_cycle,
        )  # fmt: skip
        stages = (
            _Pacer(session, stop),
            Sensor(plant, s, rec),
            Uplink(up, s, rec, np.arange(4), dt),
            _UdpCloud(session, plant, s, preview),
            Downlink(down, s, with_step=True),
            actuator,
            PlantStep(plant, s, rec),
        )
        vehicle = _RealtimeVehicle(stages, s, plant, scenario.divergence_limit, session=session)
        clock = time.monotonic_ns
        session.t0 = t0 = clock() + period_ns  # one period of lead-in after READY
        restore = _raise_priority(config.rt_priority, info)
        cpu0 = time.process_time()
        (outcome,) = run_stages([vehicle], n)
        last = outcome.last
        info["stop_reason"] = outcome.stop_reason
        info["diverged"] = outcome.diverged
        if outcome.failed:
            info["plant_failed"] = True
        if outcome.error is not None:
            restore()
            raise outcome.error
        if outcome.stopped_by is not None:
            # The pacer's stops say how the run ends; the watchdog's is a lost link.
            tag = outcome.stopped_by.tag or ("failed", P.EndReason.LINK_LOST)
            status, session.end_reason = tag
        wall = (clock() - t0) * 1e-9
        if wall > 0 and last > 0:
            info["vehicle_cpu_percent"] = 100.0 * (time.process_time() - cpu0) / wall
        restore()
        end_reason = session.end_reason
        # Commands still in flight for the last steps are taken before the end is announced.
        endpoint.poll(time.monotonic() + 2 * period_ns * 1e-9)
        lost_at = actuator.lost_at
        if lost_at >= 0 and status == "ok":
            status = "failed"
            info["stop_reason"] = info["stop_reason"] or f"loss of link at step {lost_at}"
            if last == n:
                end_reason = P.EndReason.LINK_LOST
        if last == n and status == "ok" and not info["diverged"]:
            end_reason = P.EndReason.COMPLETED
        end = P.encode_end(endpoint.session, last, end_reason, info["stop_reason"], endpoint.sealer)
        for _ in range(3):
            endpoint.send(end)
        info.update(link_lost=lost_at >= 0, link_lost_step=lost_at, link_losses=actuator.losses)
        info["end_reason"] = P.END_REASONS[int(end_reason)]
        late_limit = period_ns
        info["ticks_late"] = int(np.sum(session.late_ns[:last] > late_limit))
        info["ticks_late_limit_ms"] = late_limit * 1e-6
        if info["ticks_late"] > max(1, _LATE_SHARE * last) and status == "ok":
            status = "late"  # it ran, but not on the clock it was asked to keep

    ledger = endpoint.ledger
    if ledger is not None:
        rec.set("u_cmd", ledger.steer)
        rec.set("controller_us", ledger.controller_us)
        rec.pred[:] = ledger.prediction
    frame = rec.frame(last)
    told_o, told_i = scenario.controller.output_bounds, scenario.controller.input_bounds
    meta = {
        "scenario": scenario.name,
        "plant": scenario.plant.kind,
        "controller": endpoint.client_name or "unknown",
        "seed": int(seed),
        "dt": float(dt),
        "n_steps_planned": int(n),
        "n_steps": int(last),
        "diverged": bool(info["diverged"]),
        "stop_reason": info["stop_reason"],
        "plant_warning": plant.warning or "",
        "plant_failed": bool(info.get("plant_failed", False)),
        "error": info.get("error", ""),
        "state_indices": list(build.controller_model(scenario).state_indices),
        "told_output_bounds": [told_o.low, told_o.high],
        "told_input_bounds": [told_i.low, told_i.high],
    }
    transport = _transport_frame(last, session.late_ns, session.sent_ns, ledger)
    metrics = transport_metrics(transport, endpoint, config, info)
    return RealtimeRun(RunLog(frame, meta, up.log(), down.log()), transport, metrics, status)


def _raise_priority(priority: int, info: dict[str, Any]) -> Callable[[], None]:
    """SCHED_FIFO at ``priority`` for this thread; returns the function that undoes it."""
    info["scheduling"] = "default"
    if priority == 0 or not hasattr(os, "sched_setscheduler"):
        return lambda: None
    old_policy, old_param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        info["scheduling"] = f"default (SCHED_FIFO refused: {exc.strerror})"
        return lambda: None
    info["scheduling"] = f"SCHED_FIFO {priority}"
    return lambda: os.sched_setscheduler(0, old_policy, old_param)


def _transport_frame(last: int, late_ns: np.ndarray, sent_ns: np.ndarray, ledger) -> pd.DataFrame:
    rows = slice(0, last)
    recv = ledger.recv_ns[rows] if ledger is not None else np.zeros(last, dtype=np.int64)
    got = recv > 0
    c_recv = ledger.cloud_recv_ns[rows] if ledger is not None else np.zeros(last, np.int64)
    c_send = ledger.cloud_send_ns[rows] if ledger is not None else np.zeros(last, np.int64)
    timed = got & (c_recv > 0) & (c_send > 0)
    sent = sent_ns[rows]

    def ms(a: np.ndarray, ok: np.ndarray) -> np.ndarray:
        return np.where(ok, a * 1e-6, np.nan)

    lag = (
        np.where(got, ledger.recv_cycle[rows] - np.arange(last), -1)
        if ledger is not None
        else np.full(last, -1)
    )
    return pd.DataFrame(
        {
            "step": np.arange(last),
            "late_ms": late_ns[rows] * 1e-6,
            "sent_ns": sent,
            "recv_ns": recv,
            "cloud_recv_ns": c_recv,
            "cloud_send_ns": c_send,
            "up_ms": ms(c_recv - sent, timed),
            "down_ms": ms(recv - c_send, timed),
            "rtt_ms": ms(recv - sent, got),
            "cloud_ms": ms(c_send - c_recv, timed),
            "lag_steps": lag,
        }
    )


def _stats(values: np.ndarray, prefix: str) -> dict[str, float | None]:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return {f"{prefix}_median": None, f"{prefix}_p99": None, f"{prefix}_max": None}
    return {
        f"{prefix}_median": float(np.median(v)),
        f"{prefix}_p99": float(np.percentile(v, 99)),
        f"{prefix}_max": float(v.max()),
    }


def transport_metrics(
    transport: pd.DataFrame,
    endpoint: VehicleEndpoint,
    config: RealtimeConfig,
    info: dict[str, Any],
) -> dict[str, Any]:
    """The transport's figures for ``metrics.json``.

    Keys: ``transport`` ("udp"), ``speedup``, ``budget``; wall-clock one-way delays
    ``udp_up_ms_*`` and ``udp_down_ms_*`` (median, p99, max) with their jitter
    ``udp_*_jitter_ms`` (mean absolute difference of successive delays, RFC 3550's idea),
    ``udp_rtt_ms_*`` (measurement sent → command back), ``udp_cloud_ms_median`` (time the
    cloud held a measurement), ``udp_net_rtt_ms_median`` (the round trip less the cloud's
    time: what the network adds); ``pacing_late_ms_*`` (tick start after schedule),
    ``commands_missed_cycle`` (arrived after their own cycle), ``commands_never`` (never
    arrived), ``commands_stale``; ``rejected_<reason>`` for every reason and
    ``rejected_total``; ``link_lost``, ``link_lost_step``, ``link_losses``;
    ``ticks_late``, the ticks that started more than ``ticks_late_limit_ms`` (one wall
    period) after their schedule; ``end_reason``, the END reason sent (``completed``,
    ``ended_early``, ``diverged``, ``no_finite_command``, ``link_lost``, ``cloud_fault``);
    ``vehicle_cpu_percent``, the vehicle process's CPU time over the paced cycles per wall
    time [% of one core]; ``scheduling`` (``default`` or ``SCHED_FIFO <priority>``);
    ``protocol_version`` (2 with a key, 1 without), ``authenticated``, ``insecure`` (listening
    beyond loopback without a key, ``--insecure``), ``welcomes_sent``.
    """
    m: dict[str, Any] = {
        "transport": "udp",
        "speedup": float(config.speedup),
        "budget": float(config.budget),
        "watchdog_periods": config.watchdog_periods,
    }
    for col, key in (("up_ms", "udp_up_ms"), ("down_ms", "udp_down_ms")):
        v = transport[col].to_numpy(dtype=float)
        m.update(_stats(v, key))
        d = np.abs(np.diff(v[np.isfinite(v)]))
        m[f"{key.removesuffix('_ms')}_jitter_ms"] = float(d.mean()) if d.size else None
    m.update(_stats(transport["rtt_ms"].to_numpy(dtype=float), "udp_rtt_ms"))
    cloud = transport["cloud_ms"].to_numpy(dtype=float)
    m["udp_cloud_ms_median"] = float(np.nanmedian(cloud)) if np.any(np.isfinite(cloud)) else None
    net = transport["rtt_ms"].to_numpy(dtype=float) - cloud
    m["udp_net_rtt_ms_median"] = float(np.nanmedian(net)) if np.any(np.isfinite(net)) else None
    m.update(_stats(transport["late_ms"].to_numpy(dtype=float), "pacing_late_ms"))
    lag = transport["lag_steps"].to_numpy()
    m["commands_missed_cycle"] = int(np.sum(lag > 0))
    m["commands_never"] = int(np.sum(lag < 0))
    m["commands_stale"] = int(endpoint.ledger.stale) if endpoint.ledger is not None else 0
    for reason in REJECT_REASONS:
        m[f"rejected_{reason}"] = int(endpoint.rejected[reason])
    m["rejected_total"] = endpoint.rejected_total
    m["link_lost"] = bool(info.get("link_lost", False))
    m["link_lost_step"] = int(info.get("link_lost_step", -1))
    m["link_losses"] = int(info.get("link_losses", 0))
    m["ticks_late"] = int(info.get("ticks_late", 0))
    m["ticks_late_limit_ms"] = info.get("ticks_late_limit_ms")
    m["end_reason"] = info.get("end_reason", "")
    m["vehicle_cpu_percent"] = info.get("vehicle_cpu_percent")
    m["scheduling"] = info.get("scheduling", "default")
    m["protocol_version"] = endpoint.version
    m["authenticated"] = endpoint.key is not None
    m["insecure"] = bool(endpoint.insecure)
    m["welcomes_sent"] = int(endpoint.welcomes)
    return m
