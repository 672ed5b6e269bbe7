"""``testbed vehicle``: the vehicle in real time, waiting for a cloud controller over UDP.

The plant, the actuator and the scenario's emulated delays, paced to the wall clock at the
control period (``--speedup S`` runs S times faster). It binds loopback unless told otherwise,
waits for a cloud (``testbed cloud``, or any program speaking docs/protocol.md), runs, and
writes a run directory like ``testbed run``'s plus transport.csv. With a key (``--key-file`` or
TESTBED_UDP_KEY) only a cloud holding the same key is served (protocol version 2); without one
the link is unauthenticated (version 1), loopback only unless ``--insecure``. Examples::

    testbed vehicle paper-sim --listen 127.0.0.1:47600
    testbed vehicle paper-sim --listen 127.0.0.1:47600 --speedup 4 --out runs/rt1
    testbed vehicle paper-sim --listen 10.0.0.2:47600 --key-file link.key
"""

from __future__ import annotations

__all__ = ["DEFAULT_LISTEN", "print_realtime_summary", "register", "run"]

import argparse
import sys
from pathlib import Path

from testbed.cli import options
from testbed.sim import build

DEFAULT_LISTEN = "127.0.0.1:47600"


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``vehicle`` sub-command."""
    from testbed.cli import plain_help

    p = sub.add_parser(
        "vehicle",
        help="the vehicle in real time, serving a cloud controller over UDP",
        description=plain_help(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("scenario", metavar="SCENARIO", help="shipped scenario name or TOML path")
    p.add_argument(
        "--listen",
        default=DEFAULT_LISTEN,
        metavar="HOST:PORT",
        help=f"address to bind (default {DEFAULT_LISTEN}; port 0 picks a free one)",
    )
    options.add_key(p)
    p.add_argument(
        "--insecure",
        action="store_true",
        help="listen beyond loopback without a key (protocol version 1: anyone who reaches the "
        "port can steer the car); recorded in the run's metrics",
    )
    options.add_seed(p)
    options.add_out(p, "default: runs/<time>-<scenario>-<controller>-s<seed>")
    options.add_recording(p, default="all")
    options.add_duration(p)
    options.add_plant(p)
    options.add_realtime(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Serve one run; 0 when it ran to its end (diverged, late or not), 1 when it failed."""
    from testbed.config import load_scenario
    from testbed.network.udp.endpoint import VehicleEndpoint, parse_address
    from testbed.network.udp.keys import load_key
    from testbed.sim.experiment import check_run_target
    from testbed.sim.realtime import check_realtime_scenario
    from testbed.sim.realtime_run import StopFlag, vehicle_to_directory

    config = options.realtime_config(args)
    host, port = parse_address(args.listen, "--listen")
    key = load_key(args.key_file)
    scenario = build.check(load_scenario(args.scenario))
    if args.duration is not None or args.plant is not None:
        scenario = scenario.with_overrides(duration=args.duration, plant_kind=args.plant)
    seed = scenario.seed if args.seed is None else args.seed
    check_realtime_scenario(scenario)
    if args.out is not None:
        check_run_target(args.out)
    flag = StopFlag()
    with flag.installed():
        endpoint = VehicleEndpoint(host, port, key, insecure=args.insecure)
        try:
            if endpoint.insecure:
                print(
                    f"warning: listening on {host} without a key (--insecure): any host that "
                    "reaches it can steer the car (datagrams are checked, not authenticated)",
                    file=sys.stderr,
                )
            plant = build.plant(scenario)
            print(f"listening on {endpoint.address[0]}:{endpoint.address[1]}", flush=True)
            result = vehicle_to_directory(
                scenario, seed, endpoint, config, args.out, args.rerun != "none", flag, plant
            )
        finally:
            endpoint.close()
    print_realtime_summary(result.metrics, result.out_dir, scenario.name, seed)
    return 1 if result.metrics["status"] in ("failed", "error") else 0


def print_realtime_summary(metrics: dict, out_dir: Path, scenario: str, seed: int) -> None:
    """The metrics table, the transport's figures and where the run directory is."""
    from testbed.cli.run import format_metrics

    m = metrics
    print(f"{scenario} / {m['controller']} / seed {seed} over UDP, speedup {m['speedup']:g}")
    print(format_metrics(m))

    def f(key: str) -> str:
        v = m.get(key)
        return "-" if v is None else f"{v:.3f}"

    print(
        f"uplink one-way    median {f('udp_up_ms_median')} ms, p99 {f('udp_up_ms_p99')} ms, "
        f"jitter {f('udp_up_jitter_ms')} ms"
    )
    print(
        f"downlink one-way  median {f('udp_down_ms_median')} ms, p99 {f('udp_down_ms_p99')} ms, "
        f"jitter {f('udp_down_jitter_ms')} ms"
    )
    print(
        f"round trip        median {f('udp_rtt_ms_median')} ms (cloud {f('udp_cloud_ms_median')}"
        f" ms); pacing late p99 {f('pacing_late_ms_p99')} ms; commands late "
        f"{m['commands_missed_cycle']}, never {m['commands_never']}; rejected "
        f"{m['rejected_total']}"
    )
    if m.get("stop_reason"):
        print(f"stopped: {m['stop_reason']}")
    if m.get("status") == "late":
        print(
            f"warning: {m['ticks_late']} ticks started more than {m['ticks_late_limit_ms']:.3g} ms "
            "late (status 'late'): the vehicle did not keep its clock",
            file=sys.stderr,
        )
    if m.get("error"):
        print(f"error: {m['error']}", file=sys.stderr)
    print(f"wrote {out_dir} (transport.csv: per-step wall-clock delays)")
    if (out_dir / "recording.rrd").is_file():
        print(f"open the recording with: testbed view {out_dir}")
