"""The wire format between vehicle and cloud: fixed-size, little-endian, versioned datagrams.

Every datagram is exactly :data:`PACKET_SIZE` bytes: a 32-byte header, a kind-specific body
padded with zeros, and a seal over everything before it. Version 2 seals with an HMAC-SHA256
tag under a pre-shared key, truncated to :data:`TAG_SIZE` bytes; version 1 with a CRC-32, which
detects corruption, not forgery (accepted only where no key is given). ``docs/protocol.md`` is
the reference a controller in another language is written against; this module is its
implementation. A datagram is checked in two stages, so that every rejection has exactly one
reason (:class:`Reject`) in the documented order: :func:`open_frame` checks the framing and the
seal, the receiver then checks the session and the peer, and :func:`parse` the body of the kind.

Header (offsets in bytes)::

    0  magic           4s   b"TBCC"
    4  version         u16  1 or 2
    6  kind            u8   Kind
    7  flags           u8   FLAG_NO_COMMAND on a COMMAND, else 0
    8  session         u64  chosen by the vehicle, 0 in HELLO
    16 seq             u32  the vehicle's control step k
    20 counter         u32  version 2: the sender's datagram number in the session (from 1)
    24 vehicle_time_ns i64  the vehicle's monotonic clock when it sent the measurement k
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import math
import os
import struct
import zlib
from dataclasses import dataclass

import numpy as np

__all__ = [
    "END_REASONS",
    "FLAG_NO_COMMAND",
    "HEADER",
    "KEY_MIN",
    "MAGIC",
    "NONCE_SIZE",
    "PACKET_SIZE",
    "PREVIEW_LEN",
    "PROTOCOL_VERSION",
    "TAG_SIZE",
    "Command",
    "Decoded",
    "End",
    "EndReason",
    "Fault",
    "Frame",
    "Hello",
    "Kind",
    "Measurement",
    "Ready",
    "Reject",
    "ReplayWindow",
    "Sealer",
    "Welcome",
    "decode",
    "encode_command",
    "encode_end",
    "encode_fault",
    "encode_hello",
    "encode_measurement",
    "encode_ready",
    "encode_welcome",
    "new_nonce",
    "open_frame",
    "parse",
    "printable",
    "seal",
]

MAGIC = b"TBCC"
PROTOCOL_VERSION = 2  # the version a keyed link speaks; 1 is the unkeyed one
PACKET_SIZE = 432  # [bytes] every kind and version, padded
TAG_SIZE = 16  # [bytes] HMAC-SHA256 truncated (version 2), at PACKET_SIZE - TAG_SIZE
NONCE_SIZE = 16  # [bytes] the challenges of the handshake
KEY_MIN = 16  # [bytes] the shortest pre-shared key accepted
PREVIEW_LEN = 40  # planned curvature at steps k, k+1, …, k+39 on every measurement
FLAG_NO_COMMAND = 1  # COMMAND flags bit: the controller produced no finite command

HEADER = struct.Struct("<4sHBBQIIq")  # 32 bytes
_SEALED = {1: PACKET_SIZE - 4, 2: PACKET_SIZE - TAG_SIZE}  # bytes covered by the seal
_BODY_SIZE = PACKET_SIZE - TAG_SIZE - HEADER.size  # 384: the bodies fit either version
# Bodies, each padded to the seal.
_HELLO = struct.Struct("<32s16s")  # client name (UTF-8, zero padded), cloud nonce
_WELCOME = struct.Struct("<IIdddd16s16s")  # n_steps, preview_len, T_c, speed, station0, S, nonces
_READY = struct.Struct("<16s16s32s")  # vehicle nonce, cloud nonce (as WELCOME gave), name
_MEASUREMENT = struct.Struct(f"<iI4dddd{PREVIEW_LEN}d")  # stamp, 0, y, v, a_x, station, preview
_COMMAND = struct.Struct("<dd4diIdqq")  # steer, accel, pred, d_O, 0, ctrl_us, recv, send
_END = struct.Struct("<II128s")  # reason, steps run, why (UTF-8)
_FAULT = struct.Struct("<iI256s")  # step, 0, the error (UTF-8)
_CRC = struct.Struct("<I")
assert _MEASUREMENT.size <= _BODY_SIZE


class Kind(enum.IntEnum):
    """What a datagram is (``kind`` byte of the header)."""

    HELLO = 1  # cloud → vehicle: asks for a session
    WELCOME = 2  # vehicle → cloud: the session id, the challenge and the run's constants
    READY = 3  # cloud → vehicle: the answer to the challenge; binds the session
    MEASUREMENT = 4  # vehicle → cloud: one per control step
    COMMAND = 5  # cloud → vehicle: the answer to a measurement
    END = 6  # vehicle → cloud: the run is over, and why
    FAULT = 7  # cloud → vehicle: the controller failed; the run cannot go on


class EndReason(enum.IntEnum):
    """Why a run ended (END ``reason``); 1 is version 1's only early end."""

    COMPLETED = 0  # every planned step ran
    ENDED_EARLY = 1  # interrupted (a signal), or any other early end
    DIVERGED = 2  # the car left the road or a state turned non-finite
    NO_FINITE_COMMAND = 3  # the controller produced no finite command
    LINK_LOST = 4  # no valid command for too long
    CLOUD_FAULT = 5  # the cloud said FAULT
    LATE = 6  # (reserved) the vehicle could not keep its clock


