"""Many runs: scenarios × controllers × seeds, in local processes or on a Dask cluster.

A sweep directory (docs/architecture.md §7) holds::

    summary.csv          one row per run: scenario, controller, seed, status, error, metrics
    summary.md           the summary table (median, IQR, diverged count per scenario × controller)
    boxplot.png          mean |y_L| and mean |ψ_L| per controller, per scenario (paper Fig. 12)
    trajectories.png     driven paths and y_L(t), one seed per controller (paper Fig. 6)
    <scenario>/<controller>/seed-<n>/    the run directories (scenario.toml, timeseries, ...)

A scenario with a ``[fleet]`` table is a fleet per job: its run directory is the fleet's
(docs/fleet.md: ``metrics.json``, ``fleet.csv``, ``vehicles/<i>/``, no recording) and its
summary row holds the fleet's metrics (:func:`fleet_row_metrics`: each per-vehicle metric's
worst over the vehicles under the metric's own name, its median as ``<metric>_median``, the
cells' and the server's figures as ``cell_<side>_<name>`` and ``server_<name>``), so that
``--grid fleet.size=1,5,10`` sweeps the fleet's size like any key.

A scenario with a ``[platoon]`` table is a platoon per job (docs/platoon.md): its run directory
is the platoon's (``scenario.toml``, ``metrics.json``, ``platoon.csv``), its controller label the
followers' CACC (``platoon.controller`` / ``platoon.compensation``, not ``--controllers``), and
its summary row the string-stability metrics (:func:`platoon_row_metrics`:
``worst_amplification``, ``string_stable``, ``min_gap``, ``min_ttc``, ``collisions``, and per
follower ``amplification_<i>``), so that ``--grid platoon.time_gap=0.6,0.8,1.0`` sweeps h like
any key; a platoon on a ``[platoon.cell]`` adds the cells' figures (``cell_<side>_utilisation``
…), so that ``--grid platoon.cell.uplink.background.rate=…`` sweeps the cell's load. A sweep
holds platoon scenarios only or none.

Each run is one job, executed by :func:`run_job` in a worker process; the worker writes its own
run directory, and only the run's small metrics dict travels back, so the parent's memory stays
flat however long the sweep. A run that raises is recorded with its error and the sweep goes on;
a worker process that dies takes only its own job with it (the jobs that were in flight beside
it are run again, the suspect alone). A run directory that already holds ``metrics.json`` for
the same resolved scenario is not run again: its metrics are read back, so an interrupted sweep
resumes where it stopped.

With ``scheduler`` set to a Dask scheduler's address, the jobs go to that cluster instead; its
workers must see ``out_dir`` (a shared file system) and have this package installed.
"""

from __future__ import annotations

import fcntl
import itertools
import json
import math
import os
import shutil
import sys
import time
import tomllib
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import pandas as pd

from controllers.registry import (
    ControllerRef,
    ControllerReferenceError,
    parse_reference,
    unique_labels,
)
from testbed.config import Scenario, load_scenario
from testbed.errors import BadInput
from testbed.outputs import TMP_MARK, check_out_dir, write_text
from testbed.sim import build
from testbed.sim.recorder import read_timeseries
from testbed.sim.workers import PRELOAD, worker_pool

SUMMARY_KEYS = ("scenario", "controller", "seed", "status", "error", "resumed", "wall_s", "run_dir")
# Metrics shown first in summary.csv (docs/architecture.md §7); any other scalar metric follows.
HEADLINE_METRICS = (
    "mean_abs_y_L",
    "mean_abs_psi_L",
    "max_abs_y_L",
    "rms_y_L",
    "diverged",
    "controller_step_us_median",
)
# The same for a sweep of platoons (docs/platoon.md).
PLATOON_HEADLINE = (
    "worst_amplification",
    "string_stable",
    "min_gap",
    "min_ttc",
    "collisions",
    "diverged",
)


