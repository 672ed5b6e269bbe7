"""The controller contract, exercised: :func:`check_controller` (``testbed check-controller``).

Like Gymnasium's ``check_env``, it takes a controller (a reference or a class) and runs it
through what the testbed will do to it, on the linear plant of a scenario, reporting each check
that fails with what went wrong. The checks, in order (a check whose prerequisite failed is
skipped):

``construct``
    the controller builds from the scenario's :class:`~controllers.base.ControllerSetup` and
    options, is a :class:`~controllers.base.Controller` with the model's ``n_states``.
``reset``
    ``reset(n_steps, curvature)`` runs; ``prediction`` is (n,) afterwards.
``first-steps``
    the steps before any packet has arrived (``stamp = -1``) return finite real numbers.
``step-types``
    every step of a closed-loop run returns a real number (not a bool, an array or None);
    ``prediction`` stays (n,), ``output_delay`` an integer, telemetry values real numbers.
``finite-output``
    finite measurements give finite commands, in every step of that run.
``tracks``
    that run follows the road: it does not diverge (|y_L| or |ψ_L| past the scenario's
    divergence limit, a non-finite state), on the check scenario named in the line.
``determinism``
    two fresh instances, same seed: the same commands, bit for bit.
``nan-measurement``
    a measurement holding a NaN does not make the step raise, and it still returns a real
    number (the loop flags a non-finite command as a diverged run; that is allowed).
``step-time``
    the median step takes less than the control period (else the controller cannot keep up
    in real time).
"""

from __future__ import annotations

import dataclasses
import numbers
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controllers.base import Controller
from controllers.registry import ControllerReferenceError, construct, parse_reference
from testbed.config import Scenario, load_scenario
from testbed.errors import BadInput
from testbed.sim import build
from testbed.sim.loop import RunLog, run_closed_loop
from testbed.tabular import text_table

__all__ = ["CHECKS", "CheckResult", "ContractReport", "check_controller"]

CHECKS = (
    "construct",
    "reset",
    "first-steps",
    "step-types",
    "finite-output",
    "tracks",
    "determinism",
    "nan-measurement",
    "step-time",
)
DEFAULT_DURATION = 10.0  # [s] of the closed-loop runs the checks make
_FIRST_STEPS = 5


@dataclass(frozen=True)
class CheckResult:
    """The outcome of one check.

    Attributes:
        name: one of :data:`CHECKS`.
        status: ``pass``, ``fail`` or ``skip``.
        detail: one line: what was found (for a failure: what went wrong, where).
    """

    name: str
    status: str
    detail: str = ""

    def __post_init__(self) -> None:
        if self.name not in CHECKS:
            raise ValueError(f"name: got {self.name!r}; allowed: {', '.join(CHECKS)}")
        if self.status not in ("pass", "fail", "skip"):
            raise ValueError(f"status: got {self.status!r}; allowed: pass, fail, skip")


@dataclass(frozen=True)
class ContractReport:
    """Every check's outcome for one controller.

    Attributes:
        controller: the reference (or class name) checked.
        scenario: the scenario the checks ran on (its linear plant).
        checks: one result per check of :data:`CHECKS`, in order.
        step_us_median: the median step time [µs] (NaN when no run finished).
    """

    controller: str
    scenario: str
    checks: tuple[CheckResult, ...] = field(default_factory=tuple)
    step_us_median: float = float("nan")

    @property
    def ok(self) -> bool:
        """Whether every check passed."""
        return all(c.status == "pass" for c in self.checks)

    @property
    def failed(self) -> tuple[str, ...]:
        """Names of the failed checks."""
        return tuple(c.name for c in self.checks if c.status == "fail")

    def result(self, name: str) -> CheckResult:
        """The result of the check ``name``."""
        return next(c for c in self.checks if c.name == name)

    def text(self) -> str:
        """The report as printed by ``testbed check-controller``."""
        rows = [(c.status.upper(), c.name, c.detail) for c in self.checks]
        lines = [f"{self.controller} on {self.scenario} (linear plant)"]
        if rows:
            lines.append(text_table(rows, align="lll", indent="  "))
        if self.ok:
            lines.append(f"all {len(self.checks)} checks passed")
        else:
            lines.append(
                f"{len(self.failed)} of {len(self.checks)} checks failed: {', '.join(self.failed)}"
            )
        return "\n".join(lines)


def _is_real(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)


