"""Protocol version 2: only the cloud holding the key steers the car.

The vehicle (``testbed vehicle --key-file``) and the cloud (``testbed cloud --key-file``) run as
processes of their own; strangers, replayers and fuzzers are sockets of the test.
"""

from __future__ import annotations

import json
import math
import secrets
import select
import socket
import struct
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from testbed.network.udp import protocol as P
from testbed.network.udp.endpoint import REJECT_REASONS

KEY = secrets.token_hex(32).encode()


@pytest.fixture
def key_file(tmp_path: Path) -> Path:
    path = tmp_path / "link.key"
    path.write_bytes(KEY + b"\n")
    path.chmod(0o600)
    return path


def _env() -> dict[str, str]:
    import os

    return {k: v for k, v in os.environ.items() if k != "TESTBED_UDP_KEY"}


def start_vehicle(out: Path | None, key_file: Path, *extra: str, cwd: Path | None = None):
    """``testbed vehicle`` on a free loopback port; returns the process and its address."""
    where = ["--out", str(out)] if out is not None else []
    proc = subprocess.Popen(
        [sys.executable, "-m", "testbed.cli", "vehicle", "paper-sim-near-zero",
         "--listen", "127.0.0.1:0", "--no-rerun", "--connect-timeout", "25", "--plant", "linear",
         "--speedup", "4", "--key-file", str(key_file), *where, *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(), cwd=cwd,
    )  # fmt: skip
    first = proc.stdout.readline()
    assert first.startswith("listening on "), first + proc.stderr.read()
    host, _, port = first.split()[-1].rpartition(":")
    return proc, (host, int(port))


def start_cloud(address: str, key_file: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "testbed.cli", "cloud", "paper-sim-near-zero",
         "--controller", "proposed", "--connect", address, "--key-file", str(key_file), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(),
    )  # fmt: skip


def finish(*procs: subprocess.Popen) -> None:
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait()


class Relay(threading.Thread):
    """Forwards between the cloud and the vehicle; records the cloud's datagrams; injects.

    Args:
        vehicle: the vehicle's address.
        inject: called with each real COMMAND forwarded; returns (datagram, expected reason)
            pairs sent to the vehicle right after it, from the relay's (the peer's) address.
    """

    def __init__(self, vehicle: tuple[str, int], inject=None) -> None:
        super().__init__(daemon=True)
        self.vehicle, self.inject = vehicle, inject
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 * 1024 * 1024)
        self.address = f"127.0.0.1:{self.sock.getsockname()[1]}"
        self.cloud: tuple[str, int] | None = None
        self.captured: list[bytes] = []
        self.highest_seq = -1
        self.injected: Counter[str] = Counter()
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.is_set():
            if not select.select([self.sock], [], [], 0.05)[0]:
                continue
            data, addr = self.sock.recvfrom(65536)
            if addr == self.vehicle:
                msg = P.decode(data, KEY)
                if isinstance(msg, P.Decoded) and msg.kind == P.Kind.MEASUREMENT:
                    self.highest_seq = max(self.highest_seq, msg.seq)
                if self.cloud is not None:
                    self.sock.sendto(data, self.cloud)
                continue
            self.cloud = addr
            self.captured.append(data)
            self.sock.sendto(data, self.vehicle)
            msg = P.decode(data, KEY)
            if self.inject and isinstance(msg, P.Decoded) and msg.kind == P.Kind.COMMAND:
                for bad, reason in self.inject(data, msg):
                    self.sock.sendto(bad, self.vehicle)
                    self.injected[reason] += 1
                    if sum(self.injected.values()) % 64 == 0:
                        time.sleep(0.0005)  # the vehicle's socket buffer is finite

    def stop(self) -> None:
        self.done.set()
        self.join(timeout=5)
        self.sock.close()


def _applied_are_the_clouds(out: Path, log: Path) -> None:
    """Every command in the run is the one the cloud computed for its step."""
    sent_u = pd.read_csv(log).set_index("step")["steer"]
    frame = pd.read_csv(out / "timeseries.csv")
    assert np.array_equal(frame["u_cmd"].to_numpy(), sent_u.reindex(frame["step"]).to_numpy())
    applied = frame[frame["cmd_stamp"] >= 0]
    assert len(applied) > len(frame) / 2
    expected = sent_u.reindex(applied["cmd_stamp"]).to_numpy()
    assert np.array_equal(applied["u_applied"].to_numpy(), expected)


