"""The driver interfaces: :class:`FrameGrabber` and :class:`Arm`, their lifecycle, capabilities and data.

Shape of every driver (after python-can's ``BusABC``): the public methods do the shared work (state
checks, argument and limit checks, timeouts, timestamps and sequence numbers, translation of foreign
exceptions) and call small private hooks (``_on_configure``, ``_read_frame``, ``_command_velocities``,
...) that a backend overrides. A backend never re-implements the public methods.

Lifecycle (after ros2_control's hardware components)::

    UNCONFIGURED --configure--> CONFIGURED --activate--> ACTIVE
                                CONFIGURED <-deactivate-- ACTIVE
    any failure ------------------> ERROR --configure--> CONFIGURED   (reconfigure: close, then configure)
    any state ------close---------> CLOSED                            (idempotent)

- ``CONFIGURED``: the link is up and states are readable (``read_frame``, ``search_edges``,
  ``read_state``); the arm does not move.
- ``ACTIVE``: motion is allowed: ``command_velocities`` is accepted only here. ``stop`` is accepted in
  ``CONFIGURED``, ``ACTIVE`` and ``ERROR``: a safety command is never refused while a link may exist.
- Leaving ``ACTIVE`` stops the arm first.

Errors (see :mod:`drivers.errors`): a request the base refuses (wrong state, malformed arguments, beyond
the declared limits) raises before anything is sent and leaves the state alone; so does a refusal
raised by a backend's read or command hook. Anything else raised by a hook, a hook that exceeds the
timeout, or a malformed reply, puts the driver in ``ERROR``; a failed transition always does.

Timeouts: every hook runs under ``asyncio.timeout(timeout)`` (the event loop's time, so a hook that
hangs is cut off), and a reply that took longer than ``timeout`` on the driver's clock is also a
timeout (on a :class:`~drivers.clock.VirtualClock`, a transfer that costs more virtual time than
allowed). Hooks must await, never block the loop: blocking calls belong in ``asyncio.to_thread``.

Timestamps are seconds on the driver's clock at which the data was true (the moment of exposure, or
of sampling the joints); the backend reads them off ``self.clock``, the base checks they are finite,
not in the future, and (for frames) strictly increasing.

Closing: ``close()`` is synchronous and idempotent and must leave the hardware safe without awaiting;
``aclose()`` first deactivates an ``ACTIVE`` driver (stopping an arm), then closes. Both context
manager forms close on exit. A driver garbage-collected while still holding its link is closed and a
``ResourceWarning`` is issued (under pytest's warnings-as-errors that fails the run: tests close
every driver). A driver serves one call at a time; callers do not overlap calls on one driver.
"""

from __future__ import annotations

import abc
import asyncio
import contextlib
import inspect
import math
import warnings
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass, field
from enum import Enum
from types import TracebackType
from typing import Any, Self, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drivers import edges as edge_kernel
from drivers.clock import Clock
from drivers.errors import (
    DriverCapabilityError,
    DriverConfigError,
    DriverConnectionError,
    DriverError,
    DriverLimitError,
    DriverStateError,
    DriverTimeoutError,
)
from protocol.contour import Samples

FloatArray = NDArray[np.float64]
T = TypeVar("T")


class LifecycleState(str, Enum):
    UNCONFIGURED = "unconfigured"
    CONFIGURED = "configured"
    ACTIVE = "active"
    ERROR = "error"
    CLOSED = "closed"


_READABLE = frozenset({LifecycleState.CONFIGURED, LifecycleState.ACTIVE})
_STOPPABLE = frozenset({LifecycleState.CONFIGURED, LifecycleState.ACTIVE, LifecycleState.ERROR})
_HOLDS_LINK = _STOPPABLE
_REFUSALS = (DriverStateError, DriverLimitError, DriverConfigError, DriverCapabilityError)


class PixelFormat(str, Enum):
    """Pixel formats a grabber can deliver (names after GenICam's PFNC)."""

    MONO8 = "mono8"  # one 8-bit grey level per pixel: a uint8 (H, W) array


def _readonly(a: ArrayLike, dtype: Any = np.float64) -> NDArray:
    out = np.array(a, dtype=dtype)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, slots=True)
