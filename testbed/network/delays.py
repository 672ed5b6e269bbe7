"""Delay models in seconds: distributions, floors and caps, sums, correlation, regimes.

Every model draws a whole sequence of per-packet delays [s] at once with :meth:`sample`
(``rng`` a :class:`numpy.random.Generator`), so a channel built from it is deterministic given
its seed. The marginal models (:class:`Constant`, :class:`Uniform`, :class:`TruncatedNormal`,
:class:`Gamma`, :class:`LogNormal`, :class:`ShiftedPareto`, :class:`Empirical`) also give their
distribution as a frozen ``scipy.stats`` object (:meth:`Marginal.scipy`), which is what the
tests check the draws against and what ``testbed network fit`` fits.

Combinators:

* :class:`Clipped` — a floor and a cap: ``min(cap, max(floor, d))`` (mass piles up at the
  floor and the cap; a truncated normal instead re-normalises, see :class:`TruncatedNormal`);
* :class:`Sum` — independent parts added ("inherent + added", the paper's Table 5);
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

:class:`StepDelay` wraps an integer-step :class:`testbed.network.channel.DelayModel` so that it
can be summed with models in seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from testbed.errors import BadInput

# scipy is imported where it is used: ``testbed network stats`` and the simulation's start-up
# need these classes but not scipy.stats (about a second to import).

__all__ = [
    "AR1",
    "Clipped",
    "Constant",
    "Delay",
    "Empirical",
    "Gamma",
    "LogNormal",
    "Marginal",
    "MarkovModulated",
    "Mixture",
    "ShiftedPareto",
    "StepDelay",
    "Sum",
    "TruncatedNormal",
    "Uniform",
]


@runtime_checkable
class Delay(Protocol):
    """What a channel needs of a delay model."""

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` successive per-packet delays [s], float64 (n,)."""
        ...

    @property
    def bounds(self) -> tuple[float, float]:
        """(smallest, largest) possible delay [s]; the largest may be ``inf``."""
        ...

    def to_dict(self) -> dict[str, Any]:
        """A TOML-ready description (seconds), read back by :func:`testbed.network.spec`."""
        ...


def _check(value: float, name: str, low: float = 0.0, strict: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating):
        raise BadInput(f"{name}: must be a number, got {value!r}")
    value = float(value)
    ok = math.isfinite(value) and (value > low if strict else value >= low)
    if not ok:
        raise BadInput(f"{name}: must be {'>' if strict else '>='} {low:g}, got {value!r}")
    return value


class Marginal:
    """A distribution of independent delays with a ``scipy.stats`` equivalent."""

    def scipy(self) -> Any:
        """The frozen ``scipy.stats`` distribution of one delay [s]."""
        raise NotImplementedError

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Inverse CDF [s] at probabilities ``u`` (n,)."""
        return np.asarray(self.scipy().ppf(u), dtype=float)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` independent delays [s] (inverse-CDF sampling unless faster is known)."""
        return self.ppf(rng.random(n))

    @property
    def bounds(self) -> tuple[float, float]:
        """The support [s]."""
        lo, hi = self.scipy().support()
        return float(lo), float(hi)


@dataclass(frozen=True)
class Constant(Marginal):
    """Always ``value`` [s]."""

    value: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "value", _check(self.value, "value"))

    def scipy(self) -> Any:
        """The frozen ``scipy.stats`` distribution [s]."""
        from scipy import stats

        return stats.uniform(self.value, 0.0)

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Inverse CDF [s] at probabilities ``u``."""
        return np.full(np.shape(u), self.value)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` successive delays [s] (n,)."""
        return np.full(n, self.value)

    @property
    def bounds(self) -> tuple[float, float]:
        """(smallest, largest) delay [s]."""
        return self.value, self.value

    def to_dict(self) -> dict[str, Any]:
        """The TOML table (seconds)."""
        return {"kind": "constant", "unit": "s", "value": self.value}


@dataclass(frozen=True)
class Uniform(Marginal):
    """Uniform on [low, high] [s] (netem's default jitter: delay ± jitter)."""

    low: float
    high: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "low", _check(self.low, "low"))
        object.__setattr__(self, "high", _check(self.high, "high"))
        if self.high < self.low:
            raise BadInput(f"high: must be >= low ({self.low}), got {self.high}")

    def scipy(self) -> Any:
        """The frozen ``scipy.stats`` distribution [s]."""
        from scipy import stats

        return stats.uniform(self.low, self.high - self.low)

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Inverse CDF [s] at probabilities ``u``."""
        return self.low + (self.high - self.low) * np.asarray(u)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` successive delays [s] (n,)."""
        return self.ppf(rng.random(n))

    @property
    def bounds(self) -> tuple[float, float]:
        """(smallest, largest) delay [s]."""
        return self.low, self.high

    def to_dict(self) -> dict[str, Any]:
        """The TOML table (seconds)."""
        return {"kind": "uniform", "unit": "s", "low": self.low, "high": self.high}


