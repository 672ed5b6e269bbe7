"""Delay-range map: the certificate's verdict against Monte-Carlo simulation on the linear plant.

For a grid of largest delays (h2^O, h2^I), with the smallest delays fixed, the map holds

* the verdict of Theorem 1 + Lemma 1 (:func:`controllers.stability.certify`), and
* the simulated behaviour of the same bounds: the predictor-observer (u = K S⁻¹ Ẑ, the paper's
  equations with the two-bound average Ω̄) on the linear model, with uniform random integer delays
  drawn independently every step, as in the paper's simulation, and a constant stiffness scale per
  seed drawn in the uncertainty band.

The simulation here is a vectorised copy of the paper's equations (all seeds at once), so that a
10 × 10 map with many seeds runs in seconds; it is the paper's delay model (y(k) = x(k - d_k^O),
applied input u(k - d_k^I)), not the packet-ordering emulator of :mod:`testbed.loop`.
"""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controllers.stability import DelayBounds, Uncertainty, certify, predictor_scaling


@dataclass(frozen=True)
class SimResult:
    """Monte-Carlo outcome of one set of delay bounds.

    Attributes:
        diverged: (n_seeds,) True where the run grew (non-finite, or the state norm over the last
            quarter exceeds the initial one).
        mean_abs_y_L: (n_seeds,) mean |y_L| over the run [m].
        final_norm: (n_seeds,) largest state norm over the last quarter of the run.
    """

    diverged: np.ndarray
    mean_abs_y_L: np.ndarray
    final_norm: np.ndarray

    @property
    def diverged_fraction(self) -> float:
        """Share of seeds that diverged."""
        return float(np.mean(self.diverged))


def _history_matrices(
    A: np.ndarray, B: np.ndarray, bounds: DelayBounds
) -> tuple[np.ndarray, np.ndarray, int]:
    """Per d^O: A^d (n_d, n, n) and the map (n_d, n, H) from [u(k-1) … u(k-H)] to Z̄ - A^d y."""
    n = A.shape[0]
    Ainv = np.linalg.inv(A)
    b = B.reshape(n)
    hist = bounds.h2_out + bounds.h2_in + 1
    ads, maps = [], []
    for d in bounds.output_delays:
        M = np.zeros((n, hist))
        for hj in (bounds.h1_in, bounds.h2_in):
            for i in range(hj):  # Φ_k(h_j): u(k - h_j + i)
                M[:, hj - i - 1] += 0.5 * np.linalg.matrix_power(Ainv, i + 1) @ b
            for i in range(d):  # Ω̄_k(d): u(k - d + i - h_j)
                M[:, d - i + hj - 1] += 0.5 * np.linalg.matrix_power(A, d - i - 1) @ b
        ads.append(np.linalg.matrix_power(A, d))
        maps.append(M)
    return np.array(ads), np.array(maps), hist


