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

import math
import re
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

__all__ = [
    "GAP_SOURCES",
    "PLATOON_PACKET",
    "TELEMETRY_NAME",
    "Controller",
    "ControllerSetup",
    "DelayBounds",
    "GainMatrices",
    "GapSource",
    "LinearModelData",
    "PlatoonData",
    "RoadPreview",
    "SpeedData",
    "VehicleData",
    "gain_row",
]

# A telemetry name: it becomes a column name and a Rerun entity path component.
TELEMETRY_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,39}$")

# Where a platoon follower's gap comes from: the cloud's difference of the two vehicles' delayed
# positions, or the follower's radar, measured on board and sent up with its own packet.
GapSource = Literal["cloud", "radar"]
GAP_SOURCES: tuple[str, ...] = get_args(GapSource)
# A platoon vehicle's sensor packet, in this order: position of the front bumper along the road
# [m], speed [m/s], acceleration [m/s^2], the acceleration command its actuator applied [m/s^2],
# the radar's gap to the predecessor [m] and its closing rate v_{i-1} - v_i [m/s] (NaN for the
# leader, which has no predecessor).
PLATOON_PACKET = ("x", "v", "a", "u", "gap", "gap_rate")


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


def _read_only(values: object, name: str, shape: tuple[int, ...] | None = None) -> np.ndarray:
    arr = np.array(values, dtype=float)
    if shape is not None and arr.shape != shape:
        raise ValueError(f"{name}: must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: every entry must be finite")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class VehicleData:
    """The controlled vehicle as the cloud knows it (its parameter set).

    Sign conventions (the paper's model, and every column of a run): x forward, y left, z up;
    yaw ψ and the yaw rate r positive counter-clockwise seen from above; a positive steering
    command u turns the front wheels, and the car, to the left. ``y_L`` is the car's lateral
    offset from the path at the preview point (``preview_distance`` ahead of the CG), positive
    when the car is left of the path (ẏ_L = v β + l_s r + v ψ_L); ``psi_L`` is the car's
    heading minus the path's (ψ̇_L = r − v ρ). So a car left of its path (y_L > 0) is brought
    back by a negative u: every shipped gain has a negative y_L entry. The world pose
    ``pos_x, pos_y`` is the centre of gravity's.

    Attributes:
        l_f: CG to front axle [m].
        l_r: CG to rear axle [m].
        preview_distance: l_s, ahead of the CG, where ``y_L`` is measured [m].
        mass: total mass [kg].
        yaw_inertia: I_z about the CG [kg m^2].
        c_f: front-axle cornering stiffness [N/rad] (both wheels).
        c_r: rear-axle cornering stiffness [N/rad] (both wheels).
        steer_max: the road-wheel angle's limit [rad] (None: not known).
        steer_rate_max: the steering actuator's rate limit at the road wheel [rad/s] (None:
            not known).
    """

    l_f: float
    l_r: float
    preview_distance: float
    mass: float
    yaw_inertia: float
    c_f: float
    c_r: float
    steer_max: float | None = None
    steer_rate_max: float | None = None

    def __post_init__(self) -> None:
        for name in ("l_f", "l_r", "mass", "yaw_inertia", "c_f", "c_r"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and 0 < value < float("inf")):
                raise ValueError(f"{name}: must be a number > 0, got {value!r}")
        if not 0 <= self.preview_distance < float("inf"):
            raise ValueError(f"preview_distance: must be >= 0 m, got {self.preview_distance!r}")
        for name in ("steer_max", "steer_rate_max"):
            value = getattr(self, name)
            if value is not None and not 0 < value < float("inf"):
                raise ValueError(f"{name}: must be > 0 or None, got {value!r}")

    @property
    def wheelbase(self) -> float:
        """l_f + l_r [m]."""
        return self.l_f + self.l_r


@dataclass(frozen=True)
class SpeedData:
    """The vehicle's speed as planned, known to the cloud in advance.

    Attributes:
        speed: the scenario's speed, the one the nominal model is sampled at [m/s].
        plan: (n_steps,) the planned speed at each control step [m/s]; None when the speed is
            held constant at ``speed``.
        fade: (v_off, v_on) [m/s] of the steering's fade at low speed (controllers.fade): no
            steering below v_off, full steering above v_on; None for the default.
    """

    speed: float
    plan: np.ndarray | None = None
    fade: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if not 0 <= self.speed < float("inf"):
            raise ValueError(f"speed: must be >= 0 m/s, got {self.speed!r}")
        if self.plan is not None:
            plan = _read_only(self.plan, "plan")
            if plan.ndim != 1:
                raise ValueError(f"plan: must be one speed per step, got shape {plan.shape}")
            object.__setattr__(self, "plan", plan)

    def at(self, k: int) -> float:
        """The planned speed at step k [m/s] (the last one past the plan's end)."""
        if self.plan is None:
            return self.speed
        return float(self.plan[min(k, len(self.plan) - 1)])


