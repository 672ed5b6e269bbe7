"""Controllers by reference: built-in names, ``package.module:Class``, ``file.py:Class``, plugins.

Wherever a controller name is accepted, a reference to a user's own controller is accepted too:

* a built-in name (:data:`BUILTIN_CONTROLLERS`: each names a class of this package, built by
  the same contract and the same code as every other reference);
* ``package.module:ClassName`` — imported like any module (it must be importable);
* ``path/to/file.py:ClassName`` — the file is loaded as a module of its own (relative paths are
  taken from the scenario file's directory, or the working directory on the command line);
* a name registered by an installed package under the entry-point group ``testbed.controllers``
  (``[project.entry-points."testbed.controllers"] my-name = "my_pkg.module:MyController"``).

:func:`parse_reference` checks the syntax and puts a reference in its canonical form (file paths
made absolute) without importing anything; :func:`load_class` imports it and checks that it is a
:class:`~controllers.base.Controller` subclass; :func:`construct` builds it by the construction
contract of :mod:`controllers.base` (``Class(setup, **options)``), refusing options the
constructor does not name; :func:`build` does all three. Every problem is a
:class:`ControllerReferenceError` with one line naming the reference and what is wrong.

A run directory and a report name a controller by its *label* (:attr:`ControllerRef.label`): the
built-in or registered name, or the class name of a module or file reference; the full reference
is kept in the run's ``scenario.toml`` and ``metrics.json``.

The testbed's other extensible kinds (delay and loss models, roads, plants) share one registry,
:mod:`testbed.registry`, which accepts the same four forms. The controllers keep this one of
their own because ``controllers/`` imports nothing of the testbed (a controller package must
not depend on the plant, the network or MuJoCo); the two follow the same rules and messages.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import re
import sys
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any, Literal

from controllers.base import TELEMETRY_NAME, Controller, ControllerSetup

__all__ = [
    "BUILTIN_CONTROLLERS",
    "CONTROLLER_NAMES",
    "ENTRY_POINT_GROUP",
    "SCHEDULED_CONTROLLERS",
    "ControllerRef",
    "ControllerReferenceError",
    "RegisteredController",
    "accepted_options",
    "build_controller",
    "construct",
    "load_class",
    "parse_reference",
    "registered_controllers",
    "source_digest",
    "unique_labels",
]

ENTRY_POINT_GROUP = "testbed.controllers"

# The package's own controllers: name → the class, as a plug-in's entry point names its class.
BUILTIN_CONTROLLERS: dict[str, str] = {
    "lqr": "controllers.lqr:LQRController",
    "mpc": "controllers.mpc:MPCController",
    "mpc-delay-aware": "controllers.mpc:DelayAwareMPC",
    "gonzalez": "controllers.predictor_observer:GonzalezController",
    "proposed": "controllers.predictor_observer:PredictorObserver",
}
CONTROLLER_NAMES = tuple(BUILTIN_CONTROLLERS)
# With a gain schedule these built-ins are the speed-scheduled classes (controllers.scheduled).
SCHEDULED_CONTROLLERS: dict[str, str] = {
    "lqr": "controllers.scheduled:ScheduledLQR",
    "proposed": "controllers.scheduled:ScheduledPredictorObserver",
}
RefKind = Literal["builtin", "module", "file", "entry-point"]

_IDENT = r"[A-Za-z_][A-Za-z0-9_]*"
_MODULE_RE = re.compile(rf"^{_IDENT}(\.{_IDENT})*$")
_QUALNAME_RE = re.compile(rf"^{_IDENT}(\.{_IDENT})*$")
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_LABEL_BAD = re.compile(r"[^A-Za-z0-9_.-]+")
ALLOWED = (
    f"{', '.join(CONTROLLER_NAMES)}, a name registered under the entry-point group "
    f"{ENTRY_POINT_GROUP} (testbed list), package.module:Class or path/to/file.py:Class"
)


class ControllerReferenceError(ValueError):
    """A controller reference that cannot be used: the message says which and why (one line)."""


@dataclass(frozen=True)
class ControllerRef:
    """A parsed controller reference.

    Attributes:
        ref: the canonical reference: a built-in or registered name, ``package.module:Class``,
            or ``/absolute/path/file.py:Class``.
        kind: ``builtin``, ``module``, ``file`` or ``entry-point``.
        target: what is imported (module name or file path; "" for a registered name).
        attribute: the class's name inside it (dotted for a nested class; "" for a registered
            name).
    """

    ref: str
    kind: RefKind
    target: str = ""
    attribute: str = ""

    @property
    def label(self) -> str:
        """A short name safe for directory names: the name, or the class name."""
        if self.kind in ("builtin", "entry-point"):
            text = self.ref
        else:
            text = self.attribute.rsplit(".", 1)[-1]
        return _LABEL_BAD.sub("-", text)[:48] or "controller"

    @property
    def is_builtin(self) -> bool:
        """Whether it names one of the package's own controllers."""
        return self.kind == "builtin"