@dataclass(frozen=True)
class TruncatedNormal(Marginal):
    """A normal (mean, std) [s] truncated to [low, high] and re-normalised (low default 0)."""

    mean: float
    std: float
    low: float = 0.0
    high: float = math.inf

    def __post_init__(self) -> None:
        if isinstance(self.mean, bool) or not math.isfinite(float(self.mean)):
            raise BadInput(f"mean: must be a finite number, got {self.mean!r}")
        object.__setattr__(self, "mean", float(self.mean))
        object.__setattr__(self, "std", _check(self.std, "std", strict=True))
        object.__setattr__(self, "low", _check(self.low, "low"))
        high = float(self.high)
        if not high > self.low:
            raise BadInput(f"high: must be > low ({self.low}), got {self.high!r}")
        object.__setattr__(self, "high", high)
        from scipy import special

        a, b = (self.low - self.mean) / self.std, (high - self.mean) / self.std
        if special.ndtr(b) - special.ndtr(a) < 1e-12:
            raise BadInput("mean, std: [low, high] holds no probability of this normal")

    def scipy(self) -> Any:
        """The frozen ``scipy.stats`` distribution [s]."""
        from scipy import stats

        a, b = (self.low - self.mean) / self.std, (self.high - self.mean) / self.std
        return stats.truncnorm(a, b, loc=self.mean, scale=self.std)

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Inverse CDF [s] at probabilities ``u``."""
        # Φ⁻¹ on the truncated probability range, computed directly (scipy's truncnorm.ppf is
        # a hundred times slower and this is the sampling path).
        from scipy import special

        a, b = (self.low - self.mean) / self.std, (self.high - self.mean) / self.std
        lo, hi = special.ndtr(a), special.ndtr(b)
        z = special.ndtri(lo + (hi - lo) * np.asarray(u))
        return np.clip(self.mean + self.std * z, self.low, self.high)

    @property
    def bounds(self) -> tuple[float, float]:
        """(smallest, largest) delay [s]."""
        return self.low, self.high

    def to_dict(self) -> dict[str, Any]:
        """The TOML table (seconds)."""
        d: dict[str, Any] = {"kind": "normal", "unit": "s", "mean": self.mean, "std": self.std}
        d["low"] = self.low
        if math.isfinite(self.high):
            d["high"] = self.high
        return d


@dataclass(frozen=True)
class Gamma(Marginal):
    """``loc`` + Gamma(shape, scale) [s]: a floor plus a skewed body (queueing)."""

    shape: float
    scale: float
    loc: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "shape", _check(self.shape, "shape", strict=True))
        object.__setattr__(self, "scale", _check(self.scale, "scale", strict=True))
        object.__setattr__(self, "loc", _check(self.loc, "loc"))

    def scipy(self) -> Any:
        """The frozen ``scipy.stats`` distribution [s]."""
        from scipy import stats

        return stats.gamma(self.shape, loc=self.loc, scale=self.scale)

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Inverse CDF [s] at probabilities ``u``."""
        from scipy import special

        # What scipy's gamma.ppf computes, without its argument handling (the AR(1) path).
        return special.gammaincinv(self.shape, np.asarray(u, dtype=float)) * self.scale + self.loc

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` successive delays [s] (n,)."""
        return self.loc + rng.gamma(self.shape, self.scale, n)

    def to_dict(self) -> dict[str, Any]:
        """The TOML table (seconds)."""
        return {"kind": "gamma", "unit": "s", "shape": self.shape, "scale": self.scale,
                "loc": self.loc}  # fmt: skip


@dataclass(frozen=True)
class LogNormal(Marginal):
    """``loc`` + exp(N(mu, sigma²)) [s]; ``exp(mu)`` is the median above ``loc``."""

    mu: float
    sigma: float
    loc: float = 0.0

    def __post_init__(self) -> None:
        if isinstance(self.mu, bool) or not math.isfinite(float(self.mu)):
            raise BadInput(f"mu: must be a finite number, got {self.mu!r}")
        object.__setattr__(self, "mu", float(self.mu))
        object.__setattr__(self, "sigma", _check(self.sigma, "sigma", strict=True))
        object.__setattr__(self, "loc", _check(self.loc, "loc"))

    def scipy(self) -> Any:
        """The frozen ``scipy.stats`` distribution [s]."""
        from scipy import stats

        return stats.lognorm(self.sigma, loc=self.loc, scale=math.exp(self.mu))

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` successive delays [s] (n,)."""
        return self.loc + rng.lognormal(self.mu, self.sigma, n)

    def to_dict(self) -> dict[str, Any]:
        """The TOML table (seconds)."""
        return {"kind": "lognormal", "unit": "s", "mu": self.mu, "sigma": self.sigma,
                "loc": self.loc}  # fmt: skip


@dataclass(frozen=True)
class ShiftedPareto(Marginal):
    """``loc`` + Lomax(shape, scale) [s]: a heavy tail starting at ``loc``.

    The density above ``loc`` is ``shape/scale · (1 + x/scale)^−(shape+1)`` (a Pareto shifted
    so that its support starts at ``loc``; ``scipy.stats.lomax``); the mean is finite for
    shape > 1, the variance for shape > 2.
    """

    shape: float
    scale: float
    loc: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "shape", _check(self.shape, "shape", strict=True))
        object.__setattr__(self, "scale", _check(self.scale, "scale", strict=True))
        object.__setattr__(self, "loc", _check(self.loc, "loc"))

    def scipy(self) -> Any:
        """The frozen ``scipy.stats`` distribution [s]."""
        from scipy import stats

        return stats.lomax(self.shape, loc=self.loc, scale=self.scale)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` successive delays [s] (n,)."""
        return self.loc + self.scale * rng.pareto(self.shape, n)

    def to_dict(self) -> dict[str, Any]:
        """The TOML table (seconds)."""
        return {"kind": "pareto", "unit": "s", "shape": self.shape, "scale": self.scale,
                "loc": self.loc}  # fmt: skip


