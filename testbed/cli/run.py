"""``testbed run``: one closed-loop run, headless, written to a run directory.

Examples::

    testbed run paper-sim --controller proposed --seed 3
    testbed run my-scenario.toml --controller lqr --out runs/try1 --no-rerun
    testbed run linear-sim --controller mpc --duration 5 --spawn
    testbed run paper-sim --controller proposed --video proposed.mp4
    testbed run paper-sim --controller proposed --video proposed.mp4 --video-ghosts
    testbed run paper-sim --controller proposed --viewer
    testbed run paper-sim --controller ./my_controller.py:MyController
    testbed run paper-sim --set plant.speed=7 --set controller.output_bounds=[4,8]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from testbed.cli import options
from testbed.sim import build
from testbed.tabular import text_table

__all__ = ["register", "run"]

# The metrics the table shows, with their units and formats.
_SHOWN = (
    ("mean_abs_y_L", "m", "{:.4f}"),
    ("mean_abs_psi_L", "rad", "{:.4f}"),
    ("max_abs_y_L", "m", "{:.4f}"),
    ("rms_y_L", "m", "{:.4f}"),
    ("pred_rms_y_L", "m", "{:.4f}"),
    ("mean_d_O", "steps", "{:.2f}"),
    ("mean_d_I", "steps", "{:.2f}"),
    ("controller_step_us_median", "us", "{:.1f}"),
    ("speed_error_mean", "m/s", "{:.3f}"),
    ("speed_error_max", "m/s", "{:.3f}"),
    ("jerk_rms", "m/s^3", "{:.2f}"),
    ("laps", "", "{}"),
    ("lap_length", "m", "{:.1f}"),
    ("n_steps", "", "{}"),
    ("diverged", "", "{}"),
    ("status", "", "{}"),
)


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``run`` sub-command."""
    p = sub.add_parser(
        "run",
        help="one closed-loop run, headless",
        description="Run one scenario with one controller and seed; write scenario.toml "
        "(resolved), timeseries.csv, metrics.json and recording.rrd to a run directory and "
        "print the metrics.",
    )
    p.add_argument("scenario", metavar="SCENARIO", help="shipped scenario name or TOML path")
    options.add_controller(p)
    options.add_seed(p)
    options.add_out(p, "default: runs/<time>-<scenario>-<controller>-s<seed>")
    options.add_recording(p, default="all")
    p.add_argument("--spawn", action="store_true", help="open the Rerun viewer on the recording")
    p.add_argument(
        "--viewer",
        action="store_true",
        help="watch the SUV drive the run in MuJoCo's viewer (the run replayed, the viewer "
        "synced once per control step at real time; needs a display)",
    )
    p.add_argument(
        "--video",
        type=Path,
        default=None,
        metavar="FILE.mp4",
        help="render the run to an MP4: offscreen MuJoCo (MUJOCO_GL=egl unless set), chase "
        "camera, overlay of t, y_L and the delays",
    )
    p.add_argument(
        "--video-ghosts",
        action="store_true",
        help="with --video: also draw the see-through cars at the delayed (the measurement a "
        "command was computed from) and predicted states, as the recording's World view does",
    )
    options.add_duration(p)
    options.add_plant(p)
    options.add_set(p)
    p.add_argument(
        "--transport",
        choices=("sim", "udp"),
        default="sim",
        help="sim: one process in simulated time (default); udp: the vehicle and the cloud as "
        "two processes on loopback UDP, paced to the wall clock (docs/realtime.md)",
    )
    options.add_realtime(p.add_argument_group("with --transport udp"))
    p.set_defaults(func=run)


def format_metrics(metrics: dict[str, Any]) -> str:
    """The metrics table printed by ``testbed run``."""
    rows = []
    for key, unit, fmt in _SHOWN:
        if key not in metrics:
            continue
        value = metrics[key]
        text = "-" if value is None else fmt.format(value)
        rows.append((key, text, unit))
    return text_table(rows, align="lrl")


