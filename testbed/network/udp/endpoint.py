"""The vehicle's UDP socket: bind, receive with a deadline, check every datagram, count rejects.

The vehicle listens; the cloud sends HELLO, the vehicle answers WELCOME with a fresh session id,
the cloud answers READY, and from then on the vehicle sends one MEASUREMENT per control step and
the cloud one COMMAND per measurement (``docs/protocol.md``). Every datagram the vehicle receives
is checked here, never trusted: format (:func:`testbed.network.udp.protocol.decode`), sender
(the peer that said HELLO), session, and sequence (a command for a step already answered is a
replay; one for a step the vehicle has not reached cannot be genuine). Each rejection is counted
by its reason and the datagram dropped; nothing a datagram holds can raise.
"""

from __future__ import annotations

import ipaddress
import os
import select
import socket
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from testbed.errors import BadInput
from testbed.network.udp import protocol as P

__all__ = ["REJECT_REASONS", "CommandLedger", "VehicleEndpoint", "parse_address"]

# Every reason a datagram is rejected by the vehicle (keys ``rejected_<reason>`` in metrics).
REJECT_REASONS = (
    "truncated",
    "oversized",
    "malformed",
    "wrong_version",
    "wrong_session",
    "replayed",
    "unknown_peer",
)
_RECV_BUFFER = 65536  # larger than any UDP payload, so the true length of each datagram is seen
_SOCKET_BUFFER = 4 * 1024 * 1024  # [bytes] asked for; the kernel caps it at net.core.rmem_max


