"""Circuits: a closed waypoint road driven lap after lap, smooth across its seam; roads refused.

The seam bounds (docs/extending.md, "Circuits"), checked at every lap boundary of the path and
of a run that drives two laps:

* heading: the turn of the sampled path (0.05 m apart) at the seam differs from the mean turn
  at its two neighbouring samples by at most ``HEADING_JUMP`` rad;
* curvature: it changes by at most ``CURVATURE_JUMP`` 1/m between the seam sample and either
  neighbour;
* y_L: the run's second difference of y_L (per control step) within 2 s of a crossing of the
  seam is at most ``Y_L_JUMP`` m.
"""

import json
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w

from testbed.cli import main
from testbed.config import load_scenario
from testbed.plant.road import ReferencePath
from testbed.plant.tracks import MAX_CIRCUIT_WAYPOINTS, path_from_waypoints
from testbed.sim import build

HEADING_JUMP = 1e-4  # [rad]
CURVATURE_JUMP = 1e-3  # [1/m]
Y_L_JUMP = 2.5e-3  # [m]


def _egg(tmp_path: Path, radius: float = 12.0, n: int = 60) -> Path:
    """An asymmetric closed loop (no mirror axis), anticlockwise, its seam on a curve."""
    th = np.linspace(0.0, 2 * np.pi, n + 1) + 0.7
    r = radius * (1 + 0.2 * np.cos(th) + 0.08 * np.sin(2 * th))
    x, y = r * np.cos(th), r * np.sin(th)
    x[-1], y[-1] = x[0], y[0]  # the last waypoint is the first: a circuit
    f = tmp_path / "egg.csv"
    pd.DataFrame({"x": x, "y": y}).to_csv(f, index=False)
    return f


def _scenario(tmp_path: Path, base: str, road: dict, **top) -> Path:
    doc = load_scenario(base).to_dict()
    doc["road"] = road
    doc.update(top)
    f = tmp_path / "circuit.toml"
    f.write_text(tomli_w.dumps(doc))
    return f


def _seam_jumps(path: ReferencePath) -> np.ndarray:
    """(laps, 2): the heading and curvature jumps at each lap boundary of the samples."""
    phi = np.unwrap(np.arctan2(np.diff(path.y), np.diff(path.x)))  # chord i → i+1
    turn = np.diff(phi)  # turn[j - 1]: at sample j
    k = path.curvature
    rows = []
    for i in range(path.lap_samples, len(path.x) - 2, path.lap_samples):
        rows.append(
            (
                abs(turn[i - 1] - 0.5 * (turn[i - 2] + turn[i])),
                max(abs(k[i + 1] - k[i]), abs(k[i] - k[i - 1])),
            )
        )
    return np.array(rows)


