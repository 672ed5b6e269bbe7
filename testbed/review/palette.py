"""One colour per meaning, the same in the Rerun recording, the video and the matplotlib figures.

A *meaning* is what a series is, whatever run, controller or vehicle it belongs to:

* **actual** — the plant's true state (and the road-wheel angle, the solid car, the driven path);
* **delayed** — the measurement a command was computed from (the delayed ghost car);
* **predicted** — the controller's prediction for the actuation instant (the predicted ghost);
* **reference** — the path to follow, and the zero of y_L and ψ_L, which are errors to it;
* **command** — the steering command u as the controller sent it;
* **applied** — the command the actuator applied (u after the downlink delay);
* **d_O**, **d_I** — the uplink (sensor → controller) and downlink (controller → actuator)
  delays [steps];
* **bound** — the delay bounds the controller was told (h^O, h^I), drawn as lines;
* **preview** — the preview point l_s ahead of the CG and its offset y_L;
* **event** — a divergence, a plant warning or a failure.

Identities (which controller, seed or vehicle) have colours of their own, in
:mod:`testbed.review.identities`, each far (CIEDE2000) from every colour here.

Every colour here has a WCAG contrast of at least 3:1 on each background it is drawn on
(:data:`BACKGROUNDS`: Rerun's dark views, the world views' night blue and the figures' white),
so its relative luminance is between about 0.11 and 0.30; meanings drawn in one view are at
least ΔE00 15 apart (``tests/test_palette.py`` checks all of this). The colours were found by a
search over the sRGB cube under those constraints, near the hues the run's reader expects
(orange delayed, blue predicted, green reference).
"""

from __future__ import annotations

from testbed.review.colour_science import RGB, contrast_ratio, hex_color, relative_luminance

__all__ = [
    "BACKGROUNDS",
    "FIGURE_BACKGROUND",
    "GHOST_ALPHA",
    "MEANINGS",
    "MEANING_GROUPS",
    "VIEWER_BACKGROUND",
    "WORLD_BACKGROUND",
    "WORLD_COLORS",
    "contrast_ratio",
    "hex_color",
    "meaning_hex",
    "relative_luminance",
]

# The background of Rerun's time-series and text views in its dark theme (sampled from a
# screenshot of the 0.41 viewer).
VIEWER_BACKGROUND: RGB = (13, 13, 13)
# The background of the recording's 3-D world and top-down views (set by its blueprint).
WORLD_BACKGROUND: RGB = (24, 30, 38)
# The figures' (and the video overlay's charts are drawn on a dark panel: VIEWER_BACKGROUND).
FIGURE_BACKGROUND: RGB = (255, 255, 255)
BACKGROUNDS: dict[str, RGB] = {
    "viewer": VIEWER_BACKGROUND,
    "world": WORLD_BACKGROUND,
    "figure": FIGURE_BACKGROUND,
}

MEANINGS: dict[str, RGB] = {
    "actual": (120, 105, 105),
    "delayed": (210, 105, 0),
    "predicted": (15, 120, 255),
    "reference": (15, 150, 45),
    "command": (150, 75, 240),
    "applied": (165, 105, 15),
    "d_O": (135, 150, 120),
    "d_I": (195, 15, 165),
    "bound": (120, 120, 120),
    "preview": (165, 135, 15),
    "event": (225, 45, 15),
}
# Meanings drawn together in one view (state plots, steering, delays, the world views): each
# pair within a group is at least ΔE00 15 apart.
MEANING_GROUPS: tuple[frozenset[str], ...] = (
    frozenset({"actual", "delayed", "predicted", "reference", "event"}),
    frozenset({"actual", "command", "applied"}),
    frozenset({"d_O", "d_I", "bound"}),
    frozenset({"actual", "delayed", "predicted", "reference", "preview"}),
)
# The road in the world view and the video (surfaces, not meanings).
WORLD_COLORS: dict[str, RGB] = {
    "asphalt": (62, 64, 68),
    "grass": (62, 105, 48),
    "marking": (235, 235, 235),
}
# Opacity (0…255) of the ghost cars at the delayed and predicted states.
GHOST_ALPHA = 90


def meaning_hex(meaning: str) -> str:
    """``#rrggbb`` of a meaning, for matplotlib."""
    return hex_color(MEANINGS[meaning])
