"""One experiment run: scenario + controller + seed → RunLog, metrics and a run directory.

A run directory (docs/architecture.md §7) holds:

* ``scenario.toml`` — the resolved scenario (vehicles and gains inline), with this run's seed
  and this run's controller (its full reference) first in ``controllers``;
* ``timeseries.csv`` — the RunLog frame, one row per control step;
* ``metrics.json`` — :func:`testbed.sim.metrics.compute_metrics` plus the run's identity
  (``scenario``, ``controller`` (its label), ``controller_ref`` (the full reference),
  ``controller_source_sha256`` (the digest of the file defining its class), ``seed``,
  ``plant``), ``status`` (``ok``, ``diverged`` or
  ``error``), ``error`` (the exception, if any), ``recording`` (written / skipped / failed) and
  ``wall_time_s``;
* ``recording.rrd`` — the Rerun recording, unless ``rerun=False``;
* ``error.log`` — with ``status = "error"``: the reason, and the traceback of an exception.

The directory is written under a temporary name beside its target and renamed at the end, so a
run directory is complete or absent. A run that fails part-way keeps what it ran: an exception
in a control step (the controller's, the plant's; :class:`testbed.sim.failure.RunError`) or a
plant failure leaves the timeseries of the steps run, the failing one included, and
``status = "error"`` with ``error`` naming the exception, the step and the user's file and
line (``diverged`` True). Bad input (an invalid scenario, an unknown controller, a reference
that cannot be loaded or built) raises :class:`testbed.errors.BadInput` before anything is
written.
"""

from __future__ import annotations

import json
import time
import traceback
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from controllers.registry import (
    ControllerReferenceError,
    load_class,
    parse_reference,
    source_digest,
)
from testbed.config import Scenario, load_scenario
from testbed.errors import BadInput
from testbed.outputs import RUNS_DIR, atomic_dir, check_default_dir, check_out_dir, unused_path
from testbed.plant.road import lap_metrics
from testbed.sim import build
from testbed.sim.failure import RunError, failure_report
from testbed.sim.loop import run_closed_loop
from testbed.sim.metrics import compute_metrics
from testbed.sim.recorder import RunLog, empty_frame
from testbed.sim.speed import SpeedSetup

__all__ = [
    "RunResult",
    "accept_run_dir",
    "check_run_target",
    "default_run_dir",
    "run_scenario",
    "safe_name",
    "simulate",
    "write_csv",
    "write_run_directory",
]


@dataclass(frozen=True)
class RunResult:
    """The outcome of one run.

    Attributes:
        runlog: the run's log (an empty frame when the run failed before its first step).
        metrics: the metrics as written to ``metrics.json``.
        out_dir: the run directory, None when nothing was written.
    """

    runlog: RunLog
    metrics: dict[str, Any]
    out_dir: Path | None

    @property
    def ok(self) -> bool:
        """Whether the run completed without divergence or error."""
        return self.metrics.get("status") == "ok"


def default_run_dir(scenario: Scenario, controller_name: str, seed: int) -> Path:
    """``runs/<YYYYmmdd-HHMMSS>-<scenario>-<controller>-s<seed>`` (relative to the cwd).

    The controller's name is made a plain part of a file name (:func:`safe_name`): a name a
    remote cloud chose never leads the directory out of ``runs/`` or below another.
    """
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    name = f"{stamp}-{safe_name(scenario.name)}-{safe_name(controller_name)}-s{seed}"
    return check_default_dir(unused_path(RUNS_DIR / name))


def safe_name(text: str, limit: int = 48) -> str:
    """``text`` as a plain file-name part: letters, digits, ``.``, ``_``, ``+``, ``-`` only.

    Any other character (``/``, a backslash, NUL, spaces, …) becomes ``-``; leading dots and dashes
    are dropped (no ``..``, no hidden or option-like name); at most ``limit`` characters;
    ``unknown`` when nothing is left.
    """
    kept = "".join(c if (c.isascii() and c.isalnum()) or c in "._+-" else "-" for c in text)
    kept = kept.lstrip(".-")[:limit].rstrip(".-")
    return kept or "unknown"


