"""Grid sweeps: one scenario with some of its keys swept over lists of values.

``testbed sweep SCENARIO --grid KEY=V1,V2,... [--grid ...]`` runs every combination of the
values (the Cartesian product of the grids). A key is a dotted path into the scenario file
(``network.uplink.delay.high``, ``network.downlink.loss``, ``plant.speed``, ``duration``), the
key syntax of ``--set`` (:mod:`testbed.config.overrides`): any key of the schema, also one the
file leaves at its default (``network.uplink.duplicate``, ``controller.u_max``). A value is read
as TOML (``0.1``, ``7``, ``"arrival"``, ``true``) and, failing that, as a bare string. Each
combination is the scenario *file* with those keys set (after the ``--set`` ones), validated
like any scenario file, so keys the file leaves to their defaults (the told bounds, for one)
follow the swept value as they would if the user had edited the file. Each point is named
``<scenario>.g<index>`` (its values are columns of the summary).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from testbed.config import Scenario
from testbed.config.io import read_scenario_document, scenario_from_file
from testbed.config.overrides import (
    Assignment,
    assignment,
    check_disjoint,
    parse_assignments,
    split_top_level,
)
from testbed.errors import BadInput

__all__ = ["GRID_MAX", "GridPoint", "expand_grid", "grid_combinations", "parse_grid"]

GRID_MAX = 10_000  # combinations of one grid sweep


@dataclass(frozen=True)
class GridPoint:
    """One combination of a grid sweep.

    Attributes:
        scenario: the scenario with the values set.
        values: key → the value swept to, in the order of the grids.
    """

    scenario: Scenario
    values: dict[str, Any]


def parse_grid(specs: list[str]) -> list[tuple[str, list[Any]]]:
    """``["KEY=V1,V2", ...]`` → [(key, [values])], checked for shape (not for keys).

    Raises:
        BadInput: a spec without ``=``, an empty key or value list, a key given twice.
    """
    return [(key, [a.value for a in items]) for key, items in _grid_assignments(specs)]


def _grid_assignments(
    specs: Sequence[str], option: str = "--grid"
) -> list[tuple[str, list[Assignment]]]:
    """``["KEY=V1,V2", ...]`` → [(key, [one assignment per value])]."""
    out: list[tuple[str, list[Assignment]]] = []
    for spec in specs:
        key, sep, values = spec.partition("=")
        key = key.strip()
        if not sep or not key:
            raise BadInput(f"{option} {spec!r}: must be KEY=V1,V2,... (e.g. plant.speed=5,10)")
        parse_assignments([f"{key}=0"], option)  # the key's shape
        items = [v.strip() for v in split_top_level(values)]
        if not items or any(not v for v in items):
            raise BadInput(
                f"{option} {key}: needs a comma-separated list of values, got {values!r}"
            )
        if any(key == k for k, _ in out):
            raise BadInput(f"{option} {key}: given twice; give each key once")
        twice = next((v for i, v in enumerate(items) if v in items[:i]), None)
        if twice is not None:
            raise BadInput(f"{option} {key}: the value {twice!r} given twice; give each once")
        out.append((key, [assignment(key, v, option) for v in items]))
    return out


def grid_combinations(specs: Sequence[str], option: str = "--grid") -> list[list[Assignment]]:
    """Every combination of ``KEY=V1,V2`` specs: one assignment per key in each.

    Checked for shape only; the scenario that takes them (:func:`testbed.config.load_scenario`)
    checks the keys and values, naming ``option``.

    Raises:
        BadInput: a malformed spec, an empty value list, a key given twice (naming ``option``).
    """
    grids = _grid_assignments(specs, option)
    if math.prod(len(v) for _, v in grids) > GRID_MAX:
        raise BadInput(f"{option}: more than {GRID_MAX} combinations; give fewer values")
    return [list(combo) for combo in itertools.product(*(v for _, v in grids))]


def expand_grid(
    scenario: str | Path, specs: list[str], settings: Sequence[str] = ()
) -> list[GridPoint]:
    """Every combination of the grids applied to the scenario file, validated.

    Args:
        scenario: a shipped scenario name or a TOML path.
        specs: the ``--grid`` arguments.
        settings: the ``--set`` arguments, applied before the grid's keys.

    Raises:
        BadInput: a malformed spec, a key the schema does not have, a key in both ``--set`` and
            ``--grid``, or a value the scenario refuses (naming the option, the key and the
            value).
    """
    sets = parse_assignments(settings, "--set")
    grids = _grid_assignments(specs)
    check_disjoint(sets, [items[0] for _, items in grids])
    if math.prod(len(v) for _, v in grids) > GRID_MAX:
        raise BadInput(f"--grid: more than {GRID_MAX} combinations; sweep fewer values")
    path, doc = read_scenario_document(scenario)
    base = scenario_from_file(path, doc, sets)
    points = []
    for index, combo in enumerate(itertools.product(*(items for _, items in grids))):
        name = Assignment("name", f"{base.name}.g{index}", f"name={base.name}.g{index}", "--grid")
        s = scenario_from_file(path, doc, [*sets, *combo, name])
        points.append(GridPoint(s, {a.key: a.value for a in combo}))
    return points
