import numpy as np
import pytest

from controllers.base import DelayBounds, LinearModelData
from controllers.lqr import dlqr_gain
from controllers.stability import (
    DelayRanges,
    Uncertainty,
    certify,
    drop_unread_states,
    interconnection,
    lemma1_matrix,
    predictor_scaling,
    predictor_scaling_inv,
    recheck,
    restrict,
)
from testbed.analysis.delay_map import delay_map, simulate, simulate_loop
from testbed.cli import main
from testbed.params import load_gains, load_vehicle
from testbed.plant.lateral_model import LateralModel


@pytest.fixture(scope="module")
def sim4():
    m = LateralModel.from_params(load_vehicle("hatchback").lateral, 0.05, 5.0, 4)
    return m, load_gains("paper-sim")


@pytest.fixture(scope="module")
def field3():
    m = LateralModel.from_params(load_vehicle("cs55").lateral, 0.05, 3.5, 3)
    return m, load_gains("paper-field")


def _rho(M):
    return float(np.abs(np.linalg.eigvals(M)).max())


def test_mu_closed_forms(sim4):
    m, g = sim4
    ic = interconnection(
        m.A,
        m.B,
        g.K,
        g.L,
        DelayRanges(DelayBounds(4, 7), DelayBounds(3, 5)),
        Uncertainty.none(4),
        6,
    )
    assert ic.mu["mu1"] == pytest.approx((3 + 5 - 2) / 2)  # ½Σ_j (h_j − 1), taps >= 0
    assert ic.mu["mu7"] == 5.0  # d − 1


def test_s_inverse_is_accurate(field3):
    m, _ = field3
    hi = DelayBounds(4, 8)
    S, Si = predictor_scaling(m.A, hi), predictor_scaling_inv(m.A, hi)
    assert np.linalg.cond(S) > 1e9  # why S⁻¹ is not taken by inversion
    assert np.allclose(Si @ S, np.eye(3), atol=1e-4)


def test_known_answer_nominal_blocks(sim4):
    # γ = γ̃ = 0 and h1^I = h2^I: only the diagonal blocks A + BK and A − L remain.
    m, g = sim4
    c = certify(
        m.A, m.B, g.K, g.L, DelayRanges(DelayBounds(4, 7), DelayBounds(3, 3)), None, beta_tol=1e-4
    )
    rho = max(_rho(m.A + m.B[:, None] @ g.K), _rho(m.A - g.L))
    assert c.certified
    assert rho - 1e-6 <= c.beta <= rho + 2e-3
    assert c.max_eig < 0


def test_known_answer_unstable_observer(sim4):
    m, g = sim4
    c = certify(
        m.A, m.B, g.K, -g.L, DelayRanges(DelayBounds(4, 7), DelayBounds(3, 3)), None
    )  # A + L is unstable
    assert not c.certified
    assert "spectral radius" in c.reason


def test_literal_law_is_not_certified(sim4):
    m, g = sim4
    c = certify(
        m.A, m.B, g.K, g.L, DelayRanges(DelayBounds(4, 7), DelayBounds(3, 3)), None, law="literal"
    )
    assert not c.certified
    assert c.spectral_radius > 1  # the pitfall of the notes: |eig| ≈ 9.6


def test_growing_range_never_helps(sim4):
    m, g = sim4
    prev_ok, prev_beta = True, 0.0
    for h2o in (4, 5, 7):  # nested output ranges, fixed input range (same law)
        c = certify(m.A, m.B, g.K, g.L, DelayRanges(DelayBounds(4, h2o), DelayBounds(3, 4)), None)
        assert not (c.certified and not prev_ok)
        if c.certified:
            assert c.beta >= prev_beta - 1e-3
            prev_beta = c.beta
        prev_ok = c.certified
    verdicts = [
        certify(
            m.A, m.B, g.K, g.L, DelayRanges(DelayBounds(4, 7), DelayBounds(3, h2i)), None
        ).certified
        for h2i in (3, 4, 5, 6)
    ]
    assert verdicts == sorted(verdicts, reverse=True)  # once lost, never regained


