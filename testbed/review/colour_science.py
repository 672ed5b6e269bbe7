"""Colour arithmetic for the palettes: WCAG contrast and CIEDE2000 colour difference.

* :func:`relative_luminance` and :func:`contrast_ratio` are WCAG 2.x's (sRGB, D65).
* :func:`srgb_to_lab` converts 8-bit sRGB to CIELAB (D65 white, the CIE 1931 2° observer).
* :func:`ciede2000` is the CIEDE2000 colour difference ΔE00 as Sharma, Wu and Dalal state it
  ("The CIEDE2000 color-difference formula: implementation notes, supplementary test data, and
  mathematical observations", Color Res. Appl. 30(1), 2005), equations (1)-(22), with
  k_L = k_C = k_H = 1. Their notes are followed where implementations go wrong: the mean hue
  and the hue difference of a pair where one chroma is zero, and the mean hue when the two
  hues are more than 180° apart.
"""

from __future__ import annotations

import math

__all__ = ["RGB", "ciede2000", "contrast_ratio", "hex_color", "relative_luminance", "srgb_to_lab"]

RGB = tuple[int, int, int]
Lab = tuple[float, float, float]

# D65 reference white, Y = 100 (CIE 1931 2° observer).
_WHITE = (95.047, 100.0, 108.883)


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


def srgb_to_lab(rgb: RGB) -> Lab:
    """CIELAB (L*, a*, b*) of an 8-bit sRGB colour, D65 white."""
    r, g, b = (_linear(int(c)) for c in rgb[:3])
    xyz = (
        100.0 * (0.4124564 * r + 0.3575761 * g + 0.1804375 * b),
        100.0 * (0.2126729 * r + 0.7151522 * g + 0.0721750 * b),
        100.0 * (0.0193339 * r + 0.1191920 * g + 0.9503041 * b),
    )

    def f(t: float) -> float:
        return t ** (1 / 3) if t > (6 / 29) ** 3 else t / (3 * (6 / 29) ** 2) + 4 / 29

    fx, fy, fz = (f(v / w) for v, w in zip(xyz, _WHITE, strict=True))
    return (116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz))


def ciede2000(lab1: Lab, lab2: Lab) -> float:
    """The CIEDE2000 colour difference ΔE00 of two CIELAB colours (k_L = k_C = k_H = 1).

    Args:
        lab1: (L*, a*, b*) of the first colour.
        lab2: (L*, a*, b*) of the second.

    Returns:
        ΔE00 ≥ 0 (symmetric in its arguments).
    """
    l1, a1, b1 = lab1
    l2, a2, b2 = lab2
    # (2)-(6): a* rescaled by the chroma-dependent G, then C' and h'.
    c_mean = (math.hypot(a1, b1) + math.hypot(a2, b2)) / 2
    g = 0.5 * (1 - math.sqrt(c_mean**7 / (c_mean**7 + 25.0**7)))
    a1p, a2p = (1 + g) * a1, (1 + g) * a2
    c1p, c2p = math.hypot(a1p, b1), math.hypot(a2p, b2)

    def hue(b: float, ap: float) -> float:
        return 0.0 if b == 0 and ap == 0 else math.degrees(math.atan2(b, ap)) % 360.0

    h1p, h2p = hue(b1, a1p), hue(b2, a2p)
    # (8)-(10): differences; the hue difference is zero when either chroma is.
    dlp, dcp = l2 - l1, c2p - c1p
    if c1p * c2p == 0:
        dhp = 0.0
    else:
        dhp = h2p - h1p
        if dhp > 180:
            dhp -= 360
        elif dhp < -180:
            dhp += 360
    d_hp = 2 * math.sqrt(c1p * c2p) * math.sin(math.radians(dhp) / 2)
    # (12)-(14): means; the mean hue of a pair with a zero chroma is the sum of the hues.
    lp_mean, cp_mean = (l1 + l2) / 2, (c1p + c2p) / 2
    if c1p * c2p == 0:
        hp_mean = h1p + h2p
    elif abs(h1p - h2p) <= 180:
        hp_mean = (h1p + h2p) / 2
    elif h1p + h2p < 360:
        hp_mean = (h1p + h2p + 360) / 2
    else:
        hp_mean = (h1p + h2p - 360) / 2
    # (15)-(22): weights and the rotation term.
    t = (
        1
        - 0.17 * math.cos(math.radians(hp_mean - 30))
        + 0.24 * math.cos(math.radians(2 * hp_mean))
        + 0.32 * math.cos(math.radians(3 * hp_mean + 6))
        - 0.20 * math.cos(math.radians(4 * hp_mean - 63))
    )
    d_theta = 30 * math.exp(-(((hp_mean - 275) / 25) ** 2))
    r_c = 2 * math.sqrt(cp_mean**7 / (cp_mean**7 + 25.0**7))
    s_l = 1 + 0.015 * (lp_mean - 50) ** 2 / math.sqrt(20 + (lp_mean - 50) ** 2)
    s_c = 1 + 0.045 * cp_mean
    s_h = 1 + 0.015 * cp_mean * t
    r_t = -math.sin(math.radians(2 * d_theta)) * r_c
    tl, tc, th = dlp / s_l, dcp / s_c, d_hp / s_h
    return math.sqrt(tl**2 + tc**2 + th**2 + r_t * tc * th)
