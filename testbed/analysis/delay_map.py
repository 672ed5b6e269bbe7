"""Delay-range map: the certificate's verdict against Monte-Carlo simulation on the linear plant.

For a grid of largest delays (h2^O, h2^I), with the smallest delays fixed, the map holds

* the verdict of Theorem 1 + Lemma 1 (:func:`controllers.stability.certify`),
* optionally (``switched=True``) the verdict on the exact switched loop
  (:func:`controllers.stability.switched_lmi.certify_switched`) and the worst delay sequence found
  (:func:`controllers.stability.worst.worst_sequence`), and
* the simulated behaviour of the same bounds: the predictor-observer (u = K S⁻¹ Ẑ, the paper's
  equations with the two-bound average Ω̄) on the linear model, with uniform random integer delays
  drawn independently every step, as in the paper's simulation, and a constant stiffness scale per
  seed drawn in the uncertainty band.

The simulation here is a vectorised copy of the paper's equations (all seeds at once), so that a
10 × 10 map with many seeds runs in seconds; it is the paper's delay model (y(k) = x(k - d_k^O),
applied input u(k - d_k^I)). :func:`simulate_loop` runs the same bounds through the testbed's own
closed loop (:func:`testbed.sim.loop.run_closed_loop`, :class:`testbed.plant.LinearPlant`, the
:class:`controllers.predictor_observer.PredictorObserver` and channels with the ``delay-line``
rule, which is this delay model); the map can carry its verdict beside the fast one
(``loop``), which is how the fast simulator is validated. The fast simulator copies the loop's
start too (nothing is read before k = 0, the command is 0 until a sample within h2^O arrives, the
observer starts at Ẑ = Z̄ of it) and its stop at |y_L| > 5 m, so that with the same delay sequences
(``delays``) the two give the same trajectory up to rounding.
"""

from __future__ import annotations

import csv
import io
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controllers.base import DelayBounds, LinearModelData
from controllers.predictor_observer import PredictorObserver
from controllers.stability import DelayRanges, Uncertainty, certify, predictor_scaling
from testbed.outputs import FigureFormat, write_files
from testbed.plant.lateral_model import LateralModel
from testbed.sim.loop import DIVERGENCE_LIMIT

__all__ = [
    "MapCell",
    "SimResult",
    "delay_map",
    "simulate",
    "simulate_loop",
    "timed_map",
    "write_map",
]


@dataclass(frozen=True)
class SimResult:
    """Monte-Carlo outcome of one set of delay bounds.

    Attributes:
        diverged: (n_seeds,) True where the run grew (|y_L| beyond the loop's 5 m limit at some
            step, non-finite, or the state norm over the last quarter exceeds the initial one).
        mean_abs_y_L: (n_seeds,) mean |y_L| over the run [m].
        final_norm: (n_seeds,) largest state norm over the last quarter of the run.
        grown: (n_seeds,) the asymptotic part of ``diverged``: non-finite, or the state norm over
            the last quarter above the initial one (not a transient beyond 5 m alone); None
            when not recorded.
    """

    diverged: np.ndarray
    mean_abs_y_L: np.ndarray
    final_norm: np.ndarray
    grown: np.ndarray | None = None

    @property
    def diverged_fraction(self) -> float:
        """Share of seeds that diverged."""
        return float(np.mean(self.diverged))


def _history_matrices(
    A: np.ndarray, B: np.ndarray, bounds: DelayRanges
) -> tuple[np.ndarray, np.ndarray, int]:
    """Per d^O: A^d (n_d, n, n) and the map (n_d, n, H) from [u(k-1) … u(k-H)] to Z̄ - A^d y."""
    n = A.shape[0]
    Ainv = np.linalg.inv(A)
    b = B.reshape(n)
    hist = bounds.output.high + bounds.input.high + 1
    ads, maps = [], []
    for d in bounds.output.delays:
        M = np.zeros((n, hist))
        for hj in (bounds.input.low, bounds.input.high):
            for i in range(hj):  # Φ_k(h_j): u(k - h_j + i)
                M[:, hj - i - 1] += 0.5 * np.linalg.matrix_power(Ainv, i + 1) @ b
            for i in range(d):  # Ω̄_k(d): u(k - d + i - h_j)
                M[:, d - i + hj - 1] += 0.5 * np.linalg.matrix_power(A, d - i - 1) @ b
        ads.append(np.linalg.matrix_power(A, d))
        maps.append(M)
    return np.array(ads), np.array(maps), hist


