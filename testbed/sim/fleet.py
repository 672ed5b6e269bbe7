"""A fleet run: N vehicles of one scenario on one cloud, sharing a cell and a server.

:func:`build_fleet` makes each vehicle from the scenario (its own plant started
``i // lanes · spacing`` along the road, its own controller, sensor noise and channels) with
:func:`testbed.sim.loop.build_vehicle`, and puts the shared stages of
:mod:`testbed.sim.fleet_stages` in place of the per-vehicle ones where the ``[fleet]`` table
has a cell or a server; :func:`run_fleet` runs them through
:func:`testbed.sim.loop.run_vehicles`; :func:`run_fleet_scenario` also writes the fleet's run
directory (docs/fleet.md):

* ``scenario.toml`` — the resolved scenario, ``[fleet]`` included;
* ``metrics.json`` — worst / median / p95 over the vehicles of each per-vehicle metric,
  the told-bound exceedance of each vehicle, the cells' utilisation and queue length
  p50 / p99, the server's utilisation and late commands, the run's events (a collision);
* ``fleet.csv`` — one row per vehicle (its placement and its metrics);
* ``vehicles/<i>/`` — vehicle i's run directory in the single-run layout, without a recording;
* ``recording.rrd`` — every car in one Rerun recording (:mod:`testbed.review.fleet_recording`),
  unless ``rerun=False``.

Seeds: vehicle 0 draws from the run's own seed's streams, as the run alone does; vehicle i > 0
from a seed derived from the run's seed and i alone (:func:`vehicle_seed`), so adding vehicles
never changes the draws of the lower-numbered ones. The fleet's own draws (the cells'
background, the per-step orders of simultaneous packets, the server's compute times) come from
streams of the run's seed that no vehicle uses.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from testbed.config import Scenario, load_scenario
from testbed.config.fleet import FleetConfig, check_channels
from testbed.errors import BadInput
from testbed.network.cell import SharedCell
from testbed.network.channel import Channel
from testbed.outputs import atomic_dir
from testbed.plant.road import parallel_path
from testbed.sim import build
from testbed.sim.experiment import (
    check_run_target,
    controller_reference,
    controller_source,
    default_run_dir,
    write_run_directory,
)
from testbed.sim.failure import RunError
from testbed.sim.fleet_stages import (
    CellChannel,
    CellDownlink,
    CellUplink,
    FleetMember,
    ServerCloud,
)
from testbed.sim.loop import LoopVehicle, build_vehicle, run_vehicles
from testbed.sim.metrics import compute_metrics
from testbed.sim.recorder import RunLog
from testbed.sim.server import CloudServer, ServerConfig
from testbed.sim.speed import SpeedSetup
from testbed.sim.stages import PlantStep
from testbed.tables import keyed

if TYPE_CHECKING:
    from testbed.sim.fleet_plant import FleetPlantStep

__all__ = [
    "Fleet",
    "FleetResult",
    "build_fleet",
    "cell_stats",
    "fleet_metrics",
    "run_fleet",
    "run_fleet_scenario",
    "vehicle_scenario",
    "vehicle_seed",
]

_FLEET_KEY = 0x666C6565  # the spawn key of the fleet's own streams ("flee")
# A vehicle's scenario key → the [[fleet.vehicle]] key that set it.
_OVERRIDE_KEYS = {"initial_offset": "offset", "initial_s": "start", "path": "road"}
_STREAMS = ("uplink_background", "downlink_background", "uplink_order", "downlink_order", "server")


def vehicle_seed(seed: int, index: int) -> int:
    """The seed vehicle ``index`` draws from: the run's own for vehicle 0, else one of its own.

    Derived from the run's seed and the index alone (numpy's SeedSequence with a spawn key), so
    that a vehicle's draws do not depend on the fleet's size.
    """
    if index == 0:
        return int(seed)
    ss = np.random.SeedSequence(int(seed), spawn_key=(_FLEET_KEY, int(index)))
    return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))  # within a TOML integer


def _fleet_rng(seed: int, name: str) -> np.random.Generator:
    """One of the fleet's own streams (no vehicle's seed gives it)."""
    ss = np.random.SeedSequence(int(seed), spawn_key=(_FLEET_KEY, 0, _STREAMS.index(name)))
    return np.random.default_rng(ss)


def vehicle_scenario(scenario: Scenario, index: int, controller: str | None = None) -> Scenario:
    """Vehicle ``index``'s own scenario: the fleet's, placed and overridden, without ``[fleet]``.

    Vehicle 0 without overrides gets the scenario itself (less its ``[fleet]``), so that it runs
    as the scenario alone.
    """
    fleet = scenario.fleet
    if fleet is None:
        return scenario
    own = fleet.override(index)
    road = scenario.road
    start = fleet.start_of(index, road.initial_s)
    offset = road.initial_offset if own.offset is None else own.offset
    changes: dict[str, Any] = {"fleet": None}
    told = {
        key: getattr(own, key)
        for key in ("output_bounds", "input_bounds")
        if getattr(own, key) is not None
    }
    try:
        if own.road is not None:
            road = dataclasses.replace(road, path=own.road, segments=(), closed=None)
        if start != road.initial_s or offset != road.initial_offset or own.road is not None:
            changes["road"] = dataclasses.replace(road, initial_s=start, initial_offset=offset)
        if own.vehicle is not None:
            changes["plant"] = dataclasses.replace(scenario.plant, vehicle=own.vehicle)
        if told:
            changes["controller"] = dataclasses.replace(scenario.controller, **told)
        ref = own.controller or controller
        if ref is not None:
            ref = controller_reference(ref)[0]
            changes["controllers"] = (ref, *(c for c in scenario.controllers if c != ref))
        own_scenario = dataclasses.replace(scenario, **changes)
    except ValueError as exc:  # BadInput included: named as the override's key
        detail = exc.detail if isinstance(exc, BadInput) else str(exc)
        inner = exc.key if isinstance(exc, BadInput) else ()
        row = [v.index for v in fleet.vehicles].index(index) if own in fleet.vehicles else None
        where = ("fleet", f"vehicle[{row}]") if row is not None else ("fleet",)
        named = tuple(_OVERRIDE_KEYS.get(part, part) for part in inner[-1:])
        raise BadInput(
            f"vehicle {index}: {detail}", key=(*where, *named), source=scenario.source or None
        ) from None
    return _in_lane(own_scenario, fleet.lane_of(index) * fleet.lane_width, index, scenario)


def _in_lane(vs: Scenario, offset: float, index: int, fleet_scenario: Scenario) -> Scenario:
    """``vs`` on its lane: its road the path ``offset`` metres left of its own road.

    The parallel path is built here, once per vehicle, and kept as the scenario's road
    (:func:`testbed.sim.build.road`); its start is the station of the same point of the road
    measured along the lane. Lane 0 (offset 0) is the scenario itself.

    Raises:
        BadInput: at ``fleet.lanes`` / ``fleet.lane_width``: the lane's path turns back on
            itself (1 − o·κ ≤ 0) or bends sharper than the vehicle can drive.
    """
    if offset == 0.0:
        return vs
    base = build.road(vs)
    fleet = fleet_scenario.fleet
    assert fleet is not None
    where = (
        f"lane {fleet.lane_of(index)} (fleet.lanes = {fleet.lanes}, fleet.lane_width = "
        f"{fleet.lane_width:g} m: {offset:g} m left of the road) of vehicle {index}"
    )
    src = fleet_scenario.source or fleet_scenario.name
    try:
        lane = parallel_path(base, offset)
    except ValueError as exc:
        raise BadInput(
            f"{where}: {exc}; allowed: fewer or narrower lanes, offsets short of every bend's "
            "radius",
            key=("fleet", "lanes"),
            source=src,
        ) from None
    i, kappa = lane.sharpest()
    limit = build.curvature_limit(vs)
    if not abs(kappa) <= limit:
        raise BadInput(
            f"{where}: the lane bends with curvature {kappa:.3g} 1/m at s = {lane.s[i]:.1f} m, "
            f"beyond what the vehicle can drive (at most {limit:.3g} 1/m); allowed: fewer or "
            "narrower lanes",
            key=("fleet", "lane_width"),
            source=src,
        )
    start = float(np.interp(vs.road.initial_s, base.s, lane.s))
    out = dataclasses.replace(vs, road=dataclasses.replace(vs.road, initial_s=start))
    out.__dict__["_road"] = lane  # build.road's own slot: the run's road is the lane
    return out


@dataclass
class Fleet:
    """A fleet made ready for the loop.

    Attributes:
        scenario: the fleet's scenario.
        vehicles: each vehicle's loop, in index order.
        scenarios: each vehicle's own scenario.
        labels: each vehicle's controller label.
        refs: each vehicle's controller reference.
        phases: each vehicle's tick within the period [s].
        lanes: each vehicle's lane.
        uplink: the shared uplink stage (None without an uplink cell).
        server: the shared cloud stage (None without a server).
        downlink: the shared downlink stage (None without a downlink cell or a server).
        physics: the shared plant stage of a MuJoCo fleet (None on the linear plant).
    """

    scenario: Scenario
    vehicles: list[LoopVehicle]
    scenarios: list[Scenario]
    labels: list[str]
    refs: list[str]
    phases: list[float]
    lanes: list[int]
    uplink: CellUplink | None = None
    server: ServerCloud | None = None
    downlink: CellDownlink | None = None
    physics: FleetPlantStep | None = None


def check_fleet(scenario: Scenario, transport: str = "sim") -> FleetConfig:
    """The scenario's ``[fleet]``, checked against the rest of it.

    Raises:
        BadInput: no ``[fleet]``, a channel a cell or the server cannot carry, the UDP
            transport.
    """
    fleet = scenario.fleet
    src = scenario.source or scenario.name
    if fleet is None:
        raise BadInput("the scenario has no [fleet] table", key=("fleet",), source=src)
    if transport != "sim":
        raise BadInput(
            "a [fleet] runs in simulated time only; allowed: sim",
            source=f"--transport {transport}",
        )
    try:
        check_channels(fleet, scenario.network)
        fleet.check(scenario.network.control_period)
    except BadInput as exc:
        raise keyed(exc).from_source(src) from None
    return fleet


def build_fleet(scenario: Scenario, controller: str | None, seed: int) -> Fleet:
    """Every vehicle's stages, the shared ones in place (see the module docstring).

    Args:
        scenario: a scenario with a ``[fleet]`` table.
        controller: the fleet's controller (None: the scenario's first); a vehicle's override
            wins.
        seed: the run's seed.

    Raises:
        BadInput: as :func:`check_fleet`, a controller that cannot be built, or MuJoCo cars
            that overlap at the start.
    """
    fleet = check_fleet(scenario)
    dt = scenario.network.control_period
    n_steps = scenario.n_steps
    up_cell_on, server_on = fleet.uplink is not None, fleet.server is not None
    down_shared = fleet.downlink is not None or server_on
    types = (CellChannel if up_cell_on else Channel, CellChannel if down_shared else Channel)
    out = Fleet(scenario, [], [], [], [], [], [])
    own = [vehicle_scenario(scenario, i, controller) for i in range(fleet.size)]
    physics = None
    if scenario.plant.kind == "mujoco":  # every car in one model (docs/fleet.md)
        from testbed.sim.fleet_plant import mujoco_fleet  # imported here: MuJoCo is heavy

        for vs in own:
            build.check(vs)
        physics = mujoco_fleet(own)
        touching = physics.collisions()
        if touching:
            i, j = touching[0]
            raise BadInput(
                f"vehicles {i} and {j} overlap at the start (their hulls touch); place them "
                "apart: a spacing longer than a car, or their own start, offset or road",
                key=("fleet", "spacing"),
                source=scenario.source or scenario.name,
            )
    for i in range(fleet.size):
        vs = own[i]
        ref, label = controller_reference(vs.controllers[0])
        build.check(vs)  # its own road and controller reference
        ctl = build.controller(vs, ref)
        plant = build.plant(vs) if physics is None else physics.cars[i]
        told_o, told_i = vs.controller.output_bounds, vs.controller.input_bounds
        meta: dict[str, Any] = {
            "scenario": vs.name,
            "plant": vs.plant.kind,
            "told_output_bounds": [told_o.low, told_o.high],
            "told_input_bounds": [told_i.low, told_i.high],
            "controller": label,
            "fleet_index": i,
        }
        if ref != label:
            meta["controller_ref"] = ref
        plan = build.speed_plan(vs)
        speed = (
            None if plan is None else SpeedSetup(plan, build.speed_controller(vs), vs.speed.fade)
        )
        v = build_vehicle(
            plant, ctl, vs.network.uplink, vs.network.downlink, n_steps,
            seed=vehicle_seed(seed, i), divergence_limit=vs.divergence_limit,
            state_indices=build.controller_model(vs).state_indices, meta=meta, speed=speed,
            clock=vs.network.clock, channel_types=types,
        )  # fmt: skip
        out.vehicles.append(v)
        out.scenarios.append(vs)
        out.labels.append(label)
        out.refs.append(ref)
        out.phases.append(fleet.phase_of(i, dt))
        out.lanes.append(fleet.lane_of(i))
    members = [
        FleetMember(
            phase,
            v.loop.signals,
            v.uplink,
            v.downlink,
            v.loop.stages[1],
            v.loop.stages[2],
            v.loop.stages[3],  # type: ignore[arg-type]
        )
        for phase, v in zip(out.phases, out.vehicles, strict=True)
    ]
    if fleet.uplink is not None:
        cell = SharedCell(fleet.uplink.cell, _fleet_rng(seed, "uplink_background"), True)
        out.uplink = CellUplink(
            cell, members, dt, fleet.uplink.packet_bytes, _fleet_rng(seed, "uplink_order")
        )
    if fleet.server is not None:
        t = fleet.server
        config = ServerConfig(t.cores, t.compute, t.policy)  # type: ignore[arg-type]
        server = CloudServer(config, fleet.size, _fleet_rng(seed, "server"), dt)
        measured = scenario.network.downlink.compute == "measured"
        out.server = ServerCloud(server, members, dt, measured)
    if down_shared:
        side = fleet.downlink
        cell = (
            None
            if side is None
            else SharedCell(side.cell, _fleet_rng(seed, "downlink_background"), True)
        )
        out.downlink = CellDownlink(
            cell, members, dt, side.packet_bytes if side else 0,
            _fleet_rng(seed, "downlink_order"), out.server,
        )  # fmt: skip
    if physics is not None:
        from testbed.sim.fleet_plant import FleetPlantStep

        j = next(j for j, st in enumerate(out.vehicles[0].loop.stages) if isinstance(st, PlantStep))
        out.physics = FleetPlantStep(physics, [v.loop.stages[j] for v in out.vehicles])
    for v in out.vehicles:
        stages = list(v.loop.stages)
        for j, shared in ((1, out.uplink), (2, out.server), (3, out.downlink)):
            if shared is not None:
                stages[j] = shared
        if out.physics is not None:
            stages[[isinstance(st, PlantStep) for st in stages].index(True)] = out.physics
        v.loop.stages = tuple(stages)
    return out


@dataclass
class FleetResult:
    """The outcome of a fleet run.

    Attributes:
        fleet: the fleet as built (its shared stages hold the cells' and server's counts).
        logs: each vehicle's log (a vehicle whose step raised: its partial log).
        error: the error that ended the run ("" when none).
        metrics: the fleet's metrics (``metrics.json``).
        vehicle_metrics: each vehicle's metrics (its ``vehicles/<i>/metrics.json``).
        out_dir: the fleet's run directory, None when nothing was written.
    """

    fleet: Fleet
    logs: list[RunLog]
    error: str = ""
    metrics: dict[str, Any] = field(default_factory=dict)
    vehicle_metrics: list[dict[str, Any]] = field(default_factory=list)
    out_dir: Path | None = None


def run_fleet(
    scenario: Scenario, controller: str | None = None, seed: int | None = None
) -> FleetResult:
    """Build and run the fleet; its logs and metrics (nothing written).

    Raises:
        BadInput: as :func:`build_fleet`.
    """
    seed = scenario.seed if seed is None else seed
    fleet = build_fleet(scenario, controller, seed)
    error = ""
    try:
        logs = run_vehicles(fleet.vehicles, scenario.n_steps)
    except RunError as exc:  # a step raised: the raising vehicle's steps are kept
        logs, error = [exc.runlog], str(exc)
    result = FleetResult(fleet, logs, error)
    result.vehicle_metrics = [_vehicle_metrics(fleet, i, log, seed) for i, log in _indexed(result)]
    result.metrics = fleet_metrics(result, seed)
    return result


def _indexed(result: FleetResult) -> list[tuple[int, RunLog]]:
    """(vehicle index, log) of each log kept."""
    return [(int(log.meta.get("fleet_index", i)), log) for i, log in enumerate(result.logs)]


def _vehicle_metrics(fleet: Fleet, i: int, log: RunLog, seed: int) -> dict[str, Any]:
    ref = fleet.refs[i]
    m: dict[str, Any] = {
        "scenario": fleet.scenario.name,
        "vehicle": i,
        "controller": fleet.labels[i],
        "controller_ref": ref,
        "controller_source_sha256": controller_source(ref),
        "seed": int(log.meta.get("seed", seed)),
        "plant": fleet.scenario.plant.kind,
    }
    m.update(compute_metrics(log))
    m["status"] = "error" if log.error_report else ("diverged" if m["diverged"] else "ok")
    m["error"] = ""
    if fleet.server is not None:
        m["late_commands"] = fleet.server.late[i]
    return m


def _summary(values: list[float], worst: str) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    return {
        "worst": float(a.min() if worst == "min" else a.max()),
        "median": float(np.median(a)),
        "p95": float(np.percentile(a, 95)),
    }


def cell_stats(cell: SharedCell, waits: list[float], seconds: float) -> dict[str, Any]:
    """A cell's figures over a run of ``seconds``: utilisation, queue p50 / p99, waits.

    Args:
        cell: the cell after the run.
        waits: the waiting and transmission time of each of the run's own packets [s].
        seconds: the run's length [s].
    """
    s = cell.stats
    q = np.asarray(s.queue_samples or [0])
    w = np.asarray(waits) if waits else np.zeros(1)
    return {
        "rate": cell.config.rate,
        "utilisation": s.busy_time / seconds,
        "queue_p50": float(np.percentile(q, 50)),
        "queue_p99": float(np.percentile(q, 99)),
        "sent": s.sent,
        "dropped": s.dropped,
        "background_sent": s.background_sent,
        "wait_mean_s": float(w.mean()),
        "wait_p99_s": float(np.percentile(w, 99)),
    }


def fleet_metrics(result: FleetResult, seed: int) -> dict[str, Any]:
    """The fleet's ``metrics.json`` (docs/fleet.md).

    Per-vehicle numbers summarised as ``{"worst", "median", "p95"}`` over the vehicles (worst
    is the largest, the smallest for ``min_*``); the told-bound exceedance per vehicle
    (``exceed_frac_d_O`` / ``_d_I``, fraction of steps over the told h2); the cells'
    utilisation (busy time / run time, background included) and the queue length each arriving
    packet found, p50 / p99; the server's utilisation (busy time / (cores · run time)) and its
    late commands (finished after the vehicle's next tick); the run's ``events`` (a MuJoCo
    fleet's ``collision``: which vehicles, when).
    """
    fleet, per = result.fleet, result.vehicle_metrics
    sc = fleet.scenario
    seconds = sc.n_steps * sc.network.control_period
    statuses = [m["status"] for m in per]
    status = "error" if result.error else ("diverged" if "diverged" in statuses else "ok")
    labels = sorted(set(fleet.labels))
    m: dict[str, Any] = {
        "scenario": sc.name,
        "controller": labels[0] if len(labels) == 1 else ",".join(labels),
        "seed": int(seed),
        "plant": sc.plant.kind,
        "fleet_size": len(fleet.vehicles),
        "status": status,
        "error": result.error,
        "vehicles_diverged": statuses.count("diverged"),
    }
    measured = [v for v in fleet.scenarios if v.network.downlink.compute == "measured"]
    m["deterministic"] = not measured
    m["nondeterministic_reason"] = (
        None
        if not measured
        else "network.downlink.compute = 'measured': the compute times are the controllers' "
        f"wall times on this machine ({len(measured)} of {len(fleet.scenarios)} vehicles"
        + (", and the server's schedule" if fleet.server is not None else "")
        + "), so a rerun gives other numbers"
    )
    keys = [
        k
        for k, v in (per[0].items() if per else [])
        if isinstance(v, int | float) and not isinstance(v, bool) and k not in ("vehicle", "seed")
    ]
    summary = {}
    for key in keys:
        values = [p[key] for p in per if p.get(key) is not None]
        if values:
            summary[key] = _summary(values, "min" if key.startswith("min_") else "max")
    m["vehicles"] = summary
    m["exceedance"] = {tag: [p.get(f"exceed_frac_d_{tag}") for p in per] for tag in ("O", "I")}
    cells = {}
    for name, stage in (("uplink", fleet.uplink), ("downlink", fleet.downlink)):
        cell = getattr(stage, "cell", None)
        if cell is not None:
            cells[name] = cell_stats(cell, stage.waits, seconds)  # type: ignore[union-attr]
    m["cell"] = cells
    m["events"] = list(fleet.physics.events) if fleet.physics is not None else []
    if fleet.server is not None:
        srv = fleet.server.server
        lateness = np.asarray(fleet.server.lateness or [0.0])
        m["server"] = {
            "cores": srv.config.cores,
            "policy": srv.config.policy,
            "utilisation": srv.busy_time / (srv.config.cores * seconds),
            "jobs": srv.done,
            "late_commands": srv.late,
            "late_per_vehicle": list(fleet.server.late),
            "lateness_max_s": float(lateness.max()),
        }
    return m


def _fleet_table(result: FleetResult) -> pd.DataFrame:
    fleet = result.fleet
    rows = []
    for (i, _), vm in zip(_indexed(result), result.vehicle_metrics, strict=True):
        row: dict[str, Any] = {
            "vehicle": i,
            "seed": vm["seed"],
            "controller": fleet.labels[i],
            "phase": fleet.phases[i],
            "lane": fleet.lanes[i],
            "start": fleet.scenarios[i].road.initial_s,
        }
        row.update(
            {
                k: v
                for k, v in vm.items()
                if k not in row and k not in ("scenario", "controller_source_sha256", "error")
            }
        )
        rows.append(row)
    return pd.DataFrame(rows)


def _write_recording(result: FleetResult, out: Path, rerun: bool) -> str:
    """Write the fleet's ``recording.rrd``; returns what happened, for metrics.json."""
    if not rerun:
        return "skipped: --no-rerun"
    if not result.logs or any(len(log.frame) == 0 for log in result.logs):
        return "skipped: a vehicle produced no steps"
    try:
        from testbed.review.fleet_recording import write_fleet_recording
    except ImportError as exc:
        return f"skipped: testbed.review.fleet_recording unavailable ({exc})"
    try:
        write_fleet_recording(result, out / "recording.rrd")
    except Exception as exc:  # a recording failure is reported, the run's numbers are kept
        return f"failed: {type(exc).__name__}: {exc}"
    return "written"


def run_fleet_scenario(
    scenario: Scenario | str | Path,
    controller: str | None = None,
    seed: int | None = None,
    out_dir: Path | str | None = None,
    write: bool = True,
    rerun: bool = True,
) -> FleetResult:
    """Run a scenario's fleet and write its run directory (see the module docstring).

    Args:
        scenario: a :class:`Scenario` with ``[fleet]``, or a shipped name / TOML path.
        controller: the fleet's controller (None: the scenario's first).
        seed: the run's seed (None: the scenario's).
        out_dir: the fleet's run directory (default: under ``runs/``).
        write: False to write nothing.
        rerun: also write ``recording.rrd`` (every car; ``--no-rerun`` turns it off).

    Raises:
        BadInput: bad input, before anything is written.
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    seed = scenario.seed if seed is None else seed
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise BadInput(f"seed: must be an integer >= 0, got {seed!r}")
    if scenario.seed != seed:
        scenario = scenario.with_overrides(seed=seed)
    label = controller_reference(controller or scenario.controllers[0])[1]
    target: Path | None = None
    if write:
        target = Path(out_dir) if out_dir is not None else default_run_dir(scenario, label, seed)
        check_run_target(target)
    t0 = time.perf_counter()
    result = run_fleet(scenario, controller, seed)
    if target is None:
        result.metrics["wall_time_s"] = time.perf_counter() - t0
        return result
    with atomic_dir(target) as tmp:
        (tmp / "scenario.toml").write_text(scenario.to_toml())
        _fleet_table(result).to_csv(tmp / "fleet.csv", index=False)
        for (i, log), vm in zip(_indexed(result), result.vehicle_metrics, strict=True):
            vs = result.fleet.scenarios[i].with_overrides(seed=vm["seed"])
            write_run_directory(vs, log, vm, tmp / "vehicles" / str(i), False, t0)
        result.metrics["recording"] = _write_recording(result, tmp, rerun)
        result.metrics["wall_time_s"] = time.perf_counter() - t0
        with (tmp / "metrics.json").open("w") as fh:
            json.dump(result.metrics, fh, indent=2)
            fh.write("\n")
    result.out_dir = target
    return result
