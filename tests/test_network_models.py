"""Delay models in seconds, loss models and channels on the time axis."""

import math
import re

import numpy as np
import pytest
from scipy import stats

from testbed.errors import BadInput
from testbed.network import delays as dm
from testbed.network.channel import Channel, ChannelConfig
from testbed.network.loss import Bernoulli, GilbertElliott, burst_lengths
from testbed.network.spec import channel_from_dict, delay_from_dict

DT = 0.05

# (model, the scipy distribution it must match, a wrong one it must not)
MARGINALS = [
    (dm.Uniform(0.1, 0.3), stats.uniform(0.1, 0.2), stats.uniform(0.1, 0.22)),
    (
        dm.TruncatedNormal(0.05, 0.04),
        stats.truncnorm(-1.25, np.inf, loc=0.05, scale=0.04),
        stats.norm(0.05, 0.04),
    ),
    (
        dm.Gamma(2.0, 0.02, 0.05),
        stats.gamma(2.0, loc=0.05, scale=0.02),
        stats.gamma(2.3, loc=0.05, scale=0.02),
    ),
    (
        dm.LogNormal(-3.0, 0.5, 0.04),
        stats.lognorm(0.5, loc=0.04, scale=math.exp(-3.0)),
        stats.lognorm(0.55, loc=0.04, scale=math.exp(-3.0)),
    ),
    (
        dm.ShiftedPareto(2.5, 0.03, 0.05),
        stats.lomax(2.5, loc=0.05, scale=0.03),
        stats.lomax(2.0, loc=0.05, scale=0.03),
    ),
]


@pytest.mark.parametrize(("model", "right", "wrong"), MARGINALS, ids=lambda m: type(m).__name__)
def test_each_distribution_matches_scipy_and_not_a_wrong_one(model, right, wrong):
    x = model.sample(np.random.default_rng(7), 20_000)
    assert stats.kstest(x, right.cdf).pvalue > 0.01
    assert stats.kstest(x, wrong.cdf).pvalue < 1e-6
    # The model's own scipy object is the same law.
    assert stats.kstest(x, model.scipy().cdf).pvalue > 0.01
    # Inverse-CDF sampling (the AR(1) path) draws the same law as the direct sampler.
    y = model.ppf(np.random.default_rng(8).random(20_000))
    assert stats.kstest(y, right.cdf).pvalue > 0.01


def test_empirical_draws_the_samples_distribution():
    base = stats.gamma(2.0, loc=0.05, scale=0.02).rvs(5000, random_state=1)
    model = dm.Empirical(base)
    x = model.sample(np.random.default_rng(2), 20_000)
    assert stats.ks_2samp(x, base).pvalue > 0.01
    assert stats.ks_2samp(x, base + 0.01).pvalue < 1e-6
    assert set(np.unique(x)) <= set(base)


def test_floor_cap_and_sum():
    clipped = dm.Gamma(2.0, 0.02, 0.0, floor=0.03, cap=0.08)
    x = clipped.delays(np.random.default_rng(0), 10_000)
    assert x.min() == 0.03 and x.max() == 0.08 and clipped.bounds_s() == (0.03, 0.08)
    total = dm.Sum((dm.Constant(0.1), dm.Uniform(0.0, 0.2)))
    y = total.delays(np.random.default_rng(0), 20_000)
    assert stats.kstest(y, stats.uniform(0.1, 0.2).cdf).pvalue > 0.01
    assert total.bounds_s() == (0.1, pytest.approx(0.3))
    # A floor and a cap in steps: exact when whole, in seconds through the control period.
    steps = dm.Uniform(2, 9, unit="steps", floor=3, cap=7)
    assert steps.exact and steps.step_bounds() == (3, 7)
    k = steps.steps(np.random.default_rng(0), 10_000)
    assert k.dtype == np.int64 and k.min() == 3 and k.max() == 7
    assert dm.Gamma(2.0, 1.0, unit="steps", cap=2.5).bounds_s(DT) == (0.0, 2.5 * DT)