def accept_run_dir(path: Path) -> bool:
    """Whether an existing non-empty directory may be replaced by a run: a previous run's."""
    return (path / "metrics.json").is_file()


def _empty_log(scenario: Scenario, controller_name: str, seed: int, report: str) -> RunLog:
    """The log of a run that failed before its first step (``report``: its ``error.log``)."""
    meta = {
        "scenario": scenario.name,
        "controller": controller_name,
        "seed": int(seed),
        "n_steps_planned": scenario.n_steps,
        "n_steps": 0,
        "diverged": True,
    }
    return RunLog(empty_frame(), meta, error_report=report)


def controller_reference(controller: str) -> tuple[str, str]:
    """The canonical reference and label of a controller name or reference.

    Raises:
        BadInput: a reference of none of the accepted forms.
    """
    try:
        ref = parse_reference(controller)
    except ControllerReferenceError as exc:
        raise BadInput(str(exc)) from None
    return ref.ref, ref.label


def controller_source(ref: str) -> str:
    """The digest of the file that defines a canonical reference's class ("" if it has none)."""
    return source_digest(load_class(parse_reference(ref)))


def simulate(
    scenario: Scenario, controller_name: str, seed: int, label: str | None = None
) -> tuple[RunLog, str | None]:
    """Run the closed loop; returns the log and the error text (None when it ran).

    Args:
        scenario: the scenario.
        controller_name: a built-in name or a reference (controllers.registry).
        seed: the run's seed.
        label: the controller's name in the log's metadata (default: its label).

    Raises:
        BadInput: for an unknown controller, a reference that cannot be loaded or built, or a
            configuration the builders reject.
    """
    if scenario.fleet is not None:  # a fleet is not one vehicle's run: never run it as one
        raise BadInput(
            "a [fleet] scenario runs with `testbed run` only so far (testbed.sim.fleet); "
            "allowed here: no [fleet] table",
            key=("fleet",),
            source=scenario.source or scenario.name,
        )
    if scenario.platoon is not None:  # the same for a platoon (testbed.sim.platoon)
        raise BadInput(
            "a [platoon] scenario runs with `testbed run` only so far (testbed.sim.platoon); "
            "allowed here: no [platoon] table",
            key=("platoon",),
            source=scenario.source or scenario.name,
        )
    ref, default_label = controller_reference(controller_name)
    label = label or default_label
    controller = build.controller(scenario, ref)
    try:
        plant = build.plant(scenario)
    except Exception as exc:  # a MuJoCo compile failure must not end a sweep
        return _failed_before_start(scenario, label, seed, exc, "building the plant")
    told_o, told_i = scenario.controller.output_bounds, scenario.controller.input_bounds
    meta: dict[str, Any] = {
        "scenario": scenario.name,
        "plant": scenario.plant.kind,
        "told_output_bounds": [told_o.low, told_o.high],
        "told_input_bounds": [told_i.low, told_i.high],
    }
    meta["controller"] = label
    if ref != label:
        meta["controller_ref"] = ref
    plan = build.speed_plan(scenario)
    speed = (
        None
        if plan is None
        else SpeedSetup(plan, build.speed_controller(scenario), scenario.speed.fade)
    )
    try:
        log = run_closed_loop(
            plant,
            controller,
            scenario.network.uplink,
            scenario.network.downlink,
            scenario.n_steps,
            seed=seed,
            divergence_limit=scenario.divergence_limit,
            state_indices=build.controller_model(scenario).state_indices,
            meta=meta,
            speed=speed,
            clock=scenario.network.clock,
        )
    except RunError as exc:  # a step raised: the steps run so far are kept
        return exc.runlog, str(exc)
    except Exception as exc:  # the set-up of the run (a controller's reset …) raised
        return _failed_before_start(scenario, label, seed, exc, "setting up the run")
    if log.meta.get("plant_failed"):
        # The plant broke down (MuJoCo reset its state): the numbers after it measure nothing.
        return log, f"plant failure: {log.meta['plant_warning']}"
    return log, None


def _failed_before_start(
    scenario: Scenario, label: str, seed: int, exc: BaseException, doing: str
) -> tuple[RunLog, str]:
    message = f"{_describe(exc)} ({doing})"
    report = failure_report(message, exc, f"{label}, seed {seed}: failed before step 0")
    return _empty_log(scenario, label, seed, report), message


