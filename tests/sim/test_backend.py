"""The ``pybullet`` backend end to end on a real :class:`~sim.world.World`, stepped in lockstep by a
:class:`~drivers.clock.VirtualClock` (:class:`~sim.backend.SimRig`).

Ground truths: the frame rate and the clock for timestamps; ``qdot * dt`` and the base joint's
rotation of the camera about the world z axis for motion; the target's outline projected with the
full pinhole model (:func:`protocol.frames.project`) and intersected with each search normal for the
edges found in a rendered frame.
"""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from numpy.testing import assert_allclose

from drivers.base import LifecycleState
from drivers.clock import VirtualClock
from drivers.edges import EdgeSearch
from drivers.errors import DriverConnectionError, DriverLimitError
from protocol.contour import Samples, fit_control_points
from protocol.frames import inv_transform, project, rot_x, rot_z, transform
from sim.backend import PyBulletArm, SimRig
from sim.world import LIFT, World, WorldConfig

HOLD_TOL = 3e-3  # rad: how far a joint may sag in 1 s under a zero-velocity command (velocity motors)


def look_at_target(world: World) -> None:
    """The book on the table at (0.45, 0, 0) turned 0.3 rad; the camera 42 cm above, tilted 15 deg."""
    world.set_object_pose(transform(rot_z(0.3), [0.45, 0.0, 0.0]))
    world.set_table_height(-LIFT)
    world.move_camera_to(transform(rot_x(np.pi) @ rot_x(np.radians(15.0)), [0.45, -0.1, 0.42]))


@pytest.fixture
def rig():
    sim_rig = SimRig(WorldConfig(), frame_rate=25.0, command_timeout=0.5)
    try:
        look_at_target(sim_rig.world)
        asyncio.run(sim_rig.start())
        yield sim_rig
    finally:
        sim_rig.close()


def run(coro):
    return asyncio.run(coro)


def test_frames_have_the_declared_size_and_strictly_increasing_timestamps(rig: SimRig) -> None:
    caps = rig.grabber.capabilities
    assert (caps.width, caps.height) == (256, 256)
    assert caps.full_frames and not caps.onboard_edge_search

    async def scenario() -> list:
        frames = [await rig.grabber.read_frame() for _ in range(4)]  # back to back: the camera paces them
        await rig.clock.sleep_until(1.0)
        frames.append(await rig.grabber.read_frame())  # the camera is ready: exposed at once
        return frames

    frames = run(scenario())
    for frame in frames:
        assert frame.image.shape == (caps.height, caps.width) and frame.image.dtype == np.uint8
    assert [f.seq for f in frames] == [0, 1, 2, 3, 4]
    assert_allclose([f.timestamp for f in frames], [0.0, 0.04, 0.08, 0.12, 1.0], rtol=0, atol=1e-12)
    assert_allclose(rig.world.time, rig.clock.now(), rtol=0, atol=1e-12)  # the world kept in lockstep
    assert frames[0].image.std() > 20  # the dark book on the light table is in view


@pytest.mark.parametrize(("joint", "rate"), [(0, 0.4), (1, -0.2), (3, -0.6), (5, 1.0)])
def test_a_velocity_command_moves_that_joint_by_qdot_dt(rig: SimRig, joint: int, rate: float) -> None:
    qdot = np.zeros(6)
    qdot[joint] = rate

    async def scenario():
        before = await rig.arm.read_state()
        for k in range(10):  # renewed at 10 Hz, like the daemon's loop
            await rig.arm.command_velocities(qdot)
            await rig.clock.sleep_until(0.1 * (k + 1))
        return before, await rig.arm.read_state()

    before, after = run(scenario())
    assert_allclose(after.timestamp - before.timestamp, 1.0, rtol=1e-12)
    moved = after.position - before.position
    assert_allclose(moved[joint], rate * 1.0, rtol=0.01)
    others = np.delete(moved, joint)
    assert_allclose(others, 0.0, atol=HOLD_TOL)
    assert_allclose(after.velocity[joint], rate, rtol=0.01)
    assert rig.arm.watchdog_trips == 0


def test_the_base_joint_turns_the_camera_about_the_world_z_axis(rig: SimRig) -> None:
    wTc_before = rig.world.camera_pose()

    async def scenario() -> None:
        for k in range(5):
            await rig.arm.command_velocities([0.3, 0, 0, 0, 0, 0])
            await rig.clock.sleep_until(0.1 * (k + 1))

    run(scenario())
    x0, y0 = wTc_before[:2, 3]
    x1, y1 = rig.world.camera_pose()[:2, 3]
    turned = np.arctan2(x0 * y1 - y0 * x1, x0 * x1 + y0 * y1)
    assert_allclose(turned, 0.3 * 0.5, rtol=0.01)  # counter-clockwise seen from above for qdot > 0


def test_zero_velocity_holds(rig: SimRig) -> None:
    async def scenario():
        await rig.arm.command_velocities([0.5, 0.3, 0, 0, 0, 0.5])
        await rig.clock.sleep_until(0.2)
        await rig.arm.stop()
        await rig.clock.sleep_until(0.3)
        held = await rig.arm.read_state()
        await rig.clock.sleep_until(1.3)
        return held, await rig.arm.read_state()

    held, later = run(scenario())
    assert_allclose(later.position - held.position, 0.0, atol=HOLD_TOL)
    assert_allclose(later.velocity, 0.0, atol=HOLD_TOL)


