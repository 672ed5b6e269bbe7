"""The key reference: every key of a scenario file, generated from the schema's declarations.

Each row is one dotted key (``plant.speed``) with what its field declares (:func:`~testbed.
config.tables.key`): the value's form, the default, the unit, the allowed range or values, and a
one-line description. ``docs/keys.md`` is :func:`keys_markdown` (``tests/test_keys_doc.py``
diffs the two) and ``testbed list --keys`` prints the same rows. A field of a class that cannot
declare its keys here (a network channel's grammar, the controllers' MPC parameters, which live
where ``testbed.config`` cannot be imported) has its description and unit read from its class's
docstring (``Attributes:``), and its range is the class's own check.
"""

from __future__ import annotations

import dataclasses
import math
import re
import textwrap
import typing
from dataclasses import dataclass
from functools import cache
from typing import Any

from testbed.tables import KeyInfo, _FieldSpec, _specs, allowed_values, key_info

__all__ = ["KeyRow", "key_rows", "keys_markdown", "keys_text"]


@dataclass(frozen=True)
class KeyRow:
    """One key of the reference.

    Attributes:
        key: the dotted key (``network.uplink``).
        form: what the value is (``number``, ``one of mujoco, linear``, ``table``).
        default: the default as TOML ("" for a table or none).
        unit: its unit ("" for none).
        range: the numbers allowed (``(0, 60]``; "" for any).
        doc: one line on what it is.
    """

    key: str
    form: str
    default: str
    unit: str
    range: str
    doc: str


def _form(kind: Any) -> str:
    """The form of a value of annotation ``kind`` in a TOML file."""
    origin = typing.get_origin(kind)
    allowed = allowed_values(kind)
    if allowed:
        return "one of " + ", ".join(str(a) for a in allowed)
    args = [a for a in typing.get_args(kind) if a is not type(None)]
    if origin in (typing.Union, type(int | None)) and args:
        return _form(args[0])
    if kind is float:
        return "number"
    if kind is int:
        return "integer"
    if kind is str:
        return "string"
    if kind is bool:
        return "true/false"
    if origin is tuple:
        args = list(typing.get_args(kind))
        if len(args) == 2 and args[1] is Ellipsis:
            return f"list of {_plural(_form(args[0]))}"
        return f"list of {len(args)} {_plural(_form(args[0]))}"
    if origin is dict or dataclasses.is_dataclass(kind):
        return "table"
    return "value"


def _plural(form: str) -> str:
    head, _, rest = form.partition(" ")
    return f"{head}s {rest}" if head == "list" else f"{form}s"


def _toml(value: Any) -> str:
    """``value`` as a short TOML literal ("" for a table or none)."""
    if value is None or isinstance(value, dict):
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, float):
        return "inf" if math.isinf(value) else f"{value:g}"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, tuple | list):
        items = [_toml(v) for v in value]
        return f"[{', '.join(items)}]" if all(items) or not items else ""
    if dataclasses.is_dataclass(value):
        name = getattr(value, "name", "")
        return f'"{name}"' if isinstance(name, str) and name else ""
    return ""


@cache
def _docstring_attributes(cls: type) -> dict[str, str]:
    """``name → description`` from the ``Attributes:`` section of ``cls``'s docstring."""
    doc = textwrap.dedent("\n".join((cls.__doc__ or "").splitlines()[1:]))
    section = doc.split("Attributes:", 1)
    if len(section) < 2:
        return {}
    out: dict[str, str] = {}
    name = None
    for line in section[1].splitlines():
        m = re.match(r"^    (\w+)(?: \(.*?\))?: (.*)$", line)
        if m:
            name = m[1]
            out[name] = m[2].strip()
        elif line.startswith("        ") and name is not None:
            out[name] += " " + line.strip()
        elif line.strip() and not line.startswith(" "):
            break
    return out


def _info(cls: type, spec: _FieldSpec) -> KeyInfo:
    """The field's declared :class:`KeyInfo`; else one read from the class's docstring."""
    info = key_info(cls, spec.name)
    if info.doc:
        return info
    text = _docstring_attributes(cls).get(spec.name, "")
    unit = info.unit
    m = re.search(r"\s*\[([^\[\]]{1,12})\]", text)
    if m and not unit:
        unit, text = m[1], text[: m.start()] + text[m.end() :]
    doc = text.split(". ")[0].strip().rstrip(".")
    return dataclasses.replace(info, unit=unit, doc=doc)


