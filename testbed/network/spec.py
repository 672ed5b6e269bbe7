"""Channel and delay models from scenario tables (TOML), and back.

The shapes (see docs/network.md for the whole list)::

    delay = 3                                               # a constant, in steps
    delay = { kind = "uniform", low = 4, high = 7 }         # integer steps: today's models
    delay = { kind = "sum", parts = [ ..., ... ] }          # inherent + added
    delay = { kind = "uniform", unit = "s", low = 0.1, high = 0.3 }
    delay = { kind = "constant", unit = "s", value = 0.12 }
    delay = { kind = "normal", mean = 0.2, std = 0.05 }     # truncated to [low = 0, high = ∞)
    delay = { kind = "gamma", shape = 2.0, scale = 0.02, loc = 0.05 }
    delay = { kind = "lognormal", mu = -3.0, sigma = 0.5, loc = 0.04 }
    delay = { kind = "pareto", shape = 2.5, scale = 0.03, loc = 0.05 }   # loc + Lomax
    delay = { kind = "empirical", file = "delays.csv", column = "delay" }
    delay = { kind = "ar1", rho = 0.9, marginal = { kind = "gamma", ... } }
    delay = { kind = "markov", p = 0.01, r = 0.1, good = { ... }, bad = { ... } }
    delay = { kind = "mixture", weights = [0.9, 0.1], components = [{ ... }, { ... }] }
    delay = { kind = "trace", file = "trace.csv", offset = 0.0, loop = true }

Any distribution takes ``floor`` and ``cap`` [same unit] (clipping). ``unit`` is ``"steps"``
(control periods) or ``"s"``; it defaults to steps for ``constant``, ``uniform`` and ``sum``
(the kinds scenario files had before seconds) and to seconds for every other kind. Integer
steps with ``constant`` / ``uniform`` / ``sum`` give the integer-step model
(:class:`~testbed.network.channel.DelayModel`); anything else is converted to seconds with the
control period.

Loss is a number (Bernoulli) or ``{ kind = "gilbert-elliott", p, r, "1-h", "1-k" }``.
Relative file paths are taken from the scenario file's directory.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from testbed.errors import BadInput
from testbed.network import delays as dm
from testbed.network.channel import APPLY_MODES, ChannelConfig, DelayModel
from testbed.network.loss import GilbertElliott
from testbed.network.trace import TraceReplay, load_trace, read_csv_as_written

__all__ = [
    "CHANNEL_KEYS",
    "DELAY_KINDS",
    "channel_from_dict",
    "channel_to_dict",
    "delay_from_dict",
    "loss_from_value",
]

RULES = ("freshest", "delay-line")
CHANNEL_KEYS = {"delay", "loss", "rule", "duplicate", "apply", "compute"}
# kind -> (required keys, optional keys) of its parameters
_PARAMS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "constant": (("value",), ()),
    "uniform": (("low", "high"), ()),
    "normal": (("mean", "std"), ("low", "high")),
    "gamma": (("shape", "scale"), ("loc",)),
    "lognormal": (("mu", "sigma"), ("loc",)),
    "pareto": (("shape", "scale"), ("loc",)),
}
# Parameters that are times (converted with the unit); the rest are shapes.
_TIMES = {"value", "low", "high", "mean", "std", "scale", "loc", "floor", "cap"}
DELAY_KINDS = (*_PARAMS, "empirical", "mixture", "sum", "ar1", "markov", "trace")
_LEGACY = ("constant", "uniform", "sum")


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise BadInput(f"{where}: must be a number, got {value!r}")
    if not math.isfinite(value):
        raise BadInput(f"{where}: must be finite, got {value!r}")
    return float(value)


def _keys(t: dict[str, Any], where: str, allowed: set[str]) -> None:
    unknown = sorted(set(t) - allowed)
    if unknown:
        raise BadInput(
            f"{where}.{unknown[0]}: unknown key; allowed keys are {', '.join(sorted(allowed))}"
        )


def _path(value: Any, where: str, base: Path | None) -> Path:
    if not isinstance(value, str) or not value:
        raise BadInput(f"{where}: must be a file path, got {value!r}")
    p = Path(value)
    return base / p if base is not None and not p.is_absolute() else p


def _rewhere(exc: ValueError, where: str) -> BadInput:
    msg = str(exc)
    return BadInput(msg if msg.startswith(where) or "/" in msg.split(":")[0] else f"{where}.{msg}")


def delay_from_dict(
    value: Any, where: str, dt: float, base: Path | None = None
) -> DelayModel | Any:
    """A delay model from its scenario value (see the module docstring).

    Args:
        value: an integer (a constant in steps) or a table.
        where: the key's name for messages (``network.uplink.delay``).
        dt: the control period [s], to convert steps to seconds.
        base: the directory relative file paths are taken from.

    Raises:
        BadInput: naming the key and what is allowed.
    """
    if isinstance(value, int) and not isinstance(value, bool):
        try:
            return DelayModel.constant(value)
        except ValueError as exc:
            raise _rewhere(exc, where) from None
    if not isinstance(value, dict):
        raise BadInput(f"{where}: must be an integer number of steps or a table, got {value!r}")
    kind = value.get("kind", "uniform")
    if kind not in DELAY_KINDS:
        raise BadInput(f"{where}.kind: got {kind!r}; allowed: {', '.join(DELAY_KINDS)}")
    unit = value.get("unit", "steps" if kind in _LEGACY else "s")
    if unit not in ("s", "steps"):
        raise BadInput(f"{where}.unit: got {unit!r}; allowed: s, steps")
    scale = dt if unit == "steps" else 1.0
    clip = {"floor", "cap"}
    if kind == "sum":
        _keys(value, where, {"kind", "parts", "unit"} | clip)
        parts = value.get("parts")
        if not isinstance(parts, list) or not parts:
            raise BadInput(f"{where}.parts: a 'sum' delay needs a non-empty list of parts")
        models = [delay_from_dict(p, f"{where}.parts[{i}]", dt, base) for i, p in enumerate(parts)]
        if all(isinstance(m, DelayModel) for m in models) and not clip & set(value):
            return DelayModel.sum_of(*models)
        seconds = [dm.StepDelay(m, dt) if isinstance(m, DelayModel) else m for m in models]
        return _clipped(dm.Sum(tuple(seconds)), value, where, scale)
    if kind == "trace":
        _keys(value, where, {"kind", "file", "offset", "loop"})
        if "file" not in value:
            raise BadInput(f"{where}.file: missing required key (the trace CSV)")
        path = _path(value["file"], f"{where}.file", base)
        try:
            return TraceReplay(
                load_trace(path),
                offset=value.get("offset", 0.0),
                loop=value.get("loop", True),
                file=str(path.resolve()),
            )
        except ValueError as exc:
            raise _rewhere(exc, where) from None
    if kind == "ar1":
        _keys(value, where, {"kind", "rho", "marginal"})
        if "marginal" not in value or "rho" not in value:
            raise BadInput(f"{where}: an 'ar1' delay needs rho and marginal")
        marginal = delay_from_dict(value["marginal"], f"{where}.marginal", dt, base)
        if isinstance(marginal, DelayModel):
            raise BadInput(f"{where}.marginal: must be a distribution in seconds (unit = 's')")
        try:
            return dm.AR1(marginal, _number(value["rho"], f"{where}.rho"))
        except ValueError as exc:
            raise _rewhere(exc, where) from None
    if kind == "markov":
        _keys(value, where, {"kind", "p", "r", "good", "bad"})
        missing = [k for k in ("p", "r", "good", "bad") if k not in value]
        if missing:
            raise BadInput(f"{where}.{missing[0]}: missing required key of a 'markov' delay")
        states = {}
        for s in ("good", "bad"):
            m = delay_from_dict(value[s], f"{where}.{s}", dt, base)
            states[s] = dm.StepDelay(m, dt) if isinstance(m, DelayModel) else m
        try:
            return dm.MarkovModulated(
                states["good"],
                states["bad"],
                _number(value["p"], f"{where}.p"),
                _number(value["r"], f"{where}.r"),
            )
        except ValueError as exc:
            raise _rewhere(exc, where) from None
    if kind == "mixture":
        _keys(value, where, {"kind", "weights", "components"} | clip)
        comps, weights = value.get("components"), value.get("weights")
        if not isinstance(comps, list) or not comps:
            raise BadInput(f"{where}.components: a 'mixture' delay needs a non-empty list")
        if not isinstance(weights, list) or len(weights) != len(comps):
            raise BadInput(
                f"{where}.weights: a list of {len(comps)} probabilities, one per component"
            )
        models = []
        for i, c in enumerate(comps):
            m = delay_from_dict(c, f"{where}.components[{i}]", dt, base)
            if not isinstance(m, dm.Marginal) or isinstance(m, dm.Empirical):
                raise BadInput(
                    f"{where}.components[{i}]: must be a distribution in seconds (unit = 's'; "
                    "constant, uniform, normal, gamma, lognormal, pareto or mixture)"
                )
            models.append(m)
        try:
            w = [_number(x, f"{where}.weights[{i}]") for i, x in enumerate(weights)]
            model = dm.Mixture(tuple(models), tuple(w))
        except ValueError as exc:
            raise _rewhere(exc, where) from None
        return _clipped(model, value, where, 1.0)
    if kind == "empirical":
        _keys(value, where, {"kind", "file", "column", "samples", "unit"} | clip)
        try:
            if "samples" in value:
                raw = value["samples"]
                if not isinstance(raw, list):
                    raise BadInput(f"{where}.samples: must be a list of delays")
                model = dm.Empirical(
                    np.array([_number(x, f"{where}.samples") for x in raw]) * scale
                )
            elif "file" in value:
                model = _empirical_file(value, where, base, scale)
            else:
                raise BadInput(f"{where}.file: missing required key (a CSV of delays)")
        except ValueError as exc:
            raise _rewhere(exc, where) from None
        return _clipped(model, value, where, scale)
    required, optional = _PARAMS[kind]
    legacy_keys = {"low", "high"} if kind == "constant" else set()
    _keys(value, where, {"kind", "unit", *required, *optional} | clip | legacy_keys)
    if kind in ("constant", "uniform") and unit == "steps" and not clip & set(value):
        ints = {k: value[k] for k in ("low", "high", "value") if k in value}
        if all(isinstance(v, int) and not isinstance(v, bool) for v in ints.values()):
            return _legacy(kind, value, where)
    if kind == "constant" and "value" not in value and "low" in value:
        value = {**value, "value": value["low"]}
        value.pop("low")
    args = {}
    for key in required:
        if key not in value:
            raise BadInput(f"{where}.{key}: missing required key of a {kind!r} delay")
    for key in (*required, *optional):
        if key in value:
            x = _number(value[key], f"{where}.{key}")
            args[key] = x * scale if key in _TIMES else x
    cls = {
        "constant": dm.Constant,
        "uniform": dm.Uniform,
        "normal": dm.TruncatedNormal,
        "gamma": dm.Gamma,
        "lognormal": dm.LogNormal,
        "pareto": dm.ShiftedPareto,
    }[kind]
    if kind == "lognormal" and unit == "steps":
        args["mu"] = args["mu"] + math.log(dt)  # exp(mu) is a time
    try:
        model = cls(**args)
    except ValueError as exc:
        raise _rewhere(exc, where) from None
    return _clipped(model, value, where, scale)


def _legacy(kind: str, t: dict[str, Any], where: str) -> DelayModel:
    if kind == "constant":
        if "high" in t and t["high"] != t.get("low", t.get("value")):
            raise BadInput(f"{where}.high: must equal low for kind = 'constant', got {t['high']}")
        low = t.get("low", t.get("value"))
        if low is None:
            raise BadInput(f"{where}.low: missing required key (delay in steps)")
        high = low
    else:
        for key in ("low", "high"):
            if key not in t:
                raise BadInput(f"{where}.{key}: missing required key (delay in steps)")
        low, high = t["low"], t["high"]
    try:
        return DelayModel(kind, low, high)
    except ValueError as exc:
        raise _rewhere(exc, where) from None


def _empirical_file(t: dict[str, Any], where: str, base: Path | None, scale: float) -> Any:
    path = _path(t["file"], f"{where}.file", base)
    column = t.get("column", "delay")
    import pandas as pd

    if not path.is_file():
        raise BadInput(f"{where}.file: {path}: file not found")
    # Read as a trace is: a spreadsheet's trailing commas do not shift the columns.
    frame = read_csv_as_written(path)
    head = frame.columns
    if column == "delay" and "send_time" in head and ("delay" in head or "receive_time" in head):
        samples = load_trace(path).received
    else:
        if column not in head:
            raise BadInput(f"{path}: missing column {column!r}; found {', '.join(head)}")
        values = pd.to_numeric(frame[column], errors="coerce").to_numpy(float)
        samples = values[~np.isnan(values)]
    return dm.Empirical(samples * scale, file=str(path.resolve()), column=column)


def _clipped(model: Any, t: dict[str, Any], where: str, scale: float) -> Any:
    if "floor" not in t and "cap" not in t:
        return model
    floor = _number(t["floor"], f"{where}.floor") * scale if "floor" in t else 0.0
    cap = _number(t["cap"], f"{where}.cap") * scale if "cap" in t else math.inf
    try:
        return dm.Clipped(model, floor, cap)
    except ValueError as exc:
        raise _rewhere(exc, where) from None


def loss_from_value(value: Any, where: str) -> float | GilbertElliott:
    """Loss from its scenario value: a probability, or a Gilbert–Elliott table."""
    if isinstance(value, dict):
        _keys(value, where, {"kind", "p", "r", "1-h", "1-k"})
        if value.get("kind", "gilbert-elliott") != "gilbert-elliott":
            raise BadInput(f"{where}.kind: got {value['kind']!r}; allowed: gilbert-elliott")
        if "p" not in value:
            raise BadInput(f"{where}.p: missing required key (P(good -> bad) per packet)")
        try:
            return GilbertElliott(
                value["p"],
                value.get("r"),
                value.get("1-h", 1.0),
                value.get("1-k", 0.0),
            )
        except ValueError as exc:
            msg = str(exc)
            raise BadInput(
                f"{where}{msg[4:]}" if msg.startswith("loss") else f"{where}.{msg}"
            ) from None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise BadInput(f"{where}: must be a probability in [0, 1) or a gilbert-elliott table")
    if not (math.isfinite(value) and 0.0 <= value < 1.0):
        raise BadInput(f"{where}: must be a probability in [0, 1), got {value!r}")
    return float(value)


def channel_from_dict(value: Any, where: str, dt: float, base: Path | None = None) -> ChannelConfig:
    """A channel from its scenario table (``[network.uplink]`` / ``[network.downlink]``)."""
    if not isinstance(value, dict):
        raise BadInput(f"{where}: must be a table, got {type(value).__name__}")
    _keys(value, where, CHANNEL_KEYS)
    if "delay" not in value:
        raise BadInput(f"{where}.delay: missing required key")
    kwargs: dict[str, Any] = {"delay": delay_from_dict(value["delay"], f"{where}.delay", dt, base)}
    if "loss" in value:
        kwargs["loss"] = loss_from_value(value["loss"], f"{where}.loss")
    if "rule" in value:
        if value["rule"] not in RULES:
            raise BadInput(f"{where}.rule: got {value['rule']!r}; allowed: {', '.join(RULES)}")
        kwargs["rule"] = value["rule"]
    if "duplicate" in value:
        dup = value["duplicate"]
        if isinstance(dup, bool) or not isinstance(dup, int | float) or not 0 <= dup <= 1:
            raise BadInput(f"{where}.duplicate: must be a probability in [0, 1], got {dup!r}")
        kwargs["duplicate"] = float(dup)
    if "apply" in value:
        if value["apply"] not in APPLY_MODES:
            raise BadInput(
                f"{where}.apply: got {value['apply']!r}; allowed: {', '.join(APPLY_MODES)}"
            )
        kwargs["apply"] = value["apply"]
    if "compute" in value:
        c = value["compute"]
        if c == "measured":
            kwargs["compute"] = "measured"
        else:
            m = delay_from_dict(c, f"{where}.compute", dt, base)
            kwargs["compute"] = dm.StepDelay(m, dt) if isinstance(m, DelayModel) else m
    try:
        return ChannelConfig(**kwargs)
    except ValueError as exc:
        raise _rewhere(exc, where) from None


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