def run(args: argparse.Namespace) -> int:
    """Run the scenario; 0 when the run completed (diverged or not), 1 when it failed."""
    from testbed.config import load_scenario
    from testbed.errors import BadInput
    from testbed.outputs import check_out_file

    if args.video_ghosts and args.video is None:
        raise BadInput("--video-ghosts: needs --video FILE.mp4")
    if args.video is not None:
        if args.video.suffix.lower() != ".mp4":
            raise BadInput(f"--video {args.video}: must name an .mp4 file")
        check_out_file(args.video, "--video")  # not a directory, not under a file, writable
        if not args.video.parent.is_dir():
            raise BadInput(f"--video {args.video}: directory {args.video.parent} does not exist")
        from testbed.review.video import select_gl

        select_gl()  # before anything imports MuJoCo
    from testbed.sim.experiment import check_run_target, run_scenario

    if args.out is not None:
        check_run_target(args.out)
    from testbed.config.overrides import check_options, parse_assignments

    settings = parse_assignments(args.settings, "--set")
    check_options(
        settings,
        {
            "duration": "--duration" if args.duration is not None else None,
            "plant.kind": "--plant" if args.plant is not None else None,
            "seed": "--seed" if args.seed is not None else None,
        },
    )
    scenario = build.check(load_scenario(args.scenario, settings))
    if args.duration is not None or args.plant is not None:
        scenario = scenario.with_overrides(duration=args.duration, plant_kind=args.plant)
    controller = args.controller or scenario.controllers[0]
    seed = scenario.seed if args.seed is None else args.seed
    options.realtime_config(args)  # bad values are bad input with either transport
    if args.transport != "udp":
        given = options.realtime_given(args)
        if given:
            raise BadInput(
                f"{given[0]}: a real-time option, only with --transport udp (the simulated "
                "loop runs in simulated time)"
            )
    if scenario.platoon is not None:
        return _run_platoon(args, scenario, seed)
    if scenario.fleet is not None:
        return _run_fleet(args, scenario, args.controller, seed)
    if args.transport == "udp":
        if args.viewer or args.video is not None:
            raise BadInput("--viewer, --video: not available with --transport udp")
        return _run_udp(args, scenario, controller, seed)
    result = run_scenario(scenario, controller, seed, args.out, rerun=args.rerun != "none")
    m = result.metrics
    print(f"{scenario.name} / {m['controller']} / seed {seed} ({scenario.plant.kind} plant)")
    if m["controller_ref"] != m["controller"]:
        print(f"controller: {m['controller_ref']}")
    print(format_metrics(m))
    if m.get("stop_reason"):
        print(f"stopped: {m['stop_reason']}")
    if m.get("error"):
        log = result.out_dir / "error.log"
        where = f" (more in {log})" if log.is_file() else ""
        print(f"error: {m['error']}{where}", file=sys.stderr)
    if m.get("recording", "").startswith(("failed", "skipped: testbed")):
        print(f"recording: {m['recording']}", file=sys.stderr)
    print(f"wrote {result.out_dir}")
    rrd = result.out_dir / "recording.rrd"
    if rrd.is_file():
        print(f"open the recording with: testbed view {result.out_dir}")
    status = 1 if m.get("status") == "error" else 0
    if args.spawn:
        from testbed.review.recording import spawn_viewer

        if args.rerun == "none" or not rrd.is_file():
            print("--spawn: no recording to open (--no-rerun, or it was not written)")
        elif spawn_viewer(rrd):
            print(f"--spawn: opened the Rerun viewer on {rrd}")
    if args.video is not None or args.viewer:
        status = max(status, _watch(args, scenario, result))
    return status