@dataclass(frozen=True, eq=False)
class Empirical(Marginal):
    """Delays drawn with replacement from measured samples [s] (e.g. a trace's delays).

    Attributes:
        samples: the measured delays [s] (m,), finite and >= 0.
        file: where they came from (written back by :meth:`to_dict`), "" when given in code.
        column: the CSV column they were read from.
    """

    samples: np.ndarray
    file: str = ""
    column: str = "delay"
    _sorted: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        s = np.asarray(self.samples, dtype=float).ravel()
        if s.size == 0:
            raise BadInput(f"{self.file or 'samples'}: no delays to draw from")
        if not np.all(np.isfinite(s)) or np.any(s < 0):
            raise BadInput(f"{self.file or 'samples'}: delays must be finite and >= 0")
        object.__setattr__(self, "samples", s)
        object.__setattr__(self, "_sorted", np.sort(s))

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, Empirical)
            and self.file == other.file
            and np.array_equal(self.samples, other.samples)
        )

    def __hash__(self) -> int:
        return hash((self.file, self.samples.size, float(self.samples.sum())))

    def scipy(self) -> Any:
        """The frozen ``scipy.stats`` distribution [s]."""
        from scipy import stats

        return stats.rv_histogram(np.histogram(self.samples, bins="auto"), density=False)

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Inverse CDF [s] at probabilities ``u``."""
        # The empirical quantile: each sample equally likely.
        idx = np.minimum(
            (np.asarray(u) * self._sorted.size).astype(np.int64), self._sorted.size - 1
        )
        return self._sorted[idx]

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` successive delays [s] (n,)."""
        return self.samples[rng.integers(0, self.samples.size, n)]

    @property
    def bounds(self) -> tuple[float, float]:
        """(smallest, largest) delay [s]."""
        return float(self._sorted[0]), float(self._sorted[-1])

    def to_dict(self) -> dict[str, Any]:
        """The TOML table (seconds)."""
        if self.file:
            return {"kind": "empirical", "file": self.file, "column": self.column}
        return {"kind": "empirical", "samples": [float(x) for x in self.samples]}


