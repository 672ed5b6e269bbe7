"""A cloud controller in plain Python: socket + struct, no testbed import (docs/protocol.md).

State feedback u = K y on the delayed measurement (the LQR gain of the paper's Table 2) plus
a curvature feed-forward from the preview. Run it against a vehicle:

    testbed vehicle paper-sim-near-zero --listen 127.0.0.1:47600 &
    python examples/plain_socket_controller.py 127.0.0.1:47600
"""

import socket
import struct
import sys
import zlib

SIZE, MAGIC, VERSION = 432, b"TBCC", 1
HELLO, WELCOME, READY, MEASUREMENT, COMMAND, END = 1, 2, 3, 4, 5, 6
HEADER = struct.Struct("<4sHBBQIIq")  # magic, version, kind, flags, session, seq, 0, time
K = (-0.0309, -0.0210, -0.5149, -0.1810)  # on [beta, r, psi_L, y_L]
WHEELBASE = 2.35  # [m] l_f + l_r of the hatchback: steady-state steering L * curvature
PREVIEW_STEPS = 2  # the command acts about this many steps ahead


def packet(kind, session=0, seq=0, vtime=0, body=b""):
    """A datagram: header, body padded with zeros, CRC-32."""
    data = HEADER.pack(MAGIC, VERSION, kind, 0, session, seq, 0, vtime) + body
    data += bytes(SIZE - 4 - len(data))
    return data + struct.pack("<I", zlib.crc32(data))


def parse(data):
    """(kind, session, seq, vehicle time, body) of a valid datagram, else None."""
    if len(data) != SIZE or data[:4] != MAGIC or struct.unpack_from("<H", data, 4)[0] != VERSION:
        return None
    if zlib.crc32(data[:-4]) != struct.unpack_from("<I", data, SIZE - 4)[0]:
        return None
    _, _, kind, _, session, seq, _, vtime = HEADER.unpack_from(data)
    return kind, session, seq, vtime, data[32:-4]


def main(host, port):
    """Say HELLO, answer every measurement with a command, leave at END."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.connect((host, port))
    sock.settimeout(0.25)
    session, sent = None, 0
    while True:
        if session is None:
            sock.send(packet(HELLO, body=b"plain-socket"))
        try:
            msg = parse(sock.recv(SIZE + 1))
        except TimeoutError:
            continue
        if msg is None:
            continue
        kind, sess, seq, vtime, body = msg
        if kind == WELCOME:
            session = sess
            sock.send(packet(READY, session))
            sock.settimeout(10.0)
        elif kind == MEASUREMENT and sess == session:
            stamp = struct.unpack_from("<i", body, 0)[0]
            y = struct.unpack_from("<4d", body, 8)
            kappa = struct.unpack_from("<d", body, 64 + 8 * PREVIEW_STEPS)[0]
            u = sum(k * v for k, v in zip(K, y, strict=True)) if stamp >= 0 else 0.0
            u += WHEELBASE * kappa
            nan = float("nan")  # no acceleration demand, no prediction, d^O unused
            sock.send(packet(COMMAND, session, seq, vtime, struct.pack("<6di", u, *[nan] * 5, -1)))
            sent += 1
        elif kind == END and sess == session:
            print(f"plain-socket controller: {sent} commands sent")
            return


if __name__ == "__main__":
    host, _, port = sys.argv[1].rpartition(":")
    main(host, int(port))
