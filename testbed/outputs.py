"""Where results go: the runs directory, new output directories, atomic writes.

Every command writes its results under :data:`RUNS_DIR` (``./runs``) unless told ``--out``; a
default directory is named by time and what runs in it and never collides with an existing one
(:func:`default_dir`). An ``--out`` is checked before any work starts (:func:`check_out_dir`),
so a path that cannot be written fails in milliseconds with exit code 2, not after the whole
computation. Files and directories are written under a temporary name beside their target and
renamed at the end (:func:`write_text`, :func:`write_file`, :func:`write_files`,
:func:`atomic_dir`): a reader sees the old version or the new, never half of one.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Literal, get_args

from testbed.errors import BadInput

__all__ = [
    "FIGURE_FORMATS",
    "FILE_MODE",
    "RUNS_DIR",
    "TMP_MARK",
    "FigureFormat",
    "atomic_dir",
    "check_default_dir",
    "check_out_dir",
    "check_out_file",
    "default_dir",
    "removed_if_left_empty",
    "unused_path",
    "write_file",
    "write_files",
    "write_text",
]

RUNS_DIR = Path("runs")  # relative to where the command runs
# The formats every command that draws writes its figures in (``--format``): png at the
# command's dpi, or vector pdf / svg.
FigureFormat = Literal["png", "pdf", "svg"]
FIGURE_FORMATS: tuple[FigureFormat, ...] = get_args(FigureFormat)
FILE_MODE = 0o644  # what open() gives under the usual umask; mkstemp's default is 0o600
TMP_MARK = ".tmp-"  # in the name of a directory being written: ``.<name>.tmp-<pid>``


def unused_path(path: Path) -> Path:
    """``path``, or ``path-2``, ``path-3``, … whichever does not exist yet."""
    candidate, n = path, 1
    while candidate.exists():
        n += 1
        candidate = path.with_name(f"{path.name}-{n}")
    return candidate


def default_dir(kind: str, label: str) -> Path:
    """A new directory name under ``runs/``: ``<YYYYmmdd-HHMMSS>-<kind>-<label>``.

    Two calls within the same second get distinct names (``-2``, ``-3``, …). The label is cut
    to 80 characters so that the name stays a valid file name.
    """
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return check_default_dir(unused_path(RUNS_DIR / f"{stamp}-{kind}-{label[:80]}"))


def check_default_dir(path: Path) -> Path:
    """Check, before any work, that a default output directory (no ``--out``) can be made.

    Raises:
        BadInput: naming it as the default and saying that ``--out`` chooses another.
    """
    try:
        _check_creatable(path, "the default output directory")
    except BadInput as exc:
        raise BadInput(f"{exc}, or one given with --out DIR") from None
    return path


def _exists(path: Path, flag: str) -> bool:
    """Whether ``path`` exists; BadInput when it cannot be looked at (a parent not searchable)."""
    try:
        return path.exists()
    except OSError as exc:
        raise BadInput(
            f"{flag} {path}: cannot be looked at ({exc.strerror or exc}); allowed: a path in a "
            "directory you can write"
        ) from None


def _nearest_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _probe(directory: Path, path: Path, flag: str) -> None:
    """Something can be created in ``directory``: a probe directory made and removed at once.

    ``os.access`` alone is not enough: root passes it everywhere, a read-only file system and
    ``/proc`` or ``/sys`` refuse what it allows.
    """
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".testbed-probe-", dir=directory))
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        raise BadInput(
            f"{flag} {path}: nothing can be created in {directory} ({why}); allowed: a path in a "
            "writable directory"
        ) from None


def _check_creatable(path: Path, flag: str) -> None:
    """``path`` can be created: its nearest existing ancestor is a writable directory."""
    for part in (path.name, *(p.name for p in path.parents)):
        if len(part.encode()) > 255:
            raise BadInput(f"{flag} {path}: a path component is longer than 255 bytes")
    anc = _nearest_existing(path)
    if not anc.is_dir():
        raise BadInput(
            f"{flag} {path}: {anc} is a file, not a directory; allowed: a directory path"
        )
    if not os.access(anc, os.W_OK | os.X_OK):
        raise BadInput(f"{flag} {path}: {anc} is not writable")
    _probe(anc, path, flag)


def check_out_dir(
    path: str | os.PathLike[str],
    flag: str = "--out",
    accept: Callable[[Path], bool] | None = None,
    kind: str = "output",
) -> Path:
    """Check, before any work, that ``path`` can be the output directory; returns it.

    Args:
        path: the directory asked for.
        flag: the option it came from, for the message.
        accept: for an existing non-empty directory, whether it may be written into (e.g. a
            previous run's or sweep's); None accepts only an empty or missing directory.
        kind: what ``accept`` accepts, for the message (``run``, ``sweep``).

    Raises:
        BadInput: the path is a file, lies under a file, is not writable, has a component longer
            than a file name may be, or is a non-empty directory that ``accept`` refuses.
    """
    p = Path(path)
    if _exists(p, flag):
        if not p.is_dir():
            raise BadInput(f"{flag} {p}: exists and is not a directory; allowed: a directory")
        if not os.access(p, os.W_OK | os.X_OK):
            raise BadInput(f"{flag} {p}: directory is not writable")
        _probe(p, p, flag)
        if any(p.iterdir()) and not (accept is not None and accept(p)):
            raise BadInput(
                f"{flag} {p}: a non-empty directory that is not a {kind} directory; "
                f"allowed: a new or empty directory, or a previous {kind}'s"
            )
        return p
    _check_creatable(p, flag)
    return p


def check_out_file(path: str | os.PathLike[str], flag: str) -> Path:
    """Check, before any work, that the file ``path`` can be written; returns it.

    Raises:
        BadInput: the path is a directory, lies under a file or is not writable.
    """
    p = Path(path)
    exists = _exists(p, flag)
    if p.is_dir():
        raise BadInput(f"{flag} {p}: is a directory; allowed: a file path")
    if exists:
        if not os.access(p, os.W_OK):
            raise BadInput(f"{flag} {p}: file is not writable")
        _probe(p.absolute().parent, p, flag)  # the new version is renamed into place there
        return p
    _check_creatable(p, flag)
    return p


def write_files(
    writes: Mapping[str | os.PathLike[str], Callable[[Path], object]],
) -> list[Path]:
    """Write files atomically and together: each ``write(tmp)`` fills a temporary file.

    The temporary files are beside their targets (same file system), with :data:`FILE_MODE`
    and the target's suffix (for writers that infer the format from it). They are renamed to
    their targets once every one is written; if a ``write`` raises, none is renamed and all are
    removed. Returns the targets, in order.
    """
    done: list[tuple[Path, Path]] = []  # (temporary file, target)
    try:
        for target, write in writes.items():
            path = Path(target)
            path.parent.mkdir(parents=True, exist_ok=True)
            prefix = f".{path.name}-"
            fd, name = tempfile.mkstemp(prefix=prefix, suffix=path.suffix, dir=path.parent)
            os.close(fd)
            tmp = Path(name)
            done.append((tmp, path))
            os.chmod(tmp, FILE_MODE)
            write(tmp)
        for tmp, path in done:
            os.replace(tmp, path)
    finally:
        for tmp, _ in done:
            tmp.unlink(missing_ok=True)
    return [path for _, path in done]


def write_file(path: str | os.PathLike[str], write: Callable[[Path], object]) -> Path:
    """Write one file atomically: ``write(tmp)`` fills a temporary file, renamed to ``path``.

    See :func:`write_files`.
    """
    return write_files({path: write})[0]


def write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write a text file atomically."""
    return write_file(path, lambda tmp: tmp.write_text(text))