def _state_matrices(
    A: np.ndarray, B: np.ndarray, K: np.ndarray, L: np.ndarray, bounds: DelayRanges, law: str
) -> tuple[np.ndarray, np.ndarray, int, np.ndarray, np.ndarray, np.ndarray]:
    """The state formulation's maps, read from the controller, on [u(k-1) … u(k-H)].

    Returns (A^d, the map from the history to x̄ − A^d y per d^O, H, the command's gain on x̂,
    its coefficient of u(k), and one array whose row 0 is the command's row on the history and
    rows 1… the observer model's ½ B (u(k−h1) + u(k−h2)) on it).
    """
    n = A.shape[0]
    ctl = PredictorObserver.from_gains(
        LinearModelData(A, B.reshape(n), np.zeros(n)), K, L, bounds.output, bounds.input,
        law=law, formulation="state",  # type: ignore[arg-type]
    )  # fmt: skip
    hist = max(ctl.window, bounds.output.high + bounds.input.high + 1)
    rev = slice(None, None, -1)  # the controller's window is oldest first

    def newest_first(w: np.ndarray) -> np.ndarray:
        out = np.zeros((*w.shape[:-1], hist))
        out[..., : w.shape[-1]] = w[..., rev]
        return out

    d_rows = list(bounds.output.delays)
    ads = ctl.estimate_output[d_rows]
    maps = newest_first(ctl.estimate_inputs[d_rows])
    model_u = np.vstack([newest_first(ctl.command_inputs), newest_first(ctl.model_inputs)])
    return ads, maps, hist, ctl.command_state, ctl.model_now, model_u


