"""Benchmark of writing a run's Rerun recording (``testbed bench``)."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from controllers import ControllerSetup, DelayBounds, GainMatrices, LinearModelData
from controllers.registry import build_controller
from testbed.bench.core import BenchRow
from testbed.network.channel import ChannelConfig
from testbed.network.delays import Uniform
from testbed.params import load_gains, load_vehicle
from testbed.plant.base import InitialCondition, SensorNoise
from testbed.plant.lateral_model import LateralModel
from testbed.plant.linear import LinearPlant
from testbed.plant.road import ReferencePath, lane_change
from testbed.review.recording import write_recording
from testbed.sim.loop import RunLog, run_closed_loop

__all__ = ["bench_write", "rows"]


def rows(quick: bool = False) -> list[BenchRow]:
    """Write time and size of the recording of a 400-step linear-plant run."""
    vehicle, gains = load_vehicle("hatchback"), load_gains("paper-sim")
    model = LateralModel.from_params(vehicle.lateral)
    path = lane_change()
    plant = LinearPlant(model, path, SensorNoise(), InitialCondition(1.0), vehicle.lateral.l_s)
    setup = ControllerSetup(
        LinearModelData.of(model), model.dt, DelayBounds(4, 7), DelayBounds(3, 5),
        GainMatrices(gains.K_lqr, gains.K, gains.L),
    )  # fmt: skip
    controller = build_controller("proposed", setup)
    log = run_closed_loop(
        plant, controller, ChannelConfig(Uniform(4, 7, unit="steps"), rule="delay-line"),
        ChannelConfig(Uniform(3, 5, unit="steps"), rule="delay-line"), 400, seed=0,
    )  # fmt: skip
    return bench_write(log, path, repeat=3 if quick else 7)


def bench_write(runlog: RunLog, path: ReferencePath, repeat: int = 7) -> list[BenchRow]:
    """Benchmark rows for ``testbed bench``: time and size of one run's recording.

    Args:
        runlog: the run to record (400 steps for the figure the goal is set for).
        path: its reference path.
        repeat: number of writes; the median is reported.

    Returns:
        Write time [ms] and file size [KiB] of a recording with the car's geometry, its ghosts
        and the road (goals for 400 steps: under 100 ms, under 2 MiB). The car's MuJoCo model
        and its shapes are built once per parameter set and cached (as for every run of a
        sweep), so the first write is not counted; its time is in the row's ``how``.
    """
    times = []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "recording.rrd"
        t0 = time.perf_counter()
        write_recording(runlog, path, out)  # compiles and caches the car's model and shapes
        first = 1e3 * (time.perf_counter() - t0)
        for _ in range(repeat):
            t0 = time.perf_counter()
            write_recording(runlog, path, out)
            times.append(time.perf_counter() - t0)
        size = out.stat().st_size
    ms = 1e3 * float(np.median(times))
    n = len(runlog.frame)
    how = (
        f"median of {repeat} write_recording calls, {n}-step run, car geometry and road "
        f"(the first call, {first:.0f} ms, builds the car's model: not counted)"
    )
    kib = size / 1024
    return [
        BenchRow(f"recording write ({n} steps)", ms, "ms", "< 100 ms", ms < 100.0, how),
        BenchRow(f"recording size ({n} steps)", kib, "KiB", "< 2048 KiB", kib < 2048, how),
    ]
