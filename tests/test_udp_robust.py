"""The vehicle side is robust: bad datagrams, a dead cloud, a signal.

The vehicle and the cloud run as processes of their own (``testbed vehicle``, ``testbed
cloud``); a relay between them, in the test, forwards the real traffic and injects datagrams.
"""

from __future__ import annotations

import json
import math
import select
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import zlib
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from testbed.network.udp import protocol as P


class Relay(threading.Thread):
    """Forwards datagrams between the cloud and the vehicle; optionally injects bad ones.

    Args:
        vehicle: the vehicle's address.
        inject: called with each real COMMAND forwarded; returns (datagram, expected reason)
            pairs sent to the vehicle right after it.
    """

    def __init__(self, vehicle: tuple[str, int], inject=None) -> None:
        super().__init__(daemon=True)
        self.vehicle = vehicle
        self.inject = inject
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.address = f"127.0.0.1:{self.sock.getsockname()[1]}"
        self.cloud: tuple[str, int] | None = None
        self.highest_seq = -1
        self.injected: Counter[str] = Counter()
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.is_set():
            if not select.select([self.sock], [], [], 0.05)[0]:
                continue
            data, addr = self.sock.recvfrom(65536)
            if addr == self.vehicle:
                msg = P.decode(data)
                if isinstance(msg, P.Decoded) and msg.kind == P.Kind.MEASUREMENT:
                    self.highest_seq = max(self.highest_seq, msg.seq)
                if self.cloud is not None:
                    self.sock.sendto(data, self.cloud)
                continue
            self.cloud = addr
            self.sock.sendto(data, self.vehicle)
            msg = P.decode(data)
            if self.inject and isinstance(msg, P.Decoded) and msg.kind == P.Kind.COMMAND:
                for bad, reason in self.inject(data, msg):
                    self.sock.sendto(bad, self.vehicle)
                    self.injected[reason] += 1

    def stop(self) -> None:
        self.done.set()
        self.join(timeout=5)
        self.sock.close()


def _start_vehicle(scenario: str, out: Path, *extra: str) -> tuple[subprocess.Popen, tuple]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "testbed.cli", "vehicle", scenario, "--listen", "127.0.0.1:0",
         "--no-rerun", "--out", str(out), "--connect-timeout", "25", *extra],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    first = proc.stdout.readline()
    assert first.startswith("listening on "), first
    host, _, port = first.split()[-1].rpartition(":")
    return proc, (host, int(port))


def _start_cloud(scenario: str, address: str, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "testbed.cli", "cloud", scenario, "--controller", "proposed",
         "--connect", address, *extra],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def _crc(data: bytes) -> bytes:
    return data[:-4] + struct.pack("<I", zlib.crc32(data[:-4]))


def _mutants(rng: np.random.Generator, real: bytes, msg: P.Decoded, older: list[bytes]):
    """One bad datagram of a random kind, with the reason the vehicle must give."""
    kind = int(rng.integers(10))
    if kind == 0:
        n = int(rng.integers(0, 1000))
        data = bytes([0x00]) + rng.bytes(n)[1:] if n else b""
        return data, "truncated" if n < 6 else "malformed"
    if kind == 1:
        return real[: int(rng.integers(6, P.PACKET_SIZE))], "truncated"
    if kind == 2:
        return real + rng.bytes(int(rng.integers(1, 600))), "oversized"
    if kind == 3:
        version = int(rng.integers(2, 65536))
        return real[:4] + struct.pack("<H", version) + real[6:], "wrong_version"
    if kind == 4:
        i = int(rng.integers(6, P.PACKET_SIZE))
        flipped = real[:i] + bytes([real[i] ^ (1 << int(rng.integers(8)))]) + real[i + 1 :]
        return flipped, "malformed"
    if kind == 5:
        session = (msg.session + int(rng.integers(1, 2**32))) % 2**64
        return _crc(real[:8] + struct.pack("<Q", session) + real[16:]), "wrong_session"
    if kind == 6:
        return (older[int(rng.integers(len(older)))] if older else real), "replayed"
    if kind == 7:  # a command for a step the vehicle has not reached
        return _crc(real[:16] + struct.pack("<I", msg.seq + 1000) + real[20:]), "malformed"
    if kind == 8:  # a well-formed command that steers to infinity
        return _crc(real[:32] + struct.pack("<d", math.inf) + real[40:]), "malformed"
    return _crc(real[:6] + bytes([P.Kind.MEASUREMENT]) + real[7:]), "malformed"


