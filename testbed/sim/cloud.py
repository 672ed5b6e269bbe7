"""The cloud: any controller the testbed knows, over the wire (``docs/protocol.md``).

The cloud sends HELLO to the vehicle until a WELCOME that answers it comes back (with a key,
protocol version 2: tagged, echoing the HELLO's nonce), resets its controller with the
plan the welcome describes (the scenario's path at ``station0 + speed · T_c · k``, the same
plan the simulated loop hands it), answers READY, and then computes one command per
measurement: ``controller.step(k, y, stamp)`` with the measurement's step k and stamp, exactly
as in the simulated loop. A measurement that skips steps (lost on a real link) first steps the
controller through the skipped ones with the packet held before, as the freshest-packet rule
does; an older or repeated one is ignored. The run ends with END from the vehicle. With a key
every datagram from the vehicle is checked (tag, session, counter) before it is used. A
controller that returns a non-finite command sends "no finite command"; one that raises sends
FAULT, and the run ends.
"""

from __future__ import annotations

import hmac
import math
import socket
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from testbed.config import Scenario
from testbed.errors import BadInput
from testbed.network.udp import protocol as P
from testbed.sim import build

__all__ = ["CloudResult", "run_cloud"]


@dataclass
class CloudResult:
    """What the cloud did.

    Attributes:
        commands: ``{k: steer}`` for every command sent [rad] (NaN: "no finite command").
        steps: the controller steps computed (including skipped measurements).
        ignored: datagrams dropped, by reason.
        ended: True when the vehicle said END; False when the cloud stopped on its own.
        reason: why it stopped when not ended.
        end: the vehicle's END (reason, steps, why) when it said one.
        error: the controller's failure (``Type: message``), empty when it did not fail.
        traceback: its traceback.
    """

    commands: dict[int, float] = field(default_factory=dict)
    steps: int = 0
    ignored: Counter[str] = field(default_factory=Counter)
    ended: bool = False
    reason: str = ""
    end: P.End | None = None
    error: str = ""
    traceback: str = ""


def run_cloud(
    scenario: Scenario,
    controller_name: str,
    address: tuple[str, int],
    connect_timeout: float = 60.0,
    silence_timeout: float = 10.0,
    stop: Callable[[], bool] = lambda: False,
    key: bytes | None = None,
) -> CloudResult:
    """Serve one run of the vehicle at ``address``.

    Args:
        scenario: the scenario the controller is built from (gains, bounds, model, path).
        controller_name: the controller, any name or reference the controller factory knows.
        address: the vehicle's (host, port).
        connect_timeout: how long to keep saying HELLO [s].
        silence_timeout: how long the vehicle may stay silent once the run started [s].
        stop: polled; True ends the service (a signal arrived).
        key: the pre-shared key (protocol version 2); None: version 1, no authentication.

    Raises:
        BadInput: a controller that cannot run over the wire, or a vehicle whose run does not
            match the scenario.
    """
    from testbed.sim.experiment import controller_reference
    from testbed.sim.realtime import check_realtime_scenario

    check_realtime_scenario(scenario)
    ref, label = controller_reference(controller_name)
    try:
        controller = build.controller(scenario, ref)
    except ValueError as exc:  # the factory names what it knows
        raise BadInput(f"--controller {controller_name!r}: {exc}") from None
    if controller.needs_oracle:
        raise BadInput(
            f"--controller {controller_name}: needs the inputs the actuator applied, which "
            "only the simulated loop can hand over; it cannot run over the wire"
        )
    idx = np.array(build.controller_model(scenario).state_indices)
    result = CloudResult()
    link = _Link(key)
    family = socket.AF_INET6 if ":" in address[0] else socket.AF_INET
    with socket.socket(family, socket.SOCK_DGRAM) as sock:
        try:
            sock.connect(address)
        except OSError as exc:
            raise BadInput(f"--connect {address[0]}:{address[1]}: {exc.strerror}") from None
        nonce = P.new_nonce() if key is not None else bytes(P.NONCE_SIZE)
        hello = P.encode_hello(label, nonce, link.sealer)
        welcome = _handshake(sock, hello, nonce, link, connect_timeout, stop, result)
        if welcome is None:
            result.reason = result.reason or f"no vehicle answered within {connect_timeout:g} s"
            if key is not None:
                result.reason += " (a vehicle without this key does not answer a keyed HELLO)"
            elif result.ignored["wrong_version"]:
                result.reason += " (the vehicle speaks another protocol version: it has a key?)"
            return result
        session, w = welcome
        if abs(w.period - scenario.network.control_period) > 1e-12:
            raise BadInput(
                f"vehicle at {address[0]}:{address[1]}: control period {w.period} s, but the "
                f"scenario {scenario.name!r} has {scenario.network.control_period} s"
            )
        stations = w.station0 + w.speed * w.period * np.arange(w.n_steps)
        controller.reset(w.n_steps, np.asarray(build.road(scenario).curvature_at(stations), float))
        ready = P.encode_ready(session, w.vehicle_nonce, nonce, label, link.sealer)
        _send(sock, ready)
        serve = _Serve(sock, controller, idx, w.n_steps, session, ready, link, result)
        serve.run(silence_timeout, stop)
    return result


