"""The shipped backends on the simulated rig, set up for the conformance suite, with the hooks only
the owner of the simulated world can provide.

- :func:`pybullet_hooks`: the ``hide_object`` hook of the ``pybullet`` backends built by registry name
  (``python -m drivers.conformance --frame-grabber pybullet ...`` finds it through the entry-point
  group ``contourservo.conformance``): the object is moved far below the table and put back.
- :func:`subject`: an async context manager giving a :class:`~drivers.conformance.checks.Subject`
  of ``pybullet``, ``vme`` (the emulated boards on virtual serial lines) or ``can`` (six emulated
  CiA 402 drives on a ``virtual`` python-can bus), all in process and in lockstep virtual time, with
  ``hide_object`` (the world's object moved away) and, where there is a link, ``cut_link`` (the
  serial line cut, the CAN bus off).
"""

from __future__ import annotations

import itertools
from collections.abc import AsyncIterator
from contextlib import AbstractAsyncContextManager, AsyncExitStack, asynccontextmanager

from drivers.can import CanArm
from drivers.conformance.checks import Hooks, Role, Subject
from protocol.views import ViewSpec
from sim.backend import PyBulletFrameGrabber, SimRig
from sim.can.rig import DriveRig
from sim.vme.link import LinkConfig
from sim.vme.rig import VmeBoards, VmeSettings
from sim.world import World, WorldConfig

DEFAULT_VIEW = "d=0.5,slant=15"
SUBJECTS = ("pybullet", "vme", "can")

VME_BAUD = 115200
"""The emulated boards' line rate in the suite: a raw frame takes 6 s of virtual time instead of
17 s at 38400 baud, which the frame checks (a dozen frames) feel in wall time too."""

_channels = itertools.count()

NO_LINK = {"cut_link": "the pybullet world is in process: there is no link to cut"}


@asynccontextmanager
async def _hidden(world: World) -> AsyncIterator[None]:
    """The object 50 m below the table for the duration: the camera sees the table top alone."""
    wTo = world.object_pose()
    away = wTo.copy()
    away[2, 3] -= 50.0
    world.set_object_pose(away)
    try:
        yield
    finally:
        world.set_object_pose(wTo)


def pybullet_hooks(subject: Subject) -> Hooks:
    """``hide_object`` for a ``pybullet`` grabber built by name; the world has no link to cut."""
    grabber = subject.frame_grabber
    if not isinstance(grabber, PyBulletFrameGrabber):
        return Hooks(absent={"hide_object": "only a pybullet grabber's world can hide its object"} | NO_LINK)
    return Hooks(hide_object=lambda: _hidden(grabber.world), absent=NO_LINK)


@asynccontextmanager
async def subject(
    backend: str, *, target: str = "book", view: str = DEFAULT_VIEW, seed: int = 0
) -> AsyncIterator[Subject]:
    """The ``backend`` drivers (unconfigured) on a fresh simulated rig with the arm at ``view``;
    everything is closed on exit."""
    if backend not in SUBJECTS:
        raise ValueError(f"no simulated subject {backend!r}; known: {', '.join(SUBJECTS)}")
    async with SimRig(WorldConfig(seed=seed, target=target)) as sim, AsyncExitStack() as stack:
        sim.world.place_object_for([ViewSpec.parse(view).oTc()])
        sim.world.reset_joints(sim.world.placement_joints[0])

        def hide() -> AbstractAsyncContextManager[None]:
            return _hidden(sim.world)

        if backend == "pybullet":
            yield Subject(clock=sim.clock, frame_grabber=sim.grabber, arm=sim.arm,
                          hooks=Hooks(hide_object=hide, absent=NO_LINK))
        elif backend == "vme":
            link = LinkConfig(baud=VME_BAUD)
            boards = stack.enter_context(VmeBoards(sim, VmeSettings(grabber_link=link, arm_link=link, seed=seed)))

            @asynccontextmanager
            async def cut(role: Role) -> AsyncIterator[None]:
                line = boards.grabber_line if role == "frame_grabber" else boards.arm_line
                line.cut(True)
                try:
                    yield
                finally:
                    line.cut(False)

            yield Subject(clock=sim.clock, frame_grabber=boards.grabber, arm=boards.arm,
                          hooks=Hooks(hide_object=hide, cut_link=cut))
        else:
            channel = f"contourservo-conformance-{next(_channels)}"
            drives = stack.enter_context(DriveRig(sim.world, sim.clock, channel=channel, seed=seed))
            drives.attach(sim.clock)
            arm = stack.enter_context(CanArm(clock=sim.clock, interface="virtual", channel=channel))

            @asynccontextmanager
            async def bus_off(role: Role) -> AsyncIterator[None]:
                drives.set_bus_off(True)
                try:
                    yield
                finally:
                    drives.set_bus_off(False)

            yield Subject(clock=sim.clock, arm=arm, hooks=Hooks(cut_link=bus_off))
