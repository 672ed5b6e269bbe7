"""Statistics of measured delays and maximum-likelihood fits of the delay models.

:func:`summarize` gives the figures of ``testbed network stats``: packets, loss rate, mean
loss-burst length, mean, p50 / p95 / p99 / max delay, lag-1 autocorrelation of successive
received delays. :func:`fit_delays` fits the distributions of :mod:`testbed.network.delays` by
maximum likelihood and ranks them by AIC; :func:`fit_snippet` writes the ranking as a
``[network.uplink]`` TOML table a scenario can paste (the best model active, the others as
comments), with an AR(1) correlation when the fitted scores are correlated and the loss as
Bernoulli or Gilbert–Elliott (simple Gilbert: 1-h = 1, 1-k = 0) when losses come in bursts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from testbed.errors import BadInput
from testbed.network import delays as dm
from testbed.network.loss import burst_lengths
from testbed.tabular import text_table

__all__ = ["Fit", "fit_delays", "fit_loss", "fit_snippet", "plot", "summarize"]


def _lag1(x: np.ndarray, dot: Any = np.dot) -> float:
    if x.size < 3 or np.std(x) == 0:
        return math.nan
    a, b = x[:-1] - x.mean(), x[1:] - x.mean()
    return float(dot(a, b) / dot(a, a))


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """A dot product without BLAS, for the figure.

    A multi-threaded BLAS call wakes threads that then spin, which on a loaded machine costs
    more than the whole figure. The result may differ from BLAS's in the last bits, so the
    statistics keep np.dot.
    """
    return float(np.einsum("i,i->", a, b))


def summarize(delay: np.ndarray) -> dict[str, float]:
    """The statistics of a delay sequence [s] in send order (NaN = lost).

    Returns:
        ``packets``, ``received``, ``loss_rate``, ``mean_loss_burst`` [packets], ``mean``,
        ``std``, ``min``, ``p50``, ``p95``, ``p99``, ``max`` [s], ``lag1`` (the lag-1
        autocorrelation of the received delays, in send order).
    """
    d = np.asarray(delay, dtype=float)
    lost = np.isnan(d)
    r = d[~lost]
    out: dict[str, float] = {
        "packets": float(d.size),
        "received": float(r.size),
        "loss_rate": float(lost.mean()) if d.size else math.nan,
    }
    bursts = burst_lengths(lost)
    out["mean_loss_burst"] = float(bursts.mean()) if bursts.size else 0.0
    if r.size:
        p50, p95, p99 = np.percentile(r, [50, 95, 99])
        out.update(mean=float(r.mean()), std=float(r.std()), min=float(r.min()))
        out.update(p50=float(p50), p95=float(p95), p99=float(p99), max=float(r.max()))
    else:
        for key in ("mean", "std", "min", "p50", "p95", "p99", "max"):
            out[key] = math.nan
    out["lag1"] = _lag1(r)
    return out


@dataclass(frozen=True)
class Fit:
    """One fitted model.

    Attributes:
        model: the fitted delay model (a :class:`testbed.network.delays.Marginal`).
        loglik: its log-likelihood on the data.
        aic: 2 k − 2 loglik (smaller is better).
        ks: the Kolmogorov–Smirnov distance between the data and the model.
        n_params: number of fitted parameters k.
    """

    model: Any
    loglik: float
    aic: float
    ks: float
    n_params: int

    @property
    def kind(self) -> str:
        """The model's kind (its ``to_dict()['kind']``)."""
        return str(self.model.to_dict()["kind"])


def _lomax_fit(y: np.ndarray) -> tuple[float, float, float]:
    """Lomax MLE at loc 0: the shape in closed form given the scale, the scale by 1-D search.

    (scipy's generic ``lomax.fit`` takes seconds; this takes milliseconds.)
    """
    from scipy.optimize import minimize_scalar

    y = np.maximum(y, 0.0)
    n, med = y.size, max(float(np.median(y)), 1e-12)

    def neg(log_scale: float) -> float:
        lam = math.exp(log_scale)
        s = float(np.sum(np.log1p(y / lam)))
        alpha = n / s
        return -(n * math.log(alpha) - n * math.log(lam) - (alpha + 1) * s)

    res = minimize_scalar(neg, bounds=(math.log(med * 1e-4), math.log(med * 1e4)), method="bounded")
    lam = math.exp(float(res.x))
    return n / float(np.sum(np.log1p(y / lam))), 0.0, lam


