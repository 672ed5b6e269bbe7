"""Metrics of one run, computed from its :class:`testbed.sim.loop.RunLog`.

Tracking metrics are taken over every step the run lasted (a run that stopped early on
divergence is flagged ``diverged``; its means cover the steps before the stop):

* ``mean_abs_y_L`` [m], ``mean_abs_psi_L`` [rad] — the paper's Fig. 12 figures;
* ``max_abs_y_L`` [m], ``rms_y_L`` [m];
* ``diverged``, ``stop_reason``, ``plant_warning``, ``n_steps`` (steps run),
  ``n_steps_planned``;
* ``controller_step_us_median`` [µs] — the controller's wall time per step (machine-dependent,
  the one metric that is not deterministic);
* the delays seen: ``mean_d_O``, ``max_d_O``, ``mean_d_I``, ``max_d_I`` [steps];
* told bounds versus reality, per direction (``O``: d^O true, ``I``: d^I), when the run's
  meta holds the bounds the controllers were told: ``told_h2_O`` / ``told_h2_I``, the
  fraction of steps whose delay exceeded h2 (``exceed_frac_d_O``, ``exceed_frac_d_I``), the
  largest excess [steps] (``exceed_max_d_O``, ``exceed_max_d_I``, 0 when never) and the
  fraction below h1 (``below_frac_d_O``, ``below_frac_d_I``);
* the steering effort: ``mean_abs_u_cmd`` [rad], ``max_abs_steer`` [rad];
* where the controller predicts (``pred_*`` finite), the error of its prediction of the state at
  the actuation instant: the prediction made at step k is for the true state at step
  ``cmd_applied_step[k]``, when that command reached the actuator. ``pred_rms_<state>`` per
  state and ``pred_n`` (number of predictions compared); None where the controller makes no
  prediction (LQR, MPC).

With a speed profile (docs/speed.md; the frame then has ``v``, ``v_ref``, ``a_x``):

* ``speed_error_mean``, ``speed_error_max`` [m/s] — |v − v_ref|, the true speed against the plan
  at the same instant;
* ``jerk_rms``, ``jerk_max`` [m/s^3] — of the longitudinal acceleration a_x (its change per
  control period);
* ``mean_abs_y_L_<lo>-<hi>`` [m] — mean |y_L| over the steps whose planned speed lies in each
  band of :data:`SPEED_BANDS` (None where no step does);
* ``min_speed`` [m/s].

On a circuit (docs/extending.md, Circuits) the run adds ``laps``, ``lap_length`` [m] and
``lap_station`` [m] (:func:`testbed.plant.road.lap_metrics`, from the CG's track).

Values are plain Python numbers (JSON-ready); undefined ones are None, never NaN.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from testbed.plant.lateral_model import STATE_NAMES_4
from testbed.sim.loop import RunLog

__all__ = ["SPEED_BANDS", "TIMING_KEYS", "compute_metrics", "prediction_errors", "speed_metrics"]

# Bands of planned speed [m/s] the lateral error is reported in, lower bound inclusive.
SPEED_BANDS = ((0.0, 2.5), (2.5, 7.5), (7.5, 12.5), (12.5, 17.5), (17.5, 60.0))

# Keys whose values depend on the machine, not on the scenario and seed.
TIMING_KEYS = frozenset({"controller_step_us_median", "controller_step_us_p99", "wall_time_s"})


def _num(x: float | np.floating | None) -> float | None:
    """A finite float, or None."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def prediction_errors(frame: Any) -> dict[str, np.ndarray]:
    """Prediction errors at the actuation instant, per state.

    Args:
        frame: a RunLog frame (columns ``pred_*``, the true states, ``cmd_applied_step``).

    Returns:
        For each state with at least one finite prediction whose command reached the actuator:
        the errors pred − true (m,) [rad, rad/s, rad, m], in step order.
    """
    applied = frame["cmd_applied_step"].to_numpy()
    n = len(frame)
    ok = (applied >= 0) & (applied < n)
    out: dict[str, np.ndarray] = {}
    for name in STATE_NAMES_4:
        pred = frame[f"pred_{name}"].to_numpy(dtype=float)
        true = frame[name].to_numpy(dtype=float)
        rows = np.flatnonzero(ok & np.isfinite(pred))
        if rows.size == 0:
            continue
        err = pred[rows] - true[applied[rows]]
        err = err[np.isfinite(err)]
        if err.size:
            out[name] = err
    return out


