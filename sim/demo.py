"""``python -m sim demo``: contourd on the simulated world, commanded through zenoh, judged by ground truth.

One process: the daemon's service, drivers and zenoh session exactly as ``contourd --sim`` starts
them (:func:`daemon.contourd.started`), and a client zenoh session on loopback that sends what
``contourctl`` would: ``teach goal`` at the goal view, ``move view1`` to the start without vision,
``position goal``, then waits for ``holding``. The error printed at the end comes from PyBullet's
poses, which the daemon never sees.
"""

from __future__ import annotations

import asyncio
import json
import tempfile
import time
from pathlib import Path
from typing import Any

from daemon.contourctl import request, session
from daemon.contourd import started
from daemon.live import LiveServer
from protocol import messages as m
from protocol.config import DaemonConfig, live_overrides, load
from protocol.frames import inv_transform
from protocol.messages import Phase
from protocol.views import ViewSpec
from sim.loopback import free_port
from sim.spec import pose_errors


def demo_config(start: ViewSpec, goal: ViewSpec, target: str, speed: float, data_dir: Path,
                duration: float | None = None, path: Path | None = None, live: str | None = None,
                record: Path | None = None) -> DaemonConfig:
    """``contourd --sim``'s configuration: the file at ``path`` (or the defaults) with the demo's world,
    a scratch data directory and a free loopback port over it; ``live`` and ``record`` as
    ``contourd --live`` and ``--record`` take them."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    return load(path, robot_id="demo", data_dir=data_dir, zenoh={"listen": [endpoint]},
                sim={"object": target, "views": [str(goal), str(start)], "speed": speed},
                **({"task": {"duration": duration}} if duration is not None else {}), log_level="warning",
                **({"live": live_overrides(live)} if live is not None else {}), record=record)


async def run_demo(start: ViewSpec, goal: ViewSpec, target: str = "book", speed: float = 0.0,
                   duration: float | None = None, say: Any = print, path: Path | None = None,
                   live: str | None = None, record: Path | None = None) -> dict[str, Any]:
    """Teach at ``goal``, move to ``start``, position; the report with ground-truth errors."""
    with tempfile.TemporaryDirectory(prefix="contourservo-demo-") as tmp:
        config = demo_config(start, goal, target, speed, Path(tmp), duration, path, live, record)
        async with started(config) as daemon:
            service = daemon.service
            for sink in daemon.sinks:
                if isinstance(sink, LiveServer):
                    say(f"live view on ws://{config.live.address.rpartition(':')[0]}:{sink.port}: open it in "
                        "Foxglove with the layout deploy/contourservo.foxglove-layout.json (docs/live.md)")
            loop_task = asyncio.create_task(service.run())
            world = service.grabber.world  # type: ignore[attr-defined]
            wall0, virtual0 = time.perf_counter(), service.clock.now()
            try:
                with session(config.zenoh.listen) as client:
                    events: list[dict[str, Any]] = []  # as `contourctl watch` sees them (appended on zenoh's thread)
                    subscriber = client.declare_subscriber(
                        m.event_key(config.robot_id), lambda sample: events.append(json.loads(bytes(sample.payload))))
                    async def command(verb: str, body: dict[str, Any] | None = None) -> None:
                        reply = await asyncio.to_thread(request, client, config.robot_id, verb, body, 5.0)
                        say(f"contourctl {verb} {' '.join(str(v) for v in (body or {}).values())}: "
                            f"{reply.data.get('phase', 'ok')}")

                    async def until(*phases: Phase, limit: float = 600.0) -> None:
                        begin = time.perf_counter()
                        while service.phase not in phases:
                            if service.phase in (Phase.LOST, Phase.FAULT, Phase.ESTOP):
                                raise RuntimeError(f"the daemon went to {service.phase.value}")
                            if time.perf_counter() - begin > limit:
                                raise TimeoutError(f"still {service.phase.value} after {limit} s")
                            await asyncio.sleep(0.01)

                    await command("teach", {"name": "goal"})
                    await until(Phase.IDLE)
                    oTc_goal = inv_transform(world.object_pose()) @ world.camera_pose()
                    await command("move", {"to": "view1"})
                    await until(Phase.IDLE)
                    oTc_start = inv_transform(world.object_pose()) @ world.camera_pose()
                    await command("position", {"goal": "goal"})
                    holding = True
                    try:
                        await until(Phase.HOLDING)
                    except (RuntimeError, TimeoutError) as err:
                        holding = False
                        say(f"positioning failed: {err}")
                    oTc_final = inv_transform(world.object_pose()) @ world.camera_pose()
                    status = (await asyncio.to_thread(request, client, config.robot_id, "status", None, 5.0)).data
                    held = await _until_event(events, Phase.HOLDING) if holding else None
                    subscriber.undeclare()
                    began = next((e for e in reversed(events) if e["kind"] == "transition"  # the position request's
                                  and e["previous"] == Phase.IDLE.value and e["phase"] == Phase.INITIALIZING.value), None)
            finally:
                service.shutdown()
                await loop_task
        state = status["state"]
        to_hold = held["t"] - began["t"] if held is not None and began is not None else None
        return {
            "converged": holding,
            "phase": state["phase"],
            "time_to_hold_s": to_hold,
            "cycles_to_hold": None if to_hold is None else round(to_hold / config.period),
            "cycles": state["timing"]["index"] + 1,
            "overruns": status["overruns"],
            "virtual_s": service.clock.now() - virtual0,
            "wall_s": time.perf_counter() - wall0,
            "shape_error_px": state["shape_error_px"],
            "plane": state["plane"],
            "template_half_turn_symmetric": status["template_half_turn_symmetric"],
            "start_error": pose_errors(oTc_start, oTc_goal),
            "final_error": pose_errors(oTc_final, oTc_goal),
        }


async def _until_event(events: list[dict[str, Any]], phase: Phase, within: float = 2.0) -> dict[str, Any] | None:
    """The transition event into ``phase``, once it has arrived (within ``within`` wall s)."""
    begin = time.perf_counter()
    while time.perf_counter() - begin < within:
        found = next((e for e in events if e["kind"] == "transition" and e["phase"] == phase.value), None)
        if found is not None:
            return found
        await asyncio.sleep(0.01)
    return None


def main(args: Any) -> int:
    say = (lambda _: None) if args.json else print
    speed = args.speed if args.speed is not None else (1.0 if args.live is not None else 0.0)  # a person watches
    report = asyncio.run(run_demo(args.start, args.goal, args.object, speed, args.duration, say, args.config,
                                  args.live, args.record))
    if args.json:
        print(json.dumps(report))
    else:
        err, was = report["final_error"], report["start_error"]
        print(f"started {was['orientation_deg']:.1f} deg and {was['distance_mm']:.0f} mm from the taught view")
        if report["converged"] and report["time_to_hold_s"] is not None:
            print(f"holding {report['time_to_hold_s']:.1f} s ({report['cycles_to_hold']} cycles) after the position "
                  f"request; {report['virtual_s']:.1f} s simulated in {report['wall_s']:.1f} s in all, the rest teaching, "
                  "moving and idle between commands")
        else:
            print(f"{'holding' if report['converged'] else 'NOT converged'} after {report['cycles']} cycles, "
                  f"{report['virtual_s']:.1f} s simulated in {report['wall_s']:.1f} s")
        print(f"final error (ground truth): {err['orientation_deg']:.2f} deg orientation, "
              f"{err['roll_deg']:.2f} deg roll, {err['distance_mm']:.2f} mm distance, "
              f"{err['position_mm']:.2f} mm position; shape error {report['shape_error_px']:.3f} px")
        if report["template_half_turn_symmetric"]:
            print("note: the taught outline looks the same turned by half a turn: the daemon cannot tell this "
                  "view from its half turn (an asymmetric object, such as --object ell, has no such twin)")
    return 0 if report["converged"] else 1