class FrameGrabberCapabilities:
    """What a grabber can do. ``full_frames``: it delivers whole images (``read_frame``);
    ``onboard_edge_search``: it searches edges itself, next to the sensor, and only edges cross the
    link. At least one of the two. ``width``, ``height`` in pixels. ``exposure``: the sensor's
    exposure time (s), if known; what moves during it is blurred."""

    width: int
    height: int
    full_frames: bool
    onboard_edge_search: bool
    pixel_format: PixelFormat = PixelFormat.MONO8
    exposure: float | None = None

    def __post_init__(self) -> None:
        if self.width < 2 or self.height < 2:
            raise DriverConfigError(f"image size must be at least 2x2, got {self.width}x{self.height}")
        if not (self.full_frames or self.onboard_edge_search):
            raise DriverConfigError("a grabber must deliver full frames, search edges on board, or both")


@dataclass(frozen=True, slots=True, eq=False)
class ArmCapabilities:
    """What an arm declares. Per joint, shape ``(joint_count,)``: ``velocity_limits`` (rad/s, > 0),
    ``position_lower`` / ``position_upper`` (rad). ``feedback_rate``: how often fresh joint states
    exist (Hz). ``command_timeout``: seconds without a command after which the backend stops the arm
    by itself, or None if it has no such watchdog.

    What a backend may know of its arm's model, for a daemon whose configuration does not say it:
    ``description`` (path of its URDF) and ``description_scale``; ``camera_mount``, the nominal 4x4
    pose of the camera in the flange frame; ``poses``, named joint configurations (``home``, ...)."""

    joint_count: int
    velocity_limits: FloatArray
    position_lower: FloatArray
    position_upper: FloatArray
    feedback_rate: float
    command_timeout: float | None
    description: str | None = None
    description_scale: float = 1.0
    camera_mount: FloatArray | None = None
    poses: Mapping[str, tuple[float, ...]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = self.joint_count
        if n < 1:
            raise DriverConfigError(f"joint_count must be positive, got {n}")
        for name in ("velocity_limits", "position_lower", "position_upper"):
            value = _readonly(getattr(self, name))
            if value.shape != (n,):
                raise DriverConfigError(f"{name} must have shape ({n},), got {value.shape}")
            object.__setattr__(self, name, value)
        if not np.all(np.isfinite(self.velocity_limits) & (self.velocity_limits > 0)):
            raise DriverConfigError(f"velocity limits must be positive and finite: {self.velocity_limits}")
        if not np.all(self.position_lower <= self.position_upper):
            raise DriverConfigError("position_lower must not exceed position_upper")
        if not (math.isfinite(self.feedback_rate) and self.feedback_rate > 0):
            raise DriverConfigError(f"feedback_rate must be positive (Hz), got {self.feedback_rate}")
        if self.command_timeout is not None and not (
            math.isfinite(self.command_timeout) and self.command_timeout > 0
        ):
            raise DriverConfigError(f"command_timeout must be positive seconds or None, got {self.command_timeout}")
        if self.camera_mount is not None:
            mount = _readonly(self.camera_mount)
            if mount.shape != (4, 4):
                raise DriverConfigError(f"camera_mount must be a 4x4 transform, got shape {mount.shape}")
            object.__setattr__(self, "camera_mount", mount)
        for name, q in self.poses.items():
            if len(q) != n:
                raise DriverConfigError(f"pose {name!r} has {len(q)} joints, the arm {n}")


@dataclass(frozen=True, slots=True, eq=False)
class Frame:
    """One grey image: ``image`` uint8 ``(H, W)`` (read-only view), ``timestamp`` (s, the driver's
    clock, moment of exposure), ``seq`` (counts the grabber's frames from 0)."""

    image: NDArray[np.uint8]
    timestamp: float
    seq: int

    def __post_init__(self) -> None:
        image = np.asarray(self.image)
        if image.dtype != np.uint8 or image.ndim != 2:
            raise ValueError(f"a frame is a uint8 (H, W) array, got {image.dtype} {image.shape}")
        view = image.view()
        view.setflags(write=False)
        object.__setattr__(self, "image", view)


class EdgeReport:
    """Edges found along the normals of ``K`` contour samples (:class:`drivers.edges.Edges`), in the
    frame exposed at ``timestamp`` (s) with sequence number ``seq``. ``frame`` is that frame when the
    host searched it (free to record); a board that searches on board sends no frame.

    ``edges`` may be given as the search itself (a callable), run when they are first read: where
    the host searches a frame whose print the daemon aligns, every sample is placed by the print
    and the search's edges go unread (0.3 ms of the tracking benchmark's 2.5 ms cycle)."""

    __slots__ = ("_edges", "frame", "seq", "timestamp")

    def __init__(self, edges: edge_kernel.Edges | Callable[[], edge_kernel.Edges], timestamp: float, seq: int,
                 frame: Frame | None = None) -> None:
        self._edges = edges
        self.timestamp = timestamp
        self.seq = seq
        self.frame = frame

    @property
    def edges(self) -> edge_kernel.Edges:
        """The edges, searched now if they were not yet."""
        if not isinstance(self._edges, edge_kernel.Edges):
            self._edges = self._edges()
        return self._edges


@dataclass(frozen=True, slots=True, eq=False)
class JointState:
    """Joint ``position`` (rad) and ``velocity`` (rad/s), shape ``(n,)``, sampled at ``timestamp`` (s)."""

    position: FloatArray
    velocity: FloatArray
    timestamp: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _readonly(self.position))
        object.__setattr__(self, "velocity", _readonly(self.velocity))
        if self.position.ndim != 1 or self.position.shape != self.velocity.shape:
            raise ValueError(f"position {self.position.shape} and velocity {self.velocity.shape} must be (n,)")


