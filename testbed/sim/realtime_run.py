"""A real-time run end to end: the vehicle side writes the run directory.

``testbed run --transport udp`` also starts the cloud as a second process.

The run directory is the simulated run's (``scenario.toml``, ``timeseries.csv``,
``metrics.json``, ``recording.rrd``) plus ``transport.csv``, the measured wall-clock delays of
every step (:class:`testbed.sim.realtime.RealtimeRun`), and the transport's metrics. A run that
lost its link, was interrupted or never met its cloud is written complete and marked
``status = "failed"``.
"""

from __future__ import annotations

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
from testbed.plant.road import lap_metrics
from testbed.sim.experiment import RunResult, check_run_target, default_run_dir, write_run_directory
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
) -> RunResult:
    """Run the vehicle side and write its run directory.

    Args:
        scenario: the scenario (its ``seed`` is replaced by ``seed`` in ``scenario.toml``).
        seed: the run's seed.
        endpoint: the bound socket.
        config: pacing and watchdog.
        out_dir: the run directory; ``runs/<time>-<scenario>-<controller>-s<seed>`` when None.
        rerun: also write ``recording.rrd``.
        stop: polled every cycle; a non-empty reason ends the run, marked failed.
        plant: a plant already built from the scenario.
        controller_name: the name for the default directory (else the cloud's HELLO name).
    """
    if scenario.seed != seed:
        scenario = scenario.with_overrides(seed=seed)
    if out_dir is not None:
        check_run_target(Path(out_dir))
    t0 = time.perf_counter()
    run = run_vehicle(scenario, seed, endpoint, config, stop or (lambda: ""), plant)
    controller = run.runlog.meta["controller"]
    target = Path(out_dir) if out_dir is not None else None
    if target is None:
        target = default_run_dir(scenario, controller_name or controller, seed)
    metrics: dict[str, Any] = {
        "scenario": scenario.name,
        "controller": controller,
        "seed": int(seed),
        "plant": scenario.plant.kind,
    }
    if controller_name:  # a cloud started here, by reference; an outside cloud has only a name
        metrics["controller_ref"] = controller_name
    metrics.update(compute_metrics(run.runlog))
    frame = run.runlog.frame
    if scenario.path.closed and len(frame):
        metrics.update(lap_metrics(scenario.path, frame["pos_x"], frame["pos_y"]))
    if run.status == "failed":
        metrics["status"] = "failed"
    else:
        metrics["status"] = "diverged" if metrics["diverged"] else "ok"
    metrics["error"] = ""
    metrics.update(run.metrics)
    write_run_directory(
        scenario, run.runlog, metrics, target, rerun, t0, extra={"transport": run.transport}
    )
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
    """
    if out_dir is not None:
        check_run_target(Path(out_dir))
    check_realtime_scenario(scenario)
    if scenario.build_controller(controller_name).needs_oracle:
        raise BadInput(
            f"--controller {controller_name}: needs the inputs the actuator applied, which only "
            "the simulated loop can hand over; it cannot run with --transport udp"
        )
    endpoint = VehicleEndpoint(host, 0)
    flag = StopFlag()
    with tempfile.TemporaryDirectory(prefix="testbed-udp-") as tmp:
        scenario_file = Path(tmp) / "scenario.toml"
        scenario_file.write_text(scenario.to_toml())
        cmd = [
            sys.executable, "-m", "testbed.cli", "cloud", str(scenario_file),
            "--controller", controller_name,
            "--connect", f"{endpoint.address[0]}:{endpoint.address[1]}",
            "--connect-timeout", str(config.connect_timeout),
        ]  # fmt: skip
        cloud = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:

            def stop() -> str:
                if flag.reason:
                    return flag.reason
                if not endpoint.ready and cloud.poll() is not None:
                    return f"the cloud process exited with code {cloud.returncode} before the run"
                return ""

            with flag.installed():
                plant = scenario.build_plant()
                result = vehicle_to_directory(
                    scenario, seed, endpoint, config, out_dir, rerun, stop, plant, controller_name
                )
        finally:
            endpoint.close()
            _end_child(cloud)
    err = cloud.stderr.read().decode(errors="replace").strip() if cloud.stderr else ""
    if cloud.returncode not in (0, None) and err:
        result.metrics["cloud_error"] = err.splitlines()[-1]
    return result


def _end_child(proc: subprocess.Popen, grace: float = 3.0) -> None:
    """Let the cloud leave on END; terminate it after ``grace`` seconds."""
    try:
        proc.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        proc.terminate()
        try:
            proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
