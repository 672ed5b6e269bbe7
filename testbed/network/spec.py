"""Channel, delay and loss models from scenario tables (TOML), and back.

The shapes (see docs/network.md for the whole list)::

    delay = 3                                               # a constant, in steps
    delay = { kind = "uniform", low = 4, high = 7 }         # integer steps (exact)
    delay = { kind = "sum", parts = [ ..., ... ] }          # inherent + added
    delay = { kind = "uniform", unit = "s", low = 0.1, high = 0.3 }
    delay = { kind = "gamma", shape = 2.0, scale = 0.02, loc = 0.05 }
    delay = { kind = "mixture", weights = [0.9, 0.1], components = [{ ... }, { ... }] }
    delay = { kind = "trace", file = "trace.csv", offset = 0.0, loop = true }
    delay = { kind = "my_pkg.delays:Jitter", base = 0.02 }  # a plug-in (docs/extending.md)

A table's ``kind`` is looked up in the registry of its family (:data:`~testbed.network.delays.
DELAYS`, :data:`~testbed.network.loss.LOSSES`): a built-in name, ``package.module:Class``,
``path/file.py:Class`` (relative to the scenario file) or an entry point. The class's dataclass
fields are the table's other keys (a field's ``metadata["key"]`` renames it), read by their
annotations: a nested model, a list of models, a number, a string, a ``Literal``, a path. A
class may read its table itself with a classmethod ``from_table(table, reader)``.

Loss is a number (Bernoulli) or a table (``kind`` defaults to ``gilbert-elliott``).

Every problem is a :class:`~testbed.errors.BadInput` whose key path is the table's key path
(the parts of a model raise at their own keys; each level adds its own with ``within``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from pathlib import Path
from typing import Any, Literal

from testbed.errors import BadInput
from testbed.network import trace as _trace  # noqa: F401  (registers the kind "trace")
from testbed.network.channel import ChannelConfig
from testbed.network.delays import DELAYS, Constant, Delay
from testbed.network.loss import LOSSES, Bernoulli, Loss
from testbed.registry import Registry, table_key

__all__ = [
    "CHANNEL_KEYS",
    "TableReader",
    "channel_from_dict",
    "channel_to_dict",
    "delay_from_dict",
    "loss_from_value",
]

CHANNEL_KEYS = {"delay", "loss", "rule", "duplicate", "apply", "compute"}


def _key_path(where: str | tuple[str | int, ...]) -> tuple[str | int, ...]:
    """A dotted key path (``"network.uplink"``) as its parts."""
    if isinstance(where, tuple):
        return where
    return tuple(where.split(".")) if where else ()


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    """The resolved annotations of ``cls`` (once per class)."""
    try:
        return typing.get_type_hints(cls)
    except Exception:  # an annotation that does not resolve: read the value as it is
        return {}


@functools.cache
def _table_fields(cls: type) -> tuple[dict[str, dataclasses.Field], tuple[str, ...]]:
    """``cls``'s init fields by table key, and the keys without a default (once per class)."""
    init = [f for f in dataclasses.fields(cls) if f.init and not f.name.startswith("_")]
    needed = tuple(
        table_key(f)
        for f in init
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    )
    return {table_key(f): f for f in init}, needed


