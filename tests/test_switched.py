"""The certificate on the exact switched loop, and the worst delay sequences."""

import dataclasses
import json

import numpy as np
import pytest

from controllers.base import DelayBounds, LinearModelData
from controllers.predictor_observer import GonzalezController, PredictorObserver
from controllers.stability import DelayRanges
from controllers.stability.switched import switched_loop
from controllers.stability.switched_lmi import certify_switched, recheck_switched
from controllers.stability.worst import worst_sequence
from testbed.cli import main
from testbed.network.channel import ChannelConfig
from testbed.network.delays import Uniform
from testbed.params import load_gains, load_vehicle
from testbed.plant.lateral_model import LateralModel
from testbed.plant.linear import InitialCondition, LinearPlant, SensorNoise
from testbed.plant.road import straight
from testbed.sim.loop import run_closed_loop

NAMES = ["beta", "r", "psi_L", "y_L"]
BOUNDS = DelayRanges(DelayBounds(4, 7), DelayBounds(3, 5))  # the paper-sim bounds


def _model(vehicle="hatchback", v=5.0, n=4, scale=1.0):
    lat = load_vehicle(vehicle).lateral
    lat = dataclasses.replace(lat, c_f=lat.c_f * scale, c_r=lat.c_r * scale)
    return LateralModel.from_params(lat, 0.05, v, n)


def _replay(ctl, plant_model, reduce, n_steps=400, seed=3):
    """Run testbed.sim.loop, then the same delay sequence through M; the largest differences."""
    bo, bi = ctl.output_bounds, ctl.input_bounds
    nominal = plant_model is None
    plant_model = plant_model or _model()
    general = switched_loop(
        ctl, None if nominal else [(plant_model.A, plant_model.B)], reduce=False
    )
    sw = switched_loop(ctl, None if nominal else [(plant_model.A, plant_model.B)], reduce=reduce)
    up = ChannelConfig(Uniform(bo.low, bo.high, unit="steps"), rule="delay-line")
    down = ChannelConfig(Uniform(bi.low, bi.high, unit="steps"), rule="delay-line")
    length = plant_model.v * plant_model.dt * n_steps + 50.0
    plant = LinearPlant(
        plant_model, straight(total=length), SensorNoise((0.0,) * 4), InitialCondition()
    )
    idx = list(plant_model.state_indices)
    log = run_closed_loop(plant, ctl, up, down, n_steps, seed=seed, state_indices=idx)
    fr = log.frame
    cols = [NAMES[i] for i in idx]
    X, u, a = fr[cols].to_numpy(), fr.u_cmd.to_numpy(), fr.u_applied.to_numpy()
    # From the first usable packet on, the loop is the switched system; before it u = 0.
    start = int(np.flatnonzero(np.isfinite(fr[f"pred_{cols[0]}"].to_numpy()))[0])
    assert np.all(u[:start] == 0)
    h, g = bo.high, general.state
    xi = np.zeros(general.size)
    old = start - h  # x(k - h2^O); before k = 0 the plant rested (a = 0)
    xi[g["x_old"]] = (
        X[old] if old >= 0 else np.linalg.solve(np.linalg.matrix_power(plant_model.A, -old), X[0])
    )
    for i in range(h):
        xi[g["applied"].start + i] = a[start - 1 - i] if start - 1 - i >= 0 else 0.0
    # The observer starts at its estimate of the first usable packet (histories are 0).
    d0 = int(fr.d_O[start])
    xi[g["observer"]] = ctl.estimate_output[d0] @ X[start - d0]
    if sw.from_general is not None:
        xi = sw.from_general @ xi
    err_x = err_u = 0.0
    for k in range(start, len(fr)):
        err_x = max(err_x, float(np.abs(sw.x_now[0] @ xi - X[k]).max()))
        err_u = max(err_u, abs(float(sw.u_now @ xi) - u[k]))
        # No command held yet: a = 0, which is u(k - h2^I) (before the start, 0).
        d_in = int(fr.d_I[k]) if fr.cmd_stamp[k] >= 0 else bi.high
        xi = sw.matrices[sw.mode_of(int(fr.d_O[k]), d_in)] @ xi
    return err_x, err_u, len(fr) - start, float(np.abs(X).max()), sw.size