@dataclass(frozen=True)
class RoadPreview:
    """The reference path ahead of the vehicle, sampled along its arc length.

    The samples cover the stations the run plans to drive (from the start station) plus
    ``horizon`` metres. On an open road, past the last sample the last curvature and heading
    are held and the path goes on straight along that heading. On a circuit (``lap_length``
    set) the stations keep growing lap after lap (the arc length driven since the start,
    never reset at the seam), the samples cover at least one whole lap, and a station past
    the samples wraps: it reads the same place one or more laps earlier (the heading turned
    by the lap's whole turn: 2π for a loop driven anticlockwise, 0 for a figure of eight).

    Attributes:
        spacing: ds between samples [m].
        start: the arc length s of sample 0 [m] (the vehicle's start station).
        horizon: how far past the planned end of the run the samples reach [m].
        x: (n,) the path's world x at s = start + i·ds [m].
        y: (n,) world y [m].
        heading: (n,) the path's heading [rad], unwrapped.
        curvature: (n,) curvature [1/m], positive turning left.
        lap_length: a circuit's arc length per lap [m]; None for an open road.
    """

    spacing: float
    start: float
    horizon: float
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    curvature: np.ndarray
    lap_length: float | None = None

    def __post_init__(self) -> None:
        if not 0 < self.spacing < float("inf"):
            raise ValueError(f"spacing: must be > 0 m, got {self.spacing!r}")
        n = np.asarray(self.x).size
        if n < 2:
            raise ValueError("x: the preview needs at least 2 samples")
        for name in ("x", "y", "heading", "curvature"):
            object.__setattr__(self, name, _read_only(getattr(self, name), name, (n,)))
        lap = self.lap_length
        if lap is not None:
            if not 0 < lap < float("inf"):
                raise ValueError(f"lap_length: must be > 0 m or None, got {lap!r}")
            if self.spacing * (n - 1) < lap:
                raise ValueError(
                    f"x: a circuit's preview covers at least one lap ({lap:g} m), "
                    f"got {self.spacing * (n - 1):g} m"
                )

    @property
    def closed(self) -> bool:
        """Whether the road is a circuit."""
        return self.lap_length is not None

    @property
    def stations(self) -> np.ndarray:
        """(n,) the samples' arc lengths [m]."""
        return self.start + self.spacing * np.arange(self.x.size)

    def _laps_back(self, s: np.ndarray | float) -> np.ndarray | float:
        """Whole laps to take off station(s) ``s`` to land within the samples (0 if open)."""
        if self.lap_length is None:
            return np.zeros_like(s, dtype=float) if np.ndim(s) else 0.0
        last = self.start + self.spacing * (self.x.size - 1)
        return np.maximum(np.ceil((np.asarray(s, dtype=float) - last) / self.lap_length), 0.0)

    def _lap_turn(self) -> float:
        """The heading's turn over one lap [rad]: a whole number of turns on a closed road."""
        assert self.lap_length is not None
        st = self.stations
        turn = float(np.interp(self.start + self.lap_length, st, self.heading) - self.heading[0])
        return 2.0 * np.pi * round(turn / (2.0 * np.pi))

    def curvature_at(self, s: np.ndarray | float) -> np.ndarray:
        """Curvature [1/m] at arc length(s) ``s`` [m] (linear between samples)."""
        back = self._laps_back(s)
        lap = self.lap_length or 0.0
        return np.interp(np.asarray(s, dtype=float) - back * lap, self.stations, self.curvature)

    def pose_at(self, s: float) -> tuple[float, float, float]:
        """The path's world (x [m], y [m], heading [rad]) at arc length ``s`` [m]."""
        st = self.stations
        if self.lap_length is not None and s > st[-1]:
            back = float(self._laps_back(s))
            x, y, heading = self.pose_at(s - back * self.lap_length)
            return x, y, heading + back * self._lap_turn()
        heading = float(np.interp(s, st, self.heading))
        if s <= st[-1]:
            return float(np.interp(s, st, self.x)), float(np.interp(s, st, self.y)), heading
        ahead = s - st[-1]  # past the samples: straight on
        return (
            float(self.x[-1] + ahead * np.cos(self.heading[-1])),
            float(self.y[-1] + ahead * np.sin(self.heading[-1])),
            heading,
        )


