"""Gain scheduling across speed: controllers designed on a speed grid, interpolated at run time.

The lateral model's matrices depend on the speed v (A, B and the curvature term all scale with
it), so a controller designed for one speed is wrong at another. A scheduled controller holds one
design per grid speed v_1 < … < v_m and, at every step, interpolates linearly between the two
designs around the speed that matters for each part of it (speeds outside the grid are clamped
to its ends):

- :class:`ScheduledPredictorObserver` (the proposed controller): each grid point is a
  :class:`~controllers.predictor_observer.PredictorObserver` in the ``state`` formulation, whose
  observer state is the plant's current state in physical coordinates and whose windows (past
  commands, curvature) are the same at every speed; so the realisations can be interpolated:
  the observer's correction uses the designs around the **measured speed** (the model of the
  interval the measurement has to be carried over), the prediction to the actuation instant and
  the gain use the designs around the **planned speed over the delay horizon** (the mean planned
  speed from k to k + h̄^I, known to the cloud in advance).
- :class:`ScheduledLQR`: u = K(v) y with K interpolated at the measured speed.

Frozen-time: each step uses linear time-invariant designs at the current speeds, as if the speed
were to stay; the interpolated controller is not itself one of the designs, and nothing about
the speed's rate of change enters. What that means for the certificate: docs/speed.md.

Both fade their command out at low measured speed (:mod:`controllers.fade`) and keep the faded
command in their input history. The loop hands them the measured speed before each step
(:meth:`observe_speed`) and the planned speed at the start (:meth:`set_speed_plan`).

Nothing here imports the plant, MuJoCo or the network emulator.
"""

from __future__ import annotations

import numpy as np

from controllers.base import Controller, ControllerSetup, gain_row
from controllers.fade import DEFAULT_FADE, check_fade, fade_factor
from controllers.predictor_observer import PredictorObserver

__all__ = ["ScheduledLQR", "ScheduledPredictorObserver", "check_grid", "locate"]


def check_grid(speeds: np.ndarray | list[float], name: str = "speeds") -> np.ndarray:
    """The grid as a read-only float array; ValueError unless >= 2 strictly increasing speeds."""
    grid = np.array(speeds, dtype=float).reshape(-1)
    if grid.size < 2 or not np.all(np.isfinite(grid)) or np.any(grid <= 0):
        raise ValueError(f"{name}: must be at least two finite speeds > 0 m/s, got {speeds!r}")
    if np.any(np.diff(grid) <= 0):
        raise ValueError(f"{name}: must increase strictly, got {list(grid)}")
    grid.setflags(write=False)
    return grid


def locate(grid: np.ndarray, v: float) -> tuple[int, float]:
    """(j, w): v lies between grid[j] and grid[j+1] at weight w ∈ [0, 1] (clamped at the ends)."""
    j = int(np.searchsorted(grid, v)) - 1
    j = min(max(j, 0), len(grid) - 2)
    w = (v - grid[j]) / (grid[j + 1] - grid[j])
    return j, min(max(w, 0.0), 1.0)


def _grid(setup: ControllerSetup) -> tuple[np.ndarray, list]:
    """The grid speeds and gain sets of a setup's schedule; ValueError without one."""
    if not setup.schedule:
        raise ValueError("schedule: a scheduled controller needs a gain schedule ([controller])")
    return np.array([v for v, _, _ in setup.schedule]), [g for _, _, g in setup.schedule]


def _fade(setup: ControllerSetup) -> tuple[float, float]:
    if setup.speed is None or setup.speed.fade is None:
        return DEFAULT_FADE
    return setup.speed.fade


class _SpeedScheduled(Controller):
    """What the scheduled controllers share: the grid, the speeds, the fade."""

    speed_scheduled = True
    fades_itself = True

    def __init__(self, n_states: int, speeds: np.ndarray, fade: tuple[float, float]) -> None:
        super().__init__(n_states)
        self.speeds = check_grid(speeds)
        self.fade = check_fade(fade)
        self._v_meas = float(self.speeds[0])
        self._v_plan: np.ndarray | None = None
        self.scheduling_speed = float("nan")

    def set_speed_plan(self, v_plan: np.ndarray) -> None:
        """The planned speed per step (n_steps,) [m/s]; call after :meth:`reset`."""
        self._v_plan = np.asarray(v_plan, dtype=float)

    def observe_speed(self, v: float) -> None:
        """The measured speed [m/s] of the packet the next :meth:`step` receives."""
        if np.isfinite(v):
            self._v_meas = float(v)


