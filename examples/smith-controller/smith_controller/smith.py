"""A Smith-predictor-style controller: state feedback on the state predicted over the delays.

The delayed measurement y = x(k − d^O) is carried forward through the nominal model to the
instant the command will act, k + d̄^I, with the commands this controller sent (each assumed
applied d̄^I steps after it was sent) and the planned curvature; u = K x̂(k + d̄^I). Unlike the
paper's predictor-observer it has no observer: it trusts each measurement as it comes.

It follows the testbed's construction contract (docs/extending.md): ``SmithPredictor(setup,
**options)`` with the options below, set in a scenario's ``[controller.options]``.
"""

from __future__ import annotations

import numpy as np

from controllers.base import Controller, ControllerSetup

GAINS = ("K_lqr", "K")


class SmithPredictor(Controller):
    """u(k) = K x̂(k + d̄^I), x̂ propagated from the freshest measurement.

    Args:
        setup: the testbed's ControllerSetup (model, control period, delay bounds, gains).
        gain: which gain of the scenario's gain set to use, ``K_lqr`` or ``K``.
        input_delay: the input delay d̄^I assumed [steps]; None for the told bounds' mean.
        u_max: steering saturation [rad]; None for the scenario's.
    """

    name = "smith"
    telemetry_names = ("horizon", "pred_offset")

    def __init__(
        self,
        setup: ControllerSetup,
        gain: str = "K_lqr",
        input_delay: int | None = None,
        u_max: float | None = None,
    ) -> None:
        super().__init__(setup.n_states)
        if gain not in GAINS:
            raise ValueError(f"gain: got {gain!r}; allowed: {', '.join(GAINS)}")
        d_in = setup.input_bounds.mean if input_delay is None else input_delay
        if isinstance(d_in, bool) or not isinstance(d_in, int) or d_in < 0:
            raise ValueError(f"input_delay: must be an integer >= 0 [steps], got {d_in!r}")
        self.K = np.asarray(getattr(setup.gains, gain), dtype=float)
        self.A = setup.model.A
        self.B = setup.model.B
        self.P = setup.model.P
        self.input_delay = d_in
        self.u_max = setup.u_max if u_max is None else float(u_max)
        self._sent = np.zeros(1)

    def reset(self, n_steps: int, curvature: np.ndarray | None = None) -> None:
        """Forget the commands sent; take the run's planned curvature (n_steps,) [1/m]."""
        super().reset(n_steps, curvature)
        self._sent = np.zeros(n_steps)

    def step(self, k: int, y: np.ndarray, stamp: int) -> float:
        """u(k) [rad] from the freshest measurement ``y`` sampled at ``stamp``."""
        if stamp < 0:
            self.output_delay = -1
            self.telemetry["horizon"] = float("nan")
            self.telemetry["pred_offset"] = float("nan")
            return 0.0
        self.output_delay = k - stamp
        x = np.array(y, dtype=float)
        rho = self._curvature
        last = len(rho) - 1
        for j in range(stamp, k + self.input_delay):
            sent = j - self.input_delay  # the command acting at j was sent d̄^I steps earlier
            u_j = self._sent[sent] if 0 <= sent < k else 0.0
            x = self.A @ x + self.B * u_j + self.P * rho[min(j, last)]
        u = float(self.K @ x)
        if self.u_max is not None:
            u = min(max(u, -self.u_max), self.u_max)
        self._sent[k] = u
        self.prediction = x
        self.telemetry["horizon"] = float(k + self.input_delay - stamp)
        self.telemetry["pred_offset"] = float(x[-1])
        return u
