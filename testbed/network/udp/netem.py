r"""Linux netem between the vehicle and the cloud: a network-namespace pair joined by veth.

Root only, optional, and nothing else depends on it. ``up`` makes two namespaces, one for each
process, joined by a veth pair, and puts a ``tc qdisc … netem`` on each end: the vehicle's end
shapes the uplink, the cloud's end the downlink. ``run`` does that, runs ``testbed vehicle``
and ``testbed cloud`` inside them, and removes everything again. The recipe is in
``docs/realtime.md``; ``python -m testbed.network.udp.netem recipe`` prints its commands::

    sudo .venv/bin/python -m testbed.network.udp.netem run paper-sim --controller proposed \\
        --uplink "delay 20ms 5ms" --downlink "delay 30ms 10ms loss 1%"
"""

from __future__ import annotations

import argparse
import os
import shlex
import shutil
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from testbed.errors import BadInput

__all__ = ["NetnsPair", "commands_down", "commands_up", "main", "netem_pair", "unavailable"]


@dataclass(frozen=True)
class NetnsPair:
    """Two network namespaces joined by a veth pair.

    Attributes:
        tag: a short suffix that makes the names unique (default: the process id).
        subnet: the first three octets of the /24 the pair lives in.
    """

    tag: str = str(os.getpid())
    subnet: str = "10.77.0"

    def __post_init__(self) -> None:
        if not self.tag.isalnum() or len(self.tag) > 8:
            raise BadInput(f"tag {self.tag!r}: up to 8 letters or digits")

    @property
    def vehicle_ns(self) -> str:
        """The vehicle's namespace."""
        return f"tb-veh-{self.tag}"

    @property
    def cloud_ns(self) -> str:
        """The cloud's namespace."""
        return f"tb-cld-{self.tag}"

    @property
    def vehicle_dev(self) -> str:
        """The vehicle's end of the veth pair."""
        return f"tbv{self.tag}"

    @property
    def cloud_dev(self) -> str:
        """The cloud's end of the veth pair."""
        return f"tbc{self.tag}"

    @property
    def vehicle_ip(self) -> str:
        """The vehicle's address."""
        return f"{self.subnet}.1"

    @property
    def cloud_ip(self) -> str:
        """The cloud's address."""
        return f"{self.subnet}.2"


def _netem_args(spec: str, option: str) -> list[str]:
    args = shlex.split(spec)
    if not args or args[0] not in ("delay", "loss", "duplicate", "reorder", "corrupt", "rate"):
        raise BadInput(
            f"{option} {spec!r}: a netem specification such as 'delay 20ms 5ms loss 1%' "
            "(tc-netem(8))"
        )
    return args


def commands_up(pair: NetnsPair, uplink: str, downlink: str) -> list[list[str]]:
    """The commands that make the pair; ``uplink`` / ``downlink`` are netem specifications."""
    v, c = pair.vehicle_ns, pair.cloud_ns
    return [
        ["ip", "netns", "add", v],
        ["ip", "netns", "add", c],
        ["ip", "link", "add", pair.vehicle_dev, "type", "veth", "peer", "name", pair.cloud_dev],
        ["ip", "link", "set", pair.vehicle_dev, "netns", v],
        ["ip", "link", "set", pair.cloud_dev, "netns", c],
        ["ip", "-n", v, "addr", "add", f"{pair.vehicle_ip}/24", "dev", pair.vehicle_dev],
        ["ip", "-n", c, "addr", "add", f"{pair.cloud_ip}/24", "dev", pair.cloud_dev],
        ["ip", "-n", v, "link", "set", "lo", "up"],
        ["ip", "-n", c, "link", "set", "lo", "up"],
        ["ip", "-n", v, "link", "set", pair.vehicle_dev, "up"],
        ["ip", "-n", c, "link", "set", pair.cloud_dev, "up"],
        ["ip", "netns", "exec", v, "tc", "qdisc", "add", "dev", pair.vehicle_dev, "root",
         "netem", *_netem_args(uplink, "--uplink")],
        ["ip", "netns", "exec", c, "tc", "qdisc", "add", "dev", pair.cloud_dev, "root",
         "netem", *_netem_args(downlink, "--downlink")],
    ]  # fmt: skip


