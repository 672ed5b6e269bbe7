"""A run that fails part-way keeps what it ran; a broken controller contract is named as such."""

import json
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from testbed.cli import main
from testbed.config import load_scenario
from testbed.sim import build
from testbed.sim.experiment import run_scenario
from testbed.sim.failure import ContractViolation, RunError
from testbed.sim.loop import run_closed_loop
from testbed.sim.recorder import COLUMNS

PLUGINS = textwrap.dedent(
    '''
    import numpy as np
    from controllers.base import Controller


    class RaisesAt50(Controller):
        """LQR on the delayed measurement that raises at step ``at``."""

        at = 50

        def __init__(self, setup):
            super().__init__(setup.n_states)
            self.K = np.asarray(setup.gains.K_lqr, dtype=float).ravel()

        def step(self, k, y, stamp):
            if k == self.at:
                raise RuntimeError(f"no solution at step {k}")  # raises here
            return float(self.K @ y) if stamp >= 0 else 0.0


    class DoesNotRaise(RaisesAt50):
        at = -1


    class ReturnsArray(Controller):
        """Returns K @ y, an array of shape (1,)."""

        def __init__(self, setup):
            super().__init__(setup.n_states)
            self.K = np.asarray(setup.gains.K_lqr, dtype=float).reshape(1, -1)

        def step(self, k, y, stamp):
            return self.K @ y
    '''
)
RAISE_LINE = next(i for i, t in enumerate(PLUGINS.splitlines(), 1) if "# raises here" in t)


@pytest.fixture
def plugins(tmp_path: Path) -> Path:
    path = tmp_path / "user" / "my_ctrl.py"
    path.parent.mkdir()
    path.write_text(PLUGINS)
    return path


def _scenario():
    return load_scenario("linear-sim").with_overrides(duration=4.0)  # 80 steps


def test_controller_raising_at_step_50_keeps_rows_0_to_50(plugins, tmp_path, capsys):
    out = tmp_path / "run"
    ref = f"{plugins}:RaisesAt50"
    code = main(
        ["run", "linear-sim", "-c", ref, "--duration", "4", "--no-rerun", "--out", str(out)]
    )
    assert code == 1
    where = f"{plugins}:{RAISE_LINE}"
    err = capsys.readouterr().err
    assert where in err and "RuntimeError: no solution at step 50" in err

    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "error" and metrics["n_steps"] == 51
    assert where in metrics["error"] and "RaisesAt50.step" in metrics["error"]
    log = (out / "error.log").read_text()
    assert where in log and "Traceback" in log and 'raise RuntimeError(f"no solution' in log

    ts = pd.read_csv(out / "timeseries.csv")
    assert list(ts.columns)[: len(COLUMNS)] == [c.name for c in COLUMNS]
    assert ts.step.tolist() == list(range(51))
    assert ts.iloc[:50].u_cmd.notna().all() and np.isnan(ts.u_cmd.iloc[50])
    assert ts[["beta", "r", "psi_L", "y_L", "pos_x", "pos_y", "yaw"]].iloc[50].notna().all()
    # The kept steps are those of the same controller that does not raise.
    full = run_scenario(_scenario(), f"{plugins}:DoesNotRaise", 0, write=False).runlog.frame
    cols = ["beta", "r", "psi_L", "y_L", "u_applied", "d_O", "d_I"]
    pd.testing.assert_frame_equal(ts[cols].iloc[:50], full[cols].iloc[:50], check_dtype=False)


def test_run_error_carries_the_partial_log(plugins):
    sc = _scenario()
    controller = build.controller(sc, f"{plugins}:RaisesAt50")
    with pytest.raises(RunError) as info:
        run_closed_loop(
            build.plant(sc), controller, sc.network.uplink, sc.network.downlink, sc.n_steps
        )
    exc = info.value
    assert exc.step == 50 and exc.where == f"{plugins}:{RAISE_LINE}"
    assert len(exc.runlog.frame) == 51 and exc.runlog.meta["n_steps"] == 51
    assert isinstance(exc.__cause__, RuntimeError)


def test_controller_returning_an_array_is_a_named_contract_violation(plugins, tmp_path, capsys):
    out = tmp_path / "run"
    ref = f"{plugins}:ReturnsArray"
    code = main(
        ["run", "linear-sim", "-c", ref, "--duration", "2", "--no-rerun", "--out", str(out)]
    )
    assert code == 1
    metrics = json.loads((out / "metrics.json").read_text())
    message = metrics["error"]
    assert message.startswith("controller contract: ReturnsArray.step")
    assert f"{plugins}:" in message and "shape (1,)" in message and "float(...)" in message
    assert "loop.py" not in message
    assert metrics["n_steps"] == 1 and "ReturnsArray.step" in (out / "error.log").read_text()
    assert "float(...)" in capsys.readouterr().err


def test_contract_violation_type(plugins):
    sc = _scenario()
    controller = build.controller(sc, f"{plugins}:ReturnsArray")
    with pytest.raises(RunError) as info:
        run_closed_loop(build.plant(sc), controller, sc.network.uplink, sc.network.downlink, 5)
    assert isinstance(info.value.__cause__, ContractViolation)
