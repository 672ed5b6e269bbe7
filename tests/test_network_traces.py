"""Delay traces: loading, replay, statistics, fits, and the ``testbed network`` command."""

import math

import numpy as np
import pytest
from scipy import stats

from testbed.cli import main
from testbed.errors import BadInput
from testbed.network import delays as dm
from testbed.network.channel import Channel, ChannelConfig
from testbed.network.stats import fit_delays, summarize
from testbed.network.trace import Trace, TraceReplay, load_trace

DT = 0.05


def _write(path, text):
    path.write_text(text)
    return path


def test_replay_every_packet_arrives_at_send_plus_delay_and_lost_ones_never(tmp_path):
    rng = np.random.default_rng(3)
    n = 600
    delay = rng.gamma(2.0, 0.03, n) + 0.02
    delay[rng.random(n) < 0.1] = np.nan
    lines = ["send_time,delay"] + [
        f"{k * DT:.3f},{'' if math.isnan(d) else repr(float(d))}" for k, d in enumerate(delay)
    ]
    f = _write(tmp_path / "t.csv", "\n".join(lines) + "\n")
    replay = TraceReplay(load_trace(f), loop=False)
    ch = Channel(ChannelConfig(replay), n, np.random.default_rng(0), dt=DT)
    for k in range(n):
        ch.send(k, 0.0)
        ch.deliver(k)
    log = ch.log()
    lost = np.isnan(delay)
    np.testing.assert_array_equal(log.lost, lost)
    np.testing.assert_array_equal(log.arrival_time[~lost], np.arange(n)[~lost] * DT + delay[~lost])
    assert np.isnan(log.arrival_time[lost]).all() and not log.used[lost].any()
    # Used at the first tick at or after the arrival.
    used = log[log.used]
    np.testing.assert_array_equal(used.arrival_step, np.ceil(used.arrival_time / DT - 1e-6))


def test_receive_time_offset_and_loop(tmp_path):
    f = _write(
        tmp_path / "r.csv", "send_time,receive_time\n10.0,10.1\n10.5,10.7\n11.0,\n11.5,11.8\n"
    )
    tr = load_trace(f)
    np.testing.assert_allclose(tr.delay[[0, 1, 3]], [0.1, 0.2, 0.3])
    assert np.isnan(tr.delay[2])
    looped = TraceReplay(tr, offset=0.5, loop=True)  # period = 1.5 s span + 0.5 s gap = 2 s
    got = looped.delays_at(np.array([0.0, 0.5, 1.0, 1.5, 2.0]))
    np.testing.assert_allclose(got, [0.2, np.nan, 0.3, 0.1, 0.2])
    with pytest.raises(BadInput, match="covers 2 s"):
        TraceReplay(tr, offset=0.5, loop=False).check_covers(2.0, "network.uplink.delay")


@pytest.mark.parametrize(
    ("text", "expect"),
    [
        ("send_time,delay\n0,0.1\n0.1,-0.2\n", "row 2, column delay: must be >= 0"),
        ("send_time,delay\n0,0.1\n0.2,0.1\n0.1,0.1\n", "row 3, column send_time: decreases"),
        ("send_time,delay\n0,0.1\nnan,0.1\n", "row 2, column send_time: must be a finite"),
        ("send_time,delay\n0,0.1\n,0.1\n", "row 2, column send_time: must be a finite"),
        ("time,delay\n0,0.1\n", "missing column 'send_time'"),
        ("send_time,latency\n0,0.1\n", "missing column 'delay'"),
        ("send_time,delay\n", "no rows"),
        ("", "empty"),
        ("send_time,delay\n0,abc\n", "row 1, column delay: not a number"),
        ("send_time,receive_time\n0,0.1\n1,0.5\n", "row 2, column receive_time: before send_time"),
    ],
)
def test_bad_traces_name_the_row_and_column(tmp_path, text, expect):
    f = _write(tmp_path / "bad.csv", text)
    with pytest.raises(BadInput, match=expect):
        load_trace(f)


