"""A platoon of MuJoCo SUVs: the point-mass platoon's interface on the fleet's one model.

:class:`MujocoPlatoon` puts the platoon's vehicles in one
:class:`~testbed.plant.mujoco.fleet.MujocoFleet`
(one ``mj_step`` for all, the hulls' contact is the collision event), one behind the other on
the scenario's road, and offers :func:`testbed.sim.platoon.run_platoon` what
:class:`~testbed.plant.longitudinal.PointMassPlatoon` offers: every vehicle's
[x, v, a] (x its front bumper's arc length along the road, v its forward speed, a the mean rate
of that speed over the last period), the gaps and closing rates, ``step(u)`` with every
vehicle's applied acceleration demand, and the first collision.

Longitudinally each car is driven by its drive/brake actuator
(:class:`~testbed.plant.mujoco.actuators.DriveBrake`, the ``[speed.drive]`` limits, its force
lag τ = ``platoon.actuator_lag``, the lag the CACC is designed for), so the acceleration the
CACC commands reaches the road through the tyres' slip. Laterally each car keeps to the road
on board: the ``[controller]``'s LQR gain (``gains``, ``n_states``, ``u_max``) on the car's own
measured [β, r, ψ_L, y_L] (the ``[noise]``) at t_k, with no network in that loop; or, with
``platoon.steering`` naming a lateral controller, ``step`` is handed each car's steering from
the cloud (:class:`testbed.sim.platoon.CloudSteering`) and the sensor reads
:meth:`MujocoPlatoon.measure_lateral` for the packets. A lane change
of the road is therefore driven by the whole platoon, each car where it reaches it, and the
gap is measured along the road (arc length), not as a straight line.

A car that leaves the road (|y_L| beyond the divergence limit) or whose physics fails (a MuJoCo
warning that resets the state, a non-finite velocity) stops the run: :meth:`MujocoPlatoon.fault`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from controllers.lqr import LQRController
from testbed.config.schema import Scenario
from testbed.plant.base import InitialCondition
from testbed.plant.longitudinal import PlatoonGaps
from testbed.plant.mujoco.fleet import CarSetup, MujocoFleet
from testbed.sim import build
from testbed.sim.loop import DIVERGENCE_LIMIT
from testbed.sim.platoon import platoon_length, platoon_road

__all__ = ["MujocoPlatoon"]


class MujocoPlatoon(PlatoonGaps):
    """The platoon's SUVs in one MuJoCo model (the module docstring).

    Args:
        scenario: a ``[platoon]`` scenario on ``plant.kind = "mujoco"``.
        speed: every car's initial speed [m/s].
        spacing: the distance between consecutive cars' front bumpers at the start [m]; the
            last follower starts at ``road.initial_s``.
        seeds: each car's sensor-noise seed, leader first.
        n_steps: the control steps of the run (the lateral columns are kept for them).

    Attributes:
        z: (N, 3) the true [x, v, a] of every vehicle at the current step.
        u: (N,) the commands applied over the last period [m/s^2].
        collision: (step, follower) of the first contact of two hulls (the follower the one
            behind), None while there is none.
        length: L, the SUV's length [m] (gap = x_{i−1} − x_i − L).
        lateral: (n_steps + 1, N, 5) every car's world x, y [m], yaw [rad], y_L [m] and applied
            steering [rad] at each step.
    """

    def __init__(
        self, scenario: Scenario, speed: float, spacing: float, seeds: list[int], n_steps: int
    ) -> None:
        pc = scenario.platoon
        assert pc is not None
        size = pc.followers + 1
        p, c = scenario.plant, scenario.controller
        start = build.initial(scenario)
        lead = start.s + pc.followers * spacing
        # A road long enough for the leader, who starts the platoon's length ahead.
        path = platoon_road(scenario, spacing)
        drive = dataclasses.replace(scenario.speed.drive, time_constant=pc.actuator_lag)
        cars = [
            CarSetup(
                vehicle=p.vehicle,
                path=path,
                speed=speed,
                noise=scenario.noise,
                initial=InitialCondition(start.offset, start.heading, lead - i * spacing),
                drive=drive,
            )
            for i in range(size)
        ]
        self.fleet = MujocoFleet(
            cars,
            control_period=scenario.network.control_period,
            physics_step=p.physics_step,
            tyre_mode=p.tyre,
        )
        for car, seed in zip(self.fleet.cars, seeds, strict=True):
            car.reset(seed)
        self.length = platoon_length(scenario)  # the SUV's, bumper to bumper
        self._path = path
        self._start = [car.station() for car in self.fleet.cars]
        lat = p.vehicle.lateral
        self._front = (lat.l_f - lat.l_r) / 2 + self.length / 2  # CG to front bumper [m]
        self._seen = np.arange(4 - c.n_states, 4)
        self._keep = [LQRController.from_gain(c.gains.K_lqr, c.u_max) for _ in range(size)]
        self.lateral = np.full((n_steps + 1, size, 5), np.nan)
        self.u = np.zeros(size)
        self.collision: tuple[int, int] | None = None
        self._pairs: list[tuple[int, int]] = []
        self._k = 0
        self._sample()

    @property
    def size(self) -> int:
        """Number of vehicles N (leader included)."""
        return len(self.fleet)

    def _sample(self) -> None:
        """The true state of every car at the current step (z and the lateral columns)."""
        z = np.empty((self.size, 3))
        row = self.lateral[min(self._k, len(self.lateral) - 1)]
        for i, car in enumerate(self.fleet.cars):
            va = car.longitudinal()
            z[i] = (car.station() + self._front, va[0], va[1])
            x, y, yaw = car.pose()
            row[i] = (x, y, yaw, car.state()[3], car.steering_applied)
        self.z = z

    def step(self, u: np.ndarray, steering: np.ndarray | None = None) -> None:
        """Advance one control period with each car's demand ``u`` (N,) [m/s^2].

        Args:
            u: each car's applied acceleration demand [m/s^2].
            steering: each car's applied steering from the cloud [rad]; None: each car steers
                on board (its LQR on its measurement now).
        """
        u = np.asarray(u, dtype=float)
        self.u = u.copy()
        k, seen, cars = self._k, self._seen, self.fleet.cars
        if steering is None:
            for car, keep, accel in zip(cars, self._keep, u, strict=True):
                car.step(keep.step(k, car.measure()[seen], k), float(accel))
        else:
            for car, delta, accel in zip(cars, steering, u, strict=True):
                car.step(float(delta), float(accel))
        self.fleet.advance()
        self._k += 1
        self._sample()
        if self.collision is None:
            pairs = self.fleet.collisions()
            if pairs:
                self.collision = (self._k, max(pairs[0]))
                self._pairs = pairs

    def events(self) -> list[dict[str, object]]:
        """The collision event, as a fleet's: one per pair of cars whose hulls touched.

        ``step`` is the control step after which they touched, ``t`` [s] the end of its period.
        """
        if self.collision is None:
            return []
        at = self.collision[0]
        t = at * self.fleet.timing.control_period
        return [
            {"kind": "collision", "vehicles": [i, j], "step": at - 1, "t": t}
            for i, j in self._pairs
        ]

    def measure_lateral(self) -> np.ndarray:
        """(N, 4) every car's measured [β, r, ψ_L, y_L] now (its sensor noise drawn)."""
        return np.array([car.measure() for car in self.fleet.cars])

    def curvature_ahead(self, distance: np.ndarray) -> np.ndarray:
        """(N, len(distance)) the road's curvature where each car will be, ``distance`` ahead.

        Args:
            distance: how far each car has gone from its start [m] (the planned distance).
        """
        d = np.asarray(distance, dtype=float)
        return np.array([self._path.curvature_at(s0 + d) for s0 in self._start])

    def fault(self, index: int) -> str | None:
        """Why vehicle ``index`` cannot go on (off the road, its physics failed), else None."""
        car = self.fleet.cars[index]
        y_l = self.lateral[min(self._k, len(self.lateral) - 1), index, 3]
        if abs(y_l) > DIVERGENCE_LIMIT:
            return f"vehicle {index}: |y_L| > {DIVERGENCE_LIMIT} m at step {self._k - 1}"
        warning = car.warning
        if car.failed or (warning is not None and "non-finite" in warning):
            return f"vehicle {index}: {warning}"
        return None

    def columns(self, n: int) -> dict[str, np.ndarray]:
        """Each car's lateral motion over the first ``n`` steps: name → (n, N) array.

        ``world_x``, ``world_y`` [m] and ``yaw`` [rad] of its CG, ``y_L`` [m] its preview
        offset from the road, ``steer`` [rad] the road-wheel angle after the actuator.
        """
        names = ("world_x", "world_y", "yaw", "y_L", "steer")
        return {name: self.lateral[:n, :, j] for j, name in enumerate(names)}

    def warnings(self) -> list[str]:
        """Every car's numerical trouble since the start (MuJoCo warnings, NaN), one line each."""
        return [f"vehicle {i}: {c.warning}" for i, c in enumerate(self.fleet.cars) if c.warning]
