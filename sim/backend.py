"""The ``pybullet`` backend: a frame grabber and an arm on top of the simulated :class:`~sim.world.World`.

Both run in lockstep with a :class:`~drivers.clock.VirtualClock` whose advance callbacks step the
world (:class:`SimRig` wires that up): whatever waits on the clock moves the physics exactly over the
virtual time that passes, and nothing here sleeps in wall time.

- :class:`PyBulletFrameGrabber` renders the world's camera on request, like a triggered camera that
  accepts at most ``frame_rate`` triggers per second: a request is exposed at once, or when the
  camera is ready again. It delivers full frames and searches no edges itself, so the daemon's
  ``search_edges`` runs the shared kernel on its frames (in :class:`~drivers.base.FrameGrabber`).
- :class:`PyBulletArm` drives the joints' velocity motors, reports joint states, refuses commands
  beyond the URDF's rated joint speeds, and has a command watchdog: if no command arrives for
  ``command_timeout`` seconds of virtual time while the arm moves, it commands zero velocity itself.
  The watchdog is an advance callback, checked after every physics tick.

The drivers do not own a world they are given: closing them stops the arm but leaves the world to
its owner. Built by name from a configuration (:meth:`PyBulletArm.from_options`, as ``contourd
--sim`` does), the two drivers on one clock share one world made from their options (``object``,
``views``, ``seed``), which the last of them to close closes.
"""

from __future__ import annotations

import inspect
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

import numpy as np
import pybullet as p
import pybullet_data
from numpy.typing import NDArray

from drivers.base import (
    Arm,
    ArmCapabilities,
    Closing,
    FrameGrabber,
    FrameGrabberCapabilities,
    JointState,
    PixelFormat,
    bring_up,
)
from drivers.clock import Clock, PacedClock, VirtualClock
from drivers.errors import DriverConfigError, DriverConnectionError
from protocol.views import ViewSpec
from sim.world import URDF, World, WorldConfig

FloatArray = NDArray[np.float64]

log = logging.getLogger(__name__)


WORLD_OPTIONS = ("object", "views", "seed")
"""Options that describe the shared world rather than one driver."""


@dataclass
class _Shared:
    world: World
    key: tuple[Any, ...]
    users: int
    unhook: Callable[[], None]


_SHARED: dict[int, _Shared] = {}  # by id() of the clock that steps the world


def _attach(clock: Clock, object: str = "book", views: Sequence[str] = ("d=0.5,slant=15",), seed: int = 0) -> World:
    """The world stepped by ``clock``, made (object placed so every view is reachable, the arm at the
    first view) by the first driver that asks."""
    if not isinstance(clock, VirtualClock):
        raise DriverConfigError("the pybullet backend steps its world on a virtual clock (contourd --sim); "
                                f"got {type(clock).__name__}")
    try:
        specs = tuple(ViewSpec.parse(v) for v in views)
    except ValueError as err:
        raise DriverConfigError(f"pybullet: views: {err}") from None
    if not specs:
        raise DriverConfigError("pybullet: views must name at least one view (the arm starts at the first)")
    key = (object, tuple(str(v) for v in specs), int(seed))
    shared = _SHARED.get(id(clock))
    if shared is not None:
        if shared.key != key:
            raise DriverConfigError(f"pybullet: both drivers share one world; options differ: {shared.key} vs {key}")
        shared.users += 1
        return shared.world
    try:
        world = World(WorldConfig(seed=int(seed), target=object))
    except ValueError as err:
        raise DriverConfigError(f"pybullet: {err}") from None
    try:
        world.place_object_for([v.oTc() for v in specs])
        world.reset_joints(world.placement_joints[0])
    except BaseException:
        world.close()
        raise
    _SHARED[id(clock)] = _Shared(world, key, 1, clock.on_advance(world.step))
    return world


def _release(driver: PyBulletFrameGrabber | PyBulletArm) -> None:
    """Let go of the shared world if ``driver`` was built from options (once)."""
    if driver._owns_share:
        driver._owns_share = False
        _detach(driver.clock)


