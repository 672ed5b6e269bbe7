"""Benchmarks of the MuJoCo plant (``testbed bench``): overhead over bare MuJoCo, real-time factor.

The reference is MuJoCo alone: ``mj_step`` with ``nstep`` (the loop in C, no Python per step)
over the same compiled model, from the same initial state, for the same number of physics steps.
Against it are timed (a) the plant alone, ``step()`` and ``measure()`` once per control period
with a fixed steering command, and (b) a full 20 s closed-loop run (``run_closed_loop``, the
proposed controller, the paper's simulation delays) on the plant. Each variant is repeated and
the fastest repetition kept, which is the figure least disturbed by other load on the machine;
times are the thread's CPU time, so that other processes on a shared machine count less.
"""

from __future__ import annotations

import copy
import time

import mujoco

from testbed.bench.core import BenchRow
from testbed.params import load_vehicle
from testbed.plant.base import InitialCondition, SensorNoise
from testbed.plant.mujoco.plant import MujocoPlant
from testbed.plant.road import lane_change

__all__ = ["LOOP_RATIO_TARGET", "RATIO_TARGET", "RUN_SECONDS", "main", "rows"]

RUN_SECONDS = 20.0
RATIO_TARGET = 1.5
LOOP_RATIO_TARGET = 1.08  # the loop's share of a MuJoCo run: closed loop over the plant's own


def _plant(name: str = "hatchback", speed: float = 5.0) -> MujocoPlant:
    return MujocoPlant(
        load_vehicle(name), lane_change(), speed, SensorNoise(), InitialCondition(offset=1.0)
    )


def _bare(plant: MujocoPlant, n_physics: int) -> float:
    """Wall time [s] of ``n_physics`` bare MuJoCo steps from the plant's reset state."""
    plant.reset(0)
    data = copy.copy(plant.data)
    t0 = time.thread_time()
    mujoco.mj_step(plant.model, data, nstep=n_physics)
    return time.thread_time() - t0


def _open_loop(plant: MujocoPlant, n_periods: int) -> float:
    """Wall time [s] of ``n_periods`` control periods of the plant with a fixed command."""
    plant.reset(0)
    t0 = time.thread_time()
    for _ in range(n_periods):
        plant.step(0.01)
        plant.measure()
    return time.thread_time() - t0


def _replay(plant: MujocoPlant, commands) -> float:
    """Wall time [s] of the plant alone driven by the commands a closed loop applied."""
    plant.reset(0)
    t0 = time.thread_time()
    for u in commands:
        plant.state()
        plant.pose()
        plant.measure()
        plant.step(u)
    return time.thread_time() - t0


def _closed_loop(plant: MujocoPlant, n_periods: int) -> tuple[float, int, list[float]]:
    """Wall time [s], control steps run and the applied steering of a run of ``proposed``."""
    from controllers import ControllerSetup, DelayBounds, GainMatrices, LinearModelData
    from controllers.registry import build_controller
    from testbed.network.channel import ChannelConfig
    from testbed.network.delays import Uniform
    from testbed.params import load_gains
    from testbed.plant.lateral_model import LateralModel
    from testbed.sim.loop import run_closed_loop

    lat = plant.vehicle.lateral
    gains = load_gains("paper-sim")
    model = LinearModelData.of(LateralModel.from_params(lat, plant.dt, plant.speed))
    setup = ControllerSetup(
        model, plant.dt, DelayBounds(4, 7), DelayBounds(3, 5),
        GainMatrices(gains.K_lqr, gains.K, gains.L),
    )  # fmt: skip
    controller = build_controller("proposed", setup)
    up = ChannelConfig(Uniform(4, 7, unit="steps"), rule="delay-line")
    down = ChannelConfig(Uniform(3, 5, unit="steps"), rule="delay-line")
    t0 = time.thread_time()
    log = run_closed_loop(plant, controller, up, down, n_periods, seed=0)
    return time.thread_time() - t0, len(log.frame), log.frame["u_applied"].tolist()


def rows(quick: bool = False) -> list[BenchRow]:
    """Bare MuJoCo vs the plant per physics step, their ratio, and the real-time factor.

    Args:
        quick: fewer repetitions.
    """
    plant = _plant()
    n_periods = round(RUN_SECONDS / plant.dt)
    n_physics = n_periods * plant.timing.substeps
    repeat = 2 if quick else 5
    bare, open_loop, closed, replay, closed_steps = [], [], [], [], n_periods
    # Interleaved repetitions, so that a burst of load elsewhere hits all variants alike.
    for _ in range(repeat):
        bare.append(_bare(plant, n_physics))
        open_loop.append(_open_loop(plant, n_periods))
        wall, closed_steps, applied = _closed_loop(plant, n_periods)
        closed.append(wall)
        replay.append(_replay(plant, applied))
    bare_us = min(bare) / n_physics * 1e6
    plant_us = min(open_loop) / n_physics * 1e6
    closed_us = min(closed) / (closed_steps * plant.timing.substeps) * 1e6
    how = (
        f"hatchback, 5 m/s, lane change, {plant.timing.physics_step * 1e3:g} ms step, "
        f"{n_physics} physics steps, fastest of {repeat}"
    )
    ratio_open = plant_us / bare_us
    ratio_closed = closed_us / bare_us
    return [
        BenchRow("plant: bare mj_step", bare_us, "us", "", None, f"mj_step(nstep=N); {how}"),
        BenchRow(
            "plant: step()+measure() per physics step",
            plant_us,
            "us",
            "",
            None,
            f"fixed steering 0.01 rad; {how}",
        ),
        BenchRow(
            "plant: open-loop / bare mj_step",
            ratio_open,
            "x",
            f"<= {RATIO_TARGET:g} x",
            ratio_open <= RATIO_TARGET,
            "ratio of the two rows above",
        ),
        BenchRow(
            "plant: 20 s closed loop / bare mj_step",
            ratio_closed,
            "x",
            f"<= {RATIO_TARGET:g} x",
            ratio_closed <= RATIO_TARGET,
            f"run_closed_loop, proposed, d^O in [4,7], d^I in [3,5], {closed_steps} steps; {how}",
        ),
        BenchRow(
            "plant: 20 s closed loop / the plant's own open loop",
            min(closed) / min(replay),
            "x",
            f"<= {LOOP_RATIO_TARGET:g} x",
            min(closed) / min(replay) <= LOOP_RATIO_TARGET,
            "the open loop replays the closed loop's applied steering (the same physics steps) "
            "with the sensor's calls: what loop, channels and controller add",
        ),
        BenchRow(
            "plant: real-time factor, 20 s closed loop",
            closed_steps * plant.dt / min(closed),
            "x",
            "",
            None,
            "simulated time / wall time",
        ),
    ]


def main() -> None:
    """Print the rows (``python -m testbed.bench.plant``)."""
    for r in rows():
        ok = "" if r.ok is None else ("ok" if r.ok else "NO")
        print(f"{r.name:45s} {r.value:10.3f} {r.unit:3s} {r.target:10s} {ok:3s} {r.how}")


if __name__ == "__main__":
    main()
