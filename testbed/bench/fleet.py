"""The fleet's figures for ``testbed bench`` (docs/fleet.md, Measured).

* N = 50 MuJoCo cars in one model (``iso-dlc``, ``proposed``, 20 m apart, no cell or server):
  the closed loop's wall time (build and settling excluded) against 50 × one car's, the car
  alone being the same scenario as a fleet of one (which runs as the vehicle alone);
* the shared cell per packet at N = 50 with background load
  (:func:`testbed.bench.network.cell_row`, the one row of it);
* N = 100 on the linear plant with ``proposed``, both directions on a cell and a 4-core
  server: simulated time / the closed loop's wall time (the build's time in the row's ``how``);
* the recording of a 50-car fleet (linear plant, 20 s): write time and file size.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path

from testbed.bench.core import BenchRow
from testbed.bench.network import cell_row

__all__ = ["linear_realtime", "mujoco_loop_ratio", "recording_rows", "rows"]


def _scenario(name: str, duration: float, size: int, *sets: str):
    from testbed.config import load_scenario
    from testbed.config.overrides import parse_assignments

    given = [f"duration={duration}", f"fleet.size={size}", "fleet.spacing=20", *sets]
    return load_scenario(name, parse_assignments(given, "--set"))


def _loop_time(scenario, seed: int, mujoco: bool = False) -> tuple[float, float]:
    """(build, closed loop) wall time [s] of one fleet run (``mujoco``: it must be one model)."""
    from testbed.sim.fleet import build_fleet
    from testbed.sim.loop import run_vehicles

    t0 = time.perf_counter()
    built = build_fleet(scenario, "proposed", seed)
    t1 = time.perf_counter()
    if mujoco and built.physics is None:
        raise RuntimeError(f"{scenario.name}: not a MuJoCo fleet")
    logs = run_vehicles(built.vehicles, scenario.n_steps)
    t2 = time.perf_counter()
    events = built.physics.events if built.physics is not None else []
    if events or any(len(log.frame) != scenario.n_steps for log in logs):
        raise RuntimeError("the timed fleet did not run to its end without a collision")
    return t1 - t0, t2 - t1


def mujoco_loop_ratio(size: int = 50, duration: float = 20.0, repeats: int = 3) -> BenchRow:
    """The MuJoCo fleet's closed loop against ``size`` × one car's (best of ``repeats`` each)."""
    from testbed.config.fleet import FleetConfig

    one = _scenario("iso-dlc", duration, 1)
    many = dataclasses.replace(one, fleet=FleetConfig(size=size, spacing=20.0))
    warm = dataclasses.replace(one, fleet=FleetConfig(size=2, spacing=20.0))
    _loop_time(warm, 0, mujoco=True)  # compiled kernels and caches
    t_one = min(_loop_time(one, seed, mujoco=True)[1] for seed in range(repeats))
    runs = [_loop_time(many, seed, mujoco=True) for seed in range(repeats)]
    build, loop = min(b for b, _ in runs), min(lp for _, lp in runs)
    ratio = loop / (size * t_one)
    return BenchRow(
        f"MuJoCo fleet N = {size}, {duration:g} s: loop / ({size} x one car's)",
        ratio,
        "x",
        "<= 1.3 x",
        ratio <= 1.3,
        f"iso-dlc, proposed, 20 m apart, no cell/server; build_fleet then run_vehicles, best of "
        f"{repeats}: loop {loop:.2f} s (build {build:.2f} s, excluded), one car {t_one:.3f} s",
    )


def linear_realtime(size: int = 100, duration: float = 20.0, repeats: int = 2) -> BenchRow:
    """Real-time factor of ``size`` linear-plant vehicles on two cells and a 4-core server."""
    sc = _scenario(
        "linear-sim", duration, size,
        "network.uplink.rule=freshest", "network.downlink.rule=freshest",
        "fleet.cell.uplink.rate=2e7", "fleet.cell.downlink.rate=2e7",
        "fleet.server.cores=4", "fleet.server.compute={kind=\"constant\",value=0.002}",
    )  # fmt: skip
    runs = [_loop_time(sc, seed) for seed in range(repeats)]
    build, loop = min(b for b, _ in runs), min(lp for _, lp in runs)
    seconds = sc.n_steps * sc.network.control_period
    factor = seconds / loop
    return BenchRow(
        f"linear fleet N = {size}, proposed: real-time factor",
        factor,
        "x",
        ">= 10 x",
        factor >= 10.0,
        f"linear-sim {duration:g} s, uplink and downlink cells 20 Mbit/s, server 4 cores, 2 ms "
        f"a job; simulated time / loop wall time, best of {repeats}: loop {loop:.2f} s (build "
        f"{build:.2f} s, excluded; with it {seconds / (loop + build):.1f} x)",
    )


def recording_rows(size: int = 50, duration: float = 20.0, repeats: int = 3) -> list[BenchRow]:
    """Write time and size of a ``size``-car fleet's recording (linear plant)."""
    from testbed.review.fleet_recording import write_fleet_recording
    from testbed.sim.fleet import run_fleet

    result = run_fleet(_scenario("linear-sim", duration, size), "proposed", 0)
    n = len(result.logs[0].frame)
    times = []
    with tempfile.TemporaryDirectory(prefix="bench-fleet-") as tmp:
        out = Path(tmp) / "recording.rrd"
        t0 = time.perf_counter()
        write_fleet_recording(result, out)  # builds and caches the car's shapes
        first = time.perf_counter() - t0
        for _ in range(repeats):
            t0 = time.perf_counter()
            write_fleet_recording(result, out)
            times.append(time.perf_counter() - t0)
        size_mb = out.stat().st_size / 1e6
    t = sorted(times)[len(times) // 2]
    how = (
        f"write_fleet_recording of linear-sim, {size} cars x {n} steps, median of {repeats} "
        f"(the first, {first:.2f} s, builds the car's shapes: not counted)"
    )
    return [
        BenchRow(f"fleet recording write ({size} cars)", t, "s", "<= 5 s", t <= 5.0, how),
        BenchRow(f"fleet recording size ({size} cars)", size_mb, "MB", "<= 40 MB",
                 size_mb <= 40.0, how),
    ]  # fmt: skip


def rows(quick: bool = False) -> list[BenchRow]:
    """The fleet's rows (``quick``: 5 s runs and one repetition for the MuJoCo and linear rows)."""
    duration = 5.0 if quick else 20.0
    repeats = 1 if quick else 3
    out = [mujoco_loop_ratio(50, duration, repeats), cell_row(quick)]
    out.append(linear_realtime(100, duration, 1 if quick else 2))
    out.extend(recording_rows(50, 20.0, 1 if quick else 3))
    return out