def test_bad_trace_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys):
    f = _write(tmp_path / "bad.csv", "send_time,delay\n0,0.1\n0.2,0.1\n0.1,0.1\n")
    out = tmp_path / "out"
    for argv in (["network", "stats", str(f)], ["network", "fit", str(f)]):
        assert main([*argv, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "row 3, column send_time" in err
        assert not out.exists()


def test_stats_match_numpy():
    rng = np.random.default_rng(0)
    d = rng.gamma(2.0, 0.01, 10_000) + 0.03
    d[[5, 6, 7, 100]] = np.nan
    s = summarize(d)
    r = d[~np.isnan(d)]
    assert s["loss_rate"] == pytest.approx(4 / 10_000)
    assert s["mean_loss_burst"] == pytest.approx(2.0)
    assert s["p99"] == pytest.approx(np.percentile(r, 99)) and s["max"] == r.max()
    assert s["lag1"] == pytest.approx(np.corrcoef(r[:-1], r[1:])[0, 1], abs=1e-3)


@pytest.mark.parametrize(
    ("model", "kind"),
    [
        (dm.Gamma(2.0, 0.02, 0.03), "gamma"),
        (dm.LogNormal(-3.5, 0.6, 0.02), "lognormal"),
        (dm.ShiftedPareto(3.0, 0.05, 0.04), "pareto"),
        (dm.TruncatedNormal(0.2, 0.02), "normal"),
    ],
)
def test_fit_ranks_the_generating_model_first(model, kind):
    x = model.sample(np.random.default_rng(1), 20_000)
    fits = fit_delays(x)
    assert fits[0].kind == kind
    best = fits[0].model.scipy()
    assert stats.kstest(x, best.cdf).pvalue > 0.01


def test_network_stats_and_fit_commands_write_their_files(tmp_path, capsys):
    rng = np.random.default_rng(2)
    d = rng.gamma(2.0, 0.02, 3000) + 0.03
    lines = ["send_time,delay"] + [f"{k * DT:.3f},{v:.6f}" for k, v in enumerate(d)]
    f = _write(tmp_path / "g.csv", "\n".join(lines) + "\n")
    assert main(["network", "stats", str(f), "--out", str(tmp_path / "s")]) == 0
    out = capsys.readouterr().out
    assert "p99" in out and "lag1" in out and str(tmp_path / "s") in out
    assert (tmp_path / "s" / "stats.csv").is_file() and (tmp_path / "s" / "trace.png").is_file()
    assert main(["network", "fit", str(f), "--out", str(tmp_path / "f")]) == 0
    snippet = (tmp_path / "f" / "fit.toml").read_text()
    import tomllib

    from testbed.network.spec import channel_from_dict

    table = tomllib.loads(snippet)["network"]["uplink"]
    assert table["delay"]["kind"] == "gamma"
    config = channel_from_dict(table, "network.uplink", DT)
    assert isinstance(config.delay, dm.Gamma)
    assert config.delay.shape == pytest.approx(2.0, rel=0.15)


def test_network_stats_of_a_scenario(tmp_path, capsys):
    assert (
        main(
            [
                "network",
                "stats",
                "paper-sim-loss",
                "--packets",
                "5000",
                "--out",
                str(tmp_path / "s"),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "uplink" in out and "downlink" in out
    import pandas as pd

    t = pd.read_csv(tmp_path / "s" / "stats.csv", index_col=0)
    assert t.loc["loss_rate", "uplink"] == pytest.approx(0.1, abs=0.015)
    assert t.loc["max", "uplink"] == pytest.approx(0.35) and t.loc[
        "min", "downlink"
    ] == pytest.approx(0.15)


def test_trace_class_refuses_decreasing_times_in_code():
    with pytest.raises(BadInput, match="decreases"):
        Trace(np.array([0.0, 1.0, 0.5]), np.array([0.1, 0.1, 0.1]))


def test_envelope_holds_every_packet_and_counts_the_losses():
    from testbed.network.stats import _envelope

    rng = np.random.default_rng(4)
    n = 10_007
    d = rng.gamma(2.0, 0.02, n)
    d[rng.random(n) < 0.05] = np.nan
    d[1000:1100] = np.nan  # whole columns lost
    t = np.arange(n) * DT
    per, env = _envelope(t, d, 1200)
    assert per == 9 and env["min"].size == -(-n // per)
    col = np.arange(n) // per
    ok = ~np.isnan(d)
    assert np.all(d[ok] >= env["min"][col[ok]]) and np.all(d[ok] <= env["max"][col[ok]])
    assert np.nanmin(env["min"]) == np.nanmin(d) and np.nanmax(env["max"]) == np.nanmax(d)
    lost = np.bincount(col, weights=~ok) / np.bincount(col)
    np.testing.assert_allclose(env["lost"], lost)
    inside = np.isfinite(env["median"])
    medians = [np.nanmedian(d[col == c]) for c in np.flatnonzero(inside)]
    np.testing.assert_allclose(env["median"][inside], medians)
    assert np.isnan(env["median"][~inside]).all() and (env["lost"][~inside] == 1).all()


@pytest.mark.parametrize(
    "delay",
    [
        np.full(50, np.nan),  # everything lost
        np.array([0.05]),
        np.full(200, 0.04),  # constant: no autocorrelation
        np.tile([0.2, 0.25, 0.3, np.nan], 500),  # whole control steps, losses
    ],
)
def test_plot_draws_degenerate_sequences(tmp_path, delay):
    from testbed.network.stats import plot

    plot(np.arange(delay.size) * DT, delay, "edge", tmp_path / "p.png")
    assert (tmp_path / "p.png").stat().st_size > 10_000
