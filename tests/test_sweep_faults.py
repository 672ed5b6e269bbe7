"""Sweeps under faults: lost runs, blow-ups, collisions, kills, leftovers, broken workers.

Each test is the regression test of a defect a hostile user found: it failed before the fix.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pandas as pd
import pytest

from testbed.config import load_scenario
from testbed.errors import BadInput
from testbed.review import report
from testbed.sim import sweep
from testbed.sim.experiment import run_scenario
from testbed.sim.workers import WorkerStartupError

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def tiny():
    return load_scenario("linear-sim").with_overrides(duration=1.0)


def test_a_dask_sweep_loses_no_run(tiny, tmp_path):
    """More than 2 x workers jobs: the first batch used to swallow one job, silently."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        summary = sweep.run_sweep(
            [tiny], ["lqr"], 5, tmp_path / "d", scheduler=cluster.scheduler_address,
            progress=False,
        )  # fmt: skip
    assert sorted(summary["seed"]) == [0, 1, 2, 3, 4]
    assert len(pd.read_csv(tmp_path / "d" / "summary.csv")) == 5


def absurd_vehicle(tmp_path: Path) -> Path:
    text = (ROOT / "testbed" / "assets" / "vehicles" / "hatchback.toml").read_text()
    text = text.replace("m = 850.8", "m = 1e12").replace("wheel_mass = 14.0", "wheel_mass = 1e-9")
    assert "1e12" in text and "1e-9" in text
    path = tmp_path / "absurd.toml"
    path.write_text(text.replace('name = "hatchback"', 'name = "absurd"'))
    return path


def test_a_mujoco_blow_up_is_a_failed_run_not_a_perfect_one(tmp_path):
    vehicle = absurd_vehicle(tmp_path)
    f = tmp_path / "absurd-run.toml"
    f.write_text(
        f'name = "absurd"\nduration = 0.5\n[plant]\nkind = "mujoco"\nvehicle = "{vehicle}"\n'
    )
    result = run_scenario(f, "lqr", 0, write=False)
    m = result.metrics
    assert m["status"] == "error" and m["diverged"]
    assert "mjWARN_BADQACC" in m["error"] and "reset" in m["error"]
    row = sweep._row(sweep.Job(load_scenario(f), "lqr", 0, str(tmp_path)), m)
    table = report.summary_table(sweep._summary_frame([row]))
    assert table.loc[0, "failed"] == 1


def test_two_sweeps_into_one_directory_do_not_collide(tiny, tmp_path):
    out = tmp_path / "s"
    out.mkdir()
    with sweep.sweep_lock(out):
        with pytest.raises(BadInput, match="another sweep is writing into this directory"):
            sweep.run_sweep([tiny], ["lqr"], 1, out, workers=1, progress=False)
    assert not (out / "linear-sim").exists()
    # Released: the next sweep runs.
    summary = sweep.run_sweep([tiny], ["lqr"], 1, out, workers=1, progress=False)
    assert (summary["status"] == "ok").all()


def test_a_resume_removes_leftovers_and_reruns_incomplete_runs(tiny, tmp_path):
    out = tmp_path / "s"
    sweep.run_sweep([tiny], ["lqr"], 3, out, workers=1, progress=False)
    seed1 = sweep.run_dir_for(out, tiny.name, "lqr", 1)
    (seed1 / "timeseries.csv").unlink()  # killed while writing, or lost
    leftover = seed1.parent / ".seed-2.tmp-999999"
    leftover.mkdir()
    (leftover / "timeseries.csv").write_text("half")
    summary = sweep.run_sweep([tiny], ["lqr"], 3, out, workers=1, progress=False)
    assert not leftover.exists()
    resumed = summary.set_index("seed")["resumed"]
    assert list(resumed) == [True, False, True]
    assert (seed1 / "timeseries.csv").is_file()