@pytest.mark.parametrize("rho", [0.3, 0.8, 0.95])
def test_ar1_lag1_autocorrelation_and_marginal(rho):
    marginal = dm.TruncatedNormal(0.2, 0.03)
    x = dm.AR1(marginal, rho).delays(np.random.default_rng(3), 200_000)
    lag1 = np.corrcoef(x[:-1], x[1:])[0, 1]
    assert abs(lag1 - rho) < 0.02
    # The marginal is kept (KS on a thinned sequence, nearly independent draws).
    step = int(np.ceil(np.log(0.01) / np.log(rho)))
    assert stats.kstest(x[::step], marginal.scipy().cdf).pvalue > 0.01


def test_markov_modulated_time_in_bad_state_and_regimes():
    good, bad = dm.Constant(0.05), dm.Constant(0.4)
    model = dm.MarkovModulated(good, bad, p=0.02, r=0.1)
    x = model.delays(np.random.default_rng(5), 500_000)
    frac_bad = np.mean(x == 0.4)
    assert frac_bad == pytest.approx(0.02 / 0.12, rel=0.05)
    runs = burst_lengths(x == 0.4)
    assert runs.mean() == pytest.approx(1 / 0.1, rel=0.05)


@pytest.mark.parametrize(
    ("p", "r", "h1", "k1"), [(0.05, 0.3, 1.0, 0.0), (0.01, 0.2, 0.7, 0.02), (0.1, 0.5, 0.5, 0.0)]
)
def test_gilbert_elliott_closed_forms_over_a_million_packets(p, r, h1, k1):
    ge = GilbertElliott(p, r, h1, k1)
    lost = ge.draw(np.random.default_rng(11), 1_000_000)
    assert lost.mean() == pytest.approx(ge.loss_rate, rel=0.05)
    assert burst_lengths(lost).mean() == pytest.approx(ge.mean_burst_length, rel=0.05)


def test_gilbert_closed_forms_by_hand_and_netem_defaults():
    # Simple Gilbert (1-h = 1, 1-k = 0): loss rate p/(p+r), bursts 1/r.
    ge = GilbertElliott(0.05, 0.25)
    assert ge.loss_rate == pytest.approx(0.05 / 0.3) and ge.mean_burst_length == pytest.approx(4)
    assert GilbertElliott(0.1).r == pytest.approx(0.9)  # netem's default r = 1 - p
    assert Bernoulli(0.2).mean_burst_length == pytest.approx(1.25)


@pytest.mark.parametrize("bad", [-0.1, 1.5, math.nan])
def test_probabilities_outside_0_1_are_refused(bad):
    with pytest.raises(BadInput, match=r"loss\.p"):
        channel_from_dict({"delay": 1, "loss": {"p": bad}}, "network.uplink", DT)
    with pytest.raises(BadInput, match=r"network\.uplink\.duplicate"):
        channel_from_dict({"delay": 1, "duplicate": bad}, "network.uplink", DT)


@pytest.mark.parametrize(
    ("table", "key"),
    [
        ({"kind": "uniform", "unit": "s", "low": -0.1, "high": 0.2}, "delay.low"),
        ({"kind": "constant", "unit": "s", "value": -1.0}, "delay.value"),
        ({"kind": "gamma", "shape": 2.0, "scale": 0.01, "loc": -0.01}, "delay.loc"),
        ({"kind": "uniform", "low": -1, "high": 3}, "delay.low"),
        ({"kind": "gamma", "shape": 2.0}, "delay.scale"),
        ({"kind": "normal", "mean": 0.1, "std": 0.0}, "delay.std"),
        ({"kind": "gamma", "shape": 1.0, "scale": 0.1, "floor": -1.0}, "delay.floor"),
    ],
)
def test_negative_delays_and_missing_parameters_name_the_key(table, key):
    with pytest.raises(BadInput, match=re.escape(f"network.uplink.{key}")):
        delay_from_dict(table, "network.uplink.delay", DT)


