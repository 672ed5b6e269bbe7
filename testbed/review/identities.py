"""Colours for identities: which controller, seed or vehicle a series belongs to.

A set of identities (the controllers of a sweep, the seeds of one controller, the vehicles of
a fleet) takes the colours of :data:`IDENTITY_COLORS` in order; past its size the colours cycle
and the series are told apart by their labels (every series carries its name) and, where
:func:`identity_style` is used, a line style. Every colour here is at least CIEDE2000 ΔE 20 from
every other one and from every meaning colour (:mod:`testbed.review.palette`), and has at least
3:1 contrast on every background (``tests/test_palette.py``). The sRGB gamut at the luminance
that 3:1 on both black and white allows (about 0.11–0.30) holds only so many colours that far
apart: eleven meanings leave room for four identities.
"""

from __future__ import annotations

from collections.abc import Sequence

from testbed.review.colour_science import RGB, hex_color

__all__ = [
    "IDENTITY_COLORS",
    "IDENTITY_DASHES",
    "identity_color",
    "identity_hex",
    "identity_index",
    "identity_style",
]

# In the order that keeps the first three furthest apart (ΔE00 ≥ 26 between any two of them).
IDENTITY_COLORS: tuple[RGB, ...] = (
    (15, 150, 180),  # cyan
    (255, 15, 105),  # rose
    (165, 135, 180),  # lilac grey
    (0, 120, 105),  # teal
)
# matplotlib line styles, one per cycle through the colours.
IDENTITY_DASHES: tuple[str | tuple[int, tuple[int, ...]], ...] = ("-", "--", ":", "-.")


def identity_color(index: int) -> RGB:
    """The colour of the ``index``-th identity of a set (cycling past the set's size)."""
    return IDENTITY_COLORS[index % len(IDENTITY_COLORS)]


def identity_hex(index: int) -> str:
    """``#rrggbb`` of :func:`identity_color`, for matplotlib."""
    return hex_color(identity_color(index))


def identity_style(index: int) -> dict[str, object]:
    """The matplotlib ``color`` and ``ls`` of the ``index``-th identity.

    The colour, and past the colours' cycle a different dash, so that no two identities of one
    set look the same.
    """
    cycle = index // len(IDENTITY_COLORS)
    return {"color": identity_hex(index), "ls": IDENTITY_DASHES[cycle % len(IDENTITY_DASHES)]}


def identity_index(names: Sequence[str], name: str) -> int:
    """The place of ``name`` among a set's ``names`` (order of first appearance)."""
    return list(dict.fromkeys(names)).index(name)