def test_workers_that_cannot_import_fail_the_sweep_at_once(tiny, tmp_path, monkeypatch):
    victim = tmp_path / "victim_module.py"
    victim.write_text(
        textwrap.dedent(
            """
            import multiprocessing
            if multiprocessing.parent_process() is not None:
                raise ImportError("victim_module cannot be imported in a worker")
            """
        )
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    import victim_module  # noqa: F401 - the parent can

    jobs = sweep.plan_jobs([tiny], ["lqr"], 2, tmp_path / "s")
    t0 = time.monotonic()
    with pytest.raises(WorkerStartupError, match="victim_module"):
        sweep._execute_local(jobs, 2, lambda i, row: None, imports=("victim_module",))
    assert time.monotonic() - t0 < 60  # an error, not a hang


# --- every way a sweep can end leaves no process behind -------------------------------------


def _session(sid: int, named: str = "") -> list[int]:
    """The processes of session ``sid`` (whose command line holds ``named``)."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if fields[0] != "Z" and int(fields[3]) == sid:
            try:
                cmdline = (d / "cmdline").read_bytes().decode(errors="replace")
            except OSError:
                continue
            if named in cmdline:
                pids.append(int(d.name))
    return pids


def _start_sweep(tmp_path: Path) -> subprocess.Popen:
    argv = [sys.executable, "-m", "testbed.cli", "sweep", "linear-sim", "--controllers", "mpc"]
    argv += ["--seeds", "500", "--workers", "2", "--duration", "60", "--no-rerun", "--no-progress"]
    argv += ["--out", str(tmp_path / "s")]
    log = (tmp_path / "stderr.txt").open("w")
    return subprocess.Popen(argv, stdout=log, stderr=log, start_new_session=True)


def _stderr(tmp_path: Path) -> str:
    return (tmp_path / "stderr.txt").read_text()


def _wait_for_workers(
    proc: subprocess.Popen, n: int, named: str = "", timeout: float = 120.0
) -> None:
    t0 = time.monotonic()
    while len(_session(proc.pid, named)) < n:
        assert proc.poll() is None, "the sweep ended before its workers started"
        assert time.monotonic() - t0 < timeout, "the workers did not start"
        time.sleep(0.2)


def _gone(sid: int, timeout: float = 90.0) -> list[int]:
    t0 = time.monotonic()
    while _session(sid) and time.monotonic() - t0 < timeout:
        time.sleep(0.2)
    return _session(sid)


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc")
@pytest.mark.parametrize("how", ["SIGTERM", "SIGKILL"])
def test_a_killed_sweep_leaves_no_worker_behind(how, tmp_path):
    proc = _start_sweep(tmp_path)
    try:
        _wait_for_workers(proc, 5)  # the sweep, its resource tracker, the fork server, 2 workers
        proc.send_signal(getattr(signal, how))
        proc.wait(timeout=60)
        assert _gone(proc.pid) == []
        if how == "SIGTERM":
            err = _stderr(tmp_path)
            assert proc.returncode == 143 and "Traceback" not in err, err
    finally:
        for pid in _session(proc.pid):
            os.kill(pid, signal.SIGKILL)


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc")
def test_ctrl_c_early_in_a_sweep_is_quiet_and_leaves_nothing(tmp_path):
    proc = _start_sweep(tmp_path)
    try:
        _wait_for_workers(proc, 1, named="forkserver")  # the fork server is starting
        os.killpg(proc.pid, signal.SIGINT)  # what a terminal sends: the whole process group
        proc.wait(timeout=60)
        assert _gone(proc.pid) == []
        # Read only once every process of the sweep is gone: a worker forked by the fork
        # server after the sweep ended would print its traceback late.
        err = _stderr(tmp_path)
        assert "Traceback" not in err, err
        assert err.strip().splitlines()[-1] == "testbed sweep: interrupted", err
        assert proc.returncode == 130
    finally:
        for pid in _session(proc.pid):
            os.kill(pid, signal.SIGKILL)


def test_a_controller_that_overflows_warns_nobody(tmp_path):
    import warnings

    gains = tmp_path / "huge.toml"
    gains.write_text(
        "n_states = 4\nK_lqr = [1e308, 1e308, 1e308, 1e308]\nK = [-0.03, -0.02, -0.7, -0.18]\n"
        "L = [[-0.5, 0, 0, 0], [0, -0.6, 0, 0], [0, 0, 0.25, 0], [0.1, 0, 0.25, 0.25]]\n"
    )
    f = tmp_path / "huge-run.toml"
    f.write_text(
        f'name = "huge"\nduration = 1.0\n[plant]\nkind = "linear"\n'
        f'[controller]\ngains = "{gains}"\n'
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        result = run_scenario(f, "lqr", 0, write=False)
    assert result.metrics["diverged"]
