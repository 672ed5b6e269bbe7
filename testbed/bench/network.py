"""Network emulator figures for ``testbed bench``.

* the cost of a channel per packet (drawing, sending and delivering, all included) for the
  integer-step uniform model, a gamma delay in seconds with Gilbert–Elliott loss, and an AR(1)
  Markov-modulated model delivered per physics step (``apply = "arrival"``);
* loading a 10^6-row trace, and the command ``testbed network stats`` on it, run as the user
  runs it (a fresh process: its imports, the table, stats.csv and the PNG);
* a closed loop over a trace against the same loop over a uniform model in seconds (ratio).

The shared cell's cost per packet (:func:`cell_row`) is a row of the ``fleet`` topic
(:mod:`testbed.bench.fleet`), with the fleet's other figures.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from testbed.bench.core import BenchRow

__all__ = ["PER_PACKET_TARGET_US", "cell_row", "rows"]

PER_PACKET_TARGET_US = 2.0


def _channel_us(config, n: int, substeps: int = 1) -> float:
    from testbed.network.channel import Channel

    best = float("inf")
    for rep in range(3):
        t0 = time.perf_counter()
        ch = Channel(config, n, np.random.default_rng(rep), dt=0.05, substeps=substeps)
        send, deliver = ch.send, (ch.deliver_period if substeps > 1 else ch.deliver)
        for k in range(n):
            send(k, 0.0)
            deliver(k)
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e6


def _write_trace(path: Path, n: int) -> None:
    rng = np.random.default_rng(0)
    d = rng.gamma(2.0, 0.02, n) + 0.025
    cells = np.char.mod("%.6f", d)
    cells[rng.random(n) < 0.01] = ""
    t = np.char.mod("%.3f", np.arange(n) * 0.05)
    body = np.char.add(np.char.add(t, ","), cells)
    path.write_text("send_time,delay\n" + "\n".join(body.tolist()) + "\n")


def rows(quick: bool = False) -> list[BenchRow]:
    """The network figures (``quick``: fewer packets)."""
    from testbed.network import delays as dm
    from testbed.network.channel import ChannelConfig
    from testbed.network.delays import Uniform
    from testbed.network.loss import GilbertElliott

    n = 20_000 if quick else 100_000
    out: list[BenchRow] = []
    cases = (
        ("integer-step uniform [4,7]", ChannelConfig(Uniform(4, 7, unit="steps")), 1),
        (
            "gamma (s) + Gilbert–Elliott loss",
            ChannelConfig(dm.Gamma(2.0, 0.02, 0.03), loss=GilbertElliott(0.01, 0.3)),
            1,
        ),
        (
            "AR(1) Markov-modulated, apply=arrival (25 substeps)",
            ChannelConfig(
                dm.MarkovModulated(
                    dm.AR1(dm.Gamma(2.0, 0.01), 0.8), dm.Gamma(2.0, 0.05, 0.05), 0.01, 0.1
                ),
                apply="arrival",
            ),
            25,
        ),
    )
    for label, config, sub in cases:
        us = _channel_us(config, n, sub)
        out.append(
            BenchRow(
                f"channel per packet: {label}",
                us,
                "us",
                f"<= {PER_PACKET_TARGET_US:g} us",
                us <= PER_PACKET_TARGET_US,
                f"Channel(...) + send/deliver x {n}, best of 3",
            )
        )
    with tempfile.TemporaryDirectory(prefix="bench-network-") as tmp:
        out.extend(_trace_rows(Path(tmp), quick))
    out.append(_loop_ratio(quick))
    return out


def cell_row(quick: bool) -> BenchRow:
    """A shared cell at N = 50 vehicles (20 packets/s each) and Poisson background.

    The time per packet counts every packet the cell offered, the background's included.
    """
    from testbed.network.cell import Background, CellConfig, SharedCell

    n_vehicles, period, size = 50, 0.05, 120
    rate = 2 * n_vehicles * 8 * size / period  # the fleet alone loads it to 0.5
    config = CellConfig(rate, limit_packets=200, background=Background(0.3 * rate, 1200))
    windows = 400 if quick else 4000
    phases = (np.arange(n_vehicles) + 0.5) / n_vehicles * period
    sizes = np.full(n_vehicles, size)
    best = float("inf")
    for seed in range(3):
        cell = SharedCell(config, np.random.default_rng(seed))
        t0 = time.perf_counter()
        for w in range(windows):
            cell.transmit(w * period + phases, sizes, (w + 1) * period)
        best = min(best, (time.perf_counter() - t0) / cell.stats.sent)
    us = best * 1e6
    return BenchRow(
        "shared cell per packet: N = 50, background 30 %",
        us,
        "us",
        "<= 2 us",
        us <= 2.0,
        f"SharedCell.transmit x {windows} periods, fleet at 50 % of the rate, best of 3",
    )


def _trace_rows(root: Path, quick: bool) -> list[BenchRow]:
    from testbed.network.trace import load_trace

    n = 1_000_000
    runs = 1 if quick else 3
    path = root / "trace.csv"
    _write_trace(path, n)
    load = float("inf")
    for _ in range(runs):
        t0 = time.perf_counter()
        load_trace(path)
        load = min(load, time.perf_counter() - t0)
    out = root / "stats"
    cmd = [sys.executable, "-m", "testbed.cli", "network", "stats", str(path), "--out", str(out)]
    stats = float("inf")
    for _ in range(runs):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        stats = min(stats, time.perf_counter() - t0)
    return [
        BenchRow(
            "load a 10^6-row trace", load, "s", "< 1 s", load < 1.0, f"load_trace, best of {runs}"
        ),
        BenchRow(
            "`testbed network stats` on a 10^6-row trace",
            stats,
            "s",
            "< 2 s",
            stats < 2.0,
            f"the command in a fresh process (imports, table, stats.csv, PNG), best of {runs}",
        ),
    ]


def _loop_ratio(quick: bool) -> BenchRow:
    import tomllib

    from testbed.config.io import SCENARIOS_DIR, scenario_from_dict
    from testbed.network.synthetic import CELLULAR_TRACE
    from testbed.sim.experiment import simulate

    with (SCENARIOS_DIR / "linear-sim.toml").open("rb") as fh:
        doc = tomllib.load(fh)
    doc["duration"] = 20.0 if quick else 60.0
    doc["controller"]["output_bounds"] = [1, 6]
    doc["controller"]["input_bounds"] = [1, 6]
    uniform = {"kind": "uniform", "unit": "s", "low": 0.03, "high": 0.3}
    trace = {"kind": "trace", "file": str(CELLULAR_TRACE), "loop": True}
    times = {}
    for label, delay in (("uniform", uniform), ("trace", trace)):
        d = {**doc, "network": {**doc["network"]}}
        d["network"]["uplink"] = {"delay": delay, "rule": "freshest"}
        d["network"]["downlink"] = {"delay": delay, "rule": "freshest"}
        s = scenario_from_dict(d)
        simulate(s, "lqr", 0)
        best = float("inf")
        for seed in range(3):
            t0 = time.perf_counter()
            simulate(s, "lqr", seed)
            best = min(best, time.perf_counter() - t0)
        times[label] = best
    ratio = times["trace"] / times["uniform"]
    return BenchRow(
        "closed loop over a trace / over uniform (s)",
        ratio,
        "x",
        "<= 1.1 x",
        ratio <= 1.1,
        f"simulate(linear-sim {doc['duration']:g} s, lqr), best of 3 each",
    )
