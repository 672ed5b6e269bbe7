"""One colour per meaning, the same in the Rerun recording, the video overlay and the figures.

The four signals a reviewer compares are each one colour everywhere:

* **actual** — the true state of the plant (white);
* **delayed** — the measurement a command was computed from, or a command on its way (orange);
* **predicted** — the controller's prediction for the actuation instant (sky blue);
* **reference** — the path to follow (green).

The rest (the two delays, the command, events) have colours of their own. All are chosen from
the Okabe–Ito palette, which stays distinguishable under the common colour-vision deficiencies,
and every one has a contrast of at least 3:1 against the viewer's dark background (WCAG 2.x
relative luminance; :func:`contrast_ratio`).
"""

from __future__ import annotations

__all__ = [
    "COLORS",
    "COLOR_NAMES",
    "VIEWER_BACKGROUND",
    "contrast_ratio",
    "hex_color",
    "relative_luminance",
]

RGB = tuple[int, int, int]

# The background of Rerun's time-series and text views in its dark theme (sampled from a
# screenshot of the 0.41 viewer, docs/figures/review-run.png).
VIEWER_BACKGROUND: RGB = (13, 13, 13)

COLORS: dict[str, RGB] = {
    "actual": (240, 240, 240),
    "delayed": (230, 159, 0),
    "predicted": (86, 180, 233),
    "reference": (0, 200, 130),
    "d_O": (240, 228, 66),
    "d_I": (204, 121, 167),
    "command": (190, 150, 255),
    "event": (255, 70, 70),
    "preview": (240, 228, 66),
    "path": (255, 255, 255),
}
# The road in the world view and the video.
WORLD_COLORS: dict[str, RGB] = {
    "asphalt": (62, 64, 68),
    "grass": (62, 105, 48),
    "marking": (235, 235, 235),
}
# Opacity (0…255) of the ghost cars at the delayed and predicted states.
GHOST_ALPHA = 70

# How the key in the run panel names each colour.
COLOR_NAMES: dict[str, str] = {
    "actual": "white",
    "delayed": "orange",
    "predicted": "sky blue",
    "reference": "green",
    "d_O": "yellow",
    "d_I": "pink",
    "command": "lilac",
    "event": "red",
}


def _linear(channel: int) -> float:
    c = channel / 255.0
    return c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4


def relative_luminance(rgb: RGB) -> float:
    """WCAG relative luminance of an sRGB colour (0 black … 1 white)."""
    r, g, b = (_linear(int(c)) for c in rgb[:3])
    return 0.2126 * r + 0.7152 * g + 0.0722 * b


def contrast_ratio(a: RGB, b: RGB) -> float:
    """WCAG contrast ratio of two colours, 1 (same) … 21 (black on white)."""
    la, lb = sorted((relative_luminance(a), relative_luminance(b)), reverse=True)
    return (la + 0.05) / (lb + 0.05)


def hex_color(rgb: RGB) -> str:
    """``#rrggbb`` for matplotlib and text."""
    return "#{:02x}{:02x}{:02x}".format(*(int(c) for c in rgb[:3]))
