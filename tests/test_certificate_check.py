"""A certificate anyone can check: ``certify --check DIR`` in exact arithmetic, and long work
that is refused when too large and stopped by Ctrl-C (issue 24, issue 26 row 4)."""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from fractions import Fraction

import numpy as np
import pytest

from controllers.base import DelayBounds, LinearModelData
from controllers.predictor_observer import PredictorObserver
from controllers.stability import exact
from controllers.stability.switched import loop_size, switched_loop
from controllers.stability.switched_lmi import size_refusal
from testbed.cli import main
from testbed.cli.certify import run_interruptible
from testbed.params import load_gains, load_vehicle
from testbed.plant.lateral_model import LateralModel

MODEL = LateralModel.from_params(load_vehicle("hatchback").lateral, 0.05, 5.0, 4)
GAINS = load_gains("paper-sim")


def _proof_of(ctl: PredictorObserver, law: str, formulation: str) -> exact.ProofData:
    """The proof data of a controller's loop with P = I (only the rebuild is looked at)."""
    bo, bi = ctl.output_bounds, ctl.input_bounds
    n = 2 * 4 + bo.high + bi.high
    return exact.ProofData.of_floats(
        np.asarray(MODEL.A).tolist(),
        np.asarray(MODEL.B).reshape(-1).tolist(),
        np.asarray(ctl.K).reshape(-1).tolist(),
        np.asarray(ctl.L).tolist(),
        (bo.low, bo.high),
        (bi.low, bi.high),
        law,
        formulation,
        [np.eye(n).tolist()],
        0.5,
    )


@pytest.mark.parametrize(
    ("law", "formulation", "bounds"),
    [
        ("s-inverse", "state", ((4, 7), (3, 5))),
        ("s-inverse", "paper", ((4, 7), (3, 5))),
        ("literal", "state", ((4, 7), (3, 5))),
        ("literal", "paper", ((4, 7), (3, 5))),
        ("s-inverse", "state", ((1, 3), (1, 4))),
        ("s-inverse", "state", ((0, 0), (0, 2))),  # no output delay: no ε history
    ],
)
def test_exact_rebuild_is_the_tools_float_mode_matrices(law, formulation, bounds):
    """The checker's own construction, converted to float, is the matrix the tool certified."""
    (o1, o2), (i1, i2) = bounds
    ctl = PredictorObserver.from_gains(
        LinearModelData.of(MODEL),
        GAINS.K,
        GAINS.L,
        DelayBounds(o1, o2),
        DelayBounds(i1, i2),
        law=law,
        formulation=formulation,
    )
    loop = switched_loop(ctl)
    rebuilt = exact.mode_matrices(_proof_of(ctl, law, formulation))
    assert [mode for mode, _ in rebuilt] == list(loop.modes)
    for (_, M), Mf in zip(rebuilt, loop.matrices, strict=True):
        assert np.asarray(M, dtype=float).shape == Mf.shape == (loop.size, loop.size)
        assert np.abs(np.asarray(M, dtype=float) - Mf).max() <= 1e-12 * np.abs(Mf).max()


def test_sylvester_by_bareiss_against_determinants():
    rng = np.random.default_rng(0)
    for _ in range(200):
        n = int(rng.integers(1, 7))
        X = rng.integers(-5, 6, (n, n))
        S = X @ X.T - int(rng.integers(0, 8)) * np.eye(n, dtype=int)
        minors = [round(np.linalg.det(S[:j, :j])) for j in range(1, n + 1)]
        first_bad = next((j for j, v in enumerate(minors) if v <= 0), n)
        assert exact.leading_minors_positive(S.tolist()) == first_bad


def test_rational_text_reads_back_exactly():
    for x in [
        Fraction(1, 3),
        Fraction(-1, 4),
        Fraction(7),
        Fraction("0.995406"),
        Fraction(1, 2**70),
    ]:
        assert Fraction(exact.rational_text(x)) == x
    assert exact.decimal_text(0.1) == "0.1" and Fraction(exact.decimal_text(0.1)) != Fraction(0.1)
    with pytest.raises(ValueError, match="finite"):
        exact.decimal_text(float("nan"))


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """A written switched certificate of the paper-sim bounds (Table 2 gains), its stderr."""
    d = tmp_path_factory.mktemp("cert") / "paper-sim"
    argv = ["certify", "paper-sim", "--method", "switched", "--out", str(d)]
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main([*argv, "--worst", "--worst-tol", "0", "--period", "3"]) == 0
    return d, err.getvalue()


