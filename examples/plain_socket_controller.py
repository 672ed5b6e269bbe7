"""A cloud controller in plain Python: the standard library only, no testbed import.

Protocol version 2 (docs/protocol.md): every datagram tagged with HMAC-SHA256 under the
pre-shared key, a challenge in the handshake, a datagram counter against replays. State
feedback u = K y on the delayed measurement (the LQR gain of the paper's Table 2) plus a
curvature feed-forward from the preview, L * curvature with L the wheelbase l_f + l_r. The
protocol does not carry the vehicle's parameters (WELCOME gives the period, the speed and the
path's station, docs/protocol.md), so the wheelbase is read from the vehicle's parameter file,
the one the scenario's ``[plant] vehicle`` names (``testbed/assets/vehicles/NAME.toml``, keys
``[lateral] l_f`` and ``l_r``); by default the hatchback of the shipped scenarios, next to this
file in the checkout. Run it against a vehicle holding the same key:

    export TESTBED_UDP_KEY=$(python -c "import secrets; print(secrets.token_hex(32))")
    testbed vehicle paper-sim-near-zero --listen 127.0.0.1:47600 &
    python examples/plain_socket_controller.py 127.0.0.1:47600 \
        --vehicle testbed/assets/vehicles/hatchback.toml
"""

import argparse
import hashlib
import hmac
import os
import socket
import struct
import sys
import tomllib

SIZE, TAG, MAGIC, VERSION = 432, 16, b"TBCC", 2
HELLO, WELCOME, READY, MEASUREMENT, COMMAND, END = 1, 2, 3, 4, 5, 6
HEADER = struct.Struct("<4sHBBQIIq")  # magic, version, kind, flags, session, seq, counter, time
K = (-0.0309, -0.0210, -0.5149, -0.1810)  # on [beta, r, psi_L, y_L]
# The vehicle file of the shipped scenarios' hatchback, when this file is in the checkout.
HERE = os.path.dirname(os.path.abspath(__file__))
VEHICLE = os.path.normpath(os.path.join(HERE, "..", "testbed/assets/vehicles/hatchback.toml"))
PREVIEW_STEPS = 2  # the command acts about this many steps ahead
NAME = b"plain-socket"


class Link:
    """The key, this side's datagram counter and the highest counter seen from the vehicle."""

    def __init__(self, key):
        self.key, self.sent, self.seen = key, 0, 0

    def packet(self, kind, session=0, seq=0, vtime=0, body=b""):
        """A datagram: header, body padded with zeros, the tag (16 bytes of HMAC-SHA256)."""
        self.sent += 1
        data = HEADER.pack(MAGIC, VERSION, kind, 0, session, seq, self.sent, vtime) + body
        data += bytes(SIZE - TAG - len(data))
        return data + hmac.digest(self.key, data, hashlib.sha256)[:TAG]

    def parse(self, data):
        """(kind, session, seq, vehicle time, body) of an authentic, new datagram, else None."""
        if len(data) != SIZE or data[:4] != MAGIC or struct.unpack_from("<H", data, 4)[0] != 2:
            return None
        tag = hmac.digest(self.key, data[:-TAG], hashlib.sha256)[:TAG]
        if not hmac.compare_digest(tag, data[-TAG:]):
            return None
        _, _, kind, _, session, seq, counter, vtime = HEADER.unpack_from(data)
        if counter <= self.seen:  # a replay (or reordered: dropped, the next one is fresher)
            return None
        self.seen = counter
        return kind, session, seq, vtime, data[32:-TAG]


def read_wheelbase(path):
    """The wheelbase l_f + l_r [m] of a vehicle parameter file (``[lateral] l_f``, ``l_r``)."""
    try:
        with open(path, "rb") as f:
            lateral = tomllib.load(f).get("lateral", {})
    except (OSError, tomllib.TOMLDecodeError) as e:
        bad(f"--vehicle {path}: cannot be read as a vehicle file ({e})")
    total = 0.0
    for name in ("l_f", "l_r"):
        value = lateral.get(name) if isinstance(lateral, dict) else None
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            bad(f"--vehicle {path}: lateral.{name} is {value!r}; allowed: a number > 0 [m]")
        total += value
    return total


def bad(message):
    """Bad input: one line naming what is wrong, exit 2."""
    print(f"plain_socket_controller.py: {message}", file=sys.stderr)
    sys.exit(2)


def main(host, port, key, wheelbase):
    """Say HELLO, answer the challenge, answer every measurement with a command, leave at END."""
    link = Link(key)
    nonce = os.urandom(16)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.connect((host, port))
    sock.settimeout(0.25)
    session, ready, sent = None, b"", 0
    while True:
        if session is None:
            sock.send(link.packet(HELLO, body=NAME.ljust(32, b"\0") + nonce))
        try:
            msg = link.parse(sock.recv(SIZE + 1))
        except TimeoutError:
            if ready and not sent:
                sock.send(ready)  # READY may have been lost: again until a measurement comes
            continue
        if msg is None:
            continue
        kind, sess, seq, vtime, body = msg
        if kind == WELCOME and session is None and body[56:72] == nonce:
            session = sess  # body: run constants (40 bytes), vehicle nonce, our nonce
            ready = link.packet(READY, session, body=body[40:56] + nonce + NAME.ljust(32, b"\0"))
            sock.send(ready)
        elif kind == MEASUREMENT and sess == session:
            stamp = struct.unpack_from("<i", body, 0)[0]
            y = struct.unpack_from("<4d", body, 8)
            kappa = struct.unpack_from("<d", body, 64 + 8 * PREVIEW_STEPS)[0]
            u = sum(k * v for k, v in zip(K, y, strict=True)) if stamp >= 0 else 0.0
            u += wheelbase * kappa  # steady-state steering on a curve
            nan = float("nan")  # no acceleration demand, no prediction, d^O unused
            body = struct.pack("<6di", u, *[nan] * 5, -1)
            sock.send(link.packet(COMMAND, session, seq, vtime, body))
            sent += 1
        elif kind == END and sess == session:
            print(f"plain-socket controller: {sent} commands sent")
            return


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("address", help="the vehicle's HOST:PORT (testbed vehicle --listen)")
    parser.add_argument(
        "--vehicle", default=VEHICLE,
        help="the vehicle's parameter file, for its wheelbase (default: the hatchback's)",
    )  # fmt: skip
    args = parser.parse_args()
    host, _, port = args.address.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        bad(f"address {args.address!r}: allowed: HOST:PORT with a port 1-65535")
    key = os.environ.get("TESTBED_UDP_KEY", "").encode().rstrip()
    if len(key) < 16:
        bad("environment variable TESTBED_UDP_KEY: set it to the vehicle's key (>= 16 bytes)")
    main(host, int(port), key, read_wheelbase(args.vehicle))