def _run_platoon(args: argparse.Namespace, scenario: Any, seed: int) -> int:
    """A scenario with ``[platoon]``: the platoon's run directory (docs/platoon.md)."""
    from testbed.errors import BadInput
    from testbed.sim.platoon import run_platoon_scenario

    for flag, given, why in (
        ("--controller", args.controller, "its followers' controller is platoon.controller / "
         "platoon.compensation"),
        ("--transport udp", args.transport == "udp", "it runs in simulated time only"),
        ("--viewer", args.viewer, "one car's view; the platoon's recording.rrd has every car"),
        ("--video", args.video, "one car's view; the platoon's recording.rrd has every car"),
    ):  # fmt: skip
        if given:
            raise BadInput(f"{flag}: not available with a [platoon] ({why})")
    rerun = args.rerun != "none"
    result, out = run_platoon_scenario(scenario, seed, args.out, rerun=rerun)
    m = result.metrics
    plant = scenario.plant
    what = (
        "point masses"
        if plant.kind == "point-mass"
        else f"{plant.vehicle.name} SUVs on MuJoCo, steered "
        + (f"from the cloud by {m['steering']}" if m.get("steering") else "on board")
    )
    print(
        f"{scenario.name} / {m['controller']} / seed {seed}: platoon of 1 + {m['followers']} {what}"
    )
    amp = ", ".join("-" if a is None else f"{a:.4f}" for a in m["amplification"])
    worst = m["worst_amplification"]
    ttc = m["min_ttc"]
    rows = [
        ("time gap h", f"{m['time_gap']:g}", "s"),
        ("gap source", m["gap"], ""),
        ("amplification per follower", amp, ""),
        ("worst amplification", "-" if worst is None else f"{worst:.4f}", ""),
        ("min gap", f"{m['min_gap']:.3f}", f"m (follower {m['min_gap_follower']})"),
        ("min time-to-collision", "-" if ttc is None else f"{ttc:.3g}", "s"),
        ("collisions", f"{m['collisions']}", ""),
    ]
    if m.get("cell"):  # a [platoon.cell]: the delays it gave and its figures
        d_o = ", ".join("-" if d is None else f"{d:.3f}" for d in m["mean_d_O"])
        rows.append(("mean d^O per follower", d_o, "steps"))
    for side, cell in (m.get("cell") or {}).items():
        rows.append((f"{side} cell utilisation", f"{cell['utilisation']:.3f}", ""))
        q = f"{cell['queue_p50']:g} / {cell['queue_p99']:g}"
        rows.append((f"{side} cell queue p50 / p99", q, "packets"))
    rows.append(("status", m["status"], ""))
    print(text_table(rows, align="lrl"))
    for side, key in (("output", "output_bounds"), ("input", "input_bounds")):
        beyond = m.get(f"steering_{side}_beyond_told") or []
        if beyond and max(beyond) > 0.0:  # the steering controller was told too little
            print(
                f"warning: the cars' {'d^O' if side == 'output' else 'd^I'} exceeded the steering "
                f"controller's told bound in up to {100 * max(beyond):.0f} % of the steps; tell "
                f"it the delays the packets see (controller.{key})"
            )
    if m.get("stop_reason"):
        print(f"stopped: {m['stop_reason']}")
    if m.get("error"):
        print(f"error: {m['error']}", file=sys.stderr)
    figure = _platoon_figure(scenario, out, m)
    print(f"wrote {out} (platoon.csv, metrics.json; the figure: {figure})")
    if (out / "recording.rrd").is_file():
        print(f"recording: {out / 'recording.rrd'}")
    _open_recording(out, m, args.spawn)
    return 1 if m["status"] == "error" else 0


def _open_recording(out: Path, metrics: dict[str, Any], spawn: bool) -> None:
    """Say how to open a run directory's ``recording.rrd`` (or why there is none); ``--spawn``."""
    if metrics.get("recording", "").startswith(("failed", "skipped: testbed")):
        print(f"recording: {metrics['recording']}", file=sys.stderr)
    rrd = out / "recording.rrd"
    if rrd.is_file():
        print(f"open the recording with: testbed view {out}")
    if spawn:
        from testbed.review.recording import spawn_viewer

        if not rrd.is_file():
            print("--spawn: no recording to open (--no-rerun, or it was not written)")
        elif spawn_viewer(rrd):
            print(f"--spawn: opened the Rerun viewer on {rrd}")


def _platoon_figure(scenario: Any, out: Path, metrics: dict[str, Any]) -> Path:
    """``platoon.png`` in the run directory, from its ``platoon.csv``; its path."""
    import pandas as pd

    from testbed.review.platoon_report import platoon_run_figure
    from testbed.review.report import save_figure

    pc, plant = scenario.platoon, scenario.plant
    what = f"{plant.vehicle.name} SUVs (MuJoCo)" if plant.kind == "mujoco" else "point masses"
    title = (
        f"{scenario.name}: leader + {pc.followers} {metrics['controller']} followers, {what}, "
        f"h = {pc.time_gap:g} s, gap = {pc.gap}"
    )
    frame = pd.read_csv(out / "platoon.csv")
    return save_figure(platoon_run_figure(frame, {**metrics, "standstill": pc.standstill}, title),
                       out / "platoon.png")  # fmt: skip