class _MixtureDist:
    """The few methods of a frozen ``scipy.stats`` distribution a :class:`Mixture` needs."""

    def __init__(self, mix: Mixture) -> None:
        self.mix = mix
        self.parts = [c.scipy() for c in mix.components]

    def pdf(self, x: np.ndarray) -> np.ndarray:
        """Density [1/s] at ``x`` [s]."""
        return sum(w * d.pdf(x) for w, d in zip(self.mix.weights, self.parts, strict=True))

    def logpdf(self, x: np.ndarray) -> np.ndarray:
        """Log density at ``x`` [s] (log-sum-exp over the components)."""
        from scipy.special import logsumexp

        with np.errstate(divide="ignore"):
            terms = [math.log(w) + d.logpdf(x) for w, d in zip(self.mix.weights, self.parts,
                                                               strict=True)]  # fmt: skip
        return logsumexp(np.stack(terms), axis=0)

    def cdf(self, x: np.ndarray) -> np.ndarray:
        """CDF at ``x`` [s]."""
        return sum(w * d.cdf(x) for w, d in zip(self.mix.weights, self.parts, strict=True))

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Inverse CDF [s] at probabilities ``u``."""
        return self.mix.ppf(u)

    def support(self) -> tuple[float, float]:
        """The support [s]."""
        return self.mix.bounds


@dataclass(frozen=True)
class Mixture(Marginal):
    """A finite mixture: each delay drawn from component i with probability ``weights[i]``.

    Attributes:
        components: the distributions (each a :class:`Marginal`, seconds).
        weights: their probabilities, > 0, summing to 1 (within 1e-4; re-normalised).
    """

    components: tuple[Any, ...]
    weights: tuple[float, ...]

    def __post_init__(self) -> None:
        comps, weights = tuple(self.components), tuple(self.weights)
        if not comps:
            raise BadInput("components: a 'mixture' delay needs at least one component")
        if len(weights) != len(comps):
            raise BadInput(f"weights: one per component ({len(comps)}), got {len(weights)}")
        for i, c in enumerate(comps):
            if not isinstance(c, Marginal) or isinstance(c, Empirical):
                raise BadInput(
                    f"components[{i}]: must be a distribution in seconds (constant, uniform, "
                    "normal, gamma, lognormal, pareto, mixture)"
                )
        w = [_check(x, f"weights[{i}]", strict=True) for i, x in enumerate(weights)]
        if abs(sum(w) - 1.0) > 1e-4:
            raise BadInput(f"weights: must sum to 1, got {sum(w):g}")
        total = sum(w)
        object.__setattr__(self, "components", comps)
        object.__setattr__(self, "weights", tuple(x / total for x in w))

    def scipy(self) -> Any:
        """A distribution object with ``pdf``, ``logpdf``, ``cdf``, ``ppf`` and ``support``."""
        return _MixtureDist(self)

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Inverse CDF [s] at probabilities ``u`` (bisection between the components' own)."""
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
        """``n`` independent delays [s] (n,): a component per packet, then its draws."""
        which = rng.choice(len(self.components), size=n, p=np.asarray(self.weights))
        out = np.empty(n)
        for i, c in enumerate(self.components):
            mask = which == i
            out[mask] = c.sample(rng, int(mask.sum()))
        return out

    @property
    def bounds(self) -> tuple[float, float]:
        """(smallest, largest) delay [s]."""
        b = [c.bounds for c in self.components]
        return min(x[0] for x in b), max(x[1] for x in b)

    def to_dict(self) -> dict[str, Any]:
        """The TOML table (seconds)."""
        return {"kind": "mixture", "weights": list(self.weights),
                "components": [c.to_dict() for c in self.components]}  # fmt: skip


