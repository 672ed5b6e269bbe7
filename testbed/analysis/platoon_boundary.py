"""The string-stability boundary of a platoon, measured on runs and from Γ (docs/platoon.md).

For each constant delay of n steps each way (uplink and downlink, loop delay d = 2n), the
*measured* boundary is the smallest time gap h whose run keeps every follower's amplification
‖e_i‖₂ / ‖e_{i−1}‖₂ ≤ 1 without a collision, found by bisection on runs of the scenario with
that h (:func:`measure_boundary`); the *analytic* one is
:func:`testbed.analysis.string_stability.min_time_gap` of the same loop (plain CACC, the
scenario's T_c, τ, k_p, k_d). :func:`boundary_from_grid` reads the measured boundary off a
sweep's grid over ``platoon.time_gap`` instead (the smallest swept h whose runs are all stable,
per value of the other swept keys).
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from testbed.analysis.string_stability import CaccLoop, min_time_gap
from testbed.config import load_scenario
from testbed.config.overrides import Assignment
from testbed.config.schema import Scenario
from testbed.errors import BadInput
from testbed.network.delays import Constant
from testbed.sim.platoon import run_platoon

__all__ = [
    "H_MAX",
    "analytic_boundary",
    "boundary_from_grid",
    "constant_loop_delay",
    "measure_boundary",
    "with_delay",
]

H_MAX = 10.0  # [s] the largest time gap a bisection looks at: platoon.time_gap's largest


def _platoon(scenario: Scenario):
    if scenario.platoon is None:
        raise BadInput(
            "the string-stability boundary is a platoon's; allowed: a scenario with a "
            "[platoon] table",
            key=("platoon",),
            source=scenario.source or scenario.name,
        )
    return scenario.platoon


def constant_loop_delay(scenario: Scenario) -> int | None:
    """d^O + d^I [steps] when both links' delays are constant whole steps, else None."""
    dt = scenario.network.control_period
    total = 0
    for link in (scenario.network.uplink, scenario.network.downlink):
        d = link.delay
        if not isinstance(d, Constant):
            return None
        steps = d.value if d.unit == "steps" else d.value / dt
        if abs(steps - round(steps)) > 1e-9:
            return None
        total += round(steps)
    return total


def with_delay(
    scenario: str | os.PathLike[str],
    settings: Sequence[str | Assignment],
    steps: int,
    jitter: int = 0,
) -> Scenario:
    """The scenario file with a delay of ``steps`` (to ``steps + jitter``) on both links.

    Read again from the file with ``settings`` (``--set`` texts or assignments) and the two
    delays set, so that what follows the delays in the file (the told bounds left to their
    defaults) follows them here.

    Args:
        scenario: the scenario's name or file.
        settings: the keys to set.
        steps: n, each link's delay [steps].
        jitter: J >= 0: each link's delay uniform on the whole steps n … n + J instead
            (0: the constant n).

    Raises:
        BadInput: ``settings`` set a link's delay (this command sets it).
    """
    for item in settings:
        key = item.key if isinstance(item, Assignment) else item.partition("=")[0].strip()
        option = item.option if isinstance(item, Assignment) else "--set"
        if key.startswith(("network.uplink.delay", "network.downlink.delay")):
            raise BadInput(
                f"{option} {key}: the boundary sets both links' delays itself (--delays, "
                f"--jitter); allowed: {option} of any other key"
            )
        if key == "platoon.time_gap":
            raise BadInput(
                f"{option} {key}: the boundary bisects the time gap itself; allowed: "
                f"{option} of any other key (testbed sweep --grid {key}=... runs given ones)"
            )
    if jitter:
        delay = f"{{kind='uniform',low={int(steps)},high={int(steps + jitter)},unit='steps'}}"
    else:
        delay = f"{{kind='constant',value={int(steps)},unit='steps'}}"
    return load_scenario(
        scenario,
        [*settings, f"network.uplink.delay={delay}", f"network.downlink.delay={delay}"],
    )


def _loop(scenario: Scenario, delay: int) -> CaccLoop:
    pc = _platoon(scenario)
    return CaccLoop(scenario.network.control_period, pc.actuator_lag, pc.kp, pc.kd, delay)


def analytic_boundary(scenario: Scenario, delays: Sequence[int]) -> pd.DataFrame:
    """The analytic h* of plain CACC per loop delay [steps]: ``delay_steps``, ``delay_s``, ``h``."""
    dt = scenario.network.control_period
    rows = [{"delay_steps": d, "delay_s": d * dt, "h": _analytic(scenario, d)} for d in delays]
    return pd.DataFrame(rows, columns=["delay_steps", "delay_s", "h"])


