"""Plain IBVS with Corke's Machine Vision Toolbox on the sweep's start and goal poses.

    python benchmarks/ibvs.py [--gain 0.08] [--depth true|goal] [--tolerance-px 0.1] [--pairs-seed 2024]
                              [--pairs N] [--max-steps 1000] [--rate-hz 10] [--json]

Needs the optional extra ``ibvs`` (``pip install -e '.[ibvs]'``); the daemon does not.

What runs: the toolbox's own point-feature IBVS (:class:`machinevisiontoolbox.IBVS`: each step
projects the points through a :class:`~machinevisiontoolbox.CentralCamera`, stacks the interaction
matrices of ``visjac_p`` and moves the camera by ``-gain * pinv(J) @ (p - p*)``, a free-flying
camera with ideal kinematics), stepped here one call at a time at ``--rate-hz``. The points are the
six corners of the sweep's L (:data:`sim.sweep.TARGET`, :func:`sim.targets.make_target`) in the
target frame; the camera has the simulated camera's intrinsics (:class:`sim.world.WorldConfig`'s
256 x 256 px, 45 degrees); it starts at the sweep's start view and its goal features are the
corners seen from the goal view, both ``ViewSpec.oTc()`` of :func:`sim.sweep.sweep_pairs`.

Depth: ``--depth true`` is what the toolbox does when given none, each point's true depth at every
step (known only in simulation); ``--depth goal`` is the common variant that holds each point's
depth at the goal fixed.

Holding: the toolbox's own termination test, ``|p - p*| < eterm`` on the stacked feature error,
with ``eterm = tolerance * sqrt(corners)``: the RMS distance between homologous corners under
``--tolerance-px``. That is the statistic and the threshold (0.1 px) of the daemon's holding rule,
its ``shape_error_px`` (RMS distance between homologous control points of the tracked contour and
the template) under ``[task] tolerance_px``; here on exact projections, without image noise. The
pose reported is the one whose image met the test (the toolbox moves once more within that step).

Judged by ground truth: the camera pose at holding against the goal's ``ViewSpec.oTc()``
(:func:`sim.spec.pose_errors`, as the sweep), never against the features. ``left_image``: a
corner's projection fell outside the image at some step (the toolbox's ``visibility`` test); the
ideal camera still sees it, a real one would have lost the feature. ``arm_reaches``: the sweep's
simulated xArm can take the camera to both views (:meth:`sim.world.World.place_object_for`, what
the sweep tries before a run); the sweep runs only those pairs.

What differs from contourservo's sweep, in IBVS's favour: it knows the corners' correspondence and
their depth, sees them without noise, and moves the camera exactly as commanded, at any speed (the
peak speeds are reported); the sweep runs the whole daemon loop (finding the contour, calibrating
the plane, a plan, the safety gate's speed limits) with the plane estimate 40 percent off, the
hand-eye rotation 5 degrees off, and image noise.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.frames import Intrinsics
from protocol.views import ViewSpec
from sim.spec import pose_errors
from sim.sweep import N_PAIRS, SWEEP_SEED, TARGET, sweep_pairs
from sim.targets import make_target
from sim.world import UnreachableError, World, WorldConfig

try:
    from machinevisiontoolbox import IBVS, CentralCamera
    from spatialmath import SE3
except ImportError:  # the optional extra: main() says how to install it
    IBVS = CentralCamera = SE3 = None  # type: ignore[assignment,misc]

FloatArray = NDArray[np.float64]

GAIN = 0.08
"""Per step: the toolbox's default, and the issue's measurement."""
RATE_HZ = 10.0
TOLERANCE_PX = 0.1
"""The daemon's ``[task] tolerance_px``."""
MAX_STEPS = 1000
DEPTHS = ("true", "goal")
INSTALL = "the IBVS benchmark needs the optional extra: pip install -e '.[ibvs]'"


def intrinsics() -> Intrinsics:
    """The simulated camera's, as the sweep's world has it."""
    return WorldConfig().intrinsics


def toolbox_camera(intr: Intrinsics) -> Any:
    """The toolbox's pinhole camera with ``intr`` (focal length in pixels, unit pixel size)."""
    return CentralCamera(f=intr.f, rho=1.0, pp=(intr.cx, intr.cy), imagesize=(intr.width, intr.height),
                         name="contourservo sim")


def corners() -> FloatArray:
    """The sweep target's corners in its frame, ``(3, N)`` metres (the toolbox's layout)."""
    return make_target(TARGET).outline.T.copy()