@dataclass(frozen=True)
class Clipped:
    """A model with a floor and / or a cap: ``min(cap, max(floor, d))`` [s]."""

    inner: Any
    floor: float = 0.0
    cap: float = math.inf

    def __post_init__(self) -> None:
        object.__setattr__(self, "floor", _check(self.floor, "floor"))
        cap = float(self.cap)
        if not cap >= self.floor:
            raise BadInput(f"cap: must be >= floor ({self.floor}), got {self.cap!r}")
        object.__setattr__(self, "cap", cap)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` successive delays [s] (n,)."""
        return np.clip(self.inner.sample(rng, n), self.floor, self.cap)

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Inverse CDF [s] at probabilities ``u``."""
        return np.clip(self.inner.ppf(u), self.floor, self.cap)

    @property
    def bounds(self) -> tuple[float, float]:
        """(smallest, largest) delay [s]."""
        lo, hi = self.inner.bounds
        return min(max(lo, self.floor), self.cap), max(min(hi, self.cap), self.floor)

    def to_dict(self) -> dict[str, Any]:
        """The TOML table (seconds)."""
        d = dict(self.inner.to_dict())
        if self.floor > 0:
            d["floor"] = self.floor
        if math.isfinite(self.cap):
            d["cap"] = self.cap
        return d


@dataclass(frozen=True)
class Sum:
    """The sum of independent parts [s] (inherent + added)."""

    parts: tuple[Any, ...]

    def __post_init__(self) -> None:
        if not self.parts:
            raise BadInput("parts: a 'sum' delay model needs at least one part")
        object.__setattr__(self, "parts", tuple(self.parts))

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` successive delays [s] (n,)."""
        total = np.zeros(n)
        for part in self.parts:
            total += part.sample(rng, n)
        return total

    @property
    def bounds(self) -> tuple[float, float]:
        """(smallest, largest) delay [s]."""
        return (
            float(sum(p.bounds[0] for p in self.parts)),
            float(sum(p.bounds[1] for p in self.parts)),
        )

    def to_dict(self) -> dict[str, Any]:
        """The TOML table (seconds)."""
        return {"kind": "sum", "parts": [p.to_dict() for p in self.parts]}


@dataclass(frozen=True)
class AR1:
    """Correlated delays with the marginal's distribution (Gaussian copula, lag-1 ρ).

    Attributes:
        marginal: the delay distribution of each packet (anything with ``ppf``).
        rho: the AR(1) coefficient of the normal scores, in [0, 1).
    """

    marginal: Any
    rho: float

    def __post_init__(self) -> None:
        rho = _check(self.rho, "rho")
        if rho >= 1.0:
            raise BadInput(f"rho: must be in [0, 1), got {self.rho!r}")
        if not hasattr(self.marginal, "ppf"):
            raise BadInput("marginal: must be a distribution (not a sum, ar1 or markov model)")
        object.__setattr__(self, "rho", rho)

    def scores(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """The stationary Gaussian AR(1) sequence z (n,), unit variance."""
        from scipy.signal import lfilter

        e = rng.standard_normal(n)
        e[1:] *= math.sqrt(1.0 - self.rho**2)
        return lfilter([1.0], [1.0, -self.rho], e)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` successive delays [s] (n,)."""
        from scipy import special

        return self.marginal.ppf(special.ndtr(self.scores(rng, n)))

    @property
    def bounds(self) -> tuple[float, float]:
        """(smallest, largest) delay [s]."""
        return self.marginal.bounds

    def to_dict(self) -> dict[str, Any]:
        """The TOML table (seconds)."""
        return {"kind": "ar1", "rho": self.rho, "marginal": self.marginal.to_dict()}


@dataclass(frozen=True)
class MarkovModulated:
    """Two regimes, good and bad, switching per packet as a Markov chain.

    The chain starts in its stationary distribution (bad with probability p / (p + r)).

    Attributes:
        good: the delay model in the good state.
        bad: the delay model in the bad state.
        p: P(good → bad) per packet.
        r: P(bad → good) per packet.
    """

    good: Any
    bad: Any
    p: float
    r: float

    def __post_init__(self) -> None:
        for name in ("p", "r"):
            value = _check(getattr(self, name), name)
            if value > 1.0:
                raise BadInput(f"{name}: must be a probability in [0, 1], got {value!r}")
            object.__setattr__(self, name, value)
        if self.p + self.r == 0:
            raise BadInput("p, r: at least one transition probability must be > 0")

    def states(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """The chain's states (n,) bool, True = bad."""
        from testbed.network.loss import markov_states

        return markov_states(rng, n, self.p, self.r)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` successive delays [s] (n,)."""
        bad = self.states(rng, n)
        return np.where(bad, self.bad.sample(rng, n), self.good.sample(rng, n))

    @property
    def bounds(self) -> tuple[float, float]:
        """(smallest, largest) delay [s]."""
        (g0, g1), (b0, b1) = self.good.bounds, self.bad.bounds
        return min(g0, b0), max(g1, b1)

    def to_dict(self) -> dict[str, Any]:
        """The TOML table (seconds)."""
        return {
            "kind": "markov",
            "p": self.p,
            "r": self.r,
            "good": self.good.to_dict(),
            "bad": self.bad.to_dict(),
        }


@dataclass(frozen=True)
class StepDelay:
    """An integer-step model (:class:`testbed.network.channel.DelayModel`) in seconds."""

    model: Any
    dt: float

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` successive delays [s] (n,)."""
        return self.model.draw(rng, n) * self.dt

    @property
    def bounds(self) -> tuple[float, float]:
        """(smallest, largest) delay [s]."""
        return self.model.low * self.dt, self.model.high * self.dt

    def to_dict(self) -> dict[str, Any]:
        """The TOML table (seconds)."""
        return self.model.to_dict()