@pytest.mark.parametrize(
    ("kind", "formulation", "scale", "reduce", "size"),
    [
        ("proposed", "paper", None, True, 20),
        ("proposed", "state", None, True, 20),
        ("proposed", "paper", None, False, 27),
        ("proposed", "state", 0.9, True, 27),  # another plant: the general state
        ("gonzalez", "paper", None, True, 13),  # exact Ω: no input-delay error to carry
        ("gonzalez", "state", 1.1, True, 27),
    ],
)
def test_switched_system_reproduces_the_loop(kind, formulation, scale, reduce, size):
    g = load_gains("paper-sim")
    cls = PredictorObserver if kind == "proposed" else GonzalezController
    ctl = cls.from_gains(
        LinearModelData.of(_model()), g.K, g.L, BOUNDS.output, BOUNDS.input, formulation=formulation
    )
    plant = None if scale is None else _model(scale=scale)
    err_x, err_u, steps, scale_x, n = _replay(ctl, plant, reduce)
    assert n == size and steps > 350 and scale_x >= 1.0
    assert err_x < 1e-9 and err_u < 1e-9


def test_state_size_is_what_the_loop_reads():
    g = load_gains("paper-sim")
    ctl = PredictorObserver.from_gains(
        LinearModelData.of(_model()), g.K, g.L, BOUNDS.output, BOUNDS.input
    )
    assert switched_loop(ctl).size == 2 * 4 + 7 + 5  # x, ε history, Ẑ, command history
    assert switched_loop(ctl, [(ctl.model.A, ctl.model.B)]).size == 2 * 4 + 2 * 7 + 5
    assert len(switched_loop(ctl).matrices) == 4 * 3


def _heavy_lqr_loop(h2_out, h2_in, model=None):
    """The heavy-y_L dlqr gain (docs/certificate.md) with h1^O = h1^I = 1: small and fast."""
    from controllers.lqr import dlqr_gain

    model = model or _model()
    g = load_gains("paper-sim")
    K = dlqr_gain(LinearModelData.of(model), np.array([0.0, 0.0, 1.0, 100.0]), 1.0)[None, :]
    b = DelayRanges(DelayBounds(1, h2_out), DelayBounds(1, h2_in))
    return (
        model,
        K,
        g.L,
        b,
        PredictorObserver.from_gains(LinearModelData.of(model), K, g.L, b.output, b.input),
    )


def test_soundness_on_a_grid():
    """Certified ⇒ no sequence found beats β and no random delays diverge; found > 1 ⇒ growth."""
    from controllers.stability import certify
    from testbed.analysis.delay_map import simulate

    seen = {"switched only": False, "destabilised": False}
    for h2_out in (1, 2, 3):
        for h2_in in (2, 3, 4):
            model, K, L, b, ctl = _heavy_lqr_loop(h2_out, h2_in)
            sw = switched_loop(ctl)
            cert = certify_switched(sw)
            worst = worst_sequence(
                sw, period=3, local_period=6, P=None if cert.P is None else cert.P[0]
            )
            assert worst.rho >= cert.spectral_radius - 1e-12
            plants = [(model.A, model.B)] * 4
            rand = simulate(model.A, model.B, K, L, b, plants, n_steps=600, seed=h2_in)
            if cert.certified:
                assert worst.rho <= cert.beta
                assert recheck_switched(sw.matrices, cert.P, cert.beta) < 0
                assert not rand.grown.any()  # (a transient may cross 5 m: β bounds the rate)
            if worst.rho > 1:
                assert not cert.certified
                # The sequence found, repeated, makes the loop grow in the paper's delay model.
                seq = np.resize(np.array(worst.sequence), (600, 2))
                delays = (np.tile(seq[:, :1], 2), np.tile(seq[:, 1:], 2))
                grown = simulate(model.A, model.B, K, L, b, plants[:2], n_steps=600, delays=delays)
                assert grown.diverged.all()
                seen["destabilised"] = True
            theorem1 = certify(model.A, model.B, K, L, b, None, diagnose=False).certified
            assert not (theorem1 and not cert.certified)  # the exact loop is never the weaker
            seen["switched only"] |= cert.certified and not theorem1
    assert all(seen.values()), seen


