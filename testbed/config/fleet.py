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
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

from controllers.base import DelayBounds
from controllers.registry import ControllerReferenceError, parse_reference
from testbed.config.fields import read_road_path, read_vehicle
from testbed.errors import BadInput
from testbed.network import delays as dm
from testbed.network.cell import BACKGROUND_KINDS, Background, CellConfig
from testbed.network.spec import delay_from_dict
from testbed.params import VehicleParams
from testbed.tables import FieldContext, keyed, to_table

__all__ = [
    "DATAGRAM_BYTES",
    "FLEET_MAX",
    "PHASES",
    "SERVER_POLICIES",
    "CellSide",
    "FleetConfig",
    "Policy",
    "ServerTable",
    "VehicleOverride",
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

    Attributes:
        cell: rate, drop-tail limits, background.
        packet_bytes: each fleet packet's size [byte].
    """

    cell: CellConfig
    packet_bytes: int = DATAGRAM_BYTES

    def __post_init__(self) -> None:
        size = self.packet_bytes
        if isinstance(size, bool) or not isinstance(size, int) or size < 1:
            raise BadInput(f"packet_bytes: must be an integer >= 1, got {size!r}")
        self.cell.check_packet(size)


@dataclass(frozen=True)
class ServerTable:
    """The ``[fleet.server]`` table (the loop makes a :class:`testbed.sim.server.ServerConfig`).

    Attributes:
        cores: number of cores (>= 1).
        compute: one controller step's compute time, a delay model in seconds.
        policy: ``fifo``, ``edf`` or ``round-robin``.
    """

    cores: int = 1
    compute: Any = field(default_factory=lambda: dm.Constant(0.0))
    policy: Policy = "fifo"

    def __post_init__(self) -> None:
        c = self.cores
        if isinstance(c, bool) or not isinstance(c, int) or c < 1:
            raise BadInput(f"cores: must be an integer >= 1, got {c!r}")
        if self.policy not in SERVER_POLICIES:
            raise BadInput(f"policy: got {self.policy!r}; allowed: {', '.join(SERVER_POLICIES)}")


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

    index: int
    phase: float | None = None
    lane: int | None = None
    start: float | None = None
    offset: float | None = None
    controller: str | None = None
    vehicle: VehicleParams | None = None
    road: str | None = None
    output_bounds: DelayBounds | None = None
    input_bounds: DelayBounds | None = None


@dataclass(frozen=True)
class FleetConfig:
    """The ``[fleet]`` table.

    Attributes:
        size: number of vehicles.
        spacing: distance along the road between consecutive rows [m].
        lanes: lanes of the road.
        lane_width: [m].
        phase: ``spread`` (vehicle i ticks i·T_c/size into the period) or ``aligned``.
        uplink: the uplink's shared cell, or None (each vehicle's channel alone).
        downlink: the downlink's shared cell, or None.
        server: the shared server, or None (each controller computes at its tick as alone).
        vehicles: per-vehicle overrides.
    """

    size: int = 1
    spacing: float = 20.0
    lanes: int = 1
    lane_width: float = 3.5
    phase: Phase = "spread"
    uplink: CellSide | None = None
    downlink: CellSide | None = None
    server: ServerTable | None = None
    vehicles: tuple[VehicleOverride, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        n = self.size
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= FLEET_MAX:
            raise BadInput(f"size: must be an integer in 1 … {FLEET_MAX}, got {n!r}")
        lanes = self.lanes
        if isinstance(lanes, bool) or not isinstance(lanes, int) or lanes < 1:
            raise BadInput(f"lanes: must be an integer >= 1, got {lanes!r}")
        _number(self.spacing, "spacing", low=0.0)
        _number(self.lane_width, "lane_width", low=0.0, strict=True)
        if self.phase not in PHASES:
            raise BadInput(f"phase: got {self.phase!r}; allowed: {', '.join(PHASES)}")
        seen: set[int] = set()
        for j, v in enumerate(self.vehicles):
            where = f"vehicle[{j}]"
            if isinstance(v.index, bool) or not isinstance(v.index, int) or not 0 <= v.index < n:
                raise BadInput(f"{where}.index: must be an integer in 0 … {n - 1}, got {v.index!r}")
            if v.index in seen:
                raise BadInput(f"{where}.index: vehicle {v.index} is overridden twice")
            seen.add(v.index)
            if v.lane is not None and (
                isinstance(v.lane, bool) or not isinstance(v.lane, int) or not 0 <= v.lane < lanes
            ):
                raise BadInput(
                    f"{where}.lane: {v.lane!r} is outside the road; allowed: 0 … {lanes - 1}"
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
        """Check what needs the control period: each vehicle's phase in [0, T_c)."""
        for j, v in enumerate(self.vehicles):
            if v.phase is not None and not (
                isinstance(v.phase, int | float) and 0.0 <= v.phase < dt
            ):
                raise BadInput(
                    f"{where}.vehicle[{j}].phase: must be in [0, {dt:g}) s (the control period), "
                    f"got {v.phase!r}"
                )


