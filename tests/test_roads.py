"""Roads of the user's own: waypoint CSVs, segments, ISO 3888-2; markings that follow the path."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w

from testbed.cli import main
from testbed.config import load_scenario
from testbed.plant.road import PATHS, make_path
from testbed.plant.tracks import path_from_segments, path_from_waypoints, read_waypoints
from testbed.sim import build
from testbed.sim.experiment import run_scenario


def _circle(tmp_path: Path, radius: float, spacing: float = 2.0, arc: float = 300.0) -> Path:
    t = np.arange(0.0, arc, spacing) / radius
    f = tmp_path / "circle.csv"
    pd.DataFrame({"x": radius * np.sin(t), "y": radius * (1 - np.cos(t))}).to_csv(f, index=False)
    return f


@pytest.mark.parametrize("radius", [25.0, 60.0])
def test_a_csv_circle_has_curvature_one_over_r_away_from_its_ends(tmp_path, radius):
    path = path_from_waypoints(*read_waypoints(_circle(tmp_path, radius)))
    inner = (path.s > 0.1 * path.length) & (path.s < 0.9 * path.length)
    np.testing.assert_allclose(path.curvature[inner], 1.0 / radius, rtol=0.01)
    # Heading turns at 1/R too: the spline's, not the polyline's corners.
    turn = np.diff(path.heading[inner]) / np.diff(path.s[inner])
    np.testing.assert_allclose(turn, 1.0 / radius, rtol=0.02)


def _scenario_on(tmp_path: Path, base: str, road: dict, **top) -> Path:
    doc = load_scenario(base).to_dict()
    doc["road"] = {**{k: v for k, v in doc["road"].items() if k != "path"}, **road}
    doc.update(top)
    f = tmp_path / "road.toml"
    f.write_text(tomli_w.dumps(doc))
    return f


def test_the_shipped_lane_change_rebuilt_from_its_waypoints_gives_the_same_metrics(tmp_path):
    shipped = load_scenario("paper-sim").with_overrides(plant_kind="linear")
    ref = build.road(shipped)
    pd.DataFrame({"x": ref.x[::20], "y": ref.y[::20]}).to_csv(tmp_path / "lc.csv", index=False)
    rebuilt = load_scenario(_scenario_on(tmp_path, "paper-sim", {"path": "lc.csv"}))
    rebuilt = rebuilt.with_overrides(plant_kind="linear")
    assert rebuilt.road.path == str(tmp_path / "lc.csv")  # relative to the scenario file
    for seed in (0, 1):
        a = run_scenario(shipped, "proposed", seed=seed, write=False).metrics
        b = run_scenario(rebuilt, "proposed", seed=seed, write=False).metrics
        for key in ("mean_abs_y_L", "mean_abs_psi_L", "max_abs_y_L", "rms_y_L"):
            assert b[key] == pytest.approx(a[key], rel=0.01), key


def test_segments_chain_straight_clothoid_arc_and_the_controllers_preview_them(tmp_path):
    pieces = [
        {"kind": "straight", "length": 30},
        {"kind": "clothoid", "length": 20, "curvature": 0.02},
        {"kind": "arc", "length": 40, "curvature": 0.02},
        {"kind": "clothoid", "length": 20, "curvature": 0.0},
    ]
    path = path_from_segments(pieces, total=150.0)
    at = lambda s: float(np.interp(s, path.s, path.curvature))  # noqa: E731
    assert at(15) == pytest.approx(0.0, abs=1e-9)
    assert at(40) == pytest.approx(0.01, rel=0.01)  # halfway up the clothoid
    assert at(70) == pytest.approx(0.02, rel=1e-6)
    assert at(130) == pytest.approx(0.0, abs=1e-9)
    # The heading after the arc: ∫κ ds = 0.02·(10 + 40 + 10) = 1.2 rad.
    assert float(np.interp(120, path.s, path.heading)) == pytest.approx(1.2, rel=1e-3)
    f = _scenario_on(tmp_path, "linear-sim", {"segments": pieces}, duration=20.0)
    scenario = load_scenario(f)
    result = run_scenario(scenario, "proposed", seed=0, out_dir=tmp_path / "run")
    frame = result.runlog.frame
    stations = scenario.road.initial_s + scenario.plant.speed * frame["time"].to_numpy()
    np.testing.assert_allclose(frame["curvature"], build.road(scenario).curvature_at(stations))
    assert frame["curvature"].max() == pytest.approx(0.02, rel=1e-3)
    assert result.ok
    stored = load_scenario(tmp_path / "run" / "scenario.toml")
    assert stored.road.segments == scenario.road.segments


def test_iso_3888_2_beside_3888_1():
    assert {"iso-dlc", "iso-3888-2"} <= set(PATHS)
    path = make_path("iso-3888-2")
    offset = 0.5 * (1.1 * 1.85 + 0.25) + 1.0 + 0.5 * (1.85 + 1.0)
    assert path.y.max() == pytest.approx(offset)
    side = (path.x >= 52.0 + 13.5) & (path.x <= 52.0 + 13.5 + 11.0)
    np.testing.assert_allclose(path.y[side], offset)
    assert np.all(path.y[path.x >= 52.0 + 13.5 + 11.0 + 12.5] == 0.0)


def test_lane_markings_follow_a_user_path_and_stay_straight_for_the_shipped_ones(tmp_path):
    path = path_from_waypoints(*read_waypoints(_circle(tmp_path, 40.0)))
    marks = path.lane_markings()
    assert set(marks) == {"right/edge_0", "right/lane_1", "right/lane_2", "right/lane_3",
                          "right/edge_4"}  # fmt: skip
    centre = np.array([0.0, 40.0])
    for j, (key, line) in enumerate(sorted(marks.items(), key=lambda kv: kv[0][-1])):
        inner = line[len(line) // 10 : -len(line) // 10]
        radius = np.hypot(*(inner - centre).T)
        np.testing.assert_allclose(radius, 40.0 - (1.5 - j) * 3.75, atol=0.05), key
    shipped = make_path("lane-change").lane_markings()
    assert all(np.ptp(line[:, 1]) == 0 for line in shipped.values())


def test_a_user_road_runs_on_the_mujoco_plant_and_its_recording_draws_it(tmp_path):
    from testbed.review.recording import read_recording_summary

    f = _scenario_on(tmp_path, "paper-sim", {"path": str(_circle(tmp_path, 40.0, arc=200.0))},
                     duration=6.0)  # fmt: skip
    assert main(["run", str(f), "-c", "proposed", "--out", str(tmp_path / "run")]) == 0
    rows = read_recording_summary(tmp_path / "run" / "recording.rrd")
    assert rows["/world/road/lanes"] >= 1 and rows["/world/reference"] >= 1
    frame = pd.read_csv(tmp_path / "run" / "timeseries.csv")
    assert frame["curvature"].iloc[60:].to_numpy() == pytest.approx(1 / 40.0, rel=0.01)
    assert frame["y_L"].abs().iloc[-40:].max() < 0.5  # it follows the circle


def _csv(tmp_path: Path, text: str) -> Path:
    f = tmp_path / "track.csv"
    f.write_text(text)
    return f


@pytest.mark.parametrize(
    ("content", "says"),
    [
        ("x,z\n0,0\n1,0\n2,0\n3,0\n4,0\n", "missing column 'y'"),
        ("x,y\n0,0\n1,0\n2,nan\n3,0\n4,0\n", "row 3 (after the header), column y"),
        ("x,y\n0,0\n1,0\n2,0\n", "3 waypoints; a path needs at least 5"),
        ("x,y\n0,0\n1,0\n1,0\n3,0\n4,0\n5,0\n", "rows 2 and 3 (after the header) are the same"),
        (
            "x,y\n"
            + "".join(
                f"{3 * np.sin(t):.6f},{3 - 3 * np.cos(t):.6f}\n" for t in np.linspace(0, 5, 40)
            ),
            "beyond what the vehicle can drive",
        ),
    ],
)
def test_bad_waypoint_files_are_exit_2_one_line_nothing_written(tmp_path, capsys, content, says):
    _csv(tmp_path, content)
    f = _scenario_on(tmp_path, "linear-sim", {"path": "track.csv"})
    out = tmp_path / "out"
    assert main(["run", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert says in err and "track.csv" in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_bad_segments_are_exit_2_naming_the_piece(tmp_path, capsys):
    f = _scenario_on(
        tmp_path,
        "linear-sim",
        {"segments": [{"kind": "straight", "length": 10}, {"kind": "spiral"}]},
    )
    assert main(["run", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "road.segments[1].kind" in err and "straight, arc, clothoid" in err
