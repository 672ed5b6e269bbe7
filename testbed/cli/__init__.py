"""The ``testbed`` command.

Each sub-command lives in its own module, which provides ``register(subparsers)``: it adds its
parser and sets ``func`` (called with the parsed arguments, returning an exit code). Modules are
imported only when their command runs, so ``testbed --help`` stays fast.

Exit codes: 0 done, 1 failure, 2 bad input (the message names the file, the key and what is
allowed).
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys

# (command, module, one-line help). The module's register() adds the full parser.
COMMANDS: tuple[tuple[str, str, str], ...] = (
    ("run", "testbed.cli.run", "one closed-loop run, headless"),
    ("sweep", "testbed.cli.sweep", "many runs in parallel (local processes or Dask)"),
    ("reproduce", "testbed.cli.reproduce", "re-run the paper's experiments"),
    ("list", "testbed.cli.listing", "list shipped scenarios, controllers, parameter sets"),
    ("bench", "testbed.cli.bench", "performance figures as a table"),
    ("identify", "testbed.cli.identify", "identify the linear model from the plant or a log"),
    ("certify", "testbed.cli.certify", "check Theorem 1 + Lemma 1 for a scenario's gains"),
    ("design", "testbed.cli.design", "synthesise gains by cone complementarity"),
    ("vehicle", "testbed.cli.vehicle", "the vehicle in real time, serving a cloud over UDP"),
    ("cloud", "testbed.cli.cloud", "a controller serving a vehicle over UDP"),
)


class UsageError(ValueError):
    """Bad input: reported with exit code 2."""


def plain_help(doc: str | None) -> str:
    """A module docstring as terminal help: reStructuredText roles and literals made plain."""
    text = re.sub(r":\w+:`~?([^`]+)`", r"\1", doc or "")
    text = text.replace("``", "`").replace("::\n", ":\n")
    return text.replace("\\\\\n", "\\\n")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The argument parser; with ``only``, just that command's module is imported."""
    parser = argparse.ArgumentParser(
        prog="testbed",
        description="Cloud control of a connected vehicle under network delay: "
        "MuJoCo SUV plant, network emulator, delay-compensating controllers.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module, help_text in COMMANDS:
        if only is None or only == name:
            try:
                mod = importlib.import_module(module)
            except ModuleNotFoundError as exc:
                if exc.name != module:
                    raise
                continue
            mod.register(sub)
        else:
            sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``testbed`` console script; returns the exit code."""
    argv = sys.argv[1:] if argv is None else argv
    names = {c[0] for c in COMMANDS}
    only = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(only if only in names else None)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2 if argv else 0
    try:
        return int(args.func(args) or 0)
    except (UsageError, ValueError, FileNotFoundError) as exc:
        print(f"testbed {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
