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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from testbed.errors import BadInput

__all__ = ["Bernoulli", "GilbertElliott", "LossModel", "burst_lengths", "markov_states"]


def _probability(value: object, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating):
        raise BadInput(f"{name}: must be a probability in [0, 1], got {value!r}")
    v = float(value)
    if not (math.isfinite(v) and 0.0 <= v <= 1.0):
        raise BadInput(f"{name}: must be a probability in [0, 1], got {value!r}")
    return v


@dataclass(frozen=True)
class Bernoulli:
    """Each packet lost independently with probability ``rate`` in [0, 1)."""

    rate: float = 0.0

    def __post_init__(self) -> None:
        rate = _probability(self.rate, "loss")
        if rate >= 1.0:
            raise BadInput(f"loss: must be a probability in [0, 1), got {self.rate!r}")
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


@dataclass(frozen=True)
class GilbertElliott:
    """Gilbert–Elliott loss with netem's parameters (fractions in [0, 1]).

    Attributes:
        p: P(G → B) per packet.
        r: P(B → G) per packet; None for netem's default 1 - p.
        one_minus_h: loss probability in B (netem's ``1-h``), default 1.
        one_minus_k: loss probability in G (netem's ``1-k``), default 0.
    """

    p: float
    r: float | None = None
    one_minus_h: float = 1.0
    one_minus_k: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "p", _probability(self.p, "loss.p"))
        r = 1.0 - self.p if self.r is None else self.r
        object.__setattr__(self, "r", _probability(r, "loss.r"))
        object.__setattr__(self, "one_minus_h", _probability(self.one_minus_h, "loss.1-h"))
        object.__setattr__(self, "one_minus_k", _probability(self.one_minus_k, "loss.1-k"))
        if self.p + self.r == 0:
            raise BadInput("loss.p, loss.r: at least one transition probability must be > 0")
        if self.loss_rate >= 1.0:
            raise BadInput("loss: this Gilbert–Elliott model loses every packet")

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


LossModel = Bernoulli | GilbertElliott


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
