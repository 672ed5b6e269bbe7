"""The options several commands share, defined once: the same name, meaning and bounds everywhere.

``--set KEY=VALUE`` sets a scenario key in every command that reads a scenario (``run``,
``sweep``, ``certify``, ``design``, ``check-controller``).
``--out``, ``--workers``, ``--scheduler``, ``--duration``, ``--seed``, ``--seeds``,
``--no-progress`` and the recording options (``--rerun``, ``--no-rerun``) behave the same in
``run``, ``sweep`` and ``reproduce``; ``--controller``, ``--plant`` and the real-time options
(``--speedup``, ``--watchdog``, ``--connect-timeout``, …) the same in ``run --transport udp``,
``vehicle`` and ``cloud``. Their numbers are bounded by the ranges the same keys declare in
the schema (:func:`testbed.tables.key_info` of ``duration``, ``seed``, ``seeds``), so a
value the file would refuse is refused on the command line too, at parse time, with exit code 2.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable
from pathlib import Path

from controllers.registry import CONTROLLER_NAMES
from testbed.config.schema import PLANT_KINDS, Scenario
from testbed.outputs import FIGURE_FORMATS
from testbed.tables import Interval, key_info

__all__ = [
    "CONNECT_TIMEOUT_MAX",
    "RECORDING_CHOICES",
    "WORKERS_MAX",
    "add_connect_timeout",
    "add_controller",
    "add_duration",
    "add_format",
    "add_key",
    "add_no_progress",
    "add_out",
    "add_plant",
    "add_realtime",
    "add_recording",
    "add_scheduler",
    "add_seed",
    "add_seeds",
    "add_set",
    "add_workers",
    "controller_list",
    "float_in",
    "int_in",
    "realtime_config",
    "realtime_given",
    "recording",
    "scheduler_address",
    "worker_count",
]

WORKERS_MAX = 1024  # local worker processes
CONNECT_TIMEOUT_MAX = 86400.0  # [s]: a day
RECORDING_CHOICES = ("all", "first", "none")


def int_in(low: int, high: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer in [low, high] (no upper bound when ``high`` is None)."""
    allowed = f">= {low}" if high is None else f"in [{low}, {high}]"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"must be an integer {allowed}, got {text!r}"
            ) from None
        if value < low or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"must be an integer {allowed}, got {text}")
        return value

    return parse


def float_in(low: float, high: float, low_open: bool = True) -> Callable[[str], float]:
    """An argparse type: a finite number in (low, high] (or [low, high] with ``low_open`` False)."""
    allowed = f"{'(' if low_open else '['}{low:g}, {high:g}]"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"must be a number in {allowed}, got {text!r}"
            ) from None
        below = value <= low if low_open else value < low
        if not math.isfinite(value) or below or value > high:
            raise argparse.ArgumentTypeError(f"must be a number in {allowed}, got {text}")
        return value

    return parse


def _scenario_range(name: str) -> Interval:
    """The range the scenario key ``name`` declares (what a file may hold)."""
    declared = key_info(Scenario, name).range
    assert declared is not None, name
    return declared


def controller_list(text: str) -> list[str]:
    """An argparse type: comma-separated controller names or references, at least one.

    Each is resolved later (controllers.registry), where a bad one is bad input naming it.
    """
    names = [c.strip() for c in text.split(",") if c.strip()]
    if not names:
        raise argparse.ArgumentTypeError(
            f"name at least one controller; allowed: {', '.join(CONTROLLER_NAMES)} or a "
            "reference (package.module:Class, path/to/file.py:Class, a registered name)"
        )
    return list(dict.fromkeys(names))


def add_set(parser: argparse.ArgumentParser) -> None:
    """``--set KEY=VALUE`` (repeatable): a scenario key set from the command line.

    Kept as text here; :func:`testbed.config.load_scenario` reads it, so a bad key or value is
    bad input naming ``--set`` and the key.
    """
    parser.add_argument(
        "--set",
        dest="settings",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="set a key of the scenario file (repeatable), e.g. plant.speed=7 or "
        "controller.output_bounds=[4,8]; VALUE is a TOML literal, a bare word a string; any key "
        "of the schema, also one the file leaves at its default; the run's scenario.toml "
        "records it",
    )


