"""The daemon's core in process: its loop, phases and verbs on the real PyBullet world, without zenoh.

The service (:mod:`sim.service_rig`) runs on the world's clock free-running, so a positioning task
takes a few wall seconds; every judgement of a pose uses the world's ground truth, never the image.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from daemon.control.estimator import PlaneEstimate
from daemon.templates import TemplateStore
from drivers.errors import DriverConnectionError, DriverTimeoutError
from protocol.config import load
from protocol.messages import Phase
from protocol.views import ViewSpec
from sim.scenarios import person_box
from sim.service_rig import ServiceRig, service_rig
from sim.spec import pose_errors

GOAL = "d=0.5,slant=15,tilt=0,roll=0"
START = "d=0.58,slant=30,tilt=40,roll=12"


def running(tmp_path: Path, views: list[str] | None = None, **overrides: object) -> Any:
    """The daemon's service on the world of ``contourd --sim`` (the arm at the first view), its loop running."""
    specs = [ViewSpec.parse(v).oTc() for v in views or [GOAL, START]]
    return service_rig(load(None, **overrides), specs, at=0, data_dir=tmp_path)


async def wait(rig: ServiceRig, condition: Callable[[], bool], cycles: int = 2000) -> None:
    assert await rig.until(condition, cycles), f"not within {cycles} cycles; phase {rig.service.phase}"


async def cycles(rig: ServiceRig, n: int) -> None:
    await rig.until(lambda: False, n)


async def teach_and_track(rig: ServiceRig) -> None:
    """Teach the view as "goal" and hold it (calibrating first)."""
    await rig.send("teach", {"name": "goal"})
    await wait(rig, lambda: rig.service.phase is Phase.IDLE and rig.service.template_name == "goal")
    assert (await rig.send("track")).ok
    await wait(rig, lambda: rig.service.phase is Phase.TRACKING)


async def teach_goal_and_move_to_start(rig: ServiceRig) -> None:
    """Teach the current view as ``goal``, then move without vision to the start view ``view1``."""
    assert (await rig.send("teach", {"name": "goal"})).ok
    await wait(rig, lambda: rig.service.phase is Phase.IDLE and rig.service.template_name == "goal")
    assert (await rig.send("move", {"to": "view1"})).ok
    await wait(rig, lambda: rig.service.phase is Phase.IDLE)


def view_error(rig: ServiceRig, spec: str) -> dict[str, float]:
    return pose_errors(rig.oTc(), ViewSpec.parse(spec).oTc())


