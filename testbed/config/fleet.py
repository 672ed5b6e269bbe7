"""The ``[fleet]`` table of a scenario: many vehicles on one cloud (docs/fleet.md).

::

    [fleet]
    size = 10                   # vehicles (>= 1)
    spacing = 20.0              # [m] along the road between consecutive rows of vehicles
    lanes = 1                   # lanes of the road; vehicle i drives lane i % lanes, row i // lanes
    lane_width = 3.5            # [m]
    phase = "spread"            # spread: vehicle i ticks i·T_c/size into the period | aligned: 0

    [fleet.cell.uplink]         # optional: the vehicles' packets share one cell (sensor → cloud)
    rate = 2e6                  # [bit/s]; inf for no queueing
    limit_packets = 100         # drop-tail limit in packets held (optional)
    limit_bytes = 65536         # drop-tail limit in bytes held (optional)
    packet_bytes = 432          # each packet's size [byte] (docs/protocol.md: a datagram is 432)
    background = { kind = "poisson", rate = 1e5, packet_bytes = 1200 }   # optional; or
                                # kind = "on-off" with mean_on, mean_off [s]

    [fleet.cell.downlink]       # optional: the same for the commands (cloud → actuator)
    rate = 2e6

    [fleet.server]              # optional: one server computes every vehicle's controller
    cores = 1
    policy = "fifo"             # fifo | edf | round-robin
    compute = { kind = "constant", value = 0.004 }   # [s] a delay model (docs/network.md)

    [[fleet.vehicle]]           # optional per-vehicle overrides
    index = 3                   # which vehicle (0 … size-1)
    phase = 0.01                # [s] its tick within the period, in [0, T_c)
    lane = 0
    start = 40.0                # [m] its start along the road (instead of the placement's)
    offset = 0.5                # [m] its initial offset from its lane (else road.initial_offset)
    controller = "lqr"          # its controller (instead of the run's)
    vehicle = "cs55"            # its vehicle set (a shipped name, a TOML path or a table)
    road = "iso-dlc"            # its road (a shipped path or a waypoint CSV)
    output_bounds = [2, 9]      # the bounds its controller is told
    input_bounds = [1, 4]

Fleet-wide: everything outside ``[fleet]`` (plant kind, tyre mode, physics step, noise,
network channels, control period, duration), and by default the vehicle set and the road. Per
vehicle: its phase, lane, start, offset, vehicle set, road, controller and told bounds. The
cells live under ``[fleet.cell]`` (not ``[network]``): a cell is what the fleet shares, each
vehicle's ``[network.uplink]`` / ``[network.downlink]`` channel stays its own (on a cell, its
delay model is the propagation part).

The tables are frozen dataclasses read by :func:`testbed.tables.from_table` from their fields:
each key's unit, range and description is declared once, on its field (:func:`~testbed.tables.
key`), checked by :func:`~testbed.tables.check_fields`, and listed in docs/keys.md. What needs
the rest of the scenario (each phase within the control period, the channels a cell or a
server can carry) is :meth:`FleetConfig.check` and :func:`check_channels`, which the scenario
calls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

from controllers.base import DelayBounds
from controllers.registry import ControllerReferenceError, parse_reference
from testbed.config.fields import read_road_path, read_vehicle, told_bounds_key
from testbed.errors import BadInput
from testbed.network import delays as dm
from testbed.network.cell import CellConfig
from testbed.network.spec import delay_from_dict
from testbed.params import VehicleParams
from testbed.tables import FieldContext, check_fields, from_table, key, keyed, to_table, toml_field

__all__ = [
    "DATAGRAM_BYTES",
    "FLEET_MAX",
    "PHASES",
    "SERVER_POLICIES",
    "CellSide",
    "FleetCells",
    "FleetConfig",
    "Policy",
    "ServerTable",
    "VehicleOverride",
    "check_cell_channels",
    "check_channels",
    "fleet_from_dict",
    "fleet_to_dict",
    "read_fleet",
]

DATAGRAM_BYTES = 432  # docs/protocol.md: every datagram, either direction
FLEET_MAX = 10_000
Phase = Literal["spread", "aligned"]
PHASES: tuple[str, ...] = get_args(Phase)
# The server's scheduling policies: a scenario's allowed values, which testbed.sim.server takes.
Policy = Literal["fifo", "edf", "round-robin"]
SERVER_POLICIES: tuple[str, ...] = get_args(Policy)


@dataclass(frozen=True)
class CellSide:
    """One direction's cell and the size of the fleet's packets on it.

    The cell's keys (``rate``, ``limit_packets``, ``limit_bytes``, ``background``) sit in the
    same table as ``packet_bytes``.

    Attributes:
        cell: rate, drop-tail limits, background.
        packet_bytes: each fleet packet's size [byte].
    """

    cell: CellConfig = key(doc="the cell: rate, drop-tail limits, background", flatten={})
    packet_bytes: int = key(
        DATAGRAM_BYTES, unit="byte", range="[1, inf)", doc="each fleet packet's size"
    )

    def __post_init__(self) -> None:
        check_fields(self)
        try:
            self.cell.check_packet(self.packet_bytes)
        except BadInput as exc:  # "limit_bytes: ...": the cell's key
            raise keyed(exc) from None


@dataclass(frozen=True)
class FleetCells:
    """The ``[fleet.cell]`` table (and ``[platoon.cell]``): a shared cell per direction.

    Attributes:
        uplink: the sensor packets' cell (sensor → cloud), or None.
        downlink: the commands' cell (cloud → actuator), or None.
    """

    uplink: CellSide | None = key(None, doc="every sensor packet through one cell")
    downlink: CellSide | None = key(None, doc="every command through one cell")


def _read_compute(value: Any, where: str, context: FieldContext) -> dm.Delay:
    """A server's compute time: a delay model, in seconds unless its table gives a unit."""
    c = {"unit": "s", **value} if isinstance(value, dict) else value
    # The server draws the model with the control period (a model in steps works too); the
    # reader keeps none.
    return delay_from_dict(c, context.key, math.nan, context.base)


