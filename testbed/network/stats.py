"""Statistics of measured delays and maximum-likelihood fits of the delay models.

:func:`summarize` gives the figures of ``testbed network stats``: packets, loss rate, mean
loss-burst length, mean, p50 / p95 / p99 / max delay, lag-1 autocorrelation of successive
received delays. :func:`fit_delays` fits the distributions of :mod:`testbed.network.delays`,
two-component mixtures and two-state Markov-modulated models by maximum likelihood and ranks them
by AIC; :func:`fit_snippet` writes the ranking beside the trace's quantiles and lag-1 and the
best model as a ``[network.uplink]`` TOML table that replaces a scenario's own (the others as
comments), with an AR(1) correlation when the fitted scores are correlated and the loss as
Bernoulli or Gilbert–Elliott (simple Gilbert: 1-h = 1, 1-k = 0) when losses come in bursts;
:func:`told_bounds` suggests the bounds the controllers are told.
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

__all__ = [
    "Fit",
    "fit_delays",
    "fit_loss",
    "fit_snippet",
    "lost_tail",
    "plot",
    "summarize",
    "told_bounds",
]


def _lag1(x: np.ndarray, dot: Any = np.dot) -> float:
    if x.size < 3 or np.ptp(x) == 0:  # a constant has no autocorrelation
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
    """One fitted candidate.

    Attributes:
        model: the fitted delay model, as printed (rebuilt from its rounded TOML table).
        loglik: log-likelihood of the received delays in send order (NaN for a constant).
        aic: 2 k − 2 loglik (smaller is better; NaN for a constant).
        ks: the Kolmogorov–Smirnov distance between the delays and the model's marginal.
        n_params: number of fitted parameters k.
        quantiles: the model's p50, p95 and p99 [s] (of its marginal, exact).
        lag1: the lag-1 autocorrelation of the model's delays (from a seeded draw).
    """

    model: Any
    loglik: float
    aic: float
    ks: float
    n_params: int
    quantiles: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    lag1: float = math.nan

    @property
    def kind(self) -> str:
        """The model's kind (its ``to_dict()['kind']``)."""
        return str(self.model.to_dict()["kind"])

    @property
    def label(self) -> str:
        """A short name: the kind, with what it wraps (``ar1 lognormal``)."""
        return _label(self.model.to_dict())


def _label(d: dict[str, Any]) -> str:
    kind = d["kind"]
    if kind == "ar1":
        return f"ar1 {_label(d['marginal'])}"
    if kind == "markov":
        return f"markov {_label(d['good'])}/{_label(d['bad'])}"
    if kind == "mixture":
        return "mixture " + "+".join(_label(c) for c in d["components"])
    return str(kind)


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


