"""The controller interface and its construction contract.

A controller lives in the cloud: it sees only what the network delivers. At every control step
k the loop hands it the freshest sensor packet it holds (the measured output ``y`` and its stamp,
so the output delay d_k^O = k − stamp is known) and asks for the steering command u(k) [rad].
Alongside the command, the controller publishes telemetry: its prediction of the state at the
moment the command reaches the actuator (NaN where it makes none, as for LQR) and the output
delay it used.

The reference path's curvature along the planned route is known to the cloud in advance; it is
given at reset as one value per control step (``curvature[k]`` [1/m]).

Construction contract (docs/extending.md). A controller outside this package (referenced as
``package.module:Class``, ``path/to/file.py:Class`` or by a name registered under the entry-point
group ``testbed.controllers``) is a subclass of :class:`Controller` built as::

    MyController(setup, **options)

where ``setup`` is a :class:`ControllerSetup` (the discrete model, the control period, the told
delay bounds, the scenario's gain set and steering limit) and ``options`` are the entries of the
scenario's ``[controller.options]`` table. An option the constructor does not name is refused
(by name) before it is called, unless the constructor takes ``**kwargs``.

Each step returns the command u(k) [rad] as a real number. Optional telemetry: a controller that
declares ``telemetry_names`` fills ``self.telemetry[name]`` (a float) in every step; each name
becomes a column ``tel_<name>`` of the run's timeseries and an entity ``telemetry/<name>`` of its
Rerun recording.

Nothing in ``controllers/`` imports the plant, MuJoCo or the network emulator.
"""

from __future__ import annotations

import re
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

__all__ = [
    "TELEMETRY_NAME",
    "Controller",
    "ControllerSetup",
    "DelayBounds",
    "GainMatrices",
    "LinearModelData",
    "gain_row",
]

# A telemetry name: it becomes a column name and a Rerun entity path component.
TELEMETRY_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,39}$")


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
            object.__setattr__(self, name, int(value))
        if self.low > self.high:
            raise ValueError(f"low, high: need h1 <= h2, got h1={self.low}, h2={self.high}")

    @property
    def mean(self) -> int:
        """The mid-range delay, rounded to the nearest step (ties to even)."""
        return round((self.low + self.high) / 2)

    @property
    def delays(self) -> range:
        """Every delay in [h1, h2] [steps], smallest first."""
        return range(self.low, self.high + 1)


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


@dataclass(frozen=True)
class GainMatrices:
    """The scenario's gain set, as plain arrays (the paper's Table 2 / Table 6 layout).

    Attributes:
        K_lqr: (n,) gain of the LQR, u = K_lqr x.
        K: (n,) state-feedback gain of the predictor-observers.
        L: (n, n) observer gain.
        name: the gain set's name ("" when built in code).
    """

    K_lqr: np.ndarray
    K: np.ndarray
    L: np.ndarray
    name: str = ""

    def __post_init__(self) -> None:
        n = np.asarray(self.K_lqr, dtype=float).size
        object.__setattr__(self, "K_lqr", gain_row(self.K_lqr, n, "K_lqr"))
        object.__setattr__(self, "K", gain_row(self.K, n, "K"))
        ell = np.array(self.L, dtype=float)
        if ell.shape != (n, n) or not np.all(np.isfinite(ell)):
            raise ValueError(f"L: must be ({n}, {n}) and finite, got shape {ell.shape}")
        ell.setflags(write=False)
        object.__setattr__(self, "L", ell)


@dataclass(frozen=True)
class ControllerSetup:
    """Everything a controller is given at construction (the construction contract).

    Attributes:
        model: the nominal discrete model x(k+1) = A x + B u + P ρ, sampled at
            ``control_period``; its state is the controller's output y (n states).
        control_period: T_c [s].
        output_bounds: [h1^O, h2^O] as the controller is told them [steps].
        input_bounds: [h1^I, h2^I] as the controller is told them [steps].
        gains: the scenario's gain set.
        u_max: the scenario's steering saturation [rad], None for none.
        state_names: (n,) names of the states, e.g. ``("beta", "r", "psi_L", "y_L")``.
    """

    model: LinearModelData
    control_period: float
    output_bounds: DelayBounds
    input_bounds: DelayBounds
    gains: GainMatrices
    u_max: float | None = None
    state_names: tuple[str, ...] = ("beta", "r", "psi_L", "y_L")

    def __post_init__(self) -> None:
        if not isinstance(self.model, LinearModelData):
            raise ValueError("model: must be a LinearModelData")
        dt = self.control_period
        if isinstance(dt, bool) or not isinstance(dt, int | float) or not 0 < dt < float("inf"):
            raise ValueError(f"control_period: must be a number > 0 [s], got {dt!r}")
        for name in ("output_bounds", "input_bounds"):
            if not isinstance(getattr(self, name), DelayBounds):
                raise ValueError(f"{name}: must be a DelayBounds")
        if not isinstance(self.gains, GainMatrices) or self.gains.K.shape != (self.model.n,):
            raise ValueError(f"gains: must be a GainMatrices for {self.model.n} states")
        if len(self.state_names) != self.model.n:
            raise ValueError(f"state_names: must name {self.model.n} states")

    @property
    def n_states(self) -> int:
        """Number of states of the model (and length of y)."""
        return self.model.n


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
        telemetry_names: names of the optional scalar telemetry the controller publishes
            (letters, digits, '_'; empty for none).
        telemetry: after each step, name → value for every name of ``telemetry_names``.
    """

    name: str = "controller"
    needs_oracle: bool = False
    telemetry_names: tuple[str, ...] = ()

    def __init__(self, n_states: int) -> None:
        self.n_states = n_states
        self.prediction = np.full(n_states, np.nan)
        self.output_delay = -1
        self.telemetry: dict[str, float] = dict.fromkeys(self.telemetry_names, float("nan"))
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
        for key in self.telemetry_names:
            self.telemetry[key] = float("nan")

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
