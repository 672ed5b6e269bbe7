r"""``testbed certify``: check Theorem 1 + Lemma 1 for a scenario's (or explicit) gains and bounds.

Examples::

    testbed certify paper-sim
    testbed certify --vehicle hatchback --gains paper-sim --speed 5 --states 4 \\
        --output-delay 4 7 --input-delay 3 5 --uncertainty 0.1

The model uncertainty is a ± band on both cornering stiffnesses together (``--uncertainty 0.1`` is
±10 %): (ΔA, ΔB) = δ·band·(c_f ∂/∂c_f + c_r ∂/∂c_r)(A, B), |δ| ≤ 1, widened to a full block
(:meth:`controllers.stability.Uncertainty.from_directions`). The derivatives are central
differences of the discretised model.

``--method switched`` certifies the exact closed loop instead (linear plant, the controller's own
matrices, the paper's delay-line model) as a switched linear system ξ(k+1) = M(d^O_k, d^I_k) ξ(k):
a quadratic Lyapunov function common to every delay pair (``--lyapunov mode-dependent``: one per
pair) bounds the decay under every delay sequence in the bounds. With ``--uncertainty`` (and
``--speed-band``) the plant takes the vertices of the box c_f, c_r ± band, v ± speed band and its
centre, and one P must hold for all of them. ``--worst`` searches the delay sequences for the
slowest decay (exhaustive to ``--period`` within the relative tolerance ``--worst-tol``, local
search to ``--local-period``) and prints "proven <= beta, found >= rho" with the sequence and what
the search established (exhaustive, within the tolerance, or the bracket closed). See
docs/certificate.md.

Writes ``certificate.json`` (verdict, β, margin, reason, μ_i per d^O; for ``switched`` the size of
the system and the worst sequence) to ``--out DIR``. A certified ``switched`` certificate of the
nominal plant also writes ``proof.json``: what the proof is about (A, B, K, L, the delay bounds,
the law and the formulation, every number as the exact rational its text denotes) and its
Lyapunov matrix P. ``testbed certify --check DIR`` checks it without trusting the tool: it
rebuilds every mode matrix M_i from those data in exact rational arithmetic and decides P ≻ 0 and
β²P − M_iᵀ P M_i ≻ 0 for every mode exactly (Sylvester's criterion), no solver, no floating
point (controllers/stability/exact.py; docs/certificate.md, "Checking a certificate"). Its size
limit is the switched certificate's: N <= 40 and at most 200 matrix inequalities (a larger
proof.json is exit 2, refused before any arithmetic).

The switched system is refused up front beyond N = 40 states or 200 matrix inequalities, and
``--worst`` beyond 1 GB of stored products (the size and the limit are said); the LMI solves run
in a child process, one progress line each, the worst search prints a line per period, so that
Ctrl-C ends the command within a second or two (exit 130).

Exit codes: 0 when the question was answered, certified or not (the verdict is printed and in
``certificate.json``); 1 when a map finds a certified cell that diverged in simulation, or when
``--check`` finds that the proof does not hold; 2 for bad input (also a proof beyond the exact
check's size limit); 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any, get_args

import numpy as np

from controllers.base import DelayBounds
from controllers.stability import Certificate, DelayRanges, Uncertainty, certify
from controllers.stability.lemma1 import Multipliers
from controllers.stability.switched_lmi import Lyapunov
from testbed.cli import plain_help
from testbed.cli.options import add_format, add_set, float_in, int_in
from testbed.config.schema import (
    DELAY_MAX,
    DURATION_MAX,
    FORMULATIONS,
    LAWS,
    SEEDS_MAX,
    SPEED_MAX,
)
from testbed.errors import BadInput
from testbed.outputs import check_out_dir, default_dir, write_text
from testbed.params import GainSet, LateralParams, load_gains, load_vehicle
from testbed.plant.lateral_model import LateralModel
from testbed.sim import build

__all__ = ["register"]

# Control steps of one simulated run of the delay map: as long as the longest scenario (at 0.05 s).
STEPS_MAX = int(DURATION_MAX / 0.05)

# The file of a certificate directory that ``--check`` reads.
PROOF_FILE = "proof.json"


@dataclass(frozen=True)
class Problem:
    """Everything a certificate or a design needs.

    Attributes:
        name: label for output directories.
        lateral: the controller's nominal lateral parameters.
        speed: [m/s].
        n_states: 3 or 4.
        dt: control period [s].
        gains: the gain set (K, L used).
        bounds: delay bounds [steps].
        band: relative band on the cornering stiffnesses (0 for none).
        law: ``s-inverse`` (u = K S⁻¹ Ẑ) or ``literal``.
    """

    name: str
    lateral: LateralParams
    speed: float
    n_states: int
    dt: float
    gains: GainSet
    bounds: DelayRanges
    band: float
    law: str = "s-inverse"

    def __post_init__(self) -> None:
        if not (np.isfinite(self.band) and 0 <= self.band < 1):
            raise BadInput(f"uncertainty: relative band must be in [0, 1), got {self.band}")
        if self.gains.n_states != self.n_states:
            raise BadInput(
                f"gains: set {self.gains.name!r} has n_states = {self.gains.n_states}, "
                f"the model has {self.n_states}"
            )
        if self.law not in LAWS:
            raise BadInput(f"law: got {self.law!r}; allowed: {', '.join(LAWS)}")

    @property
    def model(self) -> LateralModel:
        """The controller's discrete model."""
        return LateralModel.from_params(self.lateral, self.dt, self.speed, self.n_states)

    def uncertainty(self) -> Uncertainty:
        """The stiffness-band uncertainty (γ = band)."""
        m = self.model
        if self.band == 0:
            return Uncertainty.none(m.n_states, 1)
        dA, dB = stiffness_directions(self.lateral, self.dt, self.speed, self.n_states)
        return Uncertainty.from_directions(dA, dB, self.band)

    def plants(self, n_seeds: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
        """Linear plants with one stiffness scale per seed, uniform in [1 - band, 1 + band]."""
        out = []
        for s in _scales(self, n_seeds, seed):
            mm = _plant_model(self, s)
            out.append((np.array(mm.A), np.array(mm.B)))
        return out


def stiffness_directions(
    p: LateralParams, dt: float, v: float, n_states: int, rel: float = 1e-4
) -> tuple[np.ndarray, np.ndarray]:
    """(c_f ∂/∂c_f + c_r ∂/∂c_r) of the discrete (A, B): the change per unit relative stiffness.

    Returns:
        dA (n, n) and dB (n,), by central differences with relative step ``rel``.
    """

    def ab(scale: float) -> tuple[np.ndarray, np.ndarray]:
        q = dataclasses.replace(p, c_f=p.c_f * scale, c_r=p.c_r * scale)
        m = LateralModel.from_params(q, dt, v, n_states)
        return np.array(m.A), np.array(m.B)

    (a1, b1), (a0, b0) = ab(1 + rel), ab(1 - rel)
    return (a1 - a0) / (2 * rel), (b1 - b0) / (2 * rel)


def add_problem_arguments(parser: argparse.ArgumentParser) -> None:
    """Options shared by ``certify`` and ``design``."""
    parser.add_argument("scenario", nargs="?", help="shipped scenario name or TOML path")
    add_set(parser)
    parser.add_argument("--vehicle", default=None, help="vehicle set (hatchback, cs55 or path)")
    parser.add_argument("--gains", default=None, help="gain set (paper-sim, paper-field or path)")
    parser.add_argument("--speed", type=float_in(0.0, SPEED_MAX), default=None, help="speed [m/s]")
    parser.add_argument("--states", type=int, default=None, choices=(3, 4), help="model states")
    parser.add_argument(
        "--dt", type=float_in(0.0, 1.0), default=None, help="control period [s] (0.05)"
    )
    parser.add_argument(
        "--output-delay",
        type=int_in(0, DELAY_MAX),
        nargs=2,
        metavar=("H1", "H2"),
        default=None,
        help="output (sensor -> cloud) delay bounds h1^O h2^O [steps]; default the scenario's",
    )
    parser.add_argument(
        "--input-delay",
        type=int_in(0, DELAY_MAX),
        nargs=2,
        metavar=("H1", "H2"),
        default=None,
        help="input (cloud -> actuator) delay bounds h1^I h2^I [steps]; default the scenario's",
    )
    parser.add_argument(
        "--uncertainty", type=float, default=0.0, help="relative band on c_f, c_r (0.1 = ±10 %%)"
    )
    parser.add_argument(
        "--law",
        choices=LAWS,
        default=None,
        help="control law: s-inverse (u = K S^-1 Z, the default) or "
        "literal (u = K Z, the paper's printed law)",
    )
    parser.add_argument(
        "--formulation",
        choices=FORMULATIONS,
        default="state",
        help="arithmetic of the predictor-observer simulated by --map and certified by --method "
        "switched: state (the default: the paper's commands without A^-h) or paper (Z with "
        "A^-h, as printed); Theorem 1 itself does not depend on it",
    )
    parser.add_argument(
        "--multipliers",
        choices=get_args(Multipliers),
        default="identity",
        help="identity: Lemma 1 as printed (default); diagonal: one scale per uncertainty "
        "channel, less conservative (analysis only)",
    )
    parser.add_argument("--out", type=Path, default=None, help="output directory")


def problem_from_args(args: argparse.Namespace) -> Problem:
    """Resolve a scenario and/or explicit options to a :class:`Problem` (explicit options win)."""
    lateral, speed, n_states, dt, gains, bo, bi, law = (
        None,
        None,
        None,
        0.05,
        None,
        None,
        None,
        None,
    )
    name = "explicit"
    if args.settings and not args.scenario:
        raise BadInput(
            f"--set {args.settings[0]}: sets a key of a scenario; give a SCENARIO "
            "(or the option of the same name: --vehicle, --gains, --speed, ...)"
        )
    if args.scenario:
        from testbed.config import load_scenario

        sc = build.check(load_scenario(args.scenario, args.settings))
        name = sc.name
        lateral, speed, n_states, dt, gains = (
            sc.controller.model.lateral,
            sc.plant.speed,
            sc.controller.n_states,
            sc.network.control_period,
            sc.controller.gains,
        )
        bo = (sc.controller.output_bounds.low, sc.controller.output_bounds.high)
        bi = (sc.controller.input_bounds.low, sc.controller.input_bounds.high)
        law = sc.controller.law
    if args.vehicle:
        lateral = load_vehicle(args.vehicle).lateral
    if lateral is None:
        raise BadInput("vehicle: give a SCENARIO or --vehicle (hatchback, cs55 or a TOML path)")
    if args.gains:
        gains = load_gains(args.gains)
    if gains is None:
        raise BadInput("gains: give a SCENARIO or --gains (paper-sim, paper-field or a path)")
    speed = args.speed if args.speed is not None else (speed if speed is not None else lateral.v)
    if not (np.isfinite(speed) and speed > 0):
        raise BadInput(f"speed: must be > 0 m/s, got {speed}")
    n_states = args.states or n_states or gains.n_states
    dt = args.dt if args.dt is not None else dt
    if not (np.isfinite(dt) and dt > 0):
        raise BadInput(f"dt: must be > 0 s, got {dt}")
    bo = tuple(args.output_delay) if args.output_delay else bo
    bi = tuple(args.input_delay) if args.input_delay else bi
    for flag, b in (("--output-delay", bo), ("--input-delay", bi)):
        if b is not None and b[1] > DELAY_MAX:
            raise BadInput(f"{flag}: h2 must be <= {DELAY_MAX} steps, got {b[1]}")
    if bo is None or bi is None:
        raise BadInput(
            "output-delay, input-delay: give a SCENARIO or both --output-delay H1 H2 "
            "and --input-delay H1 H2"
        )
    bounds = DelayRanges(_bounds("--output-delay", bo), _bounds("--input-delay", bi))
    law = args.law or law or "s-inverse"
    prob = Problem(
        name,
        lateral,
        float(speed),
        int(n_states),
        float(dt),
        gains,
        bounds,
        float(args.uncertainty),
        law,
    )
    # The predictor needs A^-1 (controllers.stability refuses cond(A) > 1e12): at a very low
    # speed the discrete model's A is numerically singular, which is the speed's fault.
    if np.linalg.cond(prob.model.A) > 1e12:
        raise BadInput(
            f"speed: at {speed:g} m/s (dt {dt:g} s) the model's A is singular or nearly so and "
            "the predictor needs A^-1; allowed: a higher speed"
        )
    return prob


def _bounds(flag: str, b: tuple[int, int]) -> DelayBounds:
    """The bounds (h1, h2) [steps] given for ``flag`` (or read from the scenario)."""
    try:
        return DelayBounds(*b)
    except ValueError as exc:
        raise BadInput(str(exc), source=flag) from None


def lqr_gain(prob: Problem, weights: list[float]) -> np.ndarray:
    """The discrete LQR gain (1, n) of the problem's model for ``--lqr Q_1 … Q_n R``.

    Raises:
        ValueError: naming ``lqr`` when the count is not n + 1 or a weight is invalid.
    """
    from controllers.base import LinearModelData
    from controllers.lqr import dlqr_gain

    n = prob.n_states
    if len(weights) != n + 1:
        raise BadInput(
            f"give {n + 1} numbers (diagonal Q of the {n} states, then R), got {len(weights)}",
            source="--lqr",
        )
    try:
        k = dlqr_gain(LinearModelData.of(prob.model), np.array(weights[:n]), float(weights[n]))
    except ValueError as exc:
        raise BadInput(str(exc), source="--lqr") from None
    return k[None, :]


def run_certificate(
    prob: Problem,
    multipliers: str = "identity",
    K: np.ndarray | None = None,
    L: np.ndarray | None = None,
) -> Certificate:
    """Certificate of a problem (its gains unless K, L are given)."""
    m = prob.model
    return certify(
        m.A,
        m.B,
        prob.gains.K if K is None else K,
        prob.gains.L if L is None else L,
        prob.bounds,
        prob.uncertainty(),
        law=prob.law,
        multipliers=multipliers,
    )


def problem_dict(prob: Problem, multipliers: str) -> dict:
    """JSON-ready record of a problem."""
    b = prob.bounds
    return {
        "name": prob.name,
        "speed": prob.speed,
        "n_states": prob.n_states,
        "dt": prob.dt,
        "gains": prob.gains.name,
        "output_delay": [b.output.low, b.output.high],
        "input_delay": [b.input.low, b.input.high],
        "uncertainty_band": prob.band,
        "law": prob.law,
        "multipliers": multipliers,
    }


def certificate_dict(prob: Problem, cert: Certificate, multipliers: str) -> dict:
    """JSON-ready record of a certificate."""
    return {
        "problem": problem_dict(prob, multipliers),
        "certified": cert.certified,
        "beta": None if not cert.certified else cert.beta,
        "margin": cert.margin,
        "reason": cert.reason,
        "max_eig": None if not np.isfinite(cert.max_eig) else cert.max_eig,
        "spectral_radius": cert.spectral_radius,
        "channels": {str(k): list(v) for k, v in cert.channels.items()},
        "mu": {str(k): v for k, v in cert.mu.items()},
        "n_solves": cert.n_solves,
        "seconds": cert.seconds,
    }


def out_dir(args: argparse.Namespace, prob: Problem, what: str) -> Path:
    """``--out`` or a new directory under runs/ (never one that exists already).

    Not created here: the atomic writes of :mod:`testbed.outputs` create it with its first file,
    so that work that fails or is interrupted leaves no empty directory behind.
    """
    return Path(args.out) if args.out is not None else default_dir(what, prob.name)


def check_out(args: argparse.Namespace) -> None:
    """Refuse an ``--out`` that cannot be written, before any work (it may hold earlier results)."""
    if args.out is not None:
        check_out_dir(args.out, accept=lambda _: True)


def _map_progress(done: int, total: int) -> None:
    """One stderr line per tenth of the map (and at the end)."""
    if done == total or done % max(total // 10, 1) == 0:
        print(f"  delay map: {done}/{total} cells", file=sys.stderr, flush=True)


def _map(args: argparse.Namespace, prob: Problem, K: np.ndarray) -> int:
    from testbed.analysis.delay_map import timed_map, write_map

    b = prob.bounds
    n_o, n_i = args.map
    if n_o < 1 or n_i < 1:
        raise BadInput(f"map: grid sizes must be >= 1, got {n_o} {n_i}")
    if args.seeds < 1 or not 0 <= args.loop_seeds <= args.seeds:
        raise BadInput(
            f"seeds, loop-seeds: need seeds >= 1 and 0 <= loop-seeds <= seeds, "
            f"got {args.seeds}, {args.loop_seeds}"
        )
    m = prob.model
    loop = None
    if args.loop_seeds:
        # The same stiffness scales as the fast simulator's first loop-seeds plants.
        loop = (m, [_plant_model(prob, a) for a in _scales(prob, args.seeds)[: args.loop_seeds]])
    cells, secs = timed_map(
        A=m.A,
        B=m.B,
        K=K,
        L=prob.gains.L,
        h1_out=b.output.low,
        h1_in=b.input.low,
        h2_out_values=list(range(b.output.low, b.output.low + n_o)),
        h2_in_values=list(range(b.input.low, b.input.low + n_i)),
        unc=prob.uncertainty(),
        plants=prob.plants(args.seeds),
        n_steps=args.steps,
        multipliers=args.multipliers,
        law=prob.law,
        loop=loop,
        progress=_map_progress,
        formulation=args.formulation,
        switched=args.method == "switched",
    )
    d = out_dir(args, prob, "delay-map")
    gains = (
        prob.gains.name
        if args.lqr is None
        else f"dlqr Q = diag({', '.join(f'{q:g}' for q in args.lqr[:-1])}), R = {args.lqr[-1]:g}"
    )
    # The controller the map is of: the predictor-observer, its law, formulation and gains.
    title = (
        f"proposed ({prob.law}, {args.formulation}), gains {gains}\n"
        f"$h_1^O$ = {b.output.low}, $h_1^I$ = {b.input.low} steps, "
        f"stiffness band ±{100 * prob.band:g} %"
    )
    csv_path, fig_path = write_map(cells, d, title, args.format)
    unsound = [c for c in cells if c.certified and c.diverged_fraction > 0]
    sw_unsound = []
    if args.method == "switched":
        # The switched certificate bounds the decay rate, not the overshoot: its contradictions
        # are a state that grew or a sequence found above β, not a transient beyond 5 m.
        sw_unsound = [
            c
            for c in cells
            if c.switched_certified and (c.grown_fraction > 0 or c.worst_rho > c.switched_beta)
        ]
        transient = [
            c for c in cells if c.switched_certified and c.diverged_fraction > c.grown_fraction
        ]
        print(
            f"switched loop: {sum(bool(c.switched_certified) for c in cells)}/{len(cells)} cells "
            f"certified ({sum(bool(c.switched_certified) and not c.certified for c in cells)} "
            f"beyond Theorem 1), {sum(c.worst_rho > 1 for c in cells)} with a growing delay "
            f"sequence found, {len(sw_unsound)} certified-but-grown, {len(transient)} certified "
            f"with a transient beyond 5 m"
        )
    print(
        f"{sum(c.certified for c in cells)}/{len(cells)} cells certified, "
        f"{sum(c.diverged_fraction > 0 for c in cells)} with a diverged seed, "
        f"{len(unsound)} certified-but-diverged; {secs:.1f} s"
    )
    if loop is not None:
        same = sum(bool(c.loop_agrees) for c in cells)
        print(
            f"testbed.sim.loop ({args.loop_seeds} seeds per cell): "
            f"{sum(c.loop_diverged_fraction > 0 for c in cells)} cells with a diverged seed; "
            f"replaying its delays, the fast simulator agrees seed by seed in {same}/{len(cells)}"
        )
    print(f"wrote {csv_path} and {fig_path}")
    print(f"open the map with: xdg-open {fig_path}")
    return 1 if unsound or sw_unsound else 0


def _scales(prob: Problem, n_seeds: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(1 - prob.band, 1 + prob.band, size=n_seeds)


def _plant_model(prob: Problem, scale: float) -> LateralModel:
    p = dataclasses.replace(
        prob.lateral, c_f=prob.lateral.c_f * scale, c_r=prob.lateral.c_r * scale
    )
    return LateralModel.from_params(p, prob.dt, prob.speed, prob.n_states)


def vertex_plants(prob: Problem, speed_band: float) -> list[tuple[str, LateralModel]]:
    """The plant models of the parameter box: its centre, then its vertices.

    The box is c_f, c_r each ± ``prob.band`` (independently) and the speed ± ``speed_band``
    (relative); the controller keeps the nominal model.
    """
    if not (np.isfinite(speed_band) and 0 <= speed_band < 1):
        raise BadInput(f"speed-band: relative band must be in [0, 1), got {speed_band}")
    out = [("centre", prob.model)]
    bands = [(1 - prob.band, 1 + prob.band)] if prob.band else [(1.0,)]
    speeds = (1 - speed_band, 1 + speed_band) if speed_band else (1.0,)
    for sf in bands[0]:
        for sr in bands[0]:
            for sv in speeds:
                if (sf, sr, sv) == (1.0, 1.0, 1.0):
                    continue
                q = dataclasses.replace(
                    prob.lateral, c_f=prob.lateral.c_f * sf, c_r=prob.lateral.c_r * sr
                )
                m = LateralModel.from_params(q, prob.dt, prob.speed * sv, prob.n_states)
                out.append((f"c_f x{sf:g}, c_r x{sr:g}, v x{sv:g}", m))
    return out


def switched_problem(
    prob: Problem, K: np.ndarray, speed_band: float = 0.0, formulation: str = "state"
):
    """The switched loop of a problem: (loop, plant labels) for the nominal or the box plants."""
    from controllers.base import LinearModelData
    from controllers.predictor_observer import PredictorObserver
    from controllers.stability.switched import switched_loop

    m = prob.model
    ctl = PredictorObserver.from_gains(
        LinearModelData.of(m),
        K,
        prob.gains.L,
        prob.bounds.output,
        prob.bounds.input,
        law=prob.law,  # type: ignore[arg-type]
        formulation=formulation,  # type: ignore[arg-type]
    )
    if prob.band == 0 and speed_band == 0:
        return switched_loop(ctl), ["nominal"]
    plants = vertex_plants(prob, speed_band)
    return switched_loop(ctl, [(p.A, p.B) for _, p in plants]), [name for name, _ in plants]


def _progress(line: str) -> None:
    """One progress line on stderr."""
    print(f"  {line}", file=sys.stderr, flush=True)


def _child(jobs: Any, conn: Any, relay: bool) -> None:
    """Receive (fn, args, kwargs) on ``jobs``, run it, send ("ok", result) or ("error", exc).

    With ``relay``, ``fn`` gets ``progress=`` a function that sends ("progress", line) first,
    so that the parent prints each line itself (to its own stderr, whatever that is).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent answers Ctrl-C and ends the child
    fn, args, kwargs = jobs.recv()
    jobs.close()
    if relay:
        kwargs = {**kwargs, "progress": lambda line: conn.send(("progress", line))}
    try:
        out: tuple[str, Any] = ("ok", fn(*args, **kwargs))
    except Exception as exc:  # handed to the parent, which raises it
        out = ("error", exc)
    conn.send(out)
    conn.close()


def run_interruptible(
    fn: Callable[..., Any],
    *args: Any,
    progress: Callable[[str], None] | None = None,
    **kwargs: Any,
) -> Any:
    """``fn(*args, **kwargs)`` in a child process, so that Ctrl-C ends it at once.

    A solver in compiled code neither returns to Python nor answers SIGINT until it is done
    (one LMI solve may take minutes); here the parent waits in 0.1 s polls, and on Ctrl-C (or
    any exception) kills the child and re-raises. The child is a new interpreter (``spawn``):
    its arguments are pickled, and it costs the imports once (about a second).

    Args:
        fn: the work (a module-level function: the child may be spawned).
        *args: its positional arguments.
        progress: when given, ``fn`` is called with ``progress=`` a function whose lines are
            handed to this one in the parent, as they come.
        **kwargs: its other keyword arguments.

    Returns:
        What ``fn`` returned (sent back pickled).

    Raises:
        Exception: what ``fn`` raised, raised again here; RuntimeError when the child ended
            without an answer.
    """
    # A fresh interpreter, not a fork: a process that has solved once holds the solver's thread
    # pool (Clarabel's rayon workers), and a forked child that solves again waits forever for
    # workers it does not have.
    ctx = multiprocessing.get_context("spawn")
    recv, send = ctx.Pipe(duplex=False)
    job_recv, job_send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(job_recv, send, progress is not None), daemon=True)
    # Ctrl-C goes to the whole process group: the child must ignore SIGINT from its first
    # instruction (an ignored signal stays ignored across exec, a blocked one does not here), or
    # a Ctrl-C during its imports prints its own traceback. The parent ignores it only while
    # the child is started (milliseconds: the work itself follows on a pipe, not in the start
    # data, whose writing waits for the child to read it).
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        proc.start()
    finally:
        signal.signal(signal.SIGINT, previous)
    send.close()
    job_recv.close()
    try:
        try:
            job_send.send((fn, args, kwargs))
        except BrokenPipeError:
            proc.join()
            raise RuntimeError(
                f"the solver's child process ended before it took the work (exit code "
                f"{proc.exitcode})"
            ) from None
        job_send.close()
        while True:
            if not recv.poll(0.1):
                if not proc.is_alive() and not recv.poll(0):
                    raise RuntimeError(
                        f"the solver's child process ended without an answer (exit code "
                        f"{proc.exitcode})"
                    )
                continue
            try:
                kind, value = recv.recv()
            except EOFError:  # the child closed its end without an answer
                proc.join()
                raise RuntimeError(
                    f"the solver's child process ended without an answer (exit code "
                    f"{proc.exitcode})"
                ) from None
            if kind != "progress":
                break
            if progress is not None:
                progress(value)
    except BaseException:
        proc.kill()
        proc.join()
        raise
    finally:
        recv.close()
        job_send.close()
    proc.join()
    if kind == "error":
        raise value
    return value


def _switched_refusal(args: argparse.Namespace, prob: Problem) -> None:
    """Refuse beyond the LMI's or the worst search's size limit, before anything is built."""
    from controllers.stability.switched import loop_size
    from controllers.stability.switched_lmi import size_refusal
    from controllers.stability.worst import search_refusal

    nominal = prob.band == 0 and args.speed_band == 0
    n_plants = 1 if nominal else len(vertex_plants(prob, args.speed_band))
    n_states, n_modes = loop_size(prob.n_states, prob.bounds, n_plants)
    refusal = size_refusal(n_states, n_modes, args.lyapunov)
    if refusal:
        raise BadInput(
            f"method switched: {refusal} ({prob.bounds.describe()}"
            + ("" if nominal else f", {n_plants} plants")
            + "); allowed: narrower --output-delay / --input-delay"
            + ("" if nominal else ", no --uncertainty / --speed-band")
            + ("" if args.lyapunov == "common" else ", --lyapunov common")
        )
    if args.worst:
        refusal = search_refusal(n_modes // n_plants, n_states, args.period)
        if refusal:
            raise BadInput(f"period: {refusal}; allowed: a smaller --period")


def proof_data(prob: Problem, K: np.ndarray, formulation: str, cert: Any):
    """The exact data of a certified switched certificate of the nominal plant.

    Every float64 becomes the rational its shortest decimal denotes (which reads back as the
    same float64): what ``proof.json`` stores and ``--check`` verifies.
    """
    from controllers.stability.exact import ProofData

    m, b = prob.model, prob.bounds
    return ProofData.of_floats(
        np.asarray(m.A, float).tolist(),
        np.asarray(m.B, float).reshape(-1).tolist(),
        np.asarray(K, float).reshape(-1).tolist(),
        np.asarray(prob.gains.L, float).tolist(),
        (b.output.low, b.output.high),
        (b.input.low, b.input.high),
        prob.law,
        formulation,
        np.asarray(cert.P, float).tolist(),
        float(cert.beta),
    )


def _proof_record(prob: Problem, K: np.ndarray, args: argparse.Namespace, loop, cert) -> dict:
    """``proof.json`` of a certified nominal switched certificate, its rebuild cross-checked.

    Raises:
        RuntimeError: when the exact rebuild of the mode matrices does not agree with the float
            ones that were certified (to 1e-9 relative): the proof would not be about them.
    """
    from controllers.stability import exact

    data = proof_data(prob, K, args.formulation, cert)
    exact_m = exact.mode_matrices(data)
    for (mode, M), Mf, mode_f in zip(exact_m, loop.matrices, loop.modes, strict=True):
        diff = np.abs(np.array(M, dtype=float) - Mf).max() / max(1.0, float(np.abs(Mf).max()))
        if mode != mode_f or not diff < 1e-9:
            raise RuntimeError(
                f"the exact rebuild of mode {mode_f} differs from the certified matrix by "
                f"{diff:.3g} (relative): proof.json not written"
            )
    return exact.encode(
        data,
        claim=(
            "P > 0 and beta^2 P - M_i^T P M_i > 0 (positive definite, P symmetrised) for every "
            "delay pair i = (d^O, d^I) in the bounds, so that ||xi(k)||_P <= beta^k ||xi(0)||_P "
            "under every delay sequence; mode-dependent: beta^2 P_i - M_i^T P_j M_i > 0 for "
            "all i, j"
        ),
        numbers=(
            "each number is the exact rational its text denotes (the shortest decimal that reads "
            "back as the tool's float64, or p/q)"
        ),
        state="xi(k) = [x(k), eps(k-1) .. eps(k-h2^O), observer state, u(k-1) .. u(k-h2^I)]",
        modes=[list(mm) for mm in loop.modes],
        # The certified float64 mode matrices, for inspection beside the data: --check does not
        # read them, it rebuilds each M_i exactly from A, B, K, L, the bounds, law, formulation.
        mode_matrices=[[[repr(float(v)) for v in row] for row in Mf] for Mf in loop.matrices],
        lyapunov=cert.lyapunov,
        problem=problem_dict(prob, args.multipliers),
        check="testbed certify --check DIR (docs/certificate.md, 'Checking a certificate')",
    )


def _rows_json(record: dict) -> str:
    """JSON of a record, one key per line and one matrix row per line (readable, diffable)."""

    def value(v: Any, indent: str) -> str:
        if isinstance(v, list) and v and all(isinstance(r, list) for r in v):
            inner = indent + "  "
            return "[\n" + ",\n".join(inner + value(r, inner) for r in v) + "\n" + indent + "]"
        return json.dumps(v)

    lines = [f"  {json.dumps(k)}: {value(v, '  ')}" for k, v in record.items()]
    return "{\n" + ",\n".join(lines) + "\n}\n"


def _switched(args: argparse.Namespace, prob: Problem, K: np.ndarray) -> int:
    from controllers.stability.switched_lmi import certify_switched
    from controllers.stability.worst import worst_sequence

    _switched_refusal(args, prob)
    loop, labels = switched_problem(prob, K, args.speed_band, args.formulation)
    n_p = 1 if args.lyapunov == "common" else len(loop.matrices)
    print(
        f"  switched loop: N = {loop.size}, {len(loop.matrices)} modes, {n_p} P; the LMI's cost "
        f"grows as modes x N^6 (docs/certificate.md)",
        file=sys.stderr,
        flush=True,
    )
    cert = run_interruptible(
        certify_switched,
        loop,
        lyapunov=args.lyapunov,
        beta_tol=args.beta_tol,
        progress=_progress,
    )
    b = prob.bounds
    record = {
        "problem": problem_dict(prob, args.multipliers),
        "method": "switched",
        "lyapunov": cert.lyapunov,
        "plants": labels,
        "speed_band": args.speed_band,
        "certified": cert.certified,
        "beta": cert.beta if cert.certified else None,
        "reason": cert.reason,
        "max_eig": None if not np.isfinite(cert.max_eig) else cert.max_eig,
        "spectral_radius": cert.spectral_radius,
        "worst_constant_pair": list(loop.modes[cert.worst_mode]),
        "n_states": cert.n_states,
        "n_modes": cert.n_modes,
        "n_solves": cert.n_solves,
        "seconds": cert.seconds,
    }
    print(cert.summary())
    if args.worst:
        w = worst_sequence(
            loop,
            period=args.period,
            local_period=args.local_period,
            P=None if cert.P is None or len(cert.P) != 1 else cert.P[0],
            tol=args.worst_tol,
            progress=_progress,
        )
        record["worst"] = {
            "rho": w.rho,
            "sequence": [list(p) for p in w.sequence],
            "plant": labels[w.plant],
            "exhaustive_period": w.exhaustive_period,
            "local_period": w.local_period,
            "n_products": w.n_products,
            "seconds": w.seconds,
            "search": w.search,
            "tol": w.tol,
            "upper": w.upper,
            "bracket_closed": w.bracket_closed,
            "searched_period": w.searched_period,
        }
        proven = f"proven <= {cert.beta:.5f}" if cert.certified else "not proven"
        verdict = "grows" if w.rho > 1 else "decays"
        print(
            f"{proven}, found >= {w.rho:.5f} (the loop {verdict} under this sequence): "
            f"period {w.period} [(d^O,d^I) per step] {w.describe()}"
            + ("" if len(labels) == 1 else f"; plant {labels[w.plant]}")
            + f" ({w.n_products} products, {w.seconds:.1f} s); {w.claim()}"
        )
    files = {"certificate.json": record}
    if not cert.certified:
        record["proof"] = None
    elif len(labels) != 1 or loop.from_general is None:
        record["proof"] = None
        print(
            "no proof.json: the exact check covers the nominal plant's certificate only "
            "(not the --uncertainty / --speed-band box)"
        )
    else:
        files[PROOF_FILE] = _proof_record(prob, K, args, loop, cert)
        record["proof"] = PROOF_FILE
    d = out_dir(args, prob, "certify")
    write_text(d / "certificate.json", json.dumps(record, indent=2))
    if PROOF_FILE in files:
        write_text(d / PROOF_FILE, _rows_json(files[PROOF_FILE]))
    print(
        f"wrote {d / 'certificate.json'} ({cert.seconds:.1f} s, {cert.n_solves} LMI solves, "
        f"N = {cert.n_states}, {cert.n_modes} modes; {b.describe()})"
    )
    if PROOF_FILE in files:
        print(
            f"wrote {d / PROOF_FILE}; check it without the tool's solver: "
            f"testbed certify --check {d}"
        )
    return 0


def _check(args: argparse.Namespace) -> int:
    """``certify --check DIR``: decide the stored proof exactly (module docstring)."""
    from controllers.stability import exact

    given = [
        flag
        for flag, value in (
            ("SCENARIO", args.scenario),
            ("--vehicle", args.vehicle),
            ("--gains", args.gains),
            ("--output-delay", args.output_delay),
            ("--input-delay", args.input_delay),
            ("--map", args.map),
            ("--lqr", args.lqr),
            ("--out", args.out),
            ("--worst", args.worst),
        )
        if value
    ]
    if given:
        raise BadInput(
            f"check: takes only the certificate directory; also given: {', '.join(given)}"
        )
    d = Path(args.check)
    path = d / PROOF_FILE
    if not d.is_dir():
        raise BadInput(
            f"check: {d}: not a directory; allowed: a certificate directory written by "
            "testbed certify --method switched"
        )
    if not path.is_file():
        raise BadInput(
            f"check: {path}: not found; only a certified --method switched certificate of the "
            "nominal plant stores its proof"
        )
    try:
        obj = json.loads(path.read_text(encoding="utf-8"), parse_float=Fraction)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BadInput(f"{path}: not a readable JSON file ({exc})") from None
    try:
        data = exact.decode(obj)
    except ValueError as exc:
        raise BadInput(str(exc), source=str(path)) from None
    refusal = exact.size_refusal(data.size, data.n_checks)
    if refusal:
        raise BadInput(f"{path}: {refusal}")
    print(
        f"exact check of {path}: M_i rebuilt from A, B, K, L, the bounds "
        f"(d^O in [{data.output_delay[0]}, {data.output_delay[1]}], d^I in "
        f"[{data.input_delay[0]}, {data.input_delay[1]}]), law {data.law}, formulation "
        f"{data.formulation}; rational arithmetic (fractions.Fraction), Sylvester's criterion; "
        "no solver, no floating point"
    )

    last = [time.perf_counter()]

    def progress(done: int, total: int) -> None:  # a line every 2 s at most, never for < 2 s
        if time.perf_counter() - last[0] >= 2.0:
            last[0] = time.perf_counter()
            _progress(f"exact check: {done}/{total} matrix inequalities decided")

    try:
        result = exact.check_proof(data, progress=progress)
    except ValueError as exc:
        raise BadInput(str(exc), source=str(path)) from None
    if len(data.P) == 1:
        claim = "P > 0 and beta^2 P - M_i^T P M_i > 0"
    else:
        claim = f"{len(data.P)} P_i > 0 and beta^2 P_i - M_i^T P_j M_i > 0 for all i, j,"
    if result.proven:
        print(
            f"PROVEN: {claim} for all {result.n_modes} modes "
            f"(N = {result.n_states}, {result.n_checks} inequalities), beta = "
            f"{exact.rational_text(result.beta)}; {result.seconds:.1f} s"
        )
        return 0
    rest = result.n_checks - result.n_decided
    print(
        f"NOT PROVEN: {result.failures[0]}"
        + (f" (the check stopped there; {rest} inequalities not decided)" if rest else "")
        + f"; {result.seconds:.1f} s"
    )
    return 1


def _main(args: argparse.Namespace) -> int:
    if args.check is not None:
        return _check(args)
    check_out(args)
    prob = problem_from_args(args)
    K = prob.gains.K if args.lqr is None else lqr_gain(prob, args.lqr)
    if args.map:
        return _map(args, prob, K)
    if args.method == "switched":
        return _switched(args, prob, K)
    if args.worst or args.speed_band:
        raise BadInput("worst, speed-band: need --method switched")
    cert = run_certificate(prob, args.multipliers, K=K)
    d = out_dir(args, prob, "certify")
    write_text(
        d / "certificate.json", json.dumps(certificate_dict(prob, cert, args.multipliers), indent=2)
    )
    print(cert.summary())
    print(f"wrote {d / 'certificate.json'} ({cert.seconds:.2f} s, {cert.n_solves} LMI solves)")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``certify`` sub-command."""
    p = subparsers.add_parser(
        "certify",
        help="check Theorem 1 + Lemma 1 for a scenario's gains",
        description=plain_help(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_problem_arguments(p)
    p.add_argument(
        "--check",
        type=Path,
        metavar="DIR",
        default=None,
        help="check the proof a --method switched certificate stored in DIR (proof.json) in "
        "exact rational arithmetic, without the tool's solver; exit 1 when it does not hold; "
        "limit N <= 40 and 200 inequalities",
    )
    p.add_argument(
        "--map",
        type=int_in(1, DELAY_MAX),
        nargs=2,
        metavar=("N_OUT", "N_IN"),
        default=None,
        help="delay-range map: h2^O = h1^O … h1^O+N_OUT-1, h2^I likewise",
    )
    add_format(p, "the --map figure delay_map (png at 300 dpi)")
    p.add_argument(
        "--seeds", type=int_in(1, SEEDS_MAX), default=20, help="Monte-Carlo seeds per map cell"
    )
    p.add_argument(
        "--steps",
        type=int_in(1, STEPS_MAX),
        default=600,
        help=f"control steps per simulated run, in [1, {STEPS_MAX}]",
    )
    p.add_argument(
        "--loop-seeds",
        type=int_in(0, SEEDS_MAX),
        default=0,
        help="also run each map cell through testbed.sim.loop (delay-line channels) for this many "
        "seeds (column loop_diverged_fraction)",
    )
    p.add_argument(
        "--lqr",
        type=float,
        nargs="+",
        metavar="W",
        default=None,
        help="replace K by the discrete LQR gain of diag(Q_1 … Q_n) and R (n + 1 numbers), "
        "e.g. --lqr 0 0 1 100 1 for a heavy y_L weight",
    )
    p.add_argument(
        "--method",
        choices=("theorem1", "switched"),
        default="theorem1",
        help="theorem1: Theorem 1 + Lemma 1 as in the paper (default); switched: a quadratic "
        "Lyapunov function of the exact switched loop (docs/certificate.md); with --map, the "
        "switched verdict and the worst sequence found are a third layer of the map",
    )
    p.add_argument(
        "--lyapunov",
        choices=get_args(Lyapunov),
        default="common",
        help="switched: one P for every delay pair (default), or one P per pair (less "
        "conservative, 12x the LMI for the paper-sim bounds)",
    )
    p.add_argument(
        "--speed-band",
        type=float_in(0.0, 0.9, low_open=False),
        default=0.0,
        help="switched: relative speed band of the plant box (0.1 = ±10 %%), with --uncertainty "
        "as the c_f, c_r band",
    )
    p.add_argument(
        "--beta-tol",
        type=float_in(0.0, 0.1),
        default=2e-4,
        help="switched: bisection tolerance on beta",
    )
    p.add_argument(
        "--worst",
        action="store_true",
        help="switched: also search the delay sequences for the slowest decay",
    )
    p.add_argument(
        "--period",
        type=int_in(1, 10),
        default=6,
        help="--worst: exhaustive search up to this period",
    )
    p.add_argument(
        "--worst-tol",
        type=float_in(0.0, 0.1, low_open=False),
        default=1e-4,
        help="--worst: relative tolerance of the exhaustive search: a branch is cut when it "
        "cannot beat the best found by more than this, and the search stops once the bracket "
        "[found, max ||M_i||_P] is this narrow (0: exact; docs/certificate.md)",
    )
    p.add_argument(
        "--local-period",
        type=int_in(0, 200),
        default=0,
        help="--worst: local search for the longer periods up to this one (0: none)",
    )
    p.set_defaults(func=_main)