class Closing(abc.ABC):
    """Context managers, sync and async, for anything with an idempotent ``close()`` and ``aclose()``."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release everything at once, without awaiting; idempotent."""

    @abc.abstractmethod
    async def aclose(self) -> None:
        """Release everything in order, awaiting what needs it; idempotent."""

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.aclose()


class Driver(Closing):
    """Lifecycle, timeouts and error translation shared by every driver (see the module docstring).

    ``clock`` gives every timestamp and the clock-side timeout; ``timeout`` (s) bounds every call.
    """

    def __init__(self, *, clock: Clock, timeout: float = 1.0) -> None:
        self._state = LifecycleState.UNCONFIGURED
        if not (math.isfinite(timeout) and timeout > 0):
            raise DriverConfigError(f"timeout must be positive seconds, got {timeout}")
        self.clock = clock
        self.timeout = float(timeout)
        self._last_error: DriverError | None = None

    @classmethod
    def from_options(cls, clock: Clock, options: Mapping[str, Any]) -> Self:
        """The driver built from its configuration table (``[arm.options]`` of ``contourd.toml``).

        The daemon builds every backend this way: the keys are the constructor's keyword arguments
        besides ``clock``. A backend whose construction needs more than its arguments (a shared
        simulated world, say) overrides this. Unknown or missing keys are a
        :class:`~drivers.errors.DriverConfigError` naming them.
        """
        try:
            inspect.signature(cls).bind(clock=clock, **options)
        except TypeError as err:
            raise DriverConfigError(f"{cls.__name__}: bad options {dict(options)!r}: {err}") from None
        return cls(clock=clock, **options)

    # -- state ---------------------------------------------------------------------------------

    @property
    def state(self) -> LifecycleState:
        return self._state

    @property
    def last_error(self) -> DriverError | None:
        """The failure that put the driver in ``ERROR`` (None once reconfigured)."""
        return self._last_error

    def __repr__(self) -> str:
        return f"{type(self).__name__}(state={self._state.value})"

    # -- lifecycle -----------------------------------------------------------------------------

    async def configure(self) -> None:
        """Open the link and check the device: ``UNCONFIGURED`` or ``ERROR`` -> ``CONFIGURED``.

        From ``ERROR`` the backend is first closed (``_on_close``), then configured afresh.
        """
        recovering = self._state is LifecycleState.ERROR

        async def run() -> None:
            if recovering:
                self._on_close()
            await self._on_configure()

        allowed = frozenset({LifecycleState.UNCONFIGURED, LifecycleState.ERROR})
        await self._call("configure", allowed, run, transition=True)
        self._state = LifecycleState.CONFIGURED
        self._last_error = None

    async def activate(self) -> None:
        """Allow motion: ``CONFIGURED`` -> ``ACTIVE``."""
        await self._call("activate", frozenset({LifecycleState.CONFIGURED}), self._on_activate, transition=True)
        self._state = LifecycleState.ACTIVE

    async def deactivate(self) -> None:
        """Forbid motion (an arm is stopped first): ``ACTIVE`` -> ``CONFIGURED``."""
        await self._call("deactivate", frozenset({LifecycleState.ACTIVE}), self._leave_active, transition=True)
        self._state = LifecycleState.CONFIGURED

    def close(self) -> None:
        """Release the link and leave the device safe; from any state to ``CLOSED``; idempotent."""
        if self._state is LifecycleState.CLOSED:
            return
        try:
            self._on_close()
        except DriverError:
            raise
        except Exception as err:
            raise DriverError(f"{type(self).__name__}: close failed: {err!r}") from err
        finally:
            self._state = LifecycleState.CLOSED

    async def aclose(self) -> None:
        """Deactivate if ``ACTIVE`` (stopping an arm), then :meth:`close`, even if deactivating failed."""
        try:
            if self._state is LifecycleState.ACTIVE:
                await self.deactivate()
        finally:
            self.close()

    def __del__(self) -> None:
        if getattr(self, "_state", LifecycleState.CLOSED) in _HOLDS_LINK:
            with contextlib.suppress(Exception):
                self.close()
            warnings.warn(f"{type(self).__name__} was garbage-collected without close()", ResourceWarning, source=self)

    # -- hooks for backends --------------------------------------------------------------------

    @abc.abstractmethod
    async def _on_configure(self) -> None:
        """Open the link, check the device answers, read what capabilities need."""

    async def _on_activate(self) -> None:
        """Enable the device (drives powered, acquisition started); default: nothing to do."""

    async def _on_deactivate(self) -> None:
        """Disable the device; default: nothing to do."""

    @abc.abstractmethod
    def _on_close(self) -> None:
        """Release everything and leave the hardware safe, without awaiting; must work from any state,
        including after a configure that failed half-way, and may be called more than once."""

    async def _leave_active(self) -> None:
        await self._on_deactivate()

    # -- shared machinery ----------------------------------------------------------------------

    def _require(self, action: str, allowed: frozenset[LifecycleState]) -> None:
        if self._state not in allowed:
            names = ", ".join(sorted(s.value for s in allowed))
            raise DriverStateError(f"{type(self).__name__}: {action} needs state {names}; it is {self._state.value}")

    def _fault(self, error: DriverError) -> DriverError:
        """Record a failure of the device or its link and enter ``ERROR``; returns ``error`` to raise."""
        if self._state is not LifecycleState.CLOSED:
            self._state = LifecycleState.ERROR
        self._last_error = error
        return error

    async def _call(
        self,
        action: str,
        allowed: frozenset[LifecycleState],
        hook: Callable[..., Awaitable[T]],
        *args: Any,
        transition: bool = False,
    ) -> T:
        """Run ``hook(*args)`` if the state allows ``action``, bounded by the timeout, translating errors."""
        self._require(action, allowed)
        name = type(self).__name__
        start = self.clock.now()
        try:
            async with asyncio.timeout(self.timeout):
                result = await hook(*args)
        except DriverError as err:
            if transition or not isinstance(err, _REFUSALS):
                self._fault(err)
            raise
        except TimeoutError as err:
            detail = self._timeout_detail()
            message = f"{name}: {action} timed out after {self.timeout} s" + (f" waiting for {detail}" if detail else "")
            raise self._fault(DriverTimeoutError(message)) from err
        except OSError as err:  # ConnectionError, serial.SerialException, FileNotFoundError of a port ...
            raise self._fault(DriverConnectionError(f"{name}: {action} failed on the link: {err!r}")) from err
        except Exception as err:
            raise self._fault(DriverError(f"{name}: {action} failed: {err!r}")) from err
        if self._state is LifecycleState.CLOSED:
            raise DriverStateError(f"{name}: closed while {action} was under way")
        elapsed = self.clock.now() - start
        if elapsed > self.timeout:
            raise self._fault(
                DriverTimeoutError(
                    f"{name}: {action} answered after {elapsed:.3f} s on the clock, timeout {self.timeout} s"
                )
            )
        return result

    def _timeout_detail(self) -> str:
        """What the call its timeout cut off was waiting for, when the driver knows (say, which node of
        several did not answer); it ends the timeout's message."""
        return ""

    def _check_timestamp(self, action: str, timestamp: float, after: float | None = None) -> float:
        """A reply's timestamp must be finite, not in the future, and later than ``after``."""
        t = float(timestamp)
        name = type(self).__name__
        if not math.isfinite(t) or t > self.clock.now():
            raise self._fault(DriverError(f"{name}: {action} gave timestamp {t}, now is {self.clock.now()}"))
        if after is not None and not t > after:
            raise self._fault(DriverError(f"{name}: {action} gave timestamp {t}, not after {after}"))
        return t