def _compute_dict(model: dm.Delay) -> dict[str, Any]:
    return model.to_dict()


@dataclass(frozen=True)
class ServerTable:
    """The ``[fleet.server]`` table (the loop makes a :class:`testbed.sim.server.ServerConfig`).

    Attributes:
        cores: number of cores.
        compute: one controller step's compute time, a delay model in seconds.
        policy: ``fifo``, ``edf`` or ``round-robin``.
    """

    cores: int = key(1, range="[1, inf)", doc="cores computing the fleet's controllers")
    compute: dm.Delay = key(
        default_factory=lambda: dm.Constant(0.0),
        unit="s",
        doc="one controller step's compute time",
        form="delay model (docs/network.md)",
        parse=_read_compute,
        dump=_compute_dict,
    )
    policy: Policy = key("fifo", doc="which ready job a free core takes (docs/fleet.md)")

    def __post_init__(self) -> None:
        check_fields(self)


def _read_controller(value: Any, where: str, context: FieldContext) -> str:
    """A controller name or reference; a ``file.py`` path is taken relative to the file."""
    if not isinstance(value, str):
        raise BadInput(f"must be a controller name or reference, got {value!r}", key=context.key)
    try:
        return parse_reference(value, context.base).ref
    except ControllerReferenceError as exc:  # controllers/ names the key "controller"
        raise BadInput(str(exc).removeprefix("controller: "), key=context.key) from None


