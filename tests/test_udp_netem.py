"""The optional netem recipe: a namespace pair joined by veth, netem on each end (root only)."""

from __future__ import annotations

import json

import pytest

from testbed.errors import BadInput
from testbed.network.udp import netem


def test_the_recipe_shapes_each_direction_on_its_own_end():
    pair = netem.NetnsPair(tag="t1")
    cmds = netem.commands_up(pair, "delay 20ms 5ms", "delay 30ms loss 1%")
    shaping = [c for c in cmds if "netem" in c]
    assert shaping[0][3] == pair.vehicle_ns and pair.vehicle_dev in shaping[0]
    assert shaping[0][-3:] == ["delay", "20ms", "5ms"]
    assert shaping[1][3] == pair.cloud_ns and shaping[1][-4:] == ["delay", "30ms", "loss", "1%"]
    assert netem.commands_down(pair) == [
        ["ip", "netns", "del", "tb-veh-t1"],
        ["ip", "netns", "del", "tb-cld-t1"],
    ]
    with pytest.raises(BadInput, match="--uplink"):
        netem.commands_up(pair, "sleep 20ms", "delay 1ms")


def test_a_run_through_netem_measures_its_delays(tmp_path):
    reason = netem.unavailable()
    if reason:
        pytest.skip(f"netem unavailable here: {reason}")
    out = tmp_path / "run"
    code = netem.main(
        ["run", "paper-sim-near-zero", "--uplink", "delay 10ms", "--downlink", "delay 5ms",
         "--out", str(out),
         "--vehicle-args", "--plant linear --duration 2 --no-rerun --connect-timeout 20"]
    )  # fmt: skip
    assert code == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "ok"
    assert 10.0 <= m["udp_up_ms_median"] < 40.0
    assert 5.0 <= m["udp_down_ms_median"] < 35.0
