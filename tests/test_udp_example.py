"""The plain-socket example controller (no testbed import) drives the vehicle over version 2."""

from __future__ import annotations

import json
import os
import secrets
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "plain_socket_controller.py"


def test_the_example_imports_nothing_of_the_testbed():
    source = EXAMPLE.read_text()
    imports = [line for line in source.splitlines() if line.startswith(("import", "from"))]
    assert imports == [
        "import argparse", "import hashlib", "import hmac", "import os", "import socket",
        "import struct", "import sys", "import tomllib",
    ]  # fmt: skip


@pytest.mark.parametrize(
    ("text", "names"),
    [
        ("[lateral]\nl_f = 1.1\n", "lateral.l_r is None; allowed: a number > 0 [m]"),
        ("[lateral]\nl_f = -1.1\nl_r = 1.25\n", "lateral.l_f is -1.1; allowed: a number > 0"),
        ("[lateral\n", "cannot be read as a vehicle file"),
    ],
)
def test_a_bad_vehicle_file_is_exit_2_naming_file_and_key(tmp_path, text, names):
    """The wheelbase comes from the vehicle file; a bad one is refused before any datagram."""
    vehicle = tmp_path / "car.toml"
    vehicle.write_text(text)
    env = {**os.environ, "TESTBED_UDP_KEY": secrets.token_hex(32)}
    ctl = subprocess.run(
        [sys.executable, str(EXAMPLE), "127.0.0.1:9", "--vehicle", str(vehicle)],
        capture_output=True, text=True, timeout=20, env=env,
    )  # fmt: skip
    assert ctl.returncode == 2
    lines = ctl.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"plain_socket_controller.py: --vehicle {vehicle}: ")
    assert names in ctl.stderr and "Traceback" not in ctl.stderr


def test_the_default_vehicle_file_gives_the_shipped_wheelbase():
    """Without --vehicle, the hatchback's file in the checkout: l_f + l_r = 2.35 m."""
    namespace = {"__file__": str(EXAMPLE), "__name__": "example"}
    exec(compile(EXAMPLE.read_text(), str(EXAMPLE), "exec"), namespace)
    assert namespace["read_wheelbase"](namespace["VEHICLE"]) == pytest.approx(2.35)


def test_plain_socket_controller_drives_the_lane_change(tmp_path):
    """Must show: the example drives the lane change over protocol version 2."""
    out = tmp_path / "run"
    key_file = tmp_path / "link.key"
    key = secrets.token_hex(32)
    key_file.write_text(key + "\n")
    key_file.chmod(0o600)
    env = {k: v for k, v in os.environ.items() if k != "TESTBED_UDP_KEY"}
    vehicle = subprocess.Popen(
        [sys.executable, "-m", "testbed.cli", "vehicle", "paper-sim-near-zero",
         "--listen", "127.0.0.1:0", "--speedup", "4", "--duration", "14", "--no-rerun",
         "--out", str(out), "--connect-timeout", "20", "--key-file", str(key_file)],
        stdout=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    try:
        first = vehicle.stdout.readline()
        assert first.startswith("listening on "), first
        address = first.split()[-1]
        ctl = subprocess.run(
            [sys.executable, str(EXAMPLE), address],
            capture_output=True, text=True, timeout=25, env={**env, "TESTBED_UDP_KEY": key},
        )  # fmt: skip
        assert ctl.returncode == 0, ctl.stderr
        assert "280 commands sent" in ctl.stdout
        assert vehicle.wait(timeout=20) == 0
    finally:
        vehicle.kill()
        vehicle.wait()
    m = json.loads((out / "metrics.json").read_text())
    assert m["controller"] == "plain-socket"
    assert m["status"] == "ok" and not m["diverged"] and m["n_steps"] == 280
    # Through the lane change (25 m to 55 m at 5 m/s) and back on the new lane.
    assert m["max_abs_y_L"] <= 1.0 + 1e-9  # never further off than the 1 m start
    assert m["mean_abs_y_L"] < 0.3
    assert m["rejected_total"] == 0, {k: v for k, v in m.items() if k.startswith("rejected")}
    assert m["commands_never"] == 0
    assert m["protocol_version"] == 2 and m["authenticated"] and m["end_reason"] == "completed"