def test_theorem1_reproduces_the_loop(sim4):
    """Ā, B̄ with the true signals reproduce the simulated predictor-observer exactly (γ = 0)."""
    m, g = sim4
    A, B, n = m.A, m.B[:, None], 4
    b = DelayRanges(DelayBounds(4, 6), DelayBounds(3, 5))
    h = (b.input.low, b.input.high)
    S, Si = predictor_scaling(A, b.input), predictor_scaling_inv(A, b.input)
    Kt = g.K @ Si
    Ai = np.linalg.inv(A)
    rng = np.random.default_rng(0)
    T, H = 80, 20
    x = np.zeros((T + 1, n))
    x[: H + 1] = [0, 0, 0, 1.0]
    u = np.zeros(T + 1)
    zh = np.zeros((T + 1, n))
    Z = np.zeros((T + 1, n))
    ep = np.zeros((T + 1, n))
    wd = np.zeros(T + 1)
    dO = rng.integers(b.output.low, b.output.high + 1, T + 1)
    dI = rng.integers(*h, size=T + 1)
    dI = np.clip(dI + rng.integers(0, 2, T + 1), *h)

    def phi(k, hj):
        return 0.5 * sum(
            np.linalg.matrix_power(Ai, i + 1) @ B[:, 0] * u[k - hj + i] for i in range(hj)
        )

    for k in range(H, T):
        d = dO[k]
        omb = 0.5 * sum(
            np.linalg.matrix_power(A, d - i - 1) @ B[:, 0] * u[k - d + i - hj]
            for hj in h
            for i in range(d)
        )
        zbar = np.linalg.matrix_power(A, d) @ x[k - d] + omb + phi(k, h[0]) + phi(k, h[1])
        Z[k] = x[k] + phi(k, h[0]) + phi(k, h[1])
        ep[k] = Z[k] - zbar
        u[k] = (Kt @ zh[k])[0]
        zh[k + 1] = A @ zh[k] + (S @ B)[:, 0] * u[k] + g.L @ (zbar - zh[k])
        wd[k] = (u[k - dI[k]] - 0.5 * (u[k - h[0]] + u[k - h[1]])) / (0.5 * b.tau)
        x[k + 1] = A @ x[k] + B[:, 0] * u[k - dI[k]]
    for k in range(H + 10, T - 1):
        ic = interconnection(A, m.B, g.K, g.L, b, Uncertainty.none(4), int(dO[k]))
        names = [c.name for c in ic.channels]
        assert names == ["d", "d_tilde"]  # x(k-1), u(k-1) and the other channels drop out (R10)
        mu8 = ic.mu["mu8"]
        e = Z[k] - zh[k]
        X = np.concatenate([Si @ Z[k], [u[k - 1]], e])  # x(k-1) is dropped (R10)
        W = np.concatenate([[wd[k]], ep[k] / mu8])
        X1 = ic.A_bar @ X + ic.B_bar @ W
        e1 = Z[k + 1] - zh[k + 1]
        # Z(k+1) needs u(k+1)-free terms only: compare ζ(k+1) = S⁻¹ Z(k+1).
        Z1 = x[k + 1] + phi(k + 1, h[0]) + phi(k + 1, h[1])
        assert np.allclose(X1, np.concatenate([Si @ Z1, [u[k]], e1]), atol=1e-8)
        # R3: ep = (τ/2) Σ_i A^{d-i-1} B w_d(k-d+i), and |ep| stays within μ8 of the w_d history.
        d = int(dO[k])
        ref = (
            0.5
            * b.tau
            * sum(np.linalg.matrix_power(A, d - i - 1) @ B[:, 0] * wd[k - d + i] for i in range(d))
        )
        assert np.allclose(ep[k], ref, atol=1e-9)
        # the output row of both channels is v(k) = u(k) − u(k−1)
        Y = ic.C_bar @ X
        assert np.allclose(Y, u[k] - u[k - 1], atol=1e-9)


