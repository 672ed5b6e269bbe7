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
from scipy import special, stats

from testbed.errors import BadInput
from testbed.network import delays as dm
from testbed.network.loss import burst_lengths
from testbed.tabular import text_table

__all__ = ["Fit", "fit_delays", "fit_loss", "fit_snippet", "plot", "summarize"]


def _lag1(x: np.ndarray) -> float:
    if x.size < 3 or np.std(x) == 0:
        return math.nan
    a, b = x[:-1] - x.mean(), x[1:] - x.mean()
    return float(np.dot(a, b) / np.dot(a, a))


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


def plot(send_time: np.ndarray, delay: np.ndarray, title: str, path: Path) -> None:
    """A PNG: the delay histogram (log count) and the delay over time, losses marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(send_time, dtype=float)
    d = np.asarray(delay, dtype=float)
    lost = np.isnan(d)
    r = d[~lost]
    fig, (ax_h, ax_t) = plt.subplots(1, 2, figsize=(12, 4.2), width_ratios=[1, 2])
    if r.size:
        ax_h.hist(r * 1e3, bins=min(200, max(20, int(np.sqrt(r.size)))), color="tab:blue")
        for q, style in ((50, "-"), (95, "--"), (99, ":")):
            v = np.percentile(r, q) * 1e3
            ax_h.axvline(v, color="k", ls=style, lw=1, label=f"p{q} {v:.1f} ms")
        ax_h.set_yscale("log")
        ax_h.legend(fontsize=8)
    ax_h.set_xlabel("delay [ms]")
    ax_h.set_ylabel("packets")
    ax_h.set_title("histogram")
    # At most ~10 000 points: a long trace is drawn as every k-th packet plus each bin's max.
    step = max(1, t.size // 10_000)
    ax_t.plot(t[::step][~lost[::step]], d[::step][~lost[::step]] * 1e3, ".", ms=1.5,
              color="tab:blue", label="delay")  # fmt: skip
    if step > 1 and r.size:
        n_bins = t.size // step
        edges = np.linspace(0, t.size, n_bins + 1).astype(int)
        peak = np.maximum.reduceat(np.nan_to_num(d, nan=-np.inf), edges[:-1])
        ok = np.isfinite(peak)
        ax_t.plot(t[edges[:-1]][ok], peak[ok] * 1e3, "-", lw=0.6, color="tab:red", label="bin max")
    if lost.any():
        y0 = (np.nanmin(d) if r.size else 0.0) * 1e3
        t_lost = t[lost][:: max(1, int(lost.sum()) // 2000)]  # at most ~2000 marks
        ax_t.plot(t_lost, np.full(t_lost.size, y0), "|", ms=6, color="tab:orange", label="lost")
    ax_t.set_xlabel("send time [s]")
    ax_t.set_ylabel("delay [ms]")
    ax_t.set_title("over time")
    ax_t.legend(fontsize=8, loc="upper right")
    fig.suptitle(title, fontsize=10)
    # A fixed layout: tight_layout measures every tick label and costs seconds on long traces.
    fig.subplots_adjust(left=0.06, right=0.99, bottom=0.12, top=0.86, wspace=0.18)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