@dataclass(frozen=True)
class RegisteredController:
    """A controller registered by an installed package under :data:`ENTRY_POINT_GROUP`.

    Attributes:
        name: the entry point's name (what a scenario or ``--controller`` uses).
        value: what it points at, ``package.module:Class``.
        distribution: the installing distribution's name and version ("" if unknown).
    """

    name: str
    value: str
    distribution: str


def parse_reference(text: object, base: Path | str | None = None) -> ControllerRef:
    """Check a reference's syntax and put it in canonical form; imports nothing.

    Args:
        text: the reference as the user wrote it.
        base: directory a relative ``file.py`` path is taken from (default: the working
            directory).

    Raises:
        ControllerReferenceError: for a reference that is none of the accepted forms.
    """
    if not isinstance(text, str) or not text.strip():
        raise ControllerReferenceError(
            f"controller: must be a non-empty string; allowed: {ALLOWED}"
        )
    text = text.strip()
    if text in BUILTIN_CONTROLLERS:
        module, _, attribute = BUILTIN_CONTROLLERS[text].partition(":")
        return ControllerRef(text, "builtin", module, attribute)
    if ":" not in text:
        if not _NAME_RE.match(text):
            raise ControllerReferenceError(
                f"controller: unknown controller {text!r}; allowed: {ALLOWED}"
            )
        return ControllerRef(text, "entry-point", text)
    target, _, attribute = text.rpartition(":")
    if not _QUALNAME_RE.match(attribute):
        raise ControllerReferenceError(
            f"controller {text!r}: {attribute!r} after ':' is not a class name; allowed: {ALLOWED}"
        )
    if target.endswith(".py") or "/" in target or "\\" in target:
        path = Path(target).expanduser()
        if not path.is_absolute():
            path = Path(base or Path.cwd()) / path
        path = path.resolve()
        return ControllerRef(f"{path}:{attribute}", "file", str(path), attribute)
    if not _MODULE_RE.match(target):
        raise ControllerReferenceError(
            f"controller {text!r}: {target!r} is neither a module name nor a .py file; "
            f"allowed: {ALLOWED}"
        )
    return ControllerRef(text, "module", target, attribute)


def unique_labels(refs: list[ControllerRef] | tuple[ControllerRef, ...]) -> dict[str, str]:
    """Labels for several references, made distinct: reference → label.

    Two references with the same label (two files both defining ``Smith``, or a class named like
    a built-in) get the reference's short hash appended, except the built-in one.
    """
    out: dict[str, str] = {}
    taken = {r.label for r in refs if r.is_builtin}
    for r in refs:
        label = r.label
        clash = [o for o in refs if o.label == label and o.ref != r.ref]
        if not r.is_builtin and (clash or (label in taken and r.label != r.ref)):
            label = f"{label}-{hashlib.sha1(r.ref.encode()).hexdigest()[:6]}"
        out[r.ref] = label
    return out


@cache
def _entry_points() -> dict[str, Any]:
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def registered_controllers() -> list[RegisteredController]:
    """The controllers installed packages register, sorted by name."""
    out = []
    for name, ep in sorted(_entry_points().items()):
        dist = getattr(ep, "dist", None)
        where = f"{dist.name} {dist.version}" if dist is not None else ""
        out.append(RegisteredController(name, ep.value, where))
    return out


