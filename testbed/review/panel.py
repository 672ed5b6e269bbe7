"""What a recording says in words: the run panel (Markdown) and the run's events.

The run panel names the scenario, plant, controller and seed, the delays the network drew from
and the bounds the controller was told, the gains and the run's metrics (every plot has its
own legend). The
events are the moments a reviewer must not miss: the step a run diverged at (with its reason),
any plant warning (MuJoCo's, or non-finite values) at the step it was raised, and a failure.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "FIRST_BLOCK_LINES",
    "MAIN_METRICS",
    "Event",
    "first_block",
    "run_events",
    "run_panel_markdown",
]

_TIME_RE = re.compile(r"t = ([0-9.eE+-]+) s")

# (metric key, label, unit, format) shown in the panel, when present.
_METRICS = (
    ("status", "status", "", "{}"),
    ("stop_reason", "stopped", "", "{}"),
    ("n_steps", "steps run", "", "{}"),
    ("mean_abs_y_L", "mean |y_L|", "m", "{:.4f}"),
    ("max_abs_y_L", "max |y_L|", "m", "{:.4f}"),
    ("rms_y_L", "rms y_L", "m", "{:.4f}"),
    ("mean_abs_psi_L", "mean |ψ_L|", "rad", "{:.4f}"),
    ("pred_rms_y_L", "prediction rms error of y_L", "m", "{:.4f}"),
    ("mean_d_O", "mean d^O", "steps", "{:.2f}"),
    ("max_d_O", "max d^O", "steps", "{}"),
    ("mean_d_I", "mean d^I", "steps", "{:.2f}"),
    ("max_d_I", "max d^I", "steps", "{}"),
    ("max_abs_steer", "max |δ|", "rad", "{:.4f}"),
    ("plant_warning", "plant warning", "", "{}"),
    ("error", "error", "", "{}"),
)


@dataclass(frozen=True)
class Event:
    """Something that happened at one control step.

    Attributes:
        step: the control step (0-based, within the run).
        level: Rerun text-log level: ``ERROR`` (divergence, failure) or ``WARN``.
        text: one line saying what happened.
    """

    step: int
    level: str
    text: str

    def __post_init__(self) -> None:
        if self.level not in ("ERROR", "WARN", "INFO"):
            raise ValueError(f"level: must be ERROR, WARN or INFO, got {self.level!r}")
        if self.step < 0:
            raise ValueError(f"step: must be >= 0, got {self.step}")


def _step_of(text: str, dt: float, n: int) -> int:
    """The step a warning names by its time ``t = … s``; the last step when it names none."""
    match = _TIME_RE.search(text)
    if match is None or not dt > 0:
        return n - 1
    try:
        t = float(match.group(1))
    except ValueError:
        return n - 1
    if not math.isfinite(t):
        return n - 1
    return int(min(max(math.floor(t / dt + 1e-9), 0), n - 1))


def run_events(
    meta: dict[str, Any], n_steps: int, metrics: dict[str, Any] | None = None
) -> list[Event]:
    """The events of a run, in step order.

    Args:
        meta: the RunLog's metadata (``diverged``, ``stop_reason``, ``plant_warning``, ``dt``).
        n_steps: rows of the run's frame (≥ 1).
        metrics: the run's metrics, for ``error`` (a plant or solver failure).

    Returns:
        A divergence event at the last step (``ERROR``, with the stop reason), a plant warning
        at the step its time falls in (``WARN``), and a failure at the last step (``ERROR``).
    """
    if n_steps < 1:
        return []
    dt = float(meta.get("dt", 0.0) or 0.0)
    events: list[Event] = []
    warning = str(meta.get("plant_warning") or "")
    if warning:
        events.append(Event(_step_of(warning, dt, n_steps), "WARN", f"plant warning: {warning}"))
    if meta.get("diverged"):
        reason = str(meta.get("stop_reason") or "") or "diverged"
        events.append(Event(n_steps - 1, "ERROR", f"diverged: {reason}; the run stops here"))
    error = str((metrics or {}).get("error") or "")
    if error:
        events.append(Event(n_steps - 1, "ERROR", f"failed: {error}"))
    return sorted(events, key=lambda e: e.step)


def _matrix(m: Any) -> str:
    a = np.atleast_2d(np.asarray(m, dtype=float))
    rows = ["[" + ", ".join(f"{v:.4g}" for v in row) + "]" for row in a]
    return rows[0] if len(rows) == 1 else "[" + ", ".join(rows) + "]"


def _delay_range(d: Any) -> str:
    """``uniform [4, 7] steps`` (a model in whole steps), ``gamma [20, inf] ms`` (in seconds)."""
    kind = d.to_dict().get("kind", "delay") if hasattr(d, "to_dict") else "delay"
    try:
        if d.exact:
            lo, hi = d.step_bounds()
            return f"{kind} [{lo}, {hi}] steps"
        lo, hi = d.bounds_s()
        return f"{kind} [{lo * 1e3:.4g}, {hi * 1e3:.4g}] ms"
    except (AttributeError, ValueError):  # in steps, not whole: its range needs the period
        return str(kind)


def _channel(cfg: Any) -> str:
    text = f"{_delay_range(cfg.delay)}, rule {getattr(cfg, 'rule', '?')}"
    loss = getattr(cfg, "loss", 0.0)
    return text + (f", loss {loss:g}" if loss else "")


# What each built-in controller does; the predictor-observers add their law and formulation.
_LAWS = {
    "lqr": "LQR state feedback on the delayed measurement",
    "mpc": "MPC on the delayed measurement",
    "mpc-delay-aware": "MPC predicting across the delays",
    "gonzalez": "predictor-observer (González et al.)",
    "proposed": "predictor-observer",
}
# The three main metrics of the first block: (key, label, unit).
MAIN_METRICS = (
    ("mean_abs_y_L", "mean |y_L|", "m"),
    ("max_abs_y_L", "max |y_L|", "m"),
    ("mean_abs_psi_L", "mean |ψ_L|", "rad"),
)
# The first block's lines, at most (the panel's width shows each on one line).
FIRST_BLOCK_LINES = 12
FIRST_BLOCK_WIDTH = 76


def _controller_line(meta: dict[str, Any], scenario: Any) -> str:
    name = str(meta.get("controller", "?"))
    base = name.split(".")[0]
    text = f"controller: {name}"
    law = _LAWS.get(base)
    if law is None and meta.get("controller_ref"):
        law = f"by reference {meta['controller_ref']}"
    if law:
        text += f", {law}"
    if scenario is not None and base in ("proposed", "gonzalez"):
        c = scenario.controller
        text += f", law {c.law}, formulation {c.formulation}"
    return text


def _delay_model(cfg: Any) -> str:
    loss = getattr(cfg, "loss", 0.0)
    return _delay_range(cfg.delay) + (f", loss {loss:g}" if loss else "")


def _bounds(meta: dict[str, Any], scenario: Any, which: str) -> str | None:
    if scenario is not None:
        b = getattr(scenario.controller, f"{which}_bounds")
        return f"[{b.low}, {b.high}]"
    value = meta.get(f"told_{which}_bounds")
    return None if value is None else f"[{value[0]}, {value[1]}]"


def _fmt(value: Any, fmt: str) -> str:
    try:
        return fmt.format(value)
    except (ValueError, TypeError):
        return str(value)


def first_block(
    meta: dict[str, Any],
    metrics: dict[str, Any] | None = None,
    scenario: Any = None,
    events: list[Event] | None = None,
) -> list[str]:
    """The run panel's first block: what the run is, in at most 12 short lines.

    Scenario, controller and seed (the title); the status; the controller's law (and a
    predictor-observer's formulation); vehicle, plant, speed and path; each channel's delay
    model with the bounds the controller was told; the three main metrics.

    Returns:
        Markdown lines (the title, a status paragraph, then list items).
    """
    source = metrics if metrics is not None else meta
    lines = [
        f"# {meta.get('scenario', 'run')} · {meta.get('controller', '?')} · "
        f"seed {meta.get('seed', 0)}"
    ]
    dt = float(meta.get("dt") or 0.0)
    n = source.get("n_steps", meta.get("n_steps"))
    planned = meta.get("n_steps_planned")
    status = str(source.get("status") or ("diverged" if meta.get("diverged") else "ok"))
    steps = f"{n} of {planned} steps" if planned is not None else f"{n} steps"
    if dt > 0 and n is not None:
        steps += f", {int(n) * dt:.1f} s"
    head = [e for e in events or [] if e.level == "ERROR"]
    if head:
        e = head[0]
        lines.append(f"**{status}** ({steps}): {e.text.split('; ')[0]}")
    else:
        lines.append(f"**{status}** ({steps})")
    lines.append(f"- {_controller_line(meta, scenario)}")
    if scenario is not None:
        summary = scenario.summary()
        lines.append(
            f"- vehicle {summary['vehicle']}, plant {summary['plant']}, {summary['speed']}, "
            f"path {summary['path']}"
        )
    elif meta.get("plant"):
        lines.append(f"- plant {meta['plant']}")
    for which, sym, channel, told in (
        ("d_O", "d^O", "uplink", "output"),
        ("d_I", "d^I", "downlink", "input"),
    ):
        bounds = _bounds(meta, scenario, told)
        h = "h^O" if which == "d_O" else "h^I"
        if scenario is not None:
            cfg = getattr(scenario.network, channel)
            text = f"- {sym} ({channel}): {_delay_model(cfg)}"
        else:
            mean, high = source.get(f"mean_{which}"), source.get(f"max_{which}")
            text = f"- {sym} ({channel})"
            if mean is not None:
                text += f": mean {_fmt(mean, '{:.2f}')}, max {high} steps"
        if bounds is not None:
            text += f"; told {h} ∈ {bounds}"
        lines.append(text)
    main = [
        f"{label} {_fmt(source[key], '{:.4f}')} {unit}"
        for key, label, unit in MAIN_METRICS
        if source.get(key) is not None
    ]
    if main:
        lines.append("- " + " · ".join(main))
    return lines


def run_panel_markdown(
    meta: dict[str, Any],
    metrics: dict[str, Any] | None = None,
    scenario: Any = None,
    events: list[Event] | None = None,
) -> str:
    """The run panel's Markdown: :func:`first_block`, a rule, then the details.

    Args:
        meta: the RunLog's metadata.
        metrics: the run's metrics (``testbed.sim.metrics.compute_metrics`` plus status).
        scenario: the run's :class:`testbed.config.Scenario`, for the plant, the network, the
            told delay bounds and the gains; without it the panel says what ``meta`` holds.
        events: the run's events.

    Returns:
        Markdown text.
    """
    lines = first_block(meta, metrics, scenario, events)
    lines += ["", "---", ""]
    for e in events or []:
        lines.append(f"**{e.level} at step {e.step}:** {e.text}")
        lines.append("")
    lines.append("## Metrics")
    source = metrics if metrics is not None else meta
    for key, label, unit, fmt in _METRICS:
        value = source.get(key)
        if value is None or value == "":
            continue
        lines.append(f"- {label}: {_fmt(value, fmt)} {unit}".rstrip())
    lines.append("")
    lines.append("## Set-up")
    if scenario is not None:
        summary = scenario.summary()
        lines.append(
            f"- plant: {summary['plant']}, vehicle {summary['vehicle']}, {summary['speed']}, "
            f"path {summary['path']}, T_c = {scenario.network.control_period:g} s, "
            f"{scenario.duration:g} s"
        )
        lines.append(f"- uplink d^O: {_channel(scenario.network.uplink)}")
        lines.append(f"- downlink d^I: {_channel(scenario.network.downlink)}")
        ob, ib = scenario.controller.output_bounds, scenario.controller.input_bounds
        lines.append(
            f"- bounds told to the controller: h^O ∈ [{ob.low}, {ob.high}], "
            f"h^I ∈ [{ib.low}, {ib.high}] steps"
        )
        g = scenario.controller.gains
        lines.append(f"- gains ({g.name or 'unnamed'}, {g.n_states} states):")
        lines.append(f"  - K_lqr = {_matrix(g.K_lqr)}")
        lines.append(f"  - K = {_matrix(g.K)}")
        lines.append(f"  - L = {_matrix(g.L)}")
    else:
        for key in ("plant", "dt", "n_steps_planned"):
            if key in meta:
                lines.append(f"- {key}: {meta[key]}")
    return "\n".join(lines) + "\n"
