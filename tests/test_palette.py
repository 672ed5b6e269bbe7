"""Colours: one per meaning in the recording, the figures and the video; identities apart."""

from __future__ import annotations

import itertools
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from testbed.review.colour_science import ciede2000, contrast_ratio, hex_color, srgb_to_lab
from testbed.review.identities import IDENTITY_COLORS, identity_color, identity_style
from testbed.review.palette import BACKGROUNDS, MEANING_GROUPS, MEANINGS

# Sharma, Wu and Dalal (2005), Table 1: pairs 1, 7, 13, 17, 25 and 34 (ΔE00 to 4 decimals).
SHARMA = (
    ((50.0, 2.6772, -79.7751), (50.0, 0.0, -82.7485), 2.0425),
    ((50.0, 0.0, 0.0), (50.0, -1.0, 2.0), 2.3669),
    ((50.0, 2.4900, -0.0010), (50.0, -2.4900, 0.0011), 7.2195),
    ((50.0, 2.5, 0.0), (73.0, 25.0, -18.0), 27.1492),
    ((60.2574, -34.0099, 36.2677), (60.4626, -34.1751, 39.4387), 1.2644),
    ((2.0776, 0.0795, -1.1350), (0.9033, -0.0636, -0.5514), 0.9082),
)


@pytest.mark.parametrize(("lab1", "lab2", "expected"), SHARMA)
def test_ciede2000_matches_the_published_test_data(lab1, lab2, expected) -> None:
    assert ciede2000(lab1, lab2) == pytest.approx(expected, abs=5e-5)
    assert ciede2000(lab2, lab1) == pytest.approx(expected, abs=5e-5)


def test_contrast_and_lab_of_known_colours() -> None:
    assert contrast_ratio((0, 0, 0), (255, 255, 255)) == pytest.approx(21.0)
    assert srgb_to_lab((255, 255, 255)) == pytest.approx((100.0, 0.0, 0.0), abs=1e-3)
    assert hex_color((15, 150, 45)) == "#0f962d"


def test_every_colour_stands_out_on_every_background() -> None:
    for name, rgb in [*MEANINGS.items(), *((f"identity {i}", c) for i, c in
                                             enumerate(IDENTITY_COLORS))]:  # fmt: skip
        for where, bg in BACKGROUNDS.items():
            assert contrast_ratio(rgb, bg) >= 3.0, (name, where)


def test_meanings_drawn_together_are_apart() -> None:
    assert len(set(MEANINGS.values())) == len(MEANINGS)
    for group in MEANING_GROUPS:
        for a, b in itertools.combinations(sorted(group), 2):
            d = ciede2000(srgb_to_lab(MEANINGS[a]), srgb_to_lab(MEANINGS[b]))
            assert d >= 15.0, (a, b, d)


def test_identities_are_far_from_every_meaning_and_from_each_other() -> None:
    for i, rgb in enumerate(IDENTITY_COLORS):
        for name, m in MEANINGS.items():
            assert ciede2000(srgb_to_lab(rgb), srgb_to_lab(m)) >= 20.0, (i, name)
    for a, b in itertools.combinations(IDENTITY_COLORS, 2):
        assert ciede2000(srgb_to_lab(a), srgb_to_lab(b)) >= 20.0, (a, b)
    # Past the set's size the colours cycle, with a different dash.
    n = len(IDENTITY_COLORS)
    assert identity_color(n) == identity_color(0)
    assert identity_style(n)["ls"] != identity_style(0)["ls"]


def test_each_meaning_is_one_rgb_in_the_recording(tmp_path: Path) -> None:
    from testbed.review.recording import SERIES_STYLE, read_series_colors, write_recording
    from tests.test_recording import PATH, _run

    rrd = write_recording(_run(n_steps=40), PATH, tmp_path / "r.rrd")
    colors = read_series_colors(rrd)
    checked = set()
    for entity, rgb in colors.items():
        meaning = SERIES_STYLE[entity.rsplit("/", 1)[-1]][0]
        assert rgb == MEANINGS[meaning], entity
        checked.add(meaning)
    assert {"actual", "delayed", "predicted", "reference", "command", "applied"} <= checked
    assert {"d_O", "d_I", "bound"} <= checked


def test_each_meaning_is_one_rgb_in_the_figures() -> None:
    import pandas as pd
    from matplotlib.colors import to_rgb

    from testbed.plant.road import lane_change
    from testbed.review.report import Trace, trajectories_figure

    t = np.linspace(0.0, 2.0, 41)
    frame = pd.DataFrame({"time": t, "pos_x": 20 * t, "pos_y": 0.1 * t, "y_L": 0.1 * t})
    fig = trajectories_figure([Trace("s", "proposed", 0, frame)], {"s": lane_change()})
    by_label = {ln.get_label(): ln for ax in fig.axes for ln in ax.get_lines()}

    def rgb(line) -> tuple[int, int, int]:
        return tuple(round(255 * c) for c in to_rgb(line.get_color()))

    assert rgb(by_label["reference"]) == MEANINGS["reference"]
    assert rgb(by_label["reference (0)"]) == MEANINGS["reference"]
    assert rgb(by_label["proposed (seed 0)"]) == identity_color(0)


def test_each_meaning_is_one_rgb_in_the_video_overlay() -> None:
    from testbed.review.video import _Overlay

    n = 40
    k = np.arange(n, dtype=float)
    columns = {
        "time": 0.05 * k,
        "y_L": 0.5 * np.sin(k / 6),
        "pred_y_L": 0.5 * np.sin(k / 6 + 0.4),
        "d_O": np.full(n, 5.0),
        "d_I": np.full(n, 3.0),
        "cmd_applied_step": k + 3,
    }
    replay = SimpleNamespace(columns=columns, joints=SimpleNamespace(steps=np.arange(n)))
    overlay = _Overlay(replay, "s · c · seed 0", 640, 360)
    frame = np.full((360, 640, 3), 128, dtype=np.uint8)
    overlay.draw(frame, 20)
    pixels = {tuple(p) for p in frame.reshape(-1, 3).tolist()}
    for meaning in ("actual", "predicted", "reference", "d_O", "d_I"):
        assert MEANINGS[meaning] in pixels, meaning
