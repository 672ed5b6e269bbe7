"""Benchmarks of the real-time transport: one run of paper-sim over loopback UDP in real time.

The vehicle runs in this process (MuJoCo plant, T_c = 50 ms, speedup 1), the cloud
(``proposed``) in a child process, exactly as ``testbed run --transport udp`` does; the rows
are figures of that run's ``metrics.json``. The pacing is measured twice: under the default
scheduler, and under SCHED_FIFO (``--rt-priority 10``) where this process may ask for it, since
on a loaded machine the default scheduler's wake-up latency dominates the jitter.
"""

from __future__ import annotations

import tempfile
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
    return out