class ScheduledLQR(_SpeedScheduled):
    """u = K(v) y, K interpolated on the grid at the measured speed, faded at low speed.

    Built from a setup with a ``schedule`` (each grid point's ``K_lqr``; ``u_max``; the fade of
    ``setup.speed``), or from bare arrays by :meth:`from_grid`, whose arguments are these:

    Args:
        speeds: (m,) grid speeds [m/s], increasing.
        gains: (m, n) the LQR gain of each grid point.
        u_max: steering saturation [rad] (None: none).
        fade: (v_off, v_on) of the low-speed fade [m/s].
    """

    name = "lqr"

    def __init__(self, setup: ControllerSetup) -> None:
        speeds, gains = _grid(setup)
        self._design(speeds, np.array([g.K_lqr for g in gains]), setup.u_max, _fade(setup))

    @classmethod
    def from_grid(
        cls,
        speeds: np.ndarray,
        gains: np.ndarray,
        u_max: float | None = None,
        fade: tuple[float, float] = DEFAULT_FADE,
    ) -> ScheduledLQR:
        """The scheduled LQR of bare arrays (the arguments of the class docstring)."""
        return cls._designed(speeds, gains, u_max, fade)  # type: ignore[return-value]

    def _design(
        self,
        speeds: np.ndarray,
        gains: np.ndarray,
        u_max: float | None,
        fade: tuple[float, float],
    ) -> None:
        k = np.array(gains, dtype=float)
        n = k.shape[-1]
        super().__init__(n, speeds, fade)
        if k.shape != (len(self.speeds), n):
            raise ValueError(f"gains: must be one (n,) row per grid speed, got {k.shape}")
        self.gains = np.array([gain_row(row, n) for row in k])
        self.u_max = u_max

    def step(self, k: int, y: np.ndarray, stamp: int) -> float:
        """u(k) = K(v) y(k), 0 before the first packet."""
        self.output_delay = k - stamp if stamp >= 0 else -1
        if stamp < 0:
            return 0.0
        v = self._v_meas
        j, w = locate(self.speeds, v)
        self.scheduling_speed = v
        u = float((1.0 - w) * (self.gains[j] @ y) + w * (self.gains[j + 1] @ y))
        if self.u_max is not None:
            u = min(max(u, -self.u_max), self.u_max)
        return u * fade_factor(v, self.fade)


