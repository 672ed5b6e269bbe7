"""Scenario keys set from the command line: ``--set KEY=VALUE`` and the values of ``--grid``.

A key is a dotted path into the scenario file (``plant.speed``, ``network.uplink.duplicate``,
``controller.options.gain``); any key of the schema may be set, also one the file leaves at its
default. A value is a TOML literal (``0.1``, ``7``, ``[4, 8]``, ``"text"``, ``true``,
``{ kind = "constant", low = 2 }``); text that is no TOML literal is a string
(``--set road.path=iso-dlc``). A relative file path in a value (``track.csv``, ``gains.toml``,
``ctl.py:Class``) is taken from the working directory, where it was typed, not from the
scenario file's. A table on the way that the file does not have is created; a key whose value
in the file is a reference (``plant.vehicle = "hatchback"``) is replaced by the table it
resolves to before a key below it is set (``--set plant.vehicle.lateral.c_f=40000``).

The document with the keys set is read like any scenario file, so keys the file leaves to their
defaults (the told bounds, for one) follow a set value as they would had the user edited the
file. An error caused by a set value names the option and the assignment
(``--set plant.speed=99: plant.speed: must be in (0, 60] m/s, got 99``), not the file.
"""

from __future__ import annotations

import copy
import dataclasses
import re
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from testbed.errors import BadInput

__all__ = [
    "Assignment",
    "apply_assignments",
    "assignment",
    "check_disjoint",
    "check_options",
    "parse_assignments",
    "split_top_level",
    "toml_value",
]

_TEXT_KEYS = ("name", "description")  # text, never a file to find

# A value that names a file: a TOML set, a CSV (road, trace), a controller file (``f.py:Class``).
_FILE_RE = re.compile(r"^[^:]+\.(toml|csv|py)(:[A-Za-z_][\w.]*)?$")


@dataclass(frozen=True)
class Assignment:
    """One ``KEY=VALUE`` of the command line.

    Attributes:
        key: the dotted key (``plant.speed``).
        value: the value, read as TOML (else the text as a string).
        text: the assignment as given (for messages).
        option: the option it came from (``--set``, ``--grid``).
    """

    key: str
    value: Any
    text: str
    option: str

    @property
    def parts(self) -> tuple[str, ...]:
        """The key's parts, outermost first."""
        return tuple(self.key.split("."))

    @property
    def source(self) -> str:
        """What an error caused by this assignment names: ``--set plant.speed=99``."""
        return f"{self.option} {self.text}"


def toml_value(text: str) -> Any:
    """``text`` read as a TOML literal; text that is none is the string itself.

    A list that is no TOML literal is read item by item, so that bare words in it are strings
    too (``[lqr, mpc]`` is ``["lqr", "mpc"]``).
    """
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        pass
    text = text.strip()
    if text.startswith("[") and text.endswith("]"):
        inner = text[1:-1].strip()
        items = [item.strip() for item in split_top_level(inner)] if inner else []
        if all(items):
            return [toml_value(item) for item in items]
    return text


def split_top_level(text: str) -> list[str]:
    """Split ``text`` on the commas outside brackets and quotes (a value may be a list)."""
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


def _from_cwd(value: Any, cwd: Path) -> Any:
    """``value`` with each relative file path in it made absolute from ``cwd``."""
    if isinstance(value, str):
        if _FILE_RE.match(value) and not Path(value).expanduser().is_absolute():
            return str(cwd / Path(value).expanduser())
        return value
    if isinstance(value, list):
        return [_from_cwd(v, cwd) for v in value]
    if isinstance(value, dict):
        return {k: _from_cwd(v, cwd) for k, v in value.items()}
    return value


def assignment(key: str, text: str, option: str, cwd: Path | None = None) -> Assignment:
    """One assignment of ``key`` to the TOML literal ``text`` (relative paths from ``cwd``)."""
    value = toml_value(text)
    if key not in _TEXT_KEYS:
        value = _from_cwd(value, cwd or Path.cwd())
    return Assignment(key, value, f"{key}={text.strip()}", option)


def _check_key(key: str, item: str, option: str) -> None:
    parts = key.split(".")
    if not key or any(not p.strip() or p != p.strip() for p in parts):
        raise BadInput(
            "must be KEY=VALUE with KEY a dotted scenario key (e.g. plant.speed=7; "
            "testbed list --keys lists every key, testbed scenario show NAME --resolved their "
            "values)",
            source=f"{option} {item}",
        )


def parse_assignments(items: Sequence[str], option: str = "--set") -> list[Assignment]:
    """``["KEY=VALUE", ...]`` → assignments, checked for shape (the keys are checked on use).

    Raises:
        BadInput: an item without ``=`` or with an empty key part, a key given twice.
    """
    out: list[Assignment] = []
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep:
            raise BadInput(
                "must be KEY=VALUE (e.g. plant.speed=7, controller.output_bounds=[4,8])",
                source=f"{option} {item}",
            )
        _check_key(key, item, option)
        if any(a.key == key for a in out):
            raise BadInput("the key is given twice; give each key once", source=f"{option} {key}")
        out.append(assignment(key, value, option))
    return out