def test_recheck_rejects_a_wrong_P(sim4):
    m, g = sim4
    b = DelayRanges(DelayBounds(4, 5), DelayBounds(3, 3))
    c = certify(m.A, m.B, g.K, g.L, b, None)
    ics = [interconnection(m.A, m.B, g.K, g.L, b, Uncertainty.none(4), d) for d in b.output.delays]
    assert recheck(ics, c.P, c.beta, None) < 0
    assert recheck(ics, np.eye(c.P.shape[0]), c.beta, None) > 0
    M = lemma1_matrix(ics[0], c.P, c.beta)
    assert np.allclose(M, M.T)


def test_paper_table2_verdict(sim4):
    """Table 2 gains, paper-sim bounds: measured NOT certified (see docs/certificate.md)."""
    m, g = sim4
    c = certify(m.A, m.B, g.K, g.L, DelayRanges(DelayBounds(4, 7), DelayBounds(3, 5)), None)
    assert not c.certified
    assert "d_tilde" in c.reason.split("alone infeasible:")[1]
    assert c.spectral_radius < 1  # the nominal loop itself is stable


def test_paper_table6_verdict(field3):
    m, g = field3
    c = certify(m.A, m.B, g.K, g.L, DelayRanges(DelayBounds(6, 7), DelayBounds(4, 8)), None)
    assert not c.certified
    assert c.spectral_radius < 1
    c_const = certify(m.A, m.B, g.K, g.L, DelayRanges(DelayBounds(6, 7), DelayBounds(4, 5)), None)
    assert c_const.certified  # a narrower input range is certified


@pytest.fixture(scope="module")
def aggressive(sim4):
    """A dlqr gain with a heavy y_L weight: part of a small delay grid diverges in simulation."""
    m, _ = sim4
    return dlqr_gain(LinearModelData.of(m), np.diag([0.0, 0.0, 1.0, 100.0]), 1.0)[None, :]


def test_soundness_on_a_grid_that_diverges(sim4, aggressive):
    m, g = sim4
    cells = delay_map(
        A=m.A,
        B=m.B,
        K=aggressive,
        L=g.L,
        h1_out=4,
        h1_in=3,
        h2_out_values=[4, 10, 13],
        h2_in_values=[3, 4, 9],
        unc=None,
        plants=[(np.array(m.A), np.array(m.B))] * 8,
        n_steps=600,
    )
    diverged = [c for c in cells if c.diverged_fraction > 0]
    certified = [c for c in cells if c.certified]
    assert len(diverged) >= 3  # (a) the simulation does diverge on this grid
    assert certified  # (c) and the certificate does certify something
    assert not [c for c in certified if c.diverged_fraction > 0]  # (b) never both
    # the same gains, certified with τ = 0, are not certified once the range widens
    assert all(c.h2_in == 3 for c in certified)


@pytest.mark.parametrize(
    ("h2o", "h2i", "gain", "any_diverged"),
    [
        (7, 5, "table2", False),
        (13, 12, "table2", False),
        (4, 3, "lqr", False),
        (10, 9, "lqr", True),
        (13, 5, "lqr", True),
        (10, 6, "lqr", None),
    ],
)
def test_fast_simulator_matches_the_loop(sim4, aggressive, h2o, h2i, gain, any_diverged):
    """Replaying the delays of testbed.sim.loop runs (delay-line) gives the loop's verdicts."""
    m, g = sim4
    K = g.K if gain == "table2" else aggressive
    b = DelayRanges(DelayBounds(4, h2o), DelayBounds(3, h2i))
    drawn = []
    loop = simulate_loop(m, K, g.L, b, [m] * 4, n_steps=600, seed=3, delays_out=drawn)
    fast = simulate(m.A, m.B, K, g.L, b, [(m.A, m.B)] * 4, n_steps=600, delays=tuple(drawn))
    assert np.array_equal(fast.diverged, loop.diverged)
    if any_diverged is not None:
        assert loop.diverged.any() == any_diverged
    ok = ~loop.diverged
    assert np.allclose(fast.mean_abs_y_L[ok], loop.mean_abs_y_L[ok], rtol=1e-6, atol=1e-9)
    assert np.allclose(fast.final_norm[ok], loop.final_norm[ok], rtol=1e-5, atol=1e-9)


