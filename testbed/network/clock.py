"""The clocks of vehicle and cloud: an offset and a drift between them.

Packets are stamped in the vehicle's clock. The cloud reads a sensor packet's age as its own
time minus the stamp, so with the cloud's clock ahead of the vehicle's by
``offset + drift · t`` [s] the controller's d^O is the true delay plus that much (rounded to
whole control steps; never below 0). The run's log keeps both: ``d_O`` (what the controller was
told) and ``d_O_true``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from testbed.errors import BadInput

__all__ = ["ClockConfig"]


@dataclass(frozen=True)
class ClockConfig:
    """The ``[network.clock]`` table.

    Attributes:
        offset: cloud clock minus vehicle clock at t = 0 [s] (positive: the cloud is ahead).
        drift: rate of change of that difference [s/s] (50e-6 is 50 ppm).
    """

    offset: float = 0.0
    drift: float = 0.0

    def __post_init__(self) -> None:
        for name, limit in (("offset", 10.0), ("drift", 1e-2)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise BadInput(f"{name}: must be a number, got {value!r}")
            if not (math.isfinite(value) and abs(value) <= limit):
                raise BadInput(f"{name}: must be within ±{limit:g}, got {value!r}")
            object.__setattr__(self, name, float(value))

    @property
    def active(self) -> bool:
        """Whether the clocks differ at all."""
        return self.offset != 0.0 or self.drift != 0.0

    def steps_ahead(self, t: float, dt: float) -> int:
        """The cloud's lead over the vehicle at time ``t`` [s], in whole control steps."""
        return round((self.offset + self.drift * t) / dt)

    def to_dict(self) -> dict[str, float]:
        """The TOML table."""
        return {"offset": self.offset, "drift": self.drift}
