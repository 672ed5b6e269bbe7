"""The run's record: the one list of timeseries columns, and the recorder that fills them.

:data:`COLUMNS`, :data:`SPEED_COLUMNS` and :func:`telemetry_column` declare every column a
run's ``timeseries.csv`` can hold: its name, dtype, unit and meaning, in the file's order. The
in-process loop (:func:`testbed.sim.loop.run_closed_loop`) and the real-time vehicle
(:mod:`testbed.sim.realtime`) both fill one :class:`Recorder` per run, the readers
(:func:`read_timeseries`, the Rerun recording, the video) take their column names from here,
and ``docs/columns.md`` is :func:`columns_markdown` (``tests/test_recorder.py`` diffs them).

A recorder keeps the vector quantities of a step in 2-D blocks (one row per step: the true
state, the measurement, the prediction, the pose, the telemetry, the longitudinal state) and
each scalar in a Python list (a store into a list costs about half a store into a numpy array),
all pre-filled with the column's missing value (NaN, or -1 for a step or stamp). A step cut
short by an exception so leaves what it had recorded and the rest missing, and
:meth:`Recorder.frame` of the steps run is the timeseries of a partial run as of a complete one.
"""

from __future__ import annotations

import math
import os
import textwrap
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np
import pandas as pd

from controllers.base import TELEMETRY_NAME
from testbed.plant.lateral_model import STATE_NAMES_4

__all__ = [
    "COLUMNS",
    "SPEED_COLUMNS",
    "Column",
    "Recorder",
    "RunLog",
    "column",
    "column_names",
    "columns_markdown",
    "empty_frame",
    "read_timeseries",
    "run_columns",
    "telemetry_column",
]

_STATE_UNITS = {"beta": "rad", "r": "rad/s", "psi_L": "rad", "y_L": "m"}
_STATE_TEXT = {
    "beta": "side-slip angle β",
    "r": "yaw rate r",
    "psi_L": "heading error ψ_L at the preview point",
    "y_L": "lateral offset y_L at the preview point",
}
Dtype = Literal["int64", "float64"]  # of a timeseries column


@dataclass(frozen=True)
class Column:
    """One timeseries column.

    Attributes:
        name: the column's name in ``timeseries.csv``.
        dtype: ``int64`` (steps and stamps, -1 where none) or ``float64`` (NaN where none).
        unit: its unit (``steps``, ``s``, ``rad``, ...; empty for a pure number).
        description: what it holds, one sentence.
    """

    name: str
    dtype: Dtype
    unit: str
    description: str

    def __post_init__(self) -> None:
        if self.dtype not in get_args(Dtype):
            raise ValueError(f"dtype: got {self.dtype!r}; allowed: {', '.join(get_args(Dtype))}")

    @property
    def missing(self) -> float | int:
        """The value of a step that did not produce this column: -1 or NaN."""
        return -1 if self.dtype == "int64" else math.nan


def _states(prefix: str, what: str) -> tuple[Column, ...]:
    return tuple(
        Column(f"{prefix}{s}", "float64", _STATE_UNITS[s], f"{what}: {_STATE_TEXT[s]}")
        for s in STATE_NAMES_4
    )


COLUMNS: tuple[Column, ...] = (
    Column("step", "int64", "steps", "the control step k"),
    Column("time", "float64", "s", "k · T_c on the vehicle's clock"),
    *_states("", "the true state at t_k"),
    *_states("meas_", "the measurement the controller used (NaN before the first arrived)"),
    Column("meas_stamp", "int64", "steps", "the stamp (sampling step) of that measurement"),
    Column("d_O", "int64", "steps", "the output delay the controller read off the stamp"),
    Column(
        "d_O_true",
        "int64",
        "steps",
        "the true output delay k − meas_stamp (differs from d_O by the clock offset)",
    ),
    *_states("pred_", "the controller's prediction for the actuation instant"),
    Column("u_cmd", "float64", "rad", "the steering command the controller computed at step k"),
    Column("u_applied", "float64", "rad", "the steering command the actuator applied at step k"),
    Column("cmd_stamp", "int64", "steps", "the stamp of the applied command"),
    Column("d_I", "int64", "steps", "the input delay k − cmd_stamp"),
    Column(
        "cmd_applied_step",
        "int64",
        "steps",
        "the step at which step k's command first reached the actuator (-1 if never; with "
        "apply = 'arrival' the command at the period's first physics step)",
    ),
    Column("steer", "float64", "rad", "the road-wheel angle after the steering actuator"),
    Column("curvature", "float64", "1/m", "the planned road curvature at step k's station"),
    Column("pos_x", "float64", "m", "world x of the centre of gravity"),
    Column("pos_y", "float64", "m", "world y of the centre of gravity"),
    Column("yaw", "float64", "rad", "world yaw of the chassis"),
    Column("controller_us", "float64", "us", "wall time of the controller's step"),
)
"""The columns of every run, in the file's order."""