def _describe(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


class _Probe(Controller):
    """Passes every call to the controller under test and notes what each step returned."""

    def __init__(self, inner: Controller) -> None:
        self.inner = inner
        self.name = inner.name
        self.needs_oracle = inner.needs_oracle
        self.telemetry_names = tuple(inner.telemetry_names)
        super().__init__(inner.n_states)
        self.returned: list[object] = []
        self.problem = ""  # the first contract violation seen, "" for none

    def reset(self, n_steps: int, curvature: np.ndarray | None = None) -> None:
        self.inner.reset(n_steps, curvature)

    def attach_oracle(self, applied_inputs: np.ndarray) -> None:
        self.inner.attach_oracle(applied_inputs)

    def step(self, k: int, y: np.ndarray, stamp: int) -> float:
        try:
            u = self.inner.step(k, y, stamp)
        except Exception as exc:
            self.problem = self.problem or f"step({k}, y, stamp={stamp}) raised {_describe(exc)}"
            raise
        self.returned.append(u)
        pred = np.asarray(self.inner.prediction)
        if not self.problem:
            if not _is_real(u):
                self.problem = f"step {k} returned {type(u).__name__} {u!r:.60}, not a real number"
            elif pred.shape != (self.n_states,):
                self.problem = (
                    f"step {k}: prediction has shape {pred.shape}, not ({self.n_states},)"
                )
            elif not isinstance(self.inner.output_delay, int | np.integer):
                self.problem = f"step {k}: output_delay is {self.inner.output_delay!r}, not an int"
            else:
                bad = [
                    n
                    for n in self.telemetry_names
                    if not _is_real(self.inner.telemetry.get(n, 0.0))
                ]
                if bad:
                    self.problem = f"step {k}: telemetry {bad[0]!r} is not a real number"
        self.prediction = pred if pred.shape == (self.n_states,) else self.prediction
        self.output_delay = self.inner.output_delay
        self.telemetry = self.inner.telemetry
        if self.problem:
            raise TypeError(self.problem)
        return float(u)


def _scenario_for(scenario: Scenario | str | Path, duration: float | None) -> Scenario:
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    build.check(scenario)
    duration = min(scenario.duration, DEFAULT_DURATION) if duration is None else duration
    return scenario.with_overrides(plant_kind="linear", duration=duration)


def _builder(
    controller: str | type[Controller], scenario: Scenario, options: dict[str, Any] | None
) -> tuple[str, Callable[[], Controller]]:
    """The controller's name and a function that builds a fresh instance.

    Raises:
        BadInput: a reference that cannot be loaded or built.
    """
    if isinstance(controller, type):
        if not issubclass(controller, Controller):
            raise BadInput(
                f"controller {controller.__name__}: not a subclass of controllers.base.Controller"
            )
        name = f"{controller.__module__}:{controller.__qualname__}"
        setup = build.controller_setup(scenario)

        def build_class() -> Controller:
            try:
                return construct(controller, setup, dict(options or {}), controller.__name__)
            except ControllerReferenceError as exc:
                raise BadInput(str(exc)) from None

        return name, build_class
    try:
        ref = parse_reference(controller).ref
    except ControllerReferenceError as exc:
        raise BadInput(str(exc)) from None
    if options is not None:
        config = dataclasses.replace(scenario.controller, options=dict(options))
        scenario = dataclasses.replace(scenario, controller=config)
    return ref, lambda: build.controller(scenario, ref)


def _run(scenario: Scenario, controller: Controller, seed: int) -> tuple[_Probe, RunLog | None]:
    probe = _Probe(controller)
    try:
        log = run_closed_loop(
            build.plant(scenario),
            probe,
            scenario.network.uplink,
            scenario.network.downlink,
            scenario.n_steps,
            seed=seed,
            divergence_limit=scenario.divergence_limit,
            state_indices=build.controller_model(scenario).state_indices,
        )
    except Exception as exc:
        probe.problem = probe.problem or f"the closed loop raised {_describe(exc)}"
        return probe, None
    return probe, log


def check_controller(
    controller: str | type[Controller],
    scenario: Scenario | str | Path = "linear-sim",
    options: dict[str, Any] | None = None,
    seed: int = 0,
    duration: float | None = None,
) -> ContractReport:
    """Exercise the controller contract on a scenario's linear plant.

    Args:
        controller: a reference (``package.module:Class``, ``path/to/file.py:Class``, a
            registered or built-in name) or a :class:`~controllers.base.Controller` subclass.
        scenario: the scenario whose model, gains, delays and options the controller gets (run
            on its linear plant).
        options: the controller's options (default: the scenario's ``[controller.options]``).
        seed: the seed of the closed-loop runs.
        duration: simulated time of each run [s] (default: the scenario's, at most 10 s).

    Returns:
        The report: one :class:`CheckResult` per check of :data:`CHECKS`.

    Raises:
        BadInput: a reference that cannot be loaded, a class that is not a Controller, an
            option it does not take, a constructor that raises.
    """
    scenario = _scenario_for(scenario, duration)
    name, make = _builder(controller, scenario, options)
    results: dict[str, CheckResult] = {}

    def put(check: str, ok: bool, detail: str) -> None:
        results[check] = CheckResult(check, "pass" if ok else "fail", detail)

    first = make()
    n, dt = scenario.controller.n_states, scenario.network.control_period
    put("construct", True, f"{type(first).__name__}, {n} states, dt = {dt:g} s")
    n_steps = scenario.n_steps
    stations = scenario.road.initial_s + scenario.plant.speed * dt * np.arange(n_steps)
    curvature = np.asarray(build.road(scenario).curvature_at(stations), dtype=float)
    try:
        first.reset(n_steps, curvature)
        pred = np.asarray(first.prediction)
        if pred.shape != (n,):
            put("reset", False, f"prediction has shape {pred.shape} after reset, not ({n},)")
        else:
            put("reset", True, f"reset({n_steps}, curvature) ran")
    except Exception as exc:
        put("reset", False, f"reset({n_steps}, curvature) raised {_describe(exc)}")

    if results["reset"].status == "pass":
        if first.needs_oracle:
            first.attach_oracle(np.zeros(n_steps))
        try:
            outs = [first.step(k, np.zeros(n), -1) for k in range(_FIRST_STEPS)]
            bad = [(k, u) for k, u in enumerate(outs) if not (_is_real(u) and np.isfinite(u))]
            if bad:
                k, u = bad[0]
                put("first-steps", False, f"step({k}, y, stamp=-1) returned {u!r:.60}")
            else:
                put("first-steps", True, f"{_FIRST_STEPS} steps before any packet: finite")
        except Exception as exc:
            put(
                "first-steps",
                False,
                f"step(0..{_FIRST_STEPS - 1}, stamp=-1) raised {_describe(exc)}",
            )

    probe, log = _run(scenario, make(), seed)
    if log is None:
        put("step-types", False, probe.problem)
    else:
        put("step-types", True, f"{len(probe.returned)} steps, each a real number")
    if log is not None:
        u = log.frame["u_cmd"].to_numpy()
        meas = log.frame[[f"meas_{s}" for s in ("beta", "r", "psi_L", "y_L")]].to_numpy()
        finite_in = np.all(
            np.isfinite(meas) | (log.frame["meas_stamp"].to_numpy() < 0)[:, None], axis=1
        )
        bad = np.flatnonzero(finite_in & ~np.isfinite(u))
        if bad.size:
            put(
                "finite-output",
                False,
                f"step {bad[0]}: command {u[bad[0]]} for a finite measurement",
            )
        else:
            put("finite-output", True, f"{len(u)} finite commands")
        where = f"{scenario.name} (linear plant)"
        if log.diverged:
            put("tracks", False, f"{where}: run stopped, {log.meta['stop_reason']}")
        else:
            y_l = np.abs(log.frame["y_L"].to_numpy())
            put(
                "tracks",
                True,
                f"{where}: {len(y_l)} steps, |y_L| mean {y_l.mean():.3f} m, max {y_l.max():.3f} m",
            )
        _, log2 = _run(scenario, make(), seed)
        if log2 is None:
            put("determinism", False, "the second run raised")
        else:
            u2 = log2.frame["u_cmd"].to_numpy()
            m = min(len(u), len(u2))
            differs = np.flatnonzero(~((u[:m] == u2[:m]) | (np.isnan(u[:m]) & np.isnan(u2[:m]))))
            if differs.size or len(u) != len(u2):
                k = int(differs[0]) if differs.size else m
                put("determinism", False, f"same seed, different commands from step {k}")
            else:
                put("determinism", True, f"same seed {seed}: {len(u)} identical commands")
        step_us = float(np.median(log.frame["controller_us"].to_numpy()))
        period_us = dt * 1e6
        put(
            "step-time",
            step_us < period_us,
            f"median {step_us:.1f} us, control period {period_us:.0f} us",
        )
    else:
        step_us = float("nan")

    results["nan-measurement"] = _nan_check(make(), scenario, n_steps, curvature)
    checks = tuple(
        results.get(c, CheckResult(c, "skip", "an earlier check failed")) for c in CHECKS
    )
    return ContractReport(name, scenario.name, checks, step_us)


def _nan_check(
    controller: Controller, scenario: Scenario, n_steps: int, curvature: np.ndarray
) -> CheckResult:
    """A NaN in one measurement after a few good ones: the step must not raise."""
    n = scenario.controller.n_states
    try:
        controller.reset(n_steps, curvature)
        if controller.needs_oracle:
            controller.attach_oracle(np.zeros(n_steps))
        y = np.zeros(n)
        y[-1] = 0.1
        delay = scenario.controller.output_bounds.low
        k_nan = delay + 5
        for k in range(k_nan):
            controller.step(k, y, k - delay if k >= delay else -1)
        bad = y.copy()
        bad[-1] = np.nan
        u = controller.step(k_nan, bad, k_nan - delay)
    except Exception as exc:
        return CheckResult("nan-measurement", "fail", f"a NaN measurement: {_describe(exc)}")
    if not _is_real(u):
        return CheckResult(
            "nan-measurement", "fail", f"a NaN measurement: returned {type(u).__name__}"
        )
    what = "finite" if np.isfinite(u) else "non-finite (the loop flags the run diverged)"
    return CheckResult("nan-measurement", "pass", f"no exception; command {what}")
