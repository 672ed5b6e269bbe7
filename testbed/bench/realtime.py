"""Benchmarks of the real-time transport: runs of paper-sim over loopback UDP in real time.

The vehicle runs in this process (MuJoCo plant, T_c = 50 ms, speedup 1), the cloud
(``proposed``) in a child process, exactly as ``testbed run --transport udp`` does; the rows
are figures of that run's ``metrics.json``. The pacing is measured twice: under the default
scheduler, and under SCHED_FIFO (``--rt-priority 10``) where this process may ask for it, since
on a loaded machine the default scheduler's wake-up latency dominates the jitter.

Protocol version 2 adds four rows: what authentication costs per datagram (the tag made and
checked), the pacing under a flood of datagrams with a wrong tag from a third process (50 000
per second at a 25 ms wall-clock period, the rate it achieved printed beside it), the same run
without the flood for reference (on a loaded machine the scheduler, not the flood, is what
makes ticks late), and how long the cloud child of a ``run --transport udp`` outlives its
parent killed with SIGKILL.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from testbed.bench.core import BenchRow

__all__ = ["rows"]


def rows(quick: bool = False) -> list[BenchRow]:
    """Pacing jitter, the vehicle's CPU share and what loopback adds to the round trip."""
    from testbed.config import load_scenario
    from testbed.sim.realtime import RealtimeConfig
    from testbed.sim.realtime_run import run_udp

    duration = 4.0 if quick else 15.0
    scenario = load_scenario("paper-sim").with_overrides(duration=duration)
    how = f"testbed run paper-sim -c proposed --transport udp --duration {duration:g}"
    out = []
    for priority in (0, 10):
        config = RealtimeConfig(speedup=1.0, rt_priority=priority)
        with tempfile.TemporaryDirectory(prefix="testbed-bench-udp-") as tmp:
            m = run_udp(scenario, "proposed", 0, Path(tmp) / "run", config, rerun=False).metrics
        if priority:
            if not m["scheduling"].startswith("SCHED_FIFO"):
                continue  # refused here: the default rows stand alone
            rows_wanted = (("pacing_late_ms_p99", "pacing jitter p99 (T_c = 50 ms)", "ms", 1.0),)
            label, suffix = "real time, SCHED_FIFO: ", f" --rt-priority {priority}"
        else:
            rows_wanted = (
                ("pacing_late_ms_p99", "pacing jitter p99 (T_c = 50 ms)", "ms", 1.0),
                ("vehicle_cpu_percent", "vehicle process CPU", "% core", 30.0),
                ("udp_net_rtt_ms_median", "loopback added to round trip, median", "ms", 0.5),
            )
            label, suffix = "real time: ", ""
        for key, name, unit, limit in rows_wanted:
            value = m.get(key)
            if value is not None:
                ok = value < limit
                out.append(
                    BenchRow(
                        label + name, float(value), unit, f"< {limit:g} {unit}", ok, how + suffix
                    )
                )
    out.append(auth_cost_row(quick))
    out.extend(flood_rows(quick, rate=0.0))  # what the machine's load alone gives
    out.extend(flood_rows(quick))
    out.extend(flood_rows(quick, priority=10))
    out.append(orphan_row())
    return out


def auth_cost_row(quick: bool = False) -> BenchRow:
    """Authentication's cost per datagram: the tag of a COMMAND made, then checked [µs]."""
    from testbed.bench.core import median_time
    from testbed.network.udp import protocol as P

    key = os.urandom(32)
    sealer = P.Sealer(key)
    data = P.encode_command(7, 3, 0, P.Command(0.1), sealer)
    head = data[: P.PACKET_SIZE - P.TAG_SIZE]

    def both() -> None:
        P.open_frame(head + P.seal(head, key), key)

    repeat = 2000 if quick else 20000
    auth = median_time(both, repeat=repeat)
    return BenchRow(
        "version 2: authentication per datagram (tag made + datagram checked)",
        auth * 1e6,
        "us",
        "<= 20 us",
        auth * 1e6 <= 20.0,
        "median of P.seal + P.open_frame of a 432-byte COMMAND with a 32-byte key",
    )


# A flood of wrong-tag datagrams from a process of its own: waits for a line on stdin, sends
# at RATE per second for SECONDS in bursts every millisecond, prints what it sent and when.
_FLOODER = r"""
import os, socket, sys, time
host, port, rate, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
data = b"TBCC\x02\x00\x05\x00" + os.urandom(432 - 8)
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sys.stdin.readline()
t0 = time.monotonic(); sent = 0
while (now := time.monotonic()) - t0 < seconds:
    due = int((now - t0) * rate)
    while sent < due:
        try:
            sock.sendto(data, (host, port))
        except OSError:
            pass
        sent += 1
    time.sleep(0.001)
print(sent, time.monotonic() - t0, flush=True)
"""


