"""``python -m sim``: scenarios in the simulated world, with JSON reports and plots.

    python -m sim demo [--start SPEC] [--goal SPEC] [--speed S] [--live [HOST:PORT]] [--record FILE.mcap]
                       [--config FILE] [--json]
    python -m sim faults [--only WORDS] [--json]
    python -m sim position --start d=0.7,slant=30,tilt=45,roll=10 --goal d=0.5,slant=15 [--config FILE] [--json]
                           [--plot DIR]
    python -m sim track --view d=0.6,slant=25 --duration 20 [--config FILE] [--json]
    python -m sim sweep [--quick] [--config FILE] [--json]
    python -m sim bandwidth [--baud B] [--mode raw|onboard] [--control-points N] [--samples K] [--ber E]
                            [--config FILE] [--json] [--sweep]
    python -m sim boards --object book --view d=0.5,slant=15 [--view SPEC ...] [--baud B] [--ready-file F]
    python -m sim drives --object book --view d=0.5,slant=15 [--view SPEC ...] --socketcand 127.0.0.1:0
                         [--grabber-pty [--baud B]] --ready-file F

Every scenario runs the daemon's own service, commanded as ``contourctl`` would, with the
configuration ``contourd`` reads: ``--config FILE`` (TOML; its [vision], [task], [servo], [limits]
and the rest applied as ``contourd`` applies them), else ``contourd``'s defaults; flags such as
``--duration`` or ``--tracker`` override the file. The exit status is 0 only when the task
converged (for a sweep: when every run did), 78 for a configuration that is refused.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from pathlib import Path
from typing import Any

from daemon import logs
from daemon.cli import EX_USAGE, OneLineParser
from protocol.config import DEFAULT_LIVE, ConfigError, DaemonConfig, live_overrides, load
from protocol.views import ViewSpec
from sim.can.serve import add_arguments as add_drive_arguments
from sim.scenarios import PositionScenario, TrackScenario, run_position, run_track
from sim.scene import PHOTOS, SCENES, SceneError
from sim.service_rig import ARMS, FRAME_GRABBERS
from sim.sweep import GUESS_ERROR, HAND_EYE_ERROR_DEG, SWEEP_SEED, SweepSettings, run_sweep
from sim.targets import TARGET_NAMES
from sim.world import CAMERA, CAMERAS, EXPOSURE, MAX_SUPERSAMPLE, SUPERSAMPLE, UnreachableError

EX_REFUSED = 1
EX_CONFIG = 78


def _spec(text: str) -> ViewSpec:
    try:
        return ViewSpec.parse(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _fraction(text: str) -> float:
    value = float(text)
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"must be within [0, 1), got {value}")
    return value


def _believed(parser: argparse.ArgumentParser, guess_error: float, hand_eye_error: float) -> None:
    """What the controller is made to believe wrongly, with the defaults ``guess_error`` and ``hand_eye_error``."""
    parser.add_argument("--guess-error", type=_fraction, default=guess_error, metavar="E",
                        help=f"scale the calibrated p, q, d by random factors within 1 +- E (default {guess_error:g})")
    parser.add_argument("--hand-eye-error", type=float, default=hand_eye_error, metavar="DEG",
                        help="rotate the hand-eye transform the controller believes by DEG about a random axis "
                             f"(default {hand_eye_error:g})")


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--object", default="book", choices=TARGET_NAMES, help="planar target in the scene")
    parser.add_argument("--frame-grabber", default="pybullet", choices=FRAME_GRABBERS,
                        help="frame-grabber backend around the simulated world")
    parser.add_argument("--arm", default="pybullet", choices=ARMS, help="arm backend around the simulated world")
    parser.add_argument("--can-drop-rate", type=_fraction, default=0.0, metavar="R",
                        help="with --arm can: lose this fraction of the CAN frames")
    _believed(parser, 0.0, 0.0)
    _tracker(parser)
    parser.add_argument("--seed", type=int, default=0)
    _camera(parser)
    _scene(parser)
    parser.add_argument("--table-texture", metavar="FILE", help=f"print the table with an image file or a "
                        f"photograph by name ({', '.join(sorted(PHOTOS))})")
    parser.add_argument("--cover-texture", metavar="FILE", help="print the target's top face likewise")
    parser.add_argument("--clutter", type=int, metavar="N", help="N distractors on the table around the target")
    parser.add_argument("--distortion", type=_pair, metavar="K1,K2",
                        help="radial lens distortion the controller is not told of, e.g. -0.12,0")
    _teach_box(parser)
    _config(parser)
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.add_argument("--plot", type=Path, metavar="DIR", help="write PNG plots into DIR")


def _tracker(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--tracker", default=None, choices=("affine", "projective"),
                        help="shape space of the contour tracker, [vision] tracker (default projective); projective "
                             "also steers by perspective")
    parser.add_argument("--edges", default=None, choices=("auto", "gradient", "appearance"),
                        help="[vision] edges (default auto: appearance for a printed template, else gradient): "
                             "appearance anchors them by the object's print and chooses them by their profiles")


def _scene(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scene", default="plain", choices=tuple(SCENES),
                        help="plain: a uniform target on a uniform table; cover: a photograph on the cover; "
                             "cover-cluttered: cover plus 6 distractors; printed: photographs on cover and "
                             "table; cluttered: printed plus 6 distractors; camera: printed through a camera "
                             "that blurs, is noisy, distorts, vignettes and drifts")


def _teach_box(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--teach-box", action="store_true",
                        help="teach and init get a box around the object, as a person would draw it (each side off "
                             "by up to 15 percent of its size)")
    parser.add_argument("--teach-plain", action="store_true",
                        help="teach the goal on a plain table, then lay the scene around the object for the rest")


def _hand_eye_check(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--hand-eye-check", action="store_true",
                        help="after teaching, measure the camera's mount once (contourctl calibrate --hand-eye), as "
                             "at installation; its time is not counted in time_to_hold_s")


def _pair(text: str) -> tuple[float, float]:
    try:
        k1, k2 = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be two numbers K1,K2, got {text!r}") from None
    return k1, k2


def scene_options(args: argparse.Namespace) -> dict[str, Any]:
    """The scenario's scene from ``--scene`` with the texture, clutter and distortion flags over it."""
    given = {"table_texture": args.table_texture, "cover_texture": args.cover_texture, "clutter": args.clutter,
             "distortion": args.distortion}
    return SCENES[args.scene].scenario_options(args.seed, **{k: v for k, v in given.items() if v is not None})