def simulate(
    A: np.ndarray,
    B: np.ndarray,
    K: np.ndarray,
    L: np.ndarray,
    bounds: DelayRanges,
    plants: list[tuple[np.ndarray, np.ndarray]],
    n_steps: int = 600,
    x0: np.ndarray | None = None,
    seed: int = 0,
    law: str = "s-inverse",
    delays: tuple[np.ndarray, np.ndarray] | None = None,
    formulation: str = "state",
) -> SimResult:
    """Run the predictor-observer on linear plants under random bounded delays, all seeds at once.

    Args:
        A: (n, n) the controller's model.
        B: (n,) its input vector.
        K: (1, n) gain of u = K S⁻¹ Ẑ (``law="literal"``: u = K Ẑ).
        L: (n, n) observer gain.
        bounds: delay bounds; every step draws d^O, d^I uniformly among the integers in them.
        plants: one (A_true, B_true) per seed.
        n_steps: control steps.
        x0: (n,) initial state; default 1 m lateral offset.
        seed: random seed of the delays.
        law: ``s-inverse`` (u = K S⁻¹ Ẑ) or ``literal``.
        delays: (d^O, d^I), each (n_steps, n_seeds) integers within the bounds, to replay given
            delay sequences (e.g. those of a :func:`simulate_loop` run) instead of drawing them.
        formulation: the predictor-observer's arithmetic, ``paper`` (Z with A^{-h}) or
            ``state`` (the controller's maps without A^{-h}, docs/predictor-observer-numerics.md;
            needed where the paper's loses its digits, e.g. Table 2 from h2^I ≈ 28).
    """
    n = A.shape[0]
    rng = np.random.default_rng(seed)
    n_s = len(plants)
    At = np.array([p[0] for p in plants])
    Bt = np.array([np.reshape(p[1], n) for p in plants])
    if formulation == "state":
        ads, maps, hist, Kz, F, model_u = _state_matrices(A, B, K, L, bounds, law)
    else:
        S = predictor_scaling(A, bounds.input)
        Kz = (
            np.reshape(K, (1, n)) @ (np.linalg.inv(S) if law == "s-inverse" else np.eye(n))
        ).reshape(n)
        F = S @ B.reshape(n)
        ads, maps, hist = _history_matrices(A, B, bounds)
        model_u = None
    x0 = np.eye(n)[-1] if x0 is None else np.asarray(x0, dtype=float)
    # xs[j] = x(k - j); one row more than h2^O because a held sample can be one step older.
    bo, bi = bounds.output, bounds.input
    depth = bo.high + 2
    xs = np.zeros((depth, n_s, n))
    xs[0] = x0
    u_hist = np.zeros((n_s, max(hist, bi.high + 2)))  # u_hist[:, j] = u(k - 1 - j)
    z_hat = np.zeros((n_s, n))
    sumy = np.zeros(n_s)
    final = np.zeros(n_s)
    tail = n_steps - n_steps // 4
    if delays is None:
        d_out = rng.integers(bo.low, bo.high + 1, size=(n_steps, n_s))
        d_in = rng.integers(bi.low, bi.high + 1, size=(n_steps, n_s))
    else:
        d_out, d_in = (np.asarray(d, dtype=np.int64) for d in delays)
        for name, d, lo, hi in (
            ("delays[0]", d_out, bo.low, bo.high),
            ("delays[1]", d_in, bi.low, bi.high),
        ):
            if d.shape != (n_steps, n_s) or d.min() < lo or d.max() > hi:
                raise ValueError(
                    f"{name}: must be ({n_steps}, {n_s}) integers in [{lo}, {hi}], "
                    f"got shape {d.shape}"
                )
    idx = np.arange(n_s)
    # Receiver state as in testbed.network.channel's delay-line rule: the stamp read last (-1: none
    # yet); a read before k = 0 keeps the previous one. The controller, as
    # controllers.predictor_observer, sends 0 until a sample within h2^O arrives, starts its
    # observer at Ẑ = Z̄ of that sample and runs open loop on samples older than h2^O.
    held_out = np.full(n_s, -1)
    held_in = np.full(n_s, -1)
    started = np.zeros(n_s, dtype=bool)
    a_minus_l = A - L
    exceeded = np.zeros(n_s, dtype=bool)
    with np.errstate(all="ignore"):
        for k in range(n_steps):
            # x(k) is final here: the loop's frame row k, its divergence test and its tail.
            exceeded |= ~(np.abs(xs[0, :, -1]) <= DIVERGENCE_LIMIT)
            if k >= tail:
                final = np.maximum(final, np.linalg.norm(xs[0], axis=1))
            read = k - d_out[k]
            held_out = np.where(read >= 0, read, held_out)
            d_eff = np.where(held_out >= 0, k - held_out, depth - 1)
            usable = (held_out >= 0) & (d_eff <= bo.high)
            di = np.clip(d_eff, bo.low, bo.high) - bo.low
            y = xs[np.clip(d_eff, 0, depth - 1), idx]
            z_bar = np.einsum("sij,sj->si", ads[di], y) + np.einsum(
                "sij,sj->si", maps[di], u_hist[:, :hist]
            )
            start = usable & ~started
            z_hat = np.where(start[:, None], z_bar, z_hat)
            started |= start
            if model_u is None:
                u = np.where(started, z_hat @ Kz, 0.0)
            else:  # the state formulation's command also reads the command history
                u = np.where(started, z_hat @ Kz + u_hist[:, : model_u.shape[1]] @ model_u[0], 0.0)
            z_corr = z_hat @ a_minus_l.T + z_bar @ L.T
            z_next = np.where(usable[:, None], z_corr, z_hat @ A.T) + np.outer(u, F)
            if model_u is not None:  # ½ B (u(k-h1) + u(k-h2)) from the history
                z_next = z_next + u_hist[:, : model_u.shape[1]] @ model_u[1:].T
            z_hat = np.where(started[:, None], z_next, z_hat)
            u_all = np.concatenate([u[:, None], u_hist], axis=1)  # u_all[:, j] = u(k - j)
            read_in = k - d_in[k]
            held_in = np.where(read_in >= 0, read_in, held_in)
            u_applied = np.where(
                held_in >= 0, u_all[idx, np.clip(k - held_in, 0, u_all.shape[1] - 1)], 0.0
            )
            x_next = np.einsum("sij,sj->si", At, xs[0]) + Bt * u_applied[:, None]
            sumy += np.abs(xs[0, :, -1])
            xs = np.roll(xs, 1, axis=0)
            xs[0] = x_next
            u_hist = u_all[:, :-1]
    x0n = float(np.linalg.norm(x0))
    grown = ~np.isfinite(final) | (final > x0n)
    return SimResult(
        diverged=exceeded | grown, mean_abs_y_L=sumy / n_steps, final_norm=final, grown=grown
    )