def _load_file(ref: ControllerRef) -> Any:
    path = Path(ref.target)
    try:
        found = path.is_file()
    except OSError as exc:  # a directory on the way that cannot be searched
        raise ControllerReferenceError(
            f"controller {ref.ref!r}: file {path} cannot be looked at ({exc.strerror or exc})"
        ) from None
    if not found:
        raise ControllerReferenceError(f"controller {ref.ref!r}: file {path} not found")
    try:
        content = path.read_bytes()
    except OSError as exc:
        raise ControllerReferenceError(
            f"controller {ref.ref!r}: file {path} cannot be read ({exc.strerror or exc})"
        ) from None
    # Named by path and content: a file edited since it was loaded is loaded anew.
    digest = hashlib.sha1(str(path).encode() + b"\0" + content).hexdigest()[:10]
    stem = re.sub(r"\W", "_", path.stem)
    name = f"_testbed_controller_{stem}_{digest}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ControllerReferenceError(f"controller {ref.ref!r}: cannot load {path} as Python")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses and pickling look the module up by name
    sys.path.insert(0, str(path.parent))  # so the file can import its neighbours
    try:
        spec.loader.exec_module(module)
    except BaseException as exc:
        del sys.modules[name]
        raise ControllerReferenceError(
            f"controller {ref.ref!r}: loading {path.name} raised {_one_line(exc)}"
        ) from None
    finally:
        sys.path.remove(str(path.parent))
    return module


def _load_module(ref: ControllerRef) -> Any:
    try:
        return importlib.import_module(ref.target)
    except ModuleNotFoundError as exc:
        missing = exc.name or ref.target
        raise ControllerReferenceError(
            f"controller {ref.ref!r}: no module named {missing!r} (is it installed, or on "
            f"PYTHONPATH?)"
        ) from None
    except BaseException as exc:
        raise ControllerReferenceError(
            f"controller {ref.ref!r}: importing {ref.target} raised {_one_line(exc)}"
        ) from None


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def load_class(ref: ControllerRef) -> type[Controller]:
    """Import a reference's class and check that it is a usable :class:`Controller`.

    Raises:
        ControllerReferenceError: unimportable module or file, missing class, a class that is
            not a Controller subclass or is abstract, an unknown registered name.
    """
    if ref.kind == "entry-point":
        eps = _entry_points()
        if ref.ref not in eps:
            registered = ", ".join(sorted(eps)) or "none"
            raise ControllerReferenceError(
                f"controller: unknown controller {ref.ref!r}; allowed: {ALLOWED} "
                f"(registered: {registered})"
            )
        try:
            obj = eps[ref.ref].load()
        except BaseException as exc:
            raise ControllerReferenceError(
                f"controller {ref.ref!r}: loading its entry point {eps[ref.ref].value} raised "
                f"{_one_line(exc)}"
            ) from None
        where = eps[ref.ref].value
    else:
        module = _load_file(ref) if ref.kind == "file" else _load_module(ref)  # built-ins too
        obj = module
        for part in ref.attribute.split("."):
            if not hasattr(obj, part):
                found = sorted(
                    n
                    for n, v in vars(module).items()
                    if isinstance(v, type) and issubclass(v, Controller) and v is not Controller
                )
                hint = f"; Controller classes there: {', '.join(found)}" if found else ""
                raise ControllerReferenceError(
                    f"controller {ref.ref!r}: {ref.target} has no attribute {ref.attribute!r}{hint}"
                )
            obj = getattr(obj, part)
        where = ref.ref
    if not (isinstance(obj, type) and issubclass(obj, Controller)):
        kind = "class" if isinstance(obj, type) else type(obj).__name__
        raise ControllerReferenceError(
            f"controller {ref.ref!r}: {where} is a {kind}, not a subclass of "
            f"controllers.base.Controller (docs/extending.md)"
        )
    if inspect.isabstract(obj):
        missing = ", ".join(sorted(getattr(obj, "__abstractmethods__", ())))
        raise ControllerReferenceError(
            f"controller {ref.ref!r}: {obj.__name__} is abstract; it must define {missing}"
        )
    return obj


def source_digest(cls: type) -> str:
    """The SHA-256 of the file that defines ``cls``, as it is on disk now (16 hex digits).

    A sweep resumes a stored run only when its controller's file still has this digest: a
    reference can name another file's class of the same name, or a file edited since.
    Returns "" for a class without a source file.
    """
    try:
        path = inspect.getsourcefile(cls) or inspect.getfile(cls)
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]
    except (TypeError, OSError):
        return ""


