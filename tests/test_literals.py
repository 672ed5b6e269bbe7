"""Each ``Literal``'s allowed values are written once in the source: the type is the one list.

Where a tuple of the values is needed (argparse ``choices``, a listing) it is
``typing.get_args`` of the type; a message names them from it too. The test reads the source
(ast) of the packages: every ``Literal[...]`` of two or more strings, and every tuple, list or
set display, every ``a | b`` or ``a, b`` list in a string, that holds the same strings again.
"""

from __future__ import annotations

import ast
import functools
import itertools
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("testbed", "controllers")
# Lists repeated in modules another change rewrites; each entry must still be found, so that it
# is dropped from here once it is gone (none left: the network's grammar takes its lists from
# the types and the registries).
PENDING: set[tuple[str, tuple[str, ...]]] = set()


def _is_literal(node: ast.expr) -> bool:
    return (isinstance(node, ast.Name) and node.id == "Literal") or (
        isinstance(node, ast.Attribute) and node.attr == "Literal"
    )


def _strings(node: ast.expr) -> tuple[str, ...] | None:
    """The strings of a tuple/list/set display of string constants only (None otherwise)."""
    if not isinstance(node, ast.Tuple | ast.List | ast.Set):
        return None
    if not node.elts or not all(
        isinstance(e, ast.Constant) and isinstance(e.value, str) for e in node.elts
    ):
        return None
    return tuple(e.value for e in node.elts)  # type: ignore[attr-defined]


def _docstrings(tree: ast.Module) -> set[int]:
    """ids of the docstring constants (they describe the values; they are no second list)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                out.add(id(body[0].value))
    return out


def scan(root: Path = ROOT) -> tuple[dict[frozenset[str], list[str]], list[tuple[str, ...]]]:
    """(values → where each ``Literal`` of them is, [(file, line, values, what) of repeats])."""
    literals: dict[frozenset[str], list[str]] = {}
    displays: list[tuple[str, int, frozenset[str], str]] = []
    texts: list[tuple[str, int, str]] = []
    for package in PACKAGES:
        for file in sorted((root / package).rglob("*.py")):
            rel = file.relative_to(root).as_posix()
            tree = ast.parse(file.read_text(), rel)
            inside: set[int] = set()
            docs = _docstrings(tree)
            for node in ast.walk(tree):
                if isinstance(node, ast.Subscript) and _is_literal(node.value):
                    args = node.slice.elts if isinstance(node.slice, ast.Tuple) else [node.slice]
                    values = [a.value for a in args if isinstance(a, ast.Constant)]
                    inside.add(id(node.slice))
                    if len(values) >= 2 and all(isinstance(v, str) for v in values):
                        literals.setdefault(frozenset(values), []).append(f"{rel}:{node.lineno}")
            for node in ast.walk(tree):
                found = _strings(node) if id(node) not in inside else None
                if found is not None and len(set(found)) >= 2:
                    displays.append((rel, node.lineno, frozenset(found), "a literal list"))
                if (
                    isinstance(node, ast.Constant)
                    and isinstance(node.value, str)
                    and id(node) not in docs
                ):
                    texts.append((rel, node.lineno, node.value))
    repeats = []
    for values, places in literals.items():
        if len(places) > 1:
            repeats.append(("Literal", *places, ", ".join(sorted(values))))
    for rel, line, values, what in displays:
        if values in literals:
            repeats.append((rel, str(line), what, ", ".join(sorted(values))))
    patterns = {values: _list_pattern(values) for values in literals if len(values) <= 5}
    for rel, line, text in texts:
        for values, pattern in patterns.items():
            if all(v in text for v in values) and pattern.search(text):
                repeats.append((rel, str(line), "a list in a string", ", ".join(sorted(values))))
    return literals, repeats


@functools.cache
def _list_pattern(values: frozenset[str]) -> re.Pattern[str]:
    """Matches ``values`` listed one after another in any order (``a, b``, ``a | b``, …)."""
    sep = r"\s*(?:,|\||/|or|and|,\s*or)\s*"
    orders = []
    for order in itertools.permutations(sorted(values)):
        orders.append(sep.join(rf"['\"`]*{re.escape(v)}['\"`]*" for v in order))
    return re.compile(rf"(?<![\w-])(?:{'|'.join(orders)})(?![\w-])")


@functools.cache
def _scan_root() -> tuple[dict[frozenset[str], list[str]], list[tuple[str, ...]]]:
    return scan(ROOT)


def _pending(repeat: tuple[str, ...]) -> bool:
    return any(repeat[0] == f and repeat[-1] == ", ".join(sorted(v)) for f, v in PENDING)


def test_each_literal_list_is_written_once():
    literals, repeats = _scan_root()
    assert literals, "no Literal found: the scan reads nothing"
    bad = [r for r in repeats if not _pending(r)]
    assert not bad, "allowed values written again; use typing.get_args of the Literal:\n" + (
        "\n".join(" ".join(r) for r in bad)
    )


def test_the_pending_repeats_are_still_there():
    _, repeats = _scan_root()
    for file, values in PENDING:
        assert any(r[0] == file and r[-1] == ", ".join(sorted(values)) for r in repeats), (
            f"{file} no longer repeats {values}: drop it from PENDING"
        )


def test_the_scan_finds_a_repeated_list(tmp_path):
    pkg = tmp_path / "testbed"
    pkg.mkdir()
    (tmp_path / "controllers").mkdir()
    (pkg / "m.py").write_text(
        'from typing import Literal\nMode = Literal["fast", "slow"]\n'
        'MODES = ("slow", "fast")\n'
        'def f(m):\n    """fast | slow (a docstring may say them)."""\n'
        '    if m not in {"fast", "slow"}:\n'
        '        raise ValueError("mode: must be fast or slow")\n'
        'Other = Literal["fast", "slow"]\n'
    )
    _, repeats = scan(tmp_path)
    kinds = sorted(r[2] if r[0] != "Literal" else "Literal" for r in repeats)
    assert kinds == ["Literal", "a list in a string", "a literal list", "a literal list"], repeats
