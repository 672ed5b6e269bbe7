"""Benchmark rows of the stability certificate for ``testbed bench``."""

from __future__ import annotations

import time

from controllers.base import DelayBounds
from controllers.stability import DelayRanges, certify
from testbed.bench.core import BenchRow
from testbed.params import load_gains, load_vehicle
from testbed.plant.lateral_model import LateralModel

__all__ = ["rows"]


def rows(quick: bool = False, include_map: bool | None = None) -> list[BenchRow]:
    """Time of one certificate for the paper-sim bounds and of the 10×10 map.

    Args:
        quick: leave out the map unless ``include_map`` says otherwise.
        include_map: time the 10 × 10 delay-range map (about 40 s on 2 cores); default
            ``not quick``.
    """
    if include_map is None:
        include_map = not quick
    model = LateralModel.from_params(load_vehicle("hatchback").lateral, 0.05, 5.0, 4)
    g = load_gains("paper-sim")
    b = DelayRanges(DelayBounds(4, 7), DelayBounds(3, 5))
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        certify(model.A, model.B, g.K, g.L, b, None)
        times.append(time.perf_counter() - t0)
    t = sorted(times)[1]
    out = [
        BenchRow(
            "certificate, paper-sim bounds (Table 2 gains)",
            t,
            "s",
            "< 2 s",
            t < 2.0,
            "controllers.stability.certify, d^O in [4,7], d^I in [3,5], median of 3",
        ),
    ]
    b2 = DelayRanges(DelayBounds(4, 7), DelayBounds(3, 4))
    t0 = time.perf_counter()
    c = certify(model.A, model.B, g.K, g.L, b2, None)
    t = time.perf_counter() - t0
    out.append(
        BenchRow(
            f"certificate with bisection ({c.n_solves} LMI solves)",
            t,
            "s",
            "< 2 s",
            t < 2.0,
            "certify, d^O in [4,7], d^I in [3,4] (certified)",
        )
    )
    out.extend(_switched_rows(model, g, quick))
    if include_map:
        import numpy as np

        from testbed.analysis.delay_map import timed_map

        _, secs = timed_map(
            A=model.A,
            B=model.B,
            K=g.K,
            L=g.L,
            h1_out=4,
            h1_in=3,
            h2_out_values=list(range(4, 14)),
            h2_in_values=list(range(3, 13)),
            unc=None,
            plants=[(np.array(model.A), np.array(model.B))] * 20,
            n_steps=600,
        )
        out.append(
            BenchRow(
                "delay map 10x10, 20 seeds",
                secs,
                "s",
                "< 120 s",
                secs < 120,
                "testbed certify paper-sim --map 10 10",
            )
        )
    return out


def _switched_rows(model: LateralModel, g, quick: bool) -> list[BenchRow]:
    """The switched-loop certificate and the worst-sequence search for the paper-sim bounds."""
    from controllers.base import LinearModelData
    from controllers.predictor_observer import PredictorObserver
    from controllers.stability.switched import switched_loop
    from controllers.stability.switched_lmi import certify_switched
    from controllers.stability.worst import worst_sequence

    ctl = PredictorObserver.from_gains(
        LinearModelData.of(model), g.K, g.L, DelayBounds(4, 7), DelayBounds(3, 5)
    )
    t0 = time.perf_counter()
    loop = switched_loop(ctl)
    cert = certify_switched(loop)
    t_cert = time.perf_counter() - t0
    period = 4 if quick else 6
    tol = 1e-4  # the command's default --worst-tol
    w = worst_sequence(loop, period=period, P=None if cert.P is None else cert.P[0], tol=tol)
    found = {
        "bracket closed": f"bracket closed after period {w.searched_period}",
        "within tol": f"exhaustive within tol {tol:.3g}",
    }.get(w.search, "exhaustive")
    rows = [
        BenchRow(
            f"switched-loop certificate, paper-sim bounds (N = {cert.n_states}, "
            f"{cert.n_solves} LMI solves, beta = {cert.beta:.5f})",
            t_cert,
            "s",
            "< 5 s",
            t_cert < 5.0,
            "testbed certify paper-sim --method switched",
        ),
        BenchRow(
            f"worst delay sequence to period {period}: {found} ({w.n_products} products)",
            w.seconds,
            "s",
            "< 10 s" if period == 6 else "",
            w.seconds < 10.0 if period == 6 else None,
            f"testbed certify paper-sim --method switched --worst --period {period}",
        ),
    ]
    if cert.certified:
        rows.append(_exact_check_row(model, g, cert))
    rows.append(_refusal_row())
    rows.append(_interrupt_row())
    return rows


