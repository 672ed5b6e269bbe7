import numpy as np
import pytest
from scipy.stats import chisquare

from testbed.errors import BadInput
from testbed.network.channel import Channel, ChannelConfig
from testbed.network.delays import Constant, Sum, Uniform
from testbed.network.spec import delay_from_dict


def _run(config: ChannelConfig, n: int, seed: int = 0) -> tuple[Channel, np.ndarray]:
    ch = Channel(config, n, np.random.default_rng(seed))
    held = np.empty(n, dtype=np.int64)
    for k in range(n):
        ch.send(k, float(k))
        held[k] = ch.deliver(k)
    return ch, held


@pytest.mark.parametrize("rule", ["freshest", "delay-line"])
@pytest.mark.parametrize(("low", "high"), [(0, 0), (4, 7), (3, 5), (1, 9)])
def test_no_effective_delay_outside_the_bounds_without_loss(rule, low, high):
    ch, held = _run(ChannelConfig(Uniform(low, high, unit="steps"), rule=rule), 3000)
    k = np.arange(3000)
    arrived = held >= 0
    eff = k[arrived] - held[arrived]
    assert eff.min() >= low and eff.max() <= high
    # Everything has arrived once the largest delay has passed.
    assert arrived[high:].all()
    # The payload held is the one sent with that stamp.
    np.testing.assert_array_equal(ch.payload[held[arrived], 0], held[arrived])


def test_freshest_rule_never_goes_back_in_time_and_drops_stale_packets():
    ch, held = _run(ChannelConfig(Uniform(0, 6, unit="steps")), 2000)
    assert np.all(np.diff(held) >= 0)
    log = ch.log()
    # Some packets were overtaken by newer ones: they arrived but were never used.
    stale = log[~log.used & ~log.lost & (log.arrival_step < 2000)]
    assert len(stale) > 100
    for stamp, arrival in zip(stale.send_step, stale.arrival_step, strict=True):
        assert held[arrival] > stamp


def test_delay_line_reads_exactly_the_drawn_delay():
    ch, held = _run(ChannelConfig(Uniform(4, 7, unit="steps"), rule="delay-line"), 2000)
    k = np.arange(7, 2000)
    np.testing.assert_array_equal(k - held[k], ch.delay[k])
    assert np.any(np.diff(held) < 0)  # reads can go back in time, as in the paper's model


@pytest.mark.parametrize("rule", ["freshest", "delay-line"])
def test_drawn_delays_are_uniform(rule):
    ch, _ = _run(ChannelConfig(Uniform(4, 7, unit="steps"), rule=rule), 20000, seed=7)
    counts = np.bincount(ch.delay - 4, minlength=4)
    assert counts.sum() == 20000 and len(counts) == 4
    assert chisquare(counts).pvalue > 0.01
    # and not uniform over a wrong support: the chi-square test can fail
    assert chisquare(np.bincount(ch.delay - 4, minlength=5)).pvalue < 1e-6


def test_sum_model_is_inherent_plus_added():
    model = Sum((Uniform(2, 6, unit="steps"), Constant(2, unit="steps")))
    assert model.step_bounds() == (4, 8)
    draws = model.steps(np.random.default_rng(1), 10000)
    assert draws.min() == 4 and draws.max() == 8
    assert set(np.unique(draws)) == {4, 5, 6, 7, 8}


@pytest.mark.parametrize("rule", ["freshest", "delay-line"])
def test_with_loss_the_delay_exceeds_h2_exactly_when_packets_went_missing(rule):
    h1, h2, n = 4, 7, 5000
    ch, held = _run(ChannelConfig(Uniform(h1, h2, unit="steps"), loss=0.3, rule=rule), n, seed=3)
    log = ch.log()
    assert log.lost.mean() == pytest.approx(0.3, abs=0.03)
    k = np.arange(h2, n)
    eff = k - held[k]
    over = eff > h2
    assert over.any()
    lost = log.lost.to_numpy()
    if rule == "freshest":
        # Over the bound exactly when none of the packets stamped k-h2 … k has arrived:
        # then at least packet k-h2, which would have arrived by k, went missing.
        for kk, is_over in zip(k, over, strict=True):
            stamps = np.arange(kk - h2, kk + 1)
            arrived_any = np.any(~lost[stamps] & (ch.arrival[stamps] <= kk))
            assert is_over == (not arrived_any)
            if is_over:
                assert lost[kk - h2]
    else:
        # A read of a lost packet repeats the previous read: over the bound only then.
        read = k - ch.delay[k]
        assert np.all(lost[read[over]])
    # Without loss, never over the bound.
    _, held0 = _run(ChannelConfig(Uniform(h1, h2, unit="steps"), rule=rule), n, seed=3)
    assert np.all(k - held0[k] <= h2)


