"""The cloud: any controller the testbed knows, over the wire (``docs/protocol.md``).

The cloud sends HELLO to the vehicle until WELCOME comes back, resets its controller with the
plan the welcome describes (the scenario's path at ``station0 + speed · T_c · k``, the same
plan the simulated loop hands it), answers READY, and then computes one command per
measurement: ``controller.step(k, y, stamp)`` with the measurement's step k and stamp, exactly
as in the simulated loop. A measurement that skips steps (lost on a real link) first steps the
controller through the skipped ones with the packet held before, as the freshest-packet rule
does; an older or repeated one is ignored. The run ends with END from the vehicle.
"""

from __future__ import annotations

import socket
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from testbed.config import Scenario
from testbed.errors import BadInput
from testbed.network.udp import protocol as P

__all__ = ["CloudResult", "run_cloud"]


@dataclass
class CloudResult:
    """What the cloud did.

    Attributes:
        commands: ``{k: steer}`` for every command sent [rad].
        steps: the controller steps computed (including skipped measurements).
        ignored: datagrams dropped, by reason.
        ended: True when the vehicle said END; False when the cloud stopped on its own.
        reason: why it stopped when not ended.
    """

    commands: dict[int, float] = field(default_factory=dict)
    steps: int = 0
    ignored: Counter[str] = field(default_factory=Counter)
    ended: bool = False
    reason: str = ""


def run_cloud(
    scenario: Scenario,
    controller_name: str,
    address: tuple[str, int],
    connect_timeout: float = 60.0,
    silence_timeout: float = 10.0,
    stop: Callable[[], bool] = lambda: False,
) -> CloudResult:
    """Serve one run of the vehicle at ``address``.

    Args:
        scenario: the scenario the controller is built from (gains, bounds, model, path).
        controller_name: the controller, any name or reference the controller factory knows.
        address: the vehicle's (host, port).
        connect_timeout: how long to keep saying HELLO [s].
        silence_timeout: how long the vehicle may stay silent once the run started [s].
        stop: polled; True ends the service (a signal arrived).

    Raises:
        BadInput: a controller that cannot run over the wire, or a vehicle whose run does not
            match the scenario.
    """
    from testbed.sim.realtime import check_realtime_scenario

    check_realtime_scenario(scenario)
    try:
        controller = scenario.build_controller(controller_name)
    except ValueError as exc:  # the factory names what it knows
        raise BadInput(f"--controller {controller_name!r}: {exc}") from None
    if controller.needs_oracle:
        raise BadInput(
            f"--controller {controller_name}: needs the inputs the actuator applied, which "
            "only the simulated loop can hand over; it cannot run over the wire"
        )
    idx = np.array(scenario.controller_model().state_indices)
    result = CloudResult()
    family = socket.AF_INET6 if ":" in address[0] else socket.AF_INET
    with socket.socket(family, socket.SOCK_DGRAM) as sock:
        try:
            sock.connect(address)
        except OSError as exc:
            raise BadInput(f"--connect {address[0]}:{address[1]}: {exc.strerror}") from None
        hello = P.encode_hello(controller_name)
        welcome = _handshake(sock, hello, connect_timeout, stop, result)
        if welcome is None:
            result.reason = result.reason or f"no vehicle answered within {connect_timeout:g} s"
            return result
        session, w = welcome
        if abs(w.period - scenario.network.control_period) > 1e-12:
            raise BadInput(
                f"vehicle at {address[0]}:{address[1]}: control period {w.period} s, but the "
                f"scenario {scenario.name!r} has {scenario.network.control_period} s"
            )
        stations = w.station0 + w.speed * w.period * np.arange(w.n_steps)
        controller.reset(w.n_steps, np.asarray(scenario.path.curvature_at(stations), float))
        ready = P.encode_ready(session)
        sock.send(ready)
        _serve(sock, controller, idx, w.n_steps, session, ready, silence_timeout, stop, result)
    return result


def _handshake(sock, hello, timeout, stop, result) -> tuple[int, P.Welcome] | None:
    end = time.monotonic() + timeout
    while time.monotonic() < end and not stop():
        try:
            sock.send(hello)
        except OSError:
            pass  # nothing listens yet: try again
        sock.settimeout(0.25)
        try:
            data = sock.recv(P.PACKET_SIZE + 1)
        except TimeoutError:
            continue
        except OSError:  # refused: the vehicle is not listening yet
            time.sleep(0.25)
            continue
        msg = P.decode(data)
        if isinstance(msg, P.Reject):
            result.ignored[msg.value] += 1
        elif msg.kind == P.Kind.WELCOME:
            return msg.session, msg.body  # type: ignore[return-value]
        else:
            result.ignored["unexpected"] += 1
    return None


def _serve(sock, controller, idx, n_steps, session, ready, silence_timeout, stop, result) -> None:
    clock = time.perf_counter
    held_stamp, held_y = -1, np.zeros(len(idx))
    last = -1
    pred = np.full(4, np.nan)
    sock.settimeout(0.5)
    silent_since = time.monotonic()
    while not stop():
        try:
            data = sock.recv(P.PACKET_SIZE + 1)
        except TimeoutError:
            if time.monotonic() - silent_since > silence_timeout:
                result.reason = f"the vehicle was silent for {silence_timeout:g} s"
                return
            continue
        except OSError:  # the vehicle's port is closed (ICMP unreachable)
            if time.monotonic() - silent_since > silence_timeout:
                result.reason = "the vehicle's port is closed"
                return
            time.sleep(0.05)
            continue
        recv_ns = time.monotonic_ns()
        msg = P.decode(data)
        if isinstance(msg, P.Reject):
            result.ignored[msg.value] += 1
            continue
        if msg.session != session:
            result.ignored["wrong_session"] += 1
            continue
        silent_since = time.monotonic()
        if msg.kind == P.Kind.END:
            result.ended = True
            return
        if msg.kind == P.Kind.WELCOME:  # our READY was lost
            sock.send(ready)
            continue
        if msg.kind != P.Kind.MEASUREMENT:
            result.ignored["unexpected"] += 1
            continue
        k = msg.seq
        if k <= last or k >= n_steps:
            result.ignored["stale"] += 1
            continue
        for j in range(last + 1, k):  # measurements lost on the way: hold the last packet
            controller.step(j, held_y, held_stamp)
            result.steps += 1
        m: P.Measurement = msg.body  # type: ignore[assignment]
        if m.stamp >= 0:
            held_stamp, held_y = m.stamp, m.y[idx]
        t0 = clock()
        u = float(controller.step(k, held_y, held_stamp))
        us = (clock() - t0) * 1e6
        result.steps += 1
        last = k
        pred[:] = np.nan
        pred[idx] = controller.prediction
        command = P.Command(
            steer=u if np.isfinite(u) else 0.0,
            prediction=tuple(float(p) for p in pred),
            output_delay=int(controller.output_delay),
            controller_us=us,
            cloud_recv_ns=recv_ns,
            cloud_send_ns=time.monotonic_ns(),
        )
        sock.send(P.encode_command(session, k, msg.vehicle_time_ns, command))
        result.commands[k] = command.steer
