"""The wire format: round trips, and one reason for every kind of bad datagram."""

from __future__ import annotations

import hashlib
import hmac
import math
import struct
import zlib

import numpy as np
import pytest

from testbed.network.udp import protocol as P

KEY = b"0123456789abcdef0123456789abcdef"


def _measurement(seq: int = 7, sealer: P.Sealer | None = None) -> bytes:
    preview = np.linspace(0.0, 0.01, P.PREVIEW_LEN)
    y = np.array([0.01, -0.02, 0.03, 1.0])
    return P.encode_measurement(
        42, seq, 123456789, seq - 4, y, 5.0, math.nan, 12.5, preview, sealer
    )


@pytest.mark.parametrize("key", [None, KEY])
def test_every_kind_round_trips_at_the_fixed_size(key):
    s = P.Sealer(key)
    w = P.Welcome(400, P.PREVIEW_LEN, 0.05, 5.0, 24.95, 4.0, b"v" * 16, b"c" * 16)
    c = P.Command(0.125, math.nan, (1.0, 2.0, 3.0, 4.0), 5, 17.5, 10, 20)
    packets = {
        P.Kind.HELLO: P.encode_hello("proposed", b"n" * 16, s),
        P.Kind.WELCOME: P.encode_welcome(42, w, w.vehicle_nonce, w.cloud_nonce, s),
        P.Kind.READY: P.encode_ready(42, b"v" * 16, b"c" * 16, "proposed", s),
        P.Kind.MEASUREMENT: _measurement(sealer=s),
        P.Kind.COMMAND: P.encode_command(42, 7, 123456789, c, s),
        P.Kind.END: P.encode_end(42, 106, P.EndReason.DIVERGED, "|y_L| > 5 m at step 105", s),
        P.Kind.FAULT: P.encode_fault(42, 15, "RuntimeError: boom at ctl.py:3", s),
    }
    for kind, data in packets.items():
        assert len(data) == P.PACKET_SIZE
        msg = P.decode(data, key)
        assert isinstance(msg, P.Decoded) and msg.kind == kind
    assert P.decode(packets[P.Kind.HELLO], key).body == P.Hello("proposed", b"n" * 16)
    assert P.decode(packets[P.Kind.WELCOME], key).body == w
    assert P.decode(packets[P.Kind.READY], key).body == P.Ready(b"v" * 16, b"c" * 16, "proposed")
    assert P.decode(packets[P.Kind.END], key).body == P.End(2, 106, "|y_L| > 5 m at step 105")
    assert P.decode(packets[P.Kind.FAULT], key).body.error == "RuntimeError: boom at ctl.py:3"
    got = P.decode(packets[P.Kind.COMMAND], key)
    assert (got.session, got.seq, got.vehicle_time_ns) == (42, 7, 123456789)
    assert got.body.steer == 0.125 and got.body.prediction == (1.0, 2.0, 3.0, 4.0)
    assert math.isnan(got.body.accel) and got.body.output_delay == 5
    m = P.decode(packets[P.Kind.MEASUREMENT], key).body
    assert m.stamp == 3 and m.y[3] == 1.0 and m.station == 12.5 and m.preview[-1] == 0.01
    # Each version is read only by a receiver of that version.
    other = KEY if key is None else None
    assert P.decode(packets[P.Kind.COMMAND], other) is P.Reject.WRONG_VERSION