END_REASONS = {r.value: r.name.lower() for r in EndReason}


class Reject(enum.Enum):
    """Why a datagram was rejected.

    The checks run in this order: framing, seal, then the receiver's session/peer checks,
    then the kind's body.
    """

    TRUNCATED = "truncated"  # shorter than the header's first 6 bytes, or than PACKET_SIZE
    MALFORMED = "malformed"  # bad magic, bad CRC-32 (v1), unknown kind, bad body
    WRONG_VERSION = "wrong_version"  # a version this receiver does not accept
    OVERSIZED = "oversized"  # longer than PACKET_SIZE
    UNAUTHENTICATED = "unauthenticated"  # version 2 with a tag the key does not give
    UNKNOWN_PEER = "unknown_peer"  # not from the bound peer, or no session bound yet
    WRONG_SESSION = "wrong_session"  # another session id, or a READY not over its challenge
    REPLAYED = "replayed"  # a datagram number already seen, or a step already answered


def new_nonce() -> bytes:
    """A fresh challenge, from the operating system's random source."""
    return os.urandom(NONCE_SIZE)


class Sealer:
    """One side's sending half of a link: its key (None: version 1) and datagram counter.

    Args:
        key: the pre-shared key (at least :data:`KEY_MIN` bytes) for version 2; None for
            version 1 (a CRC-32, no authentication).
    """

    def __init__(self, key: bytes | None = None) -> None:
        if key is not None and len(key) < KEY_MIN:
            raise ValueError(f"key: at least {KEY_MIN} bytes, got {len(key)}")
        self.key = key
        self.version = 2 if key is not None else 1
        self.counter = 0

    def pack(
        self, kind: Kind, session: int, seq: int, vehicle_time_ns: int, body: bytes, flags: int = 0
    ) -> bytes:
        """The sealed datagram; version 2 numbers it with the next counter value."""
        if self.version == 2:
            self.counter = (self.counter + 1) & 0xFFFFFFFF
        head = HEADER.pack(
            MAGIC, self.version, int(kind), flags, session, seq, self.counter, vehicle_time_ns
        )
        data = head + body + bytes(_SEALED[self.version] - HEADER.size - len(body))
        return data + seal(data, self.key)


def seal(data: bytes, key: bytes | None) -> bytes:
    """The seal of ``data`` (the first bytes of a datagram): the tag, or the CRC-32 without key."""
    if key is None:
        return _CRC.pack(zlib.crc32(data))
    return hmac.digest(key, data, hashlib.sha256)[:TAG_SIZE]


class ReplayWindow:
    """The datagram numbers seen from one sender: each accepted once, reordering tolerated.

    The window of RFC 4303 (IPsec ESP), 64 numbers wide: a number above the highest seen is
    new; one within the 64 below it is new once; anything older is a replay.
    """

    WIDTH = 64

    def __init__(self) -> None:
        self.highest = 0
        self._seen = 0  # bit i: number highest - i was seen

    def accept(self, counter: int) -> bool:
        """True (and remembered) when ``counter`` was not seen before and is not too old."""
        if counter > self.highest:
            shift = counter - self.highest
            self._seen = ((self._seen << shift) | 1) & ((1 << self.WIDTH) - 1)
            self.highest = counter
            return True
        back = self.highest - counter
        if counter == 0 or back >= self.WIDTH or (self._seen >> back) & 1:
            return False
        self._seen |= 1 << back
        return True