def _describe(exc: BaseException) -> str:
    tb = traceback.extract_tb(exc.__traceback__)
    where = f" at {tb[-1].filename}:{tb[-1].lineno}" if tb else ""
    first = str(exc).splitlines()[0] if str(exc) else ""
    return f"{type(exc).__name__}: {first}{where}"


def run_scenario(
    scenario: Scenario | str | Path,
    controller_name: str,
    seed: int | None = None,
    out_dir: Path | str | None = None,
    rerun: bool = True,
    write: bool = True,
    label: str | None = None,
) -> RunResult:
    """Run one scenario with one controller and seed, and write its run directory.

    Args:
        scenario: a :class:`Scenario`, or a shipped scenario name / TOML path.
        controller_name: one of :data:`controllers.registry.CONTROLLER_NAMES`, or a reference
            (``package.module:Class``, ``path/to/file.py:Class`` relative to the working
            directory, or a name registered under the entry-point group
            ``testbed.controllers``).
        seed: the run's seed; the scenario's ``seed`` when None.
        out_dir: the run directory; :func:`default_run_dir` when None. An existing directory
            is replaced only if it holds a previous run (its ``metrics.json``) or is empty.
        rerun: also write ``recording.rrd``.
        write: False to write nothing (the result's ``out_dir`` is then None).
        label: the controller's name in the metrics and the default directory name (default:
            the reference's label).

    Returns:
        The run's log, metrics and directory.

    Raises:
        BadInput: bad input (scenario, controller, an ``out_dir`` that is a file or a
            non-empty directory that is not a run directory).
    """
    ref, default_label = controller_reference(controller_name)
    label = label or default_label
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    build.check(scenario)
    seed = scenario.seed if seed is None else seed
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise BadInput(f"seed: must be an integer >= 0, got {seed!r}")
    if scenario.seed != seed:
        scenario = scenario.with_overrides(seed=seed)
    target: Path | None = None
    if write:
        target = Path(out_dir) if out_dir is not None else default_run_dir(scenario, label, seed)
        check_run_target(target)

    t0 = time.perf_counter()
    log, error = simulate(scenario, ref, seed, label)
    metrics: dict[str, Any] = {
        "scenario": scenario.name,
        "controller": label,
        "controller_ref": ref,
        "controller_source_sha256": controller_source(ref),
        "seed": int(seed),
        "plant": scenario.plant.kind,
    }
    metrics.update(compute_metrics(log))
    if build.road(scenario).closed and len(log.frame):
        metrics.update(lap_metrics(build.road(scenario), log.frame["pos_x"], log.frame["pos_y"]))
    if error is not None:
        metrics["diverged"] = True
        metrics["status"] = "error"
        metrics["stop_reason"] = metrics["stop_reason"] or "error"
    else:
        metrics["status"] = "diverged" if metrics["diverged"] else "ok"
    metrics["error"] = error or ""
    if target is None:
        metrics["recording"] = "not written"
        metrics["wall_time_s"] = time.perf_counter() - t0
        return RunResult(log, metrics, None)

    write_run_directory(scenario, log, metrics, target, rerun, t0)
    return RunResult(log, metrics, target)


_QUOTED = frozenset('",\n\r')


def write_csv(frame: pd.DataFrame, path: Path) -> None:
    """``frame.to_csv(path, index=False)`` byte for byte, faster for a frame of plain numbers.

    A frame of float, integer and bool columns whose names need no quoting is written here
    (a float as Python's shortest repr and NaN as the empty field, as pandas writes them, at
    about half pandas' cost: a fleet writes one per vehicle); any other frame by pandas.
    """
    names = [str(c) for c in frame.columns]
    kinds = [dt.kind for dt in frame.dtypes] if frame.columns.is_unique else []
    if (
        not kinds
        or any(k not in "fiub" for k in kinds)
        or any(dt.kind == "f" and dt != np.float64 for dt in frame.dtypes)
        or any(not n or _QUOTED & set(n) or n != n.strip() for n in names)
    ):
        frame.to_csv(path, index=False)
        return
    columns = []
    for (_, column), kind in zip(frame.items(), kinds, strict=True):
        values = column.to_numpy()
        if kind == "f":
            text = list(map(repr, values.tolist()))
            for r in np.flatnonzero(np.isnan(values)).tolist():
                text[r] = ""
        else:
            text = list(map(str, values.tolist()))
        columns.append(text)
    lines = [",".join(names), *(",".join(row) for row in zip(*columns, strict=True)), ""]
    with open(path, "w", newline="") as fh:
        fh.write("\n".join(lines))


