"""`testbed check-controller` and testbed.contracts: shipped controllers pass, broken ones fail by
name; the example package under examples/ is found by its entry point and sweeps beside proposed."""

from pathlib import Path

import pandas as pd
import pytest

from controllers.registry import CONTROLLER_NAMES, registered_controllers
from testbed.cli import main
from testbed.contracts import CHECKS, check_controller

BROKEN = """
import time
import numpy as np
from controllers.base import Controller


class _Base(Controller):
    def __init__(self, setup):
        super().__init__(setup.n_states)
        self.K = setup.gains.K_lqr

    def command(self, y, stamp):
        return 0.0 if stamp < 0 else float(self.K @ y)


class WrongType(_Base):
    def step(self, k, y, stamp):
        return np.array([self.command(y, stamp), 0.0])


class NaNOutput(_Base):
    def step(self, k, y, stamp):
        return float("nan") if k > 8 else self.command(y, stamp)


class NonDeterministic(_Base):
    def step(self, k, y, stamp):
        return self.command(y, stamp) + 1e-3 * np.random.default_rng().standard_normal()


class SteersOff(_Base):
    def step(self, k, y, stamp):
        return 0.1  # full left, whatever it sees: the car leaves the road


class RaisesFirst(_Base):
    def step(self, k, y, stamp):
        raise ZeroDivisionError("no packet yet")
"""


@pytest.fixture(scope="module")
def broken_file(tmp_path_factory) -> Path:
    f = tmp_path_factory.mktemp("broken") / "broken.py"
    f.write_text(BROKEN)
    return f


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_every_shipped_controller_passes(name):
    report = check_controller(name, duration=4.0)
    assert report.ok, report.text()
    assert [c.name for c in report.checks] == list(CHECKS)
    assert report.step_us_median > 0


@pytest.mark.parametrize(
    ("cls", "check", "says"),
    [
        ("WrongType", "step-types", "returned ndarray"),
        ("NaNOutput", "finite-output", "command nan"),
        ("NonDeterministic", "determinism", "different commands from step"),
        ("SteersOff", "tracks", "linear-sim (linear plant): run stopped, |y_L|"),
        ("RaisesFirst", "first-steps", "ZeroDivisionError: no packet yet"),
    ],
)
def test_broken_controllers_fail_naming_the_check(broken_file, cls, check, says, capsys):
    report = check_controller(f"{broken_file}:{cls}", duration=3.0)
    assert not report.ok and check in report.failed
    assert says in report.result(check).detail
    assert main(["check-controller", f"{broken_file}:{cls}", "--duration", "3"]) == 1
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("FAIL") and check in ln)
    assert says in line
    assert f"checks failed: {', '.join(report.failed)}" in out


def test_a_class_and_options_go_in_directly():
    from smith_controller import SmithPredictor

    report = check_controller(SmithPredictor, "paper-sim", options={"gain": "K"}, duration=3.0)
    assert report.ok, report.text()
    assert report.controller == "smith_controller.smith:SmithPredictor"
    assert report.scenario == "paper-sim"


def test_check_controller_bad_reference_is_exit_2(tmp_path, capsys):
    assert main(["check-controller", "no_such_module_q:X"]) == 2
    err = capsys.readouterr().err.strip()
    assert "no module named 'no_such_module_q'" in err and len(err.splitlines()) == 1
    assert main(["check-controller", "smith", "--set", "controller.options.gain=K_bad"]) == 2
    err = capsys.readouterr().err.strip()
    assert "gain: got 'K_bad'; allowed: K_lqr, K" in err
    assert err.startswith("testbed check-controller: error: --set controller.options.gain=K_bad:")
    assert main(["check-controller", "smith", "--set", "controller.options.horizon=3"]) == 2
    err = capsys.readouterr().err
    assert "--set controller.options.horizon=3: controller.options.horizon: not an option" in err
    assert ".toml" not in err  # the option is named, not the shipped scenario file


def test_the_example_package_is_listed_checked_and_sweeps_beside_proposed(tmp_path, capsys):
    found = {r.name: r for r in registered_controllers()}
    assert "smith" in found, "make install installs examples/smith-controller"
    assert found["smith"].value == "smith_controller.smith:SmithPredictor"
    assert found["smith"].distribution.startswith("testbed-smith-controller")
    assert main(["list"]) == 0
    listing = capsys.readouterr().out
    assert any(
        ln.split()[:2] == ["smith", "testbed-smith-controller"] for ln in listing.splitlines()
    )
    assert check_controller("smith", duration=3.0).ok
    out = tmp_path / "sweep"
    code = main(
        [
            "sweep",
            "linear-sim",
            "--controllers",
            "proposed,smith",
            "--seeds",
            "2",
            "--duration",
            "6",
            "--no-rerun",
            "--no-progress",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    summary = pd.read_csv(out / "summary.csv")
    assert sorted(set(summary.controller)) == ["proposed", "smith"]
    assert (summary.status == "ok").all()
    frame = pd.read_csv(out / "linear-sim" / "smith" / "seed-0" / "timeseries.csv")
    assert {"tel_horizon", "tel_pred_offset"} <= set(frame.columns)
