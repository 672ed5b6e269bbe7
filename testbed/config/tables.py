"""Frozen dataclasses as TOML tables: a scenario file's reader and writer, derived from the fields.

A configuration table is a frozen dataclass whose ``__post_init__`` validates values. This module
reads such a class from a parsed TOML table, and writes one back, from the class's own fields:
the keys a table allows are the field names, and a value is checked and converted by the field's
annotation (``str``, ``float``, ``int``, ``bool``, ``Literal``, ``X | None``, ``tuple[X, ...]``,
fixed-length tuples, ``dict[str, Any]``, nested dataclasses). A field whose value is a reference
(a vehicle set by name, path or inline table; a network channel) says how it is read and
written with :func:`toml_field`. So a new field is a new key, with no parser to keep in step.

Every error is a :class:`~testbed.errors.BadInput` naming the key by its dotted path
(``plant.speed: must be a number, got [5]``); range checks are the classes' own, prefixed with
the table's path.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any, Literal, Union

import numpy as np

from testbed.errors import BadInput

__all__ = [
    "FieldContext",
    "field_spec",
    "from_table",
    "is_number",
    "table_keys",
    "to_table",
    "toml_field",
]

_META = "toml"

Parse = Callable[[Any, str, "FieldContext"], Any]
Dump = Callable[[Any], Any]


@dataclass(frozen=True)
class _FieldSpec:
    name: str  # the dataclass field
    key: str  # the TOML key
    kind: Any  # the resolved annotation
    parse: Parse | None
    dump: Dump | None
    flatten: Mapping[str, str] | None  # nested field -> key, for a table flattened into this one
    required: bool

    @property
    def table_class(self) -> type | None:
        """The dataclass of a field read as a plain table of its fields (None for others)."""
        if self.parse is not None:
            return None
        kinds = [a for a in typing.get_args(self.kind) if a is not type(None)] or [self.kind]
        return kinds[0] if dataclasses.is_dataclass(kinds[0]) else None


def toml_field(
    *,
    parse: Parse | None = None,
    dump: Dump | None = None,
    key: str | None = None,
    skip: bool = False,
    flatten: Mapping[str, str] | None = None,
) -> dict[str, Any]:
    """The ``metadata`` of a dataclass field that is not read by its annotation alone.

    Args:
        parse: ``parse(value, where, context)`` -> the field's value, for a raw TOML ``value``
            at dotted path ``where``; it raises :class:`BadInput` naming ``where``.
        dump: ``dump(field value)`` -> its TOML value (None: the key is left out).
        key: the TOML key, when it differs from the field name.
        skip: not in the file at all (e.g. where the scenario was read from).
        flatten: the field is a nested dataclass whose keys sit in this table, not in a
            sub-table of their own; maps the nested class's fields to their keys here (fields
            not named keep their names).

    Returns:
        the metadata dict, for ``dataclasses.field(metadata=...)``.
    """
    return {_META: {"parse": parse, "dump": dump, "key": key, "skip": skip, "flatten": flatten}}


@dataclass
class FieldContext:
    """What a field's ``parse`` hook may read besides its value.

    Attributes:
        base: the directory relative paths in the file are taken from (None: the working one).
        cls: the dataclass being read.
        parsed: the fields of that table read so far (in declaration order).
    """

    base: Path | None
    cls: type
    parsed: dict[str, Any]

    def sibling(self, name: str) -> Any:
        """An earlier field of the same table: its value as read, or else its default."""
        if name in self.parsed:
            return self.parsed[name]
        f = {f.name: f for f in dataclasses.fields(self.cls)}[name]
        if f.default is not dataclasses.MISSING:
            return f.default
        if f.default_factory is not dataclasses.MISSING:
            return f.default_factory()
        raise KeyError(name)


@cache
def _specs(cls: type) -> tuple[_FieldSpec, ...]:
    hints = typing.get_type_hints(cls)
    specs = []
    for f in dataclasses.fields(cls):
        meta = f.metadata.get(_META, {})
        if meta.get("skip") or not f.init:
            continue
        spec = _FieldSpec(
            name=f.name,
            key=meta.get("key") or f.name,
            kind=hints[f.name],
            parse=meta.get("parse"),
            dump=meta.get("dump"),
            flatten=meta.get("flatten"),
            required=f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING,
        )
        if spec.parse is None and spec.flatten is None:
            _check_convertible(spec.kind, f"{cls.__name__}.{f.name}")
        specs.append(spec)
    return tuple(specs)


def _nested_class(kind: Any) -> type:
    args = [a for a in typing.get_args(kind) if a is not type(None)] or [kind]
    cls = args[0]
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"flatten needs a dataclass field, got {kind}")
    return cls  # type: ignore[return-value]


def _flat_keys(spec: _FieldSpec) -> dict[str, _FieldSpec]:
    """TOML key -> the nested class's field spec, for a flattened field."""
    assert spec.flatten is not None
    out = {}
    for inner in _specs(_nested_class(spec.kind)):
        key = spec.flatten.get(inner.name, inner.key)
        out[key] = dataclasses.replace(inner, key=key)
    return out


