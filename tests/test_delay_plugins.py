"""A delay model written outside the package, in one file, is used like a built-in.

By ``kind = "file.py:Class"`` (relative to the scenario file) and by an entry point of the group
``testbed.delays`` (a real ``*.dist-info`` directory on ``sys.path``): the scenario reads its
fields as the table's keys, the controllers are told its bounds, ``--grid`` sweeps its fields,
``testbed network stats`` draws it, and a model in whole steps stays exact.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from testbed.cli import main
from testbed.config import load_scenario
from testbed.errors import BadInput
from testbed.network.channel import Channel
from testbed.network.delays import DELAYS
from testbed.registry import entry_points_of
from testbed.sim.grid import expand_grid

SHIPPED = Path(__file__).resolve().parents[1] / "testbed/config/scenarios/linear-sim.toml"

# A retransmission model: ``base``, and with probability ``p`` a second ``base + extra`` on top.
PLUGIN = """
from dataclasses import dataclass

import numpy as np

from testbed.errors import BadInput
from testbed.network.delays import Delay


@dataclass(frozen=True)
class Retransmit(Delay):
    base: float
    extra: float
    p: float = 0.1

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0 <= self.p <= 1:
            raise BadInput(f"must be a probability in [0, 1], got {self.p!r}", key=("p",))
        for name in ("base", "extra"):
            if getattr(self, name) < 0:
                raise BadInput("must be >= 0", key=(name,))

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return self.base + self.extra * (rng.random(n) < self.p)

    @property
    def support(self) -> tuple[float, float]:
        return self.base, self.base + self.extra

    @property
    def integer(self) -> bool:
        return all(isinstance(v, int) for v in (self.base, self.extra))
"""


def _scenario(tmp_path: Path, uplink_delay: dict, name: str = "plug.toml") -> Path:
    doc = tomllib.loads(SHIPPED.read_text())
    doc["name"] = Path(name).stem
    doc["duration"] = 2.0
    doc["network"]["uplink"] = {"delay": uplink_delay, "rule": "freshest"}
    doc["controller"].pop("output_bounds")  # told the channel's own bounds
    path = tmp_path / name
    path.write_text(tomli_w.dumps(doc))
    return path


@pytest.fixture
def plugin_file(tmp_path: Path) -> Path:
    (tmp_path / "models").mkdir()
    path = tmp_path / "models" / "retransmit.py"
    path.write_text(PLUGIN)
    return path


@pytest.fixture
def entry_point(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    """An installed distribution registering ``retransmit`` under ``testbed.delays``."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "tb_retransmit_plugin.py").write_text(PLUGIN)
    info = site / "tb_retransmit_plugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: tb-retransmit-plugin\nVersion: 0.1\n"
    )
    (info / "entry_points.txt").write_text(
        "[testbed.delays]\nretransmit = tb_retransmit_plugin:Retransmit\n"
    )
    monkeypatch.syspath_prepend(str(site))
    entry_points_of.cache_clear()
    yield "retransmit"
    entry_points_of.cache_clear()


@pytest.fixture(params=["file", "entry point"])
def kind(request: pytest.FixtureRequest) -> str:
    """The plug-in's ``kind``: its file relative to the scenario, or its entry point's name."""
    if request.param == "file":
        request.getfixturevalue("plugin_file")
        return "models/retransmit.py:Retransmit"
    return request.getfixturevalue("entry_point")


def test_the_plugins_fields_are_the_tables_keys_and_its_bounds_are_told(tmp_path, kind):
    path = _scenario(tmp_path, {"kind": kind, "unit": "s", "base": 0.1, "extra": 0.12})
    s = load_scenario(path)
    model = s.network.uplink.delay
    assert type(model).__name__ == "Retransmit" and (model.base, model.extra, model.p) == (
        0.1,
        0.12,
        0.1,
    )
    # 0.10 s and 0.22 s at T_c = 0.05 s: taken at the ticks 2 and 5 (ceil) after sending.
    assert s.network.bounds_steps("uplink") == (2, 5)
    told = s.controller.output_bounds
    assert (told.low, told.high) == (2, 5)
    # Written back with a kind that loads again from anywhere, and read back the same.
    table = model.to_dict()
    assert table["base"] == 0.1 and table["p"] == 0.1
    if kind.endswith(":Retransmit"):
        assert table["kind"] == f"{tmp_path / 'models/retransmit.py'}:Retransmit"
    else:
        assert table["kind"] == "retransmit"


