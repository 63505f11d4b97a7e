"""``python -m sim sweep``: a fixed, seeded set of positioning runs and a summary table.

The pairs cover the range the product promises: slants 10 to 50 degrees, any tilt and any change
of tilt, rolls within +-60 degrees, distances 0.4 to 1.0 m, every run with the plane estimate 40
percent off and the hand-eye rotation 5 degrees off (``--guess-error``, ``--hand-eye-error``), on
the L-shaped target. They are drawn once from a fixed seed, so every sweep runs the same set. Runs
go to worker processes (one PyBullet world each), two at a time on this machine's two cores.
"""

from __future__ import annotations

import asyncio
import json
import multiprocessing
import sys
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from tqdm import tqdm

from daemon import logs
from protocol.config import DaemonConfig
from protocol.views import ViewSpec
from sim.scenarios import PositionScenario, run_position
from sim.scene import SCENES
from sim.world import CAMERA, EXPOSURE, SUPERSAMPLE, UnreachableError

SWEEP_SEED = 2024
N_PAIRS = 30
TARGET = "ell"
"""The non-convex L: a rectangle's silhouette maps onto itself under half turns (and, for an affine
camera, quarter turns with a stretch), so a book only fixes the correspondence for image rotations
within about 45 degrees; the L has no such symmetry, so any tilt and roll can be asked for."""
GUESS_ERROR = 0.4
HAND_EYE_ERROR_DEG = 5.0


def sweep_pairs(n: int = N_PAIRS, seed: int = SWEEP_SEED) -> list[tuple[ViewSpec, ViewSpec]]:
    """``n`` start and goal views drawn from ``seed`` within the promised range: any tilt, the goal's
    anywhere from 0 to 180 degrees from the start's (the far ones are where the goal's mirror image
    across the object's normal, which an affine camera cannot tell from it, can be the nearer)."""
    rng = np.random.default_rng(seed)
    pairs = []
    for _ in range(n):
        tilt = float(rng.uniform(0.0, 360.0))
        start = ViewSpec(d=round(float(rng.uniform(0.4, 1.0)), 2), slant=round(float(rng.uniform(10, 50)), 1),
                         tilt=round(tilt, 1), roll=round(float(rng.uniform(-60, 60)), 1))
        goal = ViewSpec(d=round(float(rng.uniform(0.4, 1.0)), 2), slant=round(float(rng.uniform(10, 50)), 1),
                        tilt=round((tilt + float(rng.uniform(-180, 180))) % 360.0, 1), roll=0.0)
        pairs.append((start, goal))
    return pairs


@dataclass(frozen=True, slots=True)
class SweepSettings:
    """What every run of a sweep shares besides the daemon's configuration: the scene preset
    (:data:`sim.scene.SCENES`), the camera, how the goal is taught, and what the controller is made
    to believe wrongly (the calibrated plane scaled within ``1 +- guess_error``, the hand-eye
    rotated by ``hand_eye_error_deg`` about a random axis), and whether the mount is measured once
    after teaching (``hand_eye_check``)."""

    scene: str = "plain"
    camera: str = CAMERA
    supersample: int = SUPERSAMPLE
    exposure: float = EXPOSURE
    teach_box: bool = False
    teach_plain: bool = False
    guess_error: float = GUESS_ERROR
    hand_eye_error_deg: float = HAND_EYE_ERROR_DEG
    hand_eye_check: bool = False


def _run_one(job: tuple[int, str, str, DaemonConfig, SweepSettings]) -> dict[str, Any]:
    index, start, goal, config, s = job
    logs.setup("error")  # a worker process: only what goes wrong
    scenario = PositionScenario(
        start=ViewSpec.parse(start), goal=ViewSpec.parse(goal), target=TARGET, seed=index, config=config,
        guess_error=s.guess_error, hand_eye_error_deg=s.hand_eye_error_deg, hand_eye_check=s.hand_eye_check,
        camera=s.camera, supersample=s.supersample, exposure=s.exposure, teach_box=s.teach_box,
        teach_plain=s.teach_plain, **SCENES[s.scene].scenario_options(index),
    )
    try:
        report = asyncio.run(run_position(scenario))
    except UnreachableError as err:  # the arm cannot take the camera to both views: no run to judge
        return {"index": index, "start": start, "goal": goal, "converged": False, "unreachable": True,
                "reason": f"not run: {err}"}
    except Exception as err:  # a failed run is a row of the table, not the end of the sweep
        return {"index": index, "start": start, "goal": goal, "converged": False, "reason": f"{type(err).__name__}: {err}"}
    report = {k: v for k, v in report.items() if not k.startswith("_")}
    report["index"] = index
    return report


