"""Gain schedules: one gain set per speed of a grid (docs/speed.md).

A schedule file (``assets/schedules/*.toml``, or any TOML path) is written by
``testbed design … --speeds v1,v2,…``::

    name = "hatchback-5-15"
    description = "..."
    n_states = 4
    vehicle = "hatchback"        # the vehicle and delay bounds the points were designed for
    output_bounds = [4, 7]
    input_bounds = [3, 5]

    [[point]]
    speed = 5.0                  # [m/s], strictly increasing from point to point
    K_lqr = [...]                # (n,)
    K = [...]                    # (n,)  law u = K S^-1 Z
    L = [[...], ...]             # (n, n)
    certified = true             # Theorem 1 + Lemma 1 held for these gains at this speed
    decay = 0.9958               # the certificate's decay rate (absent when not certified)
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controllers.base import DelayBounds
from testbed.errors import BadInput
from testbed.params import ASSETS, GainSet, read_toml

__all__ = ["SCHEDULES_DIR", "GainSchedule", "load_schedule", "schedule_from_dict"]

SCHEDULES_DIR = ASSETS / "schedules"
_TOP = {"name", "description", "n_states", "vehicle", "output_bounds", "input_bounds", "point"}
_POINT = {"speed", "K_lqr", "K", "L", "certified", "decay"}


@dataclass(frozen=True)
class GainSchedule:
    """Gain sets on a speed grid.

    Attributes:
        name: label.
        description: where the points come from.
        speeds: (m,) grid speeds [m/s], strictly increasing, m >= 2.
        points: one :class:`GainSet` per speed.
        certified: (m,) whether the certificate held at each point.
        decay: (m,) the certified decay rate per point (None where not certified).
        vehicle: the vehicle set the points were designed for.
        output_bounds, input_bounds: the delay bounds [steps] they were designed for.
    """

    name: str
    description: str
    speeds: tuple[float, ...]
    points: tuple[GainSet, ...]
    certified: tuple[bool, ...]
    decay: tuple[float | None, ...]
    vehicle: str = ""
    output_bounds: DelayBounds | None = None
    input_bounds: DelayBounds | None = None

    def __post_init__(self) -> None:
        speeds = tuple(float(v) for v in self.speeds)
        if len(speeds) < 2:
            raise BadInput("a schedule needs at least two speeds", key=("point",))
        if not all(np.isfinite(v) and v > 0 for v in speeds):
            raise BadInput(
                f"must be finite speeds > 0 m/s, got {list(speeds)}", key=("point", "speed")
            )
        if any(b <= a for a, b in itertools.pairwise(speeds)):
            raise BadInput(f"must increase strictly, got {list(speeds)}", key=("point", "speed"))
        if not (len(self.points) == len(self.certified) == len(self.decay) == len(speeds)):
            raise BadInput("one gain set, verdict and decay per speed", key=("point",))
        if len({p.n_states for p in self.points}) != 1:
            raise BadInput("every point must have the same n_states", key=("point",))
        object.__setattr__(self, "speeds", speeds)

    @property
    def n_states(self) -> int:
        """Number of states of the gains."""
        return self.points[0].n_states

    def covers(self, low: float, high: float) -> bool:
        """Whether the grid spans [low, high] m/s."""
        return self.speeds[0] <= low + 1e-9 and high <= self.speeds[-1] + 1e-9

    def point_at(self, speed: float) -> GainSet:
        """The gain set of the grid speed ``speed`` (ValueError if it is not on the grid)."""
        for v, p in zip(self.speeds, self.points, strict=True):
            if abs(v - speed) < 1e-9:
                return p
        raise BadInput(f"speed: {speed} m/s is not on the grid {list(self.speeds)}")

    def to_dict(self) -> dict[str, Any]:
        """The schedule as a TOML-ready dict (the file format of the module docstring)."""
        out: dict[str, Any] = {
            "name": self.name,
            "description": self.description,
            "n_states": self.n_states,
        }
        if self.vehicle:
            out["vehicle"] = self.vehicle
        if self.output_bounds is not None:
            out["output_bounds"] = [self.output_bounds.low, self.output_bounds.high]
        if self.input_bounds is not None:
            out["input_bounds"] = [self.input_bounds.low, self.input_bounds.high]
        pts = []
        for v, g, ok, dec in zip(self.speeds, self.points, self.certified, self.decay, strict=True):
            p: dict[str, Any] = {
                "speed": v,
                "K_lqr": [float(x) for x in g.K_lqr[0]],
                "K": [float(x) for x in g.K[0]],
                "L": [[float(x) for x in row] for row in g.L],
                "certified": bool(ok),
            }
            if dec is not None:
                p["decay"] = float(dec)
            pts.append(p)
        out["point"] = pts
        return out


def schedule_from_dict(data: dict[str, Any], source: str = "<dict>") -> GainSchedule:
    """Build a :class:`GainSchedule` from a parsed TOML document.

    Raises:
        BadInput: naming ``source`` (unless it names a file of its own) and the key.
    """
    try:
        return _from_dict(data, source)
    except BadInput as exc:
        raise exc.from_source(source) from None


def _from_dict(data: dict[str, Any], source: str) -> GainSchedule:
    unknown = sorted(set(data) - _TOP)
    if unknown:
        raise BadInput(
            f"unknown key; allowed keys are {', '.join(sorted(_TOP))}", key=(unknown[0],)
        )
    for key in ("n_states", "point"):
        if key not in data:
            raise BadInput("missing required key", key=(key,))
    raw = data["point"]
    if not isinstance(raw, list) or not all(isinstance(p, dict) for p in raw):
        raise BadInput("must be an array of tables [[point]]", key=("point",))
    speeds, points, certified, decay = [], [], [], []
    for i, p in enumerate(raw):
        here = f"point[{i}]"
        bad = sorted(set(p) - _POINT)
        if bad:
            raise BadInput(
                f"unknown key; allowed keys are {', '.join(sorted(_POINT))}", key=(here, bad[0])
            )
        for key in ("speed", "K_lqr", "K", "L"):
            if key not in p:
                raise BadInput("missing required key", key=(here, key))
        v = p["speed"]
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise BadInput(f"must be a number, got {v!r}", key=(here, "speed"))
        try:
            g = GainSet(data["n_states"], p["K_lqr"], p["K"], p["L"], name=f"{v:g} m/s")
        except BadInput as exc:
            raise exc.within(here) from None
        speeds.append(float(v))
        points.append(g)
        certified.append(bool(p.get("certified", False)))
        decay.append(float(p["decay"]) if "decay" in p else None)
    bounds = {}
    for key in ("output_bounds", "input_bounds"):
        if key in data:
            b = data[key]
            if not (isinstance(b, list) and len(b) == 2 and all(isinstance(x, int) for x in b)):
                raise BadInput(f"must be two integers [h1, h2], got {b!r}", key=(key,))
            try:
                bounds[key] = DelayBounds(b[0], b[1])
            except ValueError as exc:
                raise BadInput(str(exc), key=(key,)) from None
    return GainSchedule(
        name=str(data.get("name", Path(source).stem)),
        description=str(data.get("description", "")),
        speeds=tuple(speeds),
        points=tuple(points),
        certified=tuple(certified),
        decay=tuple(decay),
        vehicle=str(data.get("vehicle", "")),
        **bounds,
    )


def load_schedule(name_or_path: str | Path) -> GainSchedule:
    """A schedule by shipped name (``assets/schedules``) or TOML path; ValueError otherwise."""
    path = Path(name_or_path)
    if not (path.suffix == ".toml" or path.exists()):
        path = SCHEDULES_DIR / f"{name_or_path}.toml"
        if not path.exists():
            known = sorted(p.stem for p in SCHEDULES_DIR.glob("*.toml"))
            raise BadInput(
                f"{name_or_path}: no such file or shipped schedule; shipped schedules are "
                f"{', '.join(known) or '(none)'}"
            )
    if path.is_dir():
        raise BadInput(
            f"{path}: is a directory; allowed: a schedule TOML file (the format of "
            "assets/schedules/*.toml) or a shipped schedule's name"
        )
    return schedule_from_dict(read_toml(path), str(path))