SPEED_COLUMNS: tuple[Column, ...] = (
    Column("v", "float64", "m/s", "the true forward speed"),
    Column("a_x", "float64", "m/s^2", "the true longitudinal acceleration"),
    Column("v_ref", "float64", "m/s", "the planned speed"),
    Column("a_ref", "float64", "m/s^2", "the planned acceleration"),
    Column("meas_v", "float64", "m/s", "the measured speed the cloud used"),
    Column("a_cmd", "float64", "m/s^2", "the cloud speed controller's acceleration demand"),
    Column("a_applied", "float64", "m/s^2", "the acceleration demand the actuator applied"),
    Column("steer_fade", "float64", "", "the factor the steering command was faded by"),
)
"""The columns of a run with a speed profile (docs/speed.md), after the telemetry."""

_BY_NAME = {c.name: c for c in (*COLUMNS, *SPEED_COLUMNS)}

# Where the recorder keeps each column that is not a list of its own: (block, index).
_BLOCKS: dict[str, tuple[str, int]] = {
    **{s: ("true", j) for j, s in enumerate(STATE_NAMES_4)},
    **{f"meas_{s}": ("meas", j) for j, s in enumerate(STATE_NAMES_4)},
    **{f"pred_{s}": ("pred", j) for j, s in enumerate(STATE_NAMES_4)},
    "pos_x": ("pose", 0),
    "pos_y": ("pose", 1),
    "yaw": ("pose", 2),
    "v": ("lon", 0),
    "a_x": ("lon", 1),
}
# Columns the recorder derives at the end, and those given per step before the run.
_DERIVED = ("step", "time", "cmd_applied_step")
_GIVEN = ("curvature", "v_ref", "a_ref")


def telemetry_column(name: str) -> Column:
    """The column ``tel_<name>`` of a controller's telemetry value ``name``."""
    return Column(f"tel_{name}", "float64", "", f"the controller's telemetry value '{name}'")


def column(name: str) -> Column:
    """The declared column ``name`` (``tel_*`` included).

    Raises:
        KeyError: no such column.
    """
    if name in _BY_NAME:
        return _BY_NAME[name]
    if name.startswith("tel_") and name[4:].isidentifier():
        return telemetry_column(name[4:])
    raise KeyError(f"no timeseries column {name!r} (docs/columns.md)")


def column_names(names: Iterable[str]) -> tuple[str, ...]:
    """``names`` as a tuple, each checked to be a declared column (KeyError otherwise)."""
    return tuple(column(n).name for n in names)


def run_columns(telemetry_names: Sequence[str] = (), speed: bool = False) -> tuple[Column, ...]:
    """The columns of one run, in order: :data:`COLUMNS`, ``tel_*``, :data:`SPEED_COLUMNS`."""
    return (
        *COLUMNS,
        *(telemetry_column(t) for t in telemetry_names),
        *(SPEED_COLUMNS if speed else ()),
    )


def empty_frame(telemetry_names: Sequence[str] = (), speed: bool = False) -> pd.DataFrame:
    """The frame of a run that stopped before its first step: every column, no row."""
    return pd.DataFrame(
        {c.name: np.empty(0, dtype=c.dtype) for c in run_columns(telemetry_names, speed)}
    )


def read_timeseries(run_dir: str | os.PathLike[str], columns: Sequence[str]) -> pd.DataFrame:
    """The listed columns of a run directory's per-step table (CSV or Parquet), in that order.

    Raises:
        KeyError: a name that is no declared column (a typo, not an old file, fails here).
        ValueError: a declared column the file does not hold.
    """
    names = list(column_names(columns))
    run_dir = Path(run_dir)
    if (run_dir / "timeseries.parquet").is_file():
        return pd.read_parquet(run_dir / "timeseries.parquet", columns=names)[names]
    dtypes = {n: column(n).dtype for n in names}
    return pd.read_csv(run_dir / "timeseries.csv", usecols=names, dtype=dtypes)[names]