def accepted_options(cls: type[Controller]) -> tuple[set[str], set[str], bool]:
    """The options a class's constructor takes: (all names, required names, takes **kwargs).

    Raises:
        ControllerReferenceError: a constructor that does not take the setup first.
    """
    try:
        params = list(inspect.signature(cls).parameters.values())
    except (TypeError, ValueError):  # a signature Python cannot inspect: pass options on
        return set(), set(), True
    positional = (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    if not params or (
        params[0].kind not in positional and params[0].kind != inspect.Parameter.VAR_POSITIONAL
    ):
        raise ControllerReferenceError(
            f"controller {cls.__name__}: its constructor must take the ControllerSetup as its "
            f"first argument, Class(setup, **options) (docs/extending.md)"
        )
    rest = params[1:]
    names = {
        p.name
        for p in rest
        if p.kind in (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    }
    required = {p.name for p in rest if p.name in names and p.default is inspect.Parameter.empty}
    var_kw = any(p.kind == inspect.Parameter.VAR_KEYWORD for p in rest)
    return names, required, var_kw


def construct(
    cls: type[Controller], setup: ControllerSetup, options: dict[str, Any], label: str
) -> Controller:
    """Build ``cls(setup, **options)`` after checking the options against its signature.

    Args:
        cls: a class from :func:`load_class`.
        setup: what the controller is given.
        options: the ``[controller.options]`` entries for it.
        label: the controller's label, for messages.

    Raises:
        ControllerReferenceError: an option the constructor does not take (named), a required
            option missing, a constructor that raises (its message shown) or that returns
            something whose ``n_states`` differs from the model's.
    """
    names, required, var_kw = accepted_options(cls)
    if not var_kw:
        unknown = sorted(set(options) - names)
        if unknown:
            accepted = ", ".join(sorted(names)) or "none"
            raise ControllerReferenceError(
                f"controller.options.{unknown[0]}: not an option of {label} "
                f"({cls.__name__}); accepted: {accepted}"
            )
    missing = sorted(required - set(options))
    if missing:
        raise ControllerReferenceError(
            f"controller.options.{missing[0]}: required by {label} ({cls.__name__}), not given"
        )
    try:
        controller = cls(setup, **options)
    except BaseException as exc:
        if isinstance(exc, KeyboardInterrupt | SystemExit):
            raise
        raise ControllerReferenceError(
            f"controller {label}: {cls.__name__}(setup, **options) raised {_one_line(exc)}"
        ) from None
    names = tuple(getattr(controller, "telemetry_names", ()))
    bad = [n for n in names if not (isinstance(n, str) and TELEMETRY_NAME.match(n))]
    if bad or len(set(names)) != len(names):
        raise ControllerReferenceError(
            f"controller {label}: telemetry_names must be distinct names of letters, digits and "
            f"'_' (at most 40, starting with a letter), got {list(names)}"
        )
    if getattr(controller, "n_states", None) != setup.n_states:
        raise ControllerReferenceError(
            f"controller {label}: n_states is {getattr(controller, 'n_states', None)!r}, the "
            f"model has {setup.n_states} states (call super().__init__(setup.n_states))"
        )
    return controller


def build_controller(
    reference: str | ControllerRef,
    setup: ControllerSetup,
    options: dict[str, Any] | None = None,
    label: str | None = None,
) -> Controller:
    """A controller by name or reference: parsed, imported and built by the contract.

    The one way every controller is made, the package's own as well as a user's.

    Args:
        reference: a built-in or registered name, ``package.module:Class`` or
            ``path/to/file.py:Class`` (relative to the working directory), or a parsed one.
        setup: what the controller is given.
        options: keyword options for its constructor (checked against its signature).
        label: its name in messages (default: the reference's label).

    Raises:
        ControllerReferenceError: any problem, in one line (see :func:`load_class` and
            :func:`construct`).
    """
    ref = reference if isinstance(reference, ControllerRef) else parse_reference(reference)
    return construct(load_class(ref), setup, dict(options or {}), label or ref.label)