def flood_rows(quick: bool = False, rate: float = 50_000.0, priority: int = 0) -> list[BenchRow]:
    """Pacing p99 at a 25 ms wall-clock period under a wrong-tag flood, with its rate.

    Args:
        quick: a shorter run.
        rate: the flood's datagrams per second; 0 gives the reference row, the same run with
            no third process at all.
        priority: the vehicle's ``--rt-priority`` (0: the default scheduler).
    """
    from testbed.config import load_scenario
    from testbed.network.udp.endpoint import VehicleEndpoint
    from testbed.network.udp.keys import KEY_ENV, new_key
    from testbed.sim.realtime import RealtimeConfig, run_vehicle

    duration, speedup = (4.0 if quick else 10.0), 2.0
    scenario = load_scenario("paper-sim").with_overrides(duration=duration)
    key = new_key()
    endpoint = VehicleEndpoint("127.0.0.1", 0, key.encode())
    host, port = endpoint.address
    cloud = subprocess.Popen(
        [sys.executable, "-m", "testbed.cli", "cloud", "-", "-c", "proposed",
         "--connect", f"{host}:{port}"],
        stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        env={**os.environ, KEY_ENV: key},
    )  # fmt: skip
    cloud.stdin.write(scenario.to_toml().encode())
    cloud.stdin.close()
    flooder = None
    if rate > 0:
        flooder = subprocess.Popen(
            [sys.executable, "-c", _FLOODER, host, str(port), str(rate), str(duration / speedup)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
    started = []

    def start_flood() -> str:
        if flooder is not None and not started:
            started.append(time.monotonic())
            flooder.stdin.write("go\n")
            flooder.stdin.flush()
        return ""

    sent, seconds = 0.0, 0.0
    try:
        config = RealtimeConfig(speedup=speedup, rt_priority=priority)
        run = run_vehicle(scenario, 0, endpoint, config, start_flood)
        if flooder is not None:
            sent, seconds = (float(x) for x in flooder.communicate(timeout=60)[0].split())
    finally:
        endpoint.close()
        for p in (q for q in (flooder, cloud) if q is not None):
            if p.poll() is None:
                p.kill()
            p.wait()
    m = run.metrics
    if priority and not m["scheduling"].startswith("SCHED_FIFO"):
        return []  # refused here: the default rows stand alone
    achieved = sent / seconds if seconds > 0 else 0.0
    p99 = m["pacing_late_ms_p99"]
    how = (
        f"paper-sim, T_c 50 ms at speedup {speedup:g} (25 ms wall), {duration:g} s, "
        f"{m['scheduling']}; "
        + (f"a third process sending wrong-tag datagrams at {rate:g}/s; " if rate > 0 else "")
        + f"counted {m['rejected_unauthenticated']} unauthenticated, ticks late {m['ticks_late']}"
    )
    label = "SCHED_FIFO: " if priority else ""
    if rate <= 0:  # the reference: the same run on the same machine, no flood
        value = float(p99) if p99 is not None else float("nan")
        return [BenchRow(f"version 2, {label}pacing p99 without a flood", value, "ms", how=how)]
    return [
        BenchRow(
            f"version 2, {label}pacing p99 under a wrong-tag flood at {achieved:,.0f}/s achieved",
            float(p99) if p99 is not None else float("nan"),
            "ms",
            "<= 5 ms",
            p99 is not None and p99 <= 5.0 and achieved >= 0.95 * rate,
            how,
        ),
        BenchRow(f"version 2, {label}wrong-tag flood achieved", achieved, "1/s", "", None, how),
    ]


def orphan_row() -> BenchRow:
    """How long the cloud child of ``run --transport udp`` lives after its parent's SIGKILL."""
    with tempfile.TemporaryDirectory(prefix="testbed-bench-orphan-") as tmp:
        run = subprocess.Popen(
            [sys.executable, "-m", "testbed.cli", "run", "paper-sim-near-zero", "--plant",
             "linear", "--no-rerun", "--out", str(Path(tmp) / "run"), "--transport", "udp"],
            cwd=tmp, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        clouds: list[int] = []
        end = time.monotonic() + 60
        while not clouds and time.monotonic() < end:
            time.sleep(0.05)
            clouds = _children(run.pid)
        time.sleep(5.0)  # the cloud is up and serving
        run.send_signal(signal.SIGKILL)
        run.wait()
        t0 = time.monotonic()
        while any(_alive(c) for c in clouds) and time.monotonic() - t0 < 30:
            time.sleep(0.01)
        gone = time.monotonic() - t0
    return BenchRow(
        "kill -9 of run --transport udp: its cloud gone after",
        gone,
        "s",
        "<= 3 s",
        bool(clouds) and gone <= 3.0,
        "testbed run paper-sim-near-zero --transport udp, SIGKILL 5 s into the run",
    )


def _children(pid: int) -> list[int]:
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            if int(stat.read_text().rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(stat.parent.name))
        except (OSError, ValueError, IndexError):
            continue
    return found


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False
