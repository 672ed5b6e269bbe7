"""A fleet's MuJoCo physics in the loop: one shared plant stage that steps every car at once.

Each vehicle of a MuJoCo fleet drives a :class:`testbed.plant.mujoco.fleet.FleetCar` of one
:class:`testbed.plant.mujoco.fleet.MujocoFleet`. :class:`FleetPlantStep` takes the place of every
vehicle's own :class:`testbed.sim.stages.PlantStep`: in each control step it runs each live
vehicle's plant stage (which only sets that car's commands: steering, and the speed side's
target or acceleration demand), then advances the physics once for all cars, then records each
car's applied steering. A collision between two cars' hulls ends the run of every vehicle there
(:class:`testbed.sim.stages.StopRun`), its ``collision`` event kept in
:attr:`FleetPlantStep.events`.
"""

from __future__ import annotations

from typing import Any

from testbed.config import Scenario
from testbed.plant.mujoco.fleet import CarSetup, MujocoFleet
from testbed.sim import build
from testbed.sim.stages import PlantStep, Stage, StopRun

__all__ = ["FleetPlantStep", "car_setup", "mujoco_fleet"]


def car_setup(scenario: Scenario) -> CarSetup:
    """A vehicle's car from its own scenario, as :func:`testbed.sim.build.plant` makes it alone."""
    p, plan, sc = scenario.plant, build.speed_plan(scenario), scenario.speed
    return CarSetup(
        vehicle=p.vehicle,
        path=build.road(scenario),
        speed=p.speed if plan is None else float(plan.v[0]),
        noise=scenario.noise,
        initial=build.initial(scenario),
        drive=None if plan is None or sc.control == "vehicle" else sc.drive,
    )


def mujoco_fleet(scenarios: list[Scenario]) -> MujocoFleet:
    """One MuJoCo model for the vehicles' scenarios (physics step and tyre mode: the first's)."""
    first = scenarios[0]
    return MujocoFleet(
        [car_setup(vs) for vs in scenarios],
        control_period=first.network.control_period,
        physics_step=first.plant.physics_step,
        tyre_mode=first.plant.tyre,
    )


class FleetPlantStep(Stage):
    """The vehicles' plant stages as one shared stage (see the module docstring).

    Args:
        physics: the fleet's model.
        steps: each vehicle's own plant stage, in index order (its plant the fleet's car).

    Attributes:
        events: the run's events; a collision's is ``{"kind": "collision", "vehicles": [i, j],
            "t": t, "step": k}``, t [s] the end of the period in which the hulls touched.
    """

    def __init__(self, physics: MujocoFleet, steps: list[PlantStep]) -> None:
        self.physics, self.steps = physics, steps
        self.live = list(range(len(steps)))
        self.events: list[dict[str, Any]] = []

    def step(self, k: int) -> None:
        """Set every live car's commands, advance the physics one period, check for contact."""
        for i in self.live:
            self.raising = i
            self.steps[i].step(k)  # sets the car's commands; its steering is read below
        self.raising = None
        self.physics.advance()
        for i in self.live:
            stage = self.steps[i]
            stage.steer[k] = stage.plant.steering_applied
        pairs = self.physics.collisions()
        if pairs:
            t = (k + 1) * self.physics.timing.control_period
            self.events += [
                {"kind": "collision", "vehicles": [i, j], "t": t, "step": k} for i, j in pairs
            ]
            who = ", ".join(f"{i} and {j}" for i, j in pairs)
            raise StopRun(f"collision of vehicles {who} at t = {t:.3f} s", tag=self.events)

    def vehicle_stopped(self, index: int, k: int) -> None:
        """Vehicle ``index`` left the run: its car keeps its last commands."""
        if index in self.live:
            self.live.remove(index)