@dataclass(frozen=True)
class VehicleOverride:
    """What one vehicle of the fleet does differently (None: the fleet's rule).

    Attributes:
        index: the vehicle (0 … size-1).
        phase: its tick within the period [s].
        lane: its lane.
        start: its start along the road [m].
        offset: its initial offset from its lane [m].
        controller: its controller (a name or reference).
        vehicle: its vehicle parameter set.
        road: its road (``road.path``: a shipped path's name or a waypoint CSV).
        output_bounds: [h1^O, h2^O] its controller is told.
        input_bounds: [h1^I, h2^I] its controller is told.
    """

    index: int = key(range="[0, inf)", doc="which vehicle (0 … fleet.size − 1)")
    phase: float | None = key(
        None, unit="s", range="[0, inf)", doc="its tick within the period, in [0, T_c)"
    )
    lane: int | None = key(None, range="[0, inf)", doc="its lane (0 … fleet.lanes − 1)")
    start: float | None = key(
        None, unit="m", range="[0, inf)", doc="its start along the road (else the placement's)"
    )
    offset: float | None = key(
        None, unit="m", doc="its initial offset from its lane (else road.initial_offset)"
    )
    controller: str | None = key(
        None,
        doc="its controller (else the run's)",
        form="controller name or reference",
        parse=_read_controller,
    )
    vehicle: VehicleParams | None = key(
        None,
        doc="its vehicle set (else plant.vehicle)",
        form="vehicle set: name, TOML path or table",
        parse=read_vehicle,
    )
    road: str | None = key(
        None,
        doc="its road (else road.path)",
        form="a shipped path's name, or a waypoint CSV",
        parse=read_road_path,
    )
    output_bounds: DelayBounds | None = told_bounds_key("[h1^O, h2^O] its controller is told")
    input_bounds: DelayBounds | None = told_bounds_key("[h1^I, h2^I] its controller is told")

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class FleetConfig:
    """The ``[fleet]`` table.

    Attributes:
        size: number of vehicles.
        spacing: distance along the road between consecutive rows [m].
        lanes: lanes of the road.
        lane_width: [m].
        phase: ``spread`` (vehicle i ticks i·T_c/size into the period) or ``aligned``.
        cell: the ``[fleet.cell]`` table as read: its sides become :attr:`uplink` and
            :attr:`downlink` (None once the fleet is made).
        uplink: the uplink's shared cell, or None (each vehicle's channel alone).
        downlink: the downlink's shared cell, or None.
        server: the shared server, or None (each controller computes at its tick as alone).
        vehicles: per-vehicle overrides.
    """

    size: int = key(1, range=f"[1, {FLEET_MAX}]", doc="vehicles on the cloud")
    spacing: float = key(
        20.0, unit="m", range="[0, inf)", doc="distance along the road between rows of vehicles"
    )
    lanes: int = key(1, range="[1, inf)", doc="vehicle i drives lane i % lanes, row i // lanes")
    lane_width: float = key(3.5, unit="m", range="(0, inf)", doc="the lanes' width")
    phase: Phase = key(
        "spread", doc="spread: vehicle i ticks i·T_c/size into the period; aligned: all at 0"
    )
    cell: FleetCells | None = key(
        None, doc="cells the vehicles share, per direction", compare=False
    )
    uplink: CellSide | None = field(default=None, metadata=toml_field(skip=True))
    downlink: CellSide | None = field(default=None, metadata=toml_field(skip=True))
    server: ServerTable | None = key(None, doc="one server computing every vehicle's controller")
    vehicles: tuple[VehicleOverride, ...] = key(
        default_factory=tuple, key="vehicle", doc="per-vehicle overrides ([[fleet.vehicle]])"
    )

    def __post_init__(self) -> None:
        check_fields(self)
        if self.cell is not None:
            for side in ("uplink", "downlink"):
                given = getattr(self.cell, side)
                if given is None:
                    continue
                if getattr(self, side) is not None and getattr(self, side) != given:
                    raise BadInput(f"given twice, as cell.{side} and {side}", key=("cell", side))
                object.__setattr__(self, side, given)
            object.__setattr__(self, "cell", None)
        n, lanes = self.size, self.lanes
        seen: set[int] = set()
        for j, v in enumerate(self.vehicles):
            row = f"vehicle[{j}]"
            if not v.index < n:
                raise BadInput(
                    f"must be in 0 … {n - 1} (fleet.size = {n}), got {v.index!r}",
                    key=(row, "index"),
                )
            if v.index in seen:
                raise BadInput(f"vehicle {v.index} is overridden twice", key=(row, "index"))
            seen.add(v.index)
            if v.lane is not None and not v.lane < lanes:
                raise BadInput(
                    f"{v.lane!r} is outside the road; allowed: 0 … {lanes - 1} "
                    f"(fleet.lanes = {lanes})",
                    key=(row, "lane"),
                )

    def override(self, i: int) -> VehicleOverride:
        """Vehicle ``i``'s overrides (all None when it has none)."""
        for v in self.vehicles:
            if v.index == i:
                return v
        return VehicleOverride(i)

    def phase_of(self, i: int, dt: float) -> float:
        """Vehicle ``i``'s tick within the period [s]."""
        own = self.override(i).phase
        if own is not None:
            return float(own)
        return 0.0 if self.phase == "aligned" else i * dt / self.size

    def lane_of(self, i: int) -> int:
        """Vehicle ``i``'s lane."""
        own = self.override(i).lane
        return own if own is not None else i % self.lanes

    def start_of(self, i: int, initial_s: float) -> float:
        """Vehicle ``i``'s start along the road [m] (the road's start for vehicle 0)."""
        own = self.override(i).start
        if own is not None:
            return float(own)
        return initial_s + (i // self.lanes) * self.spacing if i else initial_s

    def check(self, dt: float, where: str = "fleet") -> None:
        """Check what needs the control period: each vehicle's phase in [0, T_c).

        Raises:
            BadInput: at ``<where>.vehicle[j].phase``.
        """
        for j, v in enumerate(self.vehicles):
            if v.phase is not None and not v.phase < dt:
                raise BadInput(
                    f"must be in [0, {dt:g}) s (the control period), got {v.phase!r}",
                    key=(*where.split("."), f"vehicle[{j}]", "phase"),
                )


def fleet_from_dict(value: Any, where: str, dt: float, base: Path | None = None) -> FleetConfig:
    """A :class:`FleetConfig` from its scenario table, every key checked.

    Args:
        value: the parsed ``[fleet]`` table.
        where: its key path for messages (``fleet``).
        dt: the control period [s] (the phases' range).
        base: the directory relative paths are taken from.

    Raises:
        BadInput: at the key's path, saying what is allowed.
    """
    fleet = from_table(FleetConfig, value, where, base)
    fleet.check(dt, where)
    return fleet


def read_fleet(value: Any, where: str, context: Any) -> FleetConfig:
    """The ``[fleet]`` table as a field read with a hook (``toml_field(parse=read_fleet)``).

    Reads the control period from the ``[network]`` table read before it, and refuses a channel
    a cell or the server cannot carry.
    """
    network = context.sibling("network")
    fleet = fleet_from_dict(value, where, network.control_period, context.base)
    check_channels(fleet, network, where)
    return fleet


def fleet_to_dict(f: FleetConfig | None) -> dict[str, Any] | None:
    """The resolved ``[fleet]`` table (what the reader reads back); None: none."""
    if f is None:
        return None
    d = to_table(f)
    for name in ("size", "spacing", "lanes", "lane_width", "phase"):  # written out, defaults too
        d[name] = getattr(f, name)
    cells = {s: to_table(getattr(f, s)) for s in ("uplink", "downlink") if getattr(f, s)}
    if cells:
        d["cell"] = cells
    if f.server is not None:
        d["server"] = {"cores": f.server.cores, **to_table(f.server)}
    return d


def check_cell_channels(cells: Any, network: Any, where: str) -> None:
    """Refuse a channel a cell cannot carry (a ``[fleet]``'s or a ``[platoon]``'s cells).

    Args:
        cells: what has the sides, ``uplink`` and ``downlink`` (a :class:`CellSide` or None
            each: a :class:`FleetConfig`, a :class:`FleetCells`).
        network: the scenario's ``[network]``.
        where: the table the cells are under (``fleet``, ``platoon``), for the message.

    Raises:
        BadInput: a ``delay-line`` channel on a cell (``network.<side>.rule``).
    """
    for side in ("uplink", "downlink"):
        rule = getattr(network, side).rule
        if getattr(cells, side) is not None and rule != "freshest":
            raise BadInput(
                f"{rule!r} reads one sample per tick, and {where}.cell.{side} carries packets; "
                "allowed on a cell: 'freshest'",
                key=("network", side, "rule"),
            )


def check_channels(fleet: FleetConfig, network: Any, where: str = "fleet") -> None:
    """Refuse what a cell or the server cannot carry.

    Raises:
        BadInput: a ``delay-line`` channel on a cell or with a server
            (``network.<side>.rule``), or a downlink compute-time model beside the server's
            (``network.downlink.compute``).
    """
    check_cell_channels(fleet, network, where)
    if fleet.server is not None:
        for side in ("uplink", "downlink"):
            rule = getattr(network, side).rule
            if rule != "freshest":
                raise BadInput(
                    f"{rule!r} with {where}.server: the server serves packets; allowed: 'freshest'",
                    key=("network", side, "rule"),
                )
        compute = network.downlink.compute
        if compute is not None and compute != "measured":
            raise BadInput(
                f"{where}.server.compute is the compute time with a server; allowed with a "
                "server: none or 'measured'",
                key=("network", "downlink", "compute"),
            )