def add_controller(parser: argparse.ArgumentParser) -> None:
    """``--controller REF``, ``-c``: one controller by name or reference (default: the first)."""
    parser.add_argument(
        "--controller",
        "-c",
        metavar="REF",
        default=None,
        help=f"one of {', '.join(CONTROLLER_NAMES)}, a name registered by an installed package "
        "(testbed list), package.module:Class or path/to/file.py:Class (default: the scenario's "
        "first)",
    )


def add_plant(parser: argparse.ArgumentParser) -> None:
    """``--plant KIND``: override the scenario's plant kind (one of :data:`PLANT_KINDS`)."""
    parser.add_argument(
        "--plant", choices=PLANT_KINDS, default=None, help="override the plant kind"
    )


def add_format(parser: argparse.ArgumentParser, what: str) -> None:
    """``--format FMT``: the format of the figures a command draws (one of FIGURE_FORMATS)."""
    parser.add_argument(
        "--format",
        choices=FIGURE_FORMATS,
        default="png",
        help=f"format of {what} ({', '.join(FIGURE_FORMATS)}; png is a raster, the others vector)",
    )


def add_out(parser: argparse.ArgumentParser, default_help: str) -> None:
    """``--out DIR``: the output directory (checked before any work starts)."""
    parser.add_argument(
        "--out", type=Path, default=None, metavar="DIR", help=f"output directory ({default_help})"
    )


def add_workers(parser: argparse.ArgumentParser) -> None:
    """``--workers N``: local worker processes, 1 … WORKERS_MAX; all cores when not given."""
    parser.add_argument(
        "--workers",
        type=int_in(1, WORKERS_MAX),
        default=None,
        metavar="N",
        help="local worker processes, >= 1 (default: all cores)",
    )


def worker_count(args: argparse.Namespace) -> int:
    """The number of local workers the parsed ``--workers`` means."""
    return args.workers if args.workers is not None else (os.cpu_count() or 1)