def _analytic(scenario: Scenario, delay: int) -> float:
    """h* of plain CACC at ``delay`` steps; NaN when no h up to :data:`H_MAX` is stable."""
    try:
        return min_time_gap(_loop(scenario, delay), H_MAX)
    except ValueError:
        return float("nan")


def _stable(scenario: Scenario, h: float, seed: int | None) -> bool:
    pc = _platoon(scenario)
    sc = dataclasses.replace(scenario, platoon=dataclasses.replace(pc, time_gap=h))
    m = run_platoon(sc, seed).metrics
    return m["collisions"] == 0 and bool(m["string_stable"])


def measure_boundary(
    scenario: Scenario, guess: float, tol: float, seed: int | None = None
) -> tuple[float, float, int]:
    """The measured boundary of the scenario as it is: (h, h_low, runs).

    The bracket starts at [0.7, 1.3] × ``guess`` and widens (×0.5 down, ×2 up, h in
    [tol, :data:`H_MAX`]) until the lower end is string unstable and the upper stable; then
    bisection to a width ≤ ``tol``. ``h`` is the smallest stable h found (NaN when not even
    :data:`H_MAX` is), ``h_low`` the largest unstable one (NaN when even h = ``tol`` is stable).
    Assumes stability is monotone in h. A ``guess`` that is not a number > 0 starts at 1 s.
    """
    runs = 0

    def stable(h: float) -> bool:
        nonlocal runs
        runs += 1
        return _stable(scenario, h, seed)

    if not (math.isfinite(guess) and guess > 0):
        guess = 1.0
    low, high = 0.7 * guess, min(1.3 * guess, H_MAX)
    while not stable(high):
        if high >= H_MAX:
            return float("nan"), high, runs
        low, high = high, min(2.0 * high, H_MAX)
    while stable(low):
        high, low = low, 0.5 * low
        if low < tol:
            return high, float("nan"), runs
    while high - low > tol:
        mid = 0.5 * (low + high)
        low, high = (low, mid) if stable(mid) else (mid, high)
    return high, low, runs


def boundary_from_grid(
    frame: pd.DataFrame, keys: Sequence[str], delays: Mapping[str, int | None], dt: float
) -> pd.DataFrame:
    """The measured boundary read off a grid sweep over ``platoon.time_gap``.

    Args:
        frame: the grid frame (summary rows with one column per swept key).
        keys: the swept keys, ``platoon.time_gap`` among them.
        delays: scenario (grid point) name → its constant loop delay [steps] (None if not).
        dt: T_c [s].

    Returns:
        One row per value of the other swept keys: those values, ``delay_steps`` (None when the
        points' delays are not constant), ``delay_s`` (that delay [s]; when not constant, the
        runs' mean measured d^O + d^I of follower 1 [s]), ``h`` (the smallest swept h whose
        runs are all stable with no collision, NaN if none) and ``h_low`` (the largest
        unstable h below it, NaN if none).
    """
    h_key = "platoon.time_gap"
    others = [k for k in keys if k != h_key]
    groups: Any = frame.groupby(others, sort=False) if others else [((), frame)]
    rows = []
    for values, g in groups:
        values = values if isinstance(values, tuple) else (values,)
        coll = pd.to_numeric(g["collisions"], errors="coerce").fillna(1)
        ok = g["string_stable"].astype("boolean").fillna(False).astype(bool)
        g = g.assign(_ok=ok & (coll == 0) & (g["status"] != "error"))
        per_h = g.groupby(h_key)["_ok"].all().sort_index()
        stable = [float(h) for h, s in per_h.items() if s]
        h = min(stable) if stable else float("nan")
        below = [float(x) for x, s in per_h.items() if not s and (not stable or x < h)]
        d_steps = {delays.get(s) for s in g["scenario"]}
        measured = pd.to_numeric(g.get("mean_d_O_1"), errors="coerce") + pd.to_numeric(
            g.get("mean_d_I_1"), errors="coerce"
        )
        steps = d_steps.pop() if len(d_steps) == 1 else None
        rows.append(
            {
                **dict(zip(others, values, strict=True)),
                "delay_steps": steps,
                "delay_s": steps * dt if steps is not None else float(np.nanmean(measured)) * dt,
                "h": h,
                "h_low": max(below) if below else float("nan"),
            }
        )
    return pd.DataFrame(rows)