def test_the_documented_offsets_hold():
    s = P.Sealer(KEY)
    _measurement(sealer=s)  # counter 1
    data = _measurement(seq=9, sealer=s)
    assert data[:4] == b"TBCC"
    assert struct.unpack_from("<H", data, 4)[0] == 2 == P.PROTOCOL_VERSION
    assert data[6] == P.Kind.MEASUREMENT and data[7] == 0
    assert struct.unpack_from("<Q", data, 8)[0] == 42
    assert struct.unpack_from("<I", data, 16)[0] == 9
    assert struct.unpack_from("<I", data, 20)[0] == 2  # the sender's datagram counter
    assert struct.unpack_from("<q", data, 24)[0] == 123456789
    assert struct.unpack_from("<i", data, 32)[0] == 5  # the measurement's stamp
    assert struct.unpack_from("<4d", data, 40) == (0.01, -0.02, 0.03, 1.0)
    tag = hmac.new(KEY, data[:416], hashlib.sha256).digest()[:16]
    assert data[416:] == tag
    v1 = _measurement(seq=9)
    assert struct.unpack_from("<H", v1, 4)[0] == 1
    assert struct.unpack_from("<I", v1, 20)[0] == 0
    assert struct.unpack_from("<I", v1, P.PACKET_SIZE - 4)[0] == zlib.crc32(v1[:-4])
    # Offsets of the handshake bodies.
    w = P.Welcome(400, 40, 0.05, 5.0, 24.95, 4.0)
    welcome = P.encode_welcome(42, w, b"v" * 16, b"c" * 16, s)
    assert welcome[72:88] == b"v" * 16 and welcome[88:104] == b"c" * 16
    ready = P.encode_ready(42, b"v" * 16, b"c" * 16, "me", s)
    assert ready[32:48] == b"v" * 16 and ready[48:64] == b"c" * 16 and ready[64:66] == b"me"
    hello = P.encode_hello("me", b"n" * 16, s)
    assert hello[32:34] == b"me" and hello[64:80] == b"n" * 16
    nan = P.encode_command(42, 3, 0, P.Command(math.nan), s)
    assert nan[7] == P.FLAG_NO_COMMAND and math.isnan(struct.unpack_from("<d", nan, 32)[0])
    end = P.encode_end(42, 106, P.EndReason.DIVERGED, "off the road", s)
    assert struct.unpack_from("<II", end, 32) == (2, 106) and end[40:52] == b"off the road"


def _with_crc(data: bytes) -> bytes:
    return data[:-4] + struct.pack("<I", zlib.crc32(data[:-4]))


def _with_tag(data: bytes) -> bytes:
    return data[:-16] + hmac.digest(KEY, data[:-16], hashlib.sha256)[:16]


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
        ),  # a non-finite steering command not flagged as "no finite command"
    ],
)
def test_bad_version_1_datagrams_are_rejected_with_their_reason(mutate, reason):
    good = P.encode_command(42, 7, 1, P.Command(0.1))
    assert P.decode(mutate(good)) is reason


@pytest.mark.parametrize(
    ("mutate", "reason"),
    [
        (lambda d: d[:2], P.Reject.TRUNCATED),
        (lambda d: d[:4] + struct.pack("<H", 1) + d[6:], P.Reject.WRONG_VERSION),
        (lambda d: d[:4] + struct.pack("<H", 3) + d[6:200], P.Reject.WRONG_VERSION),
        (lambda d: d[:200], P.Reject.TRUNCATED),
        (lambda d: d + b"\0" * 8, P.Reject.OVERSIZED),
        (lambda d: d[:50] + bytes([d[50] ^ 1]) + d[51:], P.Reject.UNAUTHENTICATED),
        (lambda d: d[:-1] + bytes([d[-1] ^ 0x80]), P.Reject.UNAUTHENTICATED),
        (lambda d: _with_crc(d), P.Reject.UNAUTHENTICATED),  # a CRC is no tag
        (lambda d: _with_tag(d[:6] + bytes([99]) + d[7:]), P.Reject.MALFORMED),  # kind
        (lambda d: _with_tag(d[:7] + b"\0" + d[8:]), P.Reject.MALFORMED),  # NaN, no flag
    ],
)
def test_bad_version_2_datagrams_are_rejected_in_the_documented_order(mutate, reason):
    """Framing first (size, magic, version), then the tag, then the kind's body."""
    good = P.encode_command(42, 7, 1, P.Command(math.nan), P.Sealer(KEY))
    assert P.decode(good, KEY).body is not None
    assert P.decode(mutate(good), KEY) is reason


def test_a_wrong_key_is_unauthenticated():
    data = P.encode_command(42, 7, 1, P.Command(0.1), P.Sealer(b"x" * 32))
    assert P.decode(data, KEY) is P.Reject.UNAUTHENTICATED
    with pytest.raises(ValueError, match="at least 16 bytes"):
        P.Sealer(b"short")


def test_the_replay_window_accepts_each_number_once_and_tolerates_reordering():
    w = P.ReplayWindow()
    assert not w.accept(0)  # numbering starts at 1
    assert [w.accept(n) for n in (1, 3, 2, 3, 2, 1)] == [True, True, True, False, False, False]
    assert w.accept(100) and w.accept(40) and not w.accept(36) and not w.accept(40)
    assert not w.accept(1)


def test_random_bytes_never_raise():
    rng = np.random.default_rng(0)
    for _ in range(2000):
        n = int(rng.integers(0, 2 * P.PACKET_SIZE))
        assert isinstance(P.decode(rng.bytes(n)), P.Reject)
        data = b"TBCC\x02\x00" + rng.bytes(P.PACKET_SIZE - 6)
        assert P.decode(data, KEY) is P.Reject.UNAUTHENTICATED
