"""The one recorder: its columns are the runs', the readers' and the docs' column table."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from testbed.config import load_scenario
from testbed.review.recording import REQUIRED_COLUMNS
from testbed.sim.experiment import run_scenario
from testbed.sim.recorder import (
    COLUMNS,
    SPEED_COLUMNS,
    Recorder,
    column,
    columns_markdown,
    read_timeseries,
    run_columns,
)

ROOT = Path(__file__).resolve().parents[1]


def test_the_docs_column_table_is_the_generated_one():
    docs = (ROOT / "docs" / "columns.md").read_text()
    assert docs == columns_markdown(), (
        "docs/columns.md differs from testbed.sim.recorder.columns_markdown(); regenerate it: "
        "python -c 'from testbed.sim.recorder import columns_markdown as m; "
        'open("docs/columns.md", "w").write(m())\''
    )


def test_every_column_is_declared_once_with_a_unit_and_a_meaning():
    names = [c.name for c in (*COLUMNS, *SPEED_COLUMNS)]
    assert len(names) == len(set(names))
    assert all(c.description and c.dtype in ("int64", "float64") for c in COLUMNS)
    assert set(REQUIRED_COLUMNS) <= set(names)
    with pytest.raises(KeyError, match="no timeseries column 'y_l'"):
        column("y_l")
    assert column("tel_gain").dtype == "float64"


def test_a_run_writes_exactly_the_declared_columns_and_dtypes(tmp_path):
    out = tmp_path / "run"
    result = run_scenario(load_scenario("linear-sim"), "proposed", 1, out, rerun=False)
    frame = result.runlog.frame
    declared = run_columns(frame.columns[len(COLUMNS) :].str.removeprefix("tel_").tolist())
    assert [c.name for c in declared] == list(frame.columns)
    assert [c.dtype for c in declared] == [str(t) for t in frame.dtypes]
    back = read_timeseries(out, ["step", "d_O", "y_L"])
    assert [str(t) for t in back.dtypes] == ["int64", "int64", "float64"]
    np.testing.assert_array_equal(back.y_L, frame.y_L)
    with pytest.raises(KeyError, match="pos_z"):
        read_timeseries(out, ["pos_z"])


def test_a_step_cut_short_keeps_what_it_recorded_and_missing_values_elsewhere():
    rec = Recorder(5, 0.1, np.linspace(0, 0.01, 5), ("gain",), (np.ones(5), np.zeros(5)))
    for k in range(3):
        rec.true[k] = (k, k, k, k)
        rec.cmd_stamp[k], rec.d_I[k] = k, 0
        rec.u_cmd[k] = 0.1 * k
        rec.tel[k, 0] = 2.0
    rec.u_cmd[2] = np.nan  # step 2 raised in the controller
    frame = rec.frame(3)
    assert list(frame.columns) == [c.name for c in run_columns(("gain",), speed=True)]
    assert frame.step.tolist() == [0, 1, 2] and frame.time.tolist() == [0.0, 0.1, 0.2]
    assert frame.cmd_applied_step.tolist() == [0, 1, 2]
    assert frame.meas_stamp.tolist() == [-1, -1, -1] and frame.meas_y_L.isna().all()
    assert np.isnan(frame.u_cmd[2]) and frame.y_L[2] == 2 and frame.tel_gain.tolist() == [2] * 3
    assert frame.v_ref.tolist() == [1.0] * 3 and frame.v.isna().all()
    pd.testing.assert_frame_equal(rec.frame(0), frame.iloc[:0])


def test_telemetry_names_must_be_distinct_identifiers():
    with pytest.raises(ValueError, match="telemetry_names"):
        Recorder(3, 0.1, np.zeros(3), ("a", "a"))
    with pytest.raises(ValueError, match="telemetry_names"):
        Recorder(3, 0.1, np.zeros(3), ("not a name",))