def _number(value: object, name: str, low: float, strict: bool = False) -> float:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value < low or (strict and value == low):  # type: ignore[operator]
        op = ">" if strict else ">="
        raise BadInput(f"{name}: must be a finite number {op} {low:g}, got {value!r}")
    return float(value)  # type: ignore[arg-type]


def _keys(table: Any, where: str, allowed: tuple[str, ...]) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise BadInput(f"{where}: must be a table, got {type(table).__name__}")
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise BadInput(f"{where}.{unknown[0]}: unknown key; allowed keys are {', '.join(allowed)}")
    return table


def _rewhere(exc: ValueError, where: str) -> BadInput:
    return BadInput(f"{where}.{exc}" if ":" in str(exc) else f"{where}: {exc}")


def _background(value: Any, where: str) -> Background:
    t = _keys(value, where, ("kind", "rate", "packet_bytes", "mean_on", "mean_off"))
    if "rate" not in t:
        raise BadInput(f"{where}.rate: missing required key")
    if t.get("kind", "poisson") not in BACKGROUND_KINDS:
        raise BadInput(
            f"{where}.kind: got {t.get('kind')!r}; allowed: {', '.join(BACKGROUND_KINDS)}"
        )
    try:
        return Background(**t)
    except (BadInput, TypeError) as exc:
        raise _rewhere(ValueError(str(exc)), where) from None


def _cell(value: Any, where: str) -> CellSide:
    t = _keys(value, where, ("rate", "limit_packets", "limit_bytes", "packet_bytes", "background"))
    if "rate" not in t:
        raise BadInput(f"{where}.rate: missing required key")
    kwargs = {k: t[k] for k in ("rate", "limit_packets", "limit_bytes") if k in t}
    if "background" in t:
        kwargs["background"] = _background(t["background"], f"{where}.background")
    try:
        cell = CellConfig(**kwargs)
        return CellSide(cell, t.get("packet_bytes", DATAGRAM_BYTES))
    except BadInput as exc:
        raise _rewhere(ValueError(str(exc)), where) from None


def _server(value: Any, where: str, dt: float, base: Path | None) -> ServerTable:
    t = _keys(value, where, ("cores", "policy", "compute"))
    kwargs: dict[str, Any] = {k: t[k] for k in ("cores", "policy") if k in t}
    if "policy" in t and t["policy"] not in SERVER_POLICIES:
        policies = ", ".join(SERVER_POLICIES)
        raise BadInput(f"{where}.policy: got {t['policy']!r}; allowed: {policies}")
    if "compute" in t:
        c = t["compute"]
        # A compute time is in seconds unless the table says otherwise.
        c = {"unit": "s", **c} if isinstance(c, dict) else c
        kwargs["compute"] = delay_from_dict(c, f"{where}.compute", dt, base)
    try:
        return ServerTable(**kwargs)
    except BadInput as exc:
        raise _rewhere(ValueError(str(exc)), where) from None


def _bounds(value: Any, where: str) -> DelayBounds:
    if (
        not isinstance(value, list)
        or len(value) != 2
        or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    ):
        raise BadInput(f"{where}: must be two integers [h1, h2] in steps, got {value!r}")
    try:
        return DelayBounds(value[0], value[1])
    except ValueError as exc:
        raise BadInput(f"{where}: {exc}") from None


def _override(value: Any, where: str, base: Path | None = None) -> VehicleOverride:
    keys = ("index", "phase", "lane", "start", "offset", "controller")
    t = _keys(value, where, (*keys, "vehicle", "road", "output_bounds", "input_bounds"))
    if "index" not in t:
        raise BadInput(f"{where}.index: missing required key")
    for key in ("phase", "start", "offset"):
        if key in t:
            _number(t[key], f"{where}.{key}", low=-math.inf)
    if "controller" in t and not isinstance(t["controller"], str):
        raise BadInput(f"{where}.controller: must be a controller name or reference")
    kwargs = {k: t[k] for k in keys if k in t}
    if "controller" in t:  # a file.py path is taken relative to the scenario file
        try:
            kwargs["controller"] = parse_reference(t["controller"], base).ref
        except ControllerReferenceError as exc:
            detail = str(exc).removeprefix("controller: ")
            raise BadInput(f"{where}.controller: {detail}") from None
    for key in ("phase", "start", "offset"):
        if key in kwargs:
            kwargs[key] = float(kwargs[key])
    for key in ("output_bounds", "input_bounds"):
        if key in t:
            kwargs[key] = _bounds(t[key], f"{where}.{key}")
    # As [plant] vehicle and [road] path read them, relative to the scenario file.
    for name, read in (("vehicle", read_vehicle), ("road", read_road_path)):
        if name in t:
            context = FieldContext(base, VehicleOverride, {}, key=(*where.split("."), name))
            kwargs[name] = read(t[name], f"{where}.{name}", context)
    return VehicleOverride(**kwargs)


