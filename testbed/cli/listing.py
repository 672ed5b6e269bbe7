"""``testbed list``: shipped scenarios, controllers (with where each comes from), parameter sets.

``testbed list --keys`` prints every key of a scenario file instead: its value, default, unit,
allowed range and meaning, as declared on the schema's fields (the table of docs/keys.md).
"""

from __future__ import annotations

import argparse

from controllers.registry import CONTROLLER_NAMES, ENTRY_POINT_GROUP, registered_controllers
from testbed.tabular import text_table

__all__ = ["register", "run"]

_CONTROLLER_HELP = {
    "lqr": "LQR on the delayed measurement (Table 2 / 6 gain)",
    "mpc": "the paper's MPC on the delayed measurement (Table 3)",
    "mpc-delay-aware": "MPC started from the state predicted over the delays (extra baseline)",
    "gonzalez": "predictor-observer of Gonzalez 2019, handed the true input delays (oracle)",
    "proposed": "the paper's predictor-observer, knows only the delay bounds",
}


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``list`` sub-command."""
    p = sub.add_parser(
        "list",
        help="list shipped scenarios, controllers, parameter sets",
        description="List the shipped scenarios (plant, vehicle, speed, delays, controllers), "
        "the controllers, and the vehicle and gain sets; or, with --keys, every key of a "
        "scenario file.",
    )
    p.add_argument(
        "--keys",
        action="store_true",
        help="list every scenario key (value, default, unit, range, meaning; docs/keys.md) instead",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Print the lists (or the scenario keys)."""
    if getattr(args, "keys", False):
        from testbed.config.keys import keys_text

        print(keys_text())
        return 0
    from testbed.config import load_scenario, shipped_scenarios
    from testbed.params import GAINS_DIR, VEHICLES_DIR, load_gains, load_vehicle

    head = ("scenario", "plant", "vehicle", "speed", "path", "d_O [steps]", "d_I [steps]",
            "controllers")  # fmt: skip
    rows: list[tuple[str, ...]] = []
    for name in shipped_scenarios():
        s = load_scenario(name).summary()
        rows.append(
            (
                name,
                s["plant"],
                s["vehicle"],
                s["speed"],
                s["path"],
                s["d_O"],
                s["d_I"],
                s["controllers"],
            )
        )
    print("Scenarios (testbed/config/scenarios/):")
    print(text_table(rows, header=head))
    print()
    print("Controllers:")
    crows: list[tuple[str, ...]] = [
        (c, "built-in", _CONTROLLER_HELP.get(c, "")) for c in CONTROLLER_NAMES
    ]
    for r in registered_controllers():
        shadowed = " (hidden by the built-in of that name)" if r.name in CONTROLLER_NAMES else ""
        crows.append((r.name, r.distribution or "?", f"{r.value}{shadowed}"))
    print(text_table(crows, header=("controller", "from", "what")))
    print(
        f"Also: package.module:Class or path/to/file.py:Class; installed packages register "
        f"names under the entry-point group {ENTRY_POINT_GROUP} (docs/extending.md)."
    )
    print()
    from controllers.cacc import CACC_NAMES

    print("Platoon followers' controllers (platoon.controller, docs/platoon.md):")
    first = [(cls.__doc__ or "").strip().splitlines()[0] for cls in CACC_NAMES.values()]
    prow = [
        (name, "built-in", line.replace(" (the module docstring)", ""))
        for name, line in zip(CACC_NAMES, first, strict=True)
    ]
    print(text_table(prow, header=("controller", "from", "what")))
    print()
    _models()
    vrows: list[tuple[str, ...]] = []
    for p in sorted(VEHICLES_DIR.glob("*.toml")):
        v = load_vehicle(p)
        lat = v.lateral
        vrows.append((p.stem, f"{lat.m:g}", f"{lat.wheelbase:g}", f"{lat.v:g}", v.description))
    print("Vehicle sets (assets/vehicles/):")
    print(
        text_table(vrows, header=("vehicle set", "m [kg]", "l_f+l_r [m]", "v [m/s]", "description"))
    )
    print()
    grows: list[tuple[str, ...]] = []
    for p in sorted(GAINS_DIR.glob("*.toml")):
        g = load_gains(p)
        grows.append((p.stem, str(g.n_states), str(p.relative_to(GAINS_DIR.parent.parent))))
    print("Gain sets (assets/gains/):")
    print(text_table(grows, header=("gain set", "states", "file")))
    return 0


def _models() -> None:
    """The registries' members: built-in kinds and those installed packages register.

    The delay and loss models, the roads and the plants.
    """
    from testbed.network import spec  # noqa: F401  (every built-in kind registered)
    from testbed.network.delays import DELAYS
    from testbed.network.loss import LOSSES
    from testbed.plant.plants import PLANTS
    from testbed.plant.road import ROADS

    registries = (
        ("Delay models", "kind", DELAYS),
        ("Loss models", "kind", LOSSES),
        ("Roads", "[road] path", ROADS),
        ("Plants", "[plant] kind", PLANTS),
    )
    for title, where, registry in registries:
        rows: list[tuple[str, ...]] = []
        for kind in registry.builtins:
            doc = (registry.resolve(kind).__doc__ or "").strip().splitlines()
            rows.append((kind, "built-in", doc[0].replace("``", "") if doc else ""))
        for name, value in registry.registered().items():
            hidden = " (hidden by the built-in of that name)" if name in registry.builtins else ""
            rows.append((name, "entry point", f"{value}{hidden}"))
        word = registry.member_word
        forms = f"package.module:{word} or path/to/file.py:{word}"
        if registry is ROADS:
            forms = forms.replace(" or ", ", ") + ", a waypoint CSV (columns x, y) or segments"
        print(f"{title} ({where} = ...):")
        print(text_table(rows, header=("name" if registry is ROADS else "kind", "from", "what")))
        print(
            f"Also: {forms}; installed packages register names under the entry-point group "
            f"{registry.group} (docs/extending.md)."
        )
        print()