@pytest.fixture(scope="module")
def certificate(written):
    """The directory of the written certificate."""
    return written[0]


def test_long_work_says_where_it_is(written):
    """Issue 26 row 4: a line per LMI solve (relayed from the solver's process) and per period."""
    lines = written[1].splitlines()
    solves = [ln for ln in lines if ln.startswith("  LMI solve ")]
    assert solves and solves[0].startswith("  LMI solve 1 (at most 6) at beta = ")
    assert any("feasible, tight beta 0.9954" in ln for ln in solves)
    assert lines.index(solves[0]) > next(i for i, ln in enumerate(lines) if "switched loop:" in ln)
    for length in (2, 3):
        assert any(ln.startswith(f"  worst search: period {length} of 3 searched") for ln in lines)


def _edited(certificate, tmp_path, edit) -> str:
    d = tmp_path / "edited"
    shutil.copytree(certificate, d)
    obj = json.loads((d / "proof.json").read_text())
    edit(obj)
    (d / "proof.json").write_text(json.dumps(obj))
    return str(d)


def test_written_certificate_holds_what_the_proof_is_about(certificate):
    record = json.loads((certificate / "certificate.json").read_text())
    proof = json.loads((certificate / "proof.json").read_text())
    assert record["certified"] and record["proof"] == "proof.json"
    assert proof["format"] == exact.FORMAT
    assert proof["output_delay"] == [4, 7] and proof["input_delay"] == [3, 5]
    assert proof["law"] == "s-inverse" and proof["formulation"] == "state"
    assert [Fraction(x) for x in proof["K"]] == [Fraction(repr(float(k))) for k in GAINS.K.ravel()]
    assert np.asarray(proof["A"], dtype=float).tolist() == np.asarray(MODEL.A).tolist()
    assert len(proof["P"]) == 1 and np.asarray(proof["P"][0], dtype=float).shape == (20, 20)
    assert float(proof["beta"]) == record["beta"]


def test_check_passes_on_the_paper_sim_certificate(certificate, capsys):
    assert main(["certify", "--check", str(certificate)]) == 0
    out = capsys.readouterr().out
    assert "no solver, no floating point" in out and "rational arithmetic" in out
    assert "PROVEN: P > 0 and beta^2 P - M_i^T P M_i > 0 for all 12 modes (N = 20" in out


def test_check_fails_on_a_perturbed_p(certificate, tmp_path, capsys):
    def edit(obj):  # couple x(k)[0] with the observer state 1 % more: P stays positive definite
        p = obj["P"][0]
        v = exact.rational_text(Fraction(p[0][11]) + Fraction(p[0][0]) / 100)
        p[0][11] = p[11][0] = v

    assert main(["certify", "--check", _edited(certificate, tmp_path, edit)]) == 1
    out = capsys.readouterr().out
    assert "NOT PROVEN: mode (d^O, d^I) = (4, 3): beta^2 P - M^T P M > 0 fails" in out


def test_check_fails_on_a_negative_p(certificate, tmp_path, capsys):
    def edit(obj):
        obj["P"][0][19][19] = "-1"

    assert main(["certify", "--check", _edited(certificate, tmp_path, edit)]) == 1
    assert "NOT PROVEN: P > 0 fails: P is not positive definite" in capsys.readouterr().out


def test_check_fails_on_a_perturbed_k(certificate, tmp_path, capsys):
    def edit(obj):  # K_y_L 10 % larger: the mode matrices the check rebuilds change
        obj["K"][3] = exact.rational_text(Fraction(obj["K"][3]) * Fraction(11, 10))

    assert main(["certify", "--check", _edited(certificate, tmp_path, edit)]) == 1
    out = capsys.readouterr().out
    assert "NOT PROVEN: mode (d^O, d^I) = (4, 3): beta^2 P - M^T P M > 0 fails" in out


def test_check_bad_input_names_the_file_and_key(certificate, tmp_path, capsys):
    assert main(["certify", "--check", str(tmp_path / "absent")]) == 2
    assert "not a directory" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["certify", "--check", str(tmp_path / "empty")]) == 2
    assert "proof.json: not found" in capsys.readouterr().err

    def no_beta(obj):
        del obj["beta"]

    d = _edited(certificate, tmp_path / "a", no_beta)
    assert main(["certify", "--check", d]) == 2
    assert f"{d}/proof.json: beta: missing" in capsys.readouterr().err

    def bad_number(obj):
        obj["L"][2][1] = "one"

    d = _edited(certificate, tmp_path / "b", bad_number)
    assert main(["certify", "--check", d]) == 2
    assert "proof.json: L[2][1]: 'one' is not a finite rational number" in capsys.readouterr().err

    def bad_law(obj):
        obj["law"] = "magic"

    d = _edited(certificate, tmp_path / "c", bad_law)
    assert main(["certify", "--check", d]) == 2
    assert "law: got 'magic'; allowed: s-inverse, literal" in capsys.readouterr().err
    assert main(["certify", "paper-sim", "--check", str(certificate)]) == 2
    assert "also given: SCENARIO" in capsys.readouterr().err


