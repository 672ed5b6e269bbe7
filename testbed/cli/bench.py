"""``testbed bench``: performance figures as a table, measured in one run on this machine."""

from __future__ import annotations

import argparse
import importlib
import json
import platform
import sys
from pathlib import Path

from testbed.bench.core import BenchRow
from testbed.errors import BadInput
from testbed.outputs import check_out_file, write_text
from testbed.tabular import text_table

__all__ = ["register", "run"]

# (topic, module): each module exposes rows(quick: bool) -> list[BenchRow].
TOPICS = (
    ("loop", "testbed.bench.loop"),
    ("controllers", "testbed.bench.controllers"),
    ("references", "testbed.bench.references"),
    ("plant", "testbed.bench.plant"),
    ("stability", "testbed.bench.stability"),
    ("recording", "testbed.bench.recording"),
    ("video", "testbed.bench.video"),
    ("sweep", "testbed.bench.sweep"),
    ("network", "testbed.bench.network"),
    ("fleet", "testbed.bench.fleet"),
    ("realtime", "testbed.bench.realtime"),
    ("speed", "testbed.bench.speed"),
    ("startup", "testbed.bench.startup"),
    ("platoon", "testbed.bench.platoon"),
)


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``bench`` sub-command."""
    p = sub.add_parser(
        "bench",
        help="performance figures as a table",
        description="Measure the testbed's performance figures (ratios and medians measured in "
        "one run on this machine) and print them as a table. The 'ok' column says which goals "
        "were met; the exit code is 0 either way (timings depend on the machine's load).",
    )
    p.add_argument(
        "--only",
        default="",
        help=f"comma-separated topics to run (default all: {', '.join(t for t, _ in TOPICS)})",
    )
    p.add_argument("--quick", action="store_true", help="fewer repetitions (rougher figures)")
    p.add_argument("--json", type=Path, help="also write the rows to this JSON file")
    p.set_defaults(func=run)


def _format(rows: list[BenchRow]) -> str:
    body = []
    for r in rows:
        ok = "" if r.ok is None else ("yes" if r.ok else "NO")
        body.append((r.name, f"{r.value:.4g} {r.unit}", r.target, ok, r.how))
    return text_table(body, header=("figure", "value", "target", "ok", "how"))


def run(args: argparse.Namespace) -> int:
    """Run the selected benchmarks and print the table."""
    known = dict(TOPICS)
    wanted = [t.strip() for t in args.only.split(",") if t.strip()] or list(known)
    bad = [t for t in wanted if t not in known]
    if bad:
        raise BadInput(f"--only: unknown topic {bad[0]!r}; allowed: {', '.join(known)}")
    if args.json:
        check_out_file(args.json, "--json")
    rows: list[BenchRow] = []
    print(f"testbed bench on {platform.processor() or platform.machine()}, "
          f"python {platform.python_version()}", file=sys.stderr)  # fmt: skip
    for topic in wanted:
        try:
            module = importlib.import_module(known[topic])
        except ModuleNotFoundError:
            print(f"  {topic}: not available", file=sys.stderr)
            continue
        print(f"  measuring {topic} ...", file=sys.stderr, flush=True)
        rows.extend(module.rows(quick=args.quick))
    print(_format(rows))
    if args.json:
        write_text(args.json, json.dumps([r.__dict__ for r in rows], indent=2))
        print(f"wrote {args.json}")
    return 0