def test_a_resolved_scenario_with_a_plugin_reads_back_the_same(tmp_path, kind):
    path = _scenario(tmp_path, {"kind": kind, "unit": "s", "base": 0.1, "extra": 0.12})
    s = load_scenario(path)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    copy = elsewhere / "resolved.toml"
    copy.write_text(s.to_toml())
    assert load_scenario(copy).network.uplink == s.network.uplink


def test_grid_sweeps_a_plugins_field_also_one_left_at_its_default(tmp_path, kind):
    path = _scenario(tmp_path, {"kind": kind, "unit": "s", "base": 0.1, "extra": 0.12})
    points = expand_grid(
        path, ["network.uplink.delay.extra=0.05,0.3", "network.uplink.delay.p=0.5"]
    )
    assert [p.scenario.network.bounds_steps("uplink") for p in points] == [(2, 3), (2, 8)]
    assert [p.scenario.network.uplink.delay.p for p in points] == [0.5, 0.5]
    assert [p.scenario.controller.output_bounds.high for p in points] == [3, 8]


def test_network_stats_draws_the_plugin(tmp_path, kind, capsys):
    path = _scenario(tmp_path, {"kind": kind, "unit": "s", "base": 0.1, "extra": 0.12, "p": 0.25})
    argv = ["network", "stats", str(path), "--packets", "20000", "--out", str(tmp_path / "o")]
    assert main(argv) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.split()[:1] == ["mean"])
    # The uplink's mean: 0.1 + 0.25 * 0.12 = 130 ms (20 000 packets: within 2 ms).
    assert float(row.split()[1]) == pytest.approx(130.0, abs=2.0)
    stats = (tmp_path / "o").rglob("stats.csv")
    assert next(stats).is_file()


def test_a_plugin_in_whole_steps_is_exact(tmp_path, kind):
    path = _scenario(tmp_path, {"kind": kind, "unit": "steps", "base": 4, "extra": 3, "p": 0.3})
    s = load_scenario(path)
    cfg = s.network.uplink
    assert cfg.delay.exact and not cfg.timed
    assert s.network.bounds_steps("uplink") == (4, 7)
    ch = Channel(cfg, 5000, np.random.default_rng(3), dt=s.network.control_period)
    assert ch.delay.dtype == np.int64 and set(np.unique(ch.delay)) == {4, 7}
    assert np.mean(ch.delay == 7) == pytest.approx(0.3, abs=0.02)
    # In float steps the same model is converted with the period: no longer exact.
    s2 = load_scenario(
        _scenario(tmp_path, {"kind": kind, "unit": "steps", "base": 4.0, "extra": 3}, "f.toml")
    )
    assert not s2.network.uplink.delay.exact and s2.network.bounds_steps("uplink") == (4, 7)


def test_a_plugin_runs_in_the_closed_loop(tmp_path, kind):
    from testbed.sim.experiment import run_scenario

    path = _scenario(tmp_path, {"kind": kind, "unit": "steps", "base": 4, "extra": 3})
    result = run_scenario(str(path), "proposed", seed=0, write=False, rerun=False)
    d = result.runlog.frame["d_O"].to_numpy()
    assert set(np.unique(d[d >= 0])) <= {4, 5, 6, 7}


@pytest.mark.parametrize(
    ("table", "expect"),
    [
        (
            {"base": 0.1},
            r"network\.uplink\.delay\.extra: missing required key \(Retransmit needs base, "
            r"extra\)",
        ),
        (
            {"base": 0.1, "extra": 0.1, "jitter": 1},
            r"network\.uplink\.delay\.jitter: unknown key; allowed keys are base, cap, extra, "
            r"floor, kind, p, unit",
        ),
        (
            {"base": 0.1, "extra": 0.1, "p": 2.0},
            r"network\.uplink\.delay\.p: must be a probability in \[0, 1\], got 2\.0",
        ),
        ({"base": 0.1, "extra": "x"}, r"network\.uplink\.delay\.extra: must be a number, got 'x'"),
        (
            {"base": 0.1, "extra": 0.1, "unit": "ms"},
            r"network\.uplink\.delay\.unit: got 'ms'; allowed: s, steps",
        ),
    ],
)
def test_a_plugins_bad_table_names_the_file_and_the_key(tmp_path, kind, table, expect):
    path = _scenario(tmp_path, {"kind": kind, **table})
    with pytest.raises(BadInput, match=rf"^{path}: {expect}"):
        load_scenario(path)


