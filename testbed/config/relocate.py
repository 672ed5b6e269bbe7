"""A scenario file moved elsewhere: its relative references rewritten so that it still runs.

A scenario file takes relative paths from its own directory: a delay trace
(``file = "../../assets/traces/cellular-synthetic.csv"``), a waypoint CSV (``road.path``), a
vehicle, gain or schedule TOML, a controller file (``ctl.py:Class``). A copy of the file in
another directory would look for them there. :func:`relocated_text` is the file's text with each
such path made absolute (comments and layout kept), checked to read back as the same scenario.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any

import tomli_w

from testbed.errors import BadInput

__all__ = ["relocated_text"]

# A value that names a file: a TOML set, a CSV (road, trace), a controller file (``f.py:Class``).
_FILE_RE = re.compile(r"^(?P<file>[^:]+\.(toml|csv|py))(?P<attr>:[A-Za-z_][\w.]*)?$")


def _absolute(value: str, base: Path) -> str:
    """``value`` with a relative file path in it made absolute from ``base`` (if it exists)."""
    m = _FILE_RE.match(value)
    if m is None or Path(m["file"]).expanduser().is_absolute():
        return value
    path = (base / Path(m["file"]).expanduser()).resolve()
    if not path.exists():
        return value  # not a file here either: the copy reports it as the original does
    return str(path) + (m["attr"] or "")


def _rewritten(value: Any, base: Path, changed: dict[str, str]) -> Any:
    if isinstance(value, str):
        new = _absolute(value, base)
        if new != value:
            changed[value] = new
        return new
    if isinstance(value, list):
        return [_rewritten(v, base, changed) for v in value]
    if isinstance(value, dict):
        return {k: _rewritten(v, base, changed) for k, v in value.items()}
    return value


def _quoted(text: str) -> str:
    """``text`` as a TOML basic string."""
    return tomli_w.dumps({"v": text}).split("=", 1)[1].strip()


def relocated_text(path: Path) -> tuple[str, dict[str, str]]:
    """The text of the scenario file ``path`` with its relative references made absolute.

    Returns:
        the text (comments kept where each reference is a plain string literal; otherwise the
        document rewritten whole) and the references changed (old → new).

    Raises:
        BadInput: the file cannot be read or is not TOML (naming it).
    """
    try:
        text = path.read_text(encoding="utf-8")
        doc = tomllib.loads(text)
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise BadInput(f"cannot read as a TOML scenario file: {exc}", source=str(path)) from None
    changed: dict[str, str] = {}
    moved = _rewritten(doc, path.resolve().parent, changed)
    out = text
    for old, new in changed.items():
        for quote in ('"', "'"):
            out = out.replace(f"{quote}{old}{quote}", _quoted(new))
    try:
        same = tomllib.loads(out) == moved
    except tomllib.TOMLDecodeError:
        same = False
    if not same:  # a reference written another way (escapes, multi-line strings): dump it whole
        out = f"# {path.name}, its relative references made absolute\n" + tomli_w.dumps(moved)
    return out, changed
