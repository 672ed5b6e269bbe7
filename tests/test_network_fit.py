"""``testbed network fit`` and the trace reader, as a user meets them.

The shipped synthetic cellular trace is fitted once (about 2 s): the printed model's quantiles
against the trace's (or the warning), and the printed table pasted into a scenario in place of
its own ``[network.uplink]``, loaded and run. Then the trace files a spreadsheet or a mistake
produces (a trailing comma, a stray field, a constant, delays of 1e300 s, five rows), each
through the command: exit code, message, what is left on disk.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from testbed.cli import main
from testbed.config.io import SCENARIOS_DIR
from testbed.errors import BadInput
from testbed.network import delays as dm
from testbed.network.spec import channel_from_dict, delay_from_dict
from testbed.network.stats import Fit, fit_delays, fit_snippet
from testbed.network.synthetic import CELLULAR_TRACE
from testbed.network.trace import load_trace

DT = 0.05


@pytest.fixture(scope="module")
def cellular_fit(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, str]:
    """(stdout, fit.toml) of ``network fit`` on the shipped trace for linear-sim's uplink."""
    out = tmp_path_factory.mktemp("fit") / "f"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["network", "fit", str(CELLULAR_TRACE), "--scenario", "linear-sim",
                     "--out", str(out)])  # fmt: skip
    assert code == 0
    return buf.getvalue(), (out / "fit.toml").read_text()


def test_cellular_fit_tries_mixtures_and_regimes_and_prints_quantiles_beside_the_trace(
    cellular_fit,
):
    stdout, toml = cellular_fit
    assert toml in stdout
    rows = [line for line in stdout.splitlines() if re.match(r"#   \S", line)]
    labels = [re.split(r"\s{2,}", r[4:])[0] for r in rows]
    assert labels[0] == "model" and labels[1] == "trace"
    assert any(lb.startswith("markov") for lb in labels)
    assert any("mixture" in lb for lb in labels)
    assert not any("empirical" in lb for lb in labels)
    # The trace's row holds its own p50 / p95 / p99 [ms], computed here independently.
    d = load_trace(CELLULAR_TRACE).received
    p50, p95, p99 = np.percentile(d, [50, 95, 99]) * 1e3
    assert f"{p50:.1f}  " in rows[1] and f"{p95:.1f}" in rows[1] and f"{p99:.1f}" in rows[1]
    assert "REPLACES the scenario's whole [network.uplink] table" in toml


def _ranking(stdout: str) -> dict[str, list[str]]:
    """The printed ranking: {label: [k, AIC, KS, p50, p95, p99, lag1]} (the trace's row too)."""
    lines = [line for line in stdout.splitlines() if re.match(r"#   \S", line)]
    rows = [re.split(r"\s{2,}", line[4:].strip()) for line in lines]
    return {r[0]: r[1:] for r in rows[1:]}


def test_cellular_fit_lag1_ks_and_quantiles_are_those_of_the_trace_and_printed_model(cellular_fit):
    stdout, toml = cellular_fit
    rank = _ranking(stdout)
    d = load_trace(CELLULAR_TRACE).received
    # The trace's lag-1 autocorrelation of its received delays in send order.
    assert float(rank["trace"][-1]) == pytest.approx(np.corrcoef(d[:-1], d[1:])[0, 1], abs=1e-3)
    # The best row (first after the trace's) says what the printed table's model is.
    model = delay_from_dict(tomllib.loads(toml)["network"]["uplink"]["delay"], "d", DT)
    assert isinstance(model, dm.AR1)  # the trace is correlated (lag-1 0.71)
    label = list(rank)[1]
    _k, _aic, ks, p50, p95, p99, lag1 = rank[label]
    want_ks = stats.kstest(d, model.marginal.scipy().cdf).statistic
    assert float(ks) == pytest.approx(want_ks, abs=1e-4)
    q = model.marginal.ppf(np.array([0.5, 0.95, 0.99])) * 1e3
    np.testing.assert_allclose([float(p50), float(p95), float(p99)], q, atol=0.05)
    draw = model.delays(np.random.default_rng(11), 200_000)
    assert float(lag1) == pytest.approx(np.corrcoef(draw[:-1], draw[1:])[0, 1], abs=0.01)
    # The ranking is by AIC, smallest first.
    aics = [float(r[1]) for r in list(rank.values())[1:]]
    assert aics == sorted(aics)


