"""``testbed scenario show|copy``: a shipped scenario's file, to read or to start one's own from.

Examples::

    testbed scenario show paper-sim                    # the file as shipped, with its comments
    testbed scenario show paper-sim --resolved         # every key, defaults included
    testbed scenario show paper-sim --resolved --set plant.speed=7
    testbed scenario copy cellular-trace my-trace.toml # relative references made absolute

A scenario file takes relative paths (delay traces, roads, vehicle, gain and schedule files,
controller files) from its own directory; ``copy`` rewrites each one that names a file to its
absolute path, so that the copy runs wherever it lands, and checks that the copy reads back as
the same scenario before it is written.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from testbed.cli import options, plain_help
from testbed.errors import BadInput

__all__ = ["register", "run_copy", "run_show"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``scenario`` sub-command and its ``show`` and ``copy`` actions."""
    p = sub.add_parser(
        "scenario",
        help="show or copy a shipped scenario's file",
        description="Print a shipped scenario's TOML file, or copy it to start a scenario of "
        "one's own (relative references rewritten so that the copy runs where it lands).",
        epilog=plain_help(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    actions = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    show = actions.add_parser(
        "show",
        help="print the scenario's TOML file",
        description="Print the scenario's file as shipped (comments included); with "
        "--resolved, the scenario as a run's scenario.toml records it: every key, defaults, "
        "vehicles and gains included, with the --set keys set.",
    )
    show.add_argument("name", metavar="NAME", help="shipped scenario name or TOML path")
    show.add_argument(
        "--resolved", action="store_true", help="print every key as read (defaults included)"
    )
    options.add_set(show)
    show.set_defaults(func=run_show)
    copy = actions.add_parser(
        "copy",
        help="copy the scenario's file, its relative references made absolute",
        description="Copy the scenario's TOML file to DEST (a file, or a directory to hold "
        "NAME.toml); each relative reference to a file (delay traces, roads, vehicle, gain and "
        "schedule files, controller files) is rewritten to its absolute path, so that the copy "
        "runs from any directory. An existing file is not replaced without --force.",
    )
    copy.add_argument("name", metavar="NAME", help="shipped scenario name or TOML path")
    copy.add_argument("dest", metavar="DEST", type=Path, help="a .toml file or a directory")
    copy.add_argument("--force", action="store_true", help="replace an existing DEST file")
    copy.set_defaults(func=run_copy)


def run_show(args: argparse.Namespace) -> int:
    """Print the file (or its resolved form); 0."""
    from testbed.config.io import load_scenario, resolve_scenario_path

    if args.settings and not args.resolved:
        raise BadInput(
            f"--set {args.settings[0]}: shows the scenario with keys set; add --resolved"
        )
    if args.resolved:
        print(load_scenario(args.name, args.settings).to_toml(), end="")
        return 0
    path = resolve_scenario_path(args.name)
    print(path.read_text(encoding="utf-8"), end="")
    return 0


def _destination(dest: Path, source: Path, force: bool) -> Path:
    """The file the copy is written to, checked before anything is written."""
    if dest.is_dir():
        dest = dest / source.name
    elif dest.suffix != ".toml":
        raise BadInput(
            f"{dest}: not a directory and not a .toml file; allowed: an existing directory or "
            "a path ending in .toml"
        )
    if dest.is_dir():
        raise BadInput(f"{dest}: is a directory; allowed: a .toml file or a directory to hold it")
    if dest.exists() and not force:
        raise BadInput(f"{dest}: exists; give another DEST or --force to replace it")
    if not dest.parent.is_dir():
        raise BadInput(f"{dest}: directory {dest.parent} does not exist; create it first")
    if dest.exists() and dest.resolve() == source.resolve():
        raise BadInput(f"{dest}: is the scenario file itself; give another DEST")
    return dest


def run_copy(args: argparse.Namespace) -> int:
    """Write the copy; 0."""
    import tomllib

    from testbed.config.io import resolve_scenario_path, scenario_from_dict
    from testbed.config.relocate import relocated_text
    from testbed.outputs import check_out_file, write_text

    source = resolve_scenario_path(args.name)
    dest = _destination(args.dest, source, args.force)
    check_out_file(dest, "DEST")
    text, changed = relocated_text(source)
    # The copy must be the same scenario where it lands: read both as each one's directory sees it.
    original = tomllib.loads(source.read_text(encoding="utf-8"))
    copied = tomllib.loads(text)
    name = {"name": original.get("name", source.stem)}
    a = scenario_from_dict({**original, **name}, str(source), base=source.resolve().parent)
    b = scenario_from_dict({**copied, **name}, str(dest), base=dest.resolve().parent)
    if a != b:
        raise RuntimeError(f"the copy of {source} would not read back as the same scenario")
    write_text(dest, text)
    print(f"wrote {dest}")
    for old, new in changed.items():
        print(f"  {old} -> {new}")
    if not changed:
        print("  (no relative references to rewrite)")
    print(f"run it with: testbed run {dest}")
    return 0
