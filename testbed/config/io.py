"""Scenario files: TOML → a validated :class:`~testbed.config.schema.Scenario`, and back.

Shipped scenarios live in ``testbed/config/scenarios/``; a user's scenario is any TOML file of
the shape documented in :mod:`testbed.config.schema`. Relative paths inside a scenario file are
taken relative to that file. Every key is checked: an unknown key, a wrong type or a value out
of range is an error naming the file, the key and what is allowed.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from testbed.config.overrides import Assignment, apply_assignments, parse_assignments
from testbed.config.schema import Scenario
from testbed.errors import BadInput
from testbed.params import read_toml
from testbed.tables import from_table

SCENARIOS_DIR = Path(__file__).resolve().parent / "scenarios"


def scenario_from_dict(
    data: dict[str, Any],
    source: str = "<dict>",
    base: Path | None = None,
    settings: Sequence[Assignment] = (),
) -> Scenario:
    """Build a :class:`Scenario` from a parsed TOML document.

    The keys and their types are the dataclasses' own (:mod:`testbed.tables`); ``name``
    defaults to the stem of ``source``.

    Args:
        data: the document (see :mod:`testbed.config.schema` for its shape).
        source: where it came from, for error messages (a file path).
        base: directory relative paths in the document are taken from.
        settings: the command-line settings already in ``data`` (the scenario keeps them, so
            that an error found later names them).

    Raises:
        BadInput: ``"<source>: <key>: <problem>; allowed ..."``.
    """
    if isinstance(data, dict) and "name" not in data:
        data = {"name": Path(source).stem, **data}
    given = tuple((a.key, a.source) for a in settings)
    try:
        return from_table(Scenario, data, "", base, source=source, settings=given)
    except BadInput as exc:
        raise exc.from_source(source) from None
    except ValueError as exc:  # a check outside the configuration's own
        raise BadInput(str(exc), source=source) from None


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


def read_scenario_document(name_or_path: str | Path) -> tuple[Path, dict[str, Any]]:
    """The file of a shipped scenario name or path, and its parsed document.

    Raises:
        BadInput: a missing, unreadable or empty file, or invalid TOML (naming the file).
    """
    path = resolve_scenario_path(name_or_path)
    data = read_toml(path)
    if not data:
        raise BadInput(
            "empty scenario file; allowed: a scenario document (testbed scenario show NAME "
            "prints a shipped one)",
            source=str(path),
        )
    return path, data


def scenario_from_file(
    path: Path, data: dict[str, Any], settings: Sequence[Assignment] = ()
) -> Scenario:
    """The scenario of the document ``data`` read from ``path``, with ``settings`` set.

    Raises:
        BadInput: the file's own error naming the file; an error a setting causes naming the
            setting's option (:func:`testbed.config.overrides.apply_assignments`).
    """
    base = path.resolve().parent

    def read(doc: dict[str, Any]) -> Scenario:
        return scenario_from_dict(doc, str(path), base=base, settings=settings)

    if not settings:
        return read(data)
    return apply_assignments(data, settings, read, str(path))


def load_scenario(name_or_path: str | Path, settings: Sequence[str | Assignment] = ()) -> Scenario:
    """Load a scenario by shipped name (``paper-sim``, …) or TOML path, with keys set.

    Args:
        name_or_path: a shipped scenario's name or a TOML file.
        settings: ``--set`` items, ``KEY=VALUE`` (:mod:`testbed.config.overrides`), or
            assignments already parsed.

    Raises:
        BadInput: for a missing file, invalid TOML, or any invalid key (naming the file, the
            key and what is allowed); for a bad setting, naming ``--set``.
    """
    assignments = [a for a in settings if isinstance(a, Assignment)]
    assignments += parse_assignments([a for a in settings if isinstance(a, str)], "--set")
    path, data = read_scenario_document(name_or_path)
    return scenario_from_file(path, data, assignments)


__all__ = [
    "SCENARIOS_DIR",
    "load_scenario",
    "read_scenario_document",
    "resolve_scenario_path",
    "scenario_from_dict",
    "scenario_from_file",
    "shipped_scenarios",
]
