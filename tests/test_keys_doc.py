"""The key reference: docs/keys.md is the schema's declarations, and so is `testbed list --keys`."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from testbed.cli import main
from testbed.config.keys import key_rows, keys_markdown, keys_text
from testbed.config.schema import PlantConfig, Scenario
from testbed.errors import BadInput
from testbed.tables import Interval, key_info

ROOT = Path(__file__).resolve().parents[1]


def test_the_docs_key_table_is_the_generated_one():
    docs = (ROOT / "docs" / "keys.md").read_text()
    assert docs == keys_markdown(), (
        "docs/keys.md differs from testbed.config.keys.keys_markdown(); regenerate it: "
        "python -c 'from testbed.config.keys import keys_markdown as m; "
        'open("docs/keys.md", "w").write(m())\''
    )


def test_every_key_of_the_example_scenario_has_a_row_with_a_meaning():
    rows = {r.key: r for r in key_rows()}
    for key in ("plant.speed", "network.uplink", "speed.profile", "controller.mpc.u_max"):
        assert rows[key].doc, key
    assert rows["plant.speed"].unit == "m/s" and rows["plant.speed"].range == "(0, 60]"
    kinds = "one of mujoco, linear, point-mass, or package.module:Class"
    assert rows["plant.kind"].form.startswith(kinds)
    assert rows["road.path"].form.startswith("one of lane-change, iso-dlc, iso-3888-2, straight")
    assert all(r.doc for r in rows.values()), [k for k, r in rows.items() if not r.doc]


def test_list_keys_prints_the_same_rows(capsys):
    assert main(["list", "--keys"]) == 0
    out = capsys.readouterr().out
    assert out == keys_text() + "\n"
    assert "plant.physics_step" in out and "(0, 0.05]" in out


def test_the_declared_range_is_the_one_enforced():
    speed = key_info(PlantConfig, "speed").range
    assert speed == Interval(0, 60.0, True, False)
    PlantConfig(speed=60.0)
    for bad in (0.0, 60.5, float("nan")):
        with pytest.raises(BadInput) as err:
            PlantConfig(speed=bad)
        assert err.value.key == ("speed",) and "(0, 60] m/s" in err.value.detail


def test_an_int_is_a_number_and_a_literal_is_its_type():
    assert PlantConfig(speed=7).speed == 7.0 and isinstance(PlantConfig(speed=7).speed, float)
    with pytest.raises(BadInput, match=r"got 'wheels'; allowed: magic-formula, native"):
        PlantConfig(tyre="wheels")
    # A plant's kind is a registry's name: the built-ins, then the other forms.
    with pytest.raises(
        BadInput, match=r"unknown plant 'wheels'; allowed: mujoco, linear, point-mass, a name"
    ):
        PlantConfig(kind="wheels")
    with pytest.raises(BadInput, match=r"seed: must be an integer, got 1.5"):
        dataclasses.replace(Scenario(name="s"), seed=1.5)


@pytest.mark.parametrize(
    "text",
    ["0, 1]", "(1, 0)", "(a, 1]"],
)
def test_a_malformed_range_is_a_programming_error(text):
    with pytest.raises(TypeError, match="range"):
        Interval.parse(text)


def test_a_reader_that_leaves_early_is_no_failure(tmp_path):
    """``testbed list --keys | head``: exit 141 (as a killed pipe writer), nothing on stderr."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "testbed.cli", "list", "--keys"],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # before the command has printed anything: its write fails
    assert proc.wait(timeout=60) == 141
    assert proc.stderr.read() == b""
    assert not (tmp_path / "runs").exists()  # no error log written
