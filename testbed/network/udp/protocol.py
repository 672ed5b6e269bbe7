"""The wire format between vehicle and cloud: fixed-size, little-endian, versioned datagrams.

Every datagram is exactly :data:`PACKET_SIZE` bytes: a 32-byte header, a kind-specific body
padded with zeros, and a CRC-32 of everything before it. ``docs/protocol.md`` is the reference
a controller in another language is written against; this module is its implementation, and
:func:`decode` checks a datagram in the documented order, so that every rejection has exactly
one reason (:class:`Reject`).

Header (offsets in bytes)::

    0  magic           4s   b"TBCC"
    4  version         u16  PROTOCOL_VERSION
    6  kind            u8   Kind
    7  flags           u8   0 (reserved)
    8  session         u64  chosen by the vehicle, 0 in HELLO
    16 seq             u32  the vehicle's control step k
    20 reserved        u32  0
    24 vehicle_time_ns i64  the vehicle's monotonic clock when it sent the measurement k
"""

from __future__ import annotations

import enum
import math
import struct
import zlib
from dataclasses import dataclass

import numpy as np

__all__ = [
    "HEADER",
    "MAGIC",
    "PACKET_SIZE",
    "PREVIEW_LEN",
    "PROTOCOL_VERSION",
    "Command",
    "Decoded",
    "Kind",
    "Measurement",
    "Reject",
    "Welcome",
    "decode",
    "encode_command",
    "encode_end",
    "encode_hello",
    "encode_measurement",
    "encode_ready",
    "encode_welcome",
]

MAGIC = b"TBCC"
PROTOCOL_VERSION = 1
PACKET_SIZE = 432  # [bytes] every kind, padded; the last 4 bytes are the CRC-32
PREVIEW_LEN = 40  # planned curvature at steps k, k+1, …, k+39 on every measurement

HEADER = struct.Struct("<4sHBBQIIq")  # 32 bytes
_BODY_SIZE = PACKET_SIZE - HEADER.size - 4
# Bodies, each padded to _BODY_SIZE.
_HELLO = struct.Struct("<32s")  # client name, UTF-8, zero padded
_WELCOME = struct.Struct("<IIdddd")  # n_steps, preview_len, period, speed, station0, speedup
_MEASUREMENT = struct.Struct(f"<iI4dddd{PREVIEW_LEN}d")  # stamp, 0, y, v, a_x, station, preview
_COMMAND = struct.Struct("<dd4diIdqq")  # steer, accel, pred, d_O, 0, ctrl_us, recv, send
_END = struct.Struct("<II")  # reason, steps run
_CRC = struct.Struct("<I")


class Kind(enum.IntEnum):
    """What a datagram is (``kind`` byte of the header)."""

    HELLO = 1  # cloud → vehicle: asks for a session
    WELCOME = 2  # vehicle → cloud: the session id and the run's constants
    READY = 3  # cloud → vehicle: the controller is reset; the vehicle starts its clock
    MEASUREMENT = 4  # vehicle → cloud: one per control step
    COMMAND = 5  # cloud → vehicle: the answer to a measurement
    END = 6  # vehicle → cloud: the run is over


class Reject(enum.Enum):
    """Why a datagram was rejected, in the order the checks are made."""

    TRUNCATED = "truncated"  # shorter than the header's first 6 bytes, or than PACKET_SIZE
    MALFORMED = "malformed"  # bad magic, unknown kind, bad checksum, non-finite value
    WRONG_VERSION = "wrong_version"
    OVERSIZED = "oversized"  # longer than PACKET_SIZE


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
    """

    n_steps: int
    preview_len: int
    period: float
    speed: float
    station0: float
    speedup: float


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
            the client name for HELLO, the (reason, steps) pair for END, None for READY).
    """

    kind: Kind
    session: int
    seq: int
    vehicle_time_ns: int
    body: object


def _pack(kind: Kind, session: int, seq: int, vehicle_time_ns: int, body: bytes) -> bytes:
    head = HEADER.pack(MAGIC, PROTOCOL_VERSION, int(kind), 0, session, seq, 0, vehicle_time_ns)
    data = head + body + bytes(_BODY_SIZE - len(body))
    return data + _CRC.pack(zlib.crc32(data))


