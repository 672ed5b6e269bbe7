"""``testbed cloud``: a controller of the testbed serving a vehicle over UDP.

Connects to a vehicle (``testbed vehicle``), answers every measurement with a command
(docs/protocol.md) and leaves when the vehicle says the run is over. Examples::

    testbed cloud paper-sim --controller proposed --connect 127.0.0.1:47600
    testbed cloud paper-sim -c mpc --connect 127.0.0.1:47600 --log runs/commands.csv
    TESTBED_UDP_KEY=... testbed cloud paper-sim --connect 10.0.0.2:47600
    testbed cloud paper-sim --connect 10.0.0.2:47600 --key-file link.key

With a key (``--key-file`` or ``TESTBED_UDP_KEY``) the link speaks protocol version 2, every
datagram authenticated; the vehicle must hold the same key.
"""

from __future__ import annotations

__all__ = ["register", "run"]

import argparse
import sys
from pathlib import Path

from testbed.cli import options
from testbed.errors import BadInput
from testbed.sim import build


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``cloud`` sub-command."""
    from testbed.cli import plain_help

    p = sub.add_parser(
        "cloud",
        help="a controller serving a vehicle over UDP",
        description=plain_help(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "scenario",
        metavar="SCENARIO",
        help="shipped scenario name or TOML path; - reads the TOML document from standard input",
    )
    options.add_controller(p)
    p.add_argument("--connect", required=True, metavar="HOST:PORT", help="the vehicle's address")
    options.add_connect_timeout(p)
    options.add_key(p)
    p.add_argument(
        "--log", type=Path, default=None, metavar="FILE", help="write the commands sent (CSV)"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Serve one run; 0 when the vehicle ended it, 1 otherwise."""
    import signal

    from testbed.errors import BadInput
    from testbed.network.udp import protocol as P
    from testbed.network.udp.endpoint import parse_address
    from testbed.network.udp.keys import load_key
    from testbed.outputs import check_out_file, write_text
    from testbed.sim.cloud import run_cloud

    address = parse_address(args.connect, "--connect")
    if address[1] == 0:
        raise BadInput(
            f"--connect {args.connect!r}: port 0 is no address to connect to; allowed: the "
            "vehicle's port, 1..65535"
        )
    if args.log is not None:
        check_out_file(args.log, "--log")
    key = load_key(args.key_file)
    scenario = _scenario(args.scenario)
    name = args.controller or scenario.controllers[0]
    stopped: list[int] = []
    # Ctrl-C and SIGTERM end the serving loop at its next look; the handlers before are put
    # back after it (a command run in-process leaves the process as it found it).
    old = {
        s: signal.signal(s, lambda signum, _f: stopped.append(signum))
        for s in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        result = run_cloud(
            scenario, name, address, args.connect_timeout, stop=lambda: bool(stopped), key=key
        )
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
    if args.log is not None:
        rows = "".join(f"{k},{u!r}\n" for k, u in sorted(result.commands.items()))
        write_text(args.log, "step,steer\n" + rows)
    ignored = ", ".join(f"{k} {v}" for k, v in sorted(result.ignored.items())) or "none"
    print(f"{name}: {len(result.commands)} commands sent to {args.connect}; ignored: {ignored}")
    if args.log is not None:
        print(f"wrote {args.log}")
    if result.error:
        print(f"testbed cloud: {result.reason}", file=sys.stderr)
        print(result.traceback.rstrip(), file=sys.stderr)
        return 1
    if not result.ended:
        reason = "interrupted" if stopped else result.reason
        print(f"testbed cloud: stopped before the vehicle ended the run: {reason}", file=sys.stderr)
        return 1
    end = result.end
    if end is not None and end.reason != 0:
        what = P.END_REASONS.get(end.reason, f"reason {end.reason}")
        why = f": {end.why}" if end.why else ""
        print(f"the vehicle ended the run early at step {end.steps} ({what}){why}")
    return 0


def _scenario(name: str):
    """The scenario by name or path; ``-``: a TOML document on standard input."""
    from testbed.config import load_scenario

    if name != "-":
        return build.check(load_scenario(name))
    import tomllib

    from testbed.config import scenario_from_dict

    try:
        data = tomllib.loads(sys.stdin.read())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise BadInput(f"<stdin>: not a TOML document ({exc})") from None
    return scenario_from_dict(data, "<stdin>", base=Path.cwd())