class TableReader:
    """Reads model tables: a model's dataclass fields are its table's keys.

    Args:
        dt: the control period [s] (a model in steps is converted with it when drawn).
        base: the directory relative file paths (and ``file.py:Class`` kinds) are taken from.
    """

    def __init__(self, dt: float, base: Path | None = None) -> None:
        self.dt, self.base = dt, base

    def number(self, value: Any, key: tuple[str | int, ...]) -> int | float:
        """A finite number (an integer stays an integer: whole steps are exact)."""
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise BadInput(f"must be a number, got {value!r}", key=key)
        if not math.isfinite(value):
            raise BadInput(f"must be finite, got {value!r}", key=key)
        return value

    def path(self, value: Any, key: tuple[str | int, ...]) -> Path:
        """A file path, relative to :attr:`base`."""
        if not isinstance(value, str) or not value:
            raise BadInput(f"must be a file path, got {value!r}", key=key)
        p = Path(value).expanduser()
        return self.base / p if self.base is not None and not p.is_absolute() else p

    def delay(self, value: Any, key: tuple[str | int, ...] = ()) -> Delay:
        """A delay model: an integer (a constant in steps) or a table."""
        try:
            if isinstance(value, int) and not isinstance(value, bool):
                try:
                    return Constant(value, unit="steps")
                except BadInput as exc:  # the number is the key itself, it has no 'value'
                    raise BadInput(exc.detail) from None
            if not isinstance(value, dict):
                raise BadInput(
                    f"must be an integer number of steps or a table, got {value!r}; allowed "
                    f"kinds: {DELAYS.allowed()}"
                )
            return self.model(DELAYS, value, default_kind="uniform")
        except BadInput as exc:
            raise exc.within(*key) from None

    def model(self, registry: Registry, table: dict[str, Any], default_kind: str) -> Any:
        """The model a table describes (its ``kind`` looked up in ``registry``)."""
        cls = registry.resolve(table.get("kind", default_kind), self.base)
        try:
            return cls.from_table(table, self)  # type: ignore[attr-defined]
        except BadInput:
            raise
        except ValueError as exc:  # a plug-in validating with ValueError
            raise BadInput(f"{registry.kind_of(cls)}: {exc}") from None

    def fields(self, cls: type, table: dict[str, Any], required: bool = True) -> dict[str, Any]:
        """The keyword arguments of ``cls`` from ``table`` (``kind`` aside).

        Args:
            cls: a dataclass.
            table: the scenario table.
            required: whether a field without a default must be in the table.

        Raises:
            BadInput: an unknown key (naming the allowed ones), a missing one, a value not of
                the field's type, at its key.
        """
        by_key, needed = _table_fields(cls)
        unknown = sorted(set(table) - set(by_key) - {"kind"})
        if unknown:
            allowed = ", ".join(sorted({"kind", *by_key}))
            raise BadInput(f"unknown key; allowed keys are {allowed}", key=(unknown[0],))
        hints = _hints(cls)
        kwargs: dict[str, Any] = {}
        for key, f in by_key.items():
            if key not in table:
                if required and key in needed:
                    raise BadInput(
                        f"missing required key ({cls.__name__} needs {', '.join(needed)})",
                        key=(key,),
                    )
                continue
            kwargs[f.name] = self._convert(hints.get(f.name, Any), table[key], key)
        if "unit" in by_key and "unit" not in table:
            kwargs["unit"] = getattr(cls, "table_unit", "s")
        return kwargs

    def _convert(self, tp: Any, value: Any, key: str) -> Any:
        origin, args = typing.get_origin(tp), typing.get_args(tp)
        if origin in (typing.Union, types.UnionType):
            inner = [a for a in args if a is not type(None)]
            return self._convert(inner[0], value, key) if len(inner) == 1 else value
        if isinstance(tp, type) and issubclass(tp, Delay):
            return self.delay(value, (key,))
        if origin in (tuple, list) and args and isinstance(args[0], type):
            if issubclass(args[0], Delay):
                if not isinstance(value, list):
                    raise BadInput(f"must be a list of delay models, got {value!r}", key=(key,))
                items = [self.delay(v, (f"{key}[{i}]",)) for i, v in enumerate(value)]
                return tuple(items) if origin is tuple else items
            if args[0] in (float, int):
                if not isinstance(value, list):
                    raise BadInput(f"must be a list of numbers, got {value!r}", key=(key,))
                nums = [self.number(v, (f"{key}[{i}]",)) for i, v in enumerate(value)]
                return tuple(nums) if origin is tuple else nums
        if origin is Literal:
            if value not in args:
                allowed = ", ".join(str(a) for a in args)
                raise BadInput(f"got {value!r}; allowed: {allowed}", key=(key,))
            return value
        if tp is float:
            return self.number(value, (key,))
        if tp is bool:
            if not isinstance(value, bool):
                raise BadInput(f"must be true or false, got {value!r}", key=(key,))
            return value
        if tp is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise BadInput(f"must be an integer, got {value!r}", key=(key,))
            return value
        if tp is str:
            if not isinstance(value, str):
                raise BadInput(f"must be a string, got {value!r}", key=(key,))
            return value
        if tp is Path:
            return self.path(value, (key,))
        return value


