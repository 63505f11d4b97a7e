"""How fast the simulated world runs by itself: its frames and its physics, scene by scene.

    python benchmarks/world_speed.py [--scenes plain,printed,cluttered,camera] [--rate 10] [--seconds 4] [--json]

The world alone, without the daemon: for each scene preset (:data:`sim.scene.SCENES`) the sweep's
first pair places the L where the arm reaches both views, the camera starts at the start view and the
joints move at constant rates towards the goal's configuration over ``--seconds``, one frame a cycle
of ``--rate``; each cycle steps the physics by the period and renders the frame (the exposure's
motion blur included), then as many with the arm at rest. Printed: the moving frame's and the
physics step's wall time (median, worst), the world's speed while moving (the period over the median
cycle) in times real time, and the still frame's time (one image an exposure, where a moving frame
has one per :data:`sim.world.BLUR_STEP_PX` of motion). The scenarios report the whole run's speed,
the daemon's compute and the teaching included, as ``realtime_factor``.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np

from sim.scene import SCENES
from sim.sweep import TARGET, sweep_pairs
from sim.world import World, WorldConfig


def measure(scene: str, rate: float, seconds: float) -> dict[str, Any]:
    """The world's frame and physics costs for ``scene`` along the sweep's first pair."""
    start, goal = sweep_pairs()[0]
    options = SCENES[scene].scenario_options(0)  # the scene, and the preset's blur and noise if it sets them
    world = World(WorldConfig(seed=0, target=TARGET, **options))
    try:
        world.place_object_for([start.oTc(), goal.oTc()])
        q_goal = world.solve_ik(world.object_pose() @ goal.oTc())
        q_start = world.move_camera_to(world.object_pose() @ start.oTc())
        period = 1.0 / rate
        cycles = max(1, round(seconds * rate))
        world.command_joint_velocities((q_goal - q_start) / (cycles * period))
        frames, steps = _cycles(world, period, cycles)
        world.command_joint_velocities(np.zeros(6))
        world.step(1.0)  # come to rest
        still, _ = _cycles(world, period, cycles)
    finally:
        world.close()
    cycle = float(np.median(np.add(frames, steps)))
    return {"scene": scene, "rate_hz": rate, "frames": cycles,
            "frame_ms_median": 1e3 * float(np.median(frames)), "frame_ms_worst": 1e3 * float(np.max(frames)),
            "physics_ms_median": 1e3 * float(np.median(steps)), "physics_ms_worst": 1e3 * float(np.max(steps)),
            "still_frame_ms_median": 1e3 * float(np.median(still)), "times_real_time": period / cycle}


def _cycles(world: World, period: float, cycles: int) -> tuple[list[float], list[float]]:
    """Wall seconds of each cycle's frame and of its physics step."""
    frames, steps = [], []
    for _ in range(cycles):
        t0 = time.perf_counter()
        world.step(period)
        t1 = time.perf_counter()
        world.render()
        frames.append(time.perf_counter() - t1)
        steps.append(t1 - t0)
    return frames, steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenes", default="plain,printed,cluttered,camera", help="comma-separated scene presets")
    parser.add_argument("--rate", type=float, default=10.0, metavar="HZ", help="frames a simulated second")
    parser.add_argument("--seconds", type=float, default=4.0, help="simulated seconds of motion per scene")
    parser.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = parser.parse_args()
    scenes = [s for s in args.scenes.split(",") if s]
    unknown = [s for s in scenes if s not in SCENES]
    if unknown or args.rate <= 0 or args.seconds <= 0:
        parser.error(f"unknown scene {unknown[0]!r} (known: {', '.join(SCENES)})" if unknown
                     else "--rate and --seconds must be positive")
    rows = [measure(s, args.rate, args.seconds) for s in scenes]
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(f"the world alone at {args.rate:g} Hz, {args.seconds:g} s of motion along the sweep's first pair:")
    for r in rows:
        print(f"  {r['scene']:10s} moving: frame {r['frame_ms_median']:5.1f} ms median, {r['frame_ms_worst']:5.1f} "
              f"worst, physics {r['physics_ms_median']:4.1f} ms, {r['times_real_time']:5.1f} times real time; "
              f"still: frame {r['still_frame_ms_median']:5.1f} ms")


if __name__ == "__main__":
    main()