def columns_markdown() -> str:
    """The column reference ``docs/columns.md`` (generated; ``tests/test_recorder.py``)."""
    intro = (
        "One row per control step of a run's `timeseries.csv` (docs/architecture.md §7), the "
        "same for a run in-process and over UDP; the columns are declared once, in "
        "`testbed/sim/recorder.py`. Integer columns hold -1 where there is no value, float "
        "columns NaN. A run that stopped early (divergence, a plant failure, an exception) "
        "has the rows of the steps it ran; the row of the step an exception ended holds what "
        "that step had recorded (the state; NaN for the command a controller did not return)."
    )
    lines = [
        "# Timeseries columns",
        "",
        "<!-- Generated by testbed.sim.recorder.columns_markdown(); do not edit by hand. -->",
        "",
        *textwrap.wrap(intro, 100, break_on_hyphens=False),
        "",
    ]

    def table(columns: Sequence[Column]) -> list[str]:
        out = ["| column | dtype | unit | meaning |", "|---|---|---|---|"]
        out += [f"| `{c.name}` | {c.dtype} | {c.unit} | {c.description} |" for c in columns]
        return out

    lines += table(COLUMNS)
    lines += [
        "",
        "Then one column per name a controller declares in `telemetry_names`:",
        "",
        *table([telemetry_column("<name>")]),
        "",
        "With a `[speed]` profile (docs/speed.md), after those:",
        "",
        *table(SPEED_COLUMNS),
        "",
    ]
    return "\n".join(lines)


@dataclass(frozen=True)
class RunLog:
    """The record of one closed-loop run.

    Attributes:
        frame: one row per control step run, the columns of docs/columns.md
            (:func:`run_columns`): :data:`COLUMNS`, then ``tel_<name>`` per name of the
            controller's ``telemetry_names`` (NaN where it published none), then
            :data:`SPEED_COLUMNS` with a speed profile.
        meta: scenario, controller, seed, diverged, divergence step, plant warning, …
        uplink: the uplink's packet log (see :meth:`testbed.network.channel.Channel.log`).
        downlink: the downlink's packet log.
        error_report: the text of the run directory's ``error.log`` when the run failed (the
            message, then the traceback of an exception); empty otherwise.
    """

    frame: pd.DataFrame
    meta: dict[str, Any] = field(default_factory=dict)
    uplink: pd.DataFrame | None = None
    downlink: pd.DataFrame | None = None
    error_report: str = ""

    def to_pandas(self) -> pd.DataFrame:
        """The per-step frame, with ``meta`` in ``attrs``."""
        df = self.frame.copy()
        df.attrs.update(self.meta)
        return df

    @property
    def diverged(self) -> bool:
        """Whether the run stopped on divergence or a numerical failure."""
        return bool(self.meta.get("diverged", False))


def _applied_steps(cmd_stamp: np.ndarray) -> np.ndarray:
    """``cmd_applied_step`` from the ``cmd_stamp`` column: the first application counts.

    A delay-line read can return to an older command later: only its first application counts.
    """
    out = np.full(len(cmd_stamp), -1, dtype=np.int64)
    applied = np.flatnonzero(cmd_stamp >= 0)
    first_stamps, first_index = np.unique(cmd_stamp[applied], return_index=True)
    out[first_stamps] = applied[first_index]
    return out