async def bring_up(*drivers: Driver) -> None:
    """Take each driver to ``ACTIVE`` from wherever it is on the way: configure one that is
    ``UNCONFIGURED`` (or reconfigure one in ``ERROR``), then activate it; an active one is left alone."""
    for driver in drivers:
        if driver.state in (LifecycleState.UNCONFIGURED, LifecycleState.ERROR):
            await driver.configure()
        if driver.state is LifecycleState.CONFIGURED:
            await driver.activate()


class FrameGrabber(Driver):
    """A camera and its grabber: full frames, edges along contour normals, or both.

    The daemon always asks for edges (:meth:`search_edges`) and never cares where they were found: a
    grabber that declares no on-board search gets it here, run on its own frame by
    :func:`drivers.edges.search_edges`.
    """

    def __init__(self, *, clock: Clock, timeout: float = 1.0) -> None:
        super().__init__(clock=clock, timeout=timeout)
        self._seq = 0
        self._last_timestamp: float | None = None

    @property
    @abc.abstractmethod
    def capabilities(self) -> FrameGrabberCapabilities:
        """What this grabber can do (valid at least once ``CONFIGURED``)."""

    async def read_frame(self) -> Frame:
        """Grab one whole image, uint8 ``(height, width)`` as declared (``CONFIGURED`` or ``ACTIVE``)."""
        self._require("read_frame", _READABLE)
        caps = self.capabilities
        if not caps.full_frames:
            raise DriverCapabilityError(f"{type(self).__name__} delivers no full frames, only edges")
        image, timestamp = self._pair("read_frame", await self._call("read_frame", _READABLE, self._read_frame))
        image = np.asarray(image)
        if image.dtype != np.uint8 or image.shape != (caps.height, caps.width):
            raise self._fault(
                DriverError(
                    f"{type(self).__name__}: frame is {image.dtype} {image.shape}, "
                    f"declared uint8 ({caps.height}, {caps.width})"
                )
            )
        return Frame(image=image, timestamp=self._next_timestamp("read_frame", timestamp), seq=self._next_seq())

    async def search_edges(self, samples: Samples, params: edge_kernel.EdgeSearch) -> EdgeReport:
        """Edges along the ``K`` normals of ``samples`` (pixels), on the board if it can, else on a frame."""
        self._require("search_edges", _READABLE)
        points = np.asarray(samples.points, dtype=float)
        normals = np.asarray(samples.normals, dtype=float)
        if points.ndim != 2 or points.shape[1] != 2 or points.shape != normals.shape or len(points) == 0:
            raise DriverConfigError(
                f"samples need points and normals of one shape (K, 2), got {points.shape} and {normals.shape}"
            )
        if not (np.all(np.isfinite(points)) and np.all(np.isfinite(normals))):
            raise DriverConfigError("sample points and normals must be finite")
        if not self.capabilities.onboard_edge_search:
            frame = await self.read_frame()
            return EdgeReport(edges=lambda: edge_kernel.search_edges(frame.image, points, normals, params),
                              timestamp=frame.timestamp, seq=frame.seq, frame=frame)
        found, timestamp = self._pair(
            "search_edges", await self._call("search_edges", _READABLE, self._search_edges, Samples(points, normals), params)
        )
        if not isinstance(found, edge_kernel.Edges):
            raise self._fault(DriverError(f"{type(self).__name__}: edge reply is a {type(found).__name__}, not Edges"))
        k = len(points)
        shapes = {a.shape for a in (found.offsets, found.strength, found.confidence, found.found)}
        if shapes != {(k,)}:
            raise self._fault(DriverError(f"{type(self).__name__}: edge reply has shapes {shapes}, expected ({k},)"))
        return EdgeReport(edges=found, timestamp=self._next_timestamp("search_edges", timestamp), seq=self._next_seq())

    def _pair(self, action: str, reply: Any) -> tuple[Any, float]:
        """A hook's ``(data, timestamp)`` reply, or a fault: a malformed reply puts the driver in ERROR."""
        if not (isinstance(reply, tuple) and len(reply) == 2):
            raise self._fault(DriverError(f"{type(self).__name__}: {action} reply {reply!r:.60} is not (data, timestamp)"))
        return reply

    def _next_timestamp(self, action: str, timestamp: float) -> float:
        t = self._check_timestamp(action, timestamp, after=self._last_timestamp)
        self._last_timestamp = t
        return t

    def _next_seq(self) -> int:
        seq = self._seq
        self._seq += 1
        return seq

    async def _read_frame(self) -> tuple[NDArray[np.uint8], float]:
        """Grab a frame: ``(image, timestamp of exposure on self.clock)``. Needed if ``full_frames``."""
        raise NotImplementedError(f"{type(self).__name__} declares full_frames but has no _read_frame")

    async def _search_edges(self, samples: Samples, params: edge_kernel.EdgeSearch) -> tuple[edge_kernel.Edges, float]:
        """Search edges on board: ``(edges, timestamp of exposure)``. Needed if ``onboard_edge_search``."""
        raise NotImplementedError(f"{type(self).__name__} declares onboard_edge_search but has no _search_edges")


