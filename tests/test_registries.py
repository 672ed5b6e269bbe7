"""Roads and plants of one's own: found by the same registry as the built-ins, run to the end.

A road is a function ``road(total=length) -> ReferencePath`` and a plant a class built as
``Class(setup)``, each named by ``file.py:name``, ``package.module:name`` or an entry point
(``testbed.roads``, ``testbed.plants``: a real ``*.dist-info`` directory on ``sys.path``). The
guide's examples (docs/extending.md) are run through ``testbed run`` in tests/test_docs.py.
"""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import pytest
import tomli_w

from testbed.cli import main
from testbed.config import load_scenario
from testbed.errors import BadInput
from testbed.plant.plants import PLANTS
from testbed.plant.road import PATHS, ROADS, ReferencePath, make_path, road_of
from testbed.registry import entry_points_of
from testbed.sim import build

ROOT = Path(__file__).resolve().parents[1]
GUIDE = ROOT / "docs" / "extending.md"


def _example(name: str, where: Path) -> Path:
    """The guide's python block whose first line is ``# name``, written to ``where/name``."""
    (block,) = [
        b for b in re.findall(r"```python\n(.*?)```", GUIDE.read_text(), re.S)
        if b.startswith(f"# {name}\n")
    ]  # fmt: skip
    path = where / name
    path.write_text(block)
    return path


def _toml(first_line: str) -> dict:
    (block,) = [
        b for b in re.findall(r"```toml\n(.*?)```", GUIDE.read_text(), re.S)
        if b.startswith(f"{first_line}\n")
    ]  # fmt: skip
    return tomllib.loads(block)


def _scenario(where: Path, name: str, **tables: dict) -> Path:
    """A copy of linear-sim with ``tables`` merged in, written to ``where/name.toml``."""
    doc = tomllib.loads((ROOT / "testbed/config/scenarios/linear-sim.toml").read_text())
    doc["name"] = name
    for table, values in tables.items():
        doc[table].update(values)
    path = where / f"{name}.toml"
    path.write_text(tomli_w.dumps(doc))
    return path


def _run(scenario: Path, out: Path, *more: str) -> dict:
    argv = ["run", str(scenario), "-c", "proposed", "--no-rerun", "--out", str(out), *more]
    assert main(argv) == 0
    return json.loads((out / "metrics.json").read_text())


def test_the_shipped_roads_are_the_registrys_and_built_the_same_way():
    assert ROADS.builtins == tuple(PATHS) == ("lane-change", "iso-dlc", "iso-3888-2", "straight")
    for name in PATHS:
        a, b = road_of(name, 300.0), make_path(name, total=300.0)
        assert a.name == b.name and (a.x == b.x).all() and (a.y == b.y).all()
    assert PLANTS.builtins == ("mujoco", "linear", "point-mass")


BAD_PLANT = {
    "missing-file": ("nowhere.py:Plant", "file", "not found"),
    "not-callable": ("plants.py:NUMBER", "is a int, not a class or function", None),
    "raises": ("plants.py:Raises", "Raises(setup) raised RuntimeError: no licence", None),
    "lacks-members": ("plants.py:Half", "lacks", "step_commands"),
    "unknown-name": ("hovercraft", "unknown plant 'hovercraft'; allowed: mujoco, linear", None),
}
PLANTS_FILE = '''
import numpy as np

NUMBER = 3


class Raises:
    def __init__(self, setup):
        raise RuntimeError("no licence")


class Half:
    """Has a state but cannot be stepped."""

    def __init__(self, setup):
        self.dt, self.speed, self.path = setup.control_period, setup.speed, setup.road

    def state(self):
        return np.zeros(4)
'''