def _table_specs(cls: type) -> dict[str, _FieldSpec]:
    """TOML key -> field spec of every key a table of ``cls`` allows (flattened ones included)."""
    out: dict[str, _FieldSpec] = {}
    for spec in _specs(cls):
        out.update(_flat_keys(spec) if spec.flatten is not None else {spec.key: spec})
    return out


def table_keys(cls: type) -> tuple[str, ...]:
    """The keys a table of ``cls`` allows, sorted."""
    return tuple(sorted(_table_specs(cls)))


def field_spec(cls: type, key: str) -> _FieldSpec | None:
    """How the key ``key`` of a table of ``cls`` is read (None: the table has no such key)."""
    return _table_specs(cls).get(key)


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def from_table(
    cls: type, data: Any, where: str = "", base: Path | None = None, **extra: Any
) -> Any:
    """A ``cls`` read from a TOML table, every key checked.

    Args:
        cls: a (frozen) dataclass.
        data: the parsed table.
        where: its dotted path in the file ("" for the document itself), for messages.
        base: the directory relative paths are taken from.
        **extra: values of fields that are not in the file (``toml_field(skip=True)``).

    Raises:
        BadInput: a value that is not a table, an unknown key, a missing required key, a value
            of the wrong type, or one the class refuses; the message starts with the dotted key.
    """
    if not isinstance(data, dict):
        raise BadInput(f"{where}: must be a table, got {type(data).__name__}")
    allowed = table_keys(cls)
    unknown = sorted(set(data) - set(allowed))
    if unknown:
        raise BadInput(
            f"{_join(where, unknown[0])}: unknown key; allowed keys are {', '.join(allowed)}"
        )
    return _read_fields(cls, _specs(cls), data, where, base, extra)


def _read_fields(
    cls: type,
    specs: Any,
    data: dict[str, Any],
    where: str,
    base: Path | None,
    extra: dict[str, Any] | None = None,
) -> Any:
    """``cls`` built from the keys of ``specs`` in ``data`` (unknown keys already refused)."""
    context = FieldContext(base=base, cls=cls, parsed=dict(extra or {}))
    for spec in specs:
        if spec.flatten is not None:
            # A flattened table's keys sit in this one; its path is this one's too.
            nested = _nested_class(spec.kind)
            context.parsed[spec.name] = _read_fields(
                nested, _flat_keys(spec).values(), data, where, base
            )
            continue
        if spec.key not in data:
            if spec.required:
                raise BadInput(f"{_join(where, spec.key)}: missing required key")
            continue
        context.parsed[spec.name] = _read(spec, data[spec.key], _join(where, spec.key), context)
    return _construct(cls, context.parsed, where)


def _construct(cls: type, kwargs: dict[str, Any], where: str) -> Any:
    try:
        return cls(**kwargs)
    except BadInput as exc:
        if exc.source is not None:  # it names its file and its whole key already
            raise
        raise BadInput(_join(where, str(exc))) from None
    except ValueError as exc:
        raise BadInput(_join(where, str(exc))) from None


def _read(spec: _FieldSpec, value: Any, where: str, context: FieldContext) -> Any:
    if spec.parse is not None:
        return spec.parse(value, where, context)
    return _convert(spec.kind, value, where, context.base)


# ---------------------------------------------------------------------------------------------
# Values by annotation
# ---------------------------------------------------------------------------------------------


