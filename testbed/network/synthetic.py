"""The shipped synthetic cellular-like trace: how it is made, and the command that remakes it.

``python -m testbed.network.synthetic`` writes ``testbed/assets/traces/cellular-synthetic.csv``.
It is **synthetic**: drawn from this module's models, not measured. The models are built to look
like a vehicle on a cellular link: a 25 ms floor (radio and core network); a correlated body
(gamma, AR(1) ρ = 0.8) in the good state; a congested / handover state (Markov-modulated:
entered with probability 0.005 per packet, left with 0.05, so about 1 s at a time, 9 % of the
time) with a longer and wider delay; and bursty Gilbert–Elliott loss. One packet every 50 ms for
300 s, the same seed every time, so the file is reproducible byte for byte.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from testbed.network import delays as dm
from testbed.network.loss import GilbertElliott
from testbed.outputs import write_text

__all__ = ["CELLULAR_TRACE", "cellular_model", "make_cellular_trace"]

CELLULAR_TRACE = (
    Path(__file__).resolve().parents[1] / "assets" / "traces" / "cellular-synthetic.csv"
)
PERIOD = 0.05  # [s] one packet per control period of the shipped scenarios
DURATION = 300.0  # [s]
SEED = 20240517


def cellular_model() -> tuple[dm.Sum, GilbertElliott]:
    """The delay and loss models the trace is drawn from."""
    good = dm.AR1(dm.Gamma(shape=2.0, scale=0.008), rho=0.8)
    bad = dm.Gamma(shape=2.5, scale=0.04, loc=0.03)
    delay = dm.Sum((dm.Constant(0.025), dm.MarkovModulated(good, bad, p=0.005, r=0.05)))
    loss = GilbertElliott(p=0.004, r=0.25, one_minus_h=1.0, one_minus_k=0.002)
    return delay, loss


def make_cellular_trace(path: Path = CELLULAR_TRACE) -> Path:
    """Write the trace CSV (``send_time``, ``delay`` [s], empty = lost) to ``path``."""
    rng = np.random.default_rng(SEED)
    n = round(DURATION / PERIOD)
    delay_model, loss_model = cellular_model()
    delay = delay_model.delays(rng, n)
    lost = loss_model.draw(rng, n)
    lines = [
        "# SYNTHETIC trace, not a measurement: drawn by testbed/network/synthetic.py (a "
        "cellular-like link: 25 ms floor, correlated gamma body, Markov-modulated congestion, "
        "Gilbert-Elliott loss). Remake with: python -m testbed.network.synthetic",
        "send_time,delay",
    ]
    for k in range(n):
        cell = "" if lost[k] else f"{delay[k]:.6f}"
        lines.append(f"{k * PERIOD:.3f},{cell}")
    return write_text(path, "\n".join(lines) + "\n")


if __name__ == "__main__":
    out = make_cellular_trace(Path(sys.argv[1]) if len(sys.argv) > 1 else CELLULAR_TRACE)
    print(f"synthetic trace written: {out}")
