"""Benchmarks of the real-time transport: one run of paper-sim over loopback UDP in real time.

The vehicle runs in this process (MuJoCo plant, T_c = 50 ms, speedup 1), the cloud
(``proposed``) in a child process, exactly as ``testbed run --transport udp`` does; the rows
are figures of that run's ``metrics.json``.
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
    with tempfile.TemporaryDirectory(prefix="testbed-bench-udp-") as tmp:
        result = run_udp(
            scenario, "proposed", 0, Path(tmp) / "run", RealtimeConfig(speedup=1.0), rerun=False
        )
    m = result.metrics
    out = []
    for key, name, unit, limit in (
        ("pacing_late_ms_p99", "real time: pacing jitter p99 (T_c = 50 ms)", "ms", 1.0),
        ("vehicle_cpu_percent", "real time: vehicle process CPU", "% core", 30.0),
        ("udp_net_rtt_ms_median", "real time: loopback added to round trip, median", "ms", 0.5),
    ):
        value = m.get(key)
        if value is None:
            continue
        out.append(BenchRow(name, float(value), unit, f"< {limit:g} {unit}", value < limit, how))
    return out
