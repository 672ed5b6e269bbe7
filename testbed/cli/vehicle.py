"""``testbed vehicle``: the vehicle in real time, waiting for a cloud controller over UDP.

The plant, the actuator and the scenario's emulated delays, paced to the wall clock at the
control period (``--speedup S`` runs S times faster). It binds loopback unless told otherwise,
waits for a cloud (``testbed cloud``, or any program speaking docs/protocol.md), runs, and
writes a run directory like ``testbed run``'s plus transport.csv. Examples::

    testbed vehicle paper-sim --listen 127.0.0.1:47600
    testbed vehicle paper-sim --listen 127.0.0.1:47600 --speedup 4 --out runs/rt1
"""

from __future__ import annotations

__all__ = [
    "DEFAULT_LISTEN",
    "add_realtime_options",
    "print_realtime_summary",
    "realtime_config",
    "register",
    "run",
]

import argparse
import sys
from pathlib import Path

from testbed.errors import BadInput

DEFAULT_LISTEN = "127.0.0.1:47600"


def add_realtime_options(p: argparse.ArgumentParser) -> None:
    """The pacing and watchdog options shared by ``vehicle`` and ``run --transport udp``."""
    from testbed.sim.realtime import RealtimeConfig

    d = RealtimeConfig()
    p.add_argument(
        "--speedup", type=float, default=d.speedup, help="run S times faster than real time"
    )
    p.add_argument(
        "--budget",
        type=float,
        default=d.budget,
        help=f"fraction of a period the vehicle waits for its cycle's command (default {d.budget})",
    )
    p.add_argument(
        "--watchdog",
        type=int,
        default=d.watchdog_periods,
        metavar="N",
        help="periods without a valid command after which the link is lost "
        f"(default {d.watchdog_periods})",
    )
    p.add_argument(
        "--fallback-rate",
        type=float,
        default=d.fallback_rate,
        metavar="RAD_S",
        help="rate at which the steering returns to straight once the link is lost "
        f"(default {d.fallback_rate} rad/s)",
    )
    p.add_argument(
        "--give-up",
        type=int,
        default=d.give_up_periods,
        metavar="N",
        help=f"periods of lost link after which the run ends (default {d.give_up_periods})",
    )
    p.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        metavar="N",
        help="run the paced cycles under SCHED_FIFO at priority N (1..99; needs root or "
        "CAP_SYS_NICE); 0: the default scheduler (default)",
    )
    p.add_argument(
        "--connect-timeout",
        type=float,
        default=d.connect_timeout,
        metavar="S",
        help=f"how long to wait for the other side [s] (default {d.connect_timeout:g})",
    )


def realtime_config(args: argparse.Namespace):
    """The :class:`RealtimeConfig` of the parsed options."""
    from testbed.sim.realtime import RealtimeConfig

    return RealtimeConfig(
        speedup=args.speedup,
        budget=args.budget,
        watchdog_periods=args.watchdog,
        fallback_rate=args.fallback_rate,
        give_up_periods=args.give_up,
        connect_timeout=args.connect_timeout,
        rt_priority=args.rt_priority,
    )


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
    p.add_argument("--seed", "-s", type=int, default=None, help="seed (default: the scenario's)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="run directory")
    p.add_argument("--no-rerun", action="store_true", help="do not write recording.rrd")
    p.add_argument("--duration", type=float, default=None, help="override the duration [s]")
    p.add_argument(
        "--plant", choices=("linear", "mujoco"), default=None, help="override the plant kind"
    )
    add_realtime_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Serve one run; 0 when it completed (diverged or not), 1 when it failed."""
    from testbed.config import load_scenario
    from testbed.network.udp.endpoint import VehicleEndpoint, parse_address
    from testbed.sim.experiment import check_run_target
    from testbed.sim.realtime import check_realtime_scenario
    from testbed.sim.realtime_run import StopFlag, vehicle_to_directory

    config = realtime_config(args)
    host, port = parse_address(args.listen, "--listen")
    scenario = load_scenario(args.scenario)
    if args.duration is not None or args.plant is not None:
        scenario = scenario.with_overrides(duration=args.duration, plant_kind=args.plant)
    seed = scenario.seed if args.seed is None else args.seed
    if isinstance(seed, bool) or seed < 0:
        raise BadInput(f"--seed: must be an integer >= 0, got {seed}")
    check_realtime_scenario(scenario)
    if args.out is not None:
        check_run_target(args.out)
    flag = StopFlag()
    with flag.installed():
        endpoint = VehicleEndpoint(host, port)
        try:
            if not endpoint.loopback:
                print(
                    f"warning: listening on {host}, not loopback: any host that reaches it can "
                    "send datagrams (they are checked, not authenticated)",
                    file=sys.stderr,
                )
            plant = scenario.build_plant()
            print(f"listening on {endpoint.address[0]}:{endpoint.address[1]}", flush=True)
            result = vehicle_to_directory(
                scenario, seed, endpoint, config, args.out, not args.no_rerun, flag, plant
            )
        finally:
            endpoint.close()
    print_realtime_summary(result.metrics, result.out_dir, scenario.name, seed)
    return 1 if result.metrics["status"] == "failed" else 0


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
    print(f"wrote {out_dir} (transport.csv: per-step wall-clock delays)")