def _random_loop(seed: int, m: int = 5, n: int = 4, spread: float = 0.25):
    """m random n × n modes near a common symmetric matrix, largest ρ(M_i) = 1."""
    *_, ctl = _heavy_lqr_loop(1, 2)
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    D = np.diag(rng.uniform(-1, 1, n))
    M = np.array([Q @ (D + spread * rng.normal(size=(n, n))) @ Q.T for _ in range(m)])
    M /= np.abs(np.linalg.eigvals(M)).max()
    modes = tuple((i, 0) for i in range(m))
    return dataclasses.replace(
        switched_loop(ctl), matrices=M, modes=modes, plant_index=(0,) * m
    ), rng


def _brute_force(M: np.ndarray, period: int) -> float:
    """max ρ(product)^{1/L} over every word of length L <= period."""
    import itertools

    best = 0.0
    for L in range(1, period + 1):
        for word in itertools.product(range(len(M)), repeat=L):
            X = np.eye(M.shape[1])
            for i in word:
                X = M[i] @ X
            best = max(best, float(np.abs(np.linalg.eigvals(X)).max()) ** (1 / L))
    return best


def _rho_of(loop, sequence) -> float:
    X = np.eye(loop.size)
    for pair in sequence:
        X = loop.matrices[loop.mode_of(*pair)] @ X
    return float(np.abs(np.linalg.eigvals(X)).max()) ** (1 / len(sequence))


def test_exhaustive_search_is_brute_force_and_tolerance_within_delta():
    """tol 0 finds the brute-force maximum; tol δ finds it to within δ, and says so."""
    seen = {"pruned below exact": False, "bracket closed": False, "within tol": False}
    for seed in range(6):
        loop, rng = _random_loop(seed)
        brute = _brute_force(loop.matrices, 5)
        A = rng.normal(size=(loop.size, loop.size))
        for P in (None, np.eye(loop.size) + 0.1 * A @ A.T):  # any norm prunes soundly
            exact = worst_sequence(loop, period=5, P=P)
            assert exact.search == "exhaustive" and exact.searched_period == 5
            assert abs(exact.rho / brute - 1) < 1e-12
            for tol in (0.01, 0.05, 0.2):
                w = worst_sequence(loop, period=5, P=P, tol=tol)
                assert brute / (1 + tol) <= w.rho * (1 + 1e-12) and w.rho <= brute * (1 + 1e-12)
                assert abs(_rho_of(loop, w.sequence) / w.rho - 1) < 1e-9
                assert w.tol == tol and w.n_products <= exact.n_products
                assert w.upper >= brute * (1 - 1e-12)  # an upper bound on the JSR
                if w.bracket_closed:
                    assert w.upper <= w.rho * (1 + tol) and "bracket closed" in w.claim()
                else:
                    assert w.search == "within tol" and f"within tol {tol:.3g}" in w.claim()
                seen[w.search] = True
                seen["pruned below exact"] |= w.rho < exact.rho * (1 - 1e-9)
    assert all(seen.values()), seen


def test_tolerance_is_validated():
    loop, _ = _random_loop(0)
    for bad in (-1e-3, float("nan"), float("inf"), True):
        with pytest.raises(ValueError, match="tol"):
            worst_sequence(loop, period=2, tol=bad)


def test_destabilising_sequence_is_shown(tmp_path, capsys):
    argv = ["certify", "--vehicle", "hatchback", "--gains", "paper-sim", "--speed", "5"]
    argv += ["--states", "4", "--output-delay", "1", "2", "--input-delay", "1", "4"]
    argv += ["--lqr", "0", "0", "1", "100", "1", "--method", "switched", "--worst"]
    argv += ["--period", "3", "--formulation", "state", "--out", str(tmp_path)]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "NOT CERTIFIED" in out and "not proven, found >= 1.0" in out and "grows" in out
    data = json.loads((tmp_path / "certificate.json").read_text())
    assert data["certified"] is False and data["worst"]["rho"] > 1
    assert all(1 <= o <= 2 and 1 <= i <= 4 for o, i in data["worst"]["sequence"])
    assert data["worst"]["search"] == "within tol" and "within tol 0.0001" in out
    assert main([*argv, "--worst-tol", "0"]) == 0  # exact: the same sequence here
    out = capsys.readouterr().out
    exact = json.loads((tmp_path / "certificate.json").read_text())["worst"]
    assert exact["search"] == "exhaustive" and exact["tol"] == 0
    assert exact["rho"] == data["worst"]["rho"] and "exhaustive to period 3: no sequence" in out