@dataclass(frozen=True)
class Frame:
    """A datagram whose framing and seal are good: the header, and the datagram itself.

    Attributes:
        version: 1 or 2.
        kind: the kind byte (not yet checked to be a known kind).
        flags: the flags byte.
        session: the session id.
        seq: the control step.
        counter: the sender's datagram number (0 in version 1).
        vehicle_time_ns: the vehicle timestamp [ns].
        data: the whole datagram.
    """

    version: int
    kind: int
    flags: int
    session: int
    seq: int
    counter: int
    vehicle_time_ns: int
    data: bytes


@dataclass(frozen=True)
class Welcome:
    """The constants of a run, sent by the vehicle when a session starts.

    Attributes:
        n_steps: the run's planned number of control steps.
        preview_len: entries of the curvature preview on each measurement.
        period: the control period T_c [s] (simulated time).
        speed: the nominal speed [m/s].
        station0: arc length of the vehicle on its path at step 0 [m]; the plan is
            ``curvature(station0 + speed * period * k)``.
        speedup: how many times faster than real time the vehicle runs.
        vehicle_nonce: the vehicle's challenge, which READY returns (version 2).
        cloud_nonce: the nonce of the HELLO this WELCOME answers (version 2).
    """

    n_steps: int
    preview_len: int
    period: float
    speed: float
    station0: float
    speedup: float
    vehicle_nonce: bytes = bytes(NONCE_SIZE)
    cloud_nonce: bytes = bytes(NONCE_SIZE)


@dataclass(frozen=True)
class Hello:
    """A HELLO's body.

    Attributes:
        name: the client's name, printable characters only.
        nonce: the cloud's challenge.
    """

    name: str
    nonce: bytes


@dataclass(frozen=True)
class Ready:
    """A READY's body.

    Attributes:
        vehicle_nonce: the challenge of the WELCOME it answers.
        cloud_nonce: the nonce of the cloud's HELLO.
        name: the client's name, printable characters only (version 2; empty in version 1).
    """

    vehicle_nonce: bytes
    cloud_nonce: bytes
    name: str


@dataclass(frozen=True)
class End:
    """An END's body.

    Attributes:
        reason: an :class:`EndReason` value (other values: unknown, from a later version).
        steps: the steps run.
        why: the vehicle's stop reason in words (empty when completed).
    """

    reason: int
    steps: int
    why: str


@dataclass(frozen=True)
class Fault:
    """A FAULT's body.

    Attributes:
        step: the step whose command the controller could not compute.
        error: the error, ``Type: message at file:line``.
    """

    step: int
    error: str


@dataclass(frozen=True)
class Measurement:
    """One uplink packet's body.

    Attributes:
        stamp: the step the measurement was sampled at; -1 when none has reached the cloud
            side of the emulated uplink yet (``y`` is then zero).
        y: (4,) measured [β, r, ψ_L, y_L] [rad, rad/s, rad, m].
        v: longitudinal speed [m/s].
        a_x: longitudinal acceleration [m/s²] (NaN where the plant does not provide it).
        station: arc length of the vehicle on its path when sending [m].
        preview: (PREVIEW_LEN,) planned curvature at steps seq, seq+1, … [1/m].
    """

    stamp: int
    y: np.ndarray
    v: float
    a_x: float
    station: float
    preview: np.ndarray


@dataclass(frozen=True)
class Command:
    """One downlink packet's body.

    Attributes:
        steer: the steering command u(k) [rad].
        accel: the acceleration demand [m/s²]; NaN for none (lateral control only).
        prediction: (4,) the controller's predicted [β, r, ψ_L, y_L] at the actuation instant
            (NaN where it makes none).
        output_delay: the d^O the controller used [steps] (-1: none).
        controller_us: the controller's computing time for this step [µs] (NaN: unknown).
        cloud_recv_ns: the cloud's monotonic clock when the measurement arrived [ns] (0: unknown).
        cloud_send_ns: the cloud's monotonic clock when the command left [ns] (0: unknown).
    """

    steer: float
    accel: float = math.nan
    prediction: tuple[float, float, float, float] = (math.nan,) * 4
    output_delay: int = -1
    controller_us: float = math.nan
    cloud_recv_ns: int = 0
    cloud_send_ns: int = 0


