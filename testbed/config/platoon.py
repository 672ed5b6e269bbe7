"""The ``[platoon]`` table of a scenario: a leader and N CACC followers (docs/platoon.md).

::

    [plant]
    kind = "point-mass"         # the longitudinal point masses with actuator lag, or "mujoco":
                                # the SUVs on the fleet's one model (testbed.sim.platoon_mujoco)

    [speed]                     # the leader's speed profile (docs/speed.md); optional
    profile = [[0, 20], [10, 20], [12, 22]]

    [platoon]
    followers = 4               # N followers behind the leader
    time_gap = 1.0              # [s] h of d_ref = r + h·v
    standstill = 2.0            # [m] r
    length = 4.0                # [m] the point masses' length L (gap = x_{i-1} - x_i - L);
                                # the SUVs have their own (plant.vehicle's body length)
    gap = "cloud"               # cloud (the two delayed positions) | radar (measured on board)
    compensation = false        # predict both vehicles over the known delays (cacc-predictive)
    actuator_lag = 0.1          # [s] τ of ȧ = (u - a)/τ (the SUVs' drive/brake force lag)
    # model_lag = 0.1           # [s] the τ the followers' controllers are told (their model);
                                # default: actuator_lag (set it apart for a model mismatch)
    kp = 0.2                    # [1/s^2] Ploeg's CACC gains
    kd = 0.7                    # [1/s]
    leader_gain = 1.0           # [1/s] the leader's on-board speed loop
    sine_amplitude = 0.0        # [m/s] a sine on the leader's planned speed (0: none)
    sine_period = 12.0          # [s]
    sine_start = 0.0            # [s]
    controller = ""             # a CACC of one's own (file.py:Class, module:Class); "": built in
    steering = "vehicle"        # MuJoCo: each car keeps its lane on board, or a lateral
                                # controller in the cloud steers it over its delayed links
                                # ("proposed", "lqr", file.py:Class)

    [platoon.cell.uplink]       # optional: every vehicle's packets share one cell (sensor → cloud)
    rate = 2e6                  # [bit/s]; the keys of [fleet.cell.uplink] (testbed.config.fleet)
    background = { kind = "poisson", rate = 1e6, packet_bytes = 1200 }

    [platoon.cell.downlink]     # optional: the followers' commands share one (cloud → actuator)
    rate = 2e6

The vehicles start at the leader's first planned speed, every follower at its reference gap.
Each vehicle has its own ``[network.uplink]`` and ``[network.downlink]`` channel (the leader's
downlink is not used: it drives on board). A ``[platoon.cell]`` side puts every vehicle's
channel of that side through one shared cell, as a fleet's (docs/fleet.md): its table is a
:class:`~testbed.config.fleet.FleetCells`, read and checked as ``[fleet.cell]``; each vehicle's
channel's delay model is then the propagation part.
"""

from __future__ import annotations

from dataclasses import dataclass

from controllers.base import GapSource
from controllers.cacc import CACC_NAMES
from controllers.registry import ControllerReferenceError, parse_reference
from testbed.config.fleet import FleetCells
from testbed.errors import BadInput
from testbed.tables import check_fields, key, keyed

__all__ = ["PLATOON_MAX", "STEERING_ON_BOARD", "PlatoonConfig"]

PLATOON_MAX = 100  # followers
STEERING_ON_BOARD = "vehicle"  # platoon.steering: each car keeps its lane on board
CACC_ALLOWED = (
    f"{', '.join(CACC_NAMES)} (or empty: as platoon.compensation says), a CACC of one's own "
    "(file.py:Class, package.module:Class, a name registered under testbed.controllers)"
)


