"""A cloud controller in plain Python: the standard library only, no testbed import.

Protocol version 2 (docs/protocol.md): every datagram tagged with HMAC-SHA256 under the
pre-shared key, a challenge in the handshake, a datagram counter against replays. State
feedback u = K y on the delayed measurement (the LQR gain of the paper's Table 2) plus a
curvature feed-forward from the preview. Run it against a vehicle holding the same key:

    export TESTBED_UDP_KEY=$(python -c "import secrets; print(secrets.token_hex(32))")
    testbed vehicle paper-sim-near-zero --listen 127.0.0.1:47600 &
    python examples/plain_socket_controller.py 127.0.0.1:47600
"""

import hashlib
import hmac
import os
import socket
import struct
import sys

SIZE, TAG, MAGIC, VERSION = 432, 16, b"TBCC", 2
HELLO, WELCOME, READY, MEASUREMENT, COMMAND, END = 1, 2, 3, 4, 5, 6
HEADER = struct.Struct("<4sHBBQIIq")  # magic, version, kind, flags, session, seq, counter, time
K = (-0.0309, -0.0210, -0.5149, -0.1810)  # on [beta, r, psi_L, y_L]
WHEELBASE = 2.35  # [m] l_f + l_r of the hatchback: steady-state steering L * curvature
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


def main(host, port, key):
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
            u += WHEELBASE * kappa
            nan = float("nan")  # no acceleration demand, no prediction, d^O unused
            body = struct.pack("<6di", u, *[nan] * 5, -1)
            sock.send(link.packet(COMMAND, session, seq, vtime, body))
            sent += 1
        elif kind == END and sess == session:
            print(f"plain-socket controller: {sent} commands sent")
            return


if __name__ == "__main__":
    key = os.environ.get("TESTBED_UDP_KEY", "").encode().rstrip()
    if len(key) < 16:
        sys.exit("plain_socket_controller.py: set TESTBED_UDP_KEY to the vehicle's key")
    host, _, port = sys.argv[1].rpartition(":")
    main(host, int(port), key)