@pytest.mark.parametrize("case", sorted(BAD_PLANT))
def test_a_plant_that_cannot_be_used_is_exit_2_at_plant_kind(tmp_path, capsys, case):
    kind, *expect = BAD_PLANT[case]
    (tmp_path / "plants.py").write_text(PLANTS_FILE)
    path = _scenario(tmp_path, "bad", plant={"kind": kind})
    out = tmp_path / "out"
    assert main(["run", str(path), "--no-rerun", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert f"{path}: plant.kind: " in err, err
    for text in filter(None, expect):
        assert text in err, err
    assert not out.exists()


ROADS_FILE = """
import numpy as np

from testbed.plant.road import ReferencePath


def as_list(total):
    return [0.0, 1.0]


def short(total):
    x = np.arange(0.0, 50.0, 0.1)
    return ReferencePath(x, np.zeros_like(x))


def hairpin(total):
    t = np.arange(0.0, total + 1.0, 0.1)
    return ReferencePath(2.0 * np.cos(t / 2.0), 2.0 * np.sin(t / 2.0), markings="follow")


def fails(total):
    raise ValueError(f"no road of {total:g} m here")
"""
BAD_ROAD = {
    "as-list": ("roads.py:as_list", "as_list(total=", "returned a list, not a"),
    "short": ("roads.py:short", "returned a path 49.9 m long; the run needs", None),
    "fails": ("roads.py:fails", "fails(total=200) raised ValueError: no road of 200 m here", None),
    "hairpin": ("roads.py:hairpin", "is beyond what the vehicle can drive", None),
    "missing-function": ("roads.py:nothing", "has no attribute 'nothing'", None),
    "bad-name": ("roads.py:1x", "'1x' after ':' is not a function name", None),
    "unknown": ("figure-eight", "got 'figure-eight'; allowed: lane-change, iso-dlc", None),
}


@pytest.mark.parametrize("case", sorted(BAD_ROAD))
def test_a_road_that_cannot_be_used_is_exit_2_at_road_path(tmp_path, capsys, case):
    ref, *expect = BAD_ROAD[case]
    (tmp_path / "roads.py").write_text(ROADS_FILE)
    path = _scenario(tmp_path, "bad", road={"path": ref})
    out = tmp_path / "out"
    assert main(["run", str(path), "--no-rerun", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert f"{path}: road.path: " in err, err
    for text in filter(None, expect):
        assert text in err, err
    assert not out.exists()


def test_a_road_function_by_module_reference(tmp_path, monkeypatch):
    (tmp_path / "tb_my_roads.py").write_text(ROADS_FILE + "\n\ndef long(total):\n" + (
        "    x = np.arange(0.0, total + 1.0, 1.0)\n"
        "    return ReferencePath(x, np.zeros_like(x), name='long')\n"
    ))  # fmt: skip
    monkeypatch.syspath_prepend(str(tmp_path))
    assert road_of("tb_my_roads:long", 321.0).name == "long"
    with pytest.raises(BadInput, match="no module named 'tb_no_roads'") as err:
        road_of("tb_no_roads:long", 321.0)
    assert err.value.key == ("path",)


@pytest.fixture
def installed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """A distribution registering a road under ``testbed.roads``, a plant under ``.plants``."""
    site = tmp_path / "site"
    site.mkdir()
    _example("weave.py", site).rename(site / "tb_weave_road.py")
    _example("bicycle.py", site).rename(site / "tb_bicycle_plant.py")
    info = site / "tb_extras-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: tb-extras\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[testbed.roads]\nweave = tb_weave_road:weave\n\n"
        "[testbed.plants]\nbicycle = tb_bicycle_plant:KinematicBicycle\n"
    )
    monkeypatch.syspath_prepend(str(site))
    entry_points_of.cache_clear()
    yield
    entry_points_of.cache_clear()


def test_entry_points_name_a_road_and_a_plant_and_testbed_list_shows_them(
    installed, tmp_path, capsys
):
    assert ROADS.registered() == {"weave": "tb_weave_road:weave"}
    assert PLANTS.registered() == {"bicycle": "tb_bicycle_plant:KinematicBicycle"}
    path = _scenario(tmp_path, "both", road={"path": "weave"}, plant={"kind": "bicycle"})
    s = build.check(load_scenario(path))
    assert isinstance(build.road(s), ReferencePath) and build.road(s).name == "weave"
    m = _run(path, tmp_path / "run", "--duration", "4")
    assert m["status"] == "ok" and m["n_steps"] == 80
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    roads = out.split("Roads ([road] path = ...)")[1].split("Plants")[0]
    plants = out.split("Plants ([plant] kind = ...)")[1].split("Vehicle sets")[0]
    rows = [line.split() for line in roads.splitlines()]
    assert ["weave", "entry", "point", "tb_weave_road:weave"] in rows
    assert [r[:2] for r in rows if r[:1] == ["lane-change"]] == [["lane-change", "built-in"]]
    rows = [line.split() for line in plants.splitlines()]
    assert ["bicycle", "entry", "point", "tb_bicycle_plant:KinematicBicycle"] in rows
    assert {r[0] for r in rows if r[1:2] == ["built-in"]} == {"mujoco", "linear", "point-mass"}