def test_units_steps_and_seconds_and_legacy_integers():
    legacy = delay_from_dict({"kind": "uniform", "low": 4, "high": 7}, "d", DT)
    assert legacy == dm.Uniform(4, 7, unit="steps") and legacy.exact
    assert legacy.step_bounds() == (4, 7) and legacy.bounds_s(DT) == (4 * DT, 7 * DT)
    u = delay_from_dict({"kind": "uniform", "unit": "s", "low": 0.2, "high": 0.35}, "d", DT)
    assert u == dm.Uniform(0.2, 0.35)
    g = delay_from_dict({"kind": "gamma", "unit": "steps", "shape": 2.0, "scale": 1.0}, "d", DT)
    assert g == dm.Gamma(2.0, 1.0, unit="steps") and not g.exact
    # The same law as the gamma in seconds with the scale converted.
    x = g.delays(np.random.default_rng(0), 20_000, DT)
    assert stats.kstest(x, stats.gamma(2.0, scale=DT).cdf).pvalue > 0.01
    mixed = delay_from_dict(
        {
            "kind": "sum",
            "parts": [
                {"kind": "constant", "low": 2},
                {"kind": "gamma", "shape": 2.0, "scale": 0.01},
            ],
        },
        "d",
        DT,
    )
    assert isinstance(mixed, dm.Sum) and mixed.bounds_s(DT)[0] == pytest.approx(0.1)
    assert not mixed.exact


def _drive(config, n, dt=DT, substeps=1, seed=0):
    ch = Channel(config, n, np.random.default_rng(seed), dt=dt, substeps=substeps)
    held = []
    for k in range(n):
        ch.send(k, float(k))
        held.append(ch.deliver_period(k) if substeps > 1 else ch.deliver(k))
    return ch, held


@pytest.mark.parametrize("rule", ["freshest", "delay-line"])
def test_integer_steps_on_the_time_axis_give_the_integer_numbers(rule):
    legacy = ChannelConfig(dm.Uniform(2, 6, unit="steps"), loss=0.1, rule=rule)
    # A zero compute time puts the same integer model on the time axis (same draws).
    timed = ChannelConfig(
        dm.Uniform(2, 6, unit="steps"), loss=0.1, rule=rule, compute=dm.Constant(0.0)
    )
    assert timed.timed and not legacy.timed
    _, held_a = _drive(legacy, 2000)
    _, held_b = _drive(timed, 2000)
    assert held_a == held_b


def test_uplink_packet_is_used_at_the_first_tick_at_or_after_arrival():
    model = dm.Uniform(0.0, 0.3)
    ch, held = _drive(ChannelConfig(model), 3000)
    log = ch.log()
    used = log[log.used]
    # Taken at the tick ceil(arrival / T) (an arrival exactly at a tick is taken at it).
    expected = np.ceil(used.arrival_time / DT - 1e-6).astype(int)
    np.testing.assert_array_equal(used.arrival_step, expected)
    for k in range(3000):
        if held[k] >= 0:
            assert ch.arrival_time[0, held[k]] <= k * DT + 1e-9


def test_jitter_reorders_and_stale_packets_are_counted():
    ch, held = _drive(ChannelConfig(dm.Uniform(0.0, 0.4)), 2000)
    log = ch.log()
    assert np.all(np.diff(held) >= 0)
    stale = log[log.stale]
    assert len(stale) > 200
    # A stale packet arrived after a newer one had been taken.
    for stamp, step in zip(stale.send_step, stale.arrival_step, strict=True):
        assert held[step] > stamp


def test_duplicates_have_their_own_delay_and_the_first_copy_counts():
    ch, _ = _drive(ChannelConfig(dm.Uniform(0.0, 0.2), duplicate=0.5), 4000)
    log = ch.log()
    copies = log[log.duplicate]
    assert len(copies) / 4000 == pytest.approx(0.5, abs=0.03)
    both = log[log.send_step.isin(copies.send_step)].groupby("send_step")
    first = both.arrival_time.transform("min")
    taken = log[log.used & log.send_step.isin(copies.send_step)]
    assert np.all(taken.arrival_time.to_numpy() <= first[taken.index].to_numpy() + DT)


def test_arrival_grid_is_the_physics_steps():
    ch, _ = _drive(ChannelConfig(dm.Uniform(0.0, 0.2), apply="arrival"), 400, substeps=25)
    log = ch.log()
    used = log[log.used]
    h = DT / 25
    np.testing.assert_allclose(used.applied_time, np.ceil(used.arrival_time / h - 1e-6) * h)
    # Some commands act in the middle of a period.
    mid = (used.applied_time / DT) % 1
    assert np.any((mid > 0.05) & (mid < 0.95))


def test_compute_time_delays_the_downlink():
    ch, _ = _drive(ChannelConfig(dm.Constant(0.05), compute=dm.Constant(0.012)), 100)
    log = ch.log()
    np.testing.assert_allclose(log.send_time, np.arange(100) * DT + 0.012)
    np.testing.assert_allclose(log.arrival_time, np.arange(100) * DT + 0.062)
    assert (log.arrival_step == np.arange(100) + 2)[:98].all()


