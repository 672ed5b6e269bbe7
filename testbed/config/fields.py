"""How the scenario fields that hold references are read from a file and written back.

Most scenario keys are read by their dataclass annotation (:mod:`testbed.tables`). These
are the others: a value that names something to load (a vehicle or gain set by name, path or
inline table, a gain schedule, a controller reference, a waypoint file), or whose table has a
grammar of its own (a network channel). Each ``read_*`` is a ``toml_field(parse=...)`` hook:
``read_x(value, where, context)``; each ``*_table`` / ``*_list`` is the matching ``dump``
(a channel's is :func:`testbed.network.spec.channel_to_dict`). Their errors are at the key path
``context.key``; an error of a value inside (a vehicle set's ``lateral.m``) has that path put
before its own with :meth:`~testbed.errors.BadInput.within`.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from controllers.base import DelayBounds
from controllers.registry import ControllerReferenceError, parse_reference
from testbed.config.schedule import GainSchedule, load_schedule, schedule_from_dict
from testbed.errors import BadInput
from testbed.network.channel import ChannelConfig
from testbed.network.spec import channel_from_dict
from testbed.params import (
    GainSet,
    VehicleParams,
    gains_from_dict,
    load_gains,
    load_vehicle,
    vehicle_from_dict,
)
from testbed.tables import FieldContext, key

__all__ = [
    "absolute_reference",
    "bounds_list",
    "gains_table",
    "read_bounds",
    "read_channel",
    "read_controllers",
    "read_gains",
    "read_plant_kind",
    "read_road_path",
    "read_schedule",
    "read_vehicle",
    "told_bounds_key",
]


def _ref_file(value: str, base: Path | None) -> str | Path:
    """A vehicle/gain/schedule reference: a path relative to the scenario file, or a name."""
    p = Path(value)
    if p.suffix == ".toml" and not p.is_absolute() and base is not None:
        return base / p
    return value


def _read_set(
    value: Any,
    where: str,
    context: FieldContext,
    what: str,
    load: Callable[[str | Path], Any],
    from_dict: Callable[[dict[str, Any], str], Any],
) -> Any:
    """A parameter set by shipped name, TOML path (from the file's directory) or inline table."""
    if isinstance(value, str):
        try:
            return load(_ref_file(value, context.base))
        except BadInput as exc:  # it names the set's own file (or the missing name)
            raise BadInput(str(exc), key=context.key) from None
    if isinstance(value, dict):
        try:
            return from_dict(value, where)
        except BadInput as exc:  # a key of the inline table: its path inside this one
            raise BadInput(exc.detail, key=(*context.key, *exc.key)) from None
    raise BadInput(
        f"must be a {what} set name, a TOML path or an inline table, got {value!r}",
        key=context.key,
    )


def read_vehicle(value: Any, where: str, context: FieldContext) -> VehicleParams:
    """A vehicle set: a shipped name, a TOML path or an inline table."""
    return _read_set(value, where, context, "vehicle", load_vehicle, vehicle_from_dict)


def read_gains(value: Any, where: str, context: FieldContext) -> GainSet:
    """A gain set: a shipped name, a TOML path or an inline table."""
    return _read_set(value, where, context, "gain", load_gains, gains_from_dict)


def gains_table(g: GainSet) -> dict[str, Any]:
    """A gain set written inline."""
    return {
        "name": g.name,
        "n_states": int(g.n_states),
        "K_lqr": [float(x) for x in g.K_lqr[0]],
        "K": [float(x) for x in g.K[0]],
        "L": [[float(x) for x in row] for row in g.L],
    }


def read_schedule(value: Any, where: str, context: FieldContext) -> GainSchedule:
    """A gain schedule: a shipped name, a TOML path or an inline table."""
    if isinstance(value, str):
        try:
            return load_schedule(_ref_file(value, context.base))
        except BadInput as exc:  # it names the schedule's own file (or the missing name)
            raise BadInput(str(exc), key=context.key) from None
    if isinstance(value, dict):
        try:
            return schedule_from_dict(value, where)
        except BadInput as exc:  # a key of the inline table: its path inside this one
            raise BadInput(exc.detail, key=(*context.key, *exc.key)) from None
    raise BadInput("must be a schedule name, a TOML path or an inline table", key=context.key)


def read_bounds(value: Any, where: str, context: FieldContext) -> DelayBounds:
    """Delay bounds the controllers are told: ``[h1, h2]`` in control steps."""
    if (
        not isinstance(value, list)
        or len(value) != 2
        or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    ):
        raise BadInput(f"must be two integers [h1, h2] in steps, got {value!r}", key=context.key)
    try:
        return DelayBounds(value[0], value[1])
    except ValueError as exc:
        raise BadInput(str(exc), key=context.key) from None


def bounds_list(b: DelayBounds | None) -> list[int] | None:
    """``[h1, h2]``."""
    return None if b is None else [int(b.low), int(b.high)]


def told_bounds_key(doc: str) -> Any:
    """The field of delay bounds a controller is told, ``[h1, h2]`` in steps (None: derived)."""
    return key(
        None, unit="steps", doc=doc, form="[h1, h2] integers", parse=read_bounds, dump=bounds_list
    )


def read_channel(value: Any, where: str, context: FieldContext) -> ChannelConfig:
    """A ``[network.uplink]`` / ``[network.downlink]`` table (delays in the table's period)."""
    return channel_from_dict(value, where, context.sibling("control_period"), context.base)


def read_controllers(value: Any, where: str, context: FieldContext) -> tuple[str, ...]:
    """Controller names or references; a ``file.py`` path is taken relative to the file."""
    if not isinstance(value, list) or not all(isinstance(n, str) for n in value):
        raise BadInput(f"must be a list of names, got {value!r}", key=context.key)
    refs = []
    for name in value:
        try:
            refs.append(parse_reference(name, context.base).ref)
        except ControllerReferenceError as exc:
            # controllers/ cannot raise BadInput; its messages name the key "controller".
            raise BadInput(str(exc).removeprefix("controller: "), key=context.key) from None
    return tuple(refs)


def read_road_path(value: Any, where: str, context: FieldContext) -> str:
    """A shipped path's name, a waypoint CSV file or a road function's reference.

    A CSV file, and the file of a ``file.py:function``, is made absolute from the file's
    directory.
    """
    if not isinstance(value, str):
        raise BadInput(f"must be a string, got {value!r}", key=context.key)
    if value.endswith(".csv"):
        csv = Path(value).expanduser()
        base = context.base
        return str((csv if csv.is_absolute() or base is None else base / csv).resolve())
    return absolute_reference(value, context.base)


def read_plant_kind(value: Any, where: str, context: FieldContext) -> str:
    """A plant's kind: a built-in or registered name, or a reference.

    The file of a ``file.py:Class`` is made absolute from the file's directory.
    """
    if not isinstance(value, str) or not value.strip():
        raise BadInput(f"must be a non-empty string, got {value!r}", key=context.key)
    return absolute_reference(value.strip(), context.base)


def absolute_reference(value: str, base: Path | None) -> str:
    """``file.py:name`` with its file made absolute from ``base``; any other text unchanged."""
    target, colon, attribute = value.strip().rpartition(":")
    if not colon or not (target.endswith(".py") or "/" in target or "\\" in target):
        return value
    path = Path(target).expanduser()
    if not path.is_absolute() and base is not None:
        path = base / path
    return f"{path.resolve()}:{attribute}"
