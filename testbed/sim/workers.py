"""The local worker processes of a sweep: started clean, checked at start-up, never left behind.

However a sweep ends, its workers end with it:

* normally, and on an exception or Ctrl-C in the sweep process: the pool's processes are
  terminated on the way out of :func:`worker_pool`;
* on SIGTERM (what ``timeout`` and CI send): the signal is turned into :class:`Terminated`
  inside the pool's block, so the same clean-up runs, and the command exits 143;
* on SIGKILL, which no process can catch: each worker watches the sweep process and exits
  within a second of its death; the fork server exits on its own when its parent's end of the
  pipe closes, and the resource tracker when its last user has gone.

The fork server and the workers ignore SIGINT (they inherit SIG_IGN), so Ctrl-C at a terminal
reaches the sweep process alone and no worker prints a KeyboardInterrupt traceback.

Before the first job, one probe task runs in the pool: it imports the experiment machinery in
a worker. A worker that cannot (an ImportError, a broken install) fails the sweep at once with
that error, instead of the pool waiting for workers that never come up.
"""

from __future__ import annotations

import importlib
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager

from testbed.errors import Terminated

__all__ = ["PRELOAD", "STARTUP_TIMEOUT", "Terminated", "WorkerStartupError", "worker_pool"]

PRELOAD = ("testbed.sim.experiment", "testbed.sim.sweep")
STARTUP_TIMEOUT = 120.0  # [s] for a worker to import the experiment machinery (MuJoCo, cvxpy)
_WATCH_PERIOD = 0.5  # [s] between a worker's looks at the sweep process


class WorkerStartupError(RuntimeError):
    """The worker processes could not start or could not import the experiment machinery."""


def _mp_context() -> multiprocessing.context.BaseContext:
    """Fresh interpreters for the workers, never a fork of this (possibly threaded) process.

    Where available a fork server is used: it imports the experiment machinery once and forks
    clean workers from itself, so a pool starts in milliseconds instead of re-importing MuJoCo,
    cvxpy and numba in every worker; elsewhere plain spawn.
    """
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(list(PRELOAD))
        return ctx
    return multiprocessing.get_context("spawn")


def _watch(sweep_pid: int, parent_pid: int) -> None:
    """In a worker: exit as soon as the sweep process (or the fork server) is gone."""
    while True:
        time.sleep(_WATCH_PERIOD)
        if os.getppid() != parent_pid:
            os._exit(1)
        try:
            os.kill(sweep_pid, 0)
        except ProcessLookupError:
            os._exit(1)


def _init_worker(sweep_pid: int) -> None:
    """Pool initializer: the watchdog thread of :func:`_watch`."""
    t = threading.Thread(target=_watch, args=(sweep_pid, os.getppid()), daemon=True)
    t.start()


def probe(modules: Sequence[str]) -> None:
    """In a worker: import ``modules`` (raises what the import raises)."""
    for name in modules:
        importlib.import_module(name)


@contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Within the block, processes started from here ignore SIGINT (inherited across exec)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


@contextmanager
def _sigint_deferred() -> Iterator[None]:
    """Within the block, Ctrl-C is held back and raised as KeyboardInterrupt at its end.

    While the pool starts, the parent has handed the fork server process data that names the
    pool's semaphores; an interrupt then would unlink them before the children read it, and
    each child would print a FileNotFoundError traceback. The start takes about a second.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    old = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
    if caught:
        raise KeyboardInterrupt


def _raise_terminated(signum: int, frame: object) -> None:
    raise Terminated(f"signal {signum}")


@contextmanager
def _sigterm_raises() -> Iterator[None]:
    """Within the block, SIGTERM raises :class:`Terminated` in the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _stop(pool: ProcessPoolExecutor) -> None:
    """Terminate the pool's processes now (running jobs included) and shut it down."""
    # The executor keeps its processes in a private mapping; shutdown() alone waits for the
    # running jobs, which can take minutes.
    processes = list((getattr(pool, "_processes", None) or {}).values())
    for p in processes:
        if p.is_alive():
            p.terminate()
    pool.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        p.join(timeout=5)
        if p.is_alive():
            p.kill()


@contextmanager
def worker_pool(
    workers: int, imports: Sequence[str] = PRELOAD, timeout: float = STARTUP_TIMEOUT
) -> Iterator[ProcessPoolExecutor]:
    """A process pool whose workers have imported ``imports`` and never outlive the block.

    Raises:
        WorkerStartupError: a worker could not start, or its import of ``imports`` failed or
            took longer than ``timeout`` [s]; the message carries the worker's error.
        Terminated: SIGTERM arrived inside the block (the workers are stopped first).
    """
    ctx = _mp_context()
    with _sigterm_raises():
        if ctx.get_start_method() == "forkserver":
            from multiprocessing import forkserver

            # Only the fork and exec of the server ignore SIGINT (milliseconds); the server and
            # every worker forked from it inherit SIG_IGN.
            with _sigint_ignored():
                forkserver.ensure_running()
        pool = ProcessPoolExecutor(
            max_workers=workers,
            mp_context=ctx,
            initializer=_init_worker,
            initargs=(os.getpid(),),
        )
        try:
            # Every worker forked now, not on demand: a worker forked while the sweep ends
            # would find the pool's queues gone (a traceback from the fork server).
            with _sigint_deferred():
                launch = getattr(pool, "_launch_processes", None)
                if launch is not None:
                    launch()
                check = pool.submit(probe, list(imports))
        except BaseException:
            _stop(pool)
            raise
        try:
            try:
                check.result(timeout=timeout)
            except BrokenProcessPool as exc:
                raise WorkerStartupError(
                    f"sweep workers died at start-up ({exc}); see the messages above"
                ) from None
            except FutureTimeout:
                raise WorkerStartupError(
                    f"sweep workers did not import {', '.join(imports)} within {timeout:g} s"
                ) from None
            except Exception as exc:
                raise WorkerStartupError(
                    f"sweep workers cannot import the experiment machinery: "
                    f"{type(exc).__name__}: {exc}"
                ) from None
            yield pool
        except BaseException:
            _stop(pool)
            raise
        pool.shutdown(wait=True)