class Recorder:
    """One run's timeseries as the loop fills it, step by step.

    The loop stores row k of a block (``rec.true[k] = x``, ``rec.pred[k, idx] = p``) or item
    k of a scalar column (``rec.u_cmd[k] = u``); a caller that has a column's values at the
    end hands them over whole (:meth:`set`). :meth:`frame` puts the declared columns in order.

    Attributes:
        true, meas, pred: (n_steps, 4) [rad, rad/s, rad, m] the true state, the measurement
            the controller used, its prediction for the actuation instant.
        pose: (n_steps, 3) world x [m], y [m], yaw [rad].
        tel: (n_steps, len(telemetry_names)) the controller's telemetry.
        lon: (n_steps, 2) true speed v [m/s] and acceleration a_x [m/s^2] (speed runs only).
        meas_stamp, d_O, d_O_true, cmd_stamp, d_I: lists of n_steps ints [steps] (-1: none).
        u_cmd, u_applied, steer, controller_us: lists of n_steps floats [rad, rad, rad, µs].
        meas_v, a_cmd, a_applied, steer_fade: lists of n_steps floats (speed runs only).

    Args:
        n_steps: steps planned.
        dt: control period T_c [s].
        curvature: (n_steps,) planned curvature [1/m].
        telemetry_names: the controller's telemetry names (checked: distinct identifiers).
        speed: (v_ref, a_ref), each (n_steps,) [m/s, m/s^2], of a run with a speed profile;
            None for a run at constant speed.

    Raises:
        ValueError: telemetry names that are not distinct identifiers.
    """

    def __init__(
        self,
        n_steps: int,
        dt: float,
        curvature: np.ndarray,
        telemetry_names: Sequence[str] = (),
        speed: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        names = tuple(telemetry_names)
        bad = [t for t in names if not TELEMETRY_NAME.match(str(t))]
        if bad or len(set(names)) != len(names):
            raise ValueError(f"telemetry_names: must be distinct identifiers, got {list(names)}")
        self.n_steps, self.dt, self.telemetry_names = n_steps, dt, names
        self.columns = run_columns(names, speed is not None)
        nan = [math.nan] * n_steps
        self.true = np.full((n_steps, 4), np.nan)
        self.meas = np.full((n_steps, 4), np.nan)
        self.pred = np.full((n_steps, 4), np.nan)
        self.pose = np.full((n_steps, 3), np.nan)
        self.tel = np.full((n_steps, len(names)), np.nan)
        self.lon = np.full((n_steps, 2), np.nan)
        self.meas_stamp = [-1] * n_steps
        self.d_O = [-1] * n_steps
        self.d_O_true = [-1] * n_steps
        self.cmd_stamp = [-1] * n_steps
        self.d_I = [-1] * n_steps
        self.u_cmd = nan.copy()
        self.u_applied = nan.copy()
        self.steer = nan.copy()
        self.controller_us = nan.copy()
        self.meas_v = nan.copy()
        self.a_cmd = nan.copy()
        self.a_applied = nan.copy()
        self.steer_fade = nan.copy()
        self._given: dict[str, np.ndarray] = {"curvature": np.asarray(curvature, dtype=float)}
        if speed is not None:
            self._given["v_ref"] = np.asarray(speed[0], dtype=float)
            self._given["a_ref"] = np.asarray(speed[1], dtype=float)
        self._blocks = {
            "true": self.true,
            "meas": self.meas,
            "pred": self.pred,
            "pose": self.pose,
            "lon": self.lon,
        }
        self._tel_index = {f"tel_{t}": j for j, t in enumerate(names)}

    def set(self, name: str, values: np.ndarray | Sequence[float]) -> None:
        """Hand over the whole column ``name`` (n_steps values), as a ledger kept elsewhere.

        Raises:
            KeyError: ``name`` is not a column the recorder keeps as a list.
        """
        if name in _BLOCKS or name in _DERIVED or name in _GIVEN or name in self._tel_index:
            raise KeyError(f"{name}: not a scalar column of the recorder")
        if not isinstance(getattr(self, name, None), list):
            raise KeyError(f"{name}: no such scalar column")
        setattr(self, name, values)

    def _values(self, c: Column, last: int) -> Any:
        name = c.name
        if name in _BLOCKS:
            block, j = _BLOCKS[name]
            return self._blocks[block][:last, j]
        if name in self._tel_index:
            return self.tel[:last, self._tel_index[name]]
        if name in self._given:
            return self._given[name][:last]
        return getattr(self, name)[:last]

    def frame(self, last: int) -> pd.DataFrame:
        """The frame of the first ``last`` steps, the run's columns in their declared order."""
        cmd_stamp = np.asarray(self.cmd_stamp[:last], dtype=np.int64)
        derived = {
            "step": np.arange(last),
            "time": np.arange(last) * self.dt,
            "cmd_applied_step": _applied_steps(cmd_stamp),
        }
        return pd.DataFrame(
            {
                c.name: derived[c.name]
                if c.name in derived
                else np.asarray(self._values(c, last), dtype=c.dtype)
                for c in self.columns
            }
        )