@dataclass(frozen=True)
class PlatoonConfig:
    """The ``[platoon]`` table (the module docstring).

    Attributes:
        followers: N, the followers behind the leader.
        time_gap: h [s].
        standstill: r [m].
        length: L [m].
        gap: the gap source, ``cloud`` or ``radar``.
        compensation: the followers predict over the known delays (``cacc-predictive``).
        actuator_lag: τ [s], the vehicles' own.
        model_lag: the τ the followers' controllers are told [s] (None: ``actuator_lag``).
        kp: k_p [1/s^2].
        kd: k_d [1/s].
        leader_gain: k_v of the leader's speed loop [1/s].
        sine_amplitude: the leader's sine excitation [m/s].
        sine_period: its period [s].
        sine_start: when it starts [s].
        controller: a reference to a CACC of one's own ("" for the built-in one).
        cell: the cells the vehicles share, per direction (None: each vehicle's channels alone).
        steering: ``vehicle`` (on board) or the lateral controller the cloud steers with.
    """

    followers: int = key(4, range=f"[1, {PLATOON_MAX}]", doc="N followers behind the leader")
    time_gap: float = key(1.0, unit="s", range="(0, 10]", doc="h of the spacing d_ref = r + h·v")
    standstill: float = key(2.0, unit="m", range="[0, 100]", doc="r, the gap at standstill")
    length: float = key(
        4.0, unit="m", range="[0, 30]", doc="each point mass's length L (the SUVs: their own)"
    )
    gap: GapSource = key(
        "cloud", doc="the gap: from the two delayed positions, or measured on board by radar"
    )
    compensation: bool = key(False, doc="the followers predict both vehicles over the known delays")
    actuator_lag: float = key(
        0.1, unit="s", range="(0, 5]", doc="τ of the actuator lag ȧ = (u − a)/τ (the SUVs' drive)"
    )
    model_lag: float | None = key(
        None,
        unit="s",
        range="(0, 5]",
        doc="the τ the followers' controllers are told (their model); default: actuator_lag",
    )
    kp: float = key(0.2, unit="1/s^2", range="[0, 100]", doc="k_p of Ploeg's CACC")
    kd: float = key(0.7, unit="1/s", range="[0, 100]", doc="k_d of Ploeg's CACC")
    leader_gain: float = key(
        1.0, unit="1/s", range="[0, 100]", doc="k_v of the leader's on-board speed loop"
    )
    sine_amplitude: float = key(
        0.0, unit="m/s", range="[0, 50]", doc="a sine on the leader's planned speed (0: none)"
    )
    sine_period: float = key(12.0, unit="s", range="(0, 1000]", doc="the sine's period")
    sine_start: float = key(0.0, unit="s", range="[0, inf)", doc="when the sine starts")
    controller: str = key(
        "", doc="a CACC of one's own (file.py:Class, module:Class); empty: the built-in one"
    )
    cell: FleetCells | None = key(
        None, doc="cells the platoon's vehicles share, per direction (docs/platoon.md)"
    )
    steering: str = key(
        STEERING_ON_BOARD,
        doc="who steers each SUV: vehicle (on board, the [controller]'s LQR gain, no network) "
        "or a lateral controller in the cloud over the car's delayed links (a name: proposed, "
        "lqr, …, or file.py:Class); MuJoCo only",
    )

    @property
    def told_lag(self) -> float:
        """The τ the followers' controllers are told [s] (``model_lag``, else ``actuator_lag``)."""
        return self.actuator_lag if self.model_lag is None else self.model_lag

    def __post_init__(self) -> None:
        check_fields(self)
        if self.controller and self.controller not in CACC_NAMES:
            try:
                ref = parse_reference(self.controller)
            except ControllerReferenceError as exc:
                raise keyed(exc) from None
            if ref.kind == "builtin":  # a lateral controller: it steers, it keeps no gap
                raise BadInput(
                    f"{self.controller!r} is a lateral controller; allowed: {CACC_ALLOWED}",
                    key=("controller",),
                )
        if self.controller in CACC_NAMES:
            named = self.controller == "cacc-predictive"
            if self.compensation and not named:
                raise BadInput(
                    f"{self.controller!r} does not predict, and compensation = true asks for "
                    "it; allowed: 'cacc-predictive', or compensation = false",
                    key=("controller",),
                )
        if self.steering != STEERING_ON_BOARD:
            try:
                parse_reference(self.steering)
            except ControllerReferenceError as exc:
                message = str(exc).removeprefix("controller: ")
                raise BadInput(
                    f"{message}; or {STEERING_ON_BOARD!r} (on board)", key=("steering",)
                ) from None

    @property
    def cacc(self) -> str:
        """The followers' controller: ``controller``, else the CACC ``compensation`` picks."""
        return self.controller or ("cacc-predictive" if self.compensation else "cacc")

    @property
    def plugin(self) -> str:
        """``controller`` when it is a CACC of one's own (not a built-in CACC's name), else ""."""
        return "" if self.controller in CACC_NAMES else self.controller

    @property
    def cloud_steering(self) -> bool:
        """Whether a controller in the cloud steers the cars (``steering`` names one)."""
        return self.steering != STEERING_ON_BOARD