@pytest.mark.parametrize(
    ("kind", "expect"),
    [
        ("models/missing.py:Retransmit", r"file .*missing\.py not found"),
        ("models/retransmit.py:Nope", r"has no attribute 'Nope'"),
        ("models/retransmit.py:np", r"is not a subclass of testbed\.network\.delays\.Delay"),
        ("no_such_module_x:Retransmit", r"no module named 'no_such_module_x'"),
        ("retransmitt", r"unknown delay model 'retransmitt'; allowed: constant, uniform"),
    ],
)
def test_a_bad_kind_is_refused_at_network_uplink_delay_kind(tmp_path, plugin_file, kind, expect):
    path = _scenario(tmp_path, {"kind": kind, "base": 0.1, "extra": 0.1})
    with pytest.raises(BadInput, match=rf"^{path}: network\.uplink\.delay\.kind: .*{expect}"):
        load_scenario(path)


def test_the_registry_lists_the_builtins_and_the_installed_kinds(entry_point, capsys):
    assert DELAYS.builtins[:2] == ("constant", "uniform") and "trace" in DELAYS.builtins
    assert DELAYS.registered() == {"retransmit": "tb_retransmit_plugin:Retransmit"}
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    rows = [
        line.split() for line in out.split("Delay models")[1].split("Loss models")[0].splitlines()
    ]
    assert ["retransmit", "entry", "point", "tb_retransmit_plugin:Retransmit"] in rows
    assert [r[:3] for r in rows if r[:1] == ["gamma"]] == [["gamma", "built-in", "loc"]]


def test_a_sweep_over_a_plugins_field_runs_in_worker_processes(tmp_path, kind, capsys):
    """The workers unpickle the scenario: a file's class loads again there by its kind."""
    import pandas as pd

    path = _scenario(tmp_path, {"kind": kind, "unit": "steps", "base": 4, "extra": 3})
    out = tmp_path / "sweep"
    argv = ["sweep", str(path), "--grid", "network.uplink.delay.extra=1,3", "--controllers",
            "proposed", "--seeds", "1", "--no-rerun", "--no-progress", "--workers", "2",
            "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    grid = pd.read_csv(out / "grid.csv")
    assert sorted(grid["network.uplink.delay.extra"]) == [1, 3]
    assert "failed" not in capsys.readouterr().err


LOSS_PLUGIN = """
from dataclasses import dataclass

import numpy as np

from testbed.errors import BadInput
from testbed.network.loss import Loss


@dataclass(frozen=True)
class EveryKth(Loss):
    k: int

    def __post_init__(self) -> None:
        if self.k < 2:
            raise BadInput(f"must be >= 2, got {self.k}", key=("k",))

    def draw(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return np.arange(n) % self.k == self.k - 1

    @property
    def loss_rate(self) -> float:
        return 1 / self.k
"""


def test_a_loss_model_of_ones_own_is_read_the_same_way(tmp_path):
    (tmp_path / "every_kth.py").write_text(LOSS_PLUGIN)
    delay = {"kind": "uniform", "low": 4, "high": 7}
    path = _scenario(tmp_path, delay)
    doc = tomllib.loads(path.read_text())
    doc["network"]["uplink"]["loss"] = {"kind": "every_kth.py:EveryKth", "k": 4}
    path.write_text(tomli_w.dumps(doc))
    s = load_scenario(path)
    cfg = s.network.uplink
    assert cfg.timed and cfg.exact  # a loss model puts it on the time axis, still on steps
    ch = Channel(cfg, 400, np.random.default_rng(0), dt=s.network.control_period)
    np.testing.assert_array_equal(ch.lost, np.arange(400) % 4 == 3)
    assert cfg.loss_model().to_dict() == {"kind": f"{tmp_path / 'every_kth.py'}:EveryKth", "k": 4}
    doc["network"]["uplink"]["loss"] = {"kind": "every_kth.py:EveryKth", "k": 1}
    path.write_text(tomli_w.dumps(doc))
    with pytest.raises(BadInput, match=rf"^{path}: network\.uplink\.loss\.k: must be >= 2, got 1$"):
        load_scenario(path)
    # The built-in Bernoulli by its table reads as the number it is written back as.
    doc["network"]["uplink"]["loss"] = {"kind": "bernoulli", "rate": 0.1}
    path.write_text(tomli_w.dumps(doc))
    assert load_scenario(path).network.uplink.loss == 0.1