def _profile(dist: Any, x: np.ndarray) -> tuple[float, tuple[float, ...]]:
    """MLE of a shifted model: the location by profile likelihood, the rest by scipy's MLE.

    The location is searched in [max(0, min − 3 (median − min)), min) (at the minimum itself
    the likelihood of most shifted models degenerates); returns (loc, (shape, scale)).
    """
    from scipy import stats
    from scipy.optimize import minimize_scalar

    lo_x, med = float(x.min()), float(np.median(x))
    span = max(med - lo_x, 1e-9)
    sub = x[:: max(1, x.size // 20_000)]

    def fit_at(loc: float, data: np.ndarray) -> tuple[float, tuple[float, ...]]:
        y = data - loc
        shape, _, scale = _lomax_fit(y) if dist is stats.lomax else dist.fit(y, floc=0.0)
        with np.errstate(all="ignore"):
            ll = float(np.sum(dist.logpdf(data - loc, shape, 0.0, scale)))
        return (-ll if math.isfinite(ll) else math.inf), (float(shape), float(scale))

    low, high = max(0.0, lo_x - 3 * span), lo_x - 1e-6 * span
    res = minimize_scalar(lambda v: fit_at(v, sub)[0], bounds=(low, high), method="bounded",
                          options={"xatol": 1e-4 * span, "maxiter": 40})  # fmt: skip
    loc = float(res.x)
    return loc, fit_at(loc, x)[1]


def _candidates(x: np.ndarray) -> list[tuple[Any, int]]:
    from scipy import stats

    out: list[tuple[Any, int]] = []
    out.append((dm.Uniform(float(x.min()), float(x.max())), 2))
    if x.std() > 0:
        out.append((dm.TruncatedNormal(float(x.mean()), float(x.std())), 2))
        loc, (a, scale) = _profile(stats.gamma, x)
        out.append((dm.Gamma(a, scale, loc), 3))
        loc, (s, scale) = _profile(stats.lognorm, x)
        out.append((dm.LogNormal(math.log(scale), s, loc), 3))
        loc, (c, scale) = _profile(stats.lomax, x)
        out.append((dm.ShiftedPareto(c, scale, loc), 3))
    return out


def fit_delays(delay: np.ndarray, max_samples: int = 200_000) -> list[Fit]:
    """Maximum-likelihood fits of the delay models, best (smallest AIC) first.

    The location of the shifted models (gamma, lognormal, Pareto) is found by profile
    likelihood below the smallest delay; the other parameters are the MLE at each location.
    Above ``max_samples`` delays the fit uses an evenly spaced subsample.

    Raises:
        BadInput: when fewer than 10 delays were received.
    """
    from scipy import stats

    d = np.asarray(delay, dtype=float)
    x = d[~np.isnan(d)]
    if x.size < 10:
        raise BadInput(f"a fit needs at least 10 received delays, got {x.size}")
    if x.size > max_samples:
        x = x[:: math.ceil(x.size / max_samples)]
    fits = []
    for model, k in _candidates(x):
        dist = model.scipy()
        with np.errstate(all="ignore"):
            ll = float(np.sum(dist.logpdf(x)))
        if not math.isfinite(ll):
            continue
        ks = float(stats.kstest(x, dist.cdf).statistic)
        fits.append(Fit(model, ll, 2 * k - 2 * ll, ks, k))
    return sorted(fits, key=lambda f: f.aic)


def score_lag1(delay: np.ndarray, fit: Fit) -> float:
    """Lag-1 autocorrelation of the normal scores Φ⁻¹(F(d)) of the received delays."""
    from scipy import special

    d = np.asarray(delay, dtype=float)
    x = d[~np.isnan(d)]
    u = np.clip(fit.model.scipy().cdf(x), 1e-9, 1 - 1e-9)
    return _lag1(special.ndtri(u))


def fit_loss(delay: np.ndarray) -> dict[str, Any] | float:
    """Loss as a Bernoulli rate, or a simple Gilbert model when the losses are bursty.

    Gilbert (1-h = 1, 1-k = 0) maximum likelihood: p = #(received → lost) / #received,
    r = #(lost → received) / #lost, over successive packets. Bernoulli when the mean burst is
    within 10 % of the Bernoulli one, 1 / (1 − rate).
    """
    lost = np.isnan(np.asarray(delay, dtype=float))
    rate = float(lost.mean())
    if rate == 0 or rate == 1 or lost.size < 3:
        return round(rate, 6)
    bursts = burst_lengths(lost)
    if bursts.mean() <= 1.1 / (1 - rate):
        return round(rate, 6)
    prev, nxt = lost[:-1], lost[1:]
    p = float(np.sum(~prev & nxt) / max(np.sum(~prev), 1))
    r = float(np.sum(prev & ~nxt) / max(np.sum(prev), 1))
    return {"kind": "gilbert-elliott", "p": round(p, 6), "r": round(r, 6), "1-h": 1.0, "1-k": 0.0}


def _value(value: Any) -> str:
    import json

    if isinstance(value, dict):
        return _inline(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    return repr(value)


def _inline(d: dict[str, Any]) -> str:
    """A TOML inline table (keys are bare: letters, digits, '_' and '-')."""
    return "{ " + ", ".join(f"{k} = {_value(v)}" for k, v in d.items()) + " }"


def _rounded(model: Any) -> dict[str, Any]:
    d = model.to_dict()
    return {k: (float(f"{v:.6g}") if isinstance(v, float) else v) for k, v in d.items()}


def fit_snippet(delay: np.ndarray, source: str, fits: list[Fit], direction: str = "uplink") -> str:
    """The ranking as a pasteable ``[network.<direction>]`` table (best model active)."""
    best = fits[0]
    rho = score_lag1(delay, best)
    lines = [
        f"# testbed network fit {source}: maximum-likelihood fits ranked by AIC (best first).",
        text_table(
            [(f.kind, f"{f.aic:.6g}", f"{f.ks:.4f}") for f in fits],
            header=("kind", "AIC", "KS distance"),
            rule=False,
            indent="#   ",
        ),
    ]
    lines.append(f"# lag-1 autocorrelation of the best fit's normal scores: {rho:.3f}")
    lines.append(f"[network.{direction}]")
    delay_table = _rounded(best.model)
    if math.isfinite(rho) and abs(rho) >= 0.1 and 0 <= rho < 1:
        delay_table = {"kind": "ar1", "rho": round(rho, 4), "marginal": delay_table}
    lines.append(f"delay = {_inline(delay_table)}")
    loss = fit_loss(delay)
    lines.append(f"loss = {_inline(loss) if isinstance(loss, dict) else loss}")
    lines.append('rule = "freshest"')
    for f in fits[1:]:
        lines.append(f"# delay = {_inline(_rounded(f.model))}")
    return "\n".join(lines) + "\n"


# Columns of the delay-over-time panel: about one per pixel of its width at the figure's dpi.
_COLUMNS = 1200
_MAX_LAG = 100  # lags of the autocorrelation panel [packets]


def _envelope(t: np.ndarray, d: np.ndarray, columns: int) -> tuple[int, dict[str, np.ndarray]]:
    """The packets in at most ``columns`` runs of ``per`` consecutive packets (the last shorter).

    Returns ``per`` and, per run: ``t0`` and ``t1`` its first and last send time, ``min``,
    ``median`` and ``max`` of its received delays (NaN where it lost all) and ``lost``, the
    fraction of its packets lost.
    """
    n = d.size
    per = -(-n // columns)
    cols = -(-n // per)
    block = np.full(cols * per, np.nan)
    block[:n] = d
    srt = np.sort(block.reshape(cols, per), axis=1)  # NaN sorts last: received delays first
    got = np.count_nonzero(~np.isnan(srt), axis=1)
    count = np.full(cols, per)
    count[-1] = n - (cols - 1) * per
    rows, first = np.arange(cols), np.arange(cols) * per
    some = got > 0
    lo, hi = np.maximum((got - 1) // 2, 0), got // 2
    return per, {
        "t0": t[first],
        "t1": t[first + count - 1],
        "min": np.where(some, srt[:, 0], np.nan),
        "median": np.where(some, 0.5 * (srt[rows, lo] + srt[rows, hi]), np.nan),
        "max": np.where(some, srt[rows, np.maximum(got - 1, 0)], np.nan),
        "lost": (count - got) / count,
    }


_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def _log_y(ax: Any) -> None:
    """A log y axis labelled 10ⁿ in plain text, no minor ticks (both cost most of a draw)."""
    from matplotlib.ticker import FuncFormatter, NullLocator

    def label(v: float, _pos: int) -> str:
        e = round(math.log10(v)) if v > 0 else 0
        return f"10{str(e).translate(_SUPERSCRIPT)}" if v > 0 and math.isclose(v, 10.0**e) else ""

    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(FuncFormatter(label))
    ax.yaxis.set_minor_locator(NullLocator())


def _few_values(r: np.ndarray, most: int = 64) -> tuple[np.ndarray, np.ndarray] | None:
    """(values, counts) when ``r`` takes at most ``most`` distinct values, else None."""
    if np.unique(r[:: max(1, r.size // 20_000)]).size > most:
        return None
    values, counts = np.unique(r, return_counts=True)
    return (values, counts) if values.size <= most else None


def _acf(r: np.ndarray, max_lag: int) -> np.ndarray:
    """Sample autocorrelation of ``r`` at lags 0 … max_lag (the biased estimator)."""
    x = r - r.mean()
    var = _dot(x, x)
    if var == 0 or x.size < 3:
        return np.full(max_lag + 1, np.nan)
    return np.array([var, *(_dot(x[:-k], x[k:]) for k in range(1, max_lag + 1))]) / var


def plot(send_time: np.ndarray, delay: np.ndarray, title: str, path: Path) -> None:
    """A PNG of a delay sequence [s] in send order (NaN = lost) for a control engineer.

    Top: the delay over time as a min–max envelope and median per pixel column (every packet
    is inside the envelope, however long the trace), the p99 of the whole sequence, and the
    fraction lost per column below it. Bottom: the histogram (log count) and the tail
    P(delay > x) with p50 / p95 / p99 / max; the autocorrelation of the received delays in send
    order with the ±1.96/√n band of white noise; the lengths of the loss bursts.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    t = np.asarray(send_time, dtype=float)
    d = np.asarray(delay, dtype=float)
    lost = np.isnan(d)
    r = d[~lost]
    # The figures the panels print, as summarize() computes them (lag 1 without BLAS).
    s = {"packets": d.size, "received": r.size, "loss_rate": float(lost.mean()) if d.size else 0.0}
    if r.size:
        s.update(zip(("p50", "p95", "p99"), np.percentile(r, [50, 95, 99]), strict=True))
        s.update(mean=float(r.mean()), max=float(r.max()))
    ms = 1e3
    fig = Figure(figsize=(14, 7.6), dpi=100)
    FigureCanvasAgg(fig)
    outer = fig.add_gridspec(
        2, 1, height_ratios=[3.9, 3.0], hspace=0.3, left=0.05, right=0.99, bottom=0.08, top=0.89
    )
    top = outer[0].subgridspec(2, 1, height_ratios=[3.0, 0.8], hspace=0.08)
    bottom = outer[1].subgridspec(1, 4, wspace=0.28)
    ax_t = fig.add_subplot(top[0])
    ax_l = fig.add_subplot(top[1], sharex=ax_t)
    ax_h, ax_c, ax_a, ax_b = (fig.add_subplot(bottom[i]) for i in range(4))
    styles = (("p50", "-"), ("p95", "--"), ("p99", ":"), ("max", "-."))
    pct = [(label, s[label], style) for label, style in styles] if r.size else []

    if r.size:
        per, env = _envelope(t, d, _COLUMNS)
        mid = 0.5 * (env["t0"] + env["t1"])
        if per == 1:  # a packet per column: the delays themselves
            ax_t.plot(mid, env["median"] * ms, ".-", lw=0.7, ms=2, color="tab:blue", label="delay")
        else:
            ax_t.fill_between(
                mid,
                env["min"] * ms,
                env["max"] * ms,
                color="tab:blue",
                alpha=0.35,
                lw=0,
                label=f"min–max per column ({per} packets)",
            )
            ax_t.plot(mid, env["median"] * ms, "-", lw=0.7, color="tab:blue", label="median")
        ax_t.axhline(s["p99"] * ms, color="k", ls=":", lw=0.8, label=f"p99 {s['p99'] * ms:.1f} ms")
        ax_t.legend(
            fontsize=8,
            loc="lower right",
            bbox_to_anchor=(1.0, 1.0),
            ncols=3,
            frameon=False,
            borderaxespad=0.2,
        )
        ax_l.fill_between(mid, env["lost"] * 100, step="mid", color="tab:orange", lw=0)
    ax_t.set_ylabel("delay [ms]")
    ax_t.set_title(y=1.0, label="delay over time", fontsize=10, loc="left")
    ax_t.tick_params(labelbottom=False)
    ax_l.set_ylabel("lost [%]")
    ax_l.set_xlabel("send time [s]")
    ax_l.set_ylim(bottom=0)

    if r.size:
        values = _few_values(r)
        if values is not None:  # e.g. whole control steps: a bar per value
            ax_h.vlines(values[0] * ms, 0.7, values[1], color="tab:blue", lw=4)
        else:
            counts, edges = np.histogram(r * ms, bins=min(200, max(20, int(np.sqrt(r.size)))))
            ax_h.stairs(counts, edges, fill=True, color="tab:blue")
        _log_y(ax_h)
        ax_h.set_ylim(bottom=0.7)
        fine, fedges = np.histogram(r * ms, bins=2000)
        tail = 1.0 - np.cumsum(fine) / r.size
        keep = tail > 0
        ax_c.step(fedges[1:][keep], tail[keep], where="post", color="tab:blue", lw=1)
        _log_y(ax_c)
        ax_c.set_ylim(bottom=min(0.5 / r.size, 0.1), top=1.0)
        for label, v, style in pct:
            for ax in (ax_h, ax_c):
                ax.axvline(v * ms, color="k", ls=style, lw=0.9, label=f"{label} {v * ms:.1f} ms")
        ax_c.legend(fontsize=7, loc="upper right")
    for ax, name in ((ax_h, "histogram"), (ax_c, "tail: P(delay > x)")):
        ax.set_xlabel("delay [ms]")
        ax.set_title(y=1.0, label=name, fontsize=10)
    ax_h.set_ylabel("packets")

    lags = min(_MAX_LAG, max(r.size // 4, 1))
    if r.size >= 3:
        acf = _acf(r, lags)
        ax_a.vlines(np.arange(lags + 1), 0, acf, color="tab:blue", lw=1.2)
        band = 1.96 / np.sqrt(r.size)
        ax_a.axhspan(-band, band, color="0.85", lw=0, label="±1.96/√n")
        ax_a.axhline(0, color="k", lw=0.6)
        ax_a.legend(fontsize=7, loc="upper right")
    gap = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    ax_a.set_xlabel(f"lag [packets{f', {gap * ms:.3g} ms each' if gap > 0 else ''}]")
    ax_a.set_title(y=1.0, label=f"autocorrelation (lag 1: {_lag1(r, _dot):.4f})", fontsize=10)

    bursts = burst_lengths(lost)
    if bursts.size:
        hist = np.bincount(bursts)
        length = np.flatnonzero(hist)
        ax_b.vlines(length, 0.7, hist[length], color="tab:orange", lw=3)
        _log_y(ax_b)
        ax_b.set_ylim(bottom=0.7)
        ax_b.set_xlim(0, max(10, int(bursts.max()) + 1))
        longest = int(bursts.max())
        ax_b.text(
            0.97,
            0.95,
            f"{bursts.size} bursts, mean {bursts.mean():.2f}\n"
            f"longest {longest}" + (f" ({longest * gap:.3g} s)" if gap > 0 else ""),
            transform=ax_b.transAxes,
            ha="right",
            va="top",
            fontsize=8,
        )
    else:
        ax_b.text(0.5, 0.5, "no packet lost", transform=ax_b.transAxes, ha="center")
    ax_b.set_xlabel("loss burst [packets]")
    ax_b.set_ylabel("bursts")
    ax_b.set_title(y=1.0, label=f"loss bursts (loss {s['loss_rate'] * 100:.2f} %)", fontsize=10)

    head = f"{int(s['packets'])} packets, {int(s['received'])} received"
    if r.size:
        head += (
            f"; mean {s['mean'] * ms:.1f} ms, "
            + ", ".join(f"{label} {v * ms:.1f}" for label, v, _ in pct)
            + " ms"
        )
    fig.suptitle(f"{title}\n{head}", fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    # zlib level 1: a file about 8 % larger than at the default level, written faster.
    fig.savefig(path, pil_kwargs={"compress_level": 1})