class Arm(Driver):
    """A joint-velocity controlled arm: reads joint states, takes joint velocity commands.

    Commands beyond the declared velocity limits are refused (:class:`DriverLimitError`), never clipped:
    the daemon's safety layer clips before the driver. A refused command sends nothing; the previous
    command stays in force until the next valid one or the backend's watchdog.
    """

    @property
    @abc.abstractmethod
    def capabilities(self) -> ArmCapabilities:
        """What this arm declares (valid at least once ``CONFIGURED``)."""

    async def read_state(self) -> JointState:
        """Joint positions (rad) and velocities (rad/s) now (``CONFIGURED`` or ``ACTIVE``)."""
        state = await self._call("read_state", _READABLE, self._read_state)
        if not isinstance(state, JointState):
            raise self._fault(DriverError(f"{type(self).__name__}: joint state reply is a {type(state).__name__}"))
        n = self.capabilities.joint_count
        finite = np.all(np.isfinite(state.position)) and np.all(np.isfinite(state.velocity))
        if state.position.shape != (n,) or not finite:
            raise self._fault(DriverError(f"{type(self).__name__}: malformed joint state {state}"))
        self._check_timestamp("read_state", state.timestamp)
        return state

    async def command_velocities(self, qdot: ArrayLike) -> None:
        """Command joint velocities ``qdot`` (rad/s, shape ``(n,)``), only when ``ACTIVE``."""
        self._require("command_velocities", frozenset({LifecycleState.ACTIVE}))
        caps = self.capabilities
        command = np.array(qdot, dtype=float)
        if command.shape != (caps.joint_count,) or np.any(np.isnan(command)):
            raise DriverConfigError(f"qdot must be {caps.joint_count} numbers (rad/s), got {command!r}")
        over = np.flatnonzero(np.abs(command) > caps.velocity_limits)
        if over.size:
            raise DriverLimitError(
                f"joint(s) {over.tolist()}: |qdot| = {np.abs(command[over]).tolist()} rad/s "
                f"exceeds the limits {caps.velocity_limits[over].tolist()} rad/s"
            )
        command.setflags(write=False)
        await self._call("command_velocities", frozenset({LifecycleState.ACTIVE}), self._command_velocities, command)

    async def stop(self) -> None:
        """Command zero velocity; accepted in ``CONFIGURED``, ``ACTIVE`` and ``ERROR``."""
        await self._call("stop", _STOPPABLE, self._stop)

    async def _leave_active(self) -> None:
        await self._stop()
        await self._on_deactivate()

    @abc.abstractmethod
    async def _read_state(self) -> JointState:
        """Sample the joints; the timestamp is when they were sampled, on ``self.clock``."""

    @abc.abstractmethod
    async def _command_velocities(self, qdot: FloatArray) -> None:
        """Send a checked velocity command (rad/s, ``(n,)``, read-only, within the limits)."""

    async def _stop(self) -> None:
        """Bring the joints to zero velocity; default: a zero velocity command."""
        await self._command_velocities(np.zeros(self.capabilities.joint_count))
