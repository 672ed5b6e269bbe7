"""A real-time run end to end: the vehicle side writes the run directory.

``testbed run --transport udp`` also starts the cloud as a second process.

The run directory is the simulated run's (``scenario.toml``, ``timeseries.csv``,
``metrics.json``, ``recording.rrd``) plus ``transport.csv``, the measured wall-clock delays of
every step (:class:`testbed.sim.realtime.RealtimeRun`), and the transport's metrics. A run that
lost its link, was interrupted or never met its cloud is written complete and marked
``status = "failed"``; one whose cloud failed is marked ``status = "error"`` with the error
(``error``, ``error.log``).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from testbed.config import Scenario
from testbed.errors import BadInput
from testbed.network.udp.endpoint import VehicleEndpoint
from testbed.network.udp.keys import KEY_ENV, new_key
from testbed.plant.road import lap_metrics
from testbed.sim import build
from testbed.sim.experiment import (
    RunResult,
    check_run_target,
    controller_reference,
    controller_source,
    default_run_dir,
    write_run_directory,
)
from testbed.sim.metrics import compute_metrics
from testbed.sim.realtime import RealtimeConfig, check_realtime_scenario, run_vehicle

__all__ = ["StopFlag", "run_udp", "vehicle_to_directory"]


class StopFlag:
    """Set by SIGINT / SIGTERM: the run ends at its next cycle and is written, marked failed."""

    def __init__(self) -> None:
        self.reason = ""

    def __call__(self) -> str:
        """The reason to stop, empty while there is none."""
        return self.reason

    @contextmanager
    def installed(self):
        """Catch SIGINT and SIGTERM while the block runs (main thread only)."""

        def handler(signum, _frame):
            self.reason = f"interrupted ({signal.Signals(signum).name})"

        old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield self
        finally:
            for s, h in old.items():
                signal.signal(s, h)


def vehicle_to_directory(
    scenario: Scenario,
    seed: int,
    endpoint: VehicleEndpoint,
    config: RealtimeConfig,
    out_dir: Path | None,
    rerun: bool = True,
    stop: Callable[[], str] | None = None,
    plant: Any = None,
    controller_name: str = "",
    after: Callable[[dict[str, Any]], str] | None = None,
) -> RunResult:
    """Run the vehicle side and write its run directory.

    Args:
        scenario: the scenario (its ``seed`` is replaced by ``seed`` in ``scenario.toml``).
        seed: the run's seed.
        endpoint: the bound socket.
        config: pacing and watchdog.
        out_dir: the run directory; ``runs/<time>-<scenario>-<controller>-s<seed>`` when None
            (the controller's name made a plain file-name part, whatever the cloud said).
        rerun: also write ``recording.rrd``.
        stop: polled every cycle; a non-empty reason ends the run, marked failed.
        plant: a plant already built from the scenario.
        controller_name: the reference of a cloud started here (else the cloud's name is all
            the vehicle knows).
        after: called with the metrics once the run is over, before anything is written; may
            complete them and returns the text of ``error.log`` (empty: none).
    """
    if scenario.seed != seed:
        scenario = scenario.with_overrides(seed=seed)
    if out_dir is not None:
        check_run_target(Path(out_dir))
    else:
        default_run_dir(scenario, controller_name or "unknown", seed)  # creatable, before the run
    t0 = time.perf_counter()
    run = run_vehicle(scenario, seed, endpoint, config, stop or (lambda: ""), plant)
    controller = run.runlog.meta["controller"]
    metrics: dict[str, Any] = {
        "scenario": scenario.name,
        "controller": controller,
        "seed": int(seed),
        "plant": scenario.plant.kind,
    }
    if controller_name:  # a cloud started here, by reference; an outside cloud has only a name
        ref, label = controller_reference(controller_name)
        metrics["controller_ref"] = ref
        metrics["controller_source_sha256"] = controller_source(ref)
        metrics["controller"] = controller = label
    metrics.update(compute_metrics(run.runlog))
    frame = run.runlog.frame
    if build.road(scenario).closed and len(frame):
        metrics.update(lap_metrics(build.road(scenario), frame["pos_x"], frame["pos_y"]))
    if run.status in ("failed", "error", "late"):
        metrics["status"] = run.status
    else:
        metrics["status"] = "diverged" if metrics["diverged"] else "ok"
    metrics["error"] = run.runlog.meta.get("error", "")
    metrics.update(run.metrics)
    log_text = ""
    if metrics["error"]:
        log_text = f"the cloud's controller: {metrics['error']}\n"
    if after is not None:
        log_text = after(metrics) or log_text
    target = Path(out_dir) if out_dir is not None else default_run_dir(scenario, controller, seed)
    write_run_directory(
        scenario, run.runlog, metrics, target, rerun, t0, extra={"transport": run.transport},
        error_log=log_text,
    )  # fmt: skip
    return RunResult(run.runlog, metrics, target)


def run_udp(
    scenario: Scenario,
    controller_name: str,
    seed: int,
    out_dir: Path | None,
    config: RealtimeConfig,
    rerun: bool = True,
    host: str = "127.0.0.1",
) -> RunResult:
    """``testbed run --transport udp``: the vehicle here, the cloud in a child process.

    The cloud is started first (it needs a few seconds to import and build its controller)
    while the vehicle builds its plant; the vehicle's clock starts when the cloud says READY.
    The link is keyed with a fresh key of this run, handed to the child in its environment
    (protocol version 2). The child reads the scenario from an unnamed file and writes its
    errors to another, and dies with this process (``PR_SET_PDEATHSIG`` on Linux): a killed
    run leaves neither a process nor a file behind. A cloud that fails has its log in the run
    directory's ``error.log`` and its last line in ``cloud_error``.
    """
    if out_dir is not None:
        check_run_target(Path(out_dir))
    check_realtime_scenario(scenario)
    ref, _label = controller_reference(controller_name)
    if build.controller(scenario, ref).needs_oracle:
        raise BadInput(
            f"--controller {controller_name}: needs the inputs the actuator applied, which only "
            "the simulated loop can hand over; it cannot run with --transport udp"
        )
    key = new_key()
    endpoint = VehicleEndpoint(host, 0, key.encode())
    flag = StopFlag()
    with (
        tempfile.TemporaryFile() as scenario_file,
        tempfile.TemporaryFile() as errors,
    ):
        scenario_file.write(scenario.to_toml().encode())
        scenario_file.seek(0)
        cmd = [
            sys.executable, "-m", "testbed.cli", "cloud", "-",
            "--controller", ref,
            "--connect", f"{endpoint.address[0]}:{endpoint.address[1]}",
            "--connect-timeout", str(config.connect_timeout),
        ]  # fmt: skip
        env = {**os.environ, KEY_ENV: key}
        cloud = subprocess.Popen(
            cmd, stdin=scenario_file, stdout=subprocess.DEVNULL, stderr=errors, env=env,
            preexec_fn=_die_with_parent(os.getpid()), cwd=Path.cwd(),
        )  # fmt: skip

        def stop() -> str:
            if flag.reason:
                return flag.reason
            if not endpoint.ready and cloud.poll() is not None:
                return f"the cloud process exited with code {cloud.returncode} before the run"
            return ""

        def after(metrics: dict[str, Any]) -> str:
            # The cloud leaves on END; its failure is part of the run's record.
            _end_child(cloud)
            errors.seek(0)
            err = errors.read().decode(errors="replace").strip()
            metrics["cloud_exit_code"] = cloud.returncode
            if cloud.returncode != 0 and err:
                metrics["cloud_error"] = err.splitlines()[-1]
                if metrics["status"] == "ok":
                    metrics["status"] = "error"
                metrics["error"] = metrics["error"] or metrics["cloud_error"]
                return f"the cloud process (exit code {cloud.returncode}):\n{err}\n"
            return ""

        try:
            with flag.installed():
                plant = build.plant(scenario)
                result = vehicle_to_directory(
                    scenario, seed, endpoint, config, out_dir, rerun, stop, plant, ref, after
                )
        finally:
            endpoint.close()
            _end_child(cloud)
    return result


def _die_with_parent(parent: int) -> Callable[[], None]:
    """For ``preexec_fn``: the child gets SIGTERM when ``parent`` dies (Linux; else nothing)."""

    def setup() -> None:
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        except (OSError, AttributeError):
            return
        if os.getppid() != parent:  # the parent died before the request took effect
            os._exit(143)

    return setup


_PR_SET_PDEATHSIG = 1


def _end_child(proc: subprocess.Popen, grace: float = 3.0) -> None:
    """Let the cloud leave on END; terminate it after ``grace`` seconds."""
    if proc.poll() is not None:
        return
    try:
        proc.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        proc.terminate()
        try:
            proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
