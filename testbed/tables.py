"""Frozen dataclasses as TOML tables: a scenario file's reader and writer, derived from the fields.

A configuration table is a frozen dataclass whose ``__post_init__`` validates values. This module
reads such a class from a parsed TOML table, and writes one back, from the class's own fields:
the keys a table allows are the field names, and a value is checked and converted by the field's
annotation (``str``, ``float``, ``int``, ``bool``, ``Literal``, ``X | None``, ``tuple[X, ...]``,
fixed-length tuples, ``dict[str, Any]``, nested dataclasses). A field whose value is a reference
(a vehicle set by name, path or inline table; a network channel) says how it is read and
written with :func:`toml_field`. So a new field is a new key, with no parser to keep in step.

A field declared with :func:`key` carries its unit, its allowed range and a one-line
description; :func:`check_fields` (called by the classes' ``__post_init__``) enforces the range
and a ``Literal`` field's allowed values, both taken from the declaration, and the generated key
reference (:mod:`testbed.config.keys`) shows them.

Every error is a :class:`~testbed.errors.BadInput` whose key path (``("plant", "speed")``) is
kept apart from its text (``plant.speed: must be a number, got [5]``): a table's reader puts its
own path before the errors of the values and classes inside it with
:meth:`~testbed.errors.BadInput.within`.
"""

from __future__ import annotations

import dataclasses
import math
import re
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
    "Interval",
    "KeyInfo",
    "allowed_message",
    "allowed_values",
    "check_fields",
    "field_spec",
    "from_table",
    "is_number",
    "key",
    "key_info",
    "keyed",
    "table_keys",
    "to_table",
    "toml_field",
]

_META = "toml"
_KEY = "key"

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


_NUMBER_RE = r"\s*(-?inf|[-+0-9.eE_]+)\s*"
_INTERVAL_RE = re.compile(rf"^([\[(]){_NUMBER_RE},{_NUMBER_RE}([\])])$")


def _number(text: str) -> float | int:
    text = text.strip()
    if text in ("inf", "-inf"):
        return float(text)
    try:
        return int(text)
    except ValueError:
        return float(text)


@dataclass(frozen=True)
class Interval:
    """The range a number is allowed in, written as in mathematics: ``(0, 60]``, ``[0, inf)``.

    Attributes:
        low: the lower end (``-inf``: none).
        high: the upper end (``inf``: none).
        low_open: whether ``low`` itself is refused.
        high_open: whether ``high`` itself is refused.
    """

    low: float | int
    high: float | int
    low_open: bool
    high_open: bool

    @classmethod
    def parse(cls, text: str) -> Interval:
        """``"(0, 60]"`` → the interval; a malformed text is a programming error."""
        m = _INTERVAL_RE.match(text.strip())
        if m is None:
            raise TypeError(f"range: {text!r} is no interval such as '(0, 60]' or '[0, inf)'")
        low, high = _number(m[2]), _number(m[3])
        if not low <= high:
            raise TypeError(f"range: {text!r} is empty")
        return cls(low, high, m[1] == "(", m[4] == ")")

    def __contains__(self, value: float) -> bool:
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below

    def __str__(self) -> str:
        return (
            f"{'(' if self.low_open else '['}{_show(self.low)}, "
            f"{_show(self.high)}{')' if self.high_open else ']'}"
        )

    def describe(self, unit: str = "") -> str:
        """What a message says is allowed: ``> 0 m/s``, ``in (0, 60] m/s``, ``within ±4 m``."""
        tail = f" {unit}" if unit else ""
        if isinstance(self.high, int) and self.high >= 2**53:  # a machine limit, as a bound
            return f">= {_show(self.low)} and <= {self.high}{tail}"
        if math.isinf(self.high) and not math.isinf(self.low):
            return f"{'>' if self.low_open else '>='} {_show(self.low)}{tail}"
        if math.isinf(self.low) and not math.isinf(self.high):
            return f"{'<' if self.high_open else '<='} {_show(self.high)}{tail}"
        if self.low == -self.high and not (self.low_open or self.high_open):
            return f"within ±{_show(self.high)}{tail}"
        return f"in {self}{tail}"


def _show(x: float | int) -> str:
    if isinstance(x, int):
        return str(x)
    return "inf" if x == math.inf else "-inf" if x == -math.inf else f"{x:g}"


@dataclass(frozen=True)
class KeyInfo:
    """What a key's declaration says besides its type and default (:func:`key`).

    Attributes:
        unit: its unit (``"m/s"``; "" for none or a pure number).
        range: the numbers it allows (None: any, of the annotation's type).
        doc: one line on what it is.
        form: what the value is in a file, for a key its annotation does not say
            (``"vehicle set: name, TOML path or table"``); "" for one that it does.
    """

    unit: str = ""
    range: Interval | None = None
    doc: str = ""
    form: str = ""