def is_number(value: object) -> bool:
    """Whether ``value`` is a real number (an int or a float, not a bool)."""
    return not isinstance(value, bool) and isinstance(value, int | float | np.floating)


def _options(kind: Any) -> list[Any]:
    return [a for a in typing.get_args(kind) if a is not type(None)]


def _is_union(kind: Any) -> bool:
    return typing.get_origin(kind) in (Union, types.UnionType)


def _describe(kind: Any) -> str:
    """'a number', 'a list of 2 numbers', ... for a message."""
    origin = typing.get_origin(kind)
    if _is_union(kind):
        return _describe(_options(kind)[0])
    if kind is str or origin is Literal:
        return "a string"
    if kind is float:
        return "a number"
    if kind is int:
        return "an integer"
    if kind is bool:
        return "true or false"
    if origin is tuple:
        args = typing.get_args(kind)
        if len(args) == 2 and args[1] is Ellipsis:
            return "a list"
        element = _describe(args[0]).removeprefix("a ").removeprefix("an ")
        return f"a list of {len(args)} {element}s"
    if origin is dict or dataclasses.is_dataclass(kind):
        return "a table"
    return str(kind)


def _check_convertible(kind: Any, name: str) -> None:
    origin = typing.get_origin(kind)
    if kind in (str, float, int, bool, Any) or origin is Literal:
        return
    if _is_union(kind):
        for option in _options(kind):
            _check_convertible(option, name)
        return
    if origin is tuple:
        for arg in typing.get_args(kind):
            if arg is not Ellipsis:
                _check_convertible(arg, name)
        return
    if origin is dict or dataclasses.is_dataclass(kind):
        return
    raise TypeError(f"{name}: no TOML form for {kind}; give it toml_field(parse=..., dump=...)")


def _convert(kind: Any, value: Any, where: str, base: Path | None) -> Any:
    origin = typing.get_origin(kind)
    if kind is Any:
        return value
    if _is_union(kind):
        # TOML has no null, so `X | None` reads as X.
        return _convert(_options(kind)[0], value, where, base)
    ok = True
    if kind is str or origin is Literal:
        ok = isinstance(value, str)
    elif kind is float:
        if is_number(value):
            return float(value)
        ok = False
    elif kind is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif kind is bool:
        ok = isinstance(value, bool)
    elif origin is tuple:
        args = typing.get_args(kind)
        if not isinstance(value, list):
            ok = False
        elif len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]", base) for i, v in enumerate(value))
        elif len(value) != len(args):
            ok = False
        else:
            return tuple(
                _convert(a, v, f"{where}[{i}]", base)
                for i, (a, v) in enumerate(zip(args, value, strict=True))
            )
    elif origin is dict:
        if isinstance(value, dict):
            return dict(value)
        ok = False
    elif dataclasses.is_dataclass(kind):
        return from_table(kind, value, where, base)  # type: ignore[arg-type]
    if not ok:
        raise BadInput(f"{where}: must be {_describe(kind)}, got {value!r}")
    return value


# ---------------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------------


def to_table(obj: Any) -> dict[str, Any]:
    """The TOML table of a configuration dataclass: what :func:`from_table` reads back.

    Keys whose value is None, an empty string, list or table are left out (each reads back as
    the default).
    """
    out: dict[str, Any] = {}
    for spec in _specs(type(obj)):
        value = getattr(obj, spec.name)
        if spec.flatten is not None:
            if value is not None:
                inner = to_table(value)
                for f in _specs(type(value)):
                    key = spec.flatten.get(f.name, f.key)
                    if f.key in inner:
                        out[key] = inner[f.key]
            continue
        if value is None:
            continue
        dumped = spec.dump(value) if spec.dump is not None else _plain(value)
        if dumped is None or (isinstance(dumped, str | list | dict) and not dumped):
            continue
        out[spec.key] = dumped
    return out


def _plain(value: Any) -> Any:
    if value is None or isinstance(value, str | bool):
        return value
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return float(value)
    if isinstance(value, tuple | list | np.ndarray):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if dataclasses.is_dataclass(value):
        return to_table(value)
    raise TypeError(f"no TOML form for {type(value).__name__}")
