"""``calibrate --hand-eye`` on the PyBullet world: the mount the controller believes rotated 5 degrees
off, the turns measure it, and the daemon believes the truth from then on; judged against the
world's own mount, never the image."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np

from daemon.contourctl import _body, build_parser
from protocol.config import load
from protocol.messages import Phase, parse_request
from protocol.views import ViewSpec
from sim.scenarios import perturbed_hand_eye
from sim.service_rig import ServiceRig, service_rig
from sim.spec import pose_errors
from sim.world import WorldConfig, rotation_angle


def mount_error_deg(rig: ServiceRig, fTc: np.ndarray) -> float:
    return float(np.degrees(rotation_angle(rig.world.fTc[:3, :3].T @ fTc[:3, :3])))


async def teach_then_check(rig: ServiceRig) -> tuple[bool, str]:
    assert (await rig.send("teach", {"name": "goal"})).ok
    assert await rig.until(lambda: rig.service.phase is Phase.IDLE and rig.service.template_name == "goal", 500)
    reply = await rig.send("calibrate", {"hand_eye": True})
    if reply.ok:
        assert await rig.until(lambda: rig.service.phase is Phase.IDLE, 1000)
    return reply.ok, reply.error or ""


def test_the_turns_measure_the_mount_and_the_daemon_believes_it(tmp_path: Path) -> None:
    view = ViewSpec.parse("d=0.6,slant=25,tilt=60,roll=10")
    believed = perturbed_hand_eye(np.asarray(WorldConfig().fTc, dtype=float), 5.0, np.random.default_rng(3))

    async def scenario() -> None:
        async with service_rig(load(None), [view.oTc()], data_dir=tmp_path, hand_eye=believed) as rig:
            assert abs(mount_error_deg(rig, rig.service.hand_eye) - 5.0) < 1e-6
            ok, _ = await teach_then_check(rig)
            assert ok
            assert mount_error_deg(rig, rig.service.hand_eye) < 0.5  # from 5
            assert np.array_equal(rig.service.controller.fTc, rig.service.hand_eye)  # the servo turns with it
            assert np.array_equal(rig.service.guard.hand_eye, rig.service.hand_eye)
            said = [e.message for e in rig.events if e.kind == "info" and "camera mount" in e.message]
            assert said and "deg off about" in said[-1] and "[model] hand_eye = [[" in said[-1]
            back = pose_errors(rig.oTc(), view.oTc())  # out and back: where it started
            assert back["orientation_deg"] < 0.2 and back["distance_mm"] < 1.0

    asyncio.run(scenario())


def test_without_room_to_turn_the_check_is_refused_and_nothing_moves(tmp_path: Path) -> None:
    view = ViewSpec.parse("d=0.3,slant=10,tilt=0,roll=0")  # the L fills most of the view

    async def scenario() -> None:
        async with service_rig(load(None), [view.oTc()], data_dir=tmp_path) as rig:
            before = rig.oTc()
            ok, error = await teach_then_check(rig)
            assert not ok and "px to the image's border" in error and "move the camera back" in error
            assert pose_errors(rig.oTc(), before)["orientation_deg"] < 1e-3
            assert rig.service.phase is Phase.IDLE

    asyncio.run(scenario())


def test_contourctl_asks_for_the_check_and_a_plain_calibrate_stays_the_plane() -> None:
    parser = build_parser()
    asked = parser.parse_args(["calibrate", "--hand-eye"])
    assert _body(asked, parser) == {"hand_eye": True}
    assert _body(parser.parse_args(["calibrate"]), parser) == {}
    assert parse_request("calibrate", b"").hand_eye is False  # an older client's empty request
    assert parse_request("calibrate", b'{"hand_eye": true}').hand_eye is True