@dataclass(frozen=True)
class Decoded:
    """A datagram that passed every format check.

    Attributes:
        kind: what it is.
        session: the session id of the header.
        seq: the control step of the header.
        vehicle_time_ns: the vehicle timestamp of the header [ns].
        body: the decoded body (:class:`Welcome`, :class:`Measurement`, :class:`Command`,
            :class:`Hello`, :class:`Ready`, :class:`End`, :class:`Fault`).
    """

    kind: Kind
    session: int
    seq: int
    vehicle_time_ns: int
    body: object


def _sealer(sealer: Sealer | None) -> Sealer:
    return sealer if sealer is not None else Sealer()


def encode_hello(
    name: str = "", nonce: bytes = bytes(NONCE_SIZE), sealer: Sealer | None = None
) -> bytes:
    """HELLO: the cloud asks for a session.

    ``name`` (≤ 32 bytes UTF-8) names the client; ``nonce`` is its challenge, echoed by the
    WELCOME that answers it.
    """
    body = _HELLO.pack(name.encode()[:32], nonce)
    return _sealer(sealer).pack(Kind.HELLO, 0, 0, 0, body)


def encode_welcome(
    session: int,
    w: Welcome,
    vehicle_nonce: bytes = bytes(NONCE_SIZE),
    cloud_nonce: bytes = bytes(NONCE_SIZE),
    sealer: Sealer | None = None,
) -> bytes:
    """WELCOME: the vehicle's answer to a HELLO: the session id, its challenge, the run."""
    body = _WELCOME.pack(
        w.n_steps, w.preview_len, w.period, w.speed, w.station0, w.speedup, vehicle_nonce,
        cloud_nonce,
    )  # fmt: skip
    return _sealer(sealer).pack(Kind.WELCOME, session, 0, 0, body)


def encode_ready(
    session: int,
    vehicle_nonce: bytes = bytes(NONCE_SIZE),
    cloud_nonce: bytes = bytes(NONCE_SIZE),
    name: str = "",
    sealer: Sealer | None = None,
) -> bytes:
    """READY: the cloud is set up; tagged over the session and the vehicle's challenge.

    ``name`` (≤ 32 bytes UTF-8) is the client's name the run is recorded under (version 2).
    """
    body = _READY.pack(vehicle_nonce, cloud_nonce, name.encode()[:32])
    return _sealer(sealer).pack(Kind.READY, session, 0, 0, body)


def encode_end(
    session: int, seq: int, reason: int = 0, why: str = "", sealer: Sealer | None = None
) -> bytes:
    """END: the run is over after ``seq`` steps; ``reason`` an :class:`EndReason`, ``why`` text."""
    body = _END.pack(int(reason), seq, why.encode()[:128])
    return _sealer(sealer).pack(Kind.END, session, seq, 0, body)


def encode_fault(session: int, step: int, error: str, sealer: Sealer | None = None) -> bytes:
    """FAULT: the controller failed at ``step`` with ``error``; the vehicle ends the run."""
    body = _FAULT.pack(step, 0, error.encode()[:256])
    return _sealer(sealer).pack(Kind.FAULT, session, max(step, 0), 0, body)


def encode_measurement(
    session: int,
    seq: int,
    vehicle_time_ns: int,
    stamp: int,
    y: np.ndarray,
    v: float,
    a_x: float,
    station: float,
    preview: np.ndarray,
    sealer: Sealer | None = None,
) -> bytes:
    """MEASUREMENT k: the freshest sample the emulated uplink delivers at step ``seq``."""
    body = _MEASUREMENT.pack(stamp, 0, *y, v, a_x, station, *preview)
    return _sealer(sealer).pack(Kind.MEASUREMENT, session, seq, vehicle_time_ns, body)


def encode_command(
    session: int, seq: int, vehicle_time_ns: int, c: Command, sealer: Sealer | None = None
) -> bytes:
    """COMMAND k: the answer to MEASUREMENT k, echoing its vehicle timestamp.

    A non-finite ``c.steer`` is sent as "no finite command" (:data:`FLAG_NO_COMMAND`, steer
    NaN): the controller's verdict reaches the vehicle instead of a substitute value.
    """
    finite = math.isfinite(c.steer)
    body = _COMMAND.pack(
        c.steer if finite else math.nan,
        c.accel,
        *c.prediction,
        c.output_delay,
        0,
        c.controller_us,
        c.cloud_recv_ns,
        c.cloud_send_ns,
    )
    flags = 0 if finite else FLAG_NO_COMMAND
    return _sealer(sealer).pack(Kind.COMMAND, session, seq, vehicle_time_ns, body, flags)