def test_a_stranger_without_the_key_speaking_first_does_not_steer(tmp_path, key_file):
    """Must show: HELLO and COMMANDs first from a process without the key: the car is driven
    by the real cloud only, the stranger counted unauthenticated, the run under the real name.

    Row 7 too: the stranger's 2-byte and version-1 datagrams, from a second address, are
    counted by their framing (truncated, wrong version), not as an unknown peer.
    """
    out = tmp_path / "run"
    vehicle, address = start_vehicle(out, key_file, "--duration", "5")
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    wrong = P.Sealer(secrets.token_hex(32).encode())
    sent: Counter[str] = Counter()

    def send(data: bytes, reason: str) -> None:
        stranger.sendto(data, address)
        sent[reason] += 1

    try:
        for _ in range(20):
            send(P.encode_hello("stranger", P.new_nonce(), wrong), "unauthenticated")
        for k in range(100):
            send(P.encode_command(0, k, 0, P.Command(0.5), wrong), "unauthenticated")
            send(P.encode_command(0, k, 0, P.Command(0.5)), "wrong_version")  # version 1
        for _ in range(10):
            send(b"TB", "truncated")
        time.sleep(0.5)
        log = tmp_path / "commands.csv"
        relay = Relay(address)
        relay.start()
        cloud = start_cloud(relay.address, key_file, "--log", str(log))
        end = time.monotonic() + 40
        while relay.highest_seq < 80 and time.monotonic() < end:  # and all through the run
            send(P.encode_command(0, 5, 0, P.Command(0.5), wrong), "unauthenticated")
            time.sleep(0.005)
        assert vehicle.wait(timeout=30) == 0, vehicle.stderr.read()
        assert cloud.wait(timeout=10) == 0, cloud.stderr.read()
    finally:
        stranger.close()
        relay.stop()
        finish(vehicle)
    m = json.loads((out / "metrics.json").read_text())
    assert m["controller"] == "proposed" and m["status"] == "ok" and m["n_steps"] == 100
    assert m["protocol_version"] == 2 and m["authenticated"] and not m["insecure"]
    strangers = ("unauthenticated", "wrong_version", "truncated")
    for reason in strangers:
        assert m[f"rejected_{reason}"] == sent[reason], reason
    # Besides the stranger's, only the real cloud's own repeats may be refused (a datagram of
    # its handshake sent again on a slow machine: replayed, or of the session before binding).
    own = {r: m[f"rejected_{r}"] for r in REJECT_REASONS if r not in strangers}
    assert m["rejected_unknown_peer"] == 0
    assert {r for r, n in own.items() if n} <= {"replayed", "wrong_session"}, own
    assert sum(own.values()) <= 3, own
    assert m["rejected_total"] == sum(sent.values()) + sum(own.values())
    _applied_are_the_clouds(out, log)


def test_a_replayed_session_neither_binds_blocks_nor_steers(tmp_path, key_file):
    """Must show: HELLO, READY and COMMANDs of an earlier session, replayed from another
    address before and during a new one: the new cloud binds, and only it steers."""
    first = tmp_path / "first"
    vehicle, address = start_vehicle(first, key_file, "--duration", "2")
    relay = Relay(address)
    relay.start()
    cloud = start_cloud(relay.address, key_file)
    try:
        assert vehicle.wait(timeout=40) == 0
        assert cloud.wait(timeout=10) == 0
    finally:
        relay.stop()
        finish(vehicle, cloud)
    captured = relay.captured
    kinds = Counter(P.Kind(d[6]).name for d in captured)
    assert kinds["HELLO"] >= 1 and kinds["READY"] >= 1 and kinds["COMMAND"] >= 30

    out = tmp_path / "second"
    vehicle, address = start_vehicle(out, key_file, "--duration", "5")
    replayer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    replayed: Counter[str] = Counter()

    def replay(data: bytes) -> None:
        replayer.sendto(data, address)
        replayed["HELLO" if data[6] == P.Kind.HELLO else "other"] += 1

    try:
        for data in captured:  # first, before the real cloud says anything
            replay(data)
        time.sleep(0.3)
        log = tmp_path / "commands.csv"
        relay = Relay(address)
        relay.start()
        cloud = start_cloud(relay.address, key_file, "--log", str(log))
        end = time.monotonic() + 40
        while relay.highest_seq < 80 and time.monotonic() < end:  # and through the run
            for data in captured[:40]:
                replay(data)
            time.sleep(0.02)
        assert vehicle.wait(timeout=30) == 0, vehicle.stderr.read()
        assert cloud.wait(timeout=10) == 0, cloud.stderr.read()
    finally:
        replayer.close()
        relay.stop()
        finish(vehicle)
    m = json.loads((out / "metrics.json").read_text())
    assert m["controller"] == "proposed" and m["status"] == "ok" and m["n_steps"] == 100
    assert m["commands_never"] <= 2 and not m["link_lost"]
    # A replayed READY is over another session; anything else from the replayer is refused
    # as not the peer once the real cloud is bound; replayed HELLOs are only answered.
    assert m["rejected_wrong_session"] >= kinds["READY"]
    assert m["rejected_unknown_peer"] > 0
    # Nothing of the replayer's gets past those two checks. What the real cloud sends twice (a
    # second answer to a measurement already answered, seen once under load) is refused as
    # replayed; no other reason may appear.
    twice = m["rejected_replayed"]
    assert twice <= 2
    refused = m["rejected_wrong_session"] + m["rejected_unknown_peer"]
    assert m["rejected_total"] == refused + twice
    # Every replayed datagram but the HELLOs answered before the real cloud was bound.
    assert replayed["other"] <= refused <= sum(replayed.values())
    _applied_are_the_clouds(out, log)