def delay_from_dict(
    value: Any, where: str | tuple[str | int, ...], dt: float, base: Path | None = None
) -> Delay:
    """A delay model from its scenario value (see the module docstring).

    Args:
        value: an integer (a constant in steps) or a table.
        where: the key's path for messages (``network.uplink.delay``).
        dt: the control period [s].
        base: the directory relative file paths are taken from.

    Raises:
        BadInput: at the key path, naming what is allowed.
    """
    return TableReader(dt, base).delay(value, _key_path(where))


def _loss(value: Any, reader: TableReader) -> float | Loss:
    if isinstance(value, dict):
        model = reader.model(LOSSES, value, default_kind="gilbert-elliott")
        return model.rate if isinstance(model, Bernoulli) else model
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise BadInput(
            f"must be a probability in [0, 1) or a table; allowed kinds: {LOSSES.allowed()}"
        )
    try:
        return Bernoulli(value).rate
    except BadInput as exc:  # the number is the key itself, it has no 'rate'
        raise BadInput(exc.detail) from None


def loss_from_value(value: Any, where: str | tuple[str | int, ...]) -> float | Loss:
    """Loss from its scenario value: a probability, or a table (Gilbert–Elliott by default)."""
    try:
        return _loss(value, TableReader(math.nan))
    except BadInput as exc:
        raise exc.within(*_key_path(where)) from None


def _channel(value: Any, reader: TableReader) -> ChannelConfig:
    if not isinstance(value, dict):
        raise BadInput(f"must be a table, got {type(value).__name__}")
    unknown = sorted(set(value) - CHANNEL_KEYS)
    if unknown:
        allowed = ", ".join(sorted(CHANNEL_KEYS))
        raise BadInput(f"unknown key; allowed keys are {allowed}", key=(unknown[0],))
    if "delay" not in value:
        raise BadInput("missing required key", key=("delay",))
    kwargs: dict[str, Any] = {"delay": reader.delay(value["delay"], ("delay",))}
    if "loss" in value:
        try:
            kwargs["loss"] = _loss(value["loss"], reader)
        except BadInput as exc:
            raise exc.within("loss") from None
    for key in ("rule", "duplicate", "apply"):
        if key in value:
            kwargs[key] = value[key]
    if "compute" in value:
        c = value["compute"]
        kwargs["compute"] = "measured" if c == "measured" else reader.delay(c, ("compute",))
    return ChannelConfig(**kwargs)


def channel_from_dict(
    value: Any, where: str | tuple[str | int, ...], dt: float, base: Path | None = None
) -> ChannelConfig:
    """A channel from its scenario table (``[network.uplink]`` / ``[network.downlink]``)."""
    try:
        return _channel(value, TableReader(dt, base))
    except BadInput as exc:
        raise exc.within(*_key_path(where)) from None


def channel_to_dict(c: ChannelConfig) -> dict[str, Any]:
    """The channel's resolved TOML table (what :func:`channel_from_dict` reads back)."""
    d: dict[str, Any] = {"delay": c.delay.to_dict(), "loss": c.loss_model().to_dict()}
    d["rule"] = c.rule
    if c.duplicate:
        d["duplicate"] = float(c.duplicate)
    if c.apply != "tick":
        d["apply"] = c.apply
    if c.compute is not None:
        d["compute"] = c.compute if isinstance(c.compute, str) else c.compute.to_dict()
    return d
