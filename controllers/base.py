"""The controller interface.

A controller lives in the cloud: it sees only what the network delivers. At every control step
k the loop hands it the freshest sensor packet it holds (the measured output ``y`` and its stamp,
so the output delay d_k^O = k − stamp is known) and asks for the steering command u(k) [rad].
Alongside the command, the controller publishes telemetry: its prediction of the state at the
moment the command reaches the actuator (NaN where it makes none, as for LQR) and the output
delay it used.

The reference path's curvature along the planned route is known to the cloud in advance; it is
given at reset as one value per control step (``curvature[k]`` [1/m]).

Nothing in ``controllers/`` imports the plant, MuJoCo or the network emulator.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

__all__ = ["Controller", "DelayBounds", "LinearModelData", "gain_row"]


@dataclass(frozen=True)
class DelayBounds:
    """Bounds [h1, h2] of a delay in control steps, as the controller is told them.

    Attributes:
        low: h1 >= 0 [steps].
        high: h2 >= h1 [steps].
    """

    low: int
    high: int

    def __post_init__(self) -> None:
        for name in ("low", "high"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer):
                raise ValueError(f"{name}: must be an integer number of steps, got {value!r}")
            if value < 0:
                raise ValueError(f"{name}: delay bound must be >= 0 steps, got {value}")
        if self.low > self.high:
            raise ValueError(f"low, high: need h1 <= h2, got h1={self.low}, h2={self.high}")

    @property
    def mean(self) -> int:
        """The mid-range delay, rounded to the nearest step (ties to even)."""
        return round((self.low + self.high) / 2)


@dataclass(frozen=True)
class LinearModelData:
    """The controller's nominal discrete model x(k+1) = A x + B u + P ρ.

    Attributes:
        A: (n, n) state matrix.
        B: (n,) input vector.
        P: (n,) curvature vector.
    """

    A: np.ndarray
    B: np.ndarray
    P: np.ndarray

    def __post_init__(self) -> None:
        a = np.array(self.A, dtype=float)
        n = a.shape[0]
        if a.ndim != 2 or a.shape != (n, n):
            raise ValueError(f"A: must be square, got shape {a.shape}")
        b = np.array(self.B, dtype=float).reshape(-1)
        p = np.array(self.P, dtype=float).reshape(-1)
        if b.shape != (n,) or p.shape != (n,):
            raise ValueError(f"B, P: must have shape ({n},), got {b.shape}, {p.shape}")
        for name, arr in (("A", a), ("B", b), ("P", p)):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name}: every entry must be finite")
            arr.setflags(write=False)
        object.__setattr__(self, "A", a)
        object.__setattr__(self, "B", b)
        object.__setattr__(self, "P", p)

    @property
    def n(self) -> int:
        """Number of states."""
        return self.A.shape[0]

    @classmethod
    def of(cls, model: object) -> LinearModelData:
        """Take A, B, P from any object that has them (e.g. a testbed LateralModel)."""
        return cls(model.A, model.B, model.P)  # type: ignore[attr-defined]


def gain_row(gain: np.ndarray, n: int, name: str = "K") -> np.ndarray:
    """A state-feedback gain as a read-only (n,) row; ValueError naming ``name`` otherwise."""
    k = np.array(gain, dtype=float)
    if k.ndim == 2 and k.shape[0] == 1:
        k = k[0]
    if k.shape != (n,):
        raise ValueError(f"{name}: must have shape (1, {n}) for a {n}-state model, got {k.shape}")
    if not np.all(np.isfinite(k)):
        raise ValueError(f"{name}: every entry must be finite")
    k.setflags(write=False)
    return k


class Controller(ABC):
    """A cloud controller.

    Attributes:
        name: the controller's name (``lqr``, ``mpc``, ``mpc-delay-aware``, ``gonzalez``,
            ``proposed``).
        n_states: length of the output y it expects.
        prediction: (n,) after each step, the predicted state at the actuation instant of the
            command just computed (NaN where the controller makes no prediction).
        output_delay: after each step, the d_k^O it used (-1 before the first packet).
        needs_oracle: True for a controller that must be handed the inputs actually applied.
    """

    name: str = "controller"
    needs_oracle: bool = False

    def __init__(self, n_states: int) -> None:
        self.n_states = n_states
        self.prediction = np.full(n_states, np.nan)
        self.output_delay = -1
        self._curvature = np.zeros(1)

    def reset(self, n_steps: int, curvature: np.ndarray | None = None) -> None:
        """Prepare for a run of ``n_steps`` steps with the planned curvature (n_steps,) [1/m]."""
        if curvature is None:
            curvature = np.zeros(n_steps)
        curvature = np.asarray(curvature, dtype=float)
        if curvature.shape != (n_steps,) or not np.all(np.isfinite(curvature)):
            raise ValueError(f"curvature: must be {n_steps} finite values, got {curvature.shape}")
        self._curvature = curvature
        self.prediction = np.full(self.n_states, np.nan)
        self.output_delay = -1

    def attach_oracle(self, applied_inputs: np.ndarray) -> None:
        """Give the controller the array of inputs actually applied, filled in as the run goes.

        Only a simulator can do this; only controllers with ``needs_oracle`` use it.
        """
        raise TypeError(f"{self.name}: takes no oracle input")

    @abstractmethod
    def step(self, k: int, y: np.ndarray, stamp: int) -> float:
        """Compute u(k) [rad] from the freshest delivered output.

        Args:
            k: the current control step.
            y: (n,) the measured output of the freshest packet held (ignored when stamp < 0).
            stamp: the step that packet was sampled at; -1 when nothing has arrived yet.
        """