def _profile(dist: Any, x: np.ndarray) -> tuple[float, tuple[float, ...]] | None:
    """MLE of a shifted model: the location by profile likelihood, the rest by scipy's MLE.

    The location is searched in [max(0, min − 3 (median − min)), min − δ]: at the minimum itself
    the likelihood of most shifted models degenerates, and so it does just below a minimum
    many delays share (delays written to the millisecond, or in whole steps), so δ is at least
    half the smallest step between distinct delays. Returns (loc, (shape, scale)), or None when
    that leaves no location >= 0 (a delay of 0 s or one step above it).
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

    distinct = np.unique(x[:: max(1, x.size // 50_000)])
    step = float(np.min(np.diff(distinct))) if distinct.size > 1 else 0.0
    high = lo_x - max(1e-6 * span, 0.5 * step)
    if high < 0:  # delays of 0 s: no floor >= 0 below them
        return None
    low = min(max(0.0, lo_x - 3 * span), high)
    res = minimize_scalar(lambda v: fit_at(v, sub)[0], bounds=(low, high), method="bounded",
                          options={"xatol": 1e-4 * span, "maxiter": 40})  # fmt: skip
    loc = float(res.x)
    return loc, fit_at(loc, x)[1]


# --- two-component families: a shared floor (loc), each component its own shape --------------
# y = delay − loc > 0. Weighted maximum likelihood of each component, in closed form for the
# lognormal (the normal of log y) and by Newton's method on the shape for the gamma.


def _family_logpdf(
    family: str, y: np.ndarray, ly: np.ndarray, theta: tuple[float, float]
) -> np.ndarray:
    """Log density of y > 0 (``ly`` = log y) under one component."""
    from scipy import special

    if family == "lognormal":
        mu, sigma = theta
        c = -math.log(sigma) - 0.5 * math.log(2 * math.pi)
        return c - ly - (ly - mu) ** 2 / (2 * sigma**2)
    a, scale = theta
    return (a - 1) * ly - y / scale - float(special.gammaln(a)) - a * math.log(scale)


def _family_fit(family: str, y: np.ndarray, ly: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    """Weighted MLE of one component (weights ``w`` >= 0) on y > 0 (``ly`` = log y).

    The sums are :func:`_dot` (no BLAS): an EM makes thousands of them.
    """
    from scipy import special

    sw = max(float(w.sum()), 1e-300)
    if family == "lognormal":
        mu = float(_dot(w, ly) / sw)
        sigma = math.sqrt(max(float(_dot(w, ly * ly) / sw) - mu * mu, 1e-12))
        return mu, max(sigma, 1e-4)
    m = float(_dot(w, y) / sw)
    s = max(math.log(m) - float(_dot(w, ly) / sw), 1e-9)
    a = (3 - s + math.sqrt((s - 3) ** 2 + 24 * s)) / (12 * s)  # the usual start, then Newton
    for _ in range(20):
        f = math.log(a) - float(special.digamma(a)) - s
        a_new = a - f / (1 / a - float(special.polygamma(1, a)))
        a = a_new if a_new > 0 else a / 2
        if abs(f) < 1e-12:
            break
    a = min(a, 1e6)
    return a, m / a


def _family_model(family: str, theta: tuple[float, float], loc: float) -> Any:
    if family == "lognormal":
        return dm.LogNormal(theta[0], theta[1], loc)
    return dm.Gamma(theta[0], theta[1], loc)


def _family_median(family: str, theta: tuple[float, float]) -> float:
    return math.exp(theta[0]) if family == "lognormal" else theta[0] * theta[1]


_EM_ITERATIONS = 200
_EM_TOL = 1e-7  # [log-likelihood per delay] the change that ends an EM


def _mixture_em(family: str, y: np.ndarray) -> tuple[Any, float, np.ndarray]:
    """Two-component EM from a split at the 85th percentile: ((w, θ_low, θ_high), loglik, resp)."""
    ly = np.log(y)
    high = (y > np.quantile(y, 0.85)).astype(float)
    resp = np.stack([1.0 - high, high], axis=1)
    prev = -math.inf
    for _ in range(_EM_ITERATIONS):
        w = np.clip(resp.mean(axis=0), 1e-6, 1.0)
        thetas = [_family_fit(family, y, ly, resp[:, k]) for k in range(2)]
        a = math.log(w[0]) + _family_logpdf(family, y, ly, thetas[0])
        b = math.log(w[1]) + _family_logpdf(family, y, ly, thetas[1])
        top = np.maximum(a, b)
        total = top + np.log(np.exp(a - top) + np.exp(b - top))
        ll = float(total.sum())
        resp = np.stack([np.exp(a - total), np.exp(b - total)], axis=1)
        if ll - prev < _EM_TOL * y.size:
            break
        prev = ll
    if _family_median(family, thetas[1]) < _family_median(family, thetas[0]):
        thetas, w, resp = thetas[::-1], w[::-1], resp[:, ::-1]
    return (float(w[1]), thetas[0], thetas[1]), ll, resp


def _markov_em(
    family: str, y: np.ndarray, start: tuple[float, Any, Any], resp: np.ndarray
) -> tuple[tuple[float, float, Any, Any], float]:
    """Baum–Welch of the two-state chain, started from the mixture's states.

    Returns ((p, r, θ_good, θ_bad), loglik of the sequence).
    """
    from testbed.network.regimes import forward_backward

    ly = np.log(y)
    bad = resp[:, 1] > 0.5
    prev_s, next_s = bad[:-1], bad[1:]
    p = float(np.clip(np.sum(~prev_s & next_s) / max(np.sum(~prev_s), 1), 1e-3, 0.5))
    r = float(np.clip(np.sum(prev_s & ~next_s) / max(np.sum(prev_s), 1), 1e-3, 0.5))
    thetas = [start[1], start[2]]
    prev = -math.inf
    for _ in range(_EM_ITERATIONS):
        logb = np.stack([_family_logpdf(family, y, ly, t) for t in thetas], axis=1)
        post, trans, ll = forward_backward(logb, p, r)
        if ll - prev < _EM_TOL * y.size:
            break
        prev = ll
        thetas = [_family_fit(family, y, ly, post[:, k]) for k in range(2)]
        p = float(np.clip(trans[0, 1] / max(trans[0].sum(), 1e-300), 1e-6, 1 - 1e-6))
        r = float(np.clip(trans[1, 0] / max(trans[1].sum(), 1e-300), 1e-6, 1 - 1e-6))
    logb = np.stack([_family_logpdf(family, y, ly, t) for t in thetas], axis=1)
    ll = forward_backward(logb, p, r)[2]
    if _family_median(family, thetas[1]) < _family_median(family, thetas[0]):
        thetas, p, r = thetas[::-1], r, p
    return (p, r, thetas[0], thetas[1]), ll


def _copula_loglik(x: np.ndarray, marginal: Any) -> tuple[float, float]:
    """(ρ, the AR(1) Gaussian copula's log-likelihood term) of ``x`` in order under a marginal.

    ρ is the lag-1 autocorrelation of the normal scores z = Φ⁻¹(F(x)); the term is
    Σ_t log N(z_t; ρ z_{t−1}, 1 − ρ²) − log N(z_t; 0, 1) over t ≥ 2 (0 when ρ is not in
    [0.1, 1)).
    """
    from scipy import special

    with np.errstate(all="ignore"):
        u = np.clip(marginal.scipy().cdf(x), 1e-9, 1 - 1e-9)
    z = special.ndtri(u)
    rho = _lag1(z, _dot)
    if not (math.isfinite(rho) and 0.1 <= rho < 1):
        return math.nan, 0.0
    rho = round(rho, 4)
    e = z[1:] - rho * z[:-1]
    one = 1 - rho**2
    term = float(np.sum(-0.5 * math.log(one) - e**2 / (2 * one) + z[1:] ** 2 / 2))
    return rho, term


def _round(value: Any) -> Any:
    if isinstance(value, float):
        return float(f"{value:.6g}")
    if isinstance(value, dict):
        return {k: _round(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_round(v) for v in value]
    return value


def _rebuilt(model: Any) -> Any:
    """The model read back from its rounded TOML table: what the printed snippet runs."""
    from testbed.network.spec import delay_from_dict

    return delay_from_dict(_round(model.to_dict()), "fit", 1.0)


def _marginal(model: Any) -> Any:
    """The distribution of one delay of a model (a Markov chain's in its stationary state)."""
    if isinstance(model, dm.AR1):
        return model.marginal
    if isinstance(model, dm.MarkovModulated):
        bad = model.p / (model.p + model.r)
        return dm.Mixture((model.good, model.bad), (1 - bad, bad))
    return model


def _candidates(x: np.ndarray) -> list[tuple[Any, int, float]]:
    """(model, k, log-likelihood of x in order) of every candidate."""
    from scipy import stats

    out: list[tuple[Any, int, float]] = []

    def iid(model: Any, k: int) -> None:
        with np.errstate(all="ignore"):
            ll = float(np.sum(model.scipy().logpdf(x)))
        if not math.isfinite(ll):
            return
        rho, term = _copula_loglik(x, model)
        if math.isfinite(rho):
            out.append((dm.AR1(model, rho), k + 1, ll + term))
        else:
            out.append((model, k, ll))

    iid(dm.Uniform(float(x.min()), float(x.max())), 2)
    iid(dm.TruncatedNormal(float(x.mean()), float(x.std())), 2)
    locs = {}
    for name, dist in (
        ("gamma", stats.gamma),
        ("lognormal", stats.lognorm),
        ("pareto", stats.lomax),
    ):
        got = _profile(dist, x)
        if got is None:  # delays of 0 s: the shifted models do not apply
            return out
        loc, (shape, scale) = got
        locs[name] = loc
        if name == "gamma":
            iid(dm.Gamma(shape, scale, loc), 3)
        elif name == "lognormal":
            iid(dm.LogNormal(math.log(scale), shape, loc), 3)
        else:
            iid(dm.ShiftedPareto(shape, scale, loc), 3)
    if x.size < 20:  # two components of their own need more than a handful of delays
        return out
    for family in ("lognormal", "gamma"):
        y = x - locs[family]
        if np.any(y <= 0):
            continue
        (w, lo, hi), _, resp = _mixture_em(family, y)
        comps = (_family_model(family, lo, locs[family]), _family_model(family, hi, locs[family]))
        iid(dm.Mixture(comps, (1 - w, w)), 6)
        (p, r, good, bad), ll = _markov_em(family, y, (w, lo, hi), resp)
        model = dm.MarkovModulated(
            _family_model(family, good, locs[family]), _family_model(family, bad, locs[family]),
            p, r,
        )  # fmt: skip
        if math.isfinite(ll):
            out.append((model, 7, ll))
    return out


def fit_delays(delay: np.ndarray, max_samples: int = 200_000, where: str = "") -> list[Fit]:
    """Maximum-likelihood fits of the candidate delay models, best (smallest AIC) first.

    The candidates: uniform, truncated normal, gamma, lognormal and shifted Pareto; two-component
    mixtures of lognormals and of gammas (a shared floor); and two-state Markov-modulated models
    of the same pairs (Baum–Welch). Each i.i.d. candidate whose normal scores have a lag-1
    autocorrelation ρ ≥ 0.1 is taken as an ``ar1`` model with that ρ (its likelihood includes the
    Gaussian copula's term). The location of the shifted models is found by profile likelihood
    below the smallest delay. A trace whose received delays are all equal gets the one
    ``constant`` model. Above ``max_samples`` received delays the fit uses the first
    ``max_samples`` (in order: the correlation needs it).

    Args:
        delay: the delays [s] in send order, NaN for a lost packet.
        max_samples: the most delays fitted.
        where: the trace's file, for messages.

    Raises:
        BadInput: when fewer than 10 delays were received.
    """
    from scipy import stats

    d = np.asarray(delay, dtype=float)
    x = d[~np.isnan(d)]
    if x.size < 10:
        raise BadInput(
            f"{where or 'trace'}: a fit needs at least 10 received delays, got {x.size}; "
            "allowed: a trace with 10 or more received packets"
        )
    x = x[:max_samples]
    if np.all(x == x[0]):
        model = dm.Constant(float(x[0]))
        q = (model.value,) * 3
        return [Fit(model, math.nan, math.nan, 0.0, 1, q, math.nan)]
    fits = []
    for raw, k, ll in _candidates(x):
        model = _rebuilt(raw)
        marginal = _marginal(model)
        with np.errstate(all="ignore"):
            ks = float(stats.kstest(x, marginal.scipy().cdf).statistic)
            q = tuple(float(v) for v in marginal.ppf(np.array([0.5, 0.95, 0.99])))
        draw = model.delays(np.random.default_rng(0), 50_000)
        fits.append(Fit(model, ll, 2 * k - 2 * ll, ks, k, q, _lag1(draw, _dot)))  # type: ignore[arg-type]
    return sorted(fits, key=lambda f: f.aic)


def lost_tail(delay: np.ndarray) -> int:
    """How many packets at the end of a trace are lost in a row (0 when the last arrived)."""
    lost = np.isnan(np.asarray(delay, dtype=float))
    arrived = np.flatnonzero(~lost)
    return int(lost.size - 1 - arrived[-1]) if arrived.size else int(lost.size)


def fit_loss(delay: np.ndarray) -> dict[str, Any] | float:
    """Loss as a Bernoulli rate, or a simple Gilbert model when the losses are bursty.

    Gilbert (1-h = 1, 1-k = 0) maximum likelihood: p = #(received → lost) / #received,
    r = #(lost → received) / #lost, over successive packets. Bernoulli when the mean burst is
    within 10 % of the Bernoulli one, 1 / (1 − rate). When the only losses are the run the trace
    ends in (:func:`lost_tail`), no burst was seen to end (r would be 0, a channel that loses
    every packet from its first loss on): that run is the end of the measurement, and the loss
    is 0.
    """
    lost = np.isnan(np.asarray(delay, dtype=float))
    rate = float(lost.mean())
    if rate == 0 or rate == 1 or lost.size < 3:
        return round(rate, 6)
    if lost_tail(delay) == lost.sum():
        return 0.0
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


def fit_snippet(
    delay: np.ndarray,
    source: str,
    fits: list[Fit],
    direction: str = "uplink",
    *,
    keep: dict[str, Any] | None = None,
    bounds: tuple[str, ...] = (),
) -> str:
    """The ranking beside the trace, and the best model as a replacement ``[network.<direction>]``.

    Args:
        delay: the trace's delays [s] in send order (NaN = lost).
        source: the trace's file (named in the first line).
        fits: :func:`fit_delays`' result, best first.
        direction: ``uplink`` or ``downlink``.
        keep: the table's other keys to keep (``rule``, ``apply``, ``duplicate``, ``compute``
            of a scenario's table); ``rule = "freshest"`` when None.
        bounds: comment lines that suggest told bounds (see :func:`told_bounds`).

    Returns:
        The TOML text: the comparison and any warning as comments, the table, the other
        candidates as commented ``delay =`` lines.
    """
    s = summarize(delay)
    best = fits[0]

    def ms(v: float) -> str:
        return f"{v * 1e3:.1f}" if math.isfinite(v) else "—"

    def num(v: float, fmt: str) -> str:
        return format(v, fmt) if math.isfinite(v) else "—"

    rows = [
        ("trace", "", "", "", *(ms(s[k]) for k in ("p50", "p95", "p99")), num(s["lag1"], ".3f"))
    ]
    for f in fits:
        rows.append((f.label, str(f.n_params), num(f.aic, ".6g"), f"{f.ks:.4f}",
                     *(ms(q) for q in f.quantiles), num(f.lag1, ".3f")))  # fmt: skip
    lines = [
        f"# testbed network fit {source}: {int(s['received'])} received delays of "
        f"{int(s['packets'])} packets.",
        "# Candidates ranked by AIC (best first; the likelihood of the delays in send order, so "
        "ar1 and markov",
        "# count their correlation); p50/p95/p99 [ms] of each model's marginal, lag1 of its "
        "draws, KS distance to the trace:",
        text_table(
            rows,
            header=("model", "k", "AIC", "KS", "p50", "p95", "p99", "lag1"),
            rule=False,
            indent="#   ",
        ),
    ]
    miss = (best.quantiles[2] - s["p99"]) / s["p99"] if s["p99"] > 0 else 0.0
    if abs(miss) > 0.2:
        near = min(fits, key=lambda f: abs(f.quantiles[2] - s["p99"]))
        lines.append(
            f"# warning: the best model's p99 ({ms(best.quantiles[2])} ms) misses the trace's "
            f"({ms(s['p99'])} ms) by {miss * 100:+.0f} % (more than 20 %): its tail is "
            f"{'lighter' if miss < 0 else 'heavier'} than measured; closest in p99: "
            f"{near.label} ({ms(near.quantiles[2])} ms), its line below."
        )
    tail = lost_tail(delay)
    if tail and tail == int(s["packets"] - s["received"]):
        lines.append(
            f"# loss: the trace's only losses are its last {tail} packets, a run no received "
            "packet ends: the end of the measurement, not a burst of the channel, so loss = 0.0."
        )
    lines += [
        f"# This REPLACES the scenario's whole [network.{direction}] table: delete that table and "
        "paste this one",
        "# in its place (TOML refuses a table declared twice)."
        + (" Its rule, apply, duplicate and compute are the scenario's own." if keep else ""),
        f"[network.{direction}]",
        f"delay = {_inline(_round(best.model.to_dict()))}",
    ]
    loss = fit_loss(delay)
    lines.append(f"loss = {_inline(loss) if isinstance(loss, dict) else loss}")
    for key, value in (keep if keep else {"rule": "freshest"}).items():
        lines.append(f"{key} = {_value(value)}")
    if len(fits) > 1:
        lines.append("# The other candidates, best first (each a `delay =` line of this table):")
    for f in fits[1:]:
        lines.append(f"# delay = {_inline(_round(f.model.to_dict()))}")
    lines += list(bounds)
    return "\n".join(lines) + "\n"


def told_bounds(
    delay: np.ndarray, fit: Fit, config: Any, direction: str, period: float, quantile: float
) -> tuple[tuple[int, int], list[str]]:
    """Told bounds [h1, h2] [steps] for a fitted channel, and the comment lines that say them.

    h1 is the channel's smallest delay in steps (its floor; floor rather than ceiling with
    ``apply = "arrival"``); h2 is the model's ``quantile`` divided by the control period, rounded
    up, and at most the schema's largest delay.

    Args:
        delay: the trace's delays [s] (NaN = lost).
        fit: the fitted model.
        config: the :class:`~testbed.network.channel.ChannelConfig` of the printed table.
        direction: ``uplink`` (``output_bounds``) or ``downlink`` (``input_bounds``).
        period: the control period T_c [s].
        quantile: the model's quantile h2 covers, in [0.5, 1).
    """
    from testbed.network.channel import DELAY_MAX, delay_bounds_steps

    h1, _ = delay_bounds_steps(config, period)
    q = float(np.asarray(_marginal(fit.model).ppf(np.array([quantile])))[0])
    if config.compute is not None and not isinstance(config.compute, str):
        q += float(np.asarray(_marginal(config.compute).ppf(np.array([quantile])))[0])
    h2 = min(max(math.ceil(q / period - 1e-9), h1), DELAY_MAX)
    d = np.asarray(delay, dtype=float)
    r = d[~np.isnan(d)]
    over = float(np.mean(np.ceil(r / period - 1e-9) > h2)) if r.size else 0.0
    key = "output_bounds" if direction == "uplink" else "input_bounds"
    unbounded = not math.isfinite(fit.model.bounds[1])
    pct = f"p{quantile * 100:g}"
    return (h1, h2), [
        f"# Told bounds at T_c = {period:g} s: set {key} = [{h1}, {h2}] in the scenario's "
        "[controller] table"
        + (" (the model is unbounded, so the scenario must state them)." if unbounded else "."),
        f"# h1 = the model's floor in steps; h2 = the model's {pct} ({q * 1e3:.1f} ms) / T_c, "
        f"rounded up{' (capped at ' + str(DELAY_MAX) + ')' if h2 == DELAY_MAX else ''}; "
        f"the trace's delays exceed h2 on {over * 100:.2f} % of its received packets.",
    ]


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