def _retag(data: bytes) -> bytes:
    return data[: -P.TAG_SIZE] + P.seal(data[: -P.TAG_SIZE], KEY)


def _wrong_tag(rng: np.random.Generator, real: bytes, older: list[bytes]) -> bytes:
    """A datagram with valid framing (size, magic, version 2) and a tag the key does not give."""
    how = int(rng.integers(4))
    base = older[int(rng.integers(len(older)))] if older and how == 3 else real
    if how == 0:  # one bit flipped past the framing
        i = int(rng.integers(6, P.PACKET_SIZE))
        return base[:i] + bytes([base[i] ^ (1 << int(rng.integers(8)))]) + base[i + 1 :]
    if how == 1:  # a random tag
        return base[: -P.TAG_SIZE] + rng.bytes(P.TAG_SIZE)
    if how == 2:  # a steering command of the attacker's, under another key
        cmd = P.Command(float(rng.uniform(-0.5, 0.5)))
        msg = P.decode(real, KEY)
        return P.encode_command(msg.session, msg.seq, 0, cmd, P.Sealer(b"k" * 32))
    body = base[6 : -P.TAG_SIZE]  # a random body under the real header's framing
    return base[:6] + rng.bytes(len(body)) + base[-P.TAG_SIZE :]


def _mixed(rng: np.random.Generator, real: bytes, msg: P.Decoded, older: list[bytes]):
    """A bad datagram of another reason, with the reason the vehicle must give."""
    kind = int(rng.integers(6))
    if kind == 0:
        return real[: int(rng.integers(0, 6))], "truncated"
    if kind == 1:
        return real[: int(rng.integers(6, P.PACKET_SIZE))], "truncated"
    if kind == 2:
        return real + rng.bytes(int(rng.integers(1, 600))), "oversized"
    if kind == 3:
        return real[:4] + struct.pack("<H", 1) + real[6:], "wrong_version"
    if kind == 4:  # tagged with the key, but over another session (its counter is used)
        session = (msg.session + int(rng.integers(1, 2**32))) % 2**64
        return _retag(real[:8] + struct.pack("<Q", session) + real[16:]), "wrong_session"
    return (older[int(rng.integers(len(older)))] if older else real), "replayed"


def test_fuzzed_wrong_tags_are_all_counted_and_none_applied(tmp_path, key_file):
    """Must show: 10 000 datagrams with valid framing and a wrong tag, from the cloud's own
    address during a run: every one counted unauthenticated, none applied; 1 000 more of the
    other reasons, each counted by its reason."""
    total, mixed, n_steps = 10_000, 1_000, 200
    rng = np.random.default_rng(11)
    older: list[bytes] = []
    per_command = math.ceil((total + mixed) / (n_steps - 30))
    sent = [0]

    def inject(real: bytes, msg: P.Decoded):
        out = []
        if msg.seq < n_steps - 30:  # none after the last commands: every one is counted
            while len(out) < per_command and sent[0] < total + mixed:
                if sent[0] % 11 == 10:
                    out.append(_mixed(rng, real, msg, older))
                else:
                    out.append((_wrong_tag(rng, real, older), "unauthenticated"))
                sent[0] += 1
        older.append(real)
        return out

    out = tmp_path / "run"
    vehicle, address = start_vehicle(out, key_file, "--duration", "10", "--watchdog", "40")
    relay = Relay(address, inject)
    relay.start()
    log = tmp_path / "commands.csv"
    cloud = start_cloud(relay.address, key_file, "--log", str(log))
    try:
        assert vehicle.wait(timeout=60) == 0, vehicle.stderr.read()
        assert cloud.wait(timeout=10) == 0, cloud.stderr.read()
    finally:
        relay.stop()
        finish(vehicle, cloud)
    assert sum(relay.injected.values()) == total + mixed
    assert relay.injected["unauthenticated"] == total
    m = json.loads((out / "metrics.json").read_text())
    assert m["n_steps"] == n_steps and not m["link_lost"], m["stop_reason"]
    assert m["status"] in ("ok", "late")  # the count is the point here, not the clock
    assert m["rejected_total"] == total + mixed
    for reason, count in relay.injected.items():
        assert m[f"rejected_{reason}"] == count, reason
    _applied_are_the_clouds(out, log)