def _diverged(states: np.ndarray, x0_norm: float, stopped: bool) -> tuple[bool, float]:
    """The fast simulator's criterion on a (T, n) state history: (diverged, tail max norm)."""
    tail = states[len(states) - len(states) // 4 :]
    final = float(np.max(np.linalg.norm(tail, axis=1))) if len(tail) else float("inf")
    return bool(stopped or not np.isfinite(final) or final > x0_norm), final


def simulate_loop(
    model: LateralModel,
    K: np.ndarray,
    L: np.ndarray,
    bounds: DelayRanges,
    plants: list[LateralModel],
    n_steps: int = 600,
    seed: int = 0,
    law: str = "s-inverse",
    delays_out: list[np.ndarray] | None = None,
    formulation: str = "state",
) -> SimResult:
    """The same experiment as :func:`simulate`, through :func:`testbed.sim.loop.run_closed_loop`.

    Each seed is one run: a noiseless :class:`testbed.plant.linear.LinearPlant` starting 1 m off a
    straight road, the proposed predictor-observer with the given gains and bounds, and both
    channels with the ``delay-line`` rule and uniform delays in the bounds (drawn from the run's
    seed ``seed + i``). A run diverges when the loop stops it (|y_L| > 5 m or a non-finite value)
    or by :func:`simulate`'s criterion (largest state norm over the last quarter above the
    initial one).

    Args:
        model: the controller's nominal model.
        K: (1, n) gain of u = K S⁻¹ Ẑ (``law="literal"``: u = K Ẑ).
        L: (n, n) observer gain.
        bounds: delay ranges [steps].
        plants: one plant model per seed (same state count as ``model``).
        n_steps: control steps per run.
        seed: seed of the first run.
        law: ``s-inverse`` (u = K S⁻¹ Ẑ) or ``literal``.
        delays_out: if given, receives the drawn delays d^O and d^I, each (n_steps, n_seeds)
            (the ``delay`` column of the channel logs; a run stopped early repeats its sequence),
            for replay in :func:`simulate`.
        formulation: the predictor-observer's arithmetic, ``paper`` or ``state``.
    """
    from testbed.network.channel import ChannelConfig
    from testbed.network.delays import Uniform
    from testbed.plant.linear import InitialCondition, LinearPlant, SensorNoise
    from testbed.plant.road import straight
    from testbed.sim.loop import run_closed_loop

    ctl_law = law
    idx = list(model.state_indices)
    names = ["beta", "r", "psi_L", "y_L"]
    cols = [names[i] for i in idx]
    up = ChannelConfig(
        Uniform(bounds.output.low, bounds.output.high, unit="steps"), rule="delay-line"
    )
    down = ChannelConfig(
        Uniform(bounds.input.low, bounds.input.high, unit="steps"), rule="delay-line"
    )
    length = model.v * model.dt * n_steps + 50.0
    div, mean_y, final, d_o, d_i = [], [], [], [], []
    for i, pm in enumerate(plants):
        plant = LinearPlant(pm, straight(total=length), SensorNoise((0.0,) * 4), InitialCondition())
        ctl = PredictorObserver.from_gains(
            LinearModelData.of(model), K, L, bounds.output, bounds.input, law=ctl_law,
            formulation=formulation,  # type: ignore[arg-type]
        )  # fmt: skip
        log = run_closed_loop(plant, ctl, up, down, n_steps, seed=seed + i, state_indices=idx)
        states = log.frame[cols].to_numpy()
        d, f = _diverged(states, 1.0, log.diverged or len(states) < n_steps)
        div.append(d)
        final.append(f)
        mean_y.append(float(np.mean(np.abs(log.frame["y_L"].to_numpy()))))
        # A run the loop stopped early has fewer packets: its sequence is repeated to n_steps.
        d_o.append(np.resize(log.uplink["delay"].to_numpy(), n_steps))
        d_i.append(np.resize(log.downlink["delay"].to_numpy(), n_steps))
    if delays_out is not None:
        delays_out.extend(np.array(d).T for d in (d_o, d_i))
    return SimResult(np.array(div), np.array(mean_y), np.array(final))


@dataclass(frozen=True)
class MapCell:
    """One grid point of the delay-range map.

    Attributes:
        h2_out: largest output delay [steps].
        h2_in: largest input delay [steps].
        certified: the certificate's verdict.
        beta: certified decay rate (NaN when not certified).
        diverged_fraction: share of diverged seeds in the fast simulator.
        mean_abs_y_L: median over seeds of the mean |y_L| [m].
        loop_diverged_fraction: the same share in :func:`simulate_loop` (NaN when not run).
        loop_agrees: whether the fast simulator, replaying the loop's delay sequences on the same
            plants, gives every loop seed the same divergence verdict (None when not run).
        grown_fraction: share of seeds in the fast simulator whose state grew (tail norm above
            the initial one, or non-finite): ``diverged_fraction`` without the runs that only
            crossed the 5 m limit in a transient.
        switched_certified: the switched-loop certificate's verdict (None when not run).
        switched_beta: its decay rate (NaN when not certified or not run).
        worst_rho: ρ^{1/p} of the worst delay sequence found (NaN when not run).
    """

    h2_out: int
    h2_in: int
    certified: bool
    beta: float
    diverged_fraction: float
    mean_abs_y_L: float
    loop_diverged_fraction: float = float("nan")
    loop_agrees: bool | None = None
    grown_fraction: float = float("nan")
    switched_certified: bool | None = None
    switched_beta: float = float("nan")
    worst_rho: float = float("nan")


def delay_map(
    A: np.ndarray,
    B: np.ndarray,
    K: np.ndarray,
    L: np.ndarray,
    h1_out: int,
    h1_in: int,
    h2_out_values: list[int],
    h2_in_values: list[int],
    unc: Uncertainty | None,
    plants: list[tuple[np.ndarray, np.ndarray]],
    n_steps: int = 600,
    multipliers: str = "identity",
    seed: int = 0,
    law: str = "s-inverse",
    loop: tuple[LateralModel, list[LateralModel]] | None = None,
    progress: Callable[[int, int], None] | None = None,
    formulation: str = "state",
    switched: bool = False,
) -> list[MapCell]:
    """Certificate and simulation over a grid of (h2^O, h2^I); see the module docstring.

    Args:
        A: (n, n) the controller's model.
        B: (n,) its input vector.
        K: (1, n) gain.
        L: (n, n) observer gain.
        h1_out: the fixed smallest output delay [steps].
        h1_in: the fixed smallest input delay [steps].
        h2_out_values: the grid of largest output delays [steps].
        h2_in_values: the grid of largest input delays [steps].
        unc: model uncertainty of the certificate, None for none.
        plants: (A, B) per Monte-Carlo seed for the fast simulator.
        n_steps: control steps per run.
        multipliers: of the certificate (``identity`` or ``diagonal``).
        seed: delay seed of the fast simulator and first run seed of the loop.
        law: ``s-inverse`` (u = K S⁻¹ Ẑ) or ``literal``, for certificate and simulations.
        loop: (controller model, plant models) to also run :func:`simulate_loop` in every cell.
        progress: called with (cells done, cells in all) after each cell.
        formulation: the simulated predictor-observer's arithmetic (``paper`` or ``state``);
            the certificate does not depend on it (docs/predictor-observer-numerics.md).
        switched: also certify the exact switched loop (nominal plant) in every cell and search
            its worst delay sequence (exhaustive to period 2, local search to 6); the LMI grows
            fast with h2^O + h2^I (docs/certificate.md).
    """
    cells = []
    n_cells = len(h2_out_values) * len(h2_in_values)
    for h2o in h2_out_values:
        for h2i in h2_in_values:
            b = DelayRanges(DelayBounds(h1_out, h2o), DelayBounds(h1_in, h2i))
            cert = certify(A, B, K, L, b, unc, law=law, multipliers=multipliers, diagnose=False)
            sim = simulate(
                A, B, K, L, b, plants, n_steps=n_steps, seed=seed, law=law,
                formulation=formulation,
            )  # fmt: skip
            loop_frac, agrees = float("nan"), None
            if loop is not None:
                drawn: list[np.ndarray] = []
                res = simulate_loop(
                    loop[0], K, L, b, loop[1], n_steps, seed, law, drawn, formulation
                )
                loop_frac = res.diverged_fraction
                # The loop's own delay draws replayed in the fast simulator, seed by seed.
                twin = simulate(
                    A, B, K, L, b, plants[: len(loop[1])], n_steps, law=law,
                    delays=tuple(drawn), formulation=formulation,
                )  # fmt: skip
                agrees = bool(np.array_equal(twin.diverged, res.diverged))
            sw_ok, sw_beta, worst = None, float("nan"), float("nan")
            if switched:
                sw_ok, sw_beta, worst = _switched_cell(A, B, K, L, b, law, formulation)
            cells.append(
                MapCell(
                    h2o,
                    h2i,
                    cert.certified,
                    cert.beta,
                    sim.diverged_fraction,
                    float(np.median(sim.mean_abs_y_L)),
                    loop_frac,
                    agrees,
                    float(np.mean(sim.grown)),
                    sw_ok,
                    sw_beta,
                    worst,
                )
            )
            if progress is not None:
                progress(len(cells), n_cells)
    return cells


def _switched_cell(
    A: np.ndarray,
    B: np.ndarray,
    K: np.ndarray,
    L: np.ndarray,
    b: DelayRanges,
    law: str,
    formulation: str,
) -> tuple[bool, float, float]:
    """(certified, β, worst ρ found) of the exact switched loop of one cell."""
    from controllers.stability.switched import switched_loop
    from controllers.stability.switched_lmi import certify_switched
    from controllers.stability.worst import worst_sequence

    n = A.shape[0]
    ctl = PredictorObserver.from_gains(
        LinearModelData(A, np.reshape(B, n), np.zeros(n)),
        K,
        L,
        b.output,
        b.input,
        law=law,  # type: ignore[arg-type]
        formulation=formulation,  # type: ignore[arg-type]
    )
    sw = switched_loop(ctl)
    cert = certify_switched(sw)
    worst = worst_sequence(sw, period=2, local_period=6, P=None if cert.P is None else cert.P[0])
    return cert.certified, cert.beta, worst.rho


def write_map(
    cells: list[MapCell], out: Path, title: str = "", fmt: FigureFormat = "png"
) -> tuple[Path, Path]:
    """Write ``delay_map.csv`` and ``delay_map.<fmt>`` (simulated divergence; C marks certified).

    ``fmt`` is one of :data:`~testbed.outputs.FIGURE_FORMATS` (png at 300 dpi); returns the
    two paths.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    csv_path, fig_path = out / "delay_map.csv", out / f"delay_map.{fmt}"
    with io.StringIO(newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "h2_out",
                "h2_in",
                "certified",
                "beta",
                "diverged_fraction",
                "median_mean_abs_y_L",
                "loop_diverged_fraction",
                "loop_agrees",
                "grown_fraction",
                "switched_certified",
                "switched_beta",
                "worst_rho",
            ]
        )
        for c in cells:
            w.writerow(
                [
                    c.h2_out,
                    c.h2_in,
                    int(c.certified),
                    f"{c.beta:.6g}",
                    f"{c.diverged_fraction:.4g}",
                    f"{c.mean_abs_y_L:.6g}",
                    "" if np.isnan(c.loop_diverged_fraction) else f"{c.loop_diverged_fraction:.4g}",
                    "" if c.loop_agrees is None else int(c.loop_agrees),
                    f"{c.grown_fraction:.4g}",
                    "" if c.switched_certified is None else int(c.switched_certified),
                    "" if np.isnan(c.switched_beta) else f"{c.switched_beta:.6g}",
                    "" if np.isnan(c.worst_rho) else f"{c.worst_rho:.6g}",
                ]
            )
        table = fh.getvalue()
    hos = sorted({c.h2_out for c in cells})
    his = sorted({c.h2_in for c in cells})
    grid = np.full((len(hos), len(his)), np.nan)
    cert = np.zeros_like(grid, dtype=bool)
    sw = np.zeros_like(grid, dtype=bool)
    grows = np.zeros_like(grid, dtype=bool)
    layered = any(c.switched_certified is not None for c in cells)
    for c in cells:
        i, j = hos.index(c.h2_out), his.index(c.h2_in)
        grid[i, j], cert[i, j] = c.diverged_fraction, c.certified
        sw[i, j] = bool(c.switched_certified)
        grows[i, j] = bool(c.worst_rho > 1)
    fig, ax = plt.subplots(figsize=(6.4, 5.0))
    im = ax.imshow(
        grid,
        origin="lower",
        cmap="RdYlGn_r",
        vmin=0,
        vmax=1,
        aspect="auto",
        extent=(his[0] - 0.5, his[-1] + 0.5, hos[0] - 0.5, hos[-1] + 0.5),
    )
    for i, ho in enumerate(hos):
        for j, hi in enumerate(his):
            if not layered:
                mark = "C" if cert[i, j] else "·"
            elif cert[i, j]:
                mark = "C" if sw[i, j] else "T"
            else:
                mark = "S" if sw[i, j] else ("×" if grows[i, j] else "·")
            ax.text(
                hi,
                ho,
                mark,
                ha="center",
                va="center",
                fontsize=10,
                fontweight="bold" if mark != "·" else "normal",
            )
    from matplotlib.lines import Line2D

    from testbed.review.report import figure_writer

    fig.colorbar(im, ax=ax, label="simulated share of diverged seeds")
    ax.set_xticks(his)
    ax.set_yticks(hos)
    ax.set_xlabel(r"largest input delay $h_2^I$ [steps]")
    ax.set_ylabel(r"largest output delay $h_2^O$ [steps]")
    ax.set_title(title or "proven (letters) against simulated (colour)", fontsize=10)
    # The map's own key, below the axes where it covers no cell.
    if layered:
        marks = (
            ("$C$", "both certified"),
            ("$T$", "Theorem 1 only"),
            ("$S$", "switched loop only"),
            ("$×$", "growing sequence found"),
        )
    else:
        marks = (("$C$", "certified: Theorem 1 + Lemma 1 hold"),)
    key = [
        Line2D([], [], ls="none", marker=m, color="k", markersize=8, label=text)
        for m, text in marks
    ]
    key.append(
        Line2D([], [], ls="none", marker=".", color="k", markersize=3, label="not certified")
    )
    fig.legend(handles=key, loc="lower center", ncol=len(key), fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    # Both files are renamed into place once both are written: no half-written map.
    try:
        write_files(
            {
                csv_path: lambda tmp: tmp.write_text(table, newline=""),
                fig_path: figure_writer(fig, dpi=300),
            }
        )
    finally:
        plt.close(fig)
    return csv_path, fig_path


def timed_map(**kwargs) -> tuple[list[MapCell], float]:
    """:func:`delay_map` and its wall time [s]."""
    t0 = time.perf_counter()
    cells = delay_map(**kwargs)
    return cells, time.perf_counter() - t0
