"""Benchmark of writing a run's Rerun recording (``testbed bench``)."""

from __future__ import annotations

from controllers import DelayBounds, LinearModelData, make_controller
from testbed.bench.core import BenchRow
from testbed.config.params import load_gains, load_vehicle
from testbed.network.channel import ChannelConfig, DelayModel
from testbed.plant.base import InitialCondition, SensorNoise
from testbed.plant.lateral_model import LateralModel
from testbed.plant.linear import LinearPlant
from testbed.plant.road import lane_change
from testbed.review.recording import bench_write
from testbed.sim.loop import run_closed_loop


def rows(quick: bool = False) -> list[BenchRow]:
    """Write time and size of the recording of a 400-step linear-plant run."""
    vehicle, gains = load_vehicle("hatchback"), load_gains("paper-sim")
    model = LateralModel.from_params(vehicle.lateral)
    path = lane_change()
    plant = LinearPlant(model, path, SensorNoise(), InitialCondition(1.0), vehicle.lateral.l_s)
    controller = make_controller(
        "proposed", LinearModelData.of(model), gains.K_lqr, gains.K, gains.L,
        DelayBounds(4, 7), DelayBounds(3, 5),
    )  # fmt: skip
    log = run_closed_loop(
        plant, controller, ChannelConfig(DelayModel.uniform(4, 7), rule="delay-line"),
        ChannelConfig(DelayModel.uniform(3, 5), rule="delay-line"), 400, seed=0,
    )  # fmt: skip
    return bench_write(log, path, repeat=3 if quick else 7)
