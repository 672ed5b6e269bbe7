"""``testbed sweep SCENARIO --grid KEY=V1,V2``: any scenario key swept, a report per metric."""

import pandas as pd
import pytest

from testbed.cli import main
from testbed.errors import BadInput
from testbed.sim.grid import expand_grid, parse_grid


def test_grid_expands_the_product_and_keeps_the_file_defaults():
    points = expand_grid(
        "linear-sim", ["network.uplink.delay.high=7,9", "network.downlink.loss=0,0.1"]
    )
    assert len(points) == 4
    highs = [p.scenario.network.bounds_steps("uplink")[1] for p in points]
    assert highs == [7, 7, 9, 9]
    assert [p.scenario.network.downlink.loss for p in points] == [0, 0.1, 0, 0.1]
    assert [p.values["network.downlink.loss"] for p in points] == [0, 0.1, 0, 0.1]
    assert len({p.scenario.name for p in points}) == 4


def test_grid_sets_keys_the_file_leaves_to_defaults():
    (p,) = expand_grid("linear-sim", ["network.clock.offset=0.1"])
    assert p.scenario.network.clock.offset == 0.1


@pytest.mark.parametrize(
    ("spec", "expect"),
    [
        (
            "network.uplink.dealy.high=3,4",
            r"--grid network.uplink.dealy.high=3: network.uplink"
            r".dealy: unknown key; allowed keys are apply, compute, delay, duplicate, loss, rule",
        ),
        ("plant.sped=5", "--grid plant.sped=5: plant.sped: unknown key; allowed keys are kind"),
        ("network.uplink.loss=0.1,1.5", "network.uplink.loss: must be a probability"),
        ("plant.speed", "must be KEY=V1,V2"),
        ("plant.speed=", "needs a comma-separated list"),
    ],
)
def test_bad_grids_name_the_key(spec, expect):
    with pytest.raises(BadInput, match=expect):
        expand_grid("linear-sim", [spec])


def test_parse_grid_reads_toml_values():
    assert parse_grid(['network.downlink.apply="arrival",tick', "plant.speed=5,7.5"]) == [
        ("network.downlink.apply", ["arrival", "tick"]),
        ("plant.speed", [5, 7.5]),
    ]


def test_grid_sweep_command_writes_the_report(tmp_path, capsys):
    out = tmp_path / "g"
    argv = ["sweep", "linear-sim", "--grid", "network.uplink.delay.high=7,12", "--controllers",
            "lqr,proposed", "--seeds", "2", "--duration", "4", "--no-rerun", "--no-progress",
            "--workers", "1", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "grid.png" in printed
    grid = pd.read_csv(out / "grid.csv")
    assert sorted(grid["network.uplink.delay.high"].unique()) == [7, 12]
    assert len(grid) == 2 * 2 * 2
    assert (out / "grid.png").stat().st_size > 10_000 and (out / "grid.md").is_file()


def test_a_bad_grid_key_exits_2_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "g"
    code = main(["sweep", "linear-sim", "--grid", "network.nope=1,2", "--out", str(out)])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "network.nope" in err
    assert not out.exists()