def _detach(clock: Clock) -> None:
    shared = _SHARED.get(id(clock))
    if shared is None:
        return
    shared.users -= 1
    if shared.users == 0:
        del _SHARED[id(clock)]
        shared.unhook()
        shared.world.close()


def _build(cls: type[Any], clock: Clock, options: Mapping[str, Any]) -> Any:
    opts = dict(options)
    world_options = {k: opts.pop(k) for k in WORLD_OPTIONS if k in opts}
    try:
        inspect.signature(cls).bind(None, clock, **opts)
    except TypeError as err:
        raise DriverConfigError(f"{cls.__name__}: bad options {dict(options)!r}: {err}") from None
    world = _attach(clock, **world_options)
    try:
        driver = cls(world, clock, **opts)
    except BaseException:
        _detach(clock)
        raise
    driver._owns_share = True
    return driver


def _check_connected(world: World, who: str) -> None:
    if not p.getConnectionInfo(physicsClientId=world.client)["isConnected"]:
        raise DriverConnectionError(f"{who}: the PyBullet world (client {world.client}) is disconnected")


class PyBulletFrameGrabber(FrameGrabber):
    """The world's flange camera as a triggered grabber of full ``(H, W)`` uint8 frames.

    ``frame_rate`` (Hz) is the most triggers per second the camera accepts: a request less than
    ``1 / frame_rate`` after the previous exposure waits (on the clock) until the camera is ready.
    """

    def __init__(self, world: World, clock: VirtualClock, *, frame_rate: float = 60.0, timeout: float = 1.0) -> None:
        super().__init__(clock=clock, timeout=timeout)
        if not (math.isfinite(frame_rate) and frame_rate > 0):
            raise DriverConfigError(f"frame_rate must be positive (Hz), got {frame_rate}")
        self.world = world
        self._owns_share = False
        self.frame_rate = float(frame_rate)
        self._last_exposure: float | None = None
        self._capabilities = FrameGrabberCapabilities(
            width=world.intrinsics.width,
            height=world.intrinsics.height,
            full_frames=True,
            onboard_edge_search=False,
            pixel_format=PixelFormat.MONO8,
            exposure=world.config.exposure or None,
        )

    @property
    def capabilities(self) -> FrameGrabberCapabilities:
        return self._capabilities

    async def _on_configure(self) -> None:
        _check_connected(self.world, type(self).__name__)
        self._last_exposure = None

    @classmethod
    def from_options(cls, clock: Clock, options: Mapping[str, Any]) -> Self:
        """The grabber on the world shared by the drivers of ``clock`` (see the module docstring)."""
        return _build(cls, clock, options)

    def _on_close(self) -> None:
        """Nothing to release: the world is its owner's, or shared (released by :meth:`close`)."""

    def close(self) -> None:
        """Close, then let go of a shared world (not in ``_on_close``: a reconfigure keeps the world)."""
        try:
            super().close()
        finally:
            _release(self)

    async def _read_frame(self) -> tuple[NDArray[np.uint8], float]:
        _check_connected(self.world, type(self).__name__)
        t = self.clock.now()
        if self._last_exposure is not None:
            t = max(t, self._last_exposure + 1.0 / self.frame_rate)
        await self.clock.sleep_until(t)
        self._last_exposure = t
        return self.world.render(), t