def test_simulator_sees_the_literal_law_diverge(sim4):
    m, g = sim4
    plants = [(np.array(m.A), np.array(m.B))] * 4
    s = simulate(
        m.A,
        m.B,
        g.K,
        g.L,
        DelayRanges(DelayBounds(4, 7), DelayBounds(3, 5)),
        plants,
        n_steps=300,
        law="literal",
    )
    assert s.diverged_fraction == 1.0


def test_delay_ranges_hold_the_controllers_bounds():
    r = DelayRanges(DelayBounds(4, 7), DelayBounds(np.int64(3), np.int64(5)))
    assert (r.output, r.input) == (DelayBounds(4, 7), DelayBounds(3, 5))
    assert list(r.output.delays) == [4, 5, 6, 7] and r.tau == 2
    assert type(r.input.high) is int  # JSON-ready, as certificate.json writes it
    assert r.describe() == "d^O in [4, 7], d^I in [3, 5]"


def test_bad_input_errors(sim4):
    m, g = sim4
    with pytest.raises(ValueError, match="output: must be a DelayBounds"):
        DelayRanges((4, 7), DelayBounds(3, 5))
    with pytest.raises(ValueError, match="input: must be a DelayBounds"):
        DelayRanges(DelayBounds(4, 7), None)
    with pytest.raises(ValueError, match="A: singular"):
        certify(
            np.diag([1.0, 0.0, 1.0, 1.0]),
            m.B,
            g.K,
            g.L,
            DelayRanges(DelayBounds(1, 1), DelayBounds(1, 1)),
        )
    with pytest.raises(ValueError, match="K: must have shape"):
        certify(m.A, m.B, np.ones((1, 3)), g.L, DelayRanges(DelayBounds(1, 1), DelayBounds(1, 1)))
    with pytest.raises(ValueError, match="L: must have shape"):
        certify(m.A, m.B, g.K, np.eye(3), DelayRanges(DelayBounds(1, 1), DelayBounds(1, 1)))


@pytest.mark.parametrize(
    ("argv", "field"),
    [
        (["--output-delay", "7", "4", "--input-delay", "3", "5"], "output-delay"),
        (["--output-delay", "4", "7", "--input-delay", "5", "3"], "input-delay"),
        (
            [
                "--output-delay",
                "4",
                "7",
                "--input-delay",
                "3",
                "5",
                "--gains",
                "paper-field",
                "--states",
                "4",
            ],
            "gains",
        ),
    ],
)
def test_cli_bad_input_exit_2(argv, field, capsys, tmp_path):
    base = ["certify", "--vehicle", "hatchback", "--out", str(tmp_path)]
    if "--gains" not in argv:
        base += ["--gains", "paper-sim"]
    assert main(base + argv) == 2
    assert field in capsys.readouterr().err