class ScheduledPredictorObserver(_SpeedScheduled):
    """The proposed predictor-observer, scheduled across speed (see the module docstring).

    Args:
        speeds: (m,) grid speeds [m/s], increasing.
        designs: one :class:`PredictorObserver` per grid speed, ``formulation="state"``, all with
            the same delay bounds, law and saturation (each built from the model and gains of
            its speed).
        fade: (v_off, v_on) of the low-speed fade [m/s].

    Attributes:
        scheduling_speed: after each step, the planned speed the prediction used [m/s].
    """

    name = "proposed"

    def __init__(self, setup: ControllerSetup, law: str = "s-inverse") -> None:
        speeds, gains = _grid(setup)
        designs = [
            PredictorObserver.from_gains(
                model,
                g.K,
                g.L,
                setup.output_bounds,
                setup.input_bounds,
                law=law,  # type: ignore[arg-type]
                u_max=setup.u_max,
                formulation="state",
            )
            for (_, model, _), g in zip(setup.schedule, gains, strict=True)
        ]
        self._design(speeds, designs, _fade(setup))

    @classmethod
    def from_designs(
        cls,
        speeds: np.ndarray,
        designs: list[PredictorObserver],
        fade: tuple[float, float] = DEFAULT_FADE,
    ) -> ScheduledPredictorObserver:
        """The scheduled controller of designs made elsewhere (the class docstring's)."""
        return cls._designed(speeds, designs, fade)  # type: ignore[return-value]

    def _design(
        self,
        speeds: np.ndarray,
        designs: list[PredictorObserver],
        fade: tuple[float, float],
    ) -> None:
        if not designs:
            raise ValueError("designs: need one predictor-observer per grid speed")
        first = designs[0]
        super().__init__(first.n_states, speeds, fade)
        if len(designs) != len(self.speeds):
            raise ValueError(f"designs: {len(designs)} designs for {len(self.speeds)} speeds")
        for d in designs:
            if d.formulation != "state":
                raise ValueError("designs: each must use formulation 'state' (shared coordinates)")
            if (d.output_bounds, d.input_bounds, d.law, d.u_max) != (
                first.output_bounds,
                first.input_bounds,
                first.law,
                first.u_max,
            ):
                raise ValueError("designs: all must share delay bounds, law and u_max")
        self.designs = list(designs)
        self.output_bounds, self.input_bounds = first.output_bounds, first.input_bounds
        self.u_max = first.u_max
        self._m, self._r_len = first.window, first.curvature_window
        n = self.n_states
        pred = [np.hstack([d._pred_x, d._pred_u, d._pred_r]) for d in designs]
        use = [
            np.concatenate(
                [
                    np.broadcast_to(d._a_minus_l, (len(d._la_d), n, n)),
                    d._lw_u,
                    d._lw_r,
                    d._la_d,
                ],
                axis=2,
            )
            for d in designs
        ]  # (d_max+1, n, N + n) acting on [x̂, u_w, ρ_w, y]
        opened = [np.hstack([d.model.A, d.model_inputs, d.model_curvature]) for d in designs]
        est = [
            np.concatenate([d.estimate_output, d.estimate_inputs, d.estimate_curvature], axis=2)
            for d in designs
        ]  # acting on [y, u_w, ρ_w]
        pairs = range(len(designs) - 1)
        # Each interval's two neighbours stacked: one product gives both, then a blend.
        self._pred = [np.vstack([pred[j], pred[j + 1]]) for j in pairs]
        self._use = [np.concatenate([use[j], use[j + 1]], axis=1) for j in pairs]
        self._open = [np.vstack([opened[j], opened[j + 1]]) for j in pairs]
        self._est = [np.concatenate([est[j], est[j + 1]], axis=1) for j in pairs]
        self._now = np.array([d.model_now for d in designs])
        self._has_now = bool(self._now.any())
        self._lead = self.input_bounds.mean

    def reset(self, n_steps: int, curvature: np.ndarray | None = None) -> None:
        """Clear the observer and the input history."""
        super().reset(n_steps, curvature)
        d_max, h2 = self.output_bounds.high, self.input_bounds.high
        self._u_pad = np.zeros(self._m + n_steps)
        self._rho_pad = np.concatenate(
            [
                np.full(d_max, self._curvature[0]),
                self._curvature,
                np.full(h2 + 1, self._curvature[-1]),
            ]
        )
        self._z = np.zeros(self.n_states)
        self._initialised = False
        self._v_plan = None
        self._v_pred: np.ndarray | None = None

    def set_speed_plan(self, v_plan: np.ndarray) -> None:
        """The planned speed per step; the prediction uses its mean over [k, k + h̄^I]."""
        super().set_speed_plan(v_plan)
        v = np.asarray(v_plan, dtype=float)
        h = self._lead
        padded = np.concatenate([v, np.full(h, v[-1])])
        window = np.lib.stride_tricks.sliding_window_view(padded, h + 1)
        self._v_pred = window.mean(axis=1)[: len(v)]

    def _blend(self, out: np.ndarray, w: float) -> np.ndarray:
        half = len(out) // 2
        return (1.0 - w) * out[:half] + w * out[half:]

    def step(self, k: int, y: np.ndarray, stamp: int) -> float:
        """u(k) from the freshest packet; updates the observer to step k + 1."""
        d = k - stamp if stamp >= 0 else -1
        self.output_delay = d
        usable = 0 <= d <= self.output_bounds.high
        v_meas = self._v_meas
        j_obs, w_obs = locate(self.speeds, v_meas)
        u_win = self._u_pad[k : k + self._m]
        r_win = self._rho_pad[k : k + self._r_len]
        if usable and not self._initialised:
            est = self._est[j_obs][d] @ np.concatenate([y, u_win, r_win])
            self._z = self._blend(est, w_obs)
            self._initialised = True
        if not self._initialised:
            return 0.0
        v_act = float(self._v_pred[k]) if self._v_pred is not None else v_meas
        self.scheduling_speed = v_act
        j, w = locate(self.speeds, v_act)
        state = np.concatenate([self._z, u_win, r_win])
        out = self._blend(self._pred[j] @ state, w)
        u = float(out[-1])
        if self.u_max is not None:
            u = min(max(u, -self.u_max), self.u_max)
        u *= fade_factor(v_meas, self.fade)
        self.prediction = out[:-1]
        if usable:
            nxt = self._blend(self._use[j_obs][d] @ np.concatenate([state, y]), w_obs)
        else:
            nxt = self._blend(self._open[j_obs] @ state, w_obs)
        if self._has_now:
            nxt += ((1.0 - w_obs) * self._now[j_obs] + w_obs * self._now[j_obs + 1]) * u
        self._z = nxt
        self._u_pad[self._m + k] = u
        return u