@dataclass(frozen=True)
class Job:
    """One run of a sweep.

    Attributes:
        scenario: the validated scenario (pickled to the worker as is, overrides included).
        controller: controller name or canonical reference.
        seed: the run's seed.
        run_dir: the run's output directory.
        rerun: whether to write the run's Rerun recording.
        label: the controller's short name in directories and reports ("" for ``controller``).
    """

    scenario: Scenario
    controller: str
    seed: int
    run_dir: str
    rerun: bool = False
    label: str = ""

    @property
    def controller_label(self) -> str:
        """The controller's name in the summary and the run directory's path."""
        return self.label or self.controller


def accept_sweep_dir(path: Path) -> bool:
    """Whether an existing non-empty directory is a sweep's (which a new sweep resumes)."""
    return (
        (path / "summary.csv").is_file()
        or any(path.glob("*/*/seed-*"))
        or any(path.glob("*/*/.seed-*"))
    )


@contextmanager
def sweep_lock(out: Path) -> Iterator[None]:
    """Hold the sweep directory's lock for the block: one sweep at a time writes into it.

    The lock is an ``flock`` on the directory itself, so nothing is left behind and a killed
    sweep's lock goes with its process.

    Raises:
        BadInput: another sweep holds it.
    """
    fd = os.open(out, os.O_RDONLY | os.O_DIRECTORY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise BadInput(
                f"--out {out}: another sweep is writing into this directory; wait for it to end "
                "or choose another directory"
            ) from None
        yield
    finally:
        os.close(fd)  # releases the lock


def remove_leftovers(out: Path) -> list[Path]:
    """Remove the temporary run directories a killed worker left (``.seed-N.tmp-PID``, ``.old``).

    Only safe under :func:`sweep_lock`: no other process writes into ``out`` then.
    """
    gone = []
    for pattern in (f"*/*/.seed-*{TMP_MARK}*", "*/*/.seed-*.old-*"):
        for p in out.glob(pattern):
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
                gone.append(p)
    return gone


def run_dir_for(out_dir: str | os.PathLike[str], scenario: str, controller: str, seed: int) -> Path:
    """The run directory of one run inside a sweep directory.

    Raises:
        BadInput: a scenario name or controller label that is not a plain file name (``..``,
            ``a/b``): its run would be written outside the sweep directory, or over another's.
    """
    for what, part in (("scenario name", scenario), ("controller label", controller)):
        if part in ("", ".", "..") or "/" in part or "\\" in part:
            raise BadInput(
                f"{what} {part!r}: must be a plain file name (it names the run's directory "
                f"inside {out_dir}); allowed: letters, digits, '_', '.', '-', not '.' or '..'"
            )
    return Path(out_dir) / scenario / controller / f"seed-{seed}"


def _scalar_metrics(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """The metrics that fit a CSV cell (numbers, flags, short text)."""
    out: dict[str, Any] = {}
    for k, v in metrics.items():
        if isinstance(v, bool | int | float | str) or v is None:
            out[k] = v
        elif hasattr(v, "item") and getattr(v, "ndim", 1) == 0:
            out[k] = v.item()
    return out


def _cell_columns(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """A run's shared cells' figures as ``cell_<side>_<name>`` columns (none without a cell)."""
    row: dict[str, Any] = {}
    for side, cell in (metrics.get("cell") or {}).items():
        row.update({f"cell_{side}_{k}": v for k, v in _scalar_metrics(cell).items()})
    return row


def fleet_row_metrics(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """A fleet run's ``metrics.json`` as one summary row's metrics (see the module docstring).

    ``diverged`` is whether any vehicle diverged; a metric's worst over the vehicles keeps the
    metric's name (``mean_abs_y_L`` is the fleet-worst mean |y_L|).
    """
    row = _scalar_metrics(metrics)
    for key, summary in (metrics.get("vehicles") or {}).items():
        row[key] = summary.get("worst")
        row[f"{key}_median"] = summary.get("median")
    row.update(_cell_columns(metrics))
    row.update({f"server_{k}": v for k, v in _scalar_metrics(metrics.get("server") or {}).items()})
    row["diverged"] = bool(metrics.get("vehicles_diverged", 0)) or metrics.get("status") == "error"
    return row


def platoon_row_metrics(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """A platoon run's ``metrics.json`` as one summary row's metrics (see the module docstring).

    The per-follower lists become columns: ``amplification_<i>`` (followers 2 … N),
    ``gap_error_norm_<i>``, ``mean_d_O_<i>`` and ``mean_d_I_<i>`` (followers 1 … N);
    ``diverged`` is a non-finite state (a collision is counted in ``collisions``); a platoon on
    a ``[platoon.cell]`` adds its cells' figures as a fleet's, ``cell_<side>_<name>``.
    """
    row = _scalar_metrics(metrics)
    for key in ("amplification", "gap_error_norm", "mean_d_O", "mean_d_I"):
        for i, value in enumerate(metrics.get(key) or [], start=1):
            if value is not None:
                row[f"{key}_{i}"] = value
    row.update(_cell_columns(metrics))
    row["diverged"] = metrics.get("status") == "diverged"
    return row


def _row(
    job: Job, metrics: Mapping[str, Any], error: str = "", wall: float = 0.0, resumed: bool = False
) -> dict[str, Any]:
    """A summary row: the job's identity, the run's status and error, its scalar metrics."""
    row = {
        "scenario": job.scenario.name,
        "controller": job.controller_label,
        "seed": job.seed,
        **_scalar_metrics(metrics),
    }
    row["controller"] = job.controller_label
    row["controller_ref"] = job.controller
    # The run's own status (ok | diverged | error) wins; an exception is an error too.
    row["status"] = "error" if error else str(metrics.get("status", "ok"))
    row["error"] = error or str(metrics.get("error") or "")
    row["resumed"] = resumed
    row["wall_s"] = round(float(metrics.get("wall_time_s", wall) or wall), 4)
    row["run_dir"] = job.run_dir
    return row


def run_job(job: Job) -> dict[str, Any]:
    """Run one job and return its summary row; never raises.

    Module-level and argument-only so that it pickles to spawned processes and Dask workers.

    Returns:
        ``scenario``, ``controller``, ``seed``, the run's scalar metrics, ``status`` (``ok``,
        ``diverged``, or ``error`` for a run that failed), ``error`` ("" or
        ``Type: message``), ``resumed`` (False), ``wall_s`` [s] and ``run_dir``.
    """
    t0 = time.perf_counter()
    try:
        if job.scenario.platoon is not None:
            from testbed.sim.platoon import run_platoon_scenario

            result, _ = run_platoon_scenario(job.scenario, job.seed, job.run_dir)
            return _row(job, platoon_row_metrics(result.metrics), wall=time.perf_counter() - t0)
        if job.scenario.fleet is not None:
            from testbed.sim.fleet import run_fleet_scenario

            fleet = run_fleet_scenario(
                job.scenario, job.controller, job.seed, job.run_dir, rerun=False
            )
            return _row(job, fleet_row_metrics(fleet.metrics), wall=time.perf_counter() - t0)
        from testbed.sim.experiment import run_scenario

        result = run_scenario(
            job.scenario, job.controller, job.seed, job.run_dir, rerun=job.rerun, label=job.label
        )
        return _row(job, result.metrics, wall=time.perf_counter() - t0)
    except Exception as exc:  # a failed run is data, not a reason to stop the sweep
        msg = f"{type(exc).__name__}: {exc}".replace("\n", " ")
        return _row(job, {}, msg, time.perf_counter() - t0)


def _same_scenario(run_dir: Path, scenario: Scenario) -> bool:
    """Whether the run directory's resolved scenario is this one (seed aside)."""
    path = run_dir / "scenario.toml"
    try:
        with path.open("rb") as fh:
            stored = tomllib.load(fh)
    except (OSError, tomllib.TOMLDecodeError):
        return False
    mine = tomllib.loads(scenario.to_toml())
    # The seed and controller list may be resolved per run; the run dir's path names them.
    for d in (stored, mine):
        d.pop("seed", None)
        d.pop("controllers", None)
    return stored == mine


def completed_row(job: Job) -> dict[str, Any] | None:
    """The summary row of a job whose run directory is complete, else None.

    Complete: ``metrics.json`` and the per-step table (``timeseries.csv`` or ``.parquet``) are
    there, the stored resolved scenario is the job's (seed aside), the stored controller is the
    job's reference with its source file's digest unchanged, and ``recording.rrd`` too when the
    job asks for one.
    """
    run_dir = Path(job.run_dir)
    metrics_path = run_dir / "metrics.json"
    if not metrics_path.is_file() or not _same_scenario(run_dir, job.scenario):
        return None
    if job.scenario.platoon is not None:
        return _completed_platoon(job, run_dir)
    fleet = job.scenario.fleet is not None
    # A fleet's controller reference and source digest are in each vehicle's metrics.json.
    first = run_dir / "vehicles" / "0" if fleet else run_dir
    if fleet and not (run_dir / "fleet.csv").is_file():
        return None
    if not any((first / f"timeseries.{ext}").is_file() for ext in ("csv", "parquet")):
        return None
    if job.rerun and not (run_dir / "recording.rrd").is_file():
        return None  # asked for a recording this time
    try:
        metrics = json.loads(metrics_path.read_text())
        own = json.loads((first / "metrics.json").read_text()) if fleet else metrics
    except (OSError, json.JSONDecodeError):
        return None
    if not _same_controller(own, job.controller):
        return None
    return _row(job, fleet_row_metrics(metrics) if fleet else metrics, resumed=True)


def _completed_platoon(job: Job, run_dir: Path) -> dict[str, Any] | None:
    """:func:`completed_row` of a platoon: ``platoon.csv`` there, a plug-in's file unchanged."""
    if not (run_dir / "platoon.csv").is_file():
        return None
    try:
        metrics = json.loads((run_dir / "metrics.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None
    ref = job.scenario.platoon.plugin if job.scenario.platoon else ""
    if ref:
        from testbed.sim.platoon import platoon_controller_source

        try:
            digest = platoon_controller_source(ref)
        except Exception:  # the reference no longer loads: nothing to resume against
            return None
        if metrics.get("controller_source_sha256") != digest:
            return None
    return _row(job, platoon_row_metrics(metrics), resumed=True)


def _same_controller(metrics: Mapping[str, Any], ref: str) -> bool:
    """Whether a stored run's controller is this reference's, its file's content unchanged.

    Two files can define classes of one name (one label, one directory), and a file can be
    edited between two sweeps: only the same reference with the same source digest resumes.
    """
    from testbed.sim.experiment import controller_source

    if metrics.get("controller_ref", metrics.get("controller")) != ref:
        return False
    stored = metrics.get("controller_source_sha256")
    try:
        return stored is not None and stored == controller_source(ref)
    except Exception:  # the reference no longer loads: nothing to resume against
        return False


class Progress:
    """A one-line progress bar on stderr: done/total, failures, elapsed time, ETA.

    On a terminal the line is redrawn in place; elsewhere (logs, CI) a line is printed at
    every tenth of the sweep, so logs stay short.
    """

    def __init__(self, total: int, enabled: bool = True, stream: IO[str] | None = None) -> None:
        self.total = total
        self.enabled = enabled and total > 0
        self.stream = stream or sys.stderr
        self.done = 0
        self.failed = 0
        self.resumed = 0
        self.t0 = time.monotonic()
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last_decile = -1

    @staticmethod
    def _clock(seconds: float) -> str:
        if not math.isfinite(seconds):
            return "--:--"
        m, s = divmod(round(seconds), 60)
        h, m = divmod(m, 60)
        return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"

    def line(self) -> str:
        """The current progress line."""
        elapsed = time.monotonic() - self.t0
        ran = self.done - self.resumed
        left = self.total - self.done
        eta = elapsed / ran * left if ran else (0.0 if not left else math.inf)
        width = 24
        filled = int(width * self.done / self.total) if self.total else width
        bar = "#" * filled + "." * (width - filled)
        extra = f", {self.resumed} resumed" if self.resumed else ""
        return (
            f"sweep [{bar}] {self.done}/{self.total} runs, {self.failed} failed{extra}, "
            f"elapsed {self._clock(elapsed)}, ETA {self._clock(eta)}"
        )

    def update(self, row: Mapping[str, Any]) -> None:
        """Count one finished run and redraw."""
        self.done += 1
        self.failed += row.get("status") == "error"
        self.resumed += bool(row.get("resumed"))
        if not self.enabled:
            return
        if self._tty:
            self.stream.write("\r" + self.line())
        else:
            decile = 10 * self.done // self.total
            if decile == self._last_decile:
                return
            self._last_decile = decile
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def close(self) -> None:
        """End the line."""
        if self.enabled and self._tty:
            self.stream.write("\n")
            self.stream.flush()


# Thread pools of the numerical libraries, one thread each in a worker: with one worker per core,
# OpenBLAS's own threads only compete with the other workers (measured on 2 cores: a 2-worker
# sweep ran no faster than 1 worker until these were set). A value the user set is kept.
_WORKER_THREAD_ENV = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
)


@contextmanager
def _single_threaded_children() -> Iterator[None]:
    """Within the block, processes started from here see one-thread numerical libraries."""
    saved = {k: os.environ.get(k) for k in _WORKER_THREAD_ENV}
    for k in _WORKER_THREAD_ENV:
        os.environ.setdefault(k, "1")
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _execute_local(
    jobs: Sequence[Job],
    workers: int,
    on_row: Callable[[int, dict[str, Any]], None],
    fn: Callable[[Job], dict[str, Any]] = run_job,
    imports: Sequence[str] = PRELOAD,
) -> None:
    """Run jobs in fresh local processes, calling ``on_row(index, row)`` as each finishes.

    The workers are those of :func:`testbed.sim.workers.worker_pool`: they import ``imports``
    before the first job (a failure there raises WorkerStartupError) and end with the sweep
    however it ends.

    At most two jobs per worker are in flight, so nothing grows with the sweep's length. When a
    worker process dies the pool is rebuilt; the jobs that were in flight with it go back in the
    queue, marked suspect, and a suspect runs alone, so a job that kills its process is the only
    one recorded as failed for it.
    """
    with _single_threaded_children():
        _run_pools(jobs, workers, on_row, fn, imports)


def _run_pools(
    jobs: Sequence[Job],
    workers: int,
    on_row: Callable[[int, dict[str, Any]], None],
    fn: Callable[[Job], dict[str, Any]],
    imports: Sequence[str],
) -> None:
    """The body of :func:`_execute_local`: pools rebuilt until every job has a row."""
    queue: deque[tuple[int, bool]] = deque((i, False) for i in range(len(jobs)))
    while queue:
        broken = False
        with worker_pool(workers, imports) as pool:
            in_flight: dict[Future, tuple[int, bool]] = {}
            while queue or in_flight:
                # A suspect runs alone: wait until the pool is idle, then submit only it.
                while queue and len(in_flight) < 2 * workers:
                    i, suspect = queue[0]
                    if (suspect and in_flight) or any(s for _, s in in_flight.values()):
                        break
                    queue.popleft()
                    in_flight[pool.submit(fn, jobs[i])] = (i, suspect)
                done, _ = wait(in_flight, return_when=FIRST_COMPLETED)
                for fut in done:
                    i, suspect = in_flight.pop(fut)
                    try:
                        on_row(i, fut.result())
                    except BrokenProcessPool:
                        broken = True
                        if suspect:
                            row = _row(jobs[i], {}, "worker process died")
                            on_row(i, row)
                        else:
                            queue.appendleft((i, True))
                if broken:
                    for fut, (i, _) in in_flight.items():
                        fut.cancel()
                        queue.appendleft((i, True))
                    break
        if not broken:
            return


def _execute_dask(
    jobs: Sequence[Job],
    scheduler: str,
    on_row: Callable[[int, dict[str, Any]], None],
    fn: Callable[[Job], dict[str, Any]] = run_job,
) -> None:
    """Run jobs on the Dask cluster at ``scheduler``, calling ``on_row`` as each finishes."""
    from distributed import Client, as_completed

    try:
        client = Client(scheduler)
    except OSError as exc:  # nothing answers at the address the user gave
        raise BadInput(
            f"--scheduler {scheduler}: cannot connect ({exc}); allowed: the address of a running "
            "Dask scheduler"
        ) from None
    with client:
        n_workers = max(len(client.scheduler_info().get("workers", {})), 1)
        limit = 2 * n_workers
        pending = iter(range(len(jobs)))
        index: dict[str, int] = {}

        def submit(i: int):
            fut = client.submit(fn, jobs[i], pure=False)
            index[fut.key] = i
            return fut

        first = [submit(i) for i in itertools.islice(pending, limit)]
        seq = as_completed(first)
        for fut in seq:
            i = index.pop(fut.key)
            try:
                row = fut.result()
            except Exception as exc:  # a lost worker (KilledWorker) or a transport error
                row = _row(jobs[i], {}, f"{type(exc).__name__}: {exc}")
            fut.release()
            on_row(i, row)
            nxt = next(pending, None)
            if nxt is not None:
                seq.add(submit(nxt))


def plan_jobs(
    scenarios: Sequence[str | os.PathLike[str] | Scenario],
    controllers: Sequence[str] | Mapping[str, Sequence[str]] | None,
    seeds: int | Iterable[int] | None,
    out_dir: str | os.PathLike[str],
    rerun: bool | str = False,
) -> list[Job]:
    """The sweep's jobs, in order: scenario, controller, seed.

    Args:
        scenarios: shipped names, TOML paths or :class:`Scenario` objects.
        controllers: names for every scenario; a mapping scenario name → names; or None for
            each scenario's own ``controllers``.
        seeds: N for seeds 0..N-1; an iterable of seeds; None for each scenario's ``seeds``.
        out_dir: the sweep directory.
        rerun: write Rerun recordings: True for every run, False for none, ``"first"`` for the
            first seed of each scenario × controller.

    Raises:
        ValueError: unknown scenario or controller, bad seeds, or two scenarios of one name.
    """
    if rerun not in (True, False, "first"):
        raise BadInput(f"rerun: got {rerun!r}; allowed: True, False, 'first'")
    loaded = [build.check(s if isinstance(s, Scenario) else load_scenario(s)) for s in scenarios]
    platoons = [sc for sc in loaded if sc.platoon is not None]
    if platoons and len(platoons) < len(loaded):
        raise BadInput(
            f"scenarios: {platoons[0].name!r} is a [platoon] and "
            f"{next(sc.name for sc in loaded if sc.platoon is None)!r} is not; a sweep holds "
            "platoon scenarios only or none (their summaries have different metrics)"
        )
    if platoons and controllers is not None:
        raise BadInput(
            "controllers: a [platoon] scenario's followers run platoon.controller (or the CACC "
            "platoon.compensation chooses); allowed with a platoon: no --controllers (sweep "
            "platoon.controller or platoon.compensation with --grid)",
            key=("platoon", "controller"),
            source=platoons[0].source or platoons[0].name,
        )
    for sc in loaded:
        if sc.fleet is not None:
            from testbed.sim.fleet import check_fleet

            check_fleet(sc)  # a fleet the loop cannot run fails here, before any directory
    if not loaded:
        raise BadInput("scenarios: name at least one scenario")
    names = [s.name for s in loaded]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise BadInput(f"scenarios: two scenarios named {dup[0]!r} would share run directories")
    if isinstance(controllers, Mapping):
        unknown = sorted(set(controllers) - set(names))
        if unknown:
            raise BadInput(f"controllers: no scenario named {unknown[0]!r} in the sweep")
    jobs = []
    for sc in loaded:
        if controllers is None:
            names_c = list(sc.controllers)
        elif isinstance(controllers, Mapping):
            names_c = list(controllers.get(sc.name, sc.controllers))
        else:
            names_c = list(controllers)
        if not names_c:
            raise BadInput(f"controllers: none given for scenario {sc.name!r}")
        if sc.platoon is not None:
            from testbed.sim.platoon import platoon_controller_label

            # The followers' controller: built once here, so that bad input fails before any
            # directory; its label names the run's directory, its reference (or the CACC's
            # name) the run's controller.
            cacc = platoon_controller_label(sc)
            labels = {sc.platoon.controller or cacc: cacc}
        else:
            labels = unique_labels(_controller_refs(sc, names_c))
        if seeds is None:
            seed_list = list(range(sc.seeds))
        elif isinstance(seeds, int) and not isinstance(seeds, bool):
            if seeds < 1:
                raise BadInput(f"seeds: must be >= 1, got {seeds}")
            seed_list = list(range(seeds))
        else:
            seed_list = [int(s) for s in seeds]
            if (
                not seed_list
                or any(s < 0 for s in seed_list)
                or len(set(seed_list)) < len(seed_list)
            ):
                raise BadInput(f"seeds: must be distinct integers >= 0, got {seed_list}")
        for c in labels:
            for k, seed in enumerate(seed_list):
                # A sweep's fleets and platoons write no recording (a fleet's would hold
                # every car; docs/fleet.md, docs/platoon.md).
                record = (
                    sc.fleet is None
                    and sc.platoon is None
                    and (rerun is True or (rerun == "first" and k == 0))
                )
                run_dir = run_dir_for(out_dir, sc.name, labels[c], seed)
                label = "" if labels[c] == c else labels[c]
                jobs.append(Job(sc, c, seed, str(run_dir), record, label))
    return jobs


def _controller_refs(scenario: Scenario, names: Sequence[str]) -> list[ControllerRef]:
    """The controllers' references, each checked to load and build with the scenario.

    Raises:
        BadInput: a reference that cannot be loaded, an option its class does not take, a
            constructor that raises; before any directory is made.
    """
    refs = []
    for name in names:
        try:
            ref = parse_reference(name)
        except ControllerReferenceError as exc:
            raise BadInput(f"controllers: {str(exc).removeprefix('controller: ')}") from None
        if not ref.is_builtin:
            build.controller(scenario, ref.ref)  # a class that cannot be built fails here, once
        refs.append(ref)
    return refs


def _summary_frame(
    rows: Sequence[dict[str, Any]], headline: Sequence[str] = HEADLINE_METRICS
) -> pd.DataFrame:
    df = pd.DataFrame(list(rows))
    for key in SUMMARY_KEYS:
        if key not in df.columns:
            df[key] = pd.Series(dtype=object)
    df["error"] = df["error"].fillna("").astype(str)
    # A run that failed before it produced metrics has none: its metric columns are empty, and
    # it counts as diverged, like a run that raised inside the experiment.
    for key in headline:
        if key not in df.columns:
            df[key] = float("nan")
    metric_cols = list(headline)
    rest = [c for c in df.columns if c not in SUMMARY_KEYS and c not in metric_cols]
    failed = df["status"].eq("error")
    df["diverged"] = df["diverged"].astype("boolean").fillna(failed).astype(bool)
    # Identity columns and the run's identity inside metrics.json are the same; keep one copy.
    rest = [c for c in rest if c not in ("wall_time_s",)]
    return df[[*SUMMARY_KEYS[:5], *metric_cols, *rest, *SUMMARY_KEYS[5:]]]


def run_sweep(
    scenarios: Sequence[str | os.PathLike[str] | Scenario],
    controllers: Sequence[str] | Mapping[str, Sequence[str]] | None,
    seeds: int | Iterable[int] | None,
    out_dir: str | os.PathLike[str],
    workers: int | None = None,
    scheduler: str | None = None,
    rerun: bool | str = False,
    progress: bool = True,
    callback: Callable[[dict[str, Any]], None] | None = None,
) -> pd.DataFrame:
    """Run every scenario × controller × seed and write the sweep directory.

    Args:
        scenarios: shipped names, TOML paths or :class:`Scenario` objects (overrides kept).
        controllers: names for every scenario; a mapping scenario name → names; or None for
            each scenario's own ``controllers``.
        seeds: N for seeds 0..N-1; an iterable of seeds; None for each scenario's ``seeds``.
        out_dir: the sweep directory (created; an existing one is resumed).
        workers: local worker processes (default: all cores). Ignored with ``scheduler``.
        scheduler: a Dask scheduler address (``tcp://host:8786``); None runs locally.
        rerun: Rerun recordings: True for every run, False for none, ``"first"`` for the first
            seed of each scenario × controller.
        progress: draw the progress bar on stderr.
        callback: called with each finished run's summary row, in the parent process.

    Returns:
        The summary frame: one row per run, in plan order, as written to ``summary.csv``.

    Raises:
        ValueError: bad input (unknown scenario or controller, bad seeds or workers); nothing
            is written then.
    """
    jobs = plan_jobs(scenarios, controllers, seeds, out_dir, rerun)
    if workers is None:
        workers = os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise BadInput(f"workers: must be an integer >= 1, got {workers!r}")
    out = check_out_dir(out_dir, accept=accept_sweep_dir, kind="sweep")
    out.mkdir(parents=True, exist_ok=True)
    with sweep_lock(out):
        remove_leftovers(out)

        bar = Progress(len(jobs), enabled=progress)
        rows: list[dict[str, Any] | None] = [None] * len(jobs)

        def on_row(i: int, row: dict[str, Any]) -> None:
            rows[i] = row
            bar.update(row)
            if callback is not None:
                callback(row)

        todo = []
        for i, job in enumerate(jobs):
            row = completed_row(job)
            if row is None:
                todo.append(i)
            else:
                on_row(i, row)
        pending = [jobs[i] for i in todo]

        def on_pending(j: int, row: dict[str, Any]) -> None:
            on_row(todo[j], row)

        try:
            if pending and scheduler:
                _execute_dask(pending, scheduler, on_pending)
            elif pending:
                _execute_local(pending, min(workers, len(pending)), on_pending)
        finally:
            bar.close()
        platoon = any(j.scenario.platoon is not None for j in jobs)
        summary = _summary_frame(
            [r for r in rows if r is not None], PLATOON_HEADLINE if platoon else HEADLINE_METRICS
        )
        write_text(out / "summary.csv", summary.to_csv(index=False))
    return summary


__all__ = [
    "PLATOON_HEADLINE",
    "Job",
    "Progress",
    "accept_sweep_dir",
    "completed_row",
    "fleet_row_metrics",
    "plan_jobs",
    "platoon_row_metrics",
    "read_timeseries",
    "remove_leftovers",
    "run_dir_for",
    "run_job",
    "run_sweep",
    "sweep_lock",
]