def write_run_directory(
    scenario: Scenario,
    log: RunLog,
    metrics: dict[str, Any],
    target: Path,
    rerun: bool,
    t0: float,
    extra: dict[str, pd.DataFrame] | None = None,
    error_log: str = "",
) -> None:
    """Write a run directory: complete under its name, or absent.

    Args:
        scenario: the resolved scenario (``scenario.toml``).
        log: the run's log (``timeseries.csv``, ``recording.rrd``).
        metrics: written to ``metrics.json``, completed with ``recording`` and ``wall_time_s``.
        target: the run directory (replaced if it holds a previous run).
        rerun: also write ``recording.rrd``.
        t0: ``time.perf_counter()`` at the start of the run, for ``wall_time_s``.
        extra: more tables, written as ``<name>.csv``.
        error_log: the text of ``error.log`` (none when empty).
    """
    with atomic_dir(target) as tmp:
        ref = str(metrics.get("controller_ref") or "")
        (tmp / "scenario.toml").write_text(_run_scenario(scenario, ref).to_toml())
        write_csv(log.frame, tmp / "timeseries.csv")
        for name, table in (extra or {}).items():
            table.to_csv(tmp / f"{name}.csv", index=False)
        if error_log:  # the run's own account of its failure (e.g. the cloud's log over UDP)
            (tmp / "error.log").write_text(error_log)
        elif metrics.get("status") == "error":
            report = log.error_report or f"{metrics.get('error') or 'error'}\n"
            head = f"{scenario.name} / {metrics.get('controller_ref') or ''} / seed "
            (tmp / "error.log").write_text(f"{head}{metrics.get('seed')}\n{report}")
        metrics["recording"] = _write_recording(scenario, log, tmp, rerun, metrics)
        metrics["wall_time_s"] = time.perf_counter() - t0
        with (tmp / "metrics.json").open("w") as fh:
            json.dump(metrics, fh, indent=2, sort_keys=False)
            fh.write("\n")


def _run_scenario(scenario: Scenario, ref: str) -> Scenario:
    """The scenario as this run's ``scenario.toml`` records it: its controller first."""
    if not ref or scenario.controllers[0] == ref:
        return scenario
    rest = tuple(c for c in scenario.controllers if c != ref)
    return scenario.with_overrides(controllers=(ref, *rest))


def check_run_target(target: Path) -> None:
    """Refuse an ``--out`` that cannot be a run directory, before the run.

    Raises:
        BadInput: a file, a path under a file or not writable, the current directory, or a
            non-empty directory other than a previous run's.
    """
    target = Path(target)
    if target.absolute() == Path.cwd() or target.name in ("", ".", ".."):
        raise BadInput(
            f"--out {target}: the current or a parent directory cannot be a run directory; "
            "allowed: a new or empty directory, or a previous run's"
        )
    check_out_dir(target, accept=accept_run_dir, kind="run")


def _write_recording(
    scenario: Scenario, log: RunLog, out: Path, rerun: bool, metrics: dict[str, Any]
) -> str:
    """Write ``recording.rrd``; returns what happened, for metrics.json."""
    if not rerun:
        return "skipped: --no-rerun"
    if len(log.frame) == 0:
        return "skipped: the run produced no steps"
    try:
        from testbed.review.recording import write_recording
    except ImportError as exc:
        return f"skipped: testbed.review.recording unavailable ({exc})"
    try:
        write_recording(
            log,
            build.road(scenario),
            out / "recording.rrd",
            scenario.plant.vehicle,
            metrics=metrics,
            scenario=scenario,
        )
    except Exception as exc:  # a recording failure is reported, the run's numbers are kept
        return f"failed: {_describe(exc)}"
    return "written"