def _run_fleet(args: argparse.Namespace, scenario: Any, controller: str | None, seed: int) -> int:
    """A scenario with ``[fleet]``: the fleet's run directory (docs/fleet.md)."""
    from testbed.errors import BadInput
    from testbed.sim.fleet import check_fleet, run_fleet_scenario

    check_fleet(scenario, args.transport)
    for flag, given in (("--viewer", args.viewer), ("--video", args.video)):
        if given:
            raise BadInput(f"{flag}: not available with a [fleet] (one car's view; the fleet's "
                           "recording.rrd has every car)")  # fmt: skip
    rerun = args.rerun != "none"
    result = run_fleet_scenario(scenario, controller, seed, args.out, rerun=rerun)
    m = result.metrics
    print(f"{scenario.name} / {m['controller']} / seed {seed}: fleet of {m['fleet_size']}")
    rows = [
        (f"{key} ({which})", f"{m['vehicles'][key][which]:.4g}", "")
        for key in ("mean_abs_y_L", "max_abs_y_L", "mean_d_O", "mean_d_I")
        if key in m["vehicles"]
        for which in ("worst", "median")
    ]
    for side, c in m["cell"].items():
        rows.append((f"cell.{side} utilisation", f"{c['utilisation']:.3f}", ""))
        rows.append((f"cell.{side} queue p99", f"{c['queue_p99']:g}", "packets"))
    if "server" in m:
        rows.append(("server utilisation", f"{m['server']['utilisation']:.3f}", ""))
        rows.append(("late commands", f"{m['server']['late_commands']}", ""))
    rows.append(("vehicles diverged", f"{m['vehicles_diverged']}", ""))
    rows.append(("status", m["status"], ""))
    print(text_table(rows, align="lrl"))
    if not m.get("deterministic", True):
        print(f"not deterministic: {m['nondeterministic_reason']}")
    if m.get("error"):
        print(f"error: {m['error']}", file=sys.stderr)
    print(f"wrote {result.out_dir}")
    _open_recording(result.out_dir, m, args.spawn)
    return 1 if m["status"] == "error" else 0


def _watch(args: argparse.Namespace, scenario: Any, result: Any) -> int:
    """The video and the MuJoCo viewer of a finished run; 1 when one could not be made."""
    from testbed.review import video

    if len(result.runlog.frame) == 0:
        print("--video, --viewer: the run produced no steps", file=sys.stderr)
        return 1
    status = 0
    if args.video is not None:
        try:
            stats = video.render_video(
                result.runlog, build.road(scenario), scenario.plant.vehicle, args.video,
                ghosts=args.video_ghosts,
            )  # fmt: skip
        except RuntimeError as exc:
            print(f"--video: {exc}", file=sys.stderr)
            status = 1
        else:
            print(
                f"video: {stats.file} ({stats.frames} frames at {stats.fps:g} fps, rendered in "
                f"{stats.seconds:.1f} s)\nopen it with: xdg-open {stats.file}"
            )
    if args.viewer:
        problem = video.watch(result.runlog, build.road(scenario), scenario.plant.vehicle)
        if problem is not None:
            print(f"--viewer: {problem}", file=sys.stderr)
            status = 1
    return status


def _run_udp(args: argparse.Namespace, scenario: Any, controller: str, seed: int) -> int:
    from testbed.cli.vehicle import print_realtime_summary
    from testbed.errors import BadInput
    from testbed.sim.realtime_run import run_udp

    if args.spawn:
        raise BadInput("--spawn: not available with --transport udp; open the recording after")
    result = run_udp(
        scenario,
        controller,
        seed,
        args.out,
        options.realtime_config(args),
        rerun=args.rerun != "none",
    )
    print_realtime_summary(result.metrics, result.out_dir, scenario.name, seed)
    if result.metrics.get("cloud_error"):
        print(f"cloud: {result.metrics['cloud_error']}", file=sys.stderr)
    return 1 if result.metrics["status"] in ("failed", "error") else 0