def test_teach_move_position_reaches_the_taught_view(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with running(tmp_path) as rig:
            await teach_goal_and_move_to_start(rig)
            assert view_error(rig, GOAL)["orientation_deg"] > 10.0
            reply = await rig.send("position", {"goal": "goal", "duration": 10})
            assert reply.ok, reply
            await wait(rig, lambda: rig.service.phase is Phase.HOLDING, cycles=1500)
            await cycles(rig, 20)
            error = view_error(rig, GOAL)
            print("daemon positioning error", error)
            assert error["orientation_deg"] < 1.0 and error["distance_mm"] < 1.0
            phases = [e.phase for e in rig.events if e.kind == "transition"]
            assert phases == [Phase.TEACHING, Phase.IDLE, Phase.MOVING, Phase.IDLE, Phase.INITIALIZING,
                              Phase.CALIBRATING, Phase.POSITIONING, Phase.HOLDING]
            last = rig.states[-1]
            assert last.phase is Phase.HOLDING and last.plane is not None and last.control_points is not None
            assert [s.timing.index for s in rig.states] == list(range(len(rig.states)))

    asyncio.run(scenario())
    assert TemplateStore(tmp_path).names() == ["goal"]  # on disk, for the next start


def test_a_view_spec_goal_is_reached_through_the_plane_estimate(tmp_path: Path) -> None:
    """No template of the goal exists: the daemon predicts it from p, q, d and its focal guess.

    The guess is 500 px; the world's camera has 309 px (45 degrees over 256 px). Bound: the paper's
    own result, 5 degrees, and 4 percent of the distance. View goals need the affine tracker."""
    goal = "d=0.5,slant=10,tilt=0,roll=0"

    async def scenario() -> None:
        async with running(tmp_path, views=[START, goal], vision={"tracker": "affine"}) as rig:
            assert (await rig.send("init")).ok
            await wait(rig, lambda: rig.service.phase is Phase.IDLE and rig.service.controller is not None)
            assert (await rig.send("position", {"goal": goal, "duration": 10})).ok
            await wait(rig, lambda: rig.service.phase is Phase.HOLDING, cycles=1500)
            error = view_error(rig, goal)
            print("view-spec goal error", error)
            assert error["orientation_deg"] < 5.0 and error["distance_mm"] < 0.04 * 500

    asyncio.run(scenario())


def test_losing_the_contour_stops_the_arm_in_the_same_cycle(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with running(tmp_path) as rig:
            await teach_and_track(rig)
            await cycles(rig, 5)
            world = rig.service.grabber.world  # type: ignore[attr-defined]
            wTo = world.object_pose()
            wTo[:3, 3] += [0.0, 0.0, -5.0]  # the object drops out of view
            world.set_object_pose(wTo)
            await wait(rig, lambda: rig.service.phase is Phase.LOST, cycles=20)
            lost_at = next(s.timing.index for s in rig.states if s.phase is Phase.LOST)
            assert rig.states[lost_at].commanded_velocities == [0.0] * 6
            await cycles(rig, 3)
            assert all(v == 0.0 for s in rig.states[lost_at:] for v in s.commanded_velocities)
            refused = await rig.send("track")
            assert not refused.ok and "reset first" in refused.error
            assert (await rig.send("reset")).ok and rig.service.phase is Phase.IDLE
            assert not rig.service.controller.locked  # a fresh init is needed

    asyncio.run(scenario())


def test_a_driver_fault_stops_the_arm_and_reset_recovers(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with running(tmp_path) as rig:
            arm = rig.service.arm
            real = arm._read_state

            async def broken() -> None:
                raise DriverConnectionError("link cut")

            arm._read_state = broken  # the device stops answering
            await wait(rig, lambda: rig.service.phase is Phase.FAULT, cycles=5)
            fault = next(e for e in rig.events if e.kind == "fault")
            assert "link cut" in fault.message and "arm is stopped" in fault.message
            assert not (await rig.send("teach", {"name": "x"})).ok
            arm._read_state = real  # the fault is gone
            answer = await rig.send("reset")
            assert answer.ok and rig.service.phase is Phase.IDLE

    asyncio.run(scenario())


def test_estop_latches_until_reset(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with running(tmp_path) as rig:
            assert (await rig.send("move", {"to": "view1"})).ok
            await cycles(rig, 5)
            assert (await rig.send("estop")).ok and rig.service.phase is Phase.ESTOP
            await cycles(rig, 10)
            velocity = np.abs(rig.service.arm.world.joint_velocities()).max()  # type: ignore[attr-defined]
            assert velocity < 1e-3
            for verb, body in (("move", {"to": "view0"}), ("teach", {"name": "a"}), ("position", {"goal": GOAL})):
                reply = await rig.send(verb, body)
                assert not reply.ok and "latched" in reply.error, reply
            assert (await rig.send("reset")).ok and rig.service.phase is Phase.IDLE

    asyncio.run(scenario())


BAD_REQUESTS = [
    ("teach", b"{not json", "Invalid JSON"),
    ("teach", b'{"name": 7}', "name: Input should be a valid string"),
    ("teach", b'{"name": "../../etc/passwd"}', "name: String should match pattern"),
    ("teach", b'{"name": "a", "force": true}', "force: Extra inputs are not permitted"),
    ("fly", b"{}", "unknown verb 'fly'"),
    ("position", b'{"goal": "d=5,slant=10"}', "goal distance 5.0 m outside"),
    ("position", b'{"goal": "d=0.5,slant=75"}', "goal slant 75.0 deg beyond"),
    ("position", b'{"goal": "d=0.5,slant=95"}', "slant must be within [0, 90)"),
    ("position", b'{"goal": "nosuch"}', "no template named 'nosuch'"),
    ("position", b'{"goal": "d=0.5,slant=10", "duration": -1}', "duration: Input should be greater than 0.5"),
    ("move", b'{"to": "view1", "joints": [0,0,0,0,0,0]}', "exactly one of"),
    ("move", b'{"joints": [0, 0, 0]}', "6 finite numbers"),
    ("move", b'{"joints": [9, 0, 0, 0, 0, 0]}', "beyond their limits"),
    ("calibrate", b"", "no contour is tracked"),
    ("config", b'{"key": "task.nope"}', "no key 'task.nope'"),
]


def test_bad_requests_get_an_error_and_change_nothing(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with running(tmp_path) as rig:
            await cycles(rig, 2)
            for verb, payload, says in BAD_REQUESTS:
                reply = await rig.send(verb, payload)
                assert not reply.ok and says in reply.error, (verb, payload, reply.error)
                assert rig.service.phase is Phase.IDLE and rig.service.activity is None
                assert rig.events[-1].kind == "refused" and says in rig.events[-1].message
            await cycles(rig, 2)
            assert rig.service.phase is Phase.IDLE

    asyncio.run(scenario())


def test_a_frozen_camera_is_a_fault_within_two_cycles(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with running(tmp_path) as rig:
            await teach_and_track(rig)
            grabber = rig.service.grabber
            frozen_at = rig.service._sensed.image_time  # the last good exposure
            ticks = iter(range(1, 10**6))

            async def frozen():  # the same old exposure, its timestamp creeping up by a microsecond
                return grabber.world.render(), frozen_at + 1e-6 * next(ticks)

            grabber._read_frame = frozen
            first = rig.service.cycle_index
            await wait(rig, lambda: rig.service.phase is Phase.FAULT, cycles=5)
            assert rig.service.cycle_index - first <= 2
            fault = next(e for e in rig.events if e.kind == "fault")
            assert "camera is stale" in fault.message
            assert rig.states[-1].commanded_velocities == [0.0] * 6

    asyncio.run(scenario())


def test_a_safety_limit_hit_is_an_event_and_the_command_is_held(tmp_path: Path) -> None:
    """A workspace box just above the camera: the move up to the start view is stopped at its edge,
    and ends once the gate has held it still for a second."""
    async def scenario() -> None:
        async with running(tmp_path) as rig:
            await cycles(rig, 2)
            world = rig.service.grabber.world
            z = world.camera_pose()[2, 3]
            box = {"workspace_min": (-2.0, -2.0, -2.0), "workspace_max": (2.0, 2.0, z + 0.01)}
            rig.service.guard.limits = rig.service.config.limits.model_copy(update=box)
            assert (await rig.send("move", {"to": "view1"})).ok
            await wait(rig, lambda: any("workspace" in e.message for e in rig.events if e.kind == "limit"),
                            cycles=300)
            await cycles(rig, 10)
            assert world.camera_pose()[2, 3] < z + 0.01 + 0.005  # held at the box, give or take a cycle
            workspace = [e for e in rig.events if e.kind == "limit" and "workspace" in e.message]
            assert len(workspace) == 1  # said when it starts, not every cycle it holds
            # held still for a second, the move cannot go on: it ends, saying why
            await wait(rig, lambda: rig.service.phase is Phase.IDLE, cycles=30)
            ended = [e for e in rig.events if e.kind == "fault"]
            assert len(ended) == 1 and "safety gate has held the arm still" in ended[0].message
            assert "workspace" in ended[0].message and ended[0].previous is Phase.MOVING

    asyncio.run(scenario())


def test_a_driver_that_stops_answering_is_a_fault_within_the_cycle_budget(tmp_path: Path) -> None:
    """The arm's link goes silent (its read never returns): the cycle's I/O budget, 0.25 s of wall
    time, runs out long before the driver's own 1 s timeout would."""
    async def scenario() -> None:
        async with running(tmp_path) as rig:
            await cycles(rig, 3)
            arm = rig.service.arm
            real = arm._read_state

            async def silent():
                await asyncio.Event().wait()

            arm._read_state = silent
            loop = asyncio.get_running_loop()
            started = loop.time()
            while rig.service.phase is not Phase.FAULT:
                await asyncio.sleep(0.01)
                assert loop.time() - started < 1.0, "not a fault within the budget"
            fault = next(e for e in rig.events if e.kind == "fault")
            assert "did not answer within the cycle's I/O budget (0.25 s)" in fault.message
            still = await rig.send("reset")
            assert not still.ok and "still does not answer" in still.error
            arm._read_state = real  # the link is back
            assert (await rig.send("reset")).ok and rig.service.phase is Phase.IDLE

    asyncio.run(scenario())


def test_a_box_the_object_does_not_fill_refuses_teaching_and_nothing_moves(tmp_path: Path) -> None:
    """The box a person drew is checked against what teaching finds in it: one that reaches far to
    the right of the object is refused with the reason, nothing is stored and the arm never moved;
    a box as a person draws it around the object teaches it."""
    async def scenario() -> None:
        async with running(tmp_path) as rig:
            q0 = rig.world.joint_positions()
            drawn = person_box(rig, np.random.default_rng(0))
            wide = {**drawn, "x1": min(250.0, drawn["x1"] + 1.5 * (drawn["x1"] - drawn["x0"]))}
            assert (await rig.send("teach", {"name": "goal", "box": wide})).ok  # accepted; the check comes after
            await wait(rig, lambda: any(e.kind == "fault" for e in rig.events))
            fault = next(e for e in rig.events if e.kind == "fault")
            assert "does not fill the box" in fault.message, fault.message
            assert rig.service.store.names() == [] and np.allclose(rig.world.joint_positions(), q0, atol=1e-6)
            assert (await rig.send("teach", {"name": "goal", "box": drawn})).ok
            await wait(rig, lambda: rig.service.template_name == "goal" and rig.service.phase is Phase.IDLE)
            assert rig.service.store.names() == ["goal"]

    asyncio.run(scenario())


def test_a_drivers_own_timeout_is_a_fault_that_says_what_timed_out(tmp_path: Path) -> None:
    """A driver's :class:`DriverTimeoutError` is a ``TimeoutError`` too; the fault names it and its
    message, not the cycle's budget (which a frame-reading cycle does not even have)."""
    async def scenario() -> None:
        async with running(tmp_path) as rig:
            await cycles(rig, 3)
            arm = rig.service.arm

            async def timed_out():
                raise DriverTimeoutError("no joint state from the board within 1.0 s")

            arm._read_state = timed_out
            await wait(rig, lambda: rig.service.phase is Phase.FAULT, cycles=5)
            fault = next(e for e in rig.events if e.kind == "fault")
            assert fault.message.startswith("DriverTimeoutError: no joint state from the board within 1.0 s")
            assert "I/O budget" not in fault.message

    asyncio.run(scenario())


def test_a_driver_fault_during_an_emergency_stop_keeps_it_latched(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with running(tmp_path) as rig:
            assert (await rig.send("estop")).ok
            arm = rig.service.arm

            async def broken() -> None:
                raise DriverConnectionError("link cut")

            arm._read_state = broken
            await wait(rig, lambda: any(e.kind == "fault" for e in rig.events), cycles=5)
            await cycles(rig, 3)
            assert rig.service.phase is Phase.ESTOP
            faults = [e for e in rig.events if e.kind == "fault"]
            assert len(faults) == 1 and "stays latched" in faults[0].message

    asyncio.run(scenario())


def test_resetting_an_estop_while_a_driver_is_down_faults_at_once(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with running(tmp_path) as rig:
            assert (await rig.send("estop")).ok
            arm = rig.service.arm
            real = arm._read_state

            async def broken() -> None:
                raise DriverConnectionError("link cut")

            arm._read_state = broken
            await wait(rig, lambda: any(e.kind == "fault" for e in rig.events), cycles=5)
            arm._read_state = real
            assert (await rig.send("reset")).ok
            await wait(rig, lambda: rig.service.phase is Phase.FAULT, cycles=3)  # the arm is still in error
            assert (await rig.send("reset")).ok and rig.service.phase is Phase.IDLE  # reconfigured

    asyncio.run(scenario())


def test_a_reloaded_log_level_reaches_the_chatty_libraries_too(tmp_path: Path) -> None:
    """canopen narrates every PDO mapping entry at INFO, so it is kept at WARNING unless the daemon
    logs at debug; a SIGHUP to debug (``Service.reload``) must lift that as a start at debug does."""
    root, chatty = logging.getLogger(), logging.getLogger("canopen")
    levels = root.level, chatty.level

    async def scenario() -> None:
        async with running(tmp_path) as rig:
            sim = {"views": [GOAL, START], "speed": 0}
            notes = rig.service.reload(load(None, data_dir=tmp_path, sim=sim, log_level="debug"))
            assert "applied: log_level" in notes[0]
            assert (root.level, chatty.level) == (logging.DEBUG, logging.NOTSET)
            rig.service.reload(load(None, data_dir=tmp_path, sim=sim, log_level="info"))
            assert (root.level, chatty.level) == (logging.INFO, logging.WARNING)

    try:
        asyncio.run(scenario())
    finally:
        root.setLevel(levels[0])
        chatty.setLevel(levels[1])


def test_positioning_calibrates_with_one_diagonal_leg_and_falls_back_to_the_axes(tmp_path: Path,
                                                                                 monkeypatch: Any) -> None:
    """Before positioning to a template the daemon calibrates with one fixating translation back along
    the camera's diagonal (0.4 s at 10 Hz, measured on the move); when it does not tell the plane it
    adds the paper's three axes, out and back, and fits all seven moves. Forced here: the first fit
    fails as a textured table made it fail (a divergence implying no depth). Judged by the world's
    poses."""
    import daemon.activities as activities

    fits: list[int] = []
    real = activities.calibrate_plane

    def failing_first(moves: Any, **kwargs: Any) -> Any:
        fits.append(len(moves))
        if len(fits) == 1:
            raise ValueError("measured divergence gives a non-positive inverse depth -0.1 1/m")
        return real(moves, **kwargs)

    async def scenario(fail: bool) -> float:
        async with running(tmp_path / str(fail)) as rig:
            await teach_goal_and_move_to_start(rig)
            assert (await rig.send("position", {"goal": "goal"})).ok
            await wait(rig, lambda: rig.service.phase is Phase.HOLDING, cycles=1500)
            error = view_error(rig, GOAL)
            assert error["orientation_deg"] < 1.0 and error["distance_mm"] < 1.0, error
            times = {e.phase: e.t for e in rig.events if e.kind == "transition"}
            now_positioning = [e.message for e in rig.events if e.phase is Phase.POSITIONING]
            assert ("calibrated with the axes' legs" in now_positioning[0]) is fail, now_positioning
            return times[Phase.POSITIONING] - times[Phase.CALIBRATING]

    assert asyncio.run(scenario(False)) < 0.6
    monkeypatch.setattr(activities, "calibrate_plane", failing_first)
    assert asyncio.run(scenario(True)) > 7 * 0.4
    assert fits == [1, 7]


def test_a_calibration_pinned_at_a_bound_after_the_axes_legs_is_refused_not_believed(tmp_path: Path,
                                                                                    monkeypatch: Any) -> None:
    """Both fits, the diagonal leg's and the one with the axes' legs added, stop at the estimator's
    depth bound (forced here, as a contour off the object would make them): the positioning ends
    with the reason and what to do, the arm still, instead of servoing from a plane 5 cm away."""
    import daemon.activities as activities

    fits: list[int] = []

    def pinned(moves: Any, **kwargs: Any) -> PlaneEstimate:
        fits.append(len(moves))
        return PlaneEstimate(0.1, 0.0, kwargs["d_range"][0])

    monkeypatch.setattr(activities, "calibrate_plane", pinned)

    async def scenario() -> None:
        async with running(tmp_path) as rig:
            await teach_goal_and_move_to_start(rig)
            assert (await rig.send("position", {"goal": "goal"})).ok
            await wait(rig, lambda: rig.service.phase is Phase.IDLE and fits == [1, 7], cycles=1500)
            said = [e.message for e in rig.events if "calibration:" in e.message]
            assert said and "pinned at a bound: d 0.050 m" in said[-1] and "check that it is on the object" in said[-1]
            assert not any(e.phase is Phase.POSITIONING for e in rig.events)
            await wait(rig, lambda: np.max(np.abs(rig.service.joints.velocity)) < 1e-3, cycles=10)
            await cycles(rig, 10)
            assert np.max(np.abs(rig.service.joints.velocity)) < 1e-3  # and stays still
            assert rig.service.phase is Phase.IDLE and fits == [1, 7]

    asyncio.run(scenario())
