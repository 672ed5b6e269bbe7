"""Vehicle parameter sets and controller gain sets, loaded from TOML and validated.

A vehicle parameter set (``assets/vehicles/*.toml``) has two tables:

* ``[lateral]`` — the paper's linear single-track model (Table 1 / Table 4): ``l_f``, ``l_r``,
  ``l_s`` [m], ``m`` [kg], ``I_z`` [kg m^2], ``v`` [m/s] (the speed the set was identified at),
  ``c_f``, ``c_r`` [N/rad] (axle cornering stiffnesses).
* ``[body]`` — what the MuJoCo plant needs beyond that to shape the SUV (see :class:`BodyParams`).

A gain set (``assets/gains/*.toml``) holds the gains of one of the paper's gain tables:
``K_lqr`` (1, n), ``K`` (1, n) and ``L`` (n, n) for the predictor-observer.

Every value is checked on construction; errors are :class:`ValueError` naming the field (and the
file, when loaded from one) and what is allowed.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from testbed.errors import BadInput
from testbed.tables import check_fields, from_table, key

__all__ = [
    "ASSETS",
    "GAINS_DIR",
    "VEHICLES_DIR",
    "BodyParams",
    "GainSet",
    "LateralParams",
    "VehicleParams",
    "gains_from_dict",
    "load_gains",
    "load_vehicle",
    "vehicle_from_dict",
]

# The MJCF and the parameter sets travel inside the package (``testbed/assets``; the
# repository's top-level ``assets`` is a link to it).
ASSETS = Path(__file__).resolve().parent / "assets"
VEHICLES_DIR = ASSETS / "vehicles"
GAINS_DIR = ASSETS / "gains"
_POSITIVE = "(0, inf)"


@dataclass(frozen=True)
class LateralParams:
    """The linear lateral model's parameters (the paper's Table 1 / Table 4).

    Attributes:
        l_f: CG to front axle [m].
        l_r: CG to rear axle [m].
        l_s: preview distance ahead of the CG at which ``y_L`` is measured [m].
        m: total mass [kg].
        I_z: yaw moment of inertia about the CG [kg m^2].
        v: longitudinal speed the set belongs to [m/s].
        c_f: front-axle cornering stiffness [N/rad] (both wheels together).
        c_r: rear-axle cornering stiffness [N/rad] (both wheels together).
    """

    l_f: float = key(unit="m", range=_POSITIVE, doc="CG to front axle")
    l_r: float = key(unit="m", range=_POSITIVE, doc="CG to rear axle")
    l_s: float = key(unit="m", range="[0, inf)", doc="preview distance ahead of the CG of y_L")
    m: float = key(unit="kg", range=_POSITIVE, doc="total mass")
    I_z: float = key(unit="kg m^2", range=_POSITIVE, doc="yaw moment of inertia about the CG")
    v: float = key(unit="m/s", range=_POSITIVE, doc="the speed the set belongs to")
    c_f: float = key(unit="N/rad", range=_POSITIVE, doc="front-axle cornering stiffness")
    c_r: float = key(unit="N/rad", range=_POSITIVE, doc="rear-axle cornering stiffness")

    def __post_init__(self) -> None:
        check_fields(self)

    @property
    def wheelbase(self) -> float:
        """Wheelbase l_f + l_r [m]."""
        return self.l_f + self.l_r


@dataclass(frozen=True)
class BodyParams:
    """Geometry and running gear of the MuJoCo SUV beyond the linear model.

    Defaults are those of a mid-size SUV; the hatchback set overrides what differs.

    Attributes:
        cg_height: CG height above the ground at static ride height [m].
        track_front: front track width [m].
        track_rear: rear track width [m].
        wheel_radius: loaded tyre radius [m].
        wheel_width: tyre section width [m].
        wheel_mass: one wheel with its hub (unsprung) [kg].
        wheel_inertia: spin inertia of one wheel [kg m^2].
        suspension_frequency: body heave natural frequency per corner [Hz].
        suspension_damping_ratio: damping ratio of each corner's damper [-].
        suspension_travel: bump/rebound travel each way [m].
        roll_gradient: body roll angle per lateral acceleration in steady cornering, of the
            whole car [deg/g]; anti-roll bars make up what the springs alone do not give
            (assets/suv/README.md).
        roll_stiffness_front_share: front axle's share of the total roll stiffness [-], in
            (0, 1); more front share, more understeer at the limit.
        mu: tyre-road friction coefficient [-].
        steer_max: largest road-wheel steering angle [rad].
        steer_rate_max: steering actuator rate limit at the road wheel [rad/s].
        steer_time_constant: steering actuator first-order lag [s].
        steer_dead_time: steering actuator dead time [s].
        length: body length, for the visual box and the recording [m].
        width: body width [m].
        height: body height [m].
    """

    cg_height: float = key(0.65, unit="m", range=_POSITIVE, doc="CG height at ride height")
    track_front: float = key(1.58, unit="m", range=_POSITIVE, doc="front track width")
    track_rear: float = key(1.58, unit="m", range=_POSITIVE, doc="rear track width")
    wheel_radius: float = key(0.35, unit="m", range=_POSITIVE, doc="loaded tyre radius")
    wheel_width: float = key(0.225, unit="m", range=_POSITIVE, doc="tyre section width")
    wheel_mass: float = key(25.0, unit="kg", range=_POSITIVE, doc="one wheel with its hub")
    wheel_inertia: float = key(1.2, unit="kg m^2", range=_POSITIVE, doc="spin inertia of one wheel")
    suspension_frequency: float = key(
        1.4, unit="Hz", range=_POSITIVE, doc="body heave natural frequency per corner"
    )
    suspension_damping_ratio: float = key(
        0.35, range="(0, 5)", doc="damping ratio of each corner's damper"
    )
    suspension_travel: float = key(
        0.09, unit="m", range=_POSITIVE, doc="bump/rebound travel each way"
    )
    # Road cars roll 3-10 deg/g; past 30 the small-angle roll derivation does not hold.
    roll_gradient: float = key(
        5.0, unit="deg/g", range="(0, 30]", doc="body roll per lateral acceleration, whole car"
    )
    roll_stiffness_front_share: float = key(
        0.6, range="(0, 1)", doc="front axle's share of the roll stiffness"
    )
    mu: float = key(0.9, range=_POSITIVE, doc="tyre-road friction coefficient")
    steer_max: float = key(
        0.6, unit="rad", range=_POSITIVE, doc="largest road-wheel steering angle"
    )
    steer_rate_max: float = key(
        1.0, unit="rad/s", range=_POSITIVE, doc="steering actuator rate limit at the road wheel"
    )
    steer_time_constant: float = key(
        0.05, unit="s", range=_POSITIVE, doc="steering actuator first-order lag"
    )
    steer_dead_time: float = key(0.0, unit="s", range="[0, inf)", doc="steering actuator dead time")
    length: float = key(4.5, unit="m", range=_POSITIVE, doc="body length (visual, recording)")
    width: float = key(1.85, unit="m", range=_POSITIVE, doc="body width")
    height: float = key(1.7, unit="m", range=_POSITIVE, doc="body height")

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class VehicleParams:
    """A named vehicle parameter set: the linear model's values and the body's."""

    name: str = key(doc="the set's name (default: the file's stem)")
    lateral: LateralParams = key(doc="the linear single-track model (Table 1 / Table 4)")
    body: BodyParams = key(default_factory=BodyParams, doc="what the MuJoCo SUV needs beyond it")
    description: str = key("", doc="where the set's numbers come from")

    def __post_init__(self) -> None:
        if not self.name:
            raise BadInput("must be a non-empty string", key=("name",))
        # The wheels must sit inside the body, and the CG between the axles.
        if self.body.length < self.lateral.wheelbase:
            raise BadInput(
                f"must be >= wheelbase l_f + l_r = {self.lateral.wheelbase} m, "
                f"got {self.body.length}",
                key=("body", "length"),
            )


def vehicle_from_dict(data: dict[str, Any], source: str = "<dict>") -> VehicleParams:
    """Build a :class:`VehicleParams` from a parsed TOML document.

    The keys are the dataclasses' fields (:mod:`testbed.tables`).

    Args:
        data: the document: ``name`` (default: the stem of ``source``), optional
            ``description``, ``[lateral]``, optional ``[body]``.
        source: where it came from, for error messages.

    Raises:
        BadInput: naming the source, the key and what is allowed.
    """
    if isinstance(data, dict) and "name" not in data:
        data = {"name": Path(source).stem, **data}
    try:
        return from_table(VehicleParams, data)
    except BadInput as exc:
        raise exc.from_source(source) from None


def _resolve(name_or_path: str | Path, directory: Path) -> Path:
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        return path
    candidate = directory / f"{name_or_path}.toml"
    if not candidate.exists():
        known = sorted(p.stem for p in directory.glob("*.toml"))
        raise BadInput(
            f"{name_or_path}: no such file or shipped set; shipped sets are {', '.join(known)}"
        )
    return candidate


def read_toml(path: str | Path) -> dict[str, Any]:
    """A TOML file the user named, parsed; any problem reading it is :class:`BadInput`.

    Raises:
        BadInput: naming the file when it is missing, a directory, unreadable, not UTF-8 text or
            not valid TOML.
    """
    path = Path(path)
    if not path.exists():
        raise BadInput(f"{path}: file not found")
    if path.is_dir():
        raise BadInput(f"{path}: is a directory; allowed: a TOML file")
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise BadInput(f"not valid TOML: {exc}", source=str(path)) from None
    except UnicodeDecodeError:
        raise BadInput(f"{path}: not a text file (not UTF-8); allowed: a TOML file") from None
    except OSError as exc:
        raise BadInput(f"{path}: cannot read: {exc.strerror or exc}") from None


def load_vehicle(name_or_path: str | Path) -> VehicleParams:
    """Load a vehicle parameter set by shipped name (``hatchback``, ``cs55``) or TOML path."""
    path = _resolve(name_or_path, VEHICLES_DIR)
    return vehicle_from_dict(read_toml(path), str(path))


def _as_matrix(value: Any, name: str, shape: tuple[int, int]) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise BadInput(f"must be a numeric matrix of shape {shape}", key=(name,)) from None
    if arr.ndim == 1 and shape[0] == 1:
        arr = arr[None, :]
    if arr.shape != shape:
        raise BadInput(f"must have shape {shape}, got {arr.shape}", key=(name,))
    if not np.all(np.isfinite(arr)):
        raise BadInput("every entry must be finite", key=(name,))
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class GainSet:
    """Controller and observer gains for an n-state lateral model (the paper's Tables 2 / 6).

    Attributes:
        n_states: 4 for [β, r, ψ_L, y_L], 3 for [r, ψ_L, y_L].
        K_lqr: (1, n) state-feedback gain of the LQR comparison controller, δ = K_lqr x.
        K: (1, n) state-feedback gain of the predictor-observer, δ = K S⁻¹ Ẑ.
        L: (n, n) observer gain.
        name: label for reports.
    """

    n_states: int
    K_lqr: np.ndarray
    K: np.ndarray
    L: np.ndarray
    name: str = ""

    def __post_init__(self) -> None:
        if self.n_states not in (3, 4):
            raise BadInput(f"must be 3 or 4, got {self.n_states!r}", key=("n_states",))
        n = self.n_states
        object.__setattr__(self, "K_lqr", _as_matrix(self.K_lqr, "K_lqr", (1, n)))
        object.__setattr__(self, "K", _as_matrix(self.K, "K", (1, n)))
        object.__setattr__(self, "L", _as_matrix(self.L, "L", (n, n)))


_GAIN_KEYS = {"name", "description", "n_states", "K_lqr", "K", "L"}


def gains_from_dict(data: dict[str, Any], source: str = "<dict>") -> GainSet:
    """Build a :class:`GainSet` from a parsed TOML document (keys n_states, K_lqr, K, L)."""
    unknown = sorted(set(data) - _GAIN_KEYS)
    if unknown:
        raise BadInput(
            f"unknown key; allowed keys are {', '.join(sorted(_GAIN_KEYS))}",
            key=(unknown[0],),
            source=source,
        )
    for name in ("n_states", "K_lqr", "K", "L"):
        if name not in data:
            raise BadInput("missing required key", key=(name,), source=source)
    try:
        return GainSet(
            n_states=data["n_states"],
            K_lqr=data["K_lqr"],
            K=data["K"],
            L=data["L"],
            name=str(data.get("name", Path(source).stem)),
        )
    except BadInput as exc:
        raise exc.from_source(source) from None


def load_gains(name_or_path: str | Path) -> GainSet:
    """Load a gain set by shipped name (``paper-sim``, ``paper-field``) or TOML path."""
    path = _resolve(name_or_path, GAINS_DIR)
    return gains_from_dict(read_toml(path), str(path))
