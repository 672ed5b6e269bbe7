"""The UDP link keeps its clock and its record (issue 25's table, one test per row).

A scripted cloud (:func:`scripted_cloud`, protocol version 2 in the test's own code) stands in
for ``testbed cloud`` where the test needs to say what no real controller would.
"""

from __future__ import annotations

import json
import math
import os
import secrets
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from testbed.cli import main
from testbed.config import load_scenario
from testbed.network.udp import protocol as P
from testbed.network.udp.endpoint import _BATCH, VehicleEndpoint
from testbed.sim.experiment import safe_name
from testbed.sim.realtime import RealtimeConfig, run_vehicle

KEY = secrets.token_hex(32).encode()
ROOT = Path(__file__).resolve().parents[1]

CONTROLLERS = '''
import math
from controllers.base import Controller


class NaNAt6(Controller):
    """0 until step 6, then no finite command."""

    def __init__(self, setup):
        super().__init__(setup.n_states)

    def step(self, k, y, stamp):
        return math.nan if k >= 6 else 0.0


class RaisesAt15(Controller):
    def __init__(self, setup):
        super().__init__(setup.n_states)

    def step(self, k, y, stamp):
        if k == 15:
            raise RuntimeError("no command for this one")
        return 0.0
'''


def scripted_cloud(address, name: str, steer=lambda k: 0.0, key: bytes = KEY, timeout=30.0):
    """A version-2 cloud: HELLO, READY over the challenge, ``steer(k)`` per measurement.

    Returns:
        The END the vehicle sent (:class:`P.End`), None if none came.
    """
    sealer = P.Sealer(key)
    nonce = P.new_nonce()
    hello = P.encode_hello(name, nonce, sealer)
    session, ready, measured = None, b"", False
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.connect(address)
        sock.settimeout(0.25)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if session is None:
                sock.send(hello)
            try:
                data = sock.recv(P.PACKET_SIZE + 1)
            except TimeoutError:
                if ready and not measured:
                    sock.send(ready)
                continue
            except OSError:
                time.sleep(0.1)
                continue
            msg = P.decode(data, key)
            if isinstance(msg, P.Reject):
                continue
            if msg.kind == P.Kind.WELCOME and session is None and msg.body.cloud_nonce == nonce:
                session = msg.session
                ready = P.encode_ready(session, msg.body.vehicle_nonce, nonce, name, sealer)
                sock.send(ready)
            elif msg.kind == P.Kind.MEASUREMENT and msg.session == session:
                measured = True
                cmd = P.Command(steer(msg.seq))
                sock.send(P.encode_command(session, msg.seq, msg.vehicle_time_ns, cmd, sealer))
            elif msg.kind == P.Kind.END and msg.session == session:
                return msg.body
    return None


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "TESTBED_UDP_KEY"}
    env["PYTHONPATH"] = str(ROOT)
    return {**env, **extra}