def test_fuzzed_datagrams_are_all_rejected_and_counted(tmp_path):
    """Must show: 10 000 bad datagrams during a run, each counted, the real commands applied."""
    total, n_steps = 10_000, 200
    rng = np.random.default_rng(11)
    older: list[bytes] = []
    per_command = math.ceil(total / (n_steps - 20))
    sent = [0]

    def inject(real: bytes, msg: P.Decoded):
        out = []
        if msg.seq < n_steps - 20:  # none after the last commands: every one is counted
            while len(out) < per_command and sent[0] < total:
                out.append(_mutants(rng, real, msg, older))
                sent[0] += 1
        older.append(real)
        return out

    out = tmp_path / "run"
    vehicle, address = _start_vehicle(
        "paper-sim", out, "--speedup", "4", "--duration", "10", "--plant", "linear"
    )
    relay = Relay(address, inject)
    relay.start()
    log = tmp_path / "commands.csv"
    cloud = _start_cloud("paper-sim", relay.address, "--log", str(log))
    try:
        assert vehicle.wait(timeout=40) == 0
        assert cloud.wait(timeout=10) == 0, cloud.stderr.read()
    finally:
        relay.stop()
        for p in (vehicle, cloud):
            p.kill()
            p.wait()
    assert sum(relay.injected.values()) == total
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] in ("ok", "late") and m["n_steps"] == n_steps and not m["link_lost"]
    assert m["rejected_total"] == total
    # Version 1 stays accepted on loopback without a key, and the run says so.
    assert m["protocol_version"] == 1 and not m["authenticated"] and not m["insecure"]
    for reason, count in relay.injected.items():
        assert m[f"rejected_{reason}"] == count, reason
    # The commands applied are those the controller computed, each for its own step.
    sent_u = pd.read_csv(log).set_index("step")["steer"]
    frame = pd.read_csv(out / "timeseries.csv")
    assert np.array_equal(frame["u_cmd"].to_numpy(), sent_u.reindex(frame["step"]).to_numpy())
    applied = frame[frame["cmd_stamp"] >= 0]
    assert len(applied) > n_steps / 2
    expected = sent_u.reindex(applied["cmd_stamp"]).to_numpy()
    assert np.array_equal(applied["u_applied"].to_numpy(), expected)


def _wait_for_step(relay: Relay, step: int, timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while relay.highest_seq < step:
        assert time.monotonic() < end, "the run did not start"
        time.sleep(0.01)


def test_killed_cloud_loss_of_link_hold_then_straight(tmp_path):
    """Must show: the cloud dies mid-run; the vehicle holds, reports it, ends marked failed."""
    out = tmp_path / "run"
    vehicle, address = _start_vehicle(
        "paper-sim-near-zero", out, "--speedup", "4", "--plant", "linear"
    )
    relay = Relay(address)
    relay.start()
    cloud = _start_cloud("paper-sim-near-zero", relay.address)
    try:
        _wait_for_step(relay, 60)
        cloud.kill()
        assert vehicle.wait(timeout=30) == 1  # failed
    finally:
        relay.stop()
        for p in (vehicle, cloud):
            p.kill()
            p.wait()
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "failed" and m["link_lost"] and m["link_losses"] == 1
    assert "loss of link" in m["stop_reason"]
    frame = pd.read_csv(out / "timeseries.csv")
    lost = m["link_lost_step"]
    last_cmd = int(frame["u_cmd"].last_valid_index())
    assert lost == last_cmd + m["watchdog_periods"] + 1
    assert len(frame) == m["n_steps"] == lost + 40  # given up after --give-up periods
    u = frame["u_applied"].to_numpy()
    # Held: the last command stays applied until the link is declared lost …
    held = u[last_cmd + 2 : lost]
    assert np.all(held == u[last_cmd + 1])
    # … then back to straight at 0.1 rad/s, never overshooting through zero.
    ramp = np.abs(u[lost - 1 :])
    assert np.all(np.diff(ramp) <= 0) and np.all(np.diff(ramp) >= -0.1 * 0.05 - 1e-12)
    assert np.all(frame["cmd_stamp"].to_numpy()[lost:] == -1)
    assert (out / "scenario.toml").is_file() and (out / "transport.csv").is_file()


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_ends_the_run_complete_and_marked_failed(tmp_path, signum):
    out = tmp_path / "run"
    vehicle, address = _start_vehicle(
        "paper-sim-near-zero", out, "--speedup", "4", "--plant", "linear"
    )
    relay = Relay(address)
    relay.start()
    cloud = _start_cloud("paper-sim-near-zero", relay.address)
    try:
        _wait_for_step(relay, 20)
        vehicle.send_signal(signum)
        assert vehicle.wait(timeout=30) == 1
        assert cloud.wait(timeout=10) == 0  # told by END
    finally:
        relay.stop()
        for p in (vehicle, cloud):
            p.kill()
            p.wait()
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "failed"
    assert m["stop_reason"] == f"interrupted ({signal.Signals(signum).name})"
    assert 20 <= m["n_steps"] < 400
    assert len(pd.read_csv(out / "timeseries.csv")) == m["n_steps"]
    assert not list(tmp_path.glob(".run.tmp-*"))  # nothing half-written beside it