def _config(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, metavar="FILE",
                        help="the daemon's TOML configuration, as contourd --config reads it (default: its defaults)")


def _exposure(text: str) -> float:
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be within [0, 1] s, got {value}")
    return value


def _camera(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--exposure", type=_exposure, default=EXPOSURE, metavar="S",
                        help=f"the camera's exposure (s, default {EXPOSURE}): what moves during it is blurred; 0: none")
    parser.add_argument("--camera", default=CAMERA, choices=CAMERAS,
                        help="area (default): each pixel integrates the light over its area; rendered: "
                             "TinyRenderer's point samples, S x S a pixel")
    parser.add_argument("--supersample", type=int, default=SUPERSAMPLE, choices=range(1, MAX_SUPERSAMPLE + 1),
                        metavar="S", help=f"the rendered camera's samples per pixel side (default {SUPERSAMPLE})")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="python -m sim", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    pos = sub.add_parser("position", help="teach at the goal, start elsewhere, calibrate, plan and servo")
    pos.add_argument("--start", type=_spec, required=True, metavar="SPEC", help="d=0.7,slant=30,tilt=45,roll=10")
    pos.add_argument("--goal", type=_spec, required=True, metavar="SPEC")
    pos.add_argument("--duration", type=float, default=None, metavar="T",
                     help="planned duration of the motion (s), [task] duration (default auto: the shortest "
                          "within the loop's limits)")
    pos.add_argument("--plan", default=None, choices=("paper", "decomposed"), help="[task] plan (default decomposed)")
    pos.add_argument("--law", default=None, choices=("profiled", "quintic", "cubic", "trapezoid"),
                     help="[task] law (default profiled)")
    _hand_eye_check(pos)
    pos.add_argument("--samples", type=int, default=None, metavar="K",
                     help="contour samples per cycle, [vision] samples (default 80); 40 fits 10 Hz at 38400 baud "
                          "on vme")
    _common(pos)

    trk = sub.add_parser("track", help="hold a view while the object is moved on the table")
    trk.add_argument("--view", type=_spec, required=True, metavar="SPEC")
    trk.add_argument("--duration", type=float, default=20.0, help="length of the run (s)")
    trk.add_argument("--shift", type=float, default=0.05, metavar="M", help="amplitude of the object's motion (m)")
    trk.add_argument("--turn", type=float, default=15.0, metavar="DEG", help="amplitude of its rotation (deg)")
    _common(trk)

    flt = sub.add_parser("faults", help="faults injected into the running daemon: detected, stopped, recovered?")
    flt.add_argument("--only", metavar="WORDS", help="only the rows whose name contains one of these (comma-separated)")
    flt.add_argument("--json", action="store_true", help="print a JSON list of rows")

    dem = sub.add_parser("demo", help="contourd on the simulated world, commanded over zenoh: teach, move, position")
    dem.add_argument("--start", type=_spec, default=ViewSpec.parse("d=0.58,slant=30,tilt=40,roll=12"), metavar="SPEC")
    dem.add_argument("--goal", type=_spec, default=ViewSpec.parse("d=0.5,slant=15,tilt=0,roll=0"), metavar="SPEC")
    dem.add_argument("--object", default="book", choices=TARGET_NAMES, help="planar target in the scene")
    dem.add_argument("--duration", type=float, default=None, metavar="T", help="the plan's T (s), [task] duration")
    dem.add_argument("--speed", type=float, default=None, metavar="S",
                     help="virtual seconds per wall second (1: real time, the default with --live; 0, the "
                     "default otherwise: as fast as it goes)")
    dem.add_argument("--live", nargs="?", const="", metavar="HOST:PORT",
                     help=f"serve the live view for Foxglove, as contourd --live (default {DEFAULT_LIVE})")
    dem.add_argument("--record", type=Path, metavar="FILE.mcap", help="record the run, as contourd --record")
    dem.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    _config(dem)

    drv = sub.add_parser("drives", help="the emulated CAN drives in wall time, served over socketcand")
    drv.add_argument("--object", default="book", choices=TARGET_NAMES, help="planar target in the scene")
    _views(drv, "the arm starts at the first")
    add_drive_arguments(drv)

    swp = sub.add_parser("sweep", help="a fixed, seeded set of positioning runs and a summary table")
    swp.add_argument("--quick", action="store_true", help="only the first 6 pairs")
    swp.add_argument("--json", action="store_true")
    _tracker(swp)
    _scene(swp)
    _teach_box(swp)
    _config(swp)
    swp.add_argument("--pairs-seed", type=int, default=SWEEP_SEED, metavar="S",
                     help=f"draw the pairs from seed S (default {SWEEP_SEED}, the set the README reports): "
                          "another set checks that a change is not tuned to this one")
    _believed(swp, GUESS_ERROR, HAND_EYE_ERROR_DEG)
    _hand_eye_check(swp)
    _camera(swp)

    bw = sub.add_parser("bandwidth", help="positioning over the emulated 38400-baud VME lines, measured per cycle")
    bw.add_argument("--baud", type=int, default=38400)
    bw.add_argument("--mode", default="onboard", choices=("onboard", "raw"),
                    help="onboard: edge search on the board; raw: time one raw frame transfer")
    bw.add_argument("--control-points", type=int, default=20, metavar="N")
    bw.add_argument("--samples", type=int, default=40, metavar="K", help="contour samples searched per cycle")
    bw.add_argument("--chunk", type=int, default=20, metavar="C", help="samples per edge reply frame")
    bw.add_argument("--ber", type=float, default=0.0, metavar="E", help="bit-error rate on both lines")
    bw.add_argument("--latency", type=float, default=0.0, metavar="S", help="latency added to every byte (s)")
    bw.add_argument("--start", default="d=0.58,slant=30,tilt=40,roll=12", metavar="SPEC")
    bw.add_argument("--goal", default="d=0.5,slant=15,tilt=0,roll=0", metavar="SPEC")
    bw.add_argument("--duration", type=float, default=None, metavar="T", help="planned duration (s), [task] duration")
    bw.add_argument("--seed", type=int, default=0)
    bw.add_argument("--sweep", action="store_true", help="table over bauds and K, with a progress bar and a plot")
    bw.add_argument("--plot", type=Path, default=None, metavar="PNG", help="where the sweep's plot goes")
    bw.add_argument("--json", action="store_true")
    _config(bw)

    boards = sub.add_parser("boards", help="both emulated boards behind pty pairs, on a world paced in real time")
    boards.add_argument("--object", default="book", choices=TARGET_NAMES)
    _views(boards, "the camera starts at the first")
    boards.add_argument("--baud", type=int, default=38400)
    boards.add_argument("--ber", type=float, default=0.0, metavar="E")
    boards.add_argument("--ready-file", type=Path, default=None, metavar="F",
                        help="write the two pty paths here (JSON) once the boards listen")
    boards.add_argument("--seed", type=int, default=0)
    return parser