def check_options(assignments: Sequence[Assignment], given: dict[str, str | None]) -> None:
    """Refuse a ``--set`` of a key a command-line option of its own also sets.

    Args:
        assignments: the ``--set`` assignments.
        given: key → the option that sets it (``{"duration": "--duration"}``), None when that
            option was not given.

    Raises:
        BadInput: naming both (which one would hold?).
    """
    for a in assignments:
        option = given.get(a.key)
        if option is not None:
            raise BadInput(
                f"{option} sets the same key; give one of them", source=f"{a.option} {a.text}"
            )


def check_disjoint(first: Sequence[Assignment], second: Sequence[Assignment]) -> None:
    """Refuse a key given in two options (``--set`` and ``--grid``): which one would hold?

    Raises:
        BadInput: naming the key and both options.
    """
    for a in second:
        for b in first:
            if a.key == b.key:
                raise BadInput(
                    f"given in both {b.option} and {a.option}; give each key in one of them",
                    source=f"{b.option} {a.key}",
                )


def _is_reference(parts: tuple[str, ...]) -> bool:
    """Whether the scenario key ``parts`` holds a value its field reads with a hook of its own.

    Such a value may be a name or a path (``plant.vehicle = "hatchback"``) standing for a table;
    a plain table of the schema (``[controller]``) is not one.
    """
    from testbed.config.schema import Scenario
    from testbed.tables import field_spec

    cls: Any = Scenario
    for i, part in enumerate(parts):
        spec = field_spec(cls, part)
        if spec is None:
            return False
        if i == len(parts) - 1:
            return spec.parse is not None
        if spec.parse is not None or not dataclasses.is_dataclass(spec.table_class):
            return False
        cls = spec.table_class
    return False


def _assign(
    doc: dict[str, Any], assignment: Assignment, resolved: Callable[[], dict[str, Any]]
) -> None:
    """Set ``assignment`` in ``doc`` (in place), creating tables on the way."""
    parts = assignment.parts
    node: Any = doc
    for i, part in enumerate(parts[:-1]):
        here = parts[: i + 1]
        child = node.get(part)
        if child is None:
            # A referenced set (vehicle, gains, channel) the file leaves out: its default table,
            # so that one key of it can be changed; any other table starts empty.
            child = _resolved_at(resolved(), here) if _is_reference(here) else None
            node[part] = copy.deepcopy(child) if isinstance(child, dict) else {}
        elif not isinstance(child, dict):
            table = _resolved_at(resolved(), here) if _is_reference(here) else None
            if not isinstance(table, dict):
                raise BadInput(
                    f"{'.'.join(here)} is {child!r} in the scenario, not a table; set "
                    f"{'.'.join(here)} itself",
                    source=assignment.source,
                )
            node[part] = copy.deepcopy(table)
        node = node[part]
    node[parts[-1]] = copy.deepcopy(assignment.value)


def _resolved_at(resolved: dict[str, Any], parts: tuple[str, ...]) -> Any:
    node: Any = resolved
    for part in parts:
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def apply_assignments(
    doc: dict[str, Any],
    assignments: Sequence[Assignment],
    read: Callable[[dict[str, Any]], Any],
    source: str,
) -> Any:
    """``read(doc with the assignments set)``; an error a set value causes names its option.

    Args:
        doc: the scenario document as read from its file (not changed).
        assignments: the keys to set, in order.
        read: reads a document to a scenario (raises :class:`BadInput` naming ``source``).
        source: the file ``doc`` was read from.

    Raises:
        BadInput: the file's own error when the file alone is bad; else the error of the first
            assignment that makes the document bad, naming its option (``--set KEY=VALUE``).
    """
    cache: dict[str, Any] = {}

    def resolved() -> dict[str, Any]:  # the file's resolved form, for reference tables
        if "doc" not in cache:
            cache["doc"] = read(doc).to_dict()
        return cache["doc"]

    def with_first(n: int) -> dict[str, Any]:
        out = copy.deepcopy(doc)
        for a in assignments[:n]:
            _assign(out, a, resolved)  # a key through a value that is no table: its own error
        return out

    full = with_first(len(assignments))
    try:
        return read(full)
    except BadInput as exc:
        error = exc
    read(doc)  # the file alone is bad: its own error, naming the file
    # The error is the whole document's; it is an error of the assignment that sets its key …
    key = ".".join(error.key)
    for a in assignments:
        if key and (a.key == key or key.startswith(f"{a.key}.") or a.key.startswith(f"{key}.")):
            raise _blamed(error, a, source) from None
    # … else of the first assignment after which the document fails so (a later one may
    # complete a table an earlier one began: its error in between is not the one to name).
    for n in range(1, len(assignments)):
        try:
            read(with_first(n))
        except BadInput as exc:
            if exc.detail == error.detail:
                raise _blamed(error, assignments[n - 1], source) from None
    raise _blamed(error, assignments[-1], source) from None


def _blamed(exc: BadInput, assignment: Assignment, source: str) -> BadInput:
    """``exc`` of the document read from ``source`` as an error of ``assignment``."""
    if exc.source == source or exc.source is None:
        return BadInput(exc.detail, key=exc.key, source=assignment.source)
    return BadInput(str(exc), source=assignment.source)  # an error of another file it names
