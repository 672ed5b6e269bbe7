"""The network emulator: delay models and the two channels between vehicle and cloud.

Time is counted in control steps k (period T_c). Every packet is stamped with the step it was
sent at; the channel draws its delay d (in steps) when it is sent, and delivers it at step
k + d, before the receiver runs in that step (a delay of 0 means "within the same cycle").
Each packet may be lost with a fixed probability.

The receiver at either end keeps the *freshest* packet it holds (the largest stamp): a packet
that arrives after a newer one is stale and dropped. The effective delay at step k is therefore
``k - stamp(held)``, which for a bounded delay model without loss stays within the model's
bounds. The uplink carries sensor packets (the output delay d^O), the downlink carries commands
(the input delay d^I); the actuator holds the last command (zero-order hold).

Every packet is logged: send step, drawn delay, arrival step, lost, used (it became the freshest
held packet on arrival).

A second receiver rule, ``delay-line``, is the paper's own delay model (eqs. ``abs_sys_1`` and
``abs_sys_2``, and Simulink's variable transport delay it was simulated with): at each step k
the receiver reads the sample stamped k − d_k, with d_k drawn afresh per step. Successive reads
can then go back in time (the read at k+1 can be older than the one at k), which a packet
receiver that keeps the freshest packet never does; the effective delay is exactly the drawn
one. With loss, a read whose packet was lost repeats the previous read.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import pandas as pd

__all__ = ["Channel", "ChannelConfig", "DelayKind", "DelayModel", "ReceiverRule"]

DelayKind = Literal["constant", "uniform", "sum"]
ReceiverRule = Literal["freshest", "delay-line"]


@dataclass(frozen=True)
class DelayModel:
    """A bounded per-packet delay in control steps.

    Attributes:
        kind: ``constant`` (always ``low``), ``uniform`` (integers uniform on [low, high]),
            or ``sum`` (the sum of the independent ``parts``, e.g. inherent + added delay as in
            the paper's Table 5).
        low: smallest delay [steps] (for ``sum``, derived from the parts).
        high: largest delay [steps] (for ``sum``, derived from the parts).
        parts: the summed models, for ``kind = "sum"``.
    """

    kind: DelayKind = "uniform"
    low: int = 0
    high: int = 0
    parts: tuple[DelayModel, ...] = ()

    def __post_init__(self) -> None:
        if self.kind not in ("constant", "uniform", "sum"):
            raise ValueError(
                f"kind: unknown delay model {self.kind!r}; allowed: constant, uniform, sum"
            )
        if self.kind == "sum":
            if not self.parts:
                raise ValueError("parts: a 'sum' delay model needs at least one part")
            object.__setattr__(self, "low", sum(p.low for p in self.parts))
            object.__setattr__(self, "high", sum(p.high for p in self.parts))
            return
        for name in ("low", "high"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer):
                raise ValueError(f"{name}: must be an integer number of steps, got {value!r}")
            if value < 0:
                raise ValueError(f"{name}: must be >= 0 steps, got {value}")
        if self.kind == "constant":
            object.__setattr__(self, "high", self.low)
        if self.low > self.high:
            raise ValueError(
                f"low, high: need low <= high (h1 <= h2), got low={self.low}, high={self.high}"
            )

    @classmethod
    def constant(cls, steps: int) -> DelayModel:
        """Always ``steps``."""
        return cls("constant", steps, steps)

    @classmethod
    def uniform(cls, low: int, high: int) -> DelayModel:
        """Integers uniform on [low, high], as in the paper's simulation."""
        return cls("uniform", low, high)

    @classmethod
    def sum_of(cls, *parts: DelayModel) -> DelayModel:
        """The sum of independent parts (inherent + added)."""
        return cls("sum", parts=tuple(parts))

    @property
    def bounds(self) -> tuple[int, int]:
        """(h1, h2) [steps]."""
        return self.low, self.high

    def draw(self, rng: np.random.Generator, size: int) -> np.ndarray:
        """``size`` delays [steps] as an int64 array."""
        if self.kind == "constant":
            return np.full(size, self.low, dtype=np.int64)
        if self.kind == "uniform":
            return rng.integers(self.low, self.high + 1, size=size, dtype=np.int64)
        total = np.zeros(size, dtype=np.int64)
        for part in self.parts:
            total += part.draw(rng, size)
        return total

    def to_dict(self) -> dict[str, Any]:
        """A TOML-ready description."""
        if self.kind == "sum":
            return {"kind": "sum", "parts": [p.to_dict() for p in self.parts]}
        return {"kind": self.kind, "low": int(self.low), "high": int(self.high)}


@dataclass(frozen=True)
class ChannelConfig:
    """One direction of the network.

    Attributes:
        delay: the delay model (per packet for ``freshest``, per read for ``delay-line``).
        loss: probability that a packet is lost [0, 1).
        rule: ``freshest`` (a packet network: the receiver keeps the newest packet it holds)
            or ``delay-line`` (the paper's model: each step reads the sample d_k steps old).
    """

    delay: DelayModel
    loss: float = 0.0
    rule: ReceiverRule = "freshest"

    def __post_init__(self) -> None:
        if self.rule not in ("freshest", "delay-line"):
            raise ValueError(f"rule: must be 'freshest' or 'delay-line', got {self.rule!r}")
        if not (np.isfinite(self.loss) and 0.0 <= self.loss < 1.0):
            raise ValueError(f"loss: must be a probability in [0, 1), got {self.loss!r}")


class Channel:
    """A packet channel with bounded delay, loss and the freshest-packet rule at the receiver.

    All randomness is drawn up front for ``n_steps`` packets from ``rng``, so a channel is
    deterministic given its seed and independent of what is sent through it.

    Args:
        config: delay model and loss probability.
        n_steps: number of steps (one packet sent per step).
        rng: the channel's own generator.
        payload_size: length of each packet's payload vector.
    """

    def __init__(
        self,
        config: ChannelConfig,
        n_steps: int,
        rng: np.random.Generator,
        payload_size: int = 1,
    ) -> None:
        if n_steps <= 0:
            raise ValueError(f"n_steps: must be > 0, got {n_steps}")
        self.config = config
        self.n_steps = n_steps
        self.delay = config.delay.draw(rng, n_steps)
        self.lost = (
            rng.random(n_steps) < config.loss if config.loss > 0 else np.zeros(n_steps, bool)
        )
        self.arrival = np.arange(n_steps, dtype=np.int64) + self.delay
        self.used = np.zeros(n_steps, dtype=bool)
        self.payload = np.zeros((n_steps, payload_size))
        self.rule = config.rule
        if self.rule == "freshest":
            # Packets bucketed by arrival step: at step k only the newest arrival can matter.
            self._newest_arriving = np.full(n_steps, -1, dtype=np.int64)
            for stamp in np.flatnonzero(~self.lost):
                a = self.arrival[stamp]
                if a < n_steps and stamp > self._newest_arriving[a]:
                    self._newest_arriving[a] = stamp
        else:
            # The delay belongs to the read at step k: it reads the sample stamped k - d_k.
            read = np.arange(n_steps, dtype=np.int64) - self.delay
            ok = read >= 0
            ok[ok] &= ~self.lost[read[ok]]
            self._read = np.where(ok, read, -1)
            self.arrival = np.full(n_steps, -1, dtype=np.int64)
        self.held = -1  # stamp of the packet held, -1 before the first arrival
        self._sent = 0

    def send(self, k: int, payload: np.ndarray | float) -> None:
        """Send the packet stamped ``k`` (packets must be sent in step order)."""
        if k != self._sent:
            raise ValueError(f"send: packets must be sent in order, expected step {self._sent}")
        self.payload[k] = payload
        self._sent += 1

    def deliver(self, k: int) -> int:
        """Deliver everything arriving at step ``k``; return the stamp held (-1 if none yet).

        Called once per step, after ``send(k, ...)``, so that a 0-step delay arrives at once.
        """
        if self.rule == "delay-line":
            read = self._read[k]
            if read >= 0:
                self.held = int(read)
                if not self.used[read]:
                    self.used[read] = True
                    self.arrival[read] = k
            return self.held
        newest = self._newest_arriving[k]
        if newest > self.held:
            self.held = int(newest)
            self.used[newest] = True
        return self.held

    def effective_delay(self, k: int) -> int:
        """``k - stamp(held)``, or -1 while nothing has arrived."""
        return k - self.held if self.held >= 0 else -1

    def log(self) -> pd.DataFrame:
        """The packet log: one row per packet sent.

        For ``delay-line`` channels ``delay`` is the delay drawn for the read at that step and
        ``arrival_step`` the first step the packet was read (-1 if never).
        """
        n = self._sent
        return pd.DataFrame(
            {
                "send_step": np.arange(n),
                "delay": self.delay[:n],
                "arrival_step": np.where(self.lost[:n], -1, self.arrival[:n]),
                "lost": self.lost[:n],
                "used": self.used[:n],
            }
        )