def _views(parser: argparse.ArgumentParser, first: str) -> None:
    parser.add_argument("--view", type=_spec, action="append", dest="views", metavar="SPEC",
                        help=f"a view the arm must reach (repeat; default d=0.5,slant=15); {first}, and the "
                             "ready line gives each one's joints as poses view0, view1, ...")


def _given_views(args: argparse.Namespace) -> list[ViewSpec]:
    return args.views or [ViewSpec.parse("d=0.5,slant=15")]


def daemon_config(args: argparse.Namespace) -> DaemonConfig:
    """The daemon's configuration from ``--config`` with the scenario's flags over it (flags win,
    as they do for ``contourd``); :class:`ConfigError` if it is refused."""
    plan_duration = getattr(args, "duration", None) if args.command != "track" else None  # track's is the run's
    task = {k: v for k, v in (("duration", plan_duration), ("plan", getattr(args, "plan", None)),
                              ("law", getattr(args, "law", None))) if v is not None}
    vision = {k: v for k, v in (("tracker", getattr(args, "tracker", None)), ("edges", getattr(args, "edges", None)),
                                ("samples", getattr(args, "samples", None))) if v is not None}
    config = load(args.config, **({"task": task} if task else {}), **({"vision": vision} if vision else {}),
                  **({"live": live_overrides(args.live)} if getattr(args, "live", None) is not None else {}))
    logs.setup(config.log_level if args.config is not None else "error")
    return config