def encode_hello(name: str = "") -> bytes:
    """HELLO: the cloud asks for a session; ``name`` (≤ 32 bytes UTF-8) identifies it."""
    return _pack(Kind.HELLO, 0, 0, 0, _HELLO.pack(name.encode()[:32]))


def encode_welcome(session: int, w: Welcome) -> bytes:
    """WELCOME: the vehicle's answer to HELLO, with the session id and the run's constants."""
    body = _WELCOME.pack(w.n_steps, w.preview_len, w.period, w.speed, w.station0, w.speedup)
    return _pack(Kind.WELCOME, session, 0, 0, body)


def encode_ready(session: int) -> bytes:
    """READY: the cloud is set up; the vehicle starts its clock."""
    return _pack(Kind.READY, session, 0, 0, b"")


def encode_end(session: int, seq: int, reason: int = 0) -> bytes:
    """END: the run is over after ``seq`` steps (reason 0 done, 1 stopped early)."""
    return _pack(Kind.END, session, seq, 0, _END.pack(reason, seq))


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
) -> bytes:
    """MEASUREMENT k: the freshest sample the emulated uplink delivers at step ``seq``."""
    body = _MEASUREMENT.pack(stamp, 0, *y, v, a_x, station, *preview)
    return _pack(Kind.MEASUREMENT, session, seq, vehicle_time_ns, body)


def encode_command(session: int, seq: int, vehicle_time_ns: int, c: Command) -> bytes:
    """COMMAND k: the answer to MEASUREMENT k, echoing its vehicle timestamp."""
    body = _COMMAND.pack(
        c.steer,
        c.accel,
        *c.prediction,
        c.output_delay,
        0,
        c.controller_us,
        c.cloud_recv_ns,
        c.cloud_send_ns,
    )
    return _pack(Kind.COMMAND, session, seq, vehicle_time_ns, body)


def decode(data: bytes | memoryview) -> Decoded | Reject:
    """Check and decode one datagram; the first failed check is the reason of the rejection.

    The checks, in order: at least 6 bytes; magic; version; length = PACKET_SIZE (shorter is
    ``truncated``, longer ``oversized``); checksum; known kind; finite values.
    """
    n = len(data)
    if n < 6:
        return Reject.TRUNCATED
    if bytes(data[:4]) != MAGIC:
        return Reject.MALFORMED
    if int.from_bytes(data[4:6], "little") != PROTOCOL_VERSION:
        return Reject.WRONG_VERSION
    if n < PACKET_SIZE:
        return Reject.TRUNCATED
    if n > PACKET_SIZE:
        return Reject.OVERSIZED
    if zlib.crc32(data[: PACKET_SIZE - 4]) != _CRC.unpack_from(data, PACKET_SIZE - 4)[0]:
        return Reject.MALFORMED
    _, _, kind, _, session, seq, _, vtime = HEADER.unpack_from(data, 0)
    off = HEADER.size
    if kind == Kind.COMMAND:
        f = _COMMAND.unpack_from(data, off)
        if not math.isfinite(f[0]):
            return Reject.MALFORMED
        body: object = Command(f[0], f[1], tuple(f[2:6]), f[6], f[8], f[9], f[10])
    elif kind == Kind.MEASUREMENT:
        f = _MEASUREMENT.unpack_from(data, off)
        body = Measurement(
            f[0], np.array(f[2:6]), f[6], f[7], f[8], np.array(f[9 : 9 + PREVIEW_LEN])
        )
    elif kind == Kind.WELCOME:
        f = _WELCOME.unpack_from(data, off)
        if f[0] == 0 or not all(math.isfinite(x) for x in f[2:]):
            return Reject.MALFORMED
        body = Welcome(*f)
    elif kind == Kind.HELLO:
        body = _HELLO.unpack_from(data, off)[0].rstrip(b"\0").decode(errors="replace")
    elif kind == Kind.READY:
        body = None
    elif kind == Kind.END:
        body = _END.unpack_from(data, off)
    else:
        return Reject.MALFORMED
    return Decoded(Kind(kind), session, seq, vtime, body)