PROCESSES = 2
"""Worker processes: one per core of this machine's two."""


def run_sweep(config: DaemonConfig, settings: SweepSettings = SweepSettings(), quick: bool = False,
              as_json: bool = False, pairs_seed: int = SWEEP_SEED) -> int:
    """Run the sweep through the daemon of ``config`` with ``settings``; print a table (or JSON,
    the settings in its summary), and return 0 if every run converged."""
    pairs = sweep_pairs(seed=pairs_seed)[: 6 if quick else None]
    jobs = [(i, str(s), str(g), config, settings) for i, (s, g) in enumerate(pairs)]
    with multiprocessing.get_context("spawn").Pool(PROCESSES) as pool:
        rows = list(tqdm(pool.imap(_run_one, jobs), total=len(jobs), desc="sweep", unit="run", file=sys.stderr))
    summary = summarize(rows)
    if as_json:
        json.dump({"settings": asdict(settings) | {"pairs_seed": pairs_seed}, "summary": summary, "runs": rows},
                  sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(f"{'#':>3} {'start':<34} {'goal':<32} {'ok':>3} {'orient':>7} {'roll':>6} {'dist':>6} {'hold':>5} "
              f"{'cycles':>6} {'bound':>5} {'cam':>5}")
        for r in rows:
            e = r.get("final_error", {})
            print(f"{r['index']:>3} {r['start']:<34} {r['goal']:<32} {'yes' if r['converged'] else 'NO':>3} "
                  f"{e.get('orientation_deg', float('nan')):>7.3f} {e.get('roll_deg', float('nan')):>6.3f} "
                  f"{e.get('distance_mm', float('nan')):>6.3f} {_number(r.get('time_to_hold_s')):>5.1f} "
                  f"{_number(r.get('cycles_to_hold')):>6.0f} {_number(r.get('joint_move_bound_s')):>5.2f} "
                  f"{_number(r.get('camera_move_bound_s')):>5.2f}"
                  + ("" if r["converged"] else f"  {r.get('reason', '')}"))
        print()
        for key, value in summary.items():
            print(f"{key}: {value}")
    return 0 if summary["converged"] == summary["runs"] - summary["unreachable"] else 1


def _number(value: float | None) -> float:
    return float("nan") if value is None else float(value)


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Success rate, median and worst final errors, time and cycles to hold and the joints' and the
    camera's lower bounds on that time over the converged runs; how many converged within the target of 1 degree
    and 1 mm; the slowest run's speed. A pair no
    placement of the target lets the arm reach in both views is counted apart (``unreachable``):
    it says nothing of the loop."""
    ok = [r for r in rows if r["converged"]]
    unreachable = sum(bool(r.get("unreachable")) for r in rows)
    tried = len(rows) - unreachable
    out: dict[str, Any] = {"runs": len(rows), "unreachable": unreachable, "converged": len(ok),
                           "success_rate": len(ok) / tried if tried else 0.0}
    out["within_1deg_1mm"] = sum(r["final_error"]["orientation_deg"] <= 1.0 and r["final_error"]["distance_mm"] <= 1.0
                                 for r in ok)
    for key in ("orientation_deg", "roll_deg", "distance_mm", "position_mm"):
        values = np.abs([r["final_error"][key] for r in ok])
        if values.size:
            out[f"{key}_median"] = round(float(np.median(values)), 4)
            out[f"{key}_worst"] = round(float(np.max(values)), 4)
    for key, digits in (("time_to_hold_s", 1), ("cycles_to_hold", 0), ("joint_move_bound_s", 2),
                        ("camera_move_bound_s", 2)):
        values = [r[key] for r in ok if r.get(key) is not None]
        if values:
            out[f"{key}_median"] = round(float(np.median(values)), digits)
            out[f"{key}_worst"] = round(float(np.max(values)), digits)
    out["overruns"] = sum(r.get("overruns", 0) for r in rows)
    times = [r["position_s"] for r in ok]
    if times:
        out["position_s_median"] = round(float(np.median(times)), 1)
        out["position_s_worst"] = round(float(np.max(times)), 1)
        out["realtime_factor_median"] = round(float(np.median([r["realtime_factor"] for r in ok])), 1)
    speeds = [r["realtime_factor"] for r in rows if r.get("realtime_factor")]
    if speeds:
        out["realtime_factor_slowest"] = round(float(min(speeds)), 1)
    return out