def run_pair(start: ViewSpec, goal: ViewSpec, *, gain: float = GAIN, depth: str = "true",
             tolerance_px: float = TOLERANCE_PX, max_steps: int = MAX_STEPS,
             rate_hz: float = RATE_HZ) -> dict[str, Any]:
    """One IBVS run from ``start`` to ``goal``: whether and when it held, and the pose it held at
    (``oTc``, 4x4 nested lists) with its errors against the goal view."""
    intr = intrinsics()
    camera = toolbox_camera(intr)
    P = corners()
    oTc_goal = goal.oTc()
    p_goal = camera.project_point(P, pose=SE3(oTc_goal))
    Z_goal = (np.linalg.inv(oTc_goal) @ np.vstack([P, np.ones(P.shape[1])]))[2]
    ibvs = IBVS(camera, P=P, p_d=p_goal, pose_0=SE3(start.oTc()), lmbda=gain,
                eterm=tolerance_px * math.sqrt(P.shape[1]), depth=None if depth == "true" else Z_goal,
                graphics=False)
    ibvs.init()
    status, left_image, reason, steps = 0, False, "", 0
    oTc = start.oTc()
    for steps in range(max_steps + 1):
        oTc = ibvs.camera.pose.A.copy()  # the pose this step's image is taken from
        p, visible = camera.project_point(P, pose=ibvs.camera.pose, visibility=True)
        if np.isnan(p).any():
            reason = f"a corner went behind the camera after {steps} steps"
            break
        left_image |= not bool(visible.all())
        if steps == max_steps:
            reason = f"no hold within {max_steps} steps"
            break
        status = ibvs.step(steps)
        if status != 0:
            break
    rms = float(np.sqrt(np.mean(np.sum((p - p_goal) ** 2, axis=0))))
    converged = status > 0
    if status < 0:
        reason = f"the toolbox's step failed after {steps} steps"
    moves = np.array([h.vel for h in ibvs.history[:steps]]) if steps else np.zeros((1, 6))
    row: dict[str, Any] = {
        "start": str(start), "goal": str(goal), "converged": converged, "steps": steps,
        "time_to_hold_s": round(steps / rate_hz, 2) if converged else None,
        "final_rms_px": rms, "final_error": pose_errors(oTc, oTc_goal), "left_image": left_image,
        "peak_speed_m_s": float(np.max(np.linalg.norm(moves[:, :3], axis=1)) * rate_hz),
        "peak_rate_deg_s": float(np.degrees(np.max(np.linalg.norm(moves[:, 3:], axis=1))) * rate_hz),
        "oTc": oTc.tolist(),
    }
    if reason:
        row["reason"] = f"{reason}, {rms:.2f} px off"
    return row


def arm_reaches(pairs: list[tuple[ViewSpec, ViewSpec]]) -> list[bool]:
    """For each pair, whether the sweep's arm can take the camera to both views (the sweep runs only those)."""
    out = []
    with World(WorldConfig(target=TARGET)) as world:
        for start, goal in pairs:
            try:
                world.place_object_for([start.oTc(), goal.oTc()])
                out.append(True)
            except UnreachableError:
                out.append(False)
    return out


