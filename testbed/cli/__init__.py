"""The ``testbed`` command.

Each sub-command lives in its own module, which provides ``register(subparsers)``: it adds its
parser and sets ``func`` (called with the parsed arguments, returning an exit code). Modules are
imported only when their command runs, so ``testbed --help`` stays fast.

Exit codes: 0 done, 1 failure, 2 bad input (the message names the file, the key and what is
allowed). Bad input is :class:`testbed.errors.BadInput` (and a file the user named that does not
exist); anything else is a failure of the testbed: one line on the terminal, the traceback in a
log file under the command's output directory (``error.log``) or ``runs/errors/``.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
import time
import traceback
from importlib import metadata
from pathlib import Path
from typing import NoReturn

from testbed.errors import BadInput, Terminated

# (command, module, one-line help). The module's register() adds the full parser.
COMMANDS: tuple[tuple[str, str, str], ...] = (
    ("run", "testbed.cli.run", "one closed-loop run, headless"),
    ("sweep", "testbed.cli.sweep", "many runs in parallel (local processes or Dask)"),
    (
        "platoon-boundary",
        "testbed.cli.platoon_boundary",
        "a platoon's string stability: h vs delay",
    ),
    ("capacity", "testbed.cli.capacity", "how many vehicles a fleet's cell and server carry"),
    ("reproduce", "testbed.cli.reproduce", "re-run the paper's experiments"),
    ("list", "testbed.cli.listing", "list shipped scenarios, controllers, parameter sets"),
    ("scenario", "testbed.cli.scenario", "show or copy a shipped scenario's file"),
    ("view", "testbed.cli.view", "open a run or a sweep in the Rerun viewer"),
    ("check-controller", "testbed.cli.check_controller", "check a controller's contract"),
    ("bench", "testbed.cli.bench", "performance figures as a table"),
    ("identify", "testbed.cli.identify", "identify the linear model from the plant or a log"),
    ("certify", "testbed.cli.certify", "check Theorem 1 + Lemma 1 for a scenario's gains"),
    ("design", "testbed.cli.design", "synthesise gains by cone complementarity"),
    ("network", "testbed.cli.network", "statistics and model fits of delay traces"),
    ("vehicle", "testbed.cli.vehicle", "the vehicle in real time, serving a cloud over UDP"),
    ("cloud", "testbed.cli.cloud", "a controller serving a vehicle over UDP"),
)


def version() -> str:
    """The installed package's version."""
    try:
        return metadata.version("testbed")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


def plain_help(doc: str | None) -> str:
    """A module docstring as terminal help: reStructuredText roles and literals made plain."""
    text = re.sub(r":\w+:`~?([^`]+)`", r"\1", doc or "")
    text = text.replace("``", "`").replace("::\n", ":\n")
    return text.replace("\\\\\n", "\\\n")


class Parser(argparse.ArgumentParser):
    """An argument parser whose refusal is one line on stderr (exit code 2), not the usage text.

    Its sub-command parsers are of this class too (argparse makes them of the parent's class).
    """

    def error(self, message: str) -> NoReturn:
        """Print ``<prog>: error: <message>`` and where the help is; exit with code 2."""
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The argument parser; with ``only``, just that command's module is imported."""
    parser = Parser(
        prog="testbed",
        description="Cloud control of a connected vehicle under network delay: "
        "MuJoCo SUV plant, network emulator, delay-compensating controllers.",
    )
    parser.add_argument("--version", action="version", version=f"testbed {version()}")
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
    try:
        return _main(argv)
    except KeyboardInterrupt:  # before a command runs (while its modules are imported)
        print("testbed: interrupted", file=sys.stderr)
        return 130


def _main(argv: list[str] | None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    names = {c[0] for c in COMMANDS}
    only = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(only if only in names else None)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, or an option argparse refused (exit 2)
        return exc.code if isinstance(exc.code, int) else 2
    if not getattr(args, "func", None):
        parser.print_help()
        return 2 if argv else 0
    try:
        return int(args.func(args) or 0)
    except BadInput as exc:
        print(f"testbed {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError) as exc:
        # A file the user named (a path the commands open as given) that is not there.
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"testbed {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"testbed {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader of the output left (testbed list --keys | head)
        _quiet_stdout()
        return 141
    except Terminated:
        print(f"testbed {args.command}: terminated (SIGTERM)", file=sys.stderr)
        return 143
    except Exception as exc:  # a failure of the testbed itself: short message, traceback kept
        log = _error_log(args, exc)
        where = f" (traceback in {log})" if log else ""
        first = str(exc).splitlines()[0] if str(exc) else ""
        print(
            f"testbed {args.command}: failed: {type(exc).__name__}: {first}{where}", file=sys.stderr
        )
        return 1


def _quiet_stdout() -> None:
    """Point stdout at /dev/null, so that flushing it at exit does not fail on the closed pipe."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def _error_log(args: argparse.Namespace, exc: BaseException) -> Path | None:
    """Write the traceback of a failure to a log file; returns it (None if it cannot be written).

    The log goes into the command's output directory when it exists (``error.log``), else into
    ``runs/errors/<time>-<command>.log``.
    """
    from testbed.outputs import RUNS_DIR, unused_path, write_text

    text = "".join(traceback.format_exception(exc))
    text = f"testbed {' '.join(sys.argv[1:])}\n\n{text}"
    out = getattr(args, "out", None)
    candidates = []
    try:
        if out is not None and Path(out).is_dir():
            candidates.append(Path(out) / "error.log")
    except OSError:  # an --out that cannot be looked at: the log goes to runs/errors/
        pass
    stamp = time.strftime("%Y%m%d-%H%M%S")
    candidates.append(unused_path(RUNS_DIR / "errors" / f"{stamp}-{args.command}.log"))
    for path in candidates:
        try:
            return write_text(path, text)
        except OSError:
            continue
    return None


if __name__ == "__main__":
    sys.exit(main())