def scheduler_address(text: str) -> str:
    """An argparse type: a Dask scheduler address, ``[tcp://]HOST:PORT`` (not connected to)."""
    from distributed.comm.addressing import get_address_host_port

    allowed = "allowed: tcp://HOST:PORT, e.g. tcp://10.0.0.5:8786"
    try:
        host, port = get_address_host_port(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: {exc}; {allowed}") from None
    if not host or not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(
            f"{text!r}: needs a host and a port in 1..65535; {allowed}"
        )
    return text


def add_scheduler(parser: argparse.ArgumentParser) -> None:
    """``--scheduler ADDRESS``: a Dask scheduler instead of local processes."""
    parser.add_argument(
        "--scheduler",
        type=scheduler_address,
        default=None,
        metavar="ADDRESS",
        help="Dask scheduler address (tcp://host:8786) instead of local processes; its workers "
        "must see the output directory",
    )


def add_duration(parser: argparse.ArgumentParser) -> None:
    """``--duration S``: override the runs' simulated time, bounded as in a scenario file."""
    r = _scenario_range("duration")
    parser.add_argument(
        "--duration",
        type=float_in(r.low, r.high, low_open=r.low_open),
        default=None,
        metavar="S",
        help=f"override the runs' duration, {r} s",
    )


def add_seed(parser: argparse.ArgumentParser) -> None:
    """``--seed N``: one run's seed, bounded as in a scenario file."""
    r = _scenario_range("seed")
    parser.add_argument(
        "--seed",
        "-s",
        type=int_in(int(r.low), int(r.high)),
        default=None,
        metavar="N",
        help="seed, >= 0 (default: the scenario's)",
    )


def add_seeds(parser: argparse.ArgumentParser, default: int | None, default_help: str) -> None:
    """``--seeds N``: seeds 0 … N-1, bounded as in a scenario file."""
    r = _scenario_range("seeds")
    parser.add_argument(
        "--seeds",
        type=int_in(int(r.low), int(r.high)),
        default=default,
        metavar="N",
        help=f"seeds 0..N-1, N in {r} ({default_help})",
    )


def add_no_progress(parser: argparse.ArgumentParser) -> None:
    """``--no-progress``: no progress bar on stderr."""
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def add_recording(parser: argparse.ArgumentParser, default: str) -> None:
    """``--rerun {all,first,none}`` and its short form ``--no-rerun`` (= ``--rerun none``)."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument(
        "--rerun",
        choices=RECORDING_CHOICES,
        default=default,
        help="Rerun recordings (recording.rrd): every run, the first seed of each scenario and "
        f"controller, or none (default: {default})",
    )
    group.add_argument(
        "--no-rerun",
        dest="rerun",
        action="store_const",
        const="none",
        help="write no Rerun recordings (the same as --rerun none)",
    )


def recording(args: argparse.Namespace) -> bool | str:
    """The parsed recording options as :func:`testbed.sim.sweep.run_sweep` takes them."""
    return {"all": True, "first": "first", "none": False}[args.rerun]


def add_connect_timeout(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--connect-timeout S``: how long the vehicle or the cloud waits for the other side."""
    from testbed.sim.realtime import RealtimeConfig

    default = RealtimeConfig().connect_timeout
    parser.add_argument(
        "--connect-timeout",
        type=float_in(0.0, CONNECT_TIMEOUT_MAX),
        default=default,
        metavar="S",
        help=f"how long to wait for the other side, (0, {CONNECT_TIMEOUT_MAX:g}] s "
        f"(default {default:g})",
    )


def add_key(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--key-file FILE``: the link's pre-shared key (else ``TESTBED_UDP_KEY``, else none)."""
    parser.add_argument(
        "--key-file",
        type=Path,
        default=None,
        metavar="FILE",
        help="the link's pre-shared key (protocol version 2: every datagram authenticated), a "
        "file only its owner can read; default: the environment variable TESTBED_UDP_KEY; "
        "without either, protocol version 1 (unauthenticated, loopback only)",
    )


def add_realtime(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """The pacing and watchdog options of ``vehicle`` and ``run --transport udp``."""
    from testbed.sim.realtime import RealtimeConfig

    d = RealtimeConfig()
    parser.add_argument(
        "--speedup", type=float, default=d.speedup, help="run S times faster than real time"
    )
    parser.add_argument(
        "--budget",
        type=float,
        default=d.budget,
        help=f"fraction of a period the vehicle waits for its cycle's command (default {d.budget})",
    )
    parser.add_argument(
        "--watchdog",
        type=int,
        default=d.watchdog_periods,
        metavar="N",
        help="periods without a valid command after which the link is lost "
        f"(default {d.watchdog_periods})",
    )
    parser.add_argument(
        "--fallback-rate",
        type=float,
        default=d.fallback_rate,
        metavar="RAD_S",
        help="rate at which the steering returns to straight once the link is lost "
        f"(default {d.fallback_rate} rad/s)",
    )
    parser.add_argument(
        "--give-up",
        type=int,
        default=d.give_up_periods,
        metavar="N",
        help=f"periods of lost link after which the run ends (default {d.give_up_periods})",
    )
    parser.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        metavar="N",
        help="run the paced cycles under SCHED_FIFO at priority N (1..99; needs root or "
        "CAP_SYS_NICE); 0: the default scheduler (default)",
    )
    add_connect_timeout(parser)


def realtime_given(args: argparse.Namespace) -> list[str]:
    """The real-time options of :func:`add_realtime` given a value other than their default."""
    from testbed.sim.realtime import RealtimeConfig

    d = RealtimeConfig()
    pairs = (
        ("--speedup", args.speedup, d.speedup),
        ("--budget", args.budget, d.budget),
        ("--watchdog", args.watchdog, d.watchdog_periods),
        ("--fallback-rate", args.fallback_rate, d.fallback_rate),
        ("--give-up", args.give_up, d.give_up_periods),
        ("--rt-priority", args.rt_priority, d.rt_priority),
        ("--connect-timeout", args.connect_timeout, d.connect_timeout),
    )
    return [flag for flag, value, default in pairs if value != default]


def realtime_config(args: argparse.Namespace):
    """The :class:`testbed.sim.realtime.RealtimeConfig` of the parsed :func:`add_realtime`."""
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