def simulate(
    A: np.ndarray,
    B: np.ndarray,
    K: np.ndarray,
    L: np.ndarray,
    bounds: DelayBounds,
    plants: list[tuple[np.ndarray, np.ndarray]],
    n_steps: int = 600,
    x0: np.ndarray | None = None,
    seed: int = 0,
    law: str = "predicted",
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
        law: ``predicted`` or ``literal``.
    """
    n = A.shape[0]
    rng = np.random.default_rng(seed)
    n_s = len(plants)
    At = np.array([p[0] for p in plants])
    Bt = np.array([np.reshape(p[1], n) for p in plants])
    S = predictor_scaling(A, bounds.h1_in, bounds.h2_in)
    Kz = (np.reshape(K, (1, n)) @ (np.linalg.inv(S) if law == "predicted" else np.eye(n))).reshape(
        n
    )
    F = S @ B.reshape(n)
    ads, maps, hist = _history_matrices(A, B, bounds)
    x0 = np.eye(n)[-1] if x0 is None else np.asarray(x0, dtype=float)
    depth = max(bounds.h2_out, 1) + 1
    xs = np.zeros((depth, n_s, n))  # xs[j] = x(k - j)
    xs[:] = x0  # the vehicle sat at x0 before the start
    u_hist = np.zeros((n_s, max(hist, bounds.h2_in + 1)))  # u_hist[:, j] = u(k - 1 - j)
    z_hat = np.zeros((n_s, n))
    sumy = np.zeros(n_s)
    final = np.zeros(n_s)
    tail = n_steps - n_steps // 4
    d_out = rng.integers(bounds.h1_out, bounds.h2_out + 1, size=(n_steps, n_s))
    d_in = rng.integers(bounds.h1_in, bounds.h2_in + 1, size=(n_steps, n_s))
    idx = np.arange(n_s)
    with np.errstate(all="ignore"):
        for k in range(n_steps):
            di = d_out[k] - bounds.h1_out
            y = xs[np.minimum(d_out[k], depth - 1), idx]
            z_bar = np.einsum("sij,sj->si", ads[di], y) + np.einsum(
                "sij,sj->si", maps[di], u_hist[:, :hist]
            )
            u = z_hat @ Kz
            z_hat = z_hat @ A.T + np.outer(u, F) + (z_bar - z_hat) @ L.T
            u_all = np.concatenate([u[:, None], u_hist], axis=1)  # u_all[:, j] = u(k - j)
            u_applied = u_all[idx, d_in[k]]
            x_next = np.einsum("sij,sj->si", At, xs[0]) + Bt * u_applied[:, None]
            xs = np.roll(xs, 1, axis=0)
            xs[0] = x_next
            u_hist = u_all[:, :-1]
            sumy += np.abs(xs[0, :, -1])
            if k >= tail:
                final = np.maximum(final, np.linalg.norm(xs[0], axis=1))
    x0n = float(np.linalg.norm(x0))
    diverged = ~np.isfinite(final) | (final > x0n)
    return SimResult(diverged=diverged, mean_abs_y_L=sumy / n_steps, final_norm=final)


@dataclass(frozen=True)
class MapCell:
    """One grid point of the delay-range map."""

    h2_out: int
    h2_in: int
    certified: bool
    beta: float
    diverged_fraction: float
    mean_abs_y_L: float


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
) -> list[MapCell]:
    """Certificate and simulation over a grid of (h2^O, h2^I); see the module docstring."""
    cells = []
    for h2o in h2_out_values:
        for h2i in h2_in_values:
            b = DelayBounds(h1_out, h2o, h1_in, h2i)
            cert = certify(A, B, K, L, b, unc, multipliers=multipliers)
            sim = simulate(A, B, K, L, b, plants, n_steps=n_steps, seed=seed)
            cells.append(
                MapCell(
                    h2o,
                    h2i,
                    cert.certified,
                    cert.beta,
                    sim.diverged_fraction,
                    float(np.median(sim.mean_abs_y_L)),
                )
            )
    return cells


def write_map(cells: list[MapCell], out: Path, title: str = "") -> tuple[Path, Path]:
    """Write ``delay_map.csv`` and ``delay_map.png`` (simulated divergence; C marks certified)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    csv_path, png_path = out / "delay_map.csv", out / "delay_map.png"
    with csv_path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            ["h2_out", "h2_in", "certified", "beta", "diverged_fraction", "median_mean_abs_y_L"]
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
                ]
            )
    hos = sorted({c.h2_out for c in cells})
    his = sorted({c.h2_in for c in cells})
    grid = np.full((len(hos), len(his)), np.nan)
    cert = np.zeros_like(grid, dtype=bool)
    for c in cells:
        i, j = hos.index(c.h2_out), his.index(c.h2_in)
        grid[i, j], cert[i, j] = c.diverged_fraction, c.certified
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
            ax.text(
                hi,
                ho,
                "C" if cert[i, j] else "·",
                ha="center",
                va="center",
                fontsize=10,
                fontweight="bold" if cert[i, j] else "normal",
            )
    fig.colorbar(im, ax=ax, label="simulated share of diverged seeds")
    ax.set_xlabel("largest input delay h2^I [steps]")
    ax.set_ylabel("largest output delay h2^O [steps]")
    ax.set_title(title or "C = certified (Theorem 1 + Lemma 1); colour = simulation")
    fig.tight_layout()
    fig.savefig(png_path, dpi=120)
    plt.close(fig)
    return csv_path, png_path


def timed_map(**kwargs) -> tuple[list[MapCell], float]:
    """:func:`delay_map` and its wall time [s]."""
    t0 = time.perf_counter()
    cells = delay_map(**kwargs)
    return cells, time.perf_counter() - t0
