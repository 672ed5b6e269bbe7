"""The vehicle's UDP socket: bind, receive with a deadline, check every datagram, count rejects.

The vehicle listens; the cloud sends HELLO, the vehicle answers WELCOME with the session id and
a challenge, the cloud answers READY over it, and from then on the vehicle sends one
MEASUREMENT per control step and the cloud one COMMAND per measurement (``docs/protocol.md``).
Every datagram the vehicle receives is checked here, never trusted, in the documented order:
framing and seal (:func:`testbed.network.udp.protocol.open_frame`: the HMAC tag with a key,
protocol version 2; the CRC-32 without, version 1), then session and peer (the address whose
READY answered its challenge, the session id, the datagram counter against replays), then the
kind (:func:`testbed.network.udp.protocol.parse`; a command for a step already answered is a
replay, one for a step the vehicle has not reached cannot be genuine). Each rejection is
counted by its reason and the datagram dropped; nothing a datagram holds can raise.
"""

from __future__ import annotations

import hashlib
import hmac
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
# In the order of the checks: framing, seal, session and peer, kind.
REJECT_REASONS = (
    "truncated",
    "oversized",
    "malformed",
    "wrong_version",
    "unauthenticated",
    "unknown_peer",
    "wrong_session",
    "replayed",
)
_BATCH = 16  # datagrams handled between two looks at the clock
_WELCOME_INTERVAL = 0.1  # [s] at most one WELCOME per address in this time
_ANSWERED_MAX = 1024  # addresses remembered for that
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
        key: the pre-shared key: the link speaks protocol version 2 (every datagram tagged,
            a challenge in the handshake); None: version 1, no authentication.
        insecure: allow listening beyond loopback without a key.

    Raises:
        BadInput: the address cannot be bound (in use, not an address of this machine), or it
            is not loopback and there is neither a key nor ``insecure``.
    """

    def __init__(
        self, host: str = "127.0.0.1", port: int = 0, key: bytes | None = None, insecure=False
    ) -> None:
        self.loopback = _is_loopback(host)
        if key is None and not self.loopback and not insecure:
            raise BadInput(
                f"--listen {host}:{port}: beyond loopback the link needs a key (--key-file FILE "
                "or the environment variable TESTBED_UDP_KEY), or --insecure to listen without "
                "one (then any host that reaches the port can steer the car)"
            )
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
        self.key = key
        self.version = 1 if key is None else 2
        self.insecure = key is None and not self.loopback
        self.sealer = P.Sealer(key)
        self.rejected: Counter[str] = Counter({r: 0 for r in REJECT_REASONS})
        self.ignored: Counter[str] = Counter()  # repeated HELLO / READY from the peer
        self.peer: tuple[str, int] | None = None
        self.session = 0
        self.client_name = ""
        self.ledger: CommandLedger | None = None
        self.step = -1  # the last measurement sent: no command can answer a later one
        self.cycle = 0  # the cycle whose downlink a command arriving now enters
        self.fault: P.Fault | None = None  # the cloud said its controller failed
        self.no_command_step = -1  # the first step the cloud had no finite command for
        self.welcomes = 0  # WELCOMEs sent
        self._buf = bytearray(_RECV_BUFFER)
        self._view = memoryview(self._buf)
        self._accepted: np.ndarray | None = None
        self._welcome: P.Welcome | None = None
        self._welcome_v1: bytes | None = None
        self._window = P.ReplayWindow()
        self._secret = os.urandom(32)  # the vehicle's challenges are derived from it
        self._answered: dict[tuple[str, int], float] = {}  # address → last WELCOME sent [s]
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
        """Answer HELLOs with WELCOME until a READY binds the session; False on timeout/``stop()``.

        Version 2: each HELLO (tagged) is answered by a WELCOME to its sender, carrying the
        session id and a challenge for that address; the first READY tagged over the challenge
        of its own address binds the session to that address. Version 1: the first HELLO binds
        its sender, and WELCOME is repeated until READY.

        Args:
            welcome: the run's constants, sent to the cloud.
            timeout: how long to wait for the cloud [s] (wall clock).
            stop: polled; True ends the wait (a signal arrived).
        """
        self.ledger = CommandLedger(welcome.n_steps)
        self._accepted = np.zeros(welcome.n_steps, dtype=bool)
        self.session = int.from_bytes(os.urandom(8), "little") | 1
        self._welcome = welcome
        if self.version == 1:
            self._welcome_v1 = P.encode_welcome(self.session, welcome)
        end = time.monotonic() + timeout
        while not self.ready:
            now = time.monotonic()
            if now >= end or stop():
                return False
            self.poll(min(end, now + 0.25))
            if self.version == 1 and self.peer is not None and not self.ready:
                self.send(self._welcome_v1)  # again, in case it was lost
        return True

    def _challenge(self, addr: tuple[str, int]) -> bytes:
        """The nonce of the WELCOME to ``addr``: a READY from elsewhere cannot use it."""
        msg = self.session.to_bytes(8, "little") + f"{addr[0]}|{addr[1]}".encode()
        return hmac.digest(self._secret, msg, hashlib.sha256)[: P.NONCE_SIZE]

    def _answer_hello(self, addr: tuple[str, int], hello: P.Hello) -> None:
        now = time.monotonic()
        if now - self._answered.get(addr, -1.0) < _WELCOME_INTERVAL:
            self.ignored["hello"] += 1  # answered a moment ago: a repeat, or a replay flood
            return
        if len(self._answered) >= _ANSWERED_MAX:
            self._answered.clear()
        self._answered[addr] = now
        data = P.encode_welcome(
            self.session, self._welcome, self._challenge(addr), hello.nonce, self.sealer
        )
        self.welcomes += 1
        try:
            self.sock.sendto(data, addr)
        except OSError:
            pass

    # -- receiving -------------------------------------------------------------------------

    def poll(self, deadline: float, want: int = -1) -> bool:
        """Receive until ``deadline`` (``time.monotonic`` seconds) or until command ``want``.

        The clock is looked at after every :data:`_BATCH` datagrams, so that a flood cannot
        hold the vehicle past its deadline by more than one batch: what is still queued waits
        for the next call (pacing first).

        Returns:
            True when command ``want`` (>= 0) has been accepted.
        """
        sock, view, buf = self.sock, self._view, self._buf
        ledger = self.ledger
        while True:
            drained = False
            for _ in range(_BATCH):
                try:
                    n, addr = sock.recvfrom_into(buf, _RECV_BUFFER)
                except (BlockingIOError, InterruptedError):
                    drained = True
                    break
                except OSError:  # e.g. ICMP port unreachable reported on the socket
                    continue
                self._handle(view[:n], addr)
            if want >= 0 and ledger is not None and ledger.recv_cycle[want] >= 0:
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            if drained:
                try:
                    select.select([sock], [], [], remaining)
                except InterruptedError:
                    pass

    def _handle(self, data: memoryview, addr: tuple) -> None:
        """Check one datagram: framing and seal, then session and peer, then its kind."""
        frame = P.open_frame(data, self.key)
        if isinstance(frame, P.Reject):
            self.rejected[frame.value] += 1
            return
        addr = addr[:2]
        if self.version == 1:
            self._handle_v1(frame, addr)
            return
        if not self.ready:
            if frame.kind == P.Kind.HELLO:
                msg = P.parse(frame)
                if isinstance(msg, P.Reject):
                    self.rejected[msg.value] += 1
                else:
                    self._answer_hello(addr, msg.body)  # type: ignore[arg-type]
                return
            if frame.kind != P.Kind.READY:
                self.rejected["unknown_peer"] += 1  # nothing but HELLO and READY before a session
                return
            if frame.session != self.session:
                self.rejected["wrong_session"] += 1
                return
            msg = P.parse(frame)
            if isinstance(msg, P.Reject):
                self.rejected[msg.value] += 1
                return
            ready: P.Ready = msg.body  # type: ignore[assignment]
            if not hmac.compare_digest(ready.vehicle_nonce, self._challenge(addr)):
                self.rejected["wrong_session"] += 1  # not the challenge this address was given
                return
            self._window.accept(frame.counter)
            self.peer, self.client_name, self.ready = addr, ready.name, True
            return
        if addr != self.peer:
            self.rejected["unknown_peer"] += 1
            return
        if frame.session != self.session and frame.kind != P.Kind.HELLO:
            self.rejected["wrong_session"] += 1
            return
        if not self._window.accept(frame.counter):
            self.rejected["replayed"] += 1
            return
        self._kind(frame)

    def _handle_v1(self, frame: P.Frame, addr: tuple[str, int]) -> None:
        """Version 1 (no key, loopback): the first HELLO binds its sender."""
        if self.peer is None:
            if frame.kind != P.Kind.HELLO:
                self.rejected["unknown_peer"] += 1  # nothing but HELLO before a session exists
                return
            msg = P.parse(frame)
            if isinstance(msg, P.Reject):
                self.rejected[msg.value] += 1
                return
            self.peer, self.client_name = addr, msg.body.name  # type: ignore[union-attr]
            self.send(self._welcome_v1)
            return
        if addr != self.peer:
            self.rejected["unknown_peer"] += 1
            return
        if frame.session != self.session and frame.kind != P.Kind.HELLO:
            self.rejected["wrong_session"] += 1
            return
        self._kind(frame)

    def _kind(self, frame: P.Frame) -> None:
        """A datagram of the bound peer and session, by its kind."""
        kind = frame.kind
        if kind == P.Kind.HELLO:
            self.ignored["hello"] += 1
            if self.version == 1 and not self.ready:
                self.send(self._welcome_v1)
            return
        if kind == P.Kind.READY:
            if self.ready:
                self.ignored["ready"] += 1
            self.ready = True
            return
        if kind not in (P.Kind.COMMAND, P.Kind.FAULT):
            self.rejected["malformed"] += 1  # a kind the vehicle never receives, or unknown
            return
        msg = P.parse(frame)
        if isinstance(msg, P.Reject):
            self.rejected[msg.value] += 1
            return
        if kind == P.Kind.FAULT:
            if self.fault is None:
                self.fault = msg.body  # type: ignore[assignment]
            else:
                self.ignored["fault"] += 1
            return
        self._accept(msg, bool(frame.flags & P.FLAG_NO_COMMAND))

    def _accept(self, msg: P.Decoded, no_command: bool) -> None:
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
        if no_command and (self.no_command_step < 0 or k < self.no_command_step):
            self.no_command_step = k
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
        """Send to the peer (nothing before one is bound); a full or refused socket drops it."""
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