class PyBulletArm(Arm):
    """The world's 6-joint arm under joint velocity control, with a command watchdog.

    ``command_timeout`` (s of clock time, or None for no watchdog): while the commanded velocity is
    not zero and no command has arrived for that long, the arm is stopped; ``watchdog_trips`` counts
    how often that happened. The clock must be the one that steps the world.
    """

    def __init__(
        self, world: World, clock: VirtualClock, *, command_timeout: float | None = 0.5, timeout: float = 1.0
    ) -> None:
        super().__init__(clock=clock, timeout=timeout)
        self.world = world
        self._owns_share = False
        lower, upper, vmax = world.joint_limits()
        self._capabilities = ArmCapabilities(
            joint_count=len(world.joint_indices),
            velocity_limits=vmax,
            position_lower=lower,
            position_upper=upper,
            feedback_rate=world.config.physics_hz,
            command_timeout=command_timeout,
            description=str(Path(pybullet_data.getDataPath()) / URDF),
            description_scale=world.config.arm_scale,
            camera_mount=world.fTc,
            poses={f"view{i}": tuple(float(v) for v in q) for i, q in enumerate(world.placement_joints)},
        )
        self.watchdog_trips = 0
        self._last_command_time = 0.0
        self._moving = False
        self._unhook_watchdog: Callable[[], None] | None = None

    @property
    def capabilities(self) -> ArmCapabilities:
        return self._capabilities

    async def _on_configure(self) -> None:
        _check_connected(self.world, type(self).__name__)
        self._halt()
        if self._capabilities.command_timeout is not None and self._unhook_watchdog is None:
            self._unhook_watchdog = self.clock.on_advance(self._watchdog)

    @classmethod
    def from_options(cls, clock: Clock, options: Mapping[str, Any]) -> Self:
        """The arm of the world shared by the drivers of ``clock`` (see the module docstring); its
        ``poses`` are ``view0``, ``view1``, ... of the ``views`` option."""
        return _build(cls, clock, options)

    def _on_close(self) -> None:
        if self._unhook_watchdog is not None:
            self._unhook_watchdog()
        self._unhook_watchdog = None
        if p.getConnectionInfo(physicsClientId=self.world.client)["isConnected"]:
            self._halt()

    def close(self) -> None:
        """Close, then let go of a shared world (not in ``_on_close``: a reconfigure keeps the world)."""
        try:
            super().close()
        finally:
            _release(self)

    async def _read_state(self) -> JointState:
        _check_connected(self.world, type(self).__name__)
        return JointState(self.world.joint_positions(), self.world.joint_velocities(), self.clock.now())

    async def _command_velocities(self, qdot: FloatArray) -> None:
        _check_connected(self.world, type(self).__name__)
        self.world.command_joint_velocities(qdot)
        self._last_command_time = self.clock.now()
        self._moving = bool(np.any(qdot != 0.0))

    def _halt(self) -> None:
        self.world.command_joint_velocities(np.zeros(self._capabilities.joint_count))
        self._moving = False

    def _watchdog(self, dt: float) -> None:
        timeout = self._capabilities.command_timeout
        if self._moving and timeout is not None and self.clock.now() - self._last_command_time >= timeout:
            log.warning("%s: no command for %.3f s, stopping the arm", type(self).__name__, timeout)
            self._halt()
            self.watchdog_trips += 1


class SimRig(Closing):
    """A :class:`~sim.world.World`, a :class:`~drivers.clock.VirtualClock` that steps it one physics
    tick at a time, and both backends on top: the simulated hardware for tests and scenarios.
    ``speed`` (virtual seconds per wall second) paces the clock to the wall (:class:`PacedClock`);
    None leaves it free-running.

    ``start()`` configures and activates both drivers; ``aclose()`` (or ``async with``) deactivates,
    closes them and the world; ``close()`` does the same without awaiting.
    """

    def __init__(
        self,
        config: WorldConfig = WorldConfig(),
        *,
        frame_rate: float = 60.0,
        command_timeout: float | None = 0.5,
        timeout: float = 1.0,
        speed: float | None = None,
    ) -> None:
        self.world = World(config)
        try:
            tick = 1.0 / config.physics_hz
            self.clock = VirtualClock(start=self.world.time, tick=tick) if speed is None else \
                PacedClock(start=self.world.time, tick=tick, speed=speed)
            self._unhook_world = self.clock.on_advance(self.world.step)
            self.grabber = PyBulletFrameGrabber(self.world, self.clock, frame_rate=frame_rate, timeout=timeout)
            self.arm = PyBulletArm(self.world, self.clock, command_timeout=command_timeout, timeout=timeout)
        except BaseException:
            self.world.close()
            raise

    async def start(self) -> Self:
        await bring_up(self.grabber, self.arm)
        return self

    async def aclose(self) -> None:
        try:
            await self.arm.aclose()
            await self.grabber.aclose()
        finally:
            self.close()

    def close(self) -> None:
        """Close both drivers, unhook and close the world; idempotent."""
        try:
            try:
                self.arm.close()
            finally:
                self.grabber.close()
        finally:
            self._unhook_world()
            self.world.close()