def open_frame(data: bytes | memoryview, key: bytes | None = None) -> Frame | Reject:
    """Check a datagram's framing and seal; the first failed check is the reason.

    In order: at least 6 bytes (``truncated``); magic (``malformed``); the version this
    receiver speaks, 2 with a key and 1 without (``wrong_version``); length = PACKET_SIZE
    (shorter ``truncated``, longer ``oversized``); the seal: the tag (``unauthenticated``) or the
    CRC-32 (``malformed``).
    """
    n = len(data)
    if n < 6:
        return Reject.TRUNCATED
    if data[:4] != MAGIC:
        return Reject.MALFORMED
    version = data[4] | (data[5] << 8)
    if version != (1 if key is None else 2):
        return Reject.WRONG_VERSION
    if n < PACKET_SIZE:
        return Reject.TRUNCATED
    if n > PACKET_SIZE:
        return Reject.OVERSIZED
    raw = bytes(data)
    end = _SEALED[version]
    if key is None:
        if zlib.crc32(raw[:end]) != _CRC.unpack_from(raw, end)[0]:
            return Reject.MALFORMED
    elif not hmac.compare_digest(hmac.digest(key, raw[:end], hashlib.sha256)[:TAG_SIZE], raw[end:]):
        return Reject.UNAUTHENTICATED
    _, _, kind, flags, session, seq, counter, vtime = HEADER.unpack_from(raw, 0)
    return Frame(version, kind, flags, session, seq, counter if version == 2 else 0, vtime, raw)


def parse(frame: Frame) -> Decoded | Reject:
    """The body of a frame by its kind; ``malformed`` for an unknown kind or a bad body.

    A COMMAND's steer must be finite unless it says "no finite command"
    (:data:`FLAG_NO_COMMAND`); a WELCOME's constants must be finite with steps to run.
    """
    data, kind, off = frame.data, frame.kind, HEADER.size
    if kind == Kind.COMMAND:
        f = _COMMAND.unpack_from(data, off)
        no_command = bool(frame.flags & FLAG_NO_COMMAND)
        if math.isfinite(f[0]) == no_command:
            return Reject.MALFORMED
        body: object = Command(f[0], f[1], tuple(f[2:6]), f[6], f[8], f[9], f[10])
    elif kind == Kind.MEASUREMENT:
        f = _MEASUREMENT.unpack_from(data, off)
        body = Measurement(
            f[0], np.array(f[2:6]), f[6], f[7], f[8], np.array(f[9 : 9 + PREVIEW_LEN])
        )
    elif kind == Kind.WELCOME:
        f = _WELCOME.unpack_from(data, off)
        if f[0] == 0 or not all(math.isfinite(x) for x in f[2:6]):
            return Reject.MALFORMED
        body = Welcome(*f[:6], vehicle_nonce=f[6], cloud_nonce=f[7])
    elif kind == Kind.HELLO:
        name, nonce = _HELLO.unpack_from(data, off)
        body = Hello(printable(name), nonce)
    elif kind == Kind.READY:
        vehicle_nonce, cloud_nonce, name = _READY.unpack_from(data, off)
        body = Ready(vehicle_nonce, cloud_nonce, printable(name))
    elif kind == Kind.END:
        reason, steps, why = _END.unpack_from(data, off)
        body = End(reason, steps, printable(why))
    elif kind == Kind.FAULT:
        step, _, error = _FAULT.unpack_from(data, off)
        body = Fault(step, printable(error))
    else:
        return Reject.MALFORMED
    return Decoded(Kind(kind), frame.session, frame.seq, frame.vehicle_time_ns, body)


def decode(data: bytes | memoryview, key: bytes | None = None) -> Decoded | Reject:
    """:func:`open_frame` then :func:`parse`: one datagram checked and decoded in full."""
    frame = open_frame(data, key)
    return frame if isinstance(frame, Reject) else parse(frame)


def printable(raw: bytes) -> str:
    """UTF-8 text of a zero-padded field, without control characters (NUL, newline, …)."""
    text = raw.rstrip(b"\0").decode(errors="replace")
    return "".join(c for c in text if c.isprintable())