def within(row: dict[str, Any]) -> bool:
    """Held within the sweep's target, 1 degree and 1 mm."""
    e = row["final_error"]
    return bool(row["converged"]) and e["orientation_deg"] <= 1.0 and e["distance_mm"] <= 1.0


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Counts, and median and worst of time to hold and final errors over the converged runs, for
    the pairs the arm reaches (the sweep's) and for all."""
    out: dict[str, Any] = {}
    for name, subset in (("reachable", [r for r in rows if r["arm_reaches"]]), ("all", rows)):
        ok = [r for r in subset if r["converged"]]
        s: dict[str, Any] = {"runs": len(subset), "converged": len(ok),
                             "converged_in_image": sum(not r["left_image"] for r in ok),
                             "within_1deg_1mm": sum(within(r) for r in subset)}
        if ok:
            for key, values in (("steps", [r["steps"] for r in ok]),
                                ("time_to_hold_s", [r["time_to_hold_s"] for r in ok]),
                                ("orientation_deg", [r["final_error"]["orientation_deg"] for r in ok]),
                                ("distance_mm", [r["final_error"]["distance_mm"] for r in ok]),
                                ("position_mm", [r["final_error"]["position_mm"] for r in ok]),
                                ("peak_speed_m_s", [r["peak_speed_m_s"] for r in ok])):
                s[f"{key}_median"] = round(float(np.median(values)), 3)
                s[f"{key}_worst"] = round(float(np.max(values)), 3)
        out[name] = s
    return out


def benchmark(*, gain: float = GAIN, depth: str = "true", tolerance_px: float = TOLERANCE_PX,
              max_steps: int = MAX_STEPS, rate_hz: float = RATE_HZ, pairs_seed: int = SWEEP_SEED,
              n_pairs: int = N_PAIRS, reach: bool = True) -> dict[str, Any]:
    """Every pair of the sweep's set from ``pairs_seed`` (its first ``n_pairs``): rows and summary."""
    pairs = sweep_pairs(seed=pairs_seed)[:n_pairs]
    reaches = arm_reaches(pairs) if reach else [True] * len(pairs)
    rows = []
    for index, ((start, goal), reachable) in enumerate(zip(pairs, reaches)):
        row = run_pair(start, goal, gain=gain, depth=depth, tolerance_px=tolerance_px, max_steps=max_steps,
                       rate_hz=rate_hz)
        rows.append({"index": index, "arm_reaches": reachable, **row})
    settings = {"gain": gain, "depth": depth, "tolerance_px": tolerance_px, "max_steps": max_steps,
                "rate_hz": rate_hz, "pairs_seed": pairs_seed, "target": TARGET}
    return {"settings": settings, "summary": summarize(rows), "runs": rows}


def print_table(report: dict[str, Any]) -> None:
    print(f"{'#':>3} {'start':<34} {'goal':<32} {'arm':>3} {'ok':>3} {'steps':>5} {'hold':>5} {'orient':>7} "
          f"{'dist':>6} {'rms px':>6} {'out':>3} {'m/s':>5}")
    for r in report["runs"]:
        e = r["final_error"]
        hold = r["time_to_hold_s"] if r["converged"] else float("nan")
        print(f"{r['index']:>3} {r['start']:<34} {r['goal']:<32} {'yes' if r['arm_reaches'] else 'no':>3} "
              f"{'yes' if r['converged'] else 'NO':>3} {r['steps']:>5} {hold:>5.1f} {e['orientation_deg']:>7.3f} "
              f"{e['distance_mm']:>6.2f} {r['final_rms_px']:>6.3f} {'yes' if r['left_image'] else '':>3} "
              f"{r['peak_speed_m_s']:>5.2f}" + (f"  {r['reason']}" if "reason" in r else ""))
    print()
    print("settings: " + ", ".join(f"{k} {v}" for k, v in report["settings"].items()))
    for name, s in report["summary"].items():
        print(f"{name}: " + ", ".join(f"{k} {v}" for k, v in s.items()))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--gain", type=float, default=GAIN, help="per step (default %(default)s)")
    parser.add_argument("--depth", choices=DEPTHS, default="true",
                        help="each point's true depth at every step (the toolbox's default), or its depth at the goal")
    parser.add_argument("--tolerance-px", type=float, default=TOLERANCE_PX,
                        help="holding: RMS corner error under this (default %(default)s px, the daemon's)")
    parser.add_argument("--max-steps", type=int, default=MAX_STEPS)
    parser.add_argument("--rate-hz", type=float, default=RATE_HZ, help="steps per second (default %(default)s)")
    parser.add_argument("--pairs-seed", type=int, default=SWEEP_SEED, help="the sweep's --pairs-seed")
    parser.add_argument("--pairs", type=int, default=N_PAIRS, help="the first N pairs (default all %(default)s)")
    parser.add_argument("--no-reach", action="store_true", help="skip the arm's reachability check")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if not 0.0 < args.gain <= 1.0:
        parser.error(f"--gain must be within (0, 1] per step, got {args.gain}")
    if args.tolerance_px <= 0 or args.max_steps < 1 or args.rate_hz <= 0:
        parser.error("--tolerance-px and --rate-hz must be positive, --max-steps at least 1")
    if not 1 <= args.pairs <= N_PAIRS:
        parser.error(f"--pairs must be within 1..{N_PAIRS}, got {args.pairs}")
    if IBVS is None:
        print(INSTALL, file=sys.stderr)
        return 2
    report = benchmark(gain=args.gain, depth=args.depth, tolerance_px=args.tolerance_px, max_steps=args.max_steps,
                       rate_hz=args.rate_hz, pairs_seed=args.pairs_seed, n_pairs=args.pairs, reach=not args.no_reach)
    if args.json:
        json.dump(report, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print_table(report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