def test_cli_certify_writes_json(tmp_path, capsys):
    rc = main(
        [
            "certify",
            "--vehicle",
            "hatchback",
            "--gains",
            "paper-sim",
            "--speed",
            "5",
            "--states",
            "4",
            "--output-delay",
            "4",
            "7",
            "--input-delay",
            "3",
            "3",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    import json

    data = json.loads((tmp_path / "certificate.json").read_text())
    assert data["certified"] is True and 0 < data["beta"] < 1


def _loop_never_diverges(m, gains, bounds, n_seeds=10):
    drawn = []
    res = simulate_loop(m, gains.K, gains.L, bounds, [m] * n_seeds, n_steps=600, delays_out=drawn)
    return not res.diverged.any() and res.final_norm.max() < 0.5


def test_design_is_certified_and_stable_in_simulation(sim4, tmp_path):
    m, _ = sim4
    out = tmp_path / "design"
    args = ["design", "--vehicle", "hatchback", "--gains", "paper-sim", "--speed", "5"]
    rc = main([*args, "--output-delay", "1", "3", "--input-delay", "1", "2", "--out", str(out)])
    assert rc == 0
    gains = load_gains(out / "gains.toml")
    b = DelayRanges(DelayBounds(1, 3), DelayBounds(1, 2))
    assert certify(m.A, m.B, gains.K, gains.L, b, None).certified
    assert _loop_never_diverges(m, gains, b)


def test_design_largest_range_is_certified_and_stable(sim4, tmp_path, capsys):
    m, g = sim4
    out = tmp_path / "range"
    args = ["design", "--vehicle", "hatchback", "--gains", "paper-sim", "--speed", "5"]
    rc = main(
        [
            *args,
            "--output-delay",
            "1",
            "2",
            "--input-delay",
            "1",
            "2",
            "--objective",
            "range",
            "--h2-max",
            "8",
            "--iterations",
            "10",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    import json

    rec = json.loads((out / "certificate.json").read_text())
    h2 = rec["problem"]["input_delay"][1]
    tried = {t["h2"]: t["certified"] for t in rec["range_tried"]}
    assert tried[h2] and h2 > 2  # wider than asked for, and every larger candidate tried failed
    assert all(not ok for h, ok in tried.items() if h > h2)
    gains = load_gains(out / "gains.toml")
    # certify (the command) agrees with the design on the widened range
    assert (
        main(
            [
                "certify",
                "--vehicle",
                "hatchback",
                "--speed",
                "5",
                "--gains",
                str(out / "gains.toml"),
                "--output-delay",
                "1",
                "2",
                "--input-delay",
                "1",
                str(h2),
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    assert "CERTIFIED: decay" in capsys.readouterr().out
    # stable in the testbed's loop, on the scenario's delays and on the widened range
    assert _loop_never_diverges(m, gains, DelayRanges(DelayBounds(1, 2), DelayBounds(1, 2)))
    assert _loop_never_diverges(m, gains, DelayRanges(DelayBounds(1, 2), DelayBounds(1, h2)))
    # the Table 2 gains are not certified on that range: the design earned it
    assert not certify(
        m.A, m.B, g.K, g.L, DelayRanges(DelayBounds(1, 2), DelayBounds(1, h2)), None
    ).certified


def test_design_range_bad_input_exit_2(capsys, tmp_path):
    base = ["design", "--vehicle", "hatchback", "--gains", "paper-sim", "--out", str(tmp_path)]
    base += ["--output-delay", "1", "2", "--input-delay", "1", "3", "--objective", "range"]
    assert main(base) == 2
    assert "h2-max" in capsys.readouterr().err
    assert main([*base, "--h2-max", "2"]) == 2
    assert "--h2-max" in capsys.readouterr().err


def test_certify_lqr_option_bad_count_exit_2(capsys, tmp_path):
    argv = ["certify", "paper-sim", "--lqr", "0", "1", "--out", str(tmp_path)]
    assert main(argv) == 2
    assert "lqr" in capsys.readouterr().err


def _band(model_name, speed, n, band):
    from testbed.cli.certify import stiffness_directions

    p = load_vehicle(model_name).lateral
    return Uncertainty.from_directions(*stiffness_directions(p, 0.05, speed, n), band)


def test_a_channel_with_no_effect_is_not_reported_infeasible_alone(sim4):
    # With ±5 % stiffness, channel 1 alone has no effect (it enters only y_Δ): it must not be
    # called infeasible. It was, while the dead memory x(k-1) = S ζ − Υ u(k-1) + … (A^{-h}
    # terms) stayed in the restricted problem.
    m, g = sim4
    unc = _band("hatchback", 5.0, 4, 0.05)
    bounds = DelayRanges(DelayBounds(4, 7), DelayBounds(3, 5))
    ic = interconnection(m.A, m.B, g.K, g.L, bounds, unc, 6)
    (sub,) = drop_unread_states([restrict(ic, {"1"})])
    assert ic.A_bar.shape[0] - sub.A_bar.shape[0] == 4  # exactly x(k-1) is dropped
    c = certify(m.A, m.B, g.K, g.L, bounds, unc)
    alone = c.reason.split("alone infeasible:")[1].strip(" )").split(", ")
    assert not c.certified
    assert set(alone) == {"delta", "d_tilde", "p", "7"}


def test_the_zeta_coordinates_certify_what_the_papers_z_coordinates_cannot(field3):
    # Z = S ζ is a change of state coordinates: Lemma 1 is feasible in both or in neither in
    # exact arithmetic. In float64 the paper's Z (cond(S) ≈ 7e6 for the CS55 at h^I ∈ [4, 5])
    # loses a certificate that the ζ form, whose blocks carry no A^{-h}, finds.
    from controllers.stability.lemma1 import _LmiProblem
    from controllers.stability.theorem1 import Interconnection

    m, g = field3
    bounds = DelayRanges(DelayBounds(6, 7), DelayBounds(4, 5))
    assert certify(m.A, m.B, g.K, g.L, bounds, None).certified
    S = predictor_scaling(m.A, bounds.input)
    z_form = []
    for d in (6, 7):
        ic = interconnection(m.A, m.B, g.K, g.L, bounds, Uncertainty.none(3), d)
        T = np.eye(ic.A_bar.shape[0])
        T[:3, :3] = S
        Ti = np.linalg.inv(T)
        z_form.append(
            Interconnection(
                d, T @ ic.A_bar @ Ti, T @ ic.B_bar, ic.C_bar @ Ti, ic.D_bar, ic.channels, ic.mu
            )
        )
    sol = _LmiProblem(z_form, "identity", 1e-7).solve(1.0)
    assert sol is None or recheck(z_form, sol[0], 1.0, None) >= 0


@pytest.mark.parametrize(("h2o", "h2i"), [(7, 5), (10, 9), (7, 32)])
def test_fast_simulator_matches_the_loop_in_the_state_formulation(sim4, aggressive, h2o, h2i):
    m, g = sim4
    K = aggressive if h2i == 9 else g.K
    b = DelayRanges(DelayBounds(4, h2o), DelayBounds(3, h2i))
    drawn = []
    loop = simulate_loop(m, K, g.L, b, [m] * 4, 600, 3, delays_out=drawn, formulation="state")
    fast = simulate(
        m.A, m.B, K, g.L, b, [(m.A, m.B)] * 4, 600, delays=tuple(drawn), formulation="state"
    )
    assert np.array_equal(fast.diverged, loop.diverged)
    ok = ~loop.diverged
    assert np.allclose(fast.mean_abs_y_L[ok], loop.mean_abs_y_L[ok], rtol=1e-6, atol=1e-9)
    assert np.allclose(fast.final_norm[ok], loop.final_norm[ok], rtol=1e-5, atol=1e-9)


def test_table2_at_h2i_32_diverges_only_in_the_papers_arithmetic(sim4):
    # d^I ∈ [3, 32]: S = (A^-3 + A^-32)/2 carries 0.289^-32 ≈ 2e17 from the fast mode.
    m, g = sim4
    b, plants = DelayRanges(DelayBounds(4, 7), DelayBounds(3, 32)), [(m.A, m.B)] * 4
    with np.errstate(all="ignore"):
        paper = simulate(m.A, m.B, g.K, g.L, b, plants, n_steps=600, seed=1, formulation="paper")
    state = simulate(m.A, m.B, g.K, g.L, b, plants, n_steps=600, seed=1, formulation="state")
    assert paper.diverged.all() and not state.diverged.any()