def test_cellular_fit_told_bounds_are_the_printed_models_floor_and_p99(cellular_fit):
    _, toml = cellular_fit
    model = delay_from_dict(tomllib.loads(toml)["network"]["uplink"]["delay"], "d", DT)
    told = re.search(r"set output_bounds = \[(\d+), (\d+)\]", toml)
    h1, h2 = int(told[1]), int(told[2])
    assert h1 == int(np.ceil(model.marginal.ppf(np.array([0.0]))[0] / DT))
    p99 = float(model.marginal.ppf(np.array([0.99]))[0])
    assert h2 == int(np.ceil(p99 / DT))
    d = load_trace(CELLULAR_TRACE).received
    over = np.mean(np.ceil(d / DT - 1e-9) > h2) * 100
    assert f"the model's p99 ({p99 * 1e3:.1f} ms) / T_c" in toml
    assert f"exceed h2 on {over:.2f} % of its received packets" in toml


def test_downlink_fit_with_another_quantile_replaces_the_downlink_and_tells_input_bounds(
    tmp_path, capsys
):
    out = tmp_path / "f"
    argv = ["network", "fit", str(CELLULAR_TRACE), "--direction", "downlink",
            "--scenario", "linear-sim", "--told-quantile", "0.95", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    text = (out / "fit.toml").read_text()
    assert "REPLACES the scenario's whole [network.downlink] table" in text
    table = tomllib.loads(text)["network"]
    assert list(table) == ["downlink"] and table["downlink"]["rule"] == "delay-line"
    model = delay_from_dict(table["downlink"]["delay"], "d", DT)
    p95 = float(model.marginal.ppf(np.array([0.95]))[0])
    assert f"set input_bounds = [1, {int(np.ceil(p95 / DT))}]" in text
    assert "output_bounds" not in text and f"the model's p95 ({p95 * 1e3:.1f} ms)" in text


def test_cellular_fit_printed_model_meets_the_trace_quantiles_or_warns(cellular_fit):
    _, toml = cellular_fit
    table = tomllib.loads(toml)["network"]["uplink"]
    model = delay_from_dict(table["delay"], "network.uplink.delay", DT)
    # The printed model's quantiles from its own draws, not from what the command says.
    draw = model.delays(np.random.default_rng(7), 400_000)
    got = np.percentile(draw, [50, 95, 99])
    want = np.percentile(load_trace(CELLULAR_TRACE).received, [50, 95, 99])
    within = np.all(np.abs(got - want) <= 0.2 * want)
    assert within or "# warning: the best model's p99" in toml, (got, want)
    assert within  # on this trace the best model does meet them (mixture of gammas, AR(1))


def test_cellular_fit_pasted_in_place_of_the_uplink_table_loads_and_runs(cellular_fit, tmp_path):
    _, toml = cellular_fit
    text = (SCENARIOS_DIR / "linear-sim.toml").read_text()
    start, end = text.index("[network.uplink]"), text.index("[network.downlink]")
    scenario = text[:start] + toml + "\n" + text[end:]
    # The told bounds the fit suggests, in place of the scenario's own.
    told = re.search(r"set output_bounds = \[(\d+), (\d+)\]", toml)
    assert told, toml
    scenario = scenario.replace("output_bounds = [4, 7]", f"output_bounds = [{told[1]}, {told[2]}]")
    path = tmp_path / "fitted.toml"
    path.write_text(scenario)
    # linear-sim's own rule is kept (--scenario): the table replaces, it does not reset.
    own = tomllib.loads(text)["network"]["uplink"]
    assert tomllib.loads(toml)["network"]["uplink"]["rule"] == own["rule"] == "delay-line"
    out = tmp_path / "run"
    argv = ["run", str(path), "-c", "proposed", "--duration", "2", "--out", str(out)]
    assert main([*argv, "--no-rerun"]) == 0
    resolved = tomllib.loads((out / "scenario.toml").read_text())
    assert resolved["network"]["uplink"]["delay"]["kind"] == table_kind(toml)
    # Appended instead of replacing, the same text is the TOML error the docs warn about.
    path.write_text(text + "\n" + toml)
    with pytest.raises(tomllib.TOMLDecodeError):
        tomllib.loads(path.read_text())


def table_kind(toml: str) -> str:
    return tomllib.loads(toml)["network"]["uplink"]["delay"]["kind"]


def test_fit_recovers_a_markov_modulated_model():
    good, bad = dm.LogNormal(-4.0, 0.4, 0.02), dm.LogNormal(-2.0, 0.3, 0.02)
    x = dm.MarkovModulated(good, bad, p=0.01, r=0.1).delays(np.random.default_rng(5), 20_000)
    fits = fit_delays(x)
    # A regime-switching trace is ranked as one: both Markov candidates ahead of every
    # i.i.d. / AR(1) model, and the best recovers the switching rates and the two states' levels.
    # (The shared floor comes from the single-distribution profile, a few ms above the true
    # 20 ms, so gamma states may beat lognormal ones on lognormal data; the levels still agree.)
    assert [f.kind for f in fits[:2]] == ["markov", "markov"], [f.label for f in fits]
    m = fits[0].model
    assert m.p == pytest.approx(0.01, rel=0.3) and m.r == pytest.approx(0.1, rel=0.3)
    for got, want in ((m.good, good), (m.bad, bad)):
        q = np.array([0.5, 0.9])
        np.testing.assert_allclose(got.ppf(q), want.ppf(q), rtol=0.08)


def test_warning_when_the_best_model_misses_the_p99_by_more_than_20_percent():
    x = dm.Gamma(2.0, 0.02, 0.03).sample(np.random.default_rng(1), 2000)
    p99 = float(np.percentile(x, 99))
    model = dm.Gamma(2.0, 0.02, 0.03)

    def fit(q99: float) -> Fit:
        return Fit(model, 0.0, 1.0, 0.01, 3, (0.06, 0.1, q99), 0.0)

    assert "warning" not in fit_snippet(x, "t.csv", [fit(p99 * 1.19)])
    text = fit_snippet(x, "t.csv", [fit(p99 * 0.7), fit(p99 * 1.01)])
    assert "# warning: the best model's p99" in text and "by -30 %" in text
    assert "its tail is lighter than measured" in text
    assert f"closest in p99: gamma ({p99 * 1.01e3:.1f} ms)" in text
    text = fit_snippet(x, "t.csv", [fit(p99 * 1.21)])
    assert "by +21 %" in text and "its tail is heavier than measured" in text


def test_mixture_delay_model_reads_draws_and_refuses_bad_weights():
    table = {
        "kind": "mixture",
        "weights": [0.8, 0.2],
        "components": [
            {"kind": "gamma", "shape": 2.0, "scale": 0.01, "loc": 0.02},
            {"kind": "lognormal", "mu": -2.0, "sigma": 0.3, "loc": 0.02},
        ],
    }
    m = delay_from_dict(table, "network.uplink.delay", DT)
    assert isinstance(m, dm.Mixture) and m.to_dict()["weights"] == [0.8, 0.2]
    x = m.sample(np.random.default_rng(0), 50_000)
    assert stats.kstest(x, m.scipy().cdf).pvalue > 0.01
    u = np.array([0.01, 0.5, 0.99])
    np.testing.assert_allclose(m.scipy().cdf(m.ppf(u)), u, atol=1e-9)
    # As an AR(1) marginal (what network fit prints).
    ar = delay_from_dict({"kind": "ar1", "rho": 0.8, "marginal": table}, "d", DT)
    assert stats.kstest(ar.delays(np.random.default_rng(1), 20_000), m.scipy().cdf).statistic < 0.05
    for bad, named in (
        ({**table, "weights": [0.8, 0.3]}, "network.uplink.delay.weights: must sum to 1"),
        ({**table, "weights": [1.0]}, "network.uplink.delay.weights: a list of 2"),
        ({**table, "weights": [1.2, -0.2]}, "network.uplink.delay.weights[1]: must be > 0"),
        ({**table, "components": [4, 5]}, "components[0]: must be a distribution in seconds"),
    ):
        with pytest.raises(BadInput, match=re.escape(named)):
            delay_from_dict(bad, "network.uplink.delay", DT)


# --- the trace files users bring (issue rows 2, 7, 8, 11) --------------------------------------


def _trace(path: Path, delays: list[str], trailing: str = "") -> Path:
    rows = [f"send_time,delay{trailing}"] + [
        f"{k * DT:.2f},{d}{trailing}" for k, d in enumerate(delays)
    ]
    path.write_text("\n".join(rows) + "\n")
    return path


def _refused(argv: list[str], capsys, *named: str) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    for n in named:
        assert n in err, err
    return err


def test_trailing_comma_on_every_row_is_read_as_written(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    delays = [f"{0.03 + 0.001 * (k % 7):.3f}" if k % 9 else "" for k in range(40)]
    plain = _trace(tmp_path / "plain.csv", delays)
    export = _trace(tmp_path / "export.csv", delays, trailing=",")
    assert export.read_text().splitlines()[1].endswith(",")
    a, b = load_trace(plain), load_trace(export)
    np.testing.assert_array_equal(a.send_time, b.send_time)
    np.testing.assert_array_equal(a.delay, b.delay)  # not shifted: send_time is not the index
    assert main(["network", "stats", str(export), "--out", "s"]) == 0
    assert "0.0000" not in capsys.readouterr().out.split("loss_rate")[1].split("\n")[0]
    table = (tmp_path / "s" / "stats.csv").read_text()
    assert "loss_rate,0.1" in table  # 5 of 40 lost, not "100 %"


@pytest.mark.parametrize(
    ("rows", "named"),
    [
        (
            ["0.00,0.05,7", "0.05,0.05", "0.10,0.05"],
            "row 1 (line 2) has 3 fields, the header has 2",
        ),
        (["0.00,0.05", "0.05,0.05,", "0.10,0.05"], "row 2 (line 3) has 3 fields"),
        (["0.00,0.05,", "0.05,0.05", "0.10,0.05,"], "row 2 (line 3) has 2 fields where the rows"),
        (["0.00,0.05", "0.05", "0.10,0.05"], "row 2 (line 3) has 1 field,"),
    ],
)
def test_any_other_ragged_row_is_refused_naming_the_file_and_row(tmp_path, capsys, rows, named):
    f = tmp_path / "ragged.csv"
    f.write_text("send_time,delay\n" + "\n".join(rows) + "\n")
    for action in ("stats", "fit"):
        out = tmp_path / "out"
        err = _refused(["network", action, str(f), "--out", str(out)], capsys, str(f), named)
        assert "allowed: every row with the header's fields" in err
        assert not out.exists()


@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("value", ["0.05", "0"])
def test_constant_trace_fits_a_constant_and_logs_nothing(tmp_path, monkeypatch, capsys, value):
    monkeypatch.chdir(tmp_path)
    f = _trace(tmp_path / "const.csv", [value] * 12)
    argv = ["network", "fit", str(f), "--control-period", "0.05", "--out", "o"]
    assert main(argv) == 0
    text = (tmp_path / "o" / "fit.toml").read_text()
    delay = tomllib.loads(text)["network"]["uplink"]["delay"]
    assert delay == {"kind": "constant", "unit": "s", "value": float(value)}
    steps = round(float(value) / 0.05)
    assert f"set output_bounds = [{steps}, {steps}]" in text
    assert sorted(p.name for p in tmp_path.iterdir()) == ["const.csv", "o"]  # no runs/errors
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["fit.toml"]
    assert "Traceback" not in capsys.readouterr().err


@pytest.mark.parametrize("action", ["stats", "fit"])
def test_huge_delays_are_refused_naming_the_row_and_nothing_is_left(
    tmp_path, monkeypatch, capsys, action
):
    monkeypatch.chdir(tmp_path)
    f = _trace(tmp_path / "huge.csv", ["0.05", "0.06", "1e300"] + ["0.05"] * 10)
    out = tmp_path / "out"
    _refused(["network", action, str(f), "--out", str(out)], capsys, str(f), "row 3, column delay",
             "above the largest delay a trace may hold, 3600 s")  # fmt: skip
    assert sorted(p.name for p in tmp_path.iterdir()) == ["huge.csv"]  # no out, no runs/errors
    f2 = tmp_path / "recv.csv"
    f2.write_text("send_time,receive_time\n" + "".join(f"{k},{k + 0.1}\n" for k in range(12))
                  + "12,1e300\n")  # fmt: skip
    _refused(["network", action, str(f2), "--out", str(out)], capsys, "row 13, column receive_time")
    assert not out.exists()
    # The documented maximum itself is a delay a trace may hold.
    _trace(f, ["0.05", "0.06", "3600"] + ["0.05"] * 10)
    assert main(["network", action, str(f), "--out", str(out)]) == 0


def test_fit_on_five_rows_names_the_file_and_what_is_allowed(tmp_path, capsys):
    f = _trace(tmp_path / "five.csv", ["0.05", "0.06", "0.07", "0.05", "0.06"])
    out = tmp_path / "out"
    named = (f"{f}: a fit needs at least 10 received delays, got 5", "allowed: a trace with 10")
    _refused(["network", "fit", str(f), "--out", str(out)], capsys, *named)
    assert not out.exists()


def test_fit_options_are_checked_before_any_work(tmp_path, capsys):
    f = _trace(tmp_path / "t.csv", ["0.05"] * 12)
    _refused(["network", "fit", str(f), "--control-period", "0"], capsys, "--control-period")
    _refused(["network", "fit", str(f), "--told-quantile", "1"], capsys, "--told-quantile")
    assert main(["network", "fit", str(f), "--control-period", "0.05", "--scenario", "x"]) == 2
    assert "not allowed with argument" in capsys.readouterr().err


def test_fit_keeps_a_channel_config_loadable_for_every_candidate():
    x = dm.Gamma(2.0, 0.01, 0.02).sample(np.random.default_rng(3), 3000)
    for f in fit_delays(x):
        channel_from_dict({"delay": f.model.to_dict()}, "network.uplink", DT)


def test_a_trace_ending_in_loss_is_no_channel_that_loses_every_packet(tmp_path, capsys):
    # Twelve arrivals, then the link drops for good: no burst is seen to end (r would be 0, a
    # model that loses everything after its first loss, which the scenario then refuses).
    f = _trace(tmp_path / "drop.csv", [f"{0.04 + 0.002 * k:.3f}" for k in range(12)] + [""] * 1000)
    out = tmp_path / "o"
    assert main(["network", "fit", str(f), "--control-period", "0.05", "--out", str(out)]) == 0
    text = (out / "fit.toml").read_text()
    table = tomllib.loads(text)["network"]["uplink"]
    assert table["loss"] == 0.0
    assert "only losses are its last 1000 packets" in text
    channel_from_dict(table, "network.uplink", DT)
    capsys.readouterr()
    # Losses that do end are still fitted as bursts: runs of 4 every 20 packets, the last run
    # (7, the trace's end) censored: r = 9 ended runs / 42 lost packets followed by another.
    g = _trace(tmp_path / "bursts.csv", (["0.05"] * 16 + [""] * 4) * 10 + [""] * 3)
    assert main(["network", "fit", str(g), "--out", str(tmp_path / "g")]) == 0
    loss = tomllib.loads((tmp_path / "g" / "fit.toml").read_text())["network"]["uplink"]["loss"]
    assert loss["kind"] == "gilbert-elliott" and loss["r"] == pytest.approx(9 / 42, abs=1e-6)
    assert "only losses" not in capsys.readouterr().out


def test_fit_warns_through_the_command_when_the_best_misses_the_p99(tmp_path, capsys):
    # One packet stamped 0 s among twenty of 50 ms: the floor models do not apply, and the best
    # (a truncated normal) puts its p99 far above the trace's.
    f = _trace(tmp_path / "glitch.csv", ["0"] + ["0.05"] * 20)
    assert main(["network", "fit", str(f), "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    p99 = float(np.percentile(load_trace(f).received, 99))
    best = delay_from_dict(
        tomllib.loads(out.split("snippet written")[0])["network"]["uplink"]["delay"], "d", DT
    )
    q99 = float(best.ppf(np.array([0.99]))[0])
    assert abs(q99 - p99) > 0.2 * p99
    miss = round((q99 - p99) / p99 * 100)
    assert f"# warning: the best model's p99 ({q99 * 1e3:.1f} ms) misses the trace's " in out
    assert f"({p99 * 1e3:.1f} ms) by {miss:+d} % (more than 20 %)" in out
    # Without a control period, the unbounded model's table says the scenario must state bounds.
    assert not np.isfinite(best.bounds[1])
    assert "the model is unbounded, so the scenario must state output_bounds" in out
    assert "--control-period T or --scenario NAME suggests them" in out


def test_empirical_draws_from_a_trailing_comma_export_as_written(tmp_path, capsys):
    delays = [f"{0.03 + 0.001 * k:.3f}" for k in range(20)]
    plain = _trace(tmp_path / "plain.csv", delays)
    export = _trace(tmp_path / "export.csv", delays)
    # The header as the user wrote it, every data row with a spreadsheet's trailing comma.
    lines = export.read_text().splitlines()
    export.write_text("\n".join([lines[0]] + [line + "," for line in lines[1:]]) + "\n")
    got = [
        delay_from_dict({"kind": "empirical", "file": str(f)}, "network.uplink.delay", DT)
        for f in (plain, export)
    ]
    np.testing.assert_array_equal(got[1].samples, got[0].samples)
    np.testing.assert_array_equal(got[0].samples, [float(d) for d in delays])
    # In a scenario, a ragged row of its trace is refused before the run, nothing written.
    bad = tmp_path / "bad.csv"
    bad.write_text("send_time,delay\n0.00,0.05,7\n0.05,0.05\n")
    text = (SCENARIOS_DIR / "linear-sim.toml").read_text()
    text = text.replace(
        'delay = { kind = "uniform", low = 4, high = 7 }',
        f'delay = {{ kind = "empirical", file = "{bad}" }}\nloss = 0.0',
    )
    scenario = tmp_path / "s.toml"
    scenario.write_text(text)
    out = tmp_path / "run"
    named = f"{scenario}: network.uplink.delay.file: {bad}: row 1 (line 2) has 3 fields"
    err = _refused(["run", str(scenario), "-c", "proposed", "--out", str(out)], capsys, named)
    assert "allowed:" in err and not out.exists()