def test_the_watchdog_stops_the_arm_when_commands_stop_coming(rig: SimRig) -> None:
    rate, timeout = 0.5, rig.arm.capabilities.command_timeout
    assert timeout == 0.5

    async def scenario():
        before = await rig.arm.read_state()
        await rig.arm.command_velocities([rate, 0, 0, 0, 0, 0])  # and then nothing
        await rig.clock.sleep_until(2.0)
        return before, await rig.arm.read_state()

    before, after = run(scenario())
    assert rig.arm.watchdog_trips == 1
    # moved for the timeout, give or take one physics tick, not for the whole 2 s
    assert_allclose(after.position[0] - before.position[0], rate * timeout, atol=rate * 2 / 240)
    assert_allclose(after.velocity, 0.0, atol=HOLD_TOL)
    assert rig.arm.state is LifecycleState.ACTIVE  # stopping is the device's own safety, not a failure


def test_commands_beyond_the_urdf_speed_are_refused_and_the_arm_stays_put(rig: SimRig) -> None:
    vmax = rig.arm.capabilities.velocity_limits
    assert_allclose(vmax, 3.14, rtol=0)  # xarm6_robot.urdf rates every joint at 3.14 rad/s

    async def scenario():
        before = await rig.arm.read_state()
        with pytest.raises(DriverLimitError):
            await rig.arm.command_velocities([0, 0, 0, 0, 0, 3.2])
        await rig.clock.sleep_until(0.5)
        return before, await rig.arm.read_state()

    before, after = run(scenario())
    assert_allclose(after.position - before.position, 0.0, atol=HOLD_TOL)
    assert rig.arm.state is LifecycleState.ACTIVE


def _normal_hits(points: np.ndarray, normals: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Signed distance along each normal to the nearest crossing of the closed polygon (NaN if none)."""
    a = polygon[None, :, :]
    e = np.roll(polygon, -1, axis=0)[None, :, :] - a
    p, n = points[:, None, :], normals[:, None, :]
    det = n[..., 0] * -e[..., 1] + e[..., 0] * n[..., 1]  # det [n, -e]
    r = a - p
    with np.errstate(divide="ignore", invalid="ignore"):
        o = (r[..., 0] * -e[..., 1] + e[..., 0] * r[..., 1]) / det
        u = (n[..., 0] * r[..., 1] - n[..., 1] * r[..., 0]) / det
    o = np.where((np.abs(det) > 1e-12) & (u >= 0) & (u <= 1), o, np.nan)
    nearest = np.nanargmin(np.where(np.isnan(o), np.inf, np.abs(o)), axis=1)
    return o[np.arange(len(points)), nearest]


def test_the_base_class_edge_search_finds_the_targets_silhouette_in_a_rendered_frame(rig: SimRig) -> None:
    world = rig.world
    corners_o = np.c_[world.target_outline(), np.ones(len(world.target_outline()))]
    corners_c = (inv_transform(world.camera_pose()) @ world.object_pose() @ corners_o.T).T[:, :3]
    polygon = project(corners_c, world.intrinsics)  # the book's silhouette, full perspective
    along = np.linspace(0, 1, 40, endpoint=False)[:, None]
    dense = np.concatenate([a + along * (b - a) for a, b in zip(polygon, np.roll(polygon, -1, axis=0), strict=True)])
    samples = fit_control_points(dense, 16).sample(64)
    inside = Samples(samples.points - 3.0 * samples.normals, samples.normals)  # a contour 3 px too small
    truth = _normal_hits(inside.points, inside.normals, polygon)

    report = run(rig.grabber.search_edges(inside, EdgeSearch(search_range=8)))

    assert report.seq == 0 and report.timestamp == 0.0
    in_range = np.abs(truth) < 7.0
    assert in_range.mean() > 0.9  # the set-up is as intended: nearly every normal crosses within range
    assert report.edges.found[in_range].mean() > 0.95
    hit = in_range & report.edges.found
    # tiny renderer, noise sigma 2 grey levels: sub-pixel edges within 0.75 px (measured 0.58), typically 0.2
    assert_allclose(report.edges.offsets[hit], truth[hit], atol=0.75)
    assert np.median(np.abs(report.edges.offsets[hit] - truth[hit])) < 0.3


def test_a_ten_hertz_loop_runs_in_lockstep_with_the_world(rig: SimRig) -> None:
    samples = fit_control_points(np.array([[60.0, 60], [200, 60], [200, 200], [60, 200]]), 12).sample(32)

    async def scenario() -> list[float]:
        stamps, deadline = [], 0.0
        for _ in range(20):
            report = await rig.grabber.search_edges(samples, EdgeSearch())
            await rig.arm.read_state()
            await rig.arm.command_velocities([0.2, 0, 0, 0, 0, 0])
            stamps.append(report.timestamp)
            deadline += 0.1
            await rig.clock.sleep_until(deadline)
        return stamps

    stamps = run(scenario())
    assert_allclose(stamps, 0.1 * np.arange(20), rtol=0, atol=1e-9)  # no drift, no waiting on the camera
    assert_allclose([rig.clock.now(), rig.world.time], 2.0, rtol=1e-12)


def test_a_disconnected_world_is_a_connection_error() -> None:
    world = World(WorldConfig())
    world.close()
    arm = PyBulletArm(world, VirtualClock())
    with pytest.raises(DriverConnectionError, match="disconnected"):
        run(arm.configure())
    assert arm.state is LifecycleState.ERROR
    arm.close()
    assert arm.state is LifecycleState.CLOSED
