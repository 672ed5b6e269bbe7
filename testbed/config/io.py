"""Scenario files: TOML → a validated :class:`~testbed.config.schema.Scenario`, and back.

Shipped scenarios live in ``testbed/config/scenarios/``; a user's scenario is any TOML file of
the shape documented in :mod:`testbed.config.schema`. Relative paths inside a scenario file are
taken relative to that file. Every key is checked: an unknown key, a wrong type or a value out
of range is an error naming the file, the key and what is allowed.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from controllers.base import DelayBounds
from controllers.mpc import MPCConfig
from controllers.registry import ControllerReferenceError, parse_reference
from testbed.config.params import (
    GainSet,
    VehicleParams,
    gains_from_dict,
    load_gains,
    load_vehicle,
    read_toml,
    vehicle_from_dict,
)
from testbed.config.schedule import GainSchedule, load_schedule, schedule_from_dict
from testbed.config.schema import (
    ControllerConfig,
    NetworkConfig,
    PlantConfig,
    RoadConfig,
    Scenario,
    SpeedConfig,
    is_number,
)
from testbed.errors import BadInput
from testbed.network.clock import ClockConfig
from testbed.network.spec import channel_from_dict
from testbed.plant.base import SensorNoise
from testbed.plant.mujoco.actuators import DriveBrake
from testbed.plant.speed_profile import SpeedProfile

SCENARIOS_DIR = Path(__file__).resolve().parent / "scenarios"

# ---------------------------------------------------------------------------------------------
# Parsing
# ---------------------------------------------------------------------------------------------

_TOP = {
    "name",
    "description",
    "duration",
    "seed",
    "seeds",
    "controllers",
    "divergence_limit",
    "plant",
    "road",
    "noise",
    "network",
    "controller",
    "speed",
}
_SPEED = {
    "profile",
    "basis",
    "accel_max",
    "decel_max",
    "jerk_max",
    "control",
    "kp",
    "ki",
    "fade",
    "drive",
}
_DRIVE = {"max_accel", "max_decel", "time_constant", "hold_speed"}
_PLANT = {"kind", "vehicle", "speed", "tyre", "physics_step"}
_ROAD = {"path", "initial_offset", "initial_heading", "initial_s", "segments"}
_NOISE = {"std"}
_NETWORK = {"control_period", "uplink", "downlink", "clock"}
_CLOCK = {"offset", "drift"}
_CONTROLLER = {
    "model",
    "n_states",
    "gains",
    "output_bounds",
    "input_bounds",
    "law",
    "formulation",
    "u_max",
    "mpc",
    "schedule",
    "options",
}
_MPC = {f.name for f in dataclasses.fields(MPCConfig)}


def _table(data: Any, where: str, allowed: set[str]) -> dict[str, Any]:
    """Check ``data`` is a table with only ``allowed`` keys; returns it."""
    if not isinstance(data, dict):
        raise BadInput(f"{where}: must be a table, got {type(data).__name__}")
    unknown = sorted(set(data) - allowed)
    if unknown:
        key = f"{where}.{unknown[0]}" if where else unknown[0]
        raise BadInput(f"{key}: unknown key; allowed keys are {', '.join(sorted(allowed))}")
    return data


def _typed(data: dict[str, Any], key: str, kind: str, where: str) -> Any:
    """``data[key]`` checked to be of ``kind`` (str, number, int, list)."""
    value = data[key]
    name = f"{where}.{key}" if where else key
    ok = {
        "str": isinstance(value, str),
        "number": is_number(value),
        "int": isinstance(value, int) and not isinstance(value, bool),
        "list": isinstance(value, list),
    }[kind]
    if not ok:
        article = {"str": "a string", "number": "a number", "int": "an integer", "list": "a list"}
        raise BadInput(f"{name}: must be {article[kind]}, got {value!r}")
    return value


def _ref_file(value: str, base: Path | None) -> str | Path:
    """A vehicle/gain reference: a path relative to the scenario file, or a shipped name."""
    p = Path(value)
    if p.suffix == ".toml" and not p.is_absolute() and base is not None:
        return base / p
    return value


def _controller_ref(value: str, base: Path | None) -> str:
    """A controller reference with a ``file.py`` path taken relative to the scenario file."""
    try:
        return parse_reference(value, base).ref
    except ControllerReferenceError as exc:
        raise BadInput(f"controllers: {str(exc).removeprefix('controller: ')}") from None


def _vehicle(value: Any, where: str, base: Path | None) -> VehicleParams:
    if isinstance(value, str):
        try:
            return load_vehicle(_ref_file(value, base))
        except ValueError as exc:
            raise BadInput(f"{where}: {exc}") from None
    if isinstance(value, dict):
        return vehicle_from_dict(value, where)
    raise BadInput(
        f"{where}: must be a vehicle set name, a TOML path or an inline table, got {value!r}"
    )


def _gains(value: Any, where: str, base: Path | None) -> GainSet:
    if isinstance(value, str):
        try:
            return load_gains(_ref_file(value, base))
        except ValueError as exc:
            raise BadInput(f"{where}: {exc}") from None
    if isinstance(value, dict):
        return gains_from_dict(value, where)
    raise BadInput(
        f"{where}: must be a gain set name, a TOML path or an inline table, got {value!r}"
    )


def _schedule(value: Any, where: str, base: Path | None) -> GainSchedule:
    try:
        if isinstance(value, str):
            return load_schedule(_ref_file(value, base))
        if isinstance(value, dict):
            return schedule_from_dict(value, where)
    except ValueError as exc:
        msg = str(exc)
        raise ValueError(msg if msg.startswith(where) else f"{where}: {msg}") from None
    raise ValueError(f"{where}: must be a schedule name, a TOML path or an inline table")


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


def _build(cls: type, kwargs: dict[str, Any], where: str) -> Any:
    try:
        return cls(**kwargs)
    except ValueError as exc:
        raise BadInput(f"{where}.{exc}" if where else str(exc)) from None


def scenario_from_dict(
    data: dict[str, Any], source: str = "<dict>", base: Path | None = None
) -> Scenario:
    """Build a :class:`Scenario` from a parsed TOML document.

    Args:
        data: the document (see the module docstring for its shape).
        source: where it came from, for error messages (a file path).
        base: directory relative paths in the document are taken from.

    Raises:
        BadInput: ``"<source>: <key>: <problem>; allowed ..."``.
    """
    try:
        return _scenario_from_dict(data, source, base)
    except ValueError as exc:
        msg = str(exc)
        raise BadInput(msg if msg.startswith(source) else f"{source}: {msg}") from None


def _scenario_from_dict(data: dict[str, Any], source: str, base: Path | None) -> Scenario:
    _table(data, "", _TOP)
    top: dict[str, Any] = {"source": source}
    top["name"] = _typed(data, "name", "str", "") if "name" in data else Path(source).stem
    for key, kind in (
        ("description", "str"),
        ("duration", "number"),
        ("seed", "int"),
        ("seeds", "int"),
        ("divergence_limit", "number"),
    ):
        if key in data:
            top[key] = _typed(data, key, kind, "")
    if "controllers" in data:
        names = _typed(data, "controllers", "list", "")
        if not all(isinstance(n, str) for n in names):
            raise BadInput(f"controllers: must be a list of names, got {names!r}")
        top["controllers"] = tuple(_controller_ref(n, base) for n in names)

    plant = _table(data.get("plant", {}), "plant", _PLANT)
    pk: dict[str, Any] = {}
    for key, kind in (("kind", "str"), ("speed", "number"), ("tyre", "str")):
        if key in plant:
            pk[key] = _typed(plant, key, kind, "plant")
    if "physics_step" in plant:
        pk["physics_step"] = _typed(plant, "physics_step", "number", "plant")
    if "vehicle" in plant:
        pk["vehicle"] = _vehicle(plant["vehicle"], "plant.vehicle", base)
    top["plant_config"] = _build(PlantConfig, pk, "plant")

    road = _table(data.get("road", {}), "road", _ROAD)
    rk: dict[str, Any] = {}
    if "path" in road:
        rk["path"] = _typed(road, "path", "str", "road")
        if rk["path"].endswith(".csv"):
            csv = Path(rk["path"]).expanduser()
            rk["path"] = str((csv if csv.is_absolute() or base is None else base / csv).resolve())
    if "segments" in road:
        rk["segments"] = tuple(_typed(road, "segments", "list", "road"))
        rk.setdefault("path", "")
    for key in ("initial_offset", "initial_heading", "initial_s"):
        if key in road:
            rk[key] = _typed(road, key, "number", "road")
    top["road"] = _build(RoadConfig, rk, "road")

    noise = _table(data.get("noise", {}), "noise", _NOISE)
    if "std" in noise:
        std = _typed(noise, "std", "list", "noise")
        if len(std) != 4 or not all(is_number(s) for s in std):
            raise BadInput(f"noise.std: must be 4 numbers for [beta, r, psi_L, y_L], got {std!r}")
        try:
            top["noise"] = SensorNoise(tuple(std))
        except ValueError as exc:
            raise BadInput(str(exc)) from None

    net = _table(data.get("network", {}), "network", _NETWORK)
    nk: dict[str, Any] = {}
    if "control_period" in net:
        nk["control_period"] = _typed(net, "control_period", "number", "network")
    dt = nk.get("control_period", NetworkConfig.control_period)
    for key in ("uplink", "downlink"):
        if key in net:
            nk[key] = channel_from_dict(net[key], f"network.{key}", dt, base)
    if "clock" in net:
        clock = _table(net["clock"], "network.clock", _CLOCK)
        nk["clock"] = _build(ClockConfig, clock, "network")
    top["network"] = _build(NetworkConfig, nk, "network")

    ctl = _table(data.get("controller", {}), "controller", _CONTROLLER)
    ck: dict[str, Any] = {}
    if "model" in ctl:
        ck["model"] = _vehicle(ctl["model"], "controller.model", base)
    if "n_states" in ctl:
        ck["n_states"] = _typed(ctl, "n_states", "int", "controller")
    if "gains" in ctl:
        ck["gains"] = _gains(ctl["gains"], "controller.gains", base)
    for key in ("output_bounds", "input_bounds"):
        if key in ctl:
            ck[key] = _bounds(ctl[key], f"controller.{key}")
    if "law" in ctl:
        ck["law"] = _typed(ctl, "law", "str", "controller")
    if "formulation" in ctl:
        ck["formulation"] = _typed(ctl, "formulation", "str", "controller")
    if "u_max" in ctl:
        ck["u_max"] = _typed(ctl, "u_max", "number", "controller")
    if "schedule" in ctl:
        ck["schedule"] = _schedule(ctl["schedule"], "controller.schedule", base)
    if "mpc" in ctl:
        mpc = _table(ctl["mpc"], "controller.mpc", _MPC)
        mk = dict(mpc)
        for key in ("prediction_horizon", "control_horizon"):
            if key in mk:
                _typed(mk, key, "int", "controller.mpc")
        for key in ("input_weight", "u_max"):
            if key in mk:
                _typed(mk, key, "number", "controller.mpc")
        if "output_weights" in mk:
            w = _typed(mk, "output_weights", "list", "controller.mpc")
            if not all(is_number(x) for x in w):
                raise BadInput(f"controller.mpc.output_weights: must be numbers, got {w!r}")
            mk["output_weights"] = tuple(w)
        ck["mpc"] = _build(MPCConfig, mk, "controller.mpc")
    if "options" in ctl:
        ck["options"] = dict(_table(ctl["options"], "controller.options", set(ctl["options"])))
    top["controller"] = _build(ControllerConfig, ck, "controller")
    if "speed" in data:
        top["speed_config"] = _speed(data["speed"])

    return Scenario(**top)


def _speed(value: Any) -> SpeedConfig:
    t = _table(value, "speed", _SPEED)
    if "profile" not in t:
        raise ValueError("speed.profile: missing required key (a list of [x, v] points)")
    points = _typed(t, "profile", "list", "speed")
    for i, p in enumerate(points):
        if not isinstance(p, list) or len(p) != 2 or not all(is_number(q) for q in p):
            raise ValueError(f"speed.profile[{i}]: must be two numbers [x, v], got {p!r}")
    pk: dict[str, Any] = {"points": tuple(tuple(p) for p in points)}
    if "basis" in t:
        pk["basis"] = _typed(t, "basis", "str", "speed")
    for key in ("accel_max", "decel_max", "jerk_max"):
        if key in t:
            pk[key] = _typed(t, key, "number", "speed")
    sk: dict[str, Any] = {}
    if "drive" in t:
        d = _table(t["drive"], "speed.drive", _DRIVE)
        for key in d:
            _typed(d, key, "number", "speed.drive")
        try:
            sk["drive"] = DriveBrake(**d)
        except ValueError as exc:
            raise ValueError(f"speed.{exc}") from None
    pk_built = _build(SpeedProfile, pk, "speed")
    sk["profile"] = pk_built
    if "control" in t:
        sk["control"] = _typed(t, "control", "str", "speed")
    for key in ("kp", "ki"):
        if key in t:
            sk[key] = _typed(t, key, "number", "speed")
    if "fade" in t:
        fade = _typed(t, "fade", "list", "speed")
        if len(fade) != 2 or not all(is_number(x) for x in fade):
            raise ValueError(f"speed.fade: must be two speeds [v_off, v_on] m/s, got {fade!r}")
        sk["fade"] = tuple(fade)
    return _build(SpeedConfig, sk, "speed")


def shipped_scenarios() -> list[str]:
    """Names of the shipped scenarios, sorted."""
    return sorted(p.stem for p in SCENARIOS_DIR.glob("*.toml"))


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """The file of a shipped scenario name or a path; ValueError naming it if there is none."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists() or len(p.parts) > 1:
        if not p.is_file():
            raise BadInput(f"{p}: scenario file not found")
        return p
    candidate = SCENARIOS_DIR / f"{name_or_path}.toml"
    if not candidate.is_file():
        raise BadInput(
            f"{name_or_path}: no such scenario file or shipped scenario; shipped scenarios are "
            f"{', '.join(shipped_scenarios())}"
        )
    return candidate


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a scenario by shipped name (``paper-sim``, …) or TOML path.

    Raises:
        ValueError: for a missing file, invalid TOML, or any invalid key (naming the file, the
            key and what is allowed).
    """
    path = resolve_scenario_path(name_or_path)
    data = read_toml(path)
    if not data:
        raise BadInput(
            f"{path}: empty scenario file; allowed: a scenario document (the shipped ones are in "
            "testbed/config/scenarios/)"
        )
    return scenario_from_dict(data, str(path), base=path.resolve().parent)


__all__ = [
    "SCENARIOS_DIR",
    "load_scenario",
    "resolve_scenario_path",
    "scenario_from_dict",
    "shipped_scenarios",
]