def _exact_check_row(model: LateralModel, g, cert) -> BenchRow:
    """The exact check of the switched certificate (what ``certify --check`` decides)."""
    import numpy as np

    from controllers.stability.exact import ProofData, check_proof

    data = ProofData.of_floats(
        np.asarray(model.A).tolist(),
        np.asarray(model.B).reshape(-1).tolist(),
        np.asarray(g.K).reshape(-1).tolist(),
        np.asarray(g.L).tolist(),
        (4, 7),
        (3, 5),
        "s-inverse",
        "state",
        np.asarray(cert.P).tolist(),
        float(cert.beta),
    )
    t0, c0 = time.perf_counter(), time.process_time()
    result = check_proof(data)
    secs, cpu = time.perf_counter() - t0, time.process_time() - c0
    return BenchRow(
        f"exact check of the switched certificate ({result.n_checks} inequalities, N = "
        f"{result.n_states}, {cpu:.1f} s CPU): {'proven' if result.proven else 'NOT proven'}",
        secs,
        "s",
        "<= 10 s",
        result.proven and secs <= 10.0,
        "testbed certify --check DIR (controllers.stability.exact.check_proof)",
    )


def _refusal_row() -> BenchRow:
    """Seconds of the command that refuses a switched system beyond the size limit.

    Issue 26's case (N = 213, 603 modes), the whole command as a user runs it (interpreter
    start and imports included).
    """
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        cmd = [sys.executable, "-m", "testbed.cli", "certify", "paper-sim", "--method"]
        cmd += ["switched", "--worst", "--output-delay", "0", "200", "--out", str(out)]
        t0 = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        secs = time.perf_counter() - t0
        left = out.exists()
    ok = done.returncode == 2 and "N = 213" in done.stderr and not left and secs < 5.0
    return BenchRow(
        f"switched system beyond the size limit refused up front (exit {done.returncode}, "
        "N = 213, whole command)",
        secs,
        "s",
        "< 5 s, exit 2, nothing written",
        ok,
        "testbed certify paper-sim --method switched --worst --output-delay 0 200",
    )


def _interrupt_row() -> BenchRow:
    """Seconds from Ctrl-C to the exit of ``certify --method switched`` during an LMI solve.

    The command runs in its own process group (as in a terminal, every process of it gets the
    SIGINT); the signal is sent 2 s after its "switched loop:" line, inside the first LMI solve
    of N = 29, 39 modes (about 10 s per solve; the solver's interpreter starts in the first
    second or two).
    """
    import os
    import signal
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "testbed.cli", "certify", "paper-sim", "--method"]
        cmd += ["switched", "--output-delay", "4", "16", "--out", str(Path(tmp) / "out")]
        proc = subprocess.Popen(
            cmd,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        assert proc.stderr is not None
        for line in proc.stderr:
            if "switched loop:" in line:
                break
        time.sleep(2.0)
        t0 = time.perf_counter()
        os.killpg(proc.pid, signal.SIGINT)
        try:
            _, rest = proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            _, rest = proc.communicate()
        secs = time.perf_counter() - t0
        lines = [ln for ln in (rest or "").splitlines() if ln.strip() and not ln.startswith("  ")]
        ok = proc.returncode == 130 and lines == ["testbed certify: interrupted"] and secs < 3.0
    return BenchRow(
        f"Ctrl-C during an LMI solve of certify --method switched (exit {proc.returncode})",
        secs,
        "s",
        "< 3 s, exit 130, one line",
        ok,
        "testbed certify paper-sim --method switched --output-delay 4 16, SIGINT to its "
        "process group 2 s into the first solve",
    )
