"""The wire format: round trips, and one reason for every kind of bad datagram."""

from __future__ import annotations

import math
import struct
import zlib

import numpy as np
import pytest

from testbed.network.udp import protocol as P


def _measurement(seq: int = 7) -> bytes:
    preview = np.linspace(0.0, 0.01, P.PREVIEW_LEN)
    y = np.array([0.01, -0.02, 0.03, 1.0])
    return P.encode_measurement(42, seq, 123456789, seq - 4, y, 5.0, math.nan, 12.5, preview)


def test_every_kind_round_trips_at_the_fixed_size():
    w = P.Welcome(400, P.PREVIEW_LEN, 0.05, 5.0, 24.95, 4.0)
    c = P.Command(0.125, math.nan, (1.0, 2.0, 3.0, 4.0), 5, 17.5, 10, 20)
    packets = {
        P.Kind.HELLO: P.encode_hello("proposed"),
        P.Kind.WELCOME: P.encode_welcome(42, w),
        P.Kind.READY: P.encode_ready(42),
        P.Kind.MEASUREMENT: _measurement(),
        P.Kind.COMMAND: P.encode_command(42, 7, 123456789, c),
        P.Kind.END: P.encode_end(42, 400),
    }
    for kind, data in packets.items():
        assert len(data) == P.PACKET_SIZE
        msg = P.decode(data)
        assert isinstance(msg, P.Decoded) and msg.kind == kind
    assert P.decode(packets[P.Kind.HELLO]).body == "proposed"
    assert P.decode(packets[P.Kind.WELCOME]).body == w
    got = P.decode(packets[P.Kind.COMMAND])
    assert (got.session, got.seq, got.vehicle_time_ns) == (42, 7, 123456789)
    assert got.body.steer == 0.125 and got.body.prediction == (1.0, 2.0, 3.0, 4.0)
    assert math.isnan(got.body.accel) and got.body.output_delay == 5
    m = P.decode(packets[P.Kind.MEASUREMENT]).body
    assert m.stamp == 3 and m.y[3] == 1.0 and m.station == 12.5 and m.preview[-1] == 0.01


def test_the_documented_offsets_hold():
    data = _measurement(seq=9)
    assert data[:4] == b"TBCC"
    assert struct.unpack_from("<H", data, 4)[0] == P.PROTOCOL_VERSION
    assert data[6] == P.Kind.MEASUREMENT
    assert struct.unpack_from("<Q", data, 8)[0] == 42
    assert struct.unpack_from("<I", data, 16)[0] == 9
    assert struct.unpack_from("<q", data, 24)[0] == 123456789
    assert struct.unpack_from("<i", data, 32)[0] == 5  # the measurement's stamp
    assert struct.unpack_from("<4d", data, 40) == (0.01, -0.02, 0.03, 1.0)
    assert struct.unpack_from("<I", data, P.PACKET_SIZE - 4)[0] == zlib.crc32(data[:-4])


def _with_crc(data: bytes) -> bytes:
    return data[:-4] + struct.pack("<I", zlib.crc32(data[:-4]))


@pytest.mark.parametrize(
    ("mutate", "reason"),
    [
        (lambda d: d[:3], P.Reject.TRUNCATED),
        (lambda d: d[:100], P.Reject.TRUNCATED),
        (lambda d: d + b"\0", P.Reject.OVERSIZED),
        (lambda d: b"XBCC" + d[4:], P.Reject.MALFORMED),
        (lambda d: d[:4] + struct.pack("<H", 2) + d[6:], P.Reject.WRONG_VERSION),
        (lambda d: d[:50] + bytes([d[50] ^ 1]) + d[51:], P.Reject.MALFORMED),  # checksum
        (lambda d: _with_crc(d[:6] + bytes([99]) + d[7:]), P.Reject.MALFORMED),  # kind
        (
            lambda d: _with_crc(d[:32] + struct.pack("<d", math.nan) + d[40:]),
            P.Reject.MALFORMED,
        ),  # a non-finite steering command
    ],
)
def test_bad_datagrams_are_rejected_with_their_reason(mutate, reason):
    good = P.encode_command(42, 7, 1, P.Command(0.1))
    assert P.decode(mutate(good)) is reason


def test_random_bytes_never_raise():
    rng = np.random.default_rng(0)
    for _ in range(2000):
        n = int(rng.integers(0, 2 * P.PACKET_SIZE))
        assert isinstance(P.decode(rng.bytes(n)), P.Reject)