@dataclass(frozen=True)
class PlatoonData:
    """What a platoon follower's controller knows of its place in the platoon (plain data).

    Its own sensor packet comes as ``y`` of :meth:`Controller.step` (the fields of
    :data:`PLATOON_PACKET`); its predecessor's latest delivered packet and that packet's stamp
    come before every step through :meth:`Controller.observe_predecessor`.

    Attributes:
        predecessor: the index of the vehicle it follows (its own index − 1).
        time_gap: h of the spacing policy d_ref = r + h·v [s] (> 0).
        standstill: r, the gap at standstill [m] (>= 0).
        length: L, the predecessor's length: gap = x_{i−1} − x_i − L [m].
        gap: ``cloud`` (from the two delayed packets' positions) or ``radar`` (the packet's own
            measured gap).
        actuator_lag: τ of the drive/brake actuator the model is made with [s].
    """

    predecessor: int
    time_gap: float
    standstill: float
    length: float
    gap: GapSource = "cloud"
    actuator_lag: float = 0.1

    def __post_init__(self) -> None:
        p = self.predecessor
        if isinstance(p, bool) or not isinstance(p, int) or p < 0:
            raise ValueError(f"predecessor: must be an integer >= 0, got {p!r}")
        for name, low, strict in (
            ("time_gap", 0.0, True),
            ("standstill", 0.0, False),
            ("length", 0.0, False),
            ("actuator_lag", 0.0, True),
        ):
            value = getattr(self, name)
            ok = isinstance(value, int | float) and math.isfinite(value)
            if not ok or value < low or (strict and value <= low):
                relation = ">" if strict else ">="
                raise ValueError(
                    f"{name}: must be a finite number {relation} {low:g}, got {value!r}"
                )
        if self.gap not in GAP_SOURCES:
            raise ValueError(f"gap: got {self.gap!r}; allowed: {', '.join(GAP_SOURCES)}")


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
        vehicle: the vehicle's geometry, mass, tyres and steering limits (None when the setup
            is built in code without one).
        speed: the speed and its plan (None: not given).
        road: the road ahead (None: not given; the curvature per step still comes at reset).
        index: the vehicle's index in its fleet (0 for a single vehicle).
        platoon: a platoon follower's place in its platoon (None outside a platoon).
        schedule: for a controller scheduled across speed, one (speed [m/s], model, gains)
            per grid speed, slowest first; empty otherwise.
    """

    model: LinearModelData
    control_period: float
    output_bounds: DelayBounds
    input_bounds: DelayBounds
    gains: GainMatrices
    u_max: float | None = None
    state_names: tuple[str, ...] = ("beta", "r", "psi_L", "y_L")
    vehicle: VehicleData | None = None
    speed: SpeedData | None = None
    road: RoadPreview | None = None
    index: int = 0
    schedule: tuple[tuple[float, LinearModelData, GainMatrices], ...] = ()
    platoon: PlatoonData | None = None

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
        for name, kind in (
            ("vehicle", VehicleData),
            ("speed", SpeedData),
            ("road", RoadPreview),
            ("platoon", PlatoonData),
        ):
            value = getattr(self, name)
            if value is not None and not isinstance(value, kind):
                raise ValueError(f"{name}: must be a {kind.__name__} or None")
        if isinstance(self.index, bool) or not isinstance(self.index, int) or self.index < 0:
            raise ValueError(f"index: must be an integer >= 0, got {self.index!r}")
        speeds = [point[0] for point in self.schedule]
        if speeds != sorted(set(speeds)):
            raise ValueError("schedule: the grid speeds must be distinct and increasing")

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

    @classmethod
    def _designed(cls, *args: object, **kwargs: object) -> Controller:
        """An instance built by the class's ``_design`` from matrices instead of a setup.

        The built-in controllers are built from a :class:`ControllerSetup` like any other
        (``Class(setup, **options)``); analysis code that holds bare matrices uses their
        ``from_*`` class methods, which come here.
        """
        obj = cls.__new__(cls)
        obj._design(*args, **kwargs)  # type: ignore[attr-defined]
        return obj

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

    def observe_predecessor(self, packet: np.ndarray | None, stamp: int) -> None:
        """Take the predecessor's latest delivered packet before :meth:`step` (platoons).

        Called by a platoon's cloud before every step of a follower's controller: ``packet``
        holds the fields of :data:`PLATOON_PACKET` (read-only), ``stamp`` the step it was
        sampled at (-1 and None before its first packet). A controller outside a platoon is
        never called; this default ignores it.
        """
        return None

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