def _vehicle(cwd: Path, *extra: str, duration: str = "3"):
    """``testbed vehicle`` keyed by TESTBED_UDP_KEY, in ``cwd``; the process and its address."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "testbed.cli", "vehicle", "paper-sim-near-zero",
         "--listen", "127.0.0.1:0", "--no-rerun", "--connect-timeout", "25", "--plant", "linear",
         "--speedup", "4", "--duration", duration, *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd,
        env=_env(TESTBED_UDP_KEY=KEY.decode()),
    )  # fmt: skip
    first = proc.stdout.readline()
    assert first.startswith("listening on "), first + proc.stderr.read()
    host, _, port = first.split()[-1].rpartition(":")
    return proc, (host, int(port))


def _finish(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait()


@pytest.fixture
def work(tmp_path: Path) -> Path:
    """A working directory holding ``sub/ctl.py`` (the controllers above)."""
    d = tmp_path / "work"
    (d / "sub").mkdir(parents=True)
    (d / "sub" / "ctl.py").write_text(CONTROLLERS)
    return d


# -- row 2: a HELLO name never becomes a path ----------------------------------------------


def test_a_hostile_client_name_gives_a_direct_child_of_runs(work):
    """Row 2: names ``/../../../pwned`` with a NUL: the run is in ``runs/``, under a plain name."""
    vehicle, address = _vehicle(work)
    try:
        end = scripted_cloud(address, "/../../../pwned\x00\n")
        assert end is not None and end.reason == P.EndReason.COMPLETED
        assert vehicle.wait(timeout=30) == 0, vehicle.stderr.read()
    finally:
        _finish(vehicle)
    runs = list((work / "runs").iterdir())
    assert len(runs) == 1 and runs[0].is_dir(), runs
    assert runs[0].name.endswith("-paper-sim-near-zero-pwned-s0"), runs[0].name
    m = json.loads((runs[0] / "metrics.json").read_text())
    assert m["controller"] == "/../../../pwned" and m["status"] == "ok"  # printable only
    assert not list(work.parent.glob("pwned*")) and not list(Path("/").glob("pwned*"))
    assert sorted(p.name for p in work.iterdir()) == ["runs", "sub"]


@pytest.mark.parametrize(
    ("name", "safe"),
    [
        ("/../../../pwned", "pwned"),
        ("..", "unknown"),
        ("a\x00b", "a-b"),
        ("sub/x.py:C", "sub-x.py-C"),
    ],
)
def test_safe_name_is_a_plain_file_name(name, safe):
    assert safe_name(name) == safe


# -- rows 2 and 4: a controller by path, returning NaN -------------------------------------


def test_a_nan_command_over_udp_has_the_in_process_verdict(work):
    """Row 4: "diverged, non-finite value at step 6" over UDP as in-process; row 2: the run
    of ``-c ./sub/ctl.py:NaNAt6`` is a direct child of ``runs/``."""
    cmd = [
        sys.executable, "-m", "testbed.cli", "run", "paper-sim-near-zero", "--plant", "linear",
        "-c", "./sub/ctl.py:NaNAt6", "--no-rerun", "--duration", "3",
    ]  # fmt: skip
    sim = subprocess.run(cmd, cwd=work, env=_env(), capture_output=True, text=True, timeout=60)
    assert sim.returncode == 0, sim.stderr
    udp = subprocess.run(
        [*cmd, "--transport", "udp", "--speedup", "4"],
        cwd=work, env=_env(), capture_output=True, text=True, timeout=90,
    )  # fmt: skip
    assert udp.returncode == 0, udp.stderr
    runs = sorted((work / "runs").iterdir())
    assert len(runs) == 2 and all(p.is_dir() for p in runs), runs
    in_process, over_udp = (json.loads((p / "metrics.json").read_text()) for p in runs)
    if "transport" in in_process:
        in_process, over_udp = over_udp, in_process
    assert in_process["stop_reason"] == "non-finite value at step 6" and in_process["diverged"]
    assert over_udp["stop_reason"] == in_process["stop_reason"]
    assert over_udp["diverged"] and over_udp["status"] == "diverged"
    assert over_udp["end_reason"] == "no_finite_command" and over_udp["n_steps"] == 7
    assert over_udp["controller"] == in_process["controller"]
    # run --transport udp keys its child with a key of its own: version 2 throughout.
    assert over_udp["protocol_version"] == 2 and over_udp["authenticated"]


def test_the_cloud_checks_what_the_vehicle_sends():
    """The cloud takes only measurements tagged with the key, of its session, never twice."""
    from testbed.sim.cloud import CloudResult, _Link

    vehicle, link, result = P.Sealer(KEY), _Link(KEY), CloudResult()

    def measurement(sealer: P.Sealer, session: int = 9) -> bytes:
        return P.encode_measurement(session, 3, 0, 1, [0.0] * 4, 5.0, math.nan, 0.0,
                                    [0.0] * P.PREVIEW_LEN, sealer)  # fmt: skip

    good = measurement(vehicle)
    assert link.open(good, 9, result).kind == P.Kind.MEASUREMENT
    assert link.open(good, 9, result) is None  # replayed
    assert link.open(measurement(P.Sealer(b"x" * 32)), 9, result) is None  # another key
    assert link.open(measurement(vehicle, session=8), 9, result) is None  # another session
    assert link.open(measurement(P.Sealer()), 9, result) is None  # version 1
    assert result.ignored == {
        "replayed": 1, "unauthenticated": 1, "wrong_session": 1, "wrong_version": 1,
    }  # fmt: skip


# -- row 5: the cloud's failure is in the run directory ------------------------------------


def test_a_failing_cloud_controller_is_recorded_in_the_run(work):
    out = work / "out"
    run = subprocess.run(
        [sys.executable, "-m", "testbed.cli", "run", "paper-sim-near-zero", "--plant", "linear",
         "-c", "./sub/ctl.py:RaisesAt15", "--no-rerun", "--duration", "3", "--out", str(out),
         "--transport", "udp", "--speedup", "4"],
        cwd=work, env=_env(), capture_output=True, text=True, timeout=90,
    )  # fmt: skip
    assert run.returncode == 1, run.stderr
    assert "RuntimeError: no command for this one" in run.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "error" and m["end_reason"] == "cloud_fault"
    assert m["stop_reason"] == "the cloud's controller failed at step 15"
    assert m["error"].startswith("RuntimeError: no command for this one at ctl.py:")
    assert "RuntimeError" in m["cloud_error"] and m["cloud_exit_code"] == 1
    assert 15 <= m["n_steps"] <= 17  # the FAULT ends the run at the cycle it arrives in
    log = (out / "error.log").read_text()
    assert "Traceback" in log and 'raise RuntimeError("no command for this one")' in log
    assert not (work / "runs").exists()  # nothing in the working directory's runs/errors


# -- row 6: a killed run leaves nothing ----------------------------------------------------


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_a_killed_udp_run_leaves_no_cloud_no_traceback_no_temporary_file(work, tmp_path):
    """Row 6: ``kill -9`` of ``run --transport udp``: its cloud ends within seconds (the
    seconds are a bench row; the bound here is generous), nothing written, nothing left."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    run = subprocess.Popen(
        [sys.executable, "-m", "testbed.cli", "run", "paper-sim-near-zero", "--plant", "linear",
         "--no-rerun", "--out", str(work / "out"), "--transport", "udp"],
        cwd=work, env=_env(TMPDIR=str(tmp)), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip
    try:
        end = time.monotonic() + 30
        while not (clouds := _children(run.pid)) and time.monotonic() < end:
            time.sleep(0.1)
        assert clouds, "no cloud started"
        time.sleep(5)  # the cloud imports, connects, the run goes on
        assert run.poll() is None
        run.send_signal(signal.SIGKILL)
        run.wait()
        end = time.monotonic() + 20
        while any(_alive(c) for c in clouds) and time.monotonic() < end:
            time.sleep(0.1)
        assert not any(_alive(c) for c in clouds)
    finally:
        for c in _children(run.pid):
            os.kill(c, signal.SIGKILL)
        _finish(run)
    assert not (work / "runs").exists()  # no traceback in runs/errors
    assert list(tmp.iterdir()) == []  # no temporary scenario file
    assert not (work / "out").exists()


