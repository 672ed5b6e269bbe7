"""Benchmark of writing a run's Rerun recording (``testbed bench``)."""

from __future__ import annotations

from controllers import DelayBounds, LinearModelData, make_controller
from testbed.benchmark import BenchRow
from testbed.lateral_model import LateralModel
from testbed.loop import run_closed_loop
from testbed.network import ChannelConfig, DelayModel
from testbed.params import load_gains, load_vehicle
from testbed.plant import InitialCondition, LinearPlant, SensorNoise
from testbed.recording import bench_write
from testbed.road import lane_change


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
