"""Registries of the extensible kinds: delay and loss models, roads, plants.

A registry maps a name (what a scenario table writes: a delay model's ``kind``, ``[road] path``,
``[plant] kind``) to a member: a class, or for roads a function. Built-ins register with
:meth:`Registry.register` where they are defined; everything else is found by the same lookup,
:meth:`Registry.resolve`, from the name:

* a built-in name (``"gamma"``, ``"lane-change"``, ``"linear"``);
* ``package.module:Class`` — imported like any module;
* ``path/to/file.py:Class`` — the file loaded as a module of its own (a relative path is taken
  from the scenario file's directory);
* a name registered by an installed package under the registry's entry-point group
  (``testbed.delays``, ``testbed.losses``, ``testbed.roads``, ``testbed.plants``):
  ``[project.entry-points."testbed.delays"] jitter = "my_pkg.delays:Jitter"``.

The registries: :data:`testbed.network.delays.DELAYS`, :data:`testbed.network.loss.LOSSES`,
:data:`testbed.plant.road.ROADS`, :data:`testbed.plant.plants.PLANTS`. Every stage may use this
module (like :mod:`testbed.errors`) except ``controllers/``, which imports nothing of the
testbed and keeps its own lookup of the same forms (:mod:`controllers.registry`, group
``testbed.controllers``). A problem with a reference is a :class:`~testbed.errors.BadInput` at
the registry's key (``kind``, or ``path`` for a road).
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import importlib.util
import math
import re
import sys
from collections.abc import Callable, Iterable
from functools import cache
from pathlib import Path
from typing import Any

from testbed.errors import BadInput

__all__ = ["Registry", "entry_points_of", "fields_table", "restore", "table_key"]

_REGISTRIES: dict[str, Registry] = {}  # by entry-point group

_IDENT = r"[A-Za-z_][A-Za-z0-9_]*"
_DOTTED = re.compile(rf"^{_IDENT}(\.{_IDENT})*$")


@cache
def entry_points_of(group: str) -> dict[str, Any]:
    """The entry points installed under ``group``, by name (cached; ``cache_clear`` to rescan)."""
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=group)}


def table_key(f: dataclasses.Field) -> str:
    """The table key of a dataclass field: its ``metadata["key"]`` (``"1-h"``), else its name."""
    return str(f.metadata.get("key", f.name))


def fields_table(obj: Any, skip: Iterable[str] = ()) -> dict[str, Any]:
    """A model's init fields as TOML values, by table key (what the table reader reads back).

    A nested model is its ``to_dict()``, a tuple or list of them a list; numpy scalars become
    Python numbers; a path its text; a float that is not finite (a default such as an infinite
    upper bound) is left out, as TOML files here hold finite numbers only.
    """
    out: dict[str, Any] = {}
    skip = set(skip)
    for f in dataclasses.fields(obj):
        if not f.init or f.name in skip or f.name.startswith("_"):
            continue
        value = _toml_value(getattr(obj, f.name))
        if value is not None:
            out[table_key(f)] = value
    return out


def _toml_value(value: Any) -> Any:
    if hasattr(value, "to_dict") and not isinstance(value, type):
        return value.to_dict()
    if isinstance(value, tuple | list):
        return [_toml_value(v) for v in value]
    if isinstance(value, bool | str | int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "item"):  # a numpy scalar
        return _toml_value(value.item())
    return value


def restore(where: tuple[str, str, str], module: str, qualname: str, state: dict[str, Any]) -> Any:
    """A model pickled by :meth:`Registry.reduce`.

    Its class comes from its module when that is loaded or importable, else from its kind (a
    ``file.py:Class`` loads the file again).
    """
    home, group, kind = where
    cls: Any = None
    try:
        cls = sys.modules.get(module) or importlib.import_module(module)
        for part in qualname.split("."):
            cls = getattr(cls, part)
    except (ImportError, AttributeError):
        importlib.import_module(home)  # defines the registry
        cls = _REGISTRIES[group].resolve(kind)
    obj = object.__new__(cls)
    for name, value in state.items():
        object.__setattr__(obj, name, value)
    return obj


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _import_file(path: Path, ref: str, prefix: str, key: tuple[str, ...]) -> Any:
    """``path`` loaded as a module of its own, named after its path (loaded once)."""
    if not path.is_file():
        raise BadInput(f"{ref!r}: file {path} not found", key=key)
    digest = hashlib.sha1(str(path).encode()).hexdigest()[:10]
    stem = re.sub(r"\W", "_", path.stem)
    name = f"_testbed_{prefix}_{stem}_{digest}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise BadInput(f"{ref!r}: cannot load {path} as Python", key=key)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses and pickling look the module up by its name
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        del sys.modules[name]
        raise BadInput(f"{ref!r}: loading {path.name} raised {_one_line(exc)}", key=key) from None
    return module


class Registry:
    """Kinds of one extensible family (delay models, roads, ...) and where each comes from.

    Args:
        what: the family's name for messages (``"delay model"``).
        group: the entry-point group plug-ins register under (``"testbed.delays"``).
        base: the class every member derives from (checked for plug-ins); None for a family of
            callables (a function, or a class called with what the family is given).
        key: the table key a problem is reported at (``("kind",)``, ``("path",)`` for roads).
        home: the module that defines the registry and registers the built-ins (default:
            ``base``'s module); imported to find a member again when unpickling.
        member: what a reference names after its ``:``, for messages (default: ``Class`` with
            a base, else ``function``).
    """

    def __init__(
        self,
        what: str,
        group: str,
        base: type | None = None,
        *,
        key: tuple[str, ...] = ("kind",),
        home: str | None = None,
        member: str | None = None,
    ) -> None:
        if base is None and home is None:
            raise ValueError("a registry without a base class needs its home module")
        self.what, self.group, self.base, self.key = what, group, base, key
        self.home = home or base.__module__  # type: ignore[union-attr]
        self.member_word = member or ("Class" if base is not None else "function")
        self._builtin: dict[str, type] = {}
        self._names: dict[type, str] = {}  # class -> the kind it is written back as
        _REGISTRIES[group] = self

    def reduce(self, obj: Any) -> tuple[Any, tuple[Any, ...]]:
        """``obj.__reduce__()`` for a member: pickled by its kind.

        A class loaded from a ``file.py`` is a module of its own, unknown to another process;
        pickled this way it loads again in a sweep's worker.
        """
        import dataclasses

        cls = type(obj)
        state = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
        where = (self.home, self.group, self.kind_of(cls))
        return restore, (where, cls.__module__, cls.__qualname__, state)

    def register(self, kind: str) -> Callable[[Any], Any]:
        """A decorator: register the class (or function) as the built-in ``kind``."""

        def add(cls: Any) -> Any:
            if kind in self._builtin:
                raise ValueError(f"{self.what} kind {kind!r} is registered twice")
            self._builtin[kind] = cls
            self._names[cls] = kind
            return cls

        return add

    @property
    def builtins(self) -> tuple[str, ...]:
        """The built-in kinds, in registration order."""
        return tuple(self._builtin)

    def member(self, kind: str) -> Any:
        """The built-in ``kind``'s class or function (KeyError if it is none)."""
        return self._builtin[kind]

    def registered(self) -> dict[str, str]:
        """The kinds installed packages register: name -> ``package.module:Class``."""
        return {name: ep.value for name, ep in sorted(entry_points_of(self.group).items())}

    def allowed(self) -> str:
        """What a ``kind`` may be, for messages."""
        what = self.member_word
        return (
            f"{', '.join(self._builtin)}, a name registered under the entry-point group "
            f"{self.group}, package.module:{what} or path/to/file.py:{what}"
        )

    def kind_of(self, cls: Any) -> str:
        """The ``kind`` a model of class ``cls`` is written back as."""
        return self._names.get(cls) or f"{cls.__module__}:{cls.__qualname__}"

    def resolve(self, kind: Any, base: Path | None = None) -> Any:
        """The class (or function) a ``kind`` names (see the module docstring).

        Args:
            kind: the table's ``kind``.
            base: the directory a relative ``file.py`` is taken from (default: the working
                directory).

        Raises:
            BadInput: at the registry's key: an unknown name, an unimportable module or file, a
                missing class, a class that is not a :attr:`base` (without a base: an
                object that cannot be called).
        """
        if not isinstance(kind, str) or not kind.strip():
            raise BadInput(f"must be a string; allowed: {self.allowed()}", key=self.key)
        kind = kind.strip()
        if kind in self._builtin:
            return self._builtin[kind]
        if ":" not in kind:
            points = entry_points_of(self.group)
            if kind not in points:
                raise BadInput(
                    f"unknown {self.what} {kind!r}; allowed: {self.allowed()}", key=self.key
                )
            try:
                cls = points[kind].load()
            except Exception as exc:
                raise BadInput(
                    f"{kind!r}: loading its entry point {points[kind].value} raised "
                    f"{_one_line(exc)}",
                    key=self.key,
                ) from None
            return self._checked(cls, kind, kind)
        target, _, attribute = kind.rpartition(":")
        if not _DOTTED.match(attribute):
            raise BadInput(
                f"{kind!r}: {attribute!r} after ':' is not a {self.member_word.lower()} name",
                key=self.key,
            )
        if target.endswith(".py") or "/" in target or "\\" in target:
            path = Path(target).expanduser()
            path = (path if path.is_absolute() else Path(base or Path.cwd()) / path).resolve()
            ref = f"{path}:{attribute}"
            module = _import_file(path, kind, self.group.replace(".", "_"), self.key)
        elif _DOTTED.match(target):
            ref = kind
            try:
                module = importlib.import_module(target)
            except ModuleNotFoundError as exc:
                raise BadInput(
                    f"{kind!r}: no module named {exc.name or target!r} (is it installed, or on "
                    "PYTHONPATH?)",
                    key=self.key,
                ) from None
        else:
            raise BadInput(
                f"{kind!r}: {target!r} is neither a module name nor a .py file; "
                f"allowed: {self.allowed()}",
                key=self.key,
            )
        obj: Any = module
        for part in attribute.split("."):
            if not hasattr(obj, part):
                raise BadInput(f"{kind!r}: {target} has no attribute {attribute!r}", key=self.key)
            obj = getattr(obj, part)
        return self._checked(obj, kind, ref)

    def _checked(self, obj: Any, kind: str, ref: str) -> Any:
        if self.base is None:
            if not callable(obj):
                raise BadInput(
                    f"{kind!r}: {ref} is a {type(obj).__name__}, not a class or function "
                    "(docs/extending.md)",
                    key=self.key,
                )
        elif not (isinstance(obj, type) and issubclass(obj, self.base)):
            raise BadInput(
                f"{kind!r}: {ref} is not a subclass of {self.base.__module__}."
                f"{self.base.__qualname__} (docs/extending.md)",
                key=self.key,
            )
        self._names.setdefault(obj, ref)
        return obj
