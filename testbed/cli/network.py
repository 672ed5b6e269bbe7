"""``testbed network``: statistics of a delay trace or a scenario's channels, and model fits.

``testbed network stats TRACE|SCENARIO`` prints packets, loss rate, mean loss-burst length,
mean, p50 / p95 / p99 / max delay and the lag-1 autocorrelation, and writes ``stats.csv`` and a
PNG per series (delay over time with loss, histogram, tail, autocorrelation, loss bursts). A
scenario's channels are drawn for ``--packets`` packets from the scenario's seed (the
downlink's delay includes its compute time).

``testbed network fit TRACE`` fits the delay models by maximum likelihood, ranks them by AIC and
writes ``fit.toml``: a ``[network.uplink]`` table to paste into a scenario.

A trace is a CSV with ``send_time`` and ``delay`` [s] (empty or NaN = lost), or ``send_time``
and ``receive_time`` (docs/network.md).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from testbed.errors import BadInput
from testbed.outputs import write_files, write_text
from testbed.tabular import text_table

__all__ = ["register", "run_fit", "run_stats", "series_of"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``network`` sub-command and its ``stats`` and ``fit`` actions."""
    p = sub.add_parser(
        "network",
        help="statistics and model fits of delay traces and scenario channels",
        description=__doc__.split("\n\n")[0] if __doc__ else "",
    )
    actions = p.add_subparsers(dest="action", metavar="ACTION")
    st = actions.add_parser(
        "stats",
        help="delay statistics and a PNG of a trace or of a scenario's channels",
        description="Statistics of a delay trace (CSV) or of a scenario's two channels: table "
        "on stdout, stats.csv and one PNG per series (delay over time with loss, histogram, tail, "
        "autocorrelation, loss bursts).",
    )
    st.add_argument("target", metavar="TRACE|SCENARIO", help="trace CSV, scenario TOML or name")
    st.add_argument(
        "--packets",
        type=int,
        default=100_000,
        help="packets drawn per channel for a scenario (default 100000)",
    )
    st.add_argument("--seed", type=int, default=None, help="seed of the draw (scenario's seed)")
    st.add_argument("--out", type=Path, default=None, help="output directory (default under runs/)")
    st.set_defaults(func=run_stats)
    ft = actions.add_parser(
        "fit",
        help="maximum-likelihood fits of the delay models to a trace, as a [network] snippet",
        description="Fit the delay models (uniform, truncated normal, gamma, lognormal, "
        "shifted Pareto) to a trace's received delays by maximum likelihood, rank them by AIC, "
        "and write fit.toml: a [network.<direction>] table a scenario can paste (with an AR(1) "
        "correlation and Gilbert loss when the trace shows them).",
    )
    ft.add_argument("trace", metavar="TRACE", help="trace CSV")
    ft.add_argument(
        "--direction",
        choices=("uplink", "downlink"),
        default="uplink",
        help="which table the snippet fills (default uplink)",
    )
    ft.add_argument("--out", type=Path, default=None, help="output directory (default under runs/)")
    ft.set_defaults(func=run_fit)
    p.set_defaults(func=lambda args: _no_action(p))


def _no_action(p: argparse.ArgumentParser) -> int:
    p.print_help()
    print(f"{p.prog}: error: name an action; allowed: stats, fit", file=sys.stderr)
    return 2


def _out_dir(out: Path | None, kind: str, name: str) -> Path:
    from testbed.outputs import check_out_dir, default_dir

    # A previous stats / fit directory may be written over; anything else must be new or empty.
    accept = {
        "stats": lambda p: (p / "stats.csv").is_file(),
        "fit": lambda p: (p / "fit.toml").is_file(),
    }
    if out is not None:
        return check_out_dir(out, accept=accept[kind], kind=f"network {kind}")
    return default_dir(f"network-{kind}", name)


def _is_trace(target: str) -> bool:
    return Path(target).suffix.lower() in (".csv", ".txt")


def series_of(target: str, packets: int, seed: int | None) -> tuple[str, dict[str, tuple]]:
    """(name, {series: (send_time [s], delay [s], NaN lost)}) of a trace or a scenario."""
    from testbed.network.trace import load_trace

    if _is_trace(target):
        tr = load_trace(target)
        return Path(target).stem, {"trace": (tr.send_time, tr.delay)}
    from testbed.config import load_scenario
    from testbed.network.channel import Channel

    if isinstance(packets, bool) or packets < 10 or packets > 10_000_000:
        raise BadInput(f"--packets: must be in [10, 10000000], got {packets}")
    if seed is not None and seed < 0:
        raise BadInput(f"--seed: must be an integer >= 0, got {seed}")
    s = load_scenario(target)
    seed = s.seed if seed is None else seed
    out = {}
    for i, name in enumerate(("uplink", "downlink")):
        cfg = getattr(s.network, name)
        rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[1 + i])
        ch = Channel(cfg, packets, rng, dt=s.network.control_period)
        t = np.arange(packets) * s.network.control_period
        if ch.timed:
            d = ch.copy_delay[0] + ch.compute
            d = np.where(ch.copy_lost[0], np.nan, d)
        else:
            d = np.where(ch.lost, np.nan, ch.delay * s.network.control_period)
        out[name] = (t, d)
    return s.name, out


def _fmt(key: str, v: float) -> str:
    if key in ("packets", "received"):
        return f"{int(v)}"
    if key in ("loss_rate", "lag1"):
        return f"{v:.4f}"
    if key == "mean_loss_burst":
        return f"{v:.2f}"
    return f"{v * 1e3:.2f} ms"


def run_stats(args: argparse.Namespace) -> int:
    """Print the statistics, write stats.csv and the PNGs."""
    import pandas as pd

    from testbed.network.stats import plot, summarize

    if args.out is not None:
        _out_dir(args.out, "stats", "")
    name, series = series_of(args.target, args.packets, args.seed)
    rows = {k: summarize(d) for k, (_, d) in series.items()}
    out = _out_dir(args.out, "stats", name)
    table = pd.DataFrame(rows)
    keys = list(next(iter(rows.values())))
    cells = [[key, *(_fmt(key, r[key]) for r in rows.values())] for key in keys]
    print(text_table(cells, header=["", *rows], rule=False))
    # The table and the figures are renamed into place together, once all are drawn.
    writes = {out / "stats.csv": lambda tmp: table.to_csv(tmp, index_label="statistic")}
    for k, (t, d) in series.items():
        title = f"{name}: {k}" + (" (synthetic)" if "synthetic" in name else "")
        writes[out / f"{k}.png"] = lambda tmp, t=t, d=d, title=title: plot(t, d, title, tmp)
    write_files(writes)
    pngs = ", ".join(f"{k}.png" for k in series)
    print(f"statistics: {out}/stats.csv, figures: {out}/{{{pngs}}}")
    print(f"open the figures with: xdg-open {out}/{next(iter(series))}.png")
    return 0


def run_fit(args: argparse.Namespace) -> int:
    """Fit, print the ranking and the snippet, write fit.toml."""
    from testbed.network.stats import fit_delays, fit_snippet
    from testbed.network.trace import load_trace

    if args.out is not None:
        _out_dir(args.out, "fit", "")
    tr = load_trace(args.trace)
    fits = fit_delays(tr.delay)
    snippet = fit_snippet(tr.delay, args.trace, fits, args.direction)
    out = _out_dir(args.out, "fit", Path(args.trace).stem)
    write_text(out / "fit.toml", snippet)
    print(snippet, end="")
    print(f"snippet written: {out}/fit.toml (paste it into a scenario's [network] section)")
    return 0