def fleet_from_dict(value: Any, where: str, dt: float, base: Path | None = None) -> FleetConfig:
    """A :class:`FleetConfig` from its scenario table, every key checked.

    Args:
        value: the parsed ``[fleet]`` table.
        where: its key path for messages (``fleet``).
        dt: the control period [s] (a compute time in steps; the phases' range).
        base: the directory relative paths are taken from.

    Raises:
        BadInput: naming the key and what is allowed.
    """
    allowed = ("size", "spacing", "lanes", "lane_width", "phase", "cell", "server", "vehicle")
    t = _keys(value, where, allowed)
    kwargs = {k: t[k] for k in ("size", "spacing", "lanes", "lane_width", "phase") if k in t}
    if "cell" in t:
        cells = _keys(t["cell"], f"{where}.cell", ("uplink", "downlink"))
        for side in ("uplink", "downlink"):
            if side in cells:
                kwargs[side] = _cell(cells[side], f"{where}.cell.{side}")
    if "server" in t:
        kwargs["server"] = _server(t["server"], f"{where}.server", dt, base)
    if "vehicle" in t:
        rows = t["vehicle"]
        if not isinstance(rows, list):
            raise BadInput(f"{where}.vehicle: must be an array of tables ([[fleet.vehicle]])")
        kwargs["vehicles"] = tuple(
            _override(r, f"{where}.vehicle[{j}]", base) for j, r in enumerate(rows)
        )
    try:
        fleet = FleetConfig(**kwargs)
    except BadInput as exc:
        raise _rewhere(ValueError(str(exc)), where) from None
    fleet.check(dt, where)
    return fleet


def _cell_dict(side: CellSide) -> dict[str, Any]:
    c = side.cell
    d: dict[str, Any] = {"rate": c.rate, "packet_bytes": side.packet_bytes}
    for key in ("limit_packets", "limit_bytes"):
        if getattr(c, key) is not None:
            d[key] = getattr(c, key)
    bg = c.background
    if bg is not None:
        d["background"] = {"kind": bg.kind, "rate": bg.rate, "packet_bytes": bg.packet_bytes}
        if bg.kind == "on-off":
            d["background"].update(mean_on=bg.mean_on, mean_off=bg.mean_off)
    return d


def fleet_to_dict(f: FleetConfig | None) -> dict[str, Any] | None:
    """The resolved ``[fleet]`` table (what :func:`fleet_from_dict` reads back); None: none."""
    if f is None:
        return None
    d: dict[str, Any] = {
        "size": f.size,
        "spacing": f.spacing,
        "lanes": f.lanes,
        "lane_width": f.lane_width,
        "phase": f.phase,
    }
    cells = {s: _cell_dict(getattr(f, s)) for s in ("uplink", "downlink") if getattr(f, s)}
    if cells:
        d["cell"] = cells
    if f.server is not None:
        s = f.server
        d["server"] = {"cores": s.cores, "policy": s.policy, "compute": s.compute.to_dict()}
    rows = []
    for v in f.vehicles:
        row: dict[str, Any] = {"index": v.index}
        for key in ("phase", "lane", "start", "offset", "controller", "road"):
            if getattr(v, key) is not None:
                row[key] = getattr(v, key)
        if v.vehicle is not None:
            row["vehicle"] = to_table(v.vehicle)
        for key in ("output_bounds", "input_bounds"):
            b = getattr(v, key)
            if b is not None:
                row[key] = [int(b.low), int(b.high)]
        rows.append(row)
    if rows:
        d["vehicle"] = rows
    return d


def read_fleet(value: Any, where: str, context: Any) -> FleetConfig:
    """The ``[fleet]`` table as a scenario field (``toml_field(parse=read_fleet)``).

    Reads the control period from the ``[network]`` table read before it, and refuses a
    ``delay-line`` channel on a cell.
    """
    network = context.sibling("network")
    try:
        fleet = fleet_from_dict(value, where, network.control_period, context.base)
        check_channels(fleet, network, where)
    except BadInput as exc:  # the key at the head of the text becomes the error's key path
        raise keyed(exc) from None
    return fleet


def check_channels(fleet: FleetConfig, network: Any, where: str = "fleet") -> None:
    """Refuse what a cell or the server cannot carry.

    Raises:
        BadInput: a ``delay-line`` channel on a cell (``network.<side>.rule``), or a downlink
            compute-time model beside the server's (``network.downlink.compute``).
    """
    for side in ("uplink", "downlink"):
        if getattr(fleet, side) is not None and getattr(network, side).rule != "freshest":
            raise BadInput(
                f"network.{side}.rule: {getattr(network, side).rule!r} reads one sample per "
                f"tick, and {where}.cell.{side} carries packets; allowed on a cell: 'freshest'"
            )
    if fleet.server is not None:
        for side in ("uplink", "downlink"):
            if getattr(network, side).rule != "freshest":
                raise BadInput(
                    f"network.{side}.rule: {getattr(network, side).rule!r} with "
                    f"{where}.server: the server serves packets; allowed: 'freshest'"
                )
        compute = network.downlink.compute
        if compute is not None and compute != "measured":
            raise BadInput(
                f"network.downlink.compute: {where}.server.compute is the compute time with a "
                "server; allowed with a server: none or 'measured'"
            )