@contextmanager
def atomic_dir(target: str | os.PathLike[str]) -> Iterator[Path]:
    """A directory written whole: yields ``.<name>.tmp-<pid>`` beside ``target``, renamed to it.

    An existing ``target`` (a previous run's, or empty) is replaced at the end. If the block
    raises, the temporary directory is removed and ``target`` is left as it was. A process killed
    inside the block leaves the temporary directory, whose name (:data:`TMP_MARK`) lets a
    resumed sweep recognise and remove it.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.parent / f".{target.name}{TMP_MARK}{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        yield tmp
        if target.exists():
            old = target.parent / f".{target.name}.old-{os.getpid()}"
            target.rename(old)
            tmp.rename(target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


@contextmanager
def removed_if_left_empty(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yields ``path``; if the block raises, removes the directories it created and left empty.

    For commands that fill a directory over a long time (a sweep, resumable): work that fails
    before it wrote anything leaves no empty directory behind, neither ``path`` nor the parents
    made for it (``runs/``). A directory that existed before, or holds anything, is kept.
    """
    path = Path(path).absolute()
    anc = _nearest_existing(path)
    try:
        yield path
    except BaseException:
        p = path
        while p != anc and p.is_dir() and not any(p.iterdir()):
            p.rmdir()
            p = p.parent
        raise