def test_same_seed_same_channel():
    a, ha = _run(ChannelConfig(Uniform(0, 9, unit="steps"), loss=0.1), 500, seed=11)
    b, hb = _run(ChannelConfig(Uniform(0, 9, unit="steps"), loss=0.1), 500, seed=11)
    np.testing.assert_array_equal(ha, hb)
    assert a.log().equals(b.log())


@pytest.mark.parametrize(
    ("table", "match"),
    [
        (
            {"kind": "uniform", "low": 5, "high": 3},
            r"^d\.high: need low <= high \(h1 <= h2\), got low = 5, high = 3$",
        ),
        ({"kind": "uniform", "low": -1, "high": 3}, r"^d\.low: must be >= 0 steps, got -1$"),
        ({"kind": "gamma", "low": 1, "high": 3}, r"^d\.high: unknown key; allowed keys are "),
        ({"kind": "gama", "low": 1}, r"^d\.kind: unknown delay model 'gama'; allowed: constant, "),
        ({"kind": "uniform", "low": 1, "high": 3, "unit": "ms"}, r"^d\.unit: got 'ms'; allowed"),
        (-2, r"^d: must be >= 0 steps, got -2$"),
    ],
)
def test_bad_delay_models_name_the_key(table, match):
    with pytest.raises(BadInput, match=match):
        delay_from_dict(table, "d", 0.05)


def test_integer_steps_are_exact_and_other_steps_are_not():
    assert Uniform(4, 7, unit="steps").exact and Constant(2, unit="steps").exact
    assert not Uniform(4, 7.0, unit="steps").exact  # a float bound: the continuous uniform
    assert not Uniform(4, 7).exact  # seconds
    assert Sum((Uniform(2, 6, unit="steps"), Constant(2, unit="steps"))).exact
    assert not Sum((Uniform(2, 6, unit="steps"), Constant(0.01))).exact
    assert Uniform(4, 9, unit="steps", cap=7).exact
    assert not Uniform(4, 9, unit="steps", cap=7.5).exact


def test_bad_channel_settings_name_the_field():
    with pytest.raises(BadInput, match=r"^loss: must be a probability in \[0, 1\)"):
        ChannelConfig(Constant(1, unit="steps"), loss=1.0)
    with pytest.raises(ValueError, match="loss: must be a probability"):
        ChannelConfig(Constant(1, unit="steps"), loss=float("nan"))
    with pytest.raises(BadInput, match=r"^rule: got 'fifo'; allowed: freshest, delay-line$"):
        ChannelConfig(Constant(1, unit="steps"), rule="fifo")


@pytest.mark.parametrize("seed", range(6))
def test_held_stamps_are_the_running_newest_arrival(seed):
    from testbed.network.channel import _held_stamps

    rng = np.random.default_rng(seed)
    copies, n = 1 + seed % 2, int(rng.integers(1, 400))
    grid_len = n * int(rng.integers(1, 6))
    grid = rng.integers(0, grid_len + grid_len // 2, (copies, n))
    grid[rng.random((copies, n)) < 0.2 * seed] = grid_len  # lost (all of them for seed 5)
    grid = np.minimum(grid, grid_len)
    newest = np.full(grid_len, -1, dtype=np.int64)
    inside = grid < grid_len
    np.maximum.at(newest, grid[inside], np.broadcast_to(np.arange(n), grid.shape)[inside])
    held = _held_stamps(grid, grid_len)
    assert held.dtype == np.int64
    np.testing.assert_array_equal(held, np.maximum.accumulate(newest))


def test_log_marks_used_only_what_was_delivered():
    ch = Channel(ChannelConfig(Uniform(0, 3, unit="steps")), 100, np.random.default_rng(0))
    for k in range(40):
        ch.send(k, float(k))
        ch.deliver(k)
    log = ch.log()
    assert len(log) == 40 and log.used.any()
    assert (log.arrival_step[log.used] < 40).all()
