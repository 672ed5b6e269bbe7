"""Delay models: one family, in seconds or in control steps, built-ins and plug-ins alike.

Every model is a frozen dataclass deriving from :class:`Delay`; its fields are the keys of its
scenario table (``delay = { kind = "gamma", shape = 2.0, scale = 0.02 }``). Three keys every
model has (keyword-only fields of :class:`Delay`):

* ``unit`` — ``"s"`` or ``"steps"`` (control periods): the unit of the model's parameters and
  draws. A model in steps whose draws are whole numbers (``constant`` and ``uniform`` with
  integer parameters, sums of such) is *exact*: a channel draws its delays as integers
  (``uniform`` is then the discrete uniform, ``rng.integers``) and delivers on integer steps,
  with no floating-point grid. Anything else is converted to seconds with the control period
  when it is drawn.
* ``floor``, ``cap`` — ``min(cap, max(floor, d))`` in the model's unit (mass piles up at the
  floor and the cap; a truncated normal instead re-normalises, see :class:`TruncatedNormal`).

A model draws a whole sequence of per-packet delays at once, so a channel built from it is
deterministic given its seed. What a model implements (a plug-in too, see docs/extending.md):
:meth:`Delay.sample` (``n`` draws in its unit) and :attr:`Delay.support` (the smallest and
largest draw); optionally :meth:`ppf` (then it can be an ``ar1`` marginal) and
:attr:`Delay.integer` (its draws are whole numbers). What a channel calls:
:meth:`Delay.delays` (seconds), :meth:`Delay.steps` (exact models), :meth:`Delay.bounds_s`,
:meth:`Delay.step_bounds`, :meth:`Delay.to_dict`.

The marginal models (:class:`Constant`, :class:`Uniform`, :class:`TruncatedNormal`,
:class:`Gamma`, :class:`LogNormal`, :class:`ShiftedPareto`, :class:`Empirical`) also give their
distribution as a frozen ``scipy.stats`` object (:meth:`Marginal.scipy`), which is what the
tests check the draws against and what ``testbed network fit`` fits.

Combinators:

* :class:`Sum` — independent parts added ("inherent + added", the paper's Table 5); the parts
  may be in different units;
* :class:`AR1` — correlated delays with the marginal kept: a Gaussian AR(1) sequence
  z_k = ρ z_{k−1} + √(1−ρ²) ε_k is mapped through Φ and the marginal's inverse CDF. The lag-1
  correlation of the normal scores is exactly ρ, and so is the delays' own lag-1
  autocorrelation when the marginal is normal (for a skewed marginal it is a little lower).
  netem's ``delay … CORRELATION`` is not this: netem mixes each fresh uniform random number
  with the previous one, u_k = (1−ρ) v_k + ρ u_{k−1}, and looks the result up in the delay
  table, so the marginal itself changes (its spread shrinks by √((1−ρ)/(1+ρ)) for the uniform
  jitter: a 90 % correlation leaves 23 % of the asked-for jitter) — what is called correlation
  there is a smoothing with a distorted distribution, not a correlation with the stated law;
* :class:`Mixture` — each packet's delay drawn from one of several distributions, chosen
  independently per packet with fixed weights (a body and a tail; also the marginal of a
  :class:`MarkovModulated` model in its stationary state);
* :class:`MarkovModulated` — a two-state (good / bad) Markov chain per packet, p = P(good →
  bad), r = P(bad → good), each state with its own delay model (a congested cell, a handover).

The kinds are registered in :data:`DELAYS` where they are defined (``@DELAYS.register``); a
trace replay (:class:`testbed.network.trace.TraceReplay`) is the kind ``trace``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, get_args

import numpy as np

from testbed.errors import BadInput
from testbed.registry import Registry, fields_table

# scipy is imported where it is used: ``testbed network stats`` and the simulation's start-up
# need these classes but not scipy.stats (about a second to import).

__all__ = [
    "AR1",
    "DELAYS",
    "UNITS",
    "Constant",
    "Delay",
    "Empirical",
    "Gamma",
    "LogNormal",
    "Marginal",
    "MarkovModulated",
    "Mixture",
    "ShiftedPareto",
    "Sum",
    "TruncatedNormal",
    "Uniform",
    "Unit",
]

Unit = Literal["s", "steps"]
UNITS: tuple[str, ...] = get_args(Unit)


def _check(value: Any, name: str, low: float = 0.0, strict: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise BadInput(f"must be a number, got {value!r}", key=(name,))
    value = float(value)
    ok = math.isfinite(value) and (value > low if strict else value >= low)
    if not ok:
        raise BadInput(f"must be {'>' if strict else '>='} {low:g}, got {value!r}", key=(name,))
    return value


def _period(dt: float | None) -> float:
    if dt is None:
        raise ValueError("dt: a delay model in steps needs the control period")
    return float(dt)


def _whole(value: Any) -> bool:
    """Whether ``value`` is an integer (not a bool, not a float that happens to be whole)."""
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def _amount(value: Any, name: str, unit: str) -> int | float:
    """A delay >= 0: an int kept as an int in steps (exact), a float otherwise."""
    if unit == "steps" and _whole(value):
        if value < 0:
            raise BadInput(f"must be >= 0 steps, got {value}", key=(name,))
        return int(value)
    return _check(value, name)


@dataclass(frozen=True)
class Delay:
    """The base of every delay model (see the module docstring).

    Attributes:
        unit: ``"s"`` or ``"steps"``: the unit of the parameters, the draws, floor and cap.
        floor: the smallest delay drawn [unit]; draws below are raised to it.
        cap: the largest delay drawn [unit]; draws above are lowered to it.
    """

    unit: Unit = field(default="s", kw_only=True)
    floor: float = field(default=0.0, kw_only=True)
    cap: float = field(default=math.inf, kw_only=True)

    #: The unit a scenario table without ``unit`` is in (``constant``, ``uniform`` and ``sum``
    #: were integer steps before delays in seconds existed).
    table_unit: ClassVar[str] = "s"

    def __post_init__(self) -> None:
        if self.unit not in UNITS:
            raise BadInput(f"got {self.unit!r}; allowed: {', '.join(UNITS)}", key=("unit",))
        floor = _amount(self.floor, "floor", self.unit)
        cap = self.cap
        if isinstance(cap, bool) or not isinstance(cap, int | float | np.integer | np.floating):
            raise BadInput(f"must be a number, got {cap!r}", key=("cap",))
        cap = int(cap) if self.unit == "steps" and _whole(cap) else float(cap)
        if not cap >= floor:
            raise BadInput(f"must be >= floor ({floor}), got {self.cap!r}", key=("cap",))
        object.__setattr__(self, "floor", floor)
        object.__setattr__(self, "cap", cap)

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        """Pickled by kind (a plug-in's class loads again in another process)."""
        return DELAYS.reduce(self)

    # -- what a model implements ---------------------------------------------------------------

    @classmethod
    def from_table(cls, table: dict[str, Any], reader: Any) -> Any:
        """The model from its scenario table: its dataclass fields are the keys.

        ``reader`` is a :class:`testbed.network.spec.TableReader`; a class whose table differs
        from its fields overrides this.
        """
        return cls(**reader.fields(cls, table))

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` successive delays [unit] (n,), before floor and cap."""
        raise NotImplementedError(f"{type(self).__name__} does not implement sample(rng, n)")

    @property
    def support(self) -> tuple[float, float]:
        """(smallest, largest) possible draw [unit] before floor and cap; the largest may be inf."""
        raise NotImplementedError(f"{type(self).__name__} does not implement support")

    @property
    def integer(self) -> bool:
        """Whether every draw is a whole number (then a model in steps is exact)."""
        return False

    # -- what a channel calls ------------------------------------------------------------------

    @property
    def clipped(self) -> bool:
        """Whether a floor or a cap is set."""
        return self.floor > 0 or math.isfinite(self.cap)

    @property
    def exact(self) -> bool:
        """Whether the draws are integer steps (``unit = "steps"``, whole draws, floor and cap)."""
        return self.unit == "steps" and self.integer and self._whole_clip

    @property
    def _whole_clip(self) -> bool:
        """Whether floor and cap are whole numbers (or unset)."""
        return (_whole(self.floor) or self.floor == 0) and (
            _whole(self.cap) or self.cap == math.inf
        )

    def unit_seconds(self, dt: float | None) -> float:
        """Seconds per unit: 1 for ``"s"``, the control period ``dt`` for ``"steps"``."""
        return 1.0 if self.unit == "s" else _period(dt)

    def _clip(self, x: np.ndarray, scale: float | None = None) -> np.ndarray:
        """``x`` with floor and cap applied (in seconds with ``scale``, else in the unit)."""
        if not self.clipped:
            return x
        if scale is None:  # integer steps stay integers
            return np.clip(x, self.floor, self.cap)
        return np.clip(x, self.floor * scale, self.cap * scale)

    def _clip_bounds(self, lo: float, hi: float, dt: float | None) -> tuple[float, float]:
        """(lo, hi) [s] with floor and cap applied."""
        if not self.clipped:
            return lo, hi
        s = self.unit_seconds(dt)
        floor, cap = self.floor * s, self.cap * s
        return min(max(lo, floor), cap), max(min(hi, cap), floor)

    def steps(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` successive delays [steps] as int64 (n,); only for an :attr:`exact` model."""
        if not self.exact:
            raise ValueError(f"{type(self).__name__}: not a model in integer steps")
        return self._clip(np.asarray(self.sample(rng, n), dtype=np.int64))

    def delays(self, rng: np.random.Generator, n: int, dt: float | None = None) -> np.ndarray:
        """``n`` successive delays [s] (n,) float64, floor and cap applied.

        Args:
            rng: the generator.
            n: how many.
            dt: the control period [s]; needed for a model in steps.
        """
        if self.exact:
            return self.steps(rng, n) * _period(dt)
        scale = self.unit_seconds(dt)
        return self._clip(np.asarray(self.sample(rng, n), dtype=float) * scale, scale)

    def quantile(self, u: np.ndarray, dt: float | None = None) -> np.ndarray:
        """Inverse CDF [s] at probabilities ``u``, floor and cap applied (needs ``ppf``)."""
        ppf = getattr(self, "ppf", None)
        if ppf is None:
            raise NotImplementedError(f"{type(self).__name__} has no inverse CDF (ppf)")
        scale = self.unit_seconds(dt)
        return self._clip(np.asarray(ppf(u), dtype=float) * scale, scale)

    @property
    def bounds(self) -> tuple[float, float]:
        """(smallest, largest) possible delay [unit], floor and cap applied."""
        lo, hi = self.support
        if not self.clipped:
            return lo, hi
        return min(max(lo, self.floor), self.cap), max(min(hi, self.cap), self.floor)

    def bounds_s(self, dt: float | None = None) -> tuple[float, float]:
        """(smallest, largest) possible delay [s]; the largest may be ``inf``."""
        lo, hi = self.support
        scale = self.unit_seconds(dt)
        return self._clip_bounds(float(lo) * scale, float(hi) * scale, dt)

    def step_bounds(self) -> tuple[int, float]:
        """(smallest, largest) delay [steps] of an :attr:`exact` model (the largest may be inf)."""
        if not self.exact:
            raise ValueError(f"{type(self).__name__}: not a model in integer steps")
        lo, hi = self.bounds
        return int(lo), (int(hi) if math.isfinite(hi) else math.inf)

    def to_dict(self) -> dict[str, Any]:
        """The TOML table (its fields as keys), read back by :mod:`testbed.network.spec`."""
        d = {"kind": DELAYS.kind_of(type(self)), "unit": self.unit}
        d.update(fields_table(self, skip=("unit", "floor", "cap")))
        if self.floor > 0:
            d["floor"] = self.floor
        if math.isfinite(self.cap):
            d["cap"] = self.cap
        return d


DELAYS = Registry("delay model", "testbed.delays", Delay)


class Marginal(Delay):
    """A distribution of independent delays with a ``scipy.stats`` equivalent."""

    def scipy(self) -> Any:
        """The frozen ``scipy.stats`` distribution of one delay [unit]."""
        raise NotImplementedError

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Inverse CDF [unit] at probabilities ``u`` (n,), before floor and cap."""
        return np.asarray(self.scipy().ppf(u), dtype=float)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` independent delays [unit] (inverse-CDF sampling unless faster is known)."""
        return self.ppf(rng.random(n))

    @property
    def support(self) -> tuple[float, float]:
        """The distribution's support [unit]."""
        lo, hi = self.scipy().support()
        return float(lo), float(hi)


@DELAYS.register("constant")
@dataclass(frozen=True)
class Constant(Marginal):
    """Always ``value`` [unit]; in steps with an integer value, exact."""

    value: float
    table_unit: ClassVar[str] = "steps"

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "value", _amount(self.value, "value", self.unit))

    @classmethod
    def from_table(cls, table: dict[str, Any], reader: Any) -> Constant:
        """``value``, or (as scenario files had it) ``low`` with an optional equal ``high``."""
        if "low" in table and "value" not in table:
            table = dict(table)
            low = table.pop("low")
            high = table.pop("high", low)
            if high != low:
                raise BadInput(f"must equal low for kind = 'constant', got {high}", key=("high",))
            table["value"] = low
        return cls(**reader.fields(cls, table))

    @property
    def integer(self) -> bool:
        """Whether ``value`` is an integer."""
        return _whole(self.value)

    def scipy(self) -> Any:
        """The frozen ``scipy.stats`` distribution [unit]."""
        from scipy import stats

        return stats.uniform(self.value, 0.0)

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Inverse CDF [unit] at probabilities ``u``."""
        return np.full(np.shape(u), float(self.value))

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` successive delays [unit] (n,), int64 for an integer value."""
        if self.integer:
            return np.full(n, self.value, dtype=np.int64)
        return np.full(n, self.value)

    @property
    def support(self) -> tuple[float, float]:
        """(value, value)."""
        return self.value, self.value


@DELAYS.register("uniform")
@dataclass(frozen=True)
class Uniform(Marginal):
    """Uniform on [low, high] [unit] (netem's default jitter: delay ± jitter).

    In steps with integer bounds it is the discrete uniform on the integers low … high (the
    paper's simulation); otherwise the continuous uniform.
    """

    low: float
    high: float
    table_unit: ClassVar[str] = "steps"

    def __post_init__(self) -> None:
        super().__post_init__()
        low = _amount(self.low, "low", self.unit)
        high = _amount(self.high, "high", self.unit)
        if _whole(low) != _whole(high):
            low, high = float(low), float(high)
        if high < low:
            raise BadInput(
                f"need low <= high (h1 <= h2), got low = {low}, high = {high}", key=("high",)
            )
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)

    @property
    def integer(self) -> bool:
        """Whether both bounds are integers (the discrete uniform)."""
        return _whole(self.low) and _whole(self.high)

    def scipy(self) -> Any:
        """The frozen ``scipy.stats`` distribution [unit] (``randint`` when discrete)."""
        from scipy import stats

        if self.integer:
            return stats.randint(self.low, self.high + 1)
        return stats.uniform(self.low, self.high - self.low)

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Inverse CDF [unit] at probabilities ``u``."""
        if self.integer:
            return np.asarray(self.scipy().ppf(u), dtype=float)
        return self.low + (self.high - self.low) * np.asarray(u)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` successive delays [unit] (n,): ``rng.integers`` when discrete."""
        if self.integer:
            return rng.integers(self.low, self.high + 1, size=n, dtype=np.int64)
        return self.ppf(rng.random(n))

    @property
    def support(self) -> tuple[float, float]:
        """(low, high)."""
        return self.low, self.high


@DELAYS.register("normal")
@dataclass(frozen=True)
class TruncatedNormal(Marginal):
    """A normal (mean, std) [unit] truncated to [low, high] and re-normalised (low default 0)."""

    mean: float
    std: float
    low: float = 0.0
    high: float = math.inf

    def __post_init__(self) -> None:
        super().__post_init__()
        if isinstance(self.mean, bool) or not math.isfinite(float(self.mean)):
            raise BadInput(f"must be a finite number, got {self.mean!r}", key=("mean",))
        object.__setattr__(self, "mean", float(self.mean))
        object.__setattr__(self, "std", _check(self.std, "std", strict=True))
        object.__setattr__(self, "low", _check(self.low, "low"))
        high = float(self.high)
        if not high > self.low:
            raise BadInput(f"must be > low ({self.low}), got {self.high!r}", key=("high",))
        object.__setattr__(self, "high", high)
        from scipy import special

        a, b = (self.low - self.mean) / self.std, (high - self.mean) / self.std
        if special.ndtr(b) - special.ndtr(a) < 1e-12:
            raise BadInput(
                f"with std = {self.std:g}, [low, high] holds no probability of this normal",
                key=("mean",),
            )

    def scipy(self) -> Any:
        """The frozen ``scipy.stats`` distribution [unit]."""
        from scipy import stats

        a, b = (self.low - self.mean) / self.std, (self.high - self.mean) / self.std
        return stats.truncnorm(a, b, loc=self.mean, scale=self.std)

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Inverse CDF [unit] at probabilities ``u``."""
        # Φ⁻¹ on the truncated probability range, computed directly (scipy's truncnorm.ppf is
        # a hundred times slower and this is the sampling path).
        from scipy import special

        a, b = (self.low - self.mean) / self.std, (self.high - self.mean) / self.std
        lo, hi = special.ndtr(a), special.ndtr(b)
        z = special.ndtri(lo + (hi - lo) * np.asarray(u))
        return np.clip(self.mean + self.std * z, self.low, self.high)

    @property
    def support(self) -> tuple[float, float]:
        """(low, high)."""
        return self.low, self.high


@DELAYS.register("gamma")
@dataclass(frozen=True)
class Gamma(Marginal):
    """``loc`` + Gamma(shape, scale) [unit]: a floor plus a skewed body (queueing)."""

    shape: float
    scale: float
    loc: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "shape", _check(self.shape, "shape", strict=True))
        object.__setattr__(self, "scale", _check(self.scale, "scale", strict=True))
        object.__setattr__(self, "loc", _check(self.loc, "loc"))

    def scipy(self) -> Any:
        """The frozen ``scipy.stats`` distribution [unit]."""
        from scipy import stats

        return stats.gamma(self.shape, loc=self.loc, scale=self.scale)

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Inverse CDF [unit] at probabilities ``u``."""
        from scipy import special

        # What scipy's gamma.ppf computes, without its argument handling (the AR(1) path).
        return special.gammaincinv(self.shape, np.asarray(u, dtype=float)) * self.scale + self.loc

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` successive delays [unit] (n,)."""
        return self.loc + rng.gamma(self.shape, self.scale, n)


@DELAYS.register("lognormal")
@dataclass(frozen=True)
class LogNormal(Marginal):
    """``loc`` + exp(N(mu, sigma²)) [unit]; ``exp(mu)`` is the median above ``loc``."""

    mu: float
    sigma: float
    loc: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if isinstance(self.mu, bool) or not math.isfinite(float(self.mu)):
            raise BadInput(f"must be a finite number, got {self.mu!r}", key=("mu",))
        object.__setattr__(self, "mu", float(self.mu))
        object.__setattr__(self, "sigma", _check(self.sigma, "sigma", strict=True))
        object.__setattr__(self, "loc", _check(self.loc, "loc"))

    def scipy(self) -> Any:
        """The frozen ``scipy.stats`` distribution [unit]."""
        from scipy import stats

        return stats.lognorm(self.sigma, loc=self.loc, scale=math.exp(self.mu))

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` successive delays [unit] (n,)."""
        return self.loc + rng.lognormal(self.mu, self.sigma, n)


@DELAYS.register("pareto")
@dataclass(frozen=True)
class ShiftedPareto(Marginal):
    """``loc`` + Lomax(shape, scale) [unit]: a heavy tail starting at ``loc``.

    The density above ``loc`` is ``shape/scale · (1 + x/scale)^−(shape+1)`` (a Pareto shifted
    so that its support starts at ``loc``; ``scipy.stats.lomax``); the mean is finite for
    shape > 1, the variance for shape > 2.
    """

    shape: float
    scale: float
    loc: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "shape", _check(self.shape, "shape", strict=True))
        object.__setattr__(self, "scale", _check(self.scale, "scale", strict=True))
        object.__setattr__(self, "loc", _check(self.loc, "loc"))

    def scipy(self) -> Any:
        """The frozen ``scipy.stats`` distribution [unit]."""
        from scipy import stats

        return stats.lomax(self.shape, loc=self.loc, scale=self.scale)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` successive delays [unit] (n,)."""
        return self.loc + self.scale * rng.pareto(self.shape, n)


@DELAYS.register("empirical")
@dataclass(frozen=True, eq=False)
class Empirical(Marginal):
    """Delays drawn with replacement from measured samples [unit] (e.g. a trace's delays).

    Its table gives ``samples = [...]``, or ``file`` (a CSV) and ``column`` (default
    ``delay``; a trace with ``send_time`` and ``receive_time`` gives its received delays).

    Attributes:
        samples: the measured delays [unit] (m,), finite and >= 0.
        file: where they came from (written back by :meth:`to_dict`), "" when given in code.
        column: the CSV column they were read from.
    """

    samples: np.ndarray
    file: str = ""
    column: str = "delay"
    _sorted: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        s = np.asarray(self.samples, dtype=float).ravel()
        if s.size == 0:
            raise BadInput("no delays to draw from", key=("file" if self.file else "samples",))
        if not np.all(np.isfinite(s)) or np.any(s < 0):
            raise BadInput(
                "delays must be finite and >= 0", key=("file" if self.file else "samples",)
            )
        object.__setattr__(self, "samples", s)
        object.__setattr__(self, "_sorted", np.sort(s))

    @classmethod
    def from_table(cls, table: dict[str, Any], reader: Any) -> Empirical:
        """``samples`` (a list), or ``file`` and ``column``."""
        if "samples" not in table and "file" not in table:
            raise BadInput("missing required key (a CSV of delays, or samples)", key=("file",))
        rest = {k: v for k, v in table.items() if k not in ("samples", "file", "column")}
        kwargs = reader.fields(cls, rest, required=False)
        if "samples" in table:
            raw = table["samples"]
            if not isinstance(raw, list):
                raise BadInput("must be a list of delays", key=("samples",))
            values = [reader.number(x, (f"samples[{i}]",)) for i, x in enumerate(raw)]
            return cls(np.array(values, dtype=float), **kwargs)
        path = reader.path(table["file"], ("file",))
        column = table.get("column", "delay")
        if not isinstance(column, str):
            raise BadInput(f"must be a column name, got {column!r}", key=("column",))
        return cls(_csv_column(path, column), file=str(path.resolve()), column=column, **kwargs)

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, Empirical)
            and self.file == other.file
            and (self.unit, self.floor, self.cap) == (other.unit, other.floor, other.cap)
            and np.array_equal(self.samples, other.samples)
        )

    def __hash__(self) -> int:
        return hash((self.file, self.unit, self.samples.size, float(self.samples.sum())))

    def scipy(self) -> Any:
        """The frozen ``scipy.stats`` distribution [unit]."""
        from scipy import stats

        return stats.rv_histogram(np.histogram(self.samples, bins="auto"), density=False)

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Inverse CDF [unit] at probabilities ``u``."""
        # The empirical quantile: each sample equally likely.
        idx = np.minimum(
            (np.asarray(u) * self._sorted.size).astype(np.int64), self._sorted.size - 1
        )
        return self._sorted[idx]

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` successive delays [unit] (n,)."""
        return self.samples[rng.integers(0, self.samples.size, n)]

    @property
    def support(self) -> tuple[float, float]:
        """(smallest, largest) sample."""
        return float(self._sorted[0]), float(self._sorted[-1])

    def to_dict(self) -> dict[str, Any]:
        """The TOML table."""
        d: dict[str, Any] = {"kind": "empirical", "unit": self.unit}
        if self.file:
            d.update(file=self.file, column=self.column)
        else:
            d["samples"] = [float(x) for x in self.samples]
        if self.floor > 0:
            d["floor"] = self.floor
        if math.isfinite(self.cap):
            d["cap"] = self.cap
        return d


class _MixtureDist:
    """The few methods of a frozen ``scipy.stats`` distribution a :class:`Mixture` needs."""

    def __init__(self, mix: Mixture) -> None:
        self.mix = mix
        self.parts = [c.scipy() for c in mix.components]

    def pdf(self, x: np.ndarray) -> np.ndarray:
        """Density [1/unit] at ``x`` [unit]."""
        return sum(w * d.pdf(x) for w, d in zip(self.mix.weights, self.parts, strict=True))

    def logpdf(self, x: np.ndarray) -> np.ndarray:
        """Log density at ``x`` [unit] (log-sum-exp over the components)."""
        from scipy.special import logsumexp

        with np.errstate(divide="ignore"):
            terms = [math.log(w) + d.logpdf(x) for w, d in zip(self.mix.weights, self.parts,
                                                               strict=True)]  # fmt: skip
        return logsumexp(np.stack(terms), axis=0)

    def cdf(self, x: np.ndarray) -> np.ndarray:
        """CDF at ``x`` [unit]."""
        return sum(w * d.cdf(x) for w, d in zip(self.mix.weights, self.parts, strict=True))

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Inverse CDF [unit] at probabilities ``u``."""
        return self.mix.ppf(u)

    def support(self) -> tuple[float, float]:
        """The support [unit]."""
        return self.mix.support


@DELAYS.register("mixture")
@dataclass(frozen=True)
class Mixture(Marginal):
    """A finite mixture: each delay drawn from component i with probability ``weights[i]``.

    Attributes:
        components: the distributions (each a :class:`Marginal` in the mixture's unit, not an
            :class:`Empirical`).
        weights: their probabilities, > 0, summing to 1 (within 1e-4; re-normalised).
    """

    components: tuple[Marginal, ...]
    weights: tuple[float, ...]

    def __post_init__(self) -> None:
        super().__post_init__()
        comps, weights = tuple(self.components), tuple(self.weights)
        if not comps:
            raise BadInput("a 'mixture' delay needs at least one component", key=("components",))
        if len(weights) != len(comps):
            raise BadInput(
                f"a list of {len(comps)} probabilities, one per component, got {len(weights)}",
                key=("weights",),
            )
        unit = "seconds" if self.unit == "s" else "steps"
        for i, c in enumerate(comps):
            if not isinstance(c, Marginal) or isinstance(c, Empirical) or c.unit != self.unit:
                raise BadInput(
                    f"must be a distribution in {unit} (unit = {self.unit!r}; constant, uniform, "
                    "normal, gamma, lognormal, pareto or mixture)",
                    key=(f"components[{i}]",),
                )
        w = [_check(x, f"weights[{i}]", strict=True) for i, x in enumerate(weights)]
        if abs(sum(w) - 1.0) > 1e-4:
            raise BadInput(f"must sum to 1, got {sum(w):g}", key=("weights",))
        total = sum(w)
        object.__setattr__(self, "components", comps)
        object.__setattr__(self, "weights", tuple(x / total for x in w))

    def scipy(self) -> Any:
        """A distribution object with ``pdf``, ``logpdf``, ``cdf``, ``ppf`` and ``support``."""
        return _MixtureDist(self)

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Inverse CDF [unit] at probabilities ``u`` (bisection between the components' own)."""
        u = np.asarray(u, dtype=float)
        qs = np.stack([np.asarray(c.ppf(u), dtype=float) for c in self.components])
        lo, hi = qs.min(axis=0), qs.max(axis=0)
        cdf = self.scipy().cdf
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            below = cdf(mid) < u
            lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
            if np.all(hi - lo <= 1e-12 * np.maximum(np.abs(hi), 1.0)):
                break
        return 0.5 * (lo + hi)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` independent delays [unit] (n,): a component per packet, then its draws."""
        which = rng.choice(len(self.components), size=n, p=np.asarray(self.weights))
        out = np.empty(n)
        for i, c in enumerate(self.components):
            mask = which == i
            out[mask] = c.sample(rng, int(mask.sum()))
        return out

    @property
    def support(self) -> tuple[float, float]:
        """(smallest, largest) delay [unit] of the components."""
        b = [c.bounds for c in self.components]
        return min(x[0] for x in b), max(x[1] for x in b)

    def to_dict(self) -> dict[str, Any]:
        """The TOML table."""
        d: dict[str, Any] = {"kind": "mixture"}
        if self.unit != "s":
            d["unit"] = self.unit
        d["weights"] = list(self.weights)
        d["components"] = [c.to_dict() for c in self.components]
        if self.floor > 0:
            d["floor"] = self.floor
        if math.isfinite(self.cap):
            d["cap"] = self.cap
        return d


def _csv_column(path: Any, column: str) -> np.ndarray:
    """The finite values of ``column`` of the CSV ``path`` (a trace's received delays)."""
    import pandas as pd

    from testbed.network.trace import load_trace, read_csv_as_written

    if not path.is_file():
        raise BadInput(f"{path}: file not found", key=("file",))
    try:
        # Read as a trace is: a spreadsheet's trailing commas do not shift the columns.
        frame = read_csv_as_written(path)
        head = frame.columns
        if (
            column == "delay"
            and "send_time" in head
            and ("delay" in head or "receive_time" in head)
        ):
            return load_trace(path).received
    except BadInput as exc:  # names the CSV, its row and column
        raise exc.within("file") from None
    if column not in head:
        raise BadInput(f"{path}: no column {column!r}; found {', '.join(head)}", key=("column",))
    values = pd.to_numeric(frame[column], errors="coerce").to_numpy(float)
    return values[~np.isnan(values)]


class _Combined(Delay):
    """A model made of other models (their units may differ)."""

    @property
    def bounds(self) -> tuple[float, float]:
        """(smallest, largest) possible delay: [steps] when :attr:`exact`, else [s]."""
        return self.step_bounds() if self.exact else self.bounds_s()

    def _table(self, **keys: Any) -> dict[str, Any]:
        """The TOML table: ``kind``, ``keys``, and ``unit`` only with a floor or a cap.

        The parts carry their own units.
        """
        d: dict[str, Any] = {"kind": DELAYS.kind_of(type(self))}
        if self.clipped:
            d["unit"] = self.unit
        d.update(keys)
        if self.floor > 0:
            d["floor"] = self.floor
        if math.isfinite(self.cap):
            d["cap"] = self.cap
        return d


@DELAYS.register("sum")
@dataclass(frozen=True)
class Sum(_Combined):
    """The sum of independent parts (inherent + added); the parts may differ in unit.

    Exact (integer steps) when every part is and floor and cap are whole steps. ``unit`` is the
    unit of ``floor`` and ``cap``.
    """

    parts: tuple[Delay, ...]
    table_unit: ClassVar[str] = "steps"

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.parts:
            raise BadInput("a 'sum' delay model needs at least one part", key=("parts",))
        object.__setattr__(self, "parts", tuple(self.parts))

    @property
    def exact(self) -> bool:
        """Every part exact, floor and cap (if any) whole steps."""
        own = not self.clipped or (self.unit == "steps" and self._whole_clip)
        return own and all(p.exact for p in self.parts)

    def steps(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` successive delays [steps] (n,) int64: the parts drawn in order and added."""
        if not self.exact:
            raise ValueError("sum: not a model in integer steps")
        total = np.zeros(n, dtype=np.int64)
        for part in self.parts:
            total += part.steps(rng, n)
        return self._clip(total)

    def delays(self, rng: np.random.Generator, n: int, dt: float | None = None) -> np.ndarray:
        """``n`` successive delays [s] (n,): the parts drawn in order and added."""
        if self.exact:
            return self.steps(rng, n) * _period(dt)
        total = np.zeros(n)
        for part in self.parts:
            total += part.delays(rng, n, dt)
        scale = self.unit_seconds(dt) if self.clipped else 1.0
        return self._clip(total, scale)

    def step_bounds(self) -> tuple[int, float]:
        """(smallest, largest) [steps] of an exact sum."""
        if not self.exact:
            raise ValueError("sum: not a model in integer steps")
        lo = sum(p.step_bounds()[0] for p in self.parts)
        hi = sum(p.step_bounds()[1] for p in self.parts)
        if self.clipped:
            lo, hi = min(max(lo, self.floor), self.cap), max(min(hi, self.cap), self.floor)
        return int(lo), (int(hi) if math.isfinite(hi) else math.inf)

    def bounds_s(self, dt: float | None = None) -> tuple[float, float]:
        """(smallest, largest) possible delay [s]."""
        lo = float(sum(p.bounds_s(dt)[0] for p in self.parts))
        hi = float(sum(p.bounds_s(dt)[1] for p in self.parts))
        return self._clip_bounds(lo, hi, dt)

    def to_dict(self) -> dict[str, Any]:
        """The TOML table."""
        return self._table(parts=[p.to_dict() for p in self.parts])


@DELAYS.register("ar1")
@dataclass(frozen=True)
class AR1(_Combined):
    """Correlated delays with the marginal's distribution (Gaussian copula, lag-1 ρ).

    Attributes:
        marginal: the delay distribution of each packet (a model with ``ppf``).
        rho: the AR(1) coefficient of the normal scores, in [0, 1).
    """

    marginal: Delay
    rho: float

    def __post_init__(self) -> None:
        super().__post_init__()
        rho = _check(self.rho, "rho")
        if rho >= 1.0:
            raise BadInput(f"must be in [0, 1), got {self.rho!r}", key=("rho",))
        if not callable(getattr(self.marginal, "ppf", None)):
            raise BadInput(
                "must be a distribution with an inverse CDF (not a sum, ar1 or markov model)",
                key=("marginal",),
            )
        object.__setattr__(self, "rho", rho)

    def scores(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """The stationary Gaussian AR(1) sequence z (n,), unit variance."""
        from scipy.signal import lfilter

        e = rng.standard_normal(n)
        e[1:] *= math.sqrt(1.0 - self.rho**2)
        return lfilter([1.0], [1.0, -self.rho], e)

    def delays(self, rng: np.random.Generator, n: int, dt: float | None = None) -> np.ndarray:
        """``n`` successive delays [s] (n,)."""
        from scipy import special

        x = self.marginal.quantile(special.ndtr(self.scores(rng, n)), dt)
        return self._clip(x, self.unit_seconds(dt) if self.clipped else 1.0)

    def bounds_s(self, dt: float | None = None) -> tuple[float, float]:
        """(smallest, largest) possible delay [s]: the marginal's."""
        lo, hi = self.marginal.bounds_s(dt)
        return self._clip_bounds(lo, hi, dt)

    def to_dict(self) -> dict[str, Any]:
        """The TOML table."""
        return self._table(rho=self.rho, marginal=self.marginal.to_dict())


@DELAYS.register("markov")
@dataclass(frozen=True)
class MarkovModulated(_Combined):
    """Two regimes, good and bad, switching per packet as a Markov chain.

    The chain starts in its stationary distribution (bad with probability p / (p + r)).

    Attributes:
        good: the delay model in the good state.
        bad: the delay model in the bad state.
        p: P(good → bad) per packet.
        r: P(bad → good) per packet.
    """

    good: Delay
    bad: Delay
    p: float
    r: float

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("p", "r"):
            value = _check(getattr(self, name), name)
            if value > 1.0:
                raise BadInput(f"must be a probability in [0, 1], got {value!r}", key=(name,))
            object.__setattr__(self, name, value)
        if self.p + self.r == 0:
            raise BadInput("p, r: at least one transition probability must be > 0", key=("p",))

    def states(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """The chain's states (n,) bool, True = bad."""
        from testbed.network.loss import markov_states

        return markov_states(rng, n, self.p, self.r)

    def delays(self, rng: np.random.Generator, n: int, dt: float | None = None) -> np.ndarray:
        """``n`` successive delays [s] (n,)."""
        bad = self.states(rng, n)
        x = np.where(bad, self.bad.delays(rng, n, dt), self.good.delays(rng, n, dt))
        return self._clip(x, self.unit_seconds(dt) if self.clipped else 1.0)

    def bounds_s(self, dt: float | None = None) -> tuple[float, float]:
        """(smallest, largest) possible delay [s]."""
        (g0, g1), (b0, b1) = self.good.bounds_s(dt), self.bad.bounds_s(dt)
        lo, hi = min(g0, b0), max(g1, b1)
        return self._clip_bounds(lo, hi, dt)

    def to_dict(self) -> dict[str, Any]:
        """The TOML table."""
        return self._table(p=self.p, r=self.r, good=self.good.to_dict(), bad=self.bad.to_dict())