class _Link:
    """The cloud's half of the link: its sealer, and the vehicle's datagram numbers seen."""

    def __init__(self, key: bytes | None) -> None:
        self.key = key
        self.sealer = P.Sealer(key)
        self.window = P.ReplayWindow()

    def open(self, data: bytes, session: int, result: CloudResult) -> P.Decoded | None:
        """The checked datagram of the bound session; None (counted) when it is rejected."""
        frame = P.open_frame(data, self.key)
        if isinstance(frame, P.Reject):
            result.ignored[frame.value] += 1
            return None
        if frame.session != session:
            result.ignored["wrong_session"] += 1
            return None
        if self.key is not None and not self.window.accept(frame.counter):
            result.ignored["replayed"] += 1
            return None
        msg = P.parse(frame)
        if isinstance(msg, P.Reject):
            result.ignored[msg.value] += 1
            return None
        return msg


def _send(sock: socket.socket, data: bytes) -> None:
    try:
        sock.send(data)
    except OSError:
        pass  # refused (the vehicle's port closed) or a full buffer: a lost datagram


def _handshake(sock, hello, nonce, link, timeout, stop, result) -> tuple[int, P.Welcome] | None:
    """HELLO every 0.25 s until a WELCOME that answers this HELLO's nonce."""
    end = time.monotonic() + timeout
    while time.monotonic() < end and not stop():
        _send(sock, hello)
        sock.settimeout(0.25)
        try:
            data = sock.recv(P.PACKET_SIZE + 1)
        except TimeoutError:
            continue
        except OSError:  # refused: the vehicle is not listening yet
            time.sleep(0.25)
            continue
        frame = P.open_frame(data, link.key)
        if isinstance(frame, P.Reject):
            result.ignored[frame.value] += 1
            continue
        msg = P.parse(frame)
        if isinstance(msg, P.Reject):
            result.ignored[msg.value] += 1
        elif msg.kind != P.Kind.WELCOME:
            result.ignored["unexpected"] += 1
        elif link.key is not None and not hmac.compare_digest(msg.body.cloud_nonce, nonce):
            result.ignored["wrong_session"] += 1  # a WELCOME to another HELLO (a replay)
        else:
            link.window.accept(frame.counter)
            return msg.session, msg.body  # type: ignore[return-value]
    return None


class _Serve:
    """One command per measurement until END."""

    def __init__(self, sock, controller, idx, n_steps, session, ready, link, result) -> None:
        self.sock, self.controller, self.idx, self.n_steps = sock, controller, idx, n_steps
        self.session, self.ready, self.link, self.result = session, ready, link, result

    def run(self, silence_timeout: float, stop: Callable[[], bool]) -> None:
        sock, result, link = self.sock, self.result, self.link
        controller, idx = self.controller, self.idx
        clock = time.perf_counter
        held_stamp, held_y = -1, np.zeros(len(idx))
        last = -1
        pred = np.full(4, np.nan)
        sock.settimeout(0.25)
        silent_since = time.monotonic()
        started = False  # a MEASUREMENT came: READY arrived
        while not stop():
            try:
                data = sock.recv(P.PACKET_SIZE + 1)
            except TimeoutError:
                if not started:
                    _send(sock, self.ready)  # until the first measurement: READY may be lost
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
            msg = link.open(data, self.session, result)
            if msg is None:
                continue
            silent_since = time.monotonic()
            if msg.kind == P.Kind.END:
                result.ended, result.end = True, msg.body  # type: ignore[assignment]
                return
            if msg.kind == P.Kind.WELCOME:  # version 1: our READY was lost
                if link.key is None:
                    _send(sock, self.ready)
                else:
                    result.ignored["unexpected"] += 1
                continue
            if msg.kind != P.Kind.MEASUREMENT:
                result.ignored["unexpected"] += 1
                continue
            started = True
            k = msg.seq
            if k <= last or k >= self.n_steps:
                result.ignored["stale"] += 1
                continue
            try:
                for j in range(last + 1, k):  # measurements lost on the way: hold the last
                    controller.step(j, held_y, held_stamp)
                    result.steps += 1
                m: P.Measurement = msg.body  # type: ignore[assignment]
                if m.stamp >= 0:
                    held_stamp, held_y = m.stamp, m.y[idx]
                t0 = clock()
                u = float(controller.step(k, held_y, held_stamp))
                us = (clock() - t0) * 1e6
                pred[:] = np.nan
                pred[idx] = controller.prediction
                output_delay = int(controller.output_delay)
            except Exception as exc:  # the controller's failure ends the run, said to the vehicle
                self._fault(k, exc)
                return
            result.steps += 1
            last = k
            command = P.Command(
                steer=u,  # a non-finite one goes as "no finite command"
                prediction=tuple(float(p) for p in pred),
                output_delay=output_delay,
                controller_us=us,
                cloud_recv_ns=recv_ns,
                cloud_send_ns=time.monotonic_ns(),
            )
            _send(
                sock, P.encode_command(self.session, k, msg.vehicle_time_ns, command, link.sealer)
            )
            result.commands[k] = u if math.isfinite(u) else math.nan

    def _fault(self, k: int, exc: Exception) -> None:
        import traceback

        tb = exc.__traceback__
        frames = traceback.extract_tb(tb)
        where = f" at {Path(frames[-1].filename).name}:{frames[-1].lineno}" if frames else ""
        first = str(exc).splitlines()[0] if str(exc) else ""
        self.result.error = f"{type(exc).__name__}: {first}{where}"
        self.result.traceback = "".join(traceback.format_exception(exc))
        fault = P.encode_fault(self.session, k, self.result.error, self.link.sealer)
        for _ in range(3):
            _send(self.sock, fault)
        self.result.reason = f"the controller failed at step {k}: {self.result.error}"