def test_mode_dependent_and_robust_variants():
    *_, ctl = _heavy_lqr_loop(2, 2)
    common = certify_switched(switched_loop(ctl))
    per_mode = certify_switched(switched_loop(ctl), lyapunov="mode-dependent")
    assert common.certified and per_mode.certified
    assert per_mode.P.shape[0] == len(switched_loop(ctl).matrices)
    assert per_mode.beta <= common.beta + 2e-4  # at least as good, up to the bisection tolerance
    # Robust: the plant at the corners of c_f, c_r ± 5 % and the controller's nominal model.
    plants = [(_model(scale=s).A, _model(scale=s).B) for s in (0.95, 1.0, 1.05)]
    robust = switched_loop(ctl, plants)
    assert len(robust.matrices) == 3 * len(switched_loop(ctl).matrices)
    cert = certify_switched(robust)
    assert cert.certified and cert.beta >= common.beta - 2e-4
    assert recheck_switched(robust.matrices, cert.P, cert.beta) < 0


def test_paper_sim_certified_by_switched_method(tmp_path, capsys):
    """Table 2 gains at the paper's bounds: proven by the exact loop, the worst found below β."""
    argv = ["certify", "paper-sim", "--method", "switched", "--worst", "--period", "2"]
    assert main([*argv, "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "CERTIFIED (switched loop" in out and "NOT" not in out
    data = json.loads((tmp_path / "certificate.json").read_text())
    assert data["certified"] is True and data["n_states"] == 20 and data["n_modes"] == 12
    assert data["spectral_radius"] < data["beta"] < 0.996 and data["max_eig"] < 0
    assert data["worst"]["rho"] <= data["beta"]
    assert f"proven <= {data['beta']:.5f}, found >= {data['worst']['rho']:.5f}" in out
    # β is within the default --worst-tol (1e-4) of the constant pairs: the bracket is closed.
    w = data["worst"]
    assert w["search"] == "bracket closed" and w["bracket_closed"] and w["tol"] == 1e-4
    assert w["rho"] <= w["upper"] <= data["beta"] <= w["rho"] * (1 + 1e-4)
    assert w["searched_period"] == 1 and w["exhaustive_period"] == 2
    assert "bracket closed: the joint spectral radius is in [" in out
    assert "the exhaustive search stopped after period 1" in out


def test_bad_input_exit_2(tmp_path, capsys):
    base = ["certify", "paper-sim", "--out", str(tmp_path)]
    assert main([*base, "--method", "switched", "--period", "0"]) == 2
    assert "period" in capsys.readouterr().err
    assert main([*base, "--method", "switched", "--speed-band", "1.5"]) == 2
    assert "speed-band" in capsys.readouterr().err
    assert main([*base, "--method", "switched", "--worst-tol", "-1e-3"]) == 2
    assert "worst-tol" in capsys.readouterr().err
    assert main([*base, "--worst"]) == 2
    assert "--method switched" in capsys.readouterr().err
    assert main([*base, "--method", "fancy"]) == 2


def test_delay_map_third_layer(tmp_path):
    import csv

    from testbed.analysis.delay_map import delay_map, write_map

    model, K, L, _, _ = _heavy_lqr_loop(2, 2)
    cells = delay_map(
        A=model.A,
        B=model.B,
        K=K,
        L=L,
        h1_out=1,
        h1_in=1,
        h2_out_values=[2],
        h2_in_values=[2, 4],
        unc=None,
        plants=[(model.A, model.B)] * 4,
        n_steps=300,
        switched=True,
    )
    by = {c.h2_in: c for c in cells}
    assert not by[2].certified and by[2].switched_certified  # beyond Theorem 1
    assert not by[4].switched_certified and by[4].worst_rho > 1  # a growing sequence exists
    assert by[2].worst_rho <= by[2].switched_beta and by[2].grown_fraction == 0
    csv_path, png_path = write_map(cells, tmp_path, "test")
    rows = list(csv.DictReader(csv_path.open()))
    assert [r["switched_certified"] for r in rows] == ["1", "0"]
    assert float(rows[1]["worst_rho"]) > 1 and png_path.stat().st_size > 10_000