@pytest.mark.parametrize("base", ["linear-sim", "paper-sim"])  # linear plant, MuJoCo
def test_an_asymmetric_circuit_with_its_seam_on_a_curve_runs_two_laps_smoothly(
    tmp_path, capsys, base
):
    f = _scenario(tmp_path, base, {"path": str(_egg(tmp_path)), "initial_offset": 0.5},
                  duration=36.0)  # fmt: skip
    out = tmp_path / "run"
    assert main(["run", str(f), "-c", "proposed", "--out", str(out), "--no-rerun"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert re.search(r"^laps +2$", capsys.readouterr().out, re.M)
    scenario = load_scenario(f)
    path = build.road(scenario)
    assert path.closed and metrics["lap_length"] == pytest.approx(path.lap_length)
    assert 70.0 < path.lap_length < 80.0  # the egg's perimeter, about 76.6 m
    assert path.curvature[0] > 0.08  # the seam is on a curve (radius about 11 m)
    assert metrics["status"] == "ok" and metrics["laps"] == 2, metrics
    # The path at every lap boundary it holds (the run's two, and the spare laps beyond).
    jumps = _seam_jumps(path)
    assert len(jumps) >= 2
    assert jumps[:, 0].max() < HEADING_JUMP and jumps[:, 1].max() < CURVATURE_JUMP, jumps
    # The run: the CG crosses the seam twice; y_L has no jump there, the car stays on the loop
    # and the curvature it is given is the loop's on the second lap too (not a straight).
    frame = pd.read_csv(out / "timeseries.csv")
    stations = path.track_stations(frame["pos_x"].to_numpy(), frame["pos_y"].to_numpy())
    crossings = np.flatnonzero(np.diff(path.lap_of(stations)) > 0)
    assert len(crossings) == 2
    y_l = frame["y_L"].to_numpy()
    second = np.abs(np.diff(y_l, 2))
    window = round(2.0 / scenario.network.control_period)
    for c in crossings:
        assert second[c - window : c + window].max() < Y_L_JUMP, c
    assert np.abs(y_l[100:]).max() < 1.5
    assert frame["curvature"].min() > 0.04  # the egg's least curvature is about 0.044 1/m
    second_lap = frame["curvature"].to_numpy()[stations > path.lap_length]
    assert second_lap.max() == pytest.approx(frame["curvature"].max(), rel=0.02)


def test_the_seam_measure_sees_an_open_fit_closed_by_hand(tmp_path):
    # The same waypoints fitted as an open path (natural ends) and its samples repeated lap
    # after lap: its seam has a kink the bounds above catch.
    x, y = (pd.read_csv(_egg(tmp_path))[c].to_numpy() for c in ("x", "y"))
    open_fit = path_from_waypoints(x, y, closed=False)
    assert not open_fit.closed
    lx, ly = open_fit.x[:-1], open_fit.y[:-1]
    repeated = ReferencePath(
        np.append(np.tile(lx, 3), lx[0]), np.append(np.tile(ly, 3), ly[0]), lap_samples=len(lx)
    )
    jumps = _seam_jumps(repeated)
    assert jumps[:, 1].min() > 100 * CURVATURE_JUMP, jumps
    circuit = path_from_waypoints(x, y)
    assert _seam_jumps(circuit)[:, 1].max() < CURVATURE_JUMP


def test_the_controllers_preview_wraps_on_a_circuit(tmp_path):
    f = _scenario(tmp_path, "linear-sim", {"path": str(_egg(tmp_path)), "initial_s": 10.0},
                  duration=10.0)  # fmt: skip
    scenario = load_scenario(f)
    road = build.controller_setup(scenario).road
    lap = build.road(scenario).lap_length
    assert road.closed and road.lap_length == pytest.approx(lap)
    last = road.stations[-1]
    assert last - road.start >= lap  # one lap at least, although the run drives 50 m
    for s in (40.0, 75.0, last - 1.0):
        laps = math.floor((last - s) / lap) + 1
        beyond = s + laps * lap  # past the samples
        assert beyond > last
        x0, y0, h0 = road.pose_at(s)
        x1, y1, h1 = road.pose_at(beyond)
        assert (x1, y1) == pytest.approx((x0, y0), abs=1e-6)
        assert h1 == pytest.approx(h0 + 2 * np.pi * laps, abs=1e-6)  # anticlockwise
        assert road.curvature_at(beyond) == pytest.approx(road.curvature_at(s), abs=1e-9)
    # Within the samples: the path's own, continued across the seam.
    s = np.array([lap - 0.1, lap + 0.1])
    np.testing.assert_allclose(
        road.curvature_at(s), build.road(scenario).curvature_at(s), rtol=1e-3
    )


def test_closed_says_which_csv_is_a_circuit(tmp_path, capsys):
    egg = _egg(tmp_path)
    # Open on request although the last waypoint is the first: no laps, its own ends.
    f = _scenario(tmp_path, "linear-sim", {"path": str(egg), "closed": False}, duration=5.0)
    assert not build.road(load_scenario(f)).closed
    assert main(["run", str(f), "--out", str(tmp_path / "open"), "--no-rerun"]) == 0
    assert "laps" not in json.loads((tmp_path / "open" / "metrics.json").read_text())
    assert load_scenario(tmp_path / "open" / "scenario.toml").road.closed is False  # kept
    # A loop with a gap, closed on request: the gap is joined.
    frame = pd.read_csv(egg).iloc[:-1]
    frame.to_csv(tmp_path / "gap.csv", index=False)
    f = _scenario(tmp_path, "linear-sim", {"path": "gap.csv", "closed": True})
    path = build.road(load_scenario(f))
    assert path.closed and path.lap_length == pytest.approx(
        build.road(load_scenario(_scenario(tmp_path, "linear-sim", {"path": str(egg)}))).lap_length,
        rel=1e-3,
    )
    # Only a CSV can be a circuit.
    f = _scenario(tmp_path, "linear-sim", {"path": "straight", "closed": True})
    out = tmp_path / "out"
    assert main(["run", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "road.closed" in err and "only for a waypoint CSV" in err, err
    assert len(err.splitlines()) == 1 and not out.exists()


def _refused(tmp_path: Path, capsys, road: dict) -> str:
    f = _scenario(tmp_path, "linear-sim", road)
    out = tmp_path / "out"
    assert main(["run", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err  # no warning, no traceback
    assert not out.exists()
    return err


@pytest.mark.parametrize(
    "stops",
    [
        [0.0, 38.0, 0.0],  # back to its first waypoint: a closed path, a circuit of zero width
        [0.0, 38.0, 2.0],  # open
    ],
)
def test_a_road_that_turns_back_on_itself_is_refused(tmp_path, capsys, stops):
    x = np.concatenate(
        [np.arange(stops[0], stops[1], 2.0), np.arange(stops[1], stops[2] - 1, -2.0)]
    )
    pd.DataFrame({"x": x, "y": 0.0 * x}).to_csv(tmp_path / "back.csv", index=False)
    err = _refused(tmp_path, capsys, {"path": "back.csv"})
    assert "back.csv" in err and "road.path" in err
    assert "turns back on itself" in err and "beyond what the vehicle can drive" in err, err


def test_an_empty_segments_list_is_refused_not_the_lane_change(tmp_path, capsys):
    err = _refused(tmp_path, capsys, {"segments": []})
    assert "circuit.toml" in err and "road.segments" in err and "non-empty list" in err, err


def test_a_circuit_of_too_many_waypoints_is_refused_before_the_fit(tmp_path, capsys):
    th = np.linspace(0.0, 2 * np.pi, MAX_CIRCUIT_WAYPOINTS + 2)
    pd.DataFrame({"x": 60 * np.cos(th), "y": 60 * np.sin(th)}).to_csv(
        tmp_path / "big.csv", index=False
    )
    err = _refused(tmp_path, capsys, {"path": "big.csv"})
    assert "big.csv" in err and f"at most {MAX_CIRCUIT_WAYPOINTS}" in err, err


def test_a_start_past_the_first_lap_is_taken_within_the_lap(tmp_path):
    f = _scenario(tmp_path, "linear-sim", {"path": str(_egg(tmp_path)), "initial_s": 90.0},
                  duration=5.0)  # fmt: skip
    scenario = load_scenario(f)
    within = 90.0 - build.road(scenario).lap_length
    assert build.initial(scenario).s == pytest.approx(within)
    assert build.controller_setup(scenario).road.start == pytest.approx(within)
    plant = build.plant(scenario)
    where = build.road(scenario).pose_at(90.0, scenario.road.initial_offset)  # the same place
    assert plant.pose()[:2] == pytest.approx(where[:2], abs=1e-9)


@pytest.mark.parametrize("radius", [25.0, 60.0])
def test_a_circle_as_a_circuit_has_curvature_one_over_r_all_round(radius):
    th = np.append(np.arange(0.0, 2 * np.pi * radius, 2.0) / radius, 0.0)  # closed, every 2 m
    path = path_from_waypoints(radius * np.cos(th), radius * np.sin(th), total=500.0)
    assert path.lap_length == pytest.approx(2 * np.pi * radius, rel=1e-6)
    np.testing.assert_allclose(path.curvature, 1.0 / radius, rtol=1e-3)  # docs: 0.06 %