def key(
    default: Any = dataclasses.MISSING,
    *,
    default_factory: Any = dataclasses.MISSING,
    unit: str = "",
    range: str | None = None,
    doc: str = "",
    form: str = "",
    compare: bool = True,
    **toml: Any,
) -> Any:
    """A dataclass field that is a scenario key: its default, unit, range and description.

    The class's ``__post_init__`` calls :func:`check_fields`, which enforces ``range``; the key
    reference (``testbed list --keys``, docs/keys.md) shows all of it.

    Args:
        default: the default value.
        default_factory: or a factory of it.
        unit: the unit (``"m/s"``).
        range: the allowed numbers as an interval, ``"(0, 60]"``, ``"[0, inf)"``.
        doc: one line on what the key is.
        form: what the value is in a file, when its annotation does not say (a reference).
        compare: as :func:`dataclasses.field`.
        **toml: :func:`toml_field` arguments (``parse``, ``dump``, ...), for a key not read by
            its annotation alone.

    Returns:
        the :func:`dataclasses.field`.
    """
    info = KeyInfo(unit, None if range is None else Interval.parse(range), doc, form)
    metadata = {**(toml_field(**toml) if toml else {}), _KEY: info}
    return dataclasses.field(
        default=default, default_factory=default_factory, compare=compare, metadata=metadata
    )


