"""The shared cell: queueing theory through the cell itself, drop-tail exactly, load coupling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from testbed.errors import BadInput
from testbed.network.cell import Background, CellConfig, SharedCell

RATE = 1e6  # [bit/s]
SIZE = 125  # [byte]: 1 ms of transmission at RATE
MU = RATE / (8 * SIZE)  # [packets/s]


def _background_only(rho: float, n_packets: int, seed: int = 0) -> SharedCell:
    cell = SharedCell(
        CellConfig(RATE, background=Background(rho * RATE, SIZE)), np.random.default_rng(seed)
    )
    window, t = 1.0, 0.0
    empty = np.zeros(0)
    while cell.stats.background_sent < n_packets:
        t += window
        cell.transmit(empty, empty, t)
    return cell


@pytest.mark.parametrize("rho", [0.5, 0.9])
def test_poisson_load_waits_as_md1_says(rho):
    cell = _background_only(rho, 1_000_000)
    stats = cell.stats
    mean_wait = stats.background_wait / (stats.background_sent - stats.dropped)
    md1 = rho / (2 * MU * (1 - rho))  # Pollaczek-Khinchine for deterministic service
    assert mean_wait == pytest.approx(md1, rel=0.05)
    assert stats.dropped == 0


def test_same_seed_same_numbers_and_fleet_packets_do_not_move_the_background():
    a = _background_only(0.7, 20_000, seed=3)
    b = _background_only(0.7, 20_000, seed=3)
    assert a.stats == b.stats
    # A fleet packet in every window: the background's own draws stay the same.
    cfg = CellConfig(RATE, background=Background(0.7 * RATE, SIZE))
    c = SharedCell(cfg, np.random.default_rng(3))
    d = SharedCell(cfg, np.random.default_rng(3))
    for w in range(200):
        c.transmit(np.zeros(0), np.zeros(0), 0.05 * (w + 1))
        d.transmit(np.array([0.05 * w + 0.01]), np.array([SIZE]), 0.05 * (w + 1))
    assert c.stats.background_sent == d.stats.background_sent


def _brute_force(arrivals, sizes, rate, limit_p, limit_b):
    """An independent event-by-event queue: who is held is recomputed from scratch each time."""
    accepted: list[tuple[float, float, int]] = []  # (arrival, finish, size)
    out = []
    for t, s in zip(arrivals, sizes, strict=True):
        holding = [(f, z) for _, f, z in accepted if f > t]
        if (limit_p is not None and len(holding) >= limit_p) or (
            limit_b is not None and sum(z for _, z in holding) + s > limit_b
        ):
            out.append(math.nan)
            continue
        start = max([t] + [f for _, f, _ in accepted])
        finish = start + 8 * s / rate
        accepted.append((t, finish, s))
        out.append(finish)
    return np.array(out)


@pytest.mark.parametrize(("limit_p", "limit_b"), [(3, None), (None, 400), (2, 300)])
def test_drop_tail_drops_exactly_when_the_limit_is_exceeded(limit_p, limit_b):
    rng = np.random.default_rng(7)
    arrivals = np.sort(rng.uniform(0, 1.0, 400))
    sizes = rng.integers(40, 160, 400)
    cell = SharedCell(CellConfig(RATE / 4, limit_packets=limit_p, limit_bytes=limit_b))
    got = np.concatenate(
        [
            cell.transmit(arrivals[m], sizes[m], end)
            for lo, end in ((0.0, 0.25), (0.25, 0.5), (0.5, 0.75), (0.75, 1.0))
            for m in [(arrivals >= lo) & (arrivals < end)]
        ]
    )
    want = _brute_force(arrivals, sizes, RATE / 4, limit_p, limit_b)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    np.testing.assert_allclose(got[~np.isnan(got)], want[~np.isnan(want)], rtol=0, atol=1e-12)
    assert 0 < cell.stats.dropped == int(np.isnan(want).sum()) < 400


def test_a_vehicles_delay_rises_with_the_others_packets():
    """Vehicle 0's packet at the same instant as j's: alone it waits 0, behind 4 others 4 ms."""
    cfg = CellConfig(RATE)
    alone = SharedCell(cfg).transmit(np.array([0.01]), np.array([SIZE]), 0.05)
    shared = SharedCell(cfg).transmit(np.full(5, 0.01), np.full(5, SIZE), 0.05)
    assert alone[0] - 0.01 == pytest.approx(1e-3)
    assert shared[-1] - 0.01 == pytest.approx(5e-3)  # four transmissions ahead, then its own


def test_an_infinite_rate_adds_no_delay():
    cell = SharedCell(CellConfig(math.inf))
    t = np.array([0.01, 0.01, 0.02])
    np.testing.assert_array_equal(cell.transmit(t, np.full(3, SIZE), 0.05), t)


def test_on_off_background_loads_only_while_on():
    bg = Background(0.5 * RATE, SIZE, kind="on-off", mean_on=0.2, mean_off=0.6)
    cell = SharedCell(CellConfig(RATE, background=bg), np.random.default_rng(1))
    empty = np.zeros(0)
    for w in range(2000):
        cell.transmit(empty, empty, 0.5 * (w + 1))
    offered = cell.stats.background_sent * 8 * SIZE / 1000.0  # [bit/s] over 1000 s
    assert offered == pytest.approx(0.5 * RATE * 0.2 / 0.8, rel=0.08)  # on a quarter of the time


@pytest.mark.parametrize(
    ("make", "key"),
    [
        (lambda: CellConfig(0.0), "rate"),
        (lambda: CellConfig(-1e6), "rate"),
        (lambda: CellConfig(RATE, limit_packets=0), "limit_packets"),
        (lambda: Background(0.0), "rate"),
        (lambda: Background(1e5, kind="bursty"), "kind"),
        (lambda: CellConfig(RATE, limit_bytes=100).check_packet(SIZE), "limit_bytes"),
    ],
)
def test_bad_cells_are_refused_naming_the_key(make, key):
    with pytest.raises(BadInput, match=f"^{key}:"):
        make()
