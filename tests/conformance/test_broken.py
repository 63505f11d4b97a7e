"""The suite catches broken backends: each deliberately wrong backend here fails the check meant to
catch it, with a message that says what is wrong.

The broken backends are the ``pybullet`` ones with one hook changed, on a simulated rig's world and
clock: an arm that ignores commands, one that moves the wrong way, one that declares a watchdog it
does not have; a grabber whose timestamps go backwards, one whose read hangs (cut off by the base's
timeout), and one that bypasses the base and hangs (cut off by the suite's own bound).
"""

from __future__ import annotations

import asyncio
import re

import pytest

from drivers.base import Frame
from drivers.conformance.checks import WALL_MARGIN, Outcome, Subject, run_checks
from sim.backend import PyBulletArm, PyBulletFrameGrabber, SimRig
from sim.world import WorldConfig


class IgnoresCommands(PyBulletArm):
    async def _command_velocities(self, qdot):
        self._last_command_time = self.clock.now()


class WrongSign(PyBulletArm):
    async def _command_velocities(self, qdot):
        await super()._command_velocities(-qdot)


class NoWatchdog(PyBulletArm):
    """Declares a 0.5 s command timeout, never stops by itself."""

    def _watchdog(self, dt):
        pass


class BackwardsTimestamps(PyBulletFrameGrabber):
    async def _read_frame(self):
        image, t = await super()._read_frame()
        return image, t - 0.1 * self._seq  # 25 fps: each frame 0.06 s before the previous one


class HangsOnRead(PyBulletFrameGrabber):
    async def _read_frame(self):
        await asyncio.Event().wait()


class HangsPastTheBase(PyBulletFrameGrabber):
    """Overrides the public read (which a backend must not): the base's timeout never sees it."""

    async def read_frame(self) -> Frame:
        await asyncio.Event().wait()
        raise AssertionError("unreachable")


def results(cls, role: str, check: str, **kwargs) -> tuple[Outcome, str]:
    async def main() -> tuple[Outcome, str]:
        async with SimRig(WorldConfig()) as sim:
            driver = cls(sim.world, sim.clock, **kwargs)
            subject = Subject(clock=sim.clock, **{role: driver})
            (result,) = await run_checks(subject, {f"{role}.{check}"})
            return result.outcome, result.reason

    return asyncio.run(main())


@pytest.mark.parametrize(
    ("cls", "role", "check", "message"),
    [
        (IgnoresCommands, "arm", "motion", r"joint 0 commanded [-+]0\.200 rad/s moved \+0\.0000 rad, expected"),
        (WrongSign, "arm", "motion", r"joint 0 commanded [-+]0\.200 rad/s moved [-+]0\.1\d+ rad \(wrong sign\)"),
        (NoWatchdog, "arm", "watchdog", (r"joint \d still moves 0\.80 s after the last command; the arm declares "
                                         r"a command_timeout of 0\.5 s")),
        (BackwardsTimestamps, "frame_grabber", "frames", (r"strictly increasing timestamps\): DriverError: "
                                                          r".*gave timestamp .*, not after")),
    ],
    ids=["ignores-commands", "wrong-sign", "no-watchdog", "timestamps-backwards"],
)
def test_a_broken_backend_fails_its_check_with_a_clear_message(cls, role, check, message) -> None:
    outcome, reason = results(cls, role, check)
    assert outcome is Outcome.FAIL
    assert re.search(message, reason), reason


def test_a_read_that_hangs_is_cut_off_by_the_timeout_and_reported() -> None:
    outcome, reason = results(HangsOnRead, "frame_grabber", "frames", timeout=0.3)
    assert outcome is Outcome.FAIL
    assert "DriverTimeoutError" in reason and "read_frame timed out after 0.3 s" in reason, reason


def test_a_backend_that_hangs_past_the_base_is_cut_off_by_the_suite() -> None:
    outcome, reason = results(HangsPastTheBase, "frame_grabber", "frames", timeout=0.3)
    assert outcome is Outcome.FAIL
    assert f"read_frame() #0 hung: no answer within {0.3 + WALL_MARGIN:.1f} s" in reason, reason


def test_the_unbroken_backends_pass_the_same_checks() -> None:
    """The same checks on the backends the broken ones derive from: what fails above is the breakage."""
    for cls, role, check in ((PyBulletArm, "arm", "motion"), (PyBulletArm, "arm", "watchdog"),
                             (PyBulletFrameGrabber, "frame_grabber", "frames")):
        assert results(cls, role, check) == (Outcome.PASS, "")
