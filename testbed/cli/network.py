"""``testbed network``: statistics of a delay trace or a scenario's channels, and model fits.

``testbed network stats TRACE|SCENARIO`` prints packets, loss rate, mean loss-burst length,
mean, p50 / p95 / p99 / max delay and the lag-1 autocorrelation, and writes ``stats.csv`` and a
PNG per series (delay over time with loss, histogram, tail, autocorrelation, loss bursts). A
scenario's channels are drawn for ``--packets`` packets from the scenario's seed (the
downlink's delay includes its compute time).

``testbed network fit TRACE`` fits the delay models by maximum likelihood (single
distributions, two-component mixtures, two-state Markov-modulated), ranks them by AIC, prints
each one's p50 / p95 / p99, lag-1 autocorrelation and KS distance beside the trace's, and writes
``fit.toml``: a ``[network.uplink]`` (or ``downlink``) table that replaces the scenario's own,
with told bounds suggested given ``--control-period`` or ``--scenario``.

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
        help="maximum-likelihood fits of the delay models to a trace, as a replacement table",
        description="Fit the delay models (uniform, truncated normal, gamma, lognormal, "
        "shifted Pareto; two-component mixtures and two-state Markov-modulated models of "
        "lognormals and of gammas) to a trace's received delays by maximum likelihood, rank them "
        "by AIC, print each one's p50/p95/p99, lag-1 autocorrelation and KS distance beside the "
        "trace's, and write fit.toml: a [network.<direction>] table that replaces the scenario's "
        "own (with an AR(1) correlation and Gilbert loss when the trace shows them). Given "
        "--control-period or --scenario, it also suggests the bounds the controllers are told.",
    )
    ft.add_argument("trace", metavar="TRACE", help="trace CSV")
    ft.add_argument(
        "--direction",
        choices=("uplink", "downlink"),
        default="uplink",
        help="which table the snippet replaces (default uplink)",
    )
    told = ft.add_mutually_exclusive_group()
    told.add_argument(
        "--control-period",
        type=float,
        default=None,
        metavar="T",
        help="control period [s]: suggest the told bounds [h1, h2] in steps",
    )
    told.add_argument(
        "--scenario",
        default=None,
        help="the scenario the table goes into: its control period for the told bounds, and "
        "its table's rule / apply / duplicate / compute kept in the replacement",
    )
    ft.add_argument(
        "--told-quantile",
        type=float,
        default=0.99,
        metavar="Q",
        help="the model's quantile h2 covers (default 0.99)",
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
    """Fit, print the comparison and the replacement table, write fit.toml."""
    import math
    import tomllib

    from testbed.network.spec import channel_from_dict, channel_to_dict
    from testbed.network.stats import fit_delays, fit_snippet, told_bounds
    from testbed.network.trace import load_trace

    period = args.control_period
    if period is not None and not (math.isfinite(period) and 0 < period <= 10):
        raise BadInput(f"--control-period: must be a number of seconds in (0, 10], got {period}")
    q = args.told_quantile
    if not (math.isfinite(q) and 0.5 <= q < 1):
        raise BadInput(f"--told-quantile: must be a number in [0.5, 1), got {q}")
    if args.out is not None:
        _out_dir(args.out, "fit", "")
    keep, base = None, None
    if args.scenario is not None:
        from testbed.config import load_scenario

        scenario = load_scenario(args.scenario)
        period = scenario.network.control_period
        table = channel_to_dict(getattr(scenario.network, args.direction))
        keep = {k: v for k, v in table.items() if k not in ("delay", "loss")}
        base = Path(scenario.source).parent if getattr(scenario, "source", "") else None
    tr = load_trace(args.trace)
    fits = fit_delays(tr.delay, where=args.trace)
    snippet = fit_snippet(tr.delay, args.trace, fits, args.direction, keep=keep)
    if period is None and not math.isfinite(fits[0].model.bounds[1]):
        key = "output_bounds" if args.direction == "uplink" else "input_bounds"
        hint = (
            f"# Told bounds: the model is unbounded, so the scenario must state {key} in its "
            "[controller] table; --control-period T or --scenario NAME suggests them.",
        )
        snippet = fit_snippet(tr.delay, args.trace, fits, args.direction, keep=keep, bounds=hint)
    elif period is not None:
        # The printed table, read as a scenario reads it: the bounds are of what will run.
        where = f"network.{args.direction}"
        table = tomllib.loads(snippet)["network"][args.direction]
        config = channel_from_dict(table, where, period, base)
        _, lines = told_bounds(tr.delay, fits[0], config, args.direction, period, q)
        snippet = fit_snippet(tr.delay, args.trace, fits, args.direction, keep=keep, bounds=lines)
    out = _out_dir(args.out, "fit", Path(args.trace).stem)
    write_text(out / "fit.toml", snippet)
    print(snippet, end="")
    print(
        f"snippet written: {out}/fit.toml (it replaces the scenario's whole "
        f"[network.{args.direction}] table)"
    )
    return 0