# -- rows 7, 8 and 3 in process -------------------------------------------------------------


def _scenario(duration: float = 2.0):
    return load_scenario("paper-sim-near-zero").with_overrides(
        duration=duration, plant_kind="linear"
    )


def _serve_in_thread(endpoint, steer=lambda k: 0.0):
    box: dict = {}
    t = threading.Thread(
        target=lambda: box.update(end=scripted_cloud(endpoint.address, "scripted", steer)),
        daemon=True,
    )
    t.start()
    return t, box


def test_an_early_stop_is_said_in_the_end_with_its_reason():
    """Row 8: a car driven off the road ends the run "diverged" with the reason in END."""
    endpoint = VehicleEndpoint(key=KEY)
    try:
        t, box = _serve_in_thread(endpoint, steer=lambda k: 0.3)
        run = run_vehicle(_scenario(10.0), 0, endpoint, RealtimeConfig(speedup=8))
        t.join(timeout=30)
    finally:
        endpoint.close()
    end = box["end"]
    assert run.runlog.meta["diverged"] and run.metrics["end_reason"] == "diverged"
    assert end.reason == P.EndReason.DIVERGED and end.steps == run.runlog.meta["n_steps"] < 200
    assert end.why == run.runlog.meta["stop_reason"] and end.why.startswith("|y_L| >")


def test_a_welcome_answers_one_hello_and_binds_no_one():
    """Row 8: queued HELLOs of two peers get one WELCOME each (their own nonce, a challenge
    of their own address); the repeats are ignored, no WELCOME is sent unasked, nobody binds."""
    endpoint = VehicleEndpoint(key=KEY)
    peers = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    nonces = [P.new_nonce() for _ in peers]
    try:
        for peer, nonce in zip(peers, nonces, strict=True):
            hello = P.encode_hello("peer", nonce, P.Sealer(KEY))
            for _ in range(5):  # queued before the vehicle looks: one answer each
                peer.sendto(hello, endpoint.address)
        time.sleep(0.1)
        welcome = P.Welcome(40, P.PREVIEW_LEN, 0.05, 5.0, 0.0, 1.0)
        assert not endpoint.handshake(welcome, 1.0, lambda: False)  # nobody sent READY
        challenges = []
        for peer, nonce in zip(peers, nonces, strict=True):
            peer.setblocking(False)
            got = []
            while True:
                try:
                    got.append(P.decode(peer.recv(P.PACKET_SIZE + 1), KEY))
                except BlockingIOError:
                    break
            assert len(got) == 1 and got[0].kind == P.Kind.WELCOME, got
            assert got[0].session == endpoint.session and got[0].body.cloud_nonce == nonce
            challenges.append(got[0].body.vehicle_nonce)
    finally:
        for peer in peers:
            peer.close()
        endpoint.close()
    assert challenges[0] != challenges[1]
    assert endpoint.welcomes == 2 and endpoint.ignored["hello"] == 8
    assert not endpoint.ready and endpoint.peer is None and endpoint.rejected_total == 0


