"""A run that fails part-way: what the loop raises, and where in the user's code it failed.

An exception inside a control step (a controller's, a plant's, the speed side's) ends the run
with a :class:`RunError` that carries the record of the steps run (row k of the failing step
included) and a one-line message naming the exception, the step and the *user's* file and line:
the innermost frame of the traceback in the code of the objects the loop called (the
controller's, the plant's, the speed controller's packages), not the loop's own.

A command that breaks the controller contract (an array, ``None``, a string …) is refused by
:func:`check_command` with a :class:`ContractViolation` that names the controller's method, where
it is defined, and the hint ``float(...)``.
"""

from __future__ import annotations

import inspect
import traceback
from collections.abc import Iterable
from typing import Any

import numpy as np

from testbed.sim.recorder import RunLog

__all__ = [
    "ContractViolation",
    "RunError",
    "check_command",
    "failure_message",
    "failure_report",
    "method_location",
    "user_location",
]


class ContractViolation(TypeError):
    """A controller broke its contract (``docs/extending.md``): the message says how."""


class RunError(RuntimeError):
    """An exception inside a run's control step, with the record of the steps run.

    Attributes:
        runlog: the run's log up to and including the failing step (``n_steps`` = step + 1,
            ``meta["error"]`` the message, ``error_report`` the text of ``error.log``: the
            message and the traceback).
        step: the control step that raised.
        where: ``file:line`` of the failure in the user's code ("" when unknown).
    """

    def __init__(self, message: str, runlog: RunLog, step: int, where: str):
        super().__init__(message)
        self.runlog, self.step, self.where = runlog, step, where


def method_location(obj: Any, method: str) -> tuple[str, str]:
    """(``Class.method``, ``file:line`` of its definition) of ``obj``'s ``method``."""
    cls = type(obj)
    func = getattr(cls, method, None)
    name = f"{cls.__qualname__}.{method}"
    code = getattr(inspect.unwrap(func), "__code__", None) if func is not None else None
    if code is None:
        return name, ""
    return name, f"{code.co_filename}:{code.co_firstlineno}"


def _describe_value(value: Any) -> str:
    if isinstance(value, np.ndarray):
        return f"a numpy array of shape {value.shape}"
    if value is None:
        return "None (a missing return?)"
    return f"{type(value).__module__}.{type(value).__qualname__} {value!r:.40}".removeprefix(
        "builtins."
    )


def check_command(value: Any, owner: Any, k: int, method: str = "step", what: str = "") -> float:
    """A controller's return value as the loop's float, or a :class:`ContractViolation`.

    Called only when ``value`` is not a ``float`` already (``numpy.float64`` is one); ints and
    numpy scalars are taken as their float value.

    Args:
        value: what ``owner.method`` returned at step ``k``.
        owner: the controller.
        k: the control step.
        method: the method that returned it.
        what: what it must return (default: the steering command [rad]).

    Raises:
        ContractViolation: an array (``K @ x`` is one, of shape (1,)), None, a bool, or
            anything else that is not a real number.
    """
    if isinstance(value, float):
        return value
    if isinstance(value, int | np.integer | np.floating) and not isinstance(value, bool | np.bool_):
        return float(value)
    name, where = method_location(owner, method)
    at = f" ({where})" if where else ""
    what = what or "the steering command [rad]"
    hint = (
        "; K @ x is an array of shape (1,): return float(K @ x)"
        if isinstance(value, np.ndarray)
        else ""
    )
    raise ContractViolation(
        f"controller contract: {name}{at} returned {_describe_value(value)} at step {k}; "
        f"{method} must return {what} as a float: return float(...){hint}"
    )


def _package(module: str | None) -> str:
    return (module or "").split(".")[0]


def user_location(exc: BaseException, owners: Iterable[Any]) -> tuple[str, str]:
    """(``file:line``, function) of the innermost frame of ``exc`` in the owners' code.

    Args:
        exc: the exception, with its traceback.
        owners: the objects the loop called (controller, plant, …): their classes' top-level
            packages are the user's code; library frames (numpy, scipy, …) are not.

    Returns:
        The location and the frame's qualified name; the innermost frame when none is the
        owners' (("", "") without a traceback).
    """
    packages = {_package(type(o).__module__) for o in owners if o is not None}
    frames = list(traceback.walk_tb(exc.__traceback__))
    if not frames:
        return "", ""
    chosen = frames[-1]
    for frame, lineno in reversed(frames):
        if _package(frame.f_globals.get("__name__")) in packages:
            chosen = (frame, lineno)
            break
    frame, lineno = chosen
    code = frame.f_code
    return f"{code.co_filename}:{lineno}", getattr(code, "co_qualname", code.co_name)


def failure_message(exc: BaseException, k: int, owners: Iterable[Any]) -> tuple[str, str]:
    """The one-line message of ``exc`` raised at step ``k``, and the user's ``file:line``."""
    first = str(exc).splitlines()[0] if str(exc) else ""
    if isinstance(exc, ContractViolation):
        return first, ""
    where, function = user_location(exc, owners)
    text = f"{type(exc).__name__}: {first}" if first else type(exc).__name__
    at = f" in {function} ({where})" if where else ""
    return f"{text} at step {k}{at}", where


def failure_report(message: str, exc: BaseException, context: str = "") -> str:
    """The text of ``error.log``: what ran, the message, then the traceback."""
    head = f"{context}\n" if context else ""
    tb = "".join(traceback.format_exception(exc))
    return f"{head}{message}\n\n{tb}"