def test_every_kind_round_trips_through_its_table(tmp_path):
    from testbed.network.spec import channel_to_dict

    trace = tmp_path / "t.csv"
    trace.write_text("send_time,delay\n0.0,0.1\n0.05,\n0.1,0.12\n")
    tables = [
        {"kind": "normal", "mean": 0.1, "std": 0.02, "high": 0.3},
        {"kind": "gamma", "shape": 2.0, "scale": 0.01, "loc": 0.02, "floor": 0.03, "cap": 0.2},
        {"kind": "lognormal", "mu": -3.0, "sigma": 0.4},
        {"kind": "pareto", "shape": 2.5, "scale": 0.02, "loc": 0.05},
        {"kind": "empirical", "file": str(trace)},
        {
            "kind": "ar1",
            "rho": 0.5,
            "marginal": {"kind": "uniform", "unit": "s", "low": 0.0, "high": 0.1},
        },
        {
            "kind": "markov",
            "p": 0.1,
            "r": 0.2,
            "good": 1,
            "bad": {"kind": "gamma", "shape": 1.0, "scale": 0.1},
        },
        {
            "kind": "sum",
            "parts": [
                {"kind": "constant", "low": 1},
                {"kind": "constant", "unit": "s", "value": 0.01},
            ],
        },
        {"kind": "trace", "file": str(trace), "loop": True},
    ]
    for t in tables:
        table = {"delay": t, "loss": {"p": 0.1, "r": 0.5}, "duplicate": 0.1, "apply": "arrival",
                 "compute": {"kind": "constant", "unit": "s", "value": 0.002}}  # fmt: skip
        config = channel_from_dict(table, "network.downlink", DT)
        again = channel_from_dict(channel_to_dict(config), "network.downlink", DT)
        assert channel_to_dict(again) == channel_to_dict(config), t["kind"]
        # Same draws from the same seed.
        a = Channel(config, 50, np.random.default_rng(0), dt=DT, substeps=25)
        b = Channel(again, 50, np.random.default_rng(0), dt=DT, substeps=25)
        np.testing.assert_array_equal(a.copy_delay, b.copy_delay)


@pytest.mark.parametrize(
    ("shape", "scale", "loc"), [(2.0, 0.01, 0.0), (0.7, 0.05, 0.05), (9.0, 0.002, 0.02)]
)
def test_gamma_quantiles_are_scipys_bit_for_bit(shape, scale, loc):
    u = np.concatenate([[0.0, 1.0, 1e-300, 1 - 1e-16], np.random.default_rng(1).random(20_000)])
    expected = stats.gamma(shape, loc=loc, scale=scale).ppf(u)
    assert dm.Gamma(shape, scale, loc).ppf(u).tobytes() == expected.tobytes()


def test_a_model_in_whole_steps_stays_on_integer_steps_on_the_time_axis():
    """Gilbert–Elliott loss, duplicates, apply = arrival and a compute time in steps: the draws
    are the integer model's (rng.integers first) and every copy arrives on step k + d + c."""
    n, sub = 3000, 25
    config = ChannelConfig(
        dm.Uniform(2, 6, unit="steps"),
        loss=GilbertElliott(0.05, 0.3),
        duplicate=0.2,
        apply="arrival",
        compute=dm.Constant(1, unit="steps"),
    )
    assert config.timed and config.exact
    ch = Channel(config, n, np.random.default_rng(4), dt=DT, substeps=sub)
    first = np.random.default_rng(4).integers(2, 7, size=n, dtype=np.int64)
    np.testing.assert_array_equal(ch.copy_delay[0], first * DT)
    steps = np.rint(ch.copy_delay / DT).astype(np.int64) + 1  # + the compute time's step
    arrived = ~ch.copy_lost & (np.arange(n) + steps < n)
    np.testing.assert_array_equal(ch._grid[arrived], ((np.arange(n) + steps) * sub)[arrived])
    log = ch.log()
    used = log[log.used]
    np.testing.assert_array_equal(np.rint(used.applied_time / (DT / sub)) % sub, 0)  # ticks
    from testbed.network.channel import delay_bounds_steps

    assert delay_bounds_steps(config, DT) == (3, 7)