def test_a_flood_is_handled_a_batch_at_a_time():
    """Row 3: past its deadline, the vehicle handles one batch and goes back to its clock."""
    endpoint = VehicleEndpoint(key=KEY)
    flood = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        bad = P.encode_command(1, 0, 0, P.Command(0.5), P.Sealer(b"w" * 32))
        for _ in range(200):
            flood.sendto(bad, endpoint.address)
        time.sleep(0.2)
        endpoint.poll(time.monotonic())  # the deadline has passed already
        assert endpoint.rejected_total == _BATCH == endpoint.rejected["unauthenticated"]
        endpoint.poll(time.monotonic() + 1.0)
        assert endpoint.rejected["unauthenticated"] == endpoint.rejected_total > _BATCH
    finally:
        flood.close()
        endpoint.close()


def test_late_ticks_are_counted_and_in_the_status():
    """Row 3: ticks that start more than a period late are counted; many make the run late."""
    endpoint = VehicleEndpoint(key=KEY)
    calls = [0]
    config = RealtimeConfig(speedup=4)
    period = 0.05 / 4

    def stall() -> str:  # every fifth cycle the vehicle is held up for 3 periods
        calls[0] += 1
        if calls[0] % 5 == 0:
            time.sleep(3 * period)
        return ""

    try:
        t, _box = _serve_in_thread(endpoint)
        run = run_vehicle(_scenario(2.0), 0, endpoint, config, stop=stall)
        t.join(timeout=30)
    finally:
        endpoint.close()
    assert run.metrics["ticks_late"] >= 40 / 5 - 1
    assert run.metrics["ticks_late_limit_ms"] == pytest.approx(period * 1e3)
    assert run.status == "late" and run.runlog.meta["n_steps"] == 40


# -- the key and --insecure on the command line --------------------------------------------


def test_beyond_loopback_without_a_key_needs_insecure(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("TESTBED_UDP_KEY", raising=False)
    argv = [
        "vehicle", "paper-sim-near-zero", "--listen", "0.0.0.0:0", "--no-rerun",
        "--out", str(tmp_path / "o"), "--connect-timeout", "0.3", "--plant", "linear",
    ]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "--listen 0.0.0.0:0" in err and "--insecure" in err and "--key-file" in err
    assert not (tmp_path / "o").exists()
    assert main([*argv, "--insecure"]) == 1  # no cloud came: failed, and recorded
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["insecure"] and not m["authenticated"] and m["protocol_version"] == 1


def test_a_key_others_can_read_or_too_short_is_bad_input(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("TESTBED_UDP_KEY", raising=False)
    key = tmp_path / "k"
    key.write_bytes(KEY)
    key.chmod(0o644)
    base = ["vehicle", "paper-sim-near-zero", "--out", str(tmp_path / "o")]
    assert main([*base, "--key-file", str(key)]) == 2
    assert f"--key-file {key}: readable by group or others" in capsys.readouterr().err
    key.chmod(0o600)
    key.write_bytes(b"short\n")
    assert main([*base, "--key-file", str(key)]) == 2
    assert "the key has 5 bytes; allowed: at least 16" in capsys.readouterr().err
    monkeypatch.setenv("TESTBED_UDP_KEY", "tiny")
    assert main(["cloud", "paper-sim-near-zero", "--connect", "127.0.0.1:9"]) == 2
    assert "environment variable TESTBED_UDP_KEY: the key has 4 bytes" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_realtime_options_are_validated_in_process_too(tmp_path, capsys):
    """Issue 26 row 10: ``run linear-sim --speedup -5 --watchdog 0`` is exit 2 naming it."""
    out = tmp_path / "o"
    assert main(["run", "linear-sim", "--speedup", "-5", "--watchdog", "0", "--out", str(out)]) == 2
    assert "--speedup" in capsys.readouterr().err
    assert main(["run", "linear-sim", "--watchdog", "0", "--out", str(out)]) == 2
    assert "--watchdog: must be an integer >= 1" in capsys.readouterr().err
    assert not out.exists()
    assert main(["run", "linear-sim", "--speedup", "4", "--out", str(out)]) == 2
    assert "--speedup: a real-time option, only with --transport udp" in capsys.readouterr().err
    assert not out.exists()