def test_check_refuses_beyond_its_size_limit(certificate, tmp_path, capsys, monkeypatch):
    def big(obj):  # d^O in [0, 40]: N = 8 + 40 + 5 = 53, a P of that size
        obj["output_delay"] = [0, 40]
        obj["P"] = [np.eye(53, dtype=int).astype(str).tolist()]

    def nothing(*args, **kwargs):
        raise AssertionError("refused up front: nothing is computed")

    monkeypatch.setattr(exact, "check_proof", nothing)
    monkeypatch.setattr(exact, "mode_matrices", nothing)
    assert main(["certify", "--check", _edited(certificate, tmp_path, big)]) == 2
    err = capsys.readouterr().err
    assert "N = 53" in err and "the limit is N <= 40 and at most 200 inequalities" in err


def test_switched_system_too_large_is_refused_up_front(tmp_path, capsys, monkeypatch):
    """Issue 26 row 4: 10 minutes at 1.2 GB without a line; now refused before it is built."""
    import controllers.stability.switched as switched

    def nothing(*args, **kwargs):
        raise AssertionError("refused up front: the switched system is not built")

    monkeypatch.setattr(switched, "switched_loop", nothing)
    out = tmp_path / "out"
    argv = ["certify", "paper-sim", "--method", "switched", "--worst"]
    assert main([*argv, "--output-delay", "0", "200", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "N = 213 states and 603 modes" in err
    assert "the limit is N <= 40 and at most 200 inequalities" in err and "--output-delay" in err
    assert not out.exists()
    # mode-dependent P: modes² inequalities (39 modes: 1521)
    argv += ["--output-delay", "4", "16", "--lyapunov", "mode-dependent", "--out", str(out)]
    assert main(argv) == 2
    assert "1521 matrix inequalities" in capsys.readouterr().err and not out.exists()


def test_sizes_known_before_building():
    bounds = PredictorObserver.from_gains(
        LinearModelData.of(MODEL), GAINS.K, GAINS.L, DelayBounds(4, 7), DelayBounds(3, 5)
    )
    loop = switched_loop(bounds)
    assert loop_size(4, loop.bounds) == (loop.size, len(loop.matrices)) == (20, 12)
    plants = [(MODEL.A, MODEL.B)] * 2
    general = switched_loop(bounds, plants)
    assert loop_size(4, loop.bounds, 2) == (general.size, len(general.matrices)) == (27, 24)
    assert size_refusal(20, 12) is None and size_refusal(20, 12, "mode-dependent") is None
    assert "N = 41" in size_refusal(41, 1)


def _child_sleeps(path: str) -> None:
    with open(path, "w") as fh:
        fh.write(str(os.getpid()))
    time.sleep(30)


def _child_fails() -> None:
    raise ValueError("lyapunov: got 'x'")


def test_run_interruptible_answers_and_stops_on_ctrl_c(tmp_path):
    assert run_interruptible(sum, [1, 2, 3]) == 6
    with pytest.raises(ValueError, match="lyapunov: got 'x'"):
        run_interruptible(_child_fails)
    pid_file = tmp_path / "pid"
    sent: list[float] = []

    def ctrl_c_once_the_child_sleeps() -> None:
        deadline = time.perf_counter() + 60
        while time.perf_counter() < deadline:
            if pid_file.is_file() and pid_file.read_text():
                break
            time.sleep(0.05)
        sent.append(time.perf_counter())
        os.kill(os.getpid(), signal.SIGINT)

    thread = threading.Thread(target=ctrl_c_once_the_child_sleeps, daemon=True)
    thread.start()
    with pytest.raises(KeyboardInterrupt):
        run_interruptible(_child_sleeps, str(pid_file))
    stopped = time.perf_counter()
    thread.join()
    assert stopped - sent[0] < 20  # not the child's 30 s: the wait was cut short
    pid = int(pid_file.read_text())
    with pytest.raises(ProcessLookupError):  # the child was killed and reaped
        os.kill(pid, 0)


def test_worst_search_beyond_its_memory_limit_is_refused_up_front(tmp_path, capsys, monkeypatch):
    import controllers.stability.switched as switched
    from controllers.stability.worst import frontier_bytes, search_refusal

    def nothing(*args, **kwargs):
        raise AssertionError("refused up front: the switched system is not built")

    monkeypatch.setattr(switched, "switched_loop", nothing)

    assert frontier_bytes(12, 20, 6) == 2 * sum(j**4 for j in range(1, 13)) * 400 * 8
    assert search_refusal(12, 20, 6) is None  # the paper-sim bounds at the default period
    assert "(period <= 6 here)" in search_refusal(12, 20, 7)
    out = tmp_path / "out"
    argv = ["certify", "paper-sim", "--method", "switched", "--worst", "--period", "7"]
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "period: the exhaustive search to period 7 over 12 modes of N = 20" in err
    assert "the limit is 1 GB" in err and "a smaller --period" in err and not out.exists()


def test_ctrl_c_during_an_lmi_solve_exits_130_with_one_line(tmp_path):
    """Issue 26 row 4 as a user meets it: Ctrl-C in a terminal (SIGINT to the command's process
    group) during the first LMI solve ends it with exit 130, one line, nothing on disk, no
    process left (the seconds are a ``testbed bench`` row, not asserted here)."""
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "testbed.cli", "certify", "paper-sim", "--method", "switched"]
    proc = subprocess.Popen(  # N = 29, 39 modes: about 10 s per solve
        [*cmd, "--output-delay", "4", "16", "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        assert proc.stderr is not None
        for line in proc.stderr:
            if "switched loop:" in line:
                break
        time.sleep(1.0)  # inside the first solve
        os.killpg(proc.pid, signal.SIGINT)
        _, rest = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    said = [ln for ln in rest.splitlines() if ln.strip() and not ln.startswith("  ")]
    assert proc.returncode == 130 and said == ["testbed certify: interrupted"]
    assert not any(ln.startswith("  LMI solve") for ln in rest.splitlines())  # stopped in solve 1
    assert not out.exists()
    gone = time.perf_counter() + 10  # the solver's process was ended too (once reaped)
    while time.perf_counter() < gone:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    with pytest.raises(ProcessLookupError):
        os.killpg(proc.pid, 0)


def _alarm(signum, frame):
    raise TimeoutError("run_interruptible did not answer within 120 s")


def test_solver_child_answers_after_the_parent_has_solved():
    """A process that has already run the LMI solver (its thread pool started) hands the next
    solve to a child that answers: a forked child waited forever for the parent's workers."""
    from controllers.stability.switched_lmi import certify_switched

    ctl = PredictorObserver.from_gains(
        LinearModelData.of(MODEL), GAINS.K, GAINS.L, DelayBounds(1, 2), DelayBounds(1, 2)
    )
    loop = switched_loop(ctl)
    here = certify_switched(loop)
    lines: list[str] = []
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(120)
    try:
        there = run_interruptible(certify_switched, loop, progress=lines.append)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    assert there.certified == here.certified and there.beta == here.beta
    assert np.array_equal(np.asarray(there.P), np.asarray(here.P))
    assert len(lines) == there.n_solves and lines[0].startswith("LMI solve 1 (at most 6)")


def test_check_of_a_mode_dependent_certificate(tmp_path, capsys):
    """One P per mode: every β² P_i − M_iᵀ P_j M_i (i, j) is decided; a changed P_j fails."""
    d = tmp_path / "md"
    argv = ["certify", "paper-sim", "--method", "switched", "--lyapunov", "mode-dependent"]
    argv += ["--output-delay", "4", "5", "--input-delay", "3", "4", "--out", str(d)]
    assert main(argv) == 0
    assert len(json.loads((d / "proof.json").read_text())["P"]) == 4
    capsys.readouterr()
    assert main(["certify", "--check", str(d)]) == 0
    out = capsys.readouterr().out
    assert "PROVEN: 4 P_i > 0 and beta^2 P_i - M_i^T P_j M_i > 0 for all i, j, for all 4 " in out
    assert "(N = 17, 16 inequalities)" in out

    def edit(obj):  # P_1 coupling x(k)[0] with the observer 1 % more (still positive definite)
        p = obj["P"][1]
        v = exact.rational_text(Fraction(p[0][10]) + Fraction(p[0][0]) / 100)
        p[0][10] = p[10][0] = v

    assert main(["certify", "--check", _edited(d, tmp_path, edit)]) == 1
    assert "beta^2 P_0 - M^T P_1 M > 0 fails" in capsys.readouterr().out
