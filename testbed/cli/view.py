"""``testbed view``: open a run or a sweep in the Rerun viewer, with its own blueprint.

Examples::

    testbed view runs/20260101-120000-paper-sim-proposed-s0      # a run: recording.rrd
    testbed view runs/20260101-120000-sweep-paper-sim            # a sweep: summary.rrd
    testbed view path/to/file.rrd
"""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["recording_of", "register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``view`` sub-command."""
    p = sub.add_parser(
        "view",
        help="open a run or a sweep in the Rerun viewer",
        description="Open a run directory (its recording.rrd), a sweep directory (its "
        "summary.rrd) or an .rrd file in the Rerun viewer; each file carries its own default "
        "blueprint.",
    )
    p.add_argument("target", metavar="DIR", type=Path, help="run or sweep directory, or .rrd")
    p.set_defaults(func=run)


def recording_of(target: Path) -> Path:
    """The recording a directory or file stands for.

    Raises:
        BadInput: naming the target when it holds no recording.
    """
    from testbed.errors import BadInput

    try:
        target.stat()
    except FileNotFoundError:
        pass  # said below
    except OSError as exc:
        raise BadInput(f"{target}: cannot be looked at ({exc.strerror or exc})") from None
    if target.is_file():
        if target.suffix != ".rrd":
            raise BadInput(f"{target}: not a Rerun recording (.rrd)")
        return target
    if not target.is_dir():
        raise BadInput(f"{target}: no such file or directory")
    for name in ("recording.rrd", "summary.rrd"):
        if (target / name).is_file():
            return target / name
    raise BadInput(
        f"{target}: holds neither recording.rrd (a run) nor summary.rrd (a sweep); runs "
        "written with --no-rerun have no recording"
    )


def run(args: argparse.Namespace) -> int:
    """Open the viewer; 0 when it started, 1 when it could not (the reason is printed)."""
    rrd = recording_of(args.target)  # before the viewer's modules load: a bad target fails fast
    from testbed.review.recording import spawn_viewer

    if spawn_viewer(rrd):
        print(f"opened the Rerun viewer on {rrd}")
        return 0
    print(f"recording: {rrd}\nopen it with: rerun {rrd}")
    return 1
