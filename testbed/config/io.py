"""Scenario files: TOML → a validated :class:`~testbed.config.schema.Scenario`, and back.

Shipped scenarios live in ``testbed/config/scenarios/``; a user's scenario is any TOML file of
the shape documented in :mod:`testbed.config.schema`. Relative paths inside a scenario file are
taken relative to that file. Every key is checked: an unknown key, a wrong type or a value out
of range is an error naming the file, the key and what is allowed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from testbed.config.params import read_toml
from testbed.config.schema import Scenario
from testbed.config.tables import from_table
from testbed.errors import BadInput

SCENARIOS_DIR = Path(__file__).resolve().parent / "scenarios"


def scenario_from_dict(
    data: dict[str, Any], source: str = "<dict>", base: Path | None = None
) -> Scenario:
    """Build a :class:`Scenario` from a parsed TOML document.

    The keys and their types are the dataclasses' own (:mod:`testbed.config.tables`); ``name``
    defaults to the stem of ``source``.

    Args:
        data: the document (see :mod:`testbed.config.schema` for its shape).
        source: where it came from, for error messages (a file path).
        base: directory relative paths in the document are taken from.

    Raises:
        BadInput: ``"<source>: <key>: <problem>; allowed ..."``.
    """
    if isinstance(data, dict) and "name" not in data:
        data = {"name": Path(source).stem, **data}
    try:
        return from_table(Scenario, data, "", base, source=source)
    except ValueError as exc:
        msg = str(exc)
        raise BadInput(msg if msg.startswith(source) else f"{source}: {msg}") from None


def shipped_scenarios() -> list[str]:
    """Names of the shipped scenarios, sorted."""
    return sorted(p.stem for p in SCENARIOS_DIR.glob("*.toml"))


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """The file of a shipped scenario name or a path; ValueError naming it if there is none."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists() or len(p.parts) > 1:
        if not p.is_file():
            raise BadInput(f"{p}: scenario file not found")
        return p
    candidate = SCENARIOS_DIR / f"{name_or_path}.toml"
    if not candidate.is_file():
        raise BadInput(
            f"{name_or_path}: no such scenario file or shipped scenario; shipped scenarios are "
            f"{', '.join(shipped_scenarios())}"
        )
    return candidate


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a scenario by shipped name (``paper-sim``, …) or TOML path.

    Raises:
        ValueError: for a missing file, invalid TOML, or any invalid key (naming the file, the
            key and what is allowed).
    """
    path = resolve_scenario_path(name_or_path)
    data = read_toml(path)
    if not data:
        raise BadInput(
            f"{path}: empty scenario file; allowed: a scenario document (the shipped ones are in "
            "testbed/config/scenarios/)"
        )
    return scenario_from_dict(data, str(path), base=path.resolve().parent)


__all__ = [
    "SCENARIOS_DIR",
    "load_scenario",
    "resolve_scenario_path",
    "scenario_from_dict",
    "shipped_scenarios",
]