def parse_address(text: str, option: str) -> tuple[str, int]:
    """``HOST:PORT`` → (host, port); :class:`BadInput` naming ``option`` otherwise."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise BadInput(f"{option} {text!r}: expected HOST:PORT with a port in 0..65535")
    return host.strip("[]"), int(port)


@dataclass
class CommandLedger:
    """The commands the vehicle has accepted, by the step they answer.

    Attributes:
        steer: (n_steps,) u(k) [rad], NaN until command k arrives.
        prediction: (n_steps, 4) the controller's prediction with command k.
        controller_us: (n_steps,) the controller's computing time [µs].
        recv_ns: (n_steps,) the vehicle's clock when command k arrived [ns], 0 if never.
        recv_cycle: (n_steps,) the cycle whose downlink it entered first (-1 if never).
        cloud_recv_ns, cloud_send_ns: (n_steps,) the cloud's clock stamps [ns].
        freshest: the largest step answered so far (-1 before the first command).
        last_rx_cycle: the cycle of the last valid command (-1: none yet).
        stale: genuine commands that arrived after a newer one (the actuator ignores them).
    """

    n_steps: int
    steer: np.ndarray = field(init=False)
    accel: np.ndarray = field(init=False)
    prediction: np.ndarray = field(init=False)
    controller_us: np.ndarray = field(init=False)
    recv_ns: np.ndarray = field(init=False)
    recv_cycle: np.ndarray = field(init=False)
    cloud_recv_ns: np.ndarray = field(init=False)
    cloud_send_ns: np.ndarray = field(init=False)
    freshest: int = -1
    last_rx_cycle: int = -1
    stale: int = 0

    def __post_init__(self) -> None:
        n = self.n_steps
        self.steer = np.full(n, np.nan)
        self.accel = np.full(n, np.nan)
        self.prediction = np.full((n, 4), np.nan)
        self.controller_us = np.full(n, np.nan)
        self.recv_ns = np.zeros(n, dtype=np.int64)
        self.recv_cycle = np.full(n, -1, dtype=np.int64)
        self.cloud_recv_ns = np.zeros(n, dtype=np.int64)
        self.cloud_send_ns = np.zeros(n, dtype=np.int64)


class VehicleEndpoint:
    """The vehicle's socket.

    Args:
        host: address to bind; loopback unless the user asks otherwise.
        port: UDP port (0: any free port, see :attr:`address`).

    Raises:
        BadInput: the address cannot be bound (in use, not an address of this machine).
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _SOCKET_BUFFER)
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise BadInput(f"--listen {host}:{port}: cannot bind ({exc.strerror})") from None
        self.sock.setblocking(False)
        self.address: tuple[str, int] = self.sock.getsockname()[:2]
        self.loopback = _is_loopback(host)
        self.rejected: Counter[str] = Counter({r: 0 for r in REJECT_REASONS})
        self.ignored: Counter[str] = Counter()  # repeated HELLO / READY from the peer
        self.peer: tuple[str, int] | None = None
        self.session = 0
        self.client_name = ""
        self.ledger: CommandLedger | None = None
        self.step = -1  # the last measurement sent: no command can answer a later one
        self.cycle = 0  # the cycle whose downlink a command arriving now enters
        self._buf = bytearray(_RECV_BUFFER)
        self._view = memoryview(self._buf)
        self._accepted: np.ndarray | None = None
        self._welcome: bytes | None = None
        self.ready = False

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()

    @property
    def rejected_total(self) -> int:
        """Datagrams rejected so far, every reason."""
        return int(sum(self.rejected.values()))

    # -- session set-up --------------------------------------------------------------------

    def handshake(self, welcome: P.Welcome, timeout: float, stop: Callable[[], bool]) -> bool:
        """Wait for HELLO, answer WELCOME, wait for READY; False on timeout or ``stop()``.

        Args:
            welcome: the run's constants, sent to the cloud.
            timeout: how long to wait for the cloud [s] (wall clock).
            stop: polled; True ends the wait (a signal arrived).
        """
        self.ledger = CommandLedger(welcome.n_steps)
        self._accepted = np.zeros(welcome.n_steps, dtype=bool)
        self.session = int.from_bytes(os.urandom(8), "little") | 1
        self._welcome = P.encode_welcome(self.session, welcome)
        end = time.monotonic() + timeout
        while not self.ready:
            now = time.monotonic()
            if now >= end or stop():
                return False
            self.poll(min(end, now + 0.25))
            if self.peer is not None and not self.ready:
                self.send(self._welcome)  # again, in case it was lost
        return True

    # -- receiving -------------------------------------------------------------------------

    def poll(self, deadline: float, want: int = -1) -> bool:
        """Receive until ``deadline`` (``time.monotonic`` seconds) or until command ``want``.

        Returns:
            True when command ``want`` (>= 0) has been accepted.
        """
        sock, view, buf = self.sock, self._view, self._buf
        ledger = self.ledger
        while True:
            while True:
                try:
                    n, addr = sock.recvfrom_into(buf, _RECV_BUFFER)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # e.g. ICMP port unreachable reported on the socket
                    continue
                self._handle(view[:n], addr)
            if want >= 0 and ledger is not None and ledger.recv_cycle[want] >= 0:
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            try:
                select.select([sock], [], [], remaining)
            except InterruptedError:
                pass

    def _handle(self, data: memoryview, addr: tuple) -> None:
        addr = addr[:2]
        if self.peer is not None and addr != self.peer:
            self.rejected["unknown_peer"] += 1
            return
        msg = P.decode(data)
        if isinstance(msg, P.Reject):
            self.rejected[msg.value] += 1
            return
        if msg.kind == P.Kind.HELLO:
            if self.peer is None:
                self.peer, self.client_name = addr, str(msg.body)
                self.send(self._welcome)
            else:
                self.ignored["hello"] += 1
                if not self.ready:
                    self.send(self._welcome)
            return
        if self.peer is None:
            self.rejected["unknown_peer"] += 1  # nothing but HELLO before a session exists
            return
        if msg.kind not in (P.Kind.READY, P.Kind.COMMAND):
            self.rejected["malformed"] += 1  # a kind the vehicle never receives
            return
        if msg.session != self.session:
            self.rejected["wrong_session"] += 1
            return
        if msg.kind == P.Kind.READY:
            if self.ready:
                self.ignored["ready"] += 1
            self.ready = True
            return
        self._accept(msg)

    def _accept(self, msg: P.Decoded) -> None:
        ledger, accepted = self.ledger, self._accepted
        k = msg.seq
        if k > self.step or k >= ledger.n_steps:
            self.rejected["malformed"] += 1  # an answer to a measurement never sent
            return
        if accepted[k]:
            self.rejected["replayed"] += 1
            return
        c: P.Command = msg.body  # type: ignore[assignment]
        now = time.monotonic_ns()
        accepted[k] = True
        ledger.steer[k] = c.steer
        ledger.accel[k] = c.accel
        ledger.prediction[k] = c.prediction
        ledger.controller_us[k] = c.controller_us
        ledger.recv_ns[k] = now
        ledger.recv_cycle[k] = self.cycle
        ledger.cloud_recv_ns[k] = c.cloud_recv_ns
        ledger.cloud_send_ns[k] = c.cloud_send_ns
        ledger.last_rx_cycle = self.cycle
        if k > ledger.freshest:
            ledger.freshest = k
        else:
            ledger.stale += 1  # genuine but overtaken by a newer one: the actuator ignores it

    # -- sending ---------------------------------------------------------------------------

    def send(self, data: bytes) -> None:
        """Send to the peer (nothing before HELLO); a full or refused socket drops the packet."""
        if self.peer is None:
            return
        try:
            self.sock.sendto(data, self.peer)
        except OSError:
            pass


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"