def _print(report: dict, as_json: bool) -> None:
    public = {k: v for k, v in report.items() if not k.startswith("_")}
    if as_json:
        json.dump(public, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return
    public.pop("config", None)  # the daemon's settings: in --json only
    for key, value in public.items():
        if key == "events":
            print(f"{key:>22}: {len(value) or 'none'}")
            for e in value:
                print(f"{'':>24}{e['t']:7.1f} s  {e['kind']:<6} {e['phase']:<12} {e['message']}")
        elif isinstance(value, dict):
            inner = ", ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in value.items())
            print(f"{key:>22}: {inner}")
        elif isinstance(value, float):
            print(f"{key:>22}: {value:.3f}")
        else:
            print(f"{key:>22}: {value}")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "faults":
        from sim.faults import main as faults

        return faults(args)
    if args.command == "drives":
        from sim.can.serve import serve

        return asyncio.run(serve(args, [v.oTc() for v in _given_views(args)], args.object))
    if args.command == "boards":
        from sim.vme.pty import serve_boards

        return serve_boards(target=args.object, views=_given_views(args), baud=args.baud, bit_error_rate=args.ber,
                            ready_file=args.ready_file, seed=args.seed)
    try:
        config = daemon_config(args)
    except ConfigError as err:
        print(f"python -m sim {args.command}: configuration refused: {err}", file=sys.stderr)
        return EX_CONFIG
    if args.command == "demo":
        from sim.demo import main as demo

        return demo(args)  # the file, checked above, read again with the demo's world over it
    if args.command == "sweep":
        settings = SweepSettings(scene=args.scene, camera=args.camera, supersample=args.supersample,
                                 exposure=args.exposure, teach_box=args.teach_box, teach_plain=args.teach_plain,
                                 guess_error=args.guess_error, hand_eye_error_deg=args.hand_eye_error,
                                 hand_eye_check=args.hand_eye_check)
        return run_sweep(config, settings, quick=args.quick, as_json=args.json, pairs_seed=args.pairs_seed)
    if args.command == "bandwidth":
        return _bandwidth(args, config)
    try:
        world = scene_options(args)
    except SceneError as err:
        print(f"python -m sim {args.command}: {err}", file=sys.stderr)
        return EX_USAGE
    scene: dict[str, Any] = dict(
        target=args.object, frame_grabber=args.frame_grabber, arm=args.arm, guess_error=args.guess_error,
        hand_eye_error_deg=args.hand_eye_error, seed=args.seed, can_drop_rate=args.can_drop_rate,
        camera=args.camera, supersample=args.supersample, exposure=args.exposure, config=config,
        teach_box=args.teach_box, teach_plain=args.teach_plain, **world)
    if args.plot is not None:
        try:
            args.plot.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            print(f"python -m sim {args.command}: cannot write plots into {args.plot}: {err.strerror or err}; "
                  "give --plot a directory that can be made", file=sys.stderr)
            return EX_USAGE
    try:
        if args.command == "position":
            report = asyncio.run(run_position(PositionScenario(start=args.start, goal=args.goal,
                                                               hand_eye_check=args.hand_eye_check, **scene)))
        else:
            report = asyncio.run(run_track(TrackScenario(view=args.view, duration=args.duration, shift_m=args.shift,
                                                         turn_deg=args.turn, **scene)))
    except UnreachableError as err:
        views = f"--start {args.start} --goal {args.goal}" if args.command == "position" else f"--view {args.view}"
        print(f"python -m sim {args.command}: the arm cannot reach {views}: {err}; views 0.4 to 1.0 m away at "
              "slants up to 50 degrees are within its reach", file=sys.stderr)
        return EX_REFUSED
    if args.plot is not None:
        from sim.plots import write_plots

        report["plots"] = [str(p) for p in write_plots(report, args.plot)]
    _print(report, args.json)
    return 0 if report["converged"] else 1


def _bandwidth(args: argparse.Namespace, config: DaemonConfig) -> int:
    from sim.bandwidth import BandwidthRun, run, sweep

    base = BandwidthRun(mode=args.mode, baud=args.baud, control_points=args.control_points, samples=args.samples,
                        chunk_samples=args.chunk, bit_error_rate=args.ber, latency=args.latency, start=args.start,
                        goal=args.goal, seed=args.seed, config=config)
    if args.sweep:
        rows = sweep(base, args.plot or Path("bandwidth_sweep.png"), args.json)
        if args.json:
            json.dump(rows, sys.stdout, indent=2)
            sys.stdout.write("\n")
        return 0 if all(r["converged"] for r in rows) else 1
    report = run(base)
    _print(report, args.json)
    return 0 if report["converged"] else 1


if __name__ == "__main__":
    sys.exit(main())