@np.errstate(all="ignore")  # a run that overflowed is described, not warned about
def compute_metrics(runlog: RunLog) -> dict[str, Any]:
    """The metrics of one run (see the module docstring for the keys and units).

    Args:
        runlog: the run's log; an empty frame (a run that failed before its first step) gives
            None for every tracking metric and ``diverged`` True.
    """
    f = runlog.frame
    meta = runlog.meta
    n = len(f)
    m: dict[str, Any] = {
        "n_steps": int(n),
        "n_steps_planned": int(meta.get("n_steps_planned", n)),
        "diverged": bool(meta.get("diverged", False)) or n == 0,
        "stop_reason": str(meta.get("stop_reason", "")),
        "plant_warning": str(meta.get("plant_warning", "") or ""),
    }
    if n == 0:
        for key in (
            "mean_abs_y_L",
            "mean_abs_psi_L",
            "max_abs_y_L",
            "rms_y_L",
            "controller_step_us_median",
            "controller_step_us_p99",
        ):
            m[key] = None
        m["pred_n"] = 0
        return m
    y = f["y_L"].to_numpy(dtype=float)
    psi = f["psi_L"].to_numpy(dtype=float)
    with np.errstate(all="ignore"):
        m["mean_abs_y_L"] = _num(np.nanmean(np.abs(y))) if np.any(np.isfinite(y)) else None
        m["mean_abs_psi_L"] = _num(np.nanmean(np.abs(psi))) if np.any(np.isfinite(psi)) else None
        m["max_abs_y_L"] = _num(np.nanmax(np.abs(y))) if np.any(np.isfinite(y)) else None
        m["rms_y_L"] = _num(np.sqrt(np.nanmean(y**2))) if np.any(np.isfinite(y)) else None
    us = f["controller_us"].to_numpy(dtype=float)
    us = us[np.isfinite(us)]
    m["controller_step_us_median"] = _num(np.median(us)) if us.size else None
    m["controller_step_us_p99"] = _num(np.percentile(us, 99)) if us.size else None
    for col in ("d_O", "d_I"):
        d = f[col].to_numpy()
        d = d[d >= 0]
        m[f"mean_{col}"] = _num(d.mean()) if d.size else None
        m[f"max_{col}"] = int(d.max()) if d.size else None
    told = (("O", "d_O_true" if "d_O_true" in f else "d_O", "told_output_bounds"),
            ("I", "d_I", "told_input_bounds"))  # fmt: skip
    for tag, col, key in told:
        if key not in meta:
            continue
        h1, h2 = meta[key]
        d = f[col].to_numpy()
        d = d[d >= 0]
        m[f"told_h2_{tag}"] = int(h2)
        over = d[d > h2] - h2
        m[f"exceed_frac_d_{tag}"] = _num(over.size / d.size) if d.size else None
        m[f"exceed_max_d_{tag}"] = int(over.max()) if over.size else 0
        m[f"below_frac_d_{tag}"] = _num(np.count_nonzero(d < h1) / d.size) if d.size else None
    u = f["u_cmd"].to_numpy(dtype=float)
    steer = f["steer"].to_numpy(dtype=float)
    m["mean_abs_u_cmd"] = _num(np.nanmean(np.abs(u))) if np.any(np.isfinite(u)) else None
    m["max_abs_steer"] = _num(np.nanmax(np.abs(steer))) if np.any(np.isfinite(steer)) else None
    if "v_ref" in f.columns:
        m.update(speed_metrics(f, float(meta.get("dt", 0.05))))
    errors = prediction_errors(f)
    m["pred_n"] = int(max((e.size for e in errors.values()), default=0))
    for name in STATE_NAMES_4:
        e = errors.get(name)
        m[f"pred_rms_{name}"] = _num(np.sqrt(np.mean(e**2))) if e is not None else None
    return m


def speed_metrics(frame: Any, dt: float) -> dict[str, Any]:
    """Speed error, jerk and lateral error per speed band (see the module docstring).

    Args:
        frame: a RunLog frame with ``v``, ``v_ref``, ``a_x``, ``y_L``.
        dt: control period [s].
    """
    v = frame["v"].to_numpy(dtype=float)
    v_ref = frame["v_ref"].to_numpy(dtype=float)
    a_x = frame["a_x"].to_numpy(dtype=float)
    y = np.abs(frame["y_L"].to_numpy(dtype=float))
    err = np.abs(v - v_ref)
    err = err[np.isfinite(err)]
    jerk = np.diff(a_x) / dt
    jerk = jerk[np.isfinite(jerk)]
    out: dict[str, Any] = {
        "speed_error_mean": _num(err.mean()) if err.size else None,
        "speed_error_max": _num(err.max()) if err.size else None,
        "jerk_rms": _num(np.sqrt(np.mean(jerk**2))) if jerk.size else None,
        "jerk_max": _num(np.abs(jerk).max()) if jerk.size else None,
        "min_speed": _num(np.nanmin(v)) if np.any(np.isfinite(v)) else None,
    }
    for lo, hi in SPEED_BANDS:
        rows = (v_ref >= lo) & (v_ref < hi) & np.isfinite(y)
        out[f"mean_abs_y_L_{lo:g}-{hi:g}"] = _num(y[rows].mean()) if rows.any() else None
    return out