def key_info(cls: type, name: str) -> KeyInfo:
    """The :class:`KeyInfo` of field ``name`` of ``cls`` (an empty one if it declares none)."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            return f.metadata.get(_KEY, KeyInfo())
    raise KeyError(name)


def allowed_values(kind: Any) -> tuple[Any, ...]:
    """The values a ``Literal`` annotation allows (``X | None`` looked through); () for others."""
    if _is_union(kind):
        for option in _options(kind):
            found = allowed_values(option)
            if found:
                return found
        return ()
    return typing.get_args(kind) if typing.get_origin(kind) is Literal else ()


def _allows(allowed: tuple[Any, ...], value: Any) -> bool:
    """Whether ``value`` is one of ``allowed``, of its type too (``4.0`` is not ``4``)."""
    return any(value == a and type(value) is type(a) for a in allowed)


def allowed_message(value: Any, allowed: tuple[Any, ...]) -> str:
    """``got 'x'; allowed: a, b`` for a value a ``Literal`` does not allow."""
    return f"got {value!r}; allowed: {', '.join(str(a) for a in allowed)}"


@dataclass(frozen=True)
class _Check:
    """What :func:`check_fields` checks of one field (worked out once per class)."""

    name: str  # the dataclass field
    key: tuple[str]  # its key, for messages
    allowed: tuple[Any, ...]  # a Literal's values; () for a number with a range
    info: KeyInfo | None
    number: Any  # int or float
    optional: bool  # None passes


@cache
def _checks(cls: type) -> tuple[_Check, ...]:
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        kind = hints[f.name]
        name = (f.metadata.get(_META, {}).get("key") or f.name,)
        allowed = allowed_values(kind)
        info = f.metadata.get(_KEY)
        if not allowed and (info is None or info.range is None):
            continue
        optional = _is_union(kind) and type(None) in typing.get_args(kind)
        number = _options(kind)[0] if _is_union(kind) else kind
        out.append(_Check(f.name, name, allowed, info, number, optional))
    return tuple(out)


def check_fields(obj: Any) -> None:
    """Check ``obj``'s ``Literal`` fields and the numbers its :func:`key` fields declare.

    Called first in a configuration class's ``__post_init__``, so that a value made in code is
    held to what a file is held to. Integers pass as numbers (a float field is given
    ``float(value)``).

    Raises:
        BadInput: at the field's key: a value its ``Literal`` does not allow, a number of the
            wrong type, not finite, or out of the declared range.
    """
    for c in _checks(type(obj)):
        value = getattr(obj, c.name)
        if c.allowed:
            if not _allows(c.allowed, value):
                raise BadInput(allowed_message(value, c.allowed), key=c.key)
            continue
        if value is None and c.optional:
            continue
        assert c.info is not None and c.info.range is not None
        if c.number is int:
            if isinstance(value, bool) or not isinstance(value, int | np.integer):
                raise BadInput(f"must be an integer, got {value!r}", key=c.key)
        elif not is_number(value) or not math.isfinite(value):
            what = c.info.range.describe(c.info.unit)
            raise BadInput(f"must be a finite number {what}, got {value!r}", key=c.key)
        if value not in c.info.range:
            what = c.info.range.describe(c.info.unit)
            if c.number is not int and math.isinf(c.info.range.high):
                what = f"a finite number {what}"
            raise BadInput(f"must be {what}, got {value!r}", key=c.key)
        if c.number is float and type(value) is not float:
            object.__setattr__(obj, c.name, float(value))


# A ``ValueError`` of a class outside the configuration (a plant's, a controller's) names its
# field at the head of its text: ``profile[1]: speed must be >= 0``.
_KEYED_RE = re.compile(r"^([A-Za-z_]\w*(?:\[\d+\])*(?:\.[A-Za-z_]\w*(?:\[\d+\])*)*): (.+)$", re.S)


def keyed(exc: ValueError) -> BadInput:
    """``exc`` as a :class:`BadInput` with a key path.

    A :class:`BadInput` is returned as it is; a plain :class:`ValueError` (raised by a class
    that cannot import :mod:`testbed.errors`, as ``controllers/`` cannot) names its field at the
    head of its text, which becomes the key path.
    """
    if isinstance(exc, BadInput):
        if exc.key or exc.source is not None:
            return exc
        text = exc.detail
    else:
        text = str(exc)
    m = _KEYED_RE.match(text)
    if m is None:
        return BadInput(text)
    return BadInput(m[2], key=m[1].split("."))


@dataclass
class FieldContext:
    """What a field's ``parse`` hook may read besides its value.

    Attributes:
        base: the directory relative paths in the file are taken from (None: the working one).
        cls: the dataclass being read.
        parsed: the fields of that table read so far (in declaration order).
        key: the key path of the value being read (``("network", "uplink")``); a hook raises
            ``BadInput(detail, key=context.key)``.
    """

    base: Path | None
    cls: type
    parsed: dict[str, Any]
    key: tuple[str, ...] = ()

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


KeyPath = tuple[str, ...]


def _dotted(path: KeyPath) -> str:
    return ".".join(path)


def _item(path: KeyPath, i: int) -> KeyPath:
    """The path of item ``i`` of the list at ``path``: ``profile[1]``."""
    return (*path[:-1], f"{path[-1]}[{i}]") if path else (f"[{i}]",)


def _path(where: str | KeyPath) -> KeyPath:
    if isinstance(where, tuple):
        return where
    return tuple(where.split(".")) if where else ()


def from_table(
    cls: type,
    data: Any,
    where: str | KeyPath = "",
    base: Path | None = None,
    **extra: Any,
) -> Any:
    """A ``cls`` read from a TOML table, every key checked.

    Args:
        cls: a (frozen) dataclass.
        data: the parsed table.
        where: its key path in the file (a tuple, or a dotted string; "" for the document
            itself), for messages.
        base: the directory relative paths are taken from.
        **extra: values of fields that are not in the file (``toml_field(skip=True)``).

    Raises:
        BadInput: a value that is not a table, an unknown key, a missing required key, a value
            of the wrong type, or one the class refuses; its key path is the value's.
    """
    path = _path(where)
    if not isinstance(data, dict):
        raise BadInput(f"must be a table, got {type(data).__name__}", key=path)
    allowed = table_keys(cls)
    unknown = sorted(set(data) - set(allowed))
    if unknown:
        raise BadInput(
            f"unknown key; allowed keys are {', '.join(allowed)}", key=(*path, unknown[0])
        )
    return _read_fields(cls, _specs(cls), data, path, base, extra)


def _read_fields(
    cls: type,
    specs: Any,
    data: dict[str, Any],
    path: KeyPath,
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
                nested, _flat_keys(spec).values(), data, path, base
            )
            continue
        if spec.key not in data:
            if spec.required:
                raise BadInput("missing required key", key=(*path, spec.key))
            continue
        context.key = (*path, spec.key)
        context.parsed[spec.name] = _read(spec, data[spec.key], context)
    return _construct(cls, context.parsed, path)


def _construct(cls: type, kwargs: dict[str, Any], path: KeyPath) -> Any:
    try:
        return cls(**kwargs)
    except BadInput as exc:
        if exc.source is not None:  # it names its file and its whole key already
            raise
        raise keyed(exc).within(*path) from None
    except ValueError as exc:
        raise keyed(exc).within(*path) from None


def _read(spec: _FieldSpec, value: Any, context: FieldContext) -> Any:
    if spec.parse is not None:
        return spec.parse(value, _dotted(context.key), context)
    return _convert(spec.kind, value, context.key, context.base)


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
    if origin is Literal:
        return "one of " + ", ".join(str(a) for a in typing.get_args(kind))
    if kind is str:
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


def _convert(kind: Any, value: Any, path: KeyPath, base: Path | None) -> Any:
    origin = typing.get_origin(kind)
    if kind is Any:
        return value
    if _is_union(kind):
        # TOML has no null, so `X | None` reads as X.
        return _convert(_options(kind)[0], value, path, base)
    ok = True
    if origin is Literal:
        allowed = typing.get_args(kind)
        if not _allows(allowed, value):
            raise BadInput(allowed_message(value, allowed), key=path)
    elif kind is str:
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
            return tuple(_convert(args[0], v, _item(path, i), base) for i, v in enumerate(value))
        elif len(value) != len(args):
            ok = False
        else:
            return tuple(
                _convert(a, v, _item(path, i), base)
                for i, (a, v) in enumerate(zip(args, value, strict=True))
            )
    elif origin is dict:
        if isinstance(value, dict):
            return dict(value)
        ok = False
    elif dataclasses.is_dataclass(kind):
        return from_table(kind, value, path, base)  # type: ignore[arg-type]
    if not ok:
        raise BadInput(f"must be {_describe(kind)}, got {value!r}", key=path)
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
