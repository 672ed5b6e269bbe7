"""Packet loss models: Bernoulli and Gilbert–Elliott (netem's ``gemodel p r 1-h 1-k``).

Gilbert–Elliott is a two-state chain per packet, good (G) and bad (B): a packet is lost with
probability ``1 - k`` in G and ``1 - h`` in B, then the chain moves, G → B with probability
``p`` and B → G with probability ``r``. The four numbers are netem's, in netem's order and
meaning (``tc qdisc … netem loss gemodel p r 1-h 1-k``, as fractions here, not percentages),
with netem's defaults: ``r = 1 - p``, ``1-h = 1`` (every packet lost in B), ``1-k = 0`` (none
lost in G). As in the kernel, a packet's fate is decided by the state the chain is in when the
packet is sent. The chain starts in its stationary distribution (netem starts in G).

Closed forms (used by the tests): with π_B = p / (p + r), the loss rate is
π_G (1-k) + π_B (1-h); the mean length of a run of consecutive losses is
P(loss) / P(loss, then no loss), both from the chain's matrices.

The kinds are registered in :data:`LOSSES` where they are defined; a loss table's keys are its
model's dataclass fields (``"1-h"`` and ``"1-k"`` are the table keys of ``one_minus_h`` and
``one_minus_k``). A plug-in loss model derives from :class:`Loss` and is named in ``kind`` like
a delay model (``package.module:Class``, ``file.py:Class`` or an entry point of
``testbed.losses``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from testbed.errors import BadInput
from testbed.registry import Registry, fields_table

__all__ = [
    "LOSSES",
    "Bernoulli",
    "GilbertElliott",
    "Loss",
    "LossModel",
    "burst_lengths",
    "markov_states",
]


def _probability(value: object, key: tuple[str, ...]) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating):
        raise BadInput(f"must be a probability in [0, 1], got {value!r}", key=key)
    v = float(value)
    if not (math.isfinite(v) and 0.0 <= v <= 1.0):
        raise BadInput(f"must be a probability in [0, 1], got {value!r}", key=key)
    return v


class Loss:
    """The base of every loss model: :meth:`draw` the lost flags of ``n`` packets."""

    @classmethod
    def from_table(cls, table: dict[str, Any], reader: Any) -> Any:
        """The loss model from its scenario table: its dataclass fields are the keys.

        ``reader`` is a :class:`testbed.network.spec.TableReader`; a class whose table differs
        from its fields overrides this.
        """
        return cls(**reader.fields(cls, table))

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        """Pickled by kind (a plug-in's class loads again in another process)."""
        return LOSSES.reduce(self)

    def draw(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Lost flags (n,) bool."""
        raise NotImplementedError(f"{type(self).__name__} does not implement draw(rng, n)")

    @property
    def loss_rate(self) -> float:
        """The long-run fraction of packets lost (NaN when not known in closed form)."""
        return math.nan

    def to_dict(self) -> Any:
        """The TOML table (its fields as keys)."""
        return {"kind": LOSSES.kind_of(type(self)), **fields_table(self)}


LOSSES = Registry("loss model", "testbed.losses", Loss)


@LOSSES.register("bernoulli")
@dataclass(frozen=True)
class Bernoulli(Loss):
    """Each packet lost independently with probability ``rate`` in [0, 1)."""

    rate: float = 0.0

    def __post_init__(self) -> None:
        rate = _probability(self.rate, ("rate",))
        if rate >= 1.0:
            raise BadInput(f"must be a probability in [0, 1), got {self.rate!r}", key=("rate",))
        object.__setattr__(self, "rate", rate)

    def draw(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Lost flags (n,) bool."""
        return rng.random(n) < self.rate if self.rate > 0 else np.zeros(n, dtype=bool)

    @property
    def loss_rate(self) -> float:
        """The long-run fraction of packets lost."""
        return self.rate

    @property
    def mean_burst_length(self) -> float:
        """Mean length of a run of consecutive losses [packets]."""
        return 1.0 / (1.0 - self.rate)

    def to_dict(self) -> float:
        """The TOML value (a number)."""
        return self.rate


@LOSSES.register("gilbert-elliott")
@dataclass(frozen=True)
class GilbertElliott(Loss):
    """Gilbert–Elliott loss with netem's parameters (fractions in [0, 1]).

    Attributes:
        p: P(G → B) per packet.
        r: P(B → G) per packet; None for netem's default 1 - p.
        one_minus_h: loss probability in B (netem's ``1-h``), default 1.
        one_minus_k: loss probability in G (netem's ``1-k``), default 0.
    """

    p: float
    r: float | None = None
    one_minus_h: float = field(default=1.0, metadata={"key": "1-h"})
    one_minus_k: float = field(default=0.0, metadata={"key": "1-k"})

    def __post_init__(self) -> None:
        object.__setattr__(self, "p", _probability(self.p, ("p",)))
        r = 1.0 - self.p if self.r is None else self.r
        object.__setattr__(self, "r", _probability(r, ("r",)))
        object.__setattr__(self, "one_minus_h", _probability(self.one_minus_h, ("1-h",)))
        object.__setattr__(self, "one_minus_k", _probability(self.one_minus_k, ("1-k",)))
        if self.p + self.r == 0:
            raise BadInput("p, r: at least one transition probability must be > 0", key=("p",))
        if self.loss_rate >= 1.0:
            raise BadInput("this Gilbert–Elliott model loses every packet")

    @property
    def _matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p, r = self.p, self.r
        T = np.array([[1 - p, p], [r, 1 - r]])  # rows: from G, from B
        pi = np.array([r, p]) / (p + r)
        lose = np.array([self.one_minus_k, self.one_minus_h])
        return T, pi, lose

    @property
    def loss_rate(self) -> float:
        """Closed form of the long-run fraction of packets lost."""
        _, pi, lose = self._matrices
        return float(pi @ lose)

    @property
    def mean_burst_length(self) -> float:
        """Closed form of the mean length of a run of consecutive losses [packets]."""
        T, pi, lose = self._matrices
        loss_then_ok = float((pi * lose) @ T @ (1 - lose))
        return self.loss_rate / loss_then_ok if loss_then_ok > 0 else math.inf

    def draw(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Lost flags (n,) bool."""
        bad = markov_states(rng, n, self.p, float(self.r))  # type: ignore[arg-type]
        return rng.random(n) < np.where(bad, self.one_minus_h, self.one_minus_k)

    def to_dict(self) -> dict[str, float]:
        """The TOML table."""
        return {
            "kind": "gilbert-elliott",
            "p": self.p,
            "r": float(self.r),  # type: ignore[arg-type]
            "1-h": self.one_minus_h,
            "1-k": self.one_minus_k,
        }


LossModel = Loss


def markov_states(rng: np.random.Generator, n: int, p: float, r: float) -> np.ndarray:
    """States (n,) bool (True = bad) of a two-state chain, P(G → B) = p, P(B → G) = r.

    The chain starts in its stationary distribution. Drawn as alternating sojourns (geometric
    with parameters p and r), which is the same law as a per-packet coin and a thousand times
    faster in numpy.
    """
    start_bad = rng.random() < p / (p + r)
    if p == 0 or r == 0:  # an absorbing state: the chain stays where it starts
        return np.full(n, start_bad)
    lengths: list[np.ndarray] = []
    total, first = 0, (r if start_bad else p)
    second = p if start_bad else r
    while total < n:
        m = max(16, int(1.2 * (n - total) / (1 / p + 1 / r)) + 16)
        pair = np.empty(2 * m, dtype=np.int64)
        pair[0::2] = rng.geometric(first, m)
        pair[1::2] = rng.geometric(second, m)
        lengths.append(pair)
        total += int(pair.sum())
    runs = np.concatenate(lengths)
    flags = np.zeros(runs.size, dtype=bool)
    flags[0::2] = start_bad
    flags[1::2] = not start_bad
    return np.repeat(flags, runs)[:n]


def burst_lengths(lost: np.ndarray) -> np.ndarray:
    """Lengths of the runs of consecutive True in ``lost`` (m,) int."""
    x = np.concatenate([[False], np.asarray(lost, dtype=bool), [False]]).astype(np.int8)
    edges = np.diff(x)
    return np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