def _default(f: dataclasses.Field, spec: _FieldSpec) -> str:
    if f.default is not dataclasses.MISSING:
        value = f.default
    elif f.default_factory is not dataclasses.MISSING:
        value = f.default_factory()
    else:
        return ""
    if spec.dump is not None and value is not None and not dataclasses.is_dataclass(value):
        value = spec.dump(value)
    return _toml(value)


def _rows(
    cls: type, prefix: str, seen: dict[type, str], flatten: dict[str, str] | None = None
) -> list[KeyRow]:
    """The rows of a table of ``cls`` at ``prefix``; a table class met before is named once."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    out: list[KeyRow] = []
    for spec in _specs(cls):
        if spec.flatten is not None:
            nested = next(a for a in (*typing.get_args(spec.kind), spec.kind) if _is_class(a))
            out += _rows(nested, prefix, seen, dict(spec.flatten))
            continue
        name = (flatten or {}).get(spec.name, spec.key)
        info = _info(cls, spec)
        form = info.form or _form(spec.kind)
        nested = spec.table_class
        if nested is None and spec.parse is not None and _is_class(spec.kind):
            nested = spec.kind if _reads_as_table(spec.kind) else None
        if nested is not None and nested in seen:
            form = f"{form}; its keys as {seen[nested]}.*"
            nested = None
        elif nested is not None:
            seen[nested] = prefix + name
        out.append(
            KeyRow(
                key=prefix + name,
                form=form,
                default=_default(fields[spec.name], spec),
                unit=info.unit,
                range="" if info.range is None else str(info.range),
                doc=info.doc,
            )
        )
        if nested is not None:
            out += _rows(nested, f"{prefix}{name}.", seen)
    return out


def _is_class(kind: Any) -> bool:
    return isinstance(kind, type) and dataclasses.is_dataclass(kind)


def _reads_as_table(cls: type) -> bool:
    """Whether a referenced set's inline table is read by its fields (a vehicle set is)."""
    from testbed.params import VehicleParams

    return cls is VehicleParams


def key_rows() -> list[KeyRow]:
    """Every key of a scenario file, in the order of the schema's declarations."""
    from testbed.config.schema import Scenario

    return _rows(Scenario, "", {})


_INTRO = (
    "Every key of a scenario file, generated from the field declarations of the schema "
    "(`testbed/config/schema.py`, `testbed/params.py`; each key's unit, range and "
    "description are declared once, on its field, and the reader checks the ranges and the "
    "allowed values from there). `testbed list --keys` prints the same table. Any key can be "
    "set from the command line with `--set KEY=VALUE` and swept with `--grid KEY=V1,V2`. A "
    "channel's `delay` and `loss` have a grammar of their own: docs/network.md. A key whose "
    "default is blank is a table, or has no value unless given."
)


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def keys_markdown() -> str:
    """The key reference ``docs/keys.md`` (generated; ``tests/test_keys_doc.py``)."""
    lines = [
        "# Scenario keys",
        "",
        "<!-- Generated by testbed.config.keys.keys_markdown(); do not edit by hand. -->",
        "",
        *textwrap.wrap(_INTRO, 100, break_on_hyphens=False),
        "",
        "| key | value | default | unit | range | meaning |",
        "|---|---|---|---|---|---|",
    ]
    for r in key_rows():
        cells = (f"`{r.key}`", r.form, f"`{r.default}`" if r.default else "", r.unit, r.range)
        lines.append("| " + " | ".join(_cell(c) for c in (*cells, r.doc)) + " |")
    return "\n".join(lines) + "\n"


def keys_text() -> str:
    """The same rows as plain text, for ``testbed list --keys``."""
    from testbed.tabular import text_table

    rows = [(r.key, r.form, r.default, r.unit, r.range, r.doc) for r in key_rows()]
    return text_table(rows, header=("key", "value", "default", "unit", "range", "meaning"))
