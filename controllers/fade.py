"""Lateral control fading out at low speed.

The lateral model's matrices grow like 1/v as v → 0 (the side-slip and yaw rows divide by v),
and a standing car cannot be steered back onto its path. Below ``v_on`` of measured speed the
steering command is therefore scaled down linearly, to 0 at ``v_off``, instead of being computed
from a model that divides by v.
"""

from __future__ import annotations

import math

__all__ = ["DEFAULT_FADE", "check_fade", "fade_factor"]

DEFAULT_FADE = (0.5, 1.5)  # [m/s] steering fully off below the first, fully on above the second


def check_fade(fade: tuple[float, float], name: str = "fade") -> tuple[float, float]:
    """``fade`` as two floats; ValueError naming ``name`` unless 0 <= v_off < v_on."""
    try:
        lo, hi = (float(x) for x in fade)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be two speeds [v_off, v_on] m/s, got {fade!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi <= 60):
        raise ValueError(f"{name}: must be two speeds 0 <= v_off < v_on <= 60 m/s, got {fade!r}")
    return lo, hi


def fade_factor(v: float, fade: tuple[float, float]) -> float:
    """The steering's scale at measured speed ``v`` [m/s]: 0 below fade[0], 1 above fade[1]."""
    lo, hi = fade
    if v >= hi:
        return 1.0
    if v <= lo:
        return 0.0
    return (v - lo) / (hi - lo)
