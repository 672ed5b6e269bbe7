"""Grid sweeps: one scenario with some of its keys swept over lists of values.

``testbed sweep SCENARIO --grid KEY=V1,V2,... [--grid ...]`` runs every combination of the
values (the Cartesian product of the grids). A key is a dotted path into the scenario file
(``network.uplink.delay.high``, ``network.downlink.loss``, ``plant.speed``, ``duration``); a
value is read as TOML (``0.1``, ``7``, ``"arrival"``, ``true``) and, failing that, as a bare
string. Each combination is the scenario *file* with those keys set, validated like any scenario
file, so keys the file leaves to their defaults (the told bounds, for one) follow the swept
value as they would if the user had edited the file. Each point is named
``<scenario>.g<index>`` (its values are columns of the summary).
"""

from __future__ import annotations

import copy
import itertools
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from testbed.config import Scenario
from testbed.config.io import resolve_scenario_path, scenario_from_dict
from testbed.errors import BadInput

__all__ = ["GridPoint", "expand_grid", "parse_grid"]


@dataclass(frozen=True)
class GridPoint:
    """One combination of a grid sweep.

    Attributes:
        scenario: the scenario with the values set.
        values: key → the value swept to, in the order of the grids.
    """

    scenario: Scenario
    values: dict[str, Any]


def _value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_grid(specs: list[str]) -> list[tuple[str, list[Any]]]:
    """``["KEY=V1,V2", ...]`` → [(key, [values])], checked for shape (not for keys).

    Raises:
        BadInput: a spec without ``=``, an empty key or value list, a key given twice.
    """
    out: list[tuple[str, list[Any]]] = []
    for spec in specs:
        key, sep, values = spec.partition("=")
        key = key.strip()
        if not sep or not key:
            raise BadInput(f"--grid {spec!r}: must be KEY=V1,V2,... (e.g. plant.speed=5,10)")
        items = [v.strip() for v in _split(values)]
        if not items or any(not v for v in items):
            raise BadInput(f"--grid {key}: needs a comma-separated list of values, got {values!r}")
        if any(key == k for k, _ in out):
            raise BadInput(f"--grid {key}: given twice; give each key once")
        out.append((key, [_value(v) for v in items]))
    return out


def _split(text: str) -> list[str]:
    """Split on commas outside brackets and quotes (a value may be a TOML list or table)."""
    parts, depth, quote, cur = [], 0, "", []
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append("".join(cur))
            cur = []
            continue
        cur.append(ch)
    parts.append("".join(cur))
    return parts


def _set(doc: dict[str, Any], key: str, value: Any, resolved: dict[str, Any]) -> None:
    parts = key.split(".")
    node, known = doc, resolved
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        in_doc = isinstance(node, dict) and part in node
        in_resolved = isinstance(known, dict) and part in known
        if not isinstance(node, dict):
            raise BadInput(f"--grid {key}: {'.'.join(parts[:i])} is not a table")
        if last:
            if not (in_doc or in_resolved):
                raise BadInput(_missing(key, parts[:i], node, known))
            node[part] = value
            return
        if not in_doc:
            if not in_resolved:
                raise BadInput(_missing(key, parts[:i], node, known))
            child = known[part]
            node[part] = copy.deepcopy(child) if isinstance(child, dict) else {}
        node = node[part]
        known = known.get(part, {}) if isinstance(known, dict) else {}


def _missing(key: str, prefix: list[str], node: Any, known: Any) -> str:
    where = ".".join(prefix) or "the scenario"
    keys = sorted(
        set(node if isinstance(node, dict) else {}) | set(known if isinstance(known, dict) else {})
    )
    return f"--grid {key}: no such key in {where}; keys there: {', '.join(keys)}"


def expand_grid(scenario: str | Path, specs: list[str]) -> list[GridPoint]:
    """Every combination of the grids applied to the scenario file, validated.

    Args:
        scenario: a shipped scenario name or a TOML path.
        specs: the ``--grid`` arguments.

    Raises:
        BadInput: a malformed spec, a key the scenario does not have, or a value the scenario
            refuses (the message names the key).
    """
    path = resolve_scenario_path(scenario)
    with path.open("rb") as fh:
        doc = tomllib.load(fh)
    base = scenario_from_dict(doc, str(path), base=path.resolve().parent)
    grids = parse_grid(specs)
    if math.prod(len(v) for _, v in grids) > 10_000:
        raise BadInput("--grid: more than 10000 combinations; sweep fewer values")
    resolved = base.to_dict()
    points = []
    for index, combo in enumerate(itertools.product(*(v for _, v in grids))):
        d = copy.deepcopy(doc)
        values = {}
        for (key, _), value in zip(grids, combo, strict=True):
            _set(d, key, value, resolved)
            values[key] = value
        d["name"] = f"{base.name}.g{index}"
        try:
            s = scenario_from_dict(d, str(path), base=path.resolve().parent)
        except ValueError as exc:
            shown = ", ".join(f"{k}={v!r}" for k, v in values.items())
            msg = str(exc).removeprefix(f"{path}: ")
            raise BadInput(f"--grid {shown}: {path}: {msg}") from None
        points.append(GridPoint(s, values))
    return points