def commands_down(pair: NetnsPair) -> list[list[str]]:
    """The commands that remove the pair (deleting a namespace deletes its veth end)."""
    return [["ip", "netns", "del", pair.vehicle_ns], ["ip", "netns", "del", pair.cloud_ns]]


def _run(cmd: list[str]) -> str:
    """Run one command; its error text, empty on success."""
    proc = subprocess.run(cmd, capture_output=True, text=True)
    return "" if proc.returncode == 0 else (proc.stderr.strip() or f"exit {proc.returncode}")


def unavailable() -> str:
    """Why netem cannot be used here (empty when it can): root, ip, tc, namespaces, netem."""
    if os.geteuid() != 0:
        return "needs root (network namespaces and tc)"
    for tool in ("ip", "tc"):
        if shutil.which(tool) is None:
            return f"'{tool}' (iproute2) is not installed"
    pair = NetnsPair(tag=f"p{os.getpid() % 10**7}")
    try:
        for cmd in commands_up(pair, "delay 1ms", "delay 1ms"):
            err = _run(cmd)
            if err:
                return f"{shlex.join(cmd[:6])}…: {err}"
        return ""
    finally:
        for cmd in commands_down(pair):
            _run(cmd)


@contextmanager
def netem_pair(uplink: str, downlink: str, pair: NetnsPair | None = None) -> Iterator[NetnsPair]:
    """Make the pair for the block's duration; removed again whatever happens.

    Raises:
        RuntimeError: a command failed (its text names it).
    """
    pair = pair or NetnsPair()
    try:
        for cmd in commands_up(pair, uplink, downlink):
            err = _run(cmd)
            if err:
                raise RuntimeError(f"{shlex.join(cmd)}: {err}")
        yield pair
    finally:
        for cmd in commands_down(pair):
            _run(cmd)


def main(argv: list[str] | None = None) -> int:
    """``python -m testbed.network.udp.netem {recipe,probe,run}``."""
    parser = argparse.ArgumentParser(
        prog="python -m testbed.network.udp.netem", description=__doc__
    )
    parser.add_argument("action", choices=("recipe", "probe", "run"))
    parser.add_argument("scenario", nargs="?", default="paper-sim", help="for run")
    parser.add_argument("--controller", "-c", default="proposed", help="for run")
    parser.add_argument("--uplink", default="delay 20ms 5ms", help="netem of vehicle → cloud")
    parser.add_argument("--downlink", default="delay 20ms 5ms", help="netem of cloud → vehicle")
    parser.add_argument("--port", type=int, default=47600)
    parser.add_argument("--out", default=None, help="run directory (for run)")
    parser.add_argument(
        "--vehicle-args", default="", help="more options of testbed vehicle, as one string"
    )
    args = parser.parse_args(argv)
    pair = NetnsPair()
    if args.action == "recipe":
        for cmd in [*commands_up(pair, args.uplink, args.downlink), *commands_down(pair)]:
            print(shlex.join(cmd))
        return 0
    reason = unavailable()
    if args.action == "probe" or reason:
        print(reason or "netem available", file=sys.stderr if reason else sys.stdout)
        return 1 if reason else 0
    testbed = [sys.executable, "-m", "testbed.cli"]
    with netem_pair(args.uplink, args.downlink, pair):
        vehicle = [
            "ip", "netns", "exec", pair.vehicle_ns, *testbed, "vehicle", args.scenario,
            "--listen", f"{pair.vehicle_ip}:{args.port}",
            *(["--out", args.out] if args.out else []), *shlex.split(args.vehicle_args),
        ]  # fmt: skip
        cloud = [
            "ip", "netns", "exec", pair.cloud_ns, *testbed, "cloud", args.scenario,
            "--controller", args.controller, "--connect", f"{pair.vehicle_ip}:{args.port}",
        ]  # fmt: skip
        # The veth address is not loopback: the link is keyed (a fresh key unless one is set).
        from testbed.network.udp.keys import KEY_ENV, new_key

        env = {**os.environ, KEY_ENV: os.environ.get(KEY_ENV) or new_key()}
        v = subprocess.Popen(vehicle, env=env)
        c = subprocess.Popen(cloud, stdout=subprocess.DEVNULL, env=env)
        try:
            code = v.wait()
            c.wait(timeout=15)
        finally:
            for p in (v, c):
                if p.poll() is None:
                    p.terminate()
                    p.wait()
    return code


if __name__ == "__main__":
    sys.exit(main())
