"""The conformance checks, and the runner that takes one backend pair through them in order.

A :class:`Subject` is what the checks get: the drivers under test, still ``UNCONFIGURED``, the clock
they run on, and :class:`Hooks` for what the rig's owner alone can do. :func:`run_checks` runs every
check of :data:`CHECKS` that applies, one after the other on the same drivers (the lifecycle check
first, since it starts from ``UNCONFIGURED``, and the close check last), brings a driver back to
``ACTIVE`` between checks, and returns one :class:`Result` per check: passed, failed with the
reason, or skipped with the reason.

Every driver call a check makes is bounded in wall time by the driver's own ``timeout`` plus
:data:`WALL_MARGIN` (:func:`bounded`): a backend that hangs fails the check that called it instead
of hanging the suite. (A backend that blocks the event loop's thread cannot be cut off from inside
the process; pytest-timeout or the CLI's caller has to.)

Tolerances are stated where they are used, as module constants, with the reason for each.
"""

from __future__ import annotations

import asyncio
import itertools
import math
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Mapping
from contextlib import AbstractAsyncContextManager
from dataclasses import dataclass, field
from enum import Enum
from typing import Literal, TypeVar

import cv2
import numpy as np
from numpy.typing import NDArray

from drivers.base import Arm, Driver, Frame, FrameGrabber, JointState, LifecycleState
from drivers.clock import Clock
from drivers.edges import Edges, EdgeSearch, search_edges
from drivers.errors import (
    DriverCapabilityError,
    DriverConfigError,
    DriverConnectionError,
    DriverError,
    DriverLimitError,
    DriverStateError,
    DriverTimeoutError,
)
from protocol.contour import Contour, Samples, fit_control_points

T = TypeVar("T")
S = LifecycleState
Role = Literal["frame_grabber", "arm"]

WALL_MARGIN = 2.0
"""s of wall time beyond a driver's ``timeout`` before a call counts as hung (event-loop slack)."""

EDGE_PARAMS = EdgeSearch(search_range=10, threshold=8.0, saturation=40.0)
"""The daemon's default search; its threshold is over 5 sigma of the derivative of 2-grey-level noise."""

SAMPLES = 40
"""K samples searched along the contour: twice the control points, as the tracker does."""

ONBOARD_OFFSET_TOLERANCE = 0.1
"""px: on-board and host offsets on two exposures of a still scene. The board's exposure is not the
frame the host gets, so sensor noise of sigma grey levels on an edge of contrast C moves the
sub-pixel peak by about sigma / C px per exposure: 2 / 40 px each for the weakest edge at full
confidence, 0.07 px between two exposures. (The emulated boards differ by 0.04 px at most.)"""

ONBOARD_FOUND_AGREEMENT = 0.95
"""Fraction of samples on which board and host agree whether there is an edge (noise near the threshold)."""

MOTION_SPEED = 0.2
"""rad/s (at most a quarter of the joint's limit) of the motion and watchdog checks."""

MOTION_TIME = 0.5
"""s the joint is commanded in the motion check."""

MOTION_RELATIVE_TOLERANCE = 0.1
"""Fraction of the expected displacement the moved joint may miss it by: a drive's acceleration ramps
at start and stop (which mostly cancel) and a feedback period of latency. The shipped backends miss
by under 3 %."""

MOTION_ABSOLUTE_TOLERANCE = 0.005
"""rad any joint may be off by after a motion (the encoder's and the controller's resting error)."""

CROSSTALK = 0.05
"""Fraction of the commanded displacement that the other joints may move (coupling, gravity)."""

SETTLE_TIME = 0.3
"""s after a stop before positions are compared: the deceleration ramp and the state's latency."""

HOLD_TIME = 1.0
"""s of zero-velocity commands in the hold check."""

HOLD_DRIFT = 1e-3
"""rad a joint may drift while held at zero velocity."""

STOPPED = 0.1
"""Fraction of the commanded speed below which a joint counts as stopped."""

WATCHDOG_GRACE = 0.3
"""s beyond the declared ``command_timeout`` for the backend's stop to show in the joint velocities."""

POSITION_SLACK = 0.01
"""rad a joint state may lie outside the declared position limits (a drive's overshoot)."""

CONTROL_POINTS = 20
"""N of the contours the edge checks search along (the daemon's default ``vision.control_points``)."""


class Outcome(str, Enum):
    PASS = "pass"
    FAIL = "fail"
    SKIP = "skip"


@dataclass(frozen=True, slots=True)
class Result:
    """One check's outcome; ``reason`` says why it failed or was skipped (empty on a pass)."""

    check: str
    outcome: Outcome
    reason: str = ""
    seconds: float = 0.0

    def line(self) -> str:
        tail = f": {self.reason}" if self.reason else ""
        return f"{self.outcome.value.upper():4} {self.check} ({self.seconds:.2f} s){tail}"


class CheckFailed(AssertionError):
    """A check found the backend misbehaving; the message says how."""


class CheckSkipped(Exception):
    """A check that does not apply to this backend, or lacks the hook it needs; the message says which."""


@dataclass(frozen=True)
class Hooks:
    """What the owner of the rig provides so that more checks can run (each None: that check is skipped).

    - ``hide_object()``: an async context manager inside which the camera sees no object (the
      object moved out of view, a lens cap); on exit the scene is as before.
    - ``cut_link(role)``: an async context manager inside which the device of ``role`` is stuck or
      disconnected (a cut serial line, a CAN bus off); on exit the link is mended, so that a
      reconfigure can recover.

    ``absent`` says, per hook left out, why there is none (it becomes the skip's reason).
    """

    hide_object: Callable[[], AbstractAsyncContextManager[None]] | None = None
    cut_link: Callable[[Role], AbstractAsyncContextManager[None]] | None = None
    absent: Mapping[str, str] = field(default_factory=dict)

    def missing(self, hook: str) -> CheckSkipped:
        """The skip of a check whose ``hook`` is None."""
        why = self.absent.get(hook, "the rig's owner provides none")
        return CheckSkipped(f"no {hook} hook: {why}")


@dataclass
class Subject:
    """The drivers under test (``UNCONFIGURED``; either may be None), their clock, the hooks, and the
    ``control_points`` N of the contours the edge checks use (a board that samples contours itself
    is configured for one N)."""

    clock: Clock
    frame_grabber: FrameGrabber | None = None
    arm: Arm | None = None
    hooks: Hooks = field(default_factory=Hooks)
    control_points: int = CONTROL_POINTS


# ----------------------------------------------------------------------------------- helpers


async def bounded(driver: Driver, call: Awaitable[T], what: str) -> T:
    """``await call``, failing the check if it takes longer than the driver's timeout plus the margin."""
    limit = driver.timeout + WALL_MARGIN
    try:
        return await asyncio.wait_for(call, limit)
    except DriverError:  # DriverTimeoutError is a TimeoutError too: the driver's own report, not a hang
        raise
    except TimeoutError:
        raise CheckFailed(f"{what} hung: no answer within {limit:.1f} s (the driver's timeout "
                          f"{driver.timeout} s + {WALL_MARGIN} s); every call must be bounded") from None


async def expect(driver: Driver, call: Awaitable[object], error: type[DriverError], what: str) -> DriverError:
    """``call`` must raise ``error`` (within the time bound); returns the error."""
    try:
        await bounded(driver, call, what)
    except error as err:
        return err
    except DriverError as err:
        raise CheckFailed(f"{what} raised {type(err).__name__} ({err}), expected {error.__name__}") from err
    raise CheckFailed(f"{what} was accepted; expected {error.__name__}")


def expect_state(driver: Driver, state: LifecycleState, after: str) -> None:
    if driver.state is not state:
        raise CheckFailed(f"after {after} the state is {driver.state.value}, expected {state.value}")


async def _call(driver: Driver, call: Awaitable[T], what: str) -> T:
    """A call that must succeed: a driver error fails the check with its message."""
    try:
        return await bounded(driver, call, what)
    except DriverError as err:
        raise CheckFailed(f"{what} failed: {type(err).__name__}: {err}") from err


async def sleep_for(clock: Clock, seconds: float) -> None:
    await clock.sleep_until(clock.now() + seconds)


def contour_in(image: NDArray[np.uint8] | None, width: int, height: int, n_control: int) -> Contour:
    """A contour to search along: the outline of the largest Otsu blob not touching the border of
    ``image``, or, without one (no frame, or no such blob), an ellipse over the middle of the image."""
    if image is not None:
        smooth = cv2.GaussianBlur(image, (0, 0), 1.0)
        _, bright = cv2.threshold(smooth, 0, 1, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
        blobs = []
        for mask in (bright, 1 - bright):
            outlines, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            for o in outlines:
                x, y, w, h = cv2.boundingRect(o)
                if x > 0 and y > 0 and x + w < width and y + h < height and cv2.contourArea(o) >= 400:
                    blobs.append(o)
        if blobs:
            return fit_control_points(max(blobs, key=cv2.contourArea)[:, 0, :].astype(float), n_control)
    angle = np.linspace(0.0, 2 * np.pi, 8 * n_control, endpoint=False)
    ellipse = np.column_stack([(width - 1) / 2 + 0.3 * width * np.cos(angle),
                               (height - 1) / 2 + 0.3 * height * np.sin(angle)])
    return fit_control_points(ellipse, n_control)


def _samples(contour: Contour) -> Samples:
    return contour.sample(SAMPLES)


# ------------------------------------------------------------------------------ registry

CheckFn = Callable[[Subject, Driver], Awaitable[None]]


@dataclass(frozen=True)
class Check:
    """A check of one role: ``name`` (``<role>.<what>``), what it verifies, and the state it starts
    from (``ACTIVE`` but for the lifecycle check)."""

    role: Role
    what: str
    fn: CheckFn
    start: LifecycleState = S.ACTIVE

    @property
    def name(self) -> str:
        return f"{self.role}.{self.what}"


# -------------------------------------------------------------------------- both roles


async def _lifecycle(subject: Subject, driver: Driver) -> None:
    """The lifecycle runs in order (reads refused before configure, motion only when active) and
    each transition lands in the state it names."""
    expect_state(driver, S.UNCONFIGURED, "construction")
    read = _a_read(driver, subject.control_points)
    await expect(driver, read(), DriverStateError, "a read before configure()")
    expect_state(driver, S.UNCONFIGURED, "a refused read")
    await expect(driver, driver.activate(), DriverStateError, "activate() before configure()")
    await _call(driver, driver.configure(), "configure()")
    expect_state(driver, S.CONFIGURED, "configure()")
    await _call(driver, read(), "a read when configured")
    if isinstance(driver, Arm):
        await expect(driver, driver.command_velocities(np.zeros(driver.capabilities.joint_count)),
                     DriverStateError, "command_velocities() when configured, not active")
    await _call(driver, driver.activate(), "activate()")
    expect_state(driver, S.ACTIVE, "activate()")
    await expect(driver, driver.configure(), DriverStateError, "configure() when active")
    await _call(driver, driver.deactivate(), "deactivate()")
    expect_state(driver, S.CONFIGURED, "deactivate()")
    await _call(driver, driver.activate(), "activate() again")
    expect_state(driver, S.ACTIVE, "activate() again")


def _a_read(driver: Driver, n_control: int) -> Callable[[], Awaitable[object]]:
    """The cheapest read of a driver: a joint state, or edges along an ellipse (a frame where the
    state refuses reads: the base refuses before it asks for capabilities, which may need the device)."""
    if isinstance(driver, Arm):
        return driver.read_state
    assert isinstance(driver, FrameGrabber)
    grabber = driver

    async def read() -> object:
        if grabber.state not in (S.CONFIGURED, S.ACTIVE):
            return await grabber.read_frame()
        caps = grabber.capabilities
        samples = _samples(contour_in(None, caps.width, caps.height, n_control))
        return await grabber.search_edges(samples, EDGE_PARAMS)

    return read


async def _bad_options(subject: Subject, driver: Driver) -> None:
    """Construction from options refuses an unknown key with a DriverConfigError naming it."""
    try:
        extra = type(driver).from_options(subject.clock, {"no_such_option": 1})
    except DriverConfigError as err:
        if "no_such_option" not in str(err):
            raise CheckFailed(f"the DriverConfigError does not name the unknown option: {err}") from err
        return
    except Exception as err:
        raise CheckFailed(f"from_options with an unknown key raised {type(err).__name__} ({err}), "
                          "expected DriverConfigError") from err
    extra.close()
    raise CheckFailed("from_options accepted an unknown option 'no_such_option'")


async def _stuck_link(subject: Subject, driver: Driver) -> None:
    """With the link cut, reads are reported as a timeout or a lost connection within the driver's
    ``timeout`` of clock time (stale data or "no edges" for longer is not a report), each read within
    the time bound, and the driver is in ERROR; once mended, configure() recovers."""
    cut = subject.hooks.cut_link
    if cut is None:
        raise subject.hooks.missing("cut_link")
    role: Role = "arm" if isinstance(driver, Arm) else "frame_grabber"
    read = _a_read(driver, subject.control_points)
    clock = subject.clock
    async with cut(role):
        t0 = clock.now()
        reads = 0
        while True:
            try:
                await bounded(driver, read(), "a read over a cut link")
            except DriverError as err:
                if not isinstance(err, (DriverTimeoutError, DriverConnectionError)):
                    raise CheckFailed(f"a cut link was reported as {type(err).__name__} ({err}), expected "
                                      "DriverTimeoutError or DriverConnectionError") from err
                break
            reads += 1
            if clock.now() - t0 > driver.timeout:
                raise CheckFailed(f"{reads} reads over a cut link succeeded for {clock.now() - t0:.2f} s, longer "
                                  f"than the driver's timeout {driver.timeout} s: the loss is never reported")
            await sleep_for(clock, 0.05)
        expect_state(driver, S.ERROR, "a failed read over a cut link")
    await _call(driver, driver.configure(), "configure() once the link is mended")
    await _call(driver, read(), "a read once reconfigured")


async def _close(subject: Subject, driver: Driver) -> None:
    """aclose() from ACTIVE stops and closes; close() and aclose() again do nothing; reads are refused."""
    await bounded(driver, driver.aclose(), "aclose()")
    expect_state(driver, S.CLOSED, "aclose()")
    driver.close()
    await bounded(driver, driver.aclose(), "aclose() again")
    expect_state(driver, S.CLOSED, "close() twice")
    await expect(driver, _a_read(driver, subject.control_points)(), DriverStateError, "a read after close()")


# ------------------------------------------------------------------------------ grabber


async def _grabber_capabilities(subject: Subject, driver: Driver) -> None:
    """What the grabber declares is what it does: full frames or a capability error; edges either way,
    from the host kernel (with the frame) or from the board (without one)."""
    assert isinstance(driver, FrameGrabber)
    caps = driver.capabilities
    if caps.full_frames:
        frame = await _call(driver, driver.read_frame(), "read_frame()")
        if frame.image.shape != (caps.height, caps.width):
            raise CheckFailed(f"frame is {frame.image.shape}, declared ({caps.height}, {caps.width})")
    else:
        await expect(driver, driver.read_frame(), DriverCapabilityError, "read_frame() without full_frames")
    samples = _samples(contour_in(None, caps.width, caps.height, subject.control_points))
    report = await _call(driver, driver.search_edges(samples, EDGE_PARAMS), "search_edges()")
    if caps.onboard_edge_search and report.frame is not None:
        raise CheckFailed("a grabber that searches on board returned the frame with its edges")
    if not caps.onboard_edge_search and report.frame is None:
        raise CheckFailed("a host-side search returned no frame with its edges")


async def _frames(subject: Subject, driver: Driver) -> None:
    """Frames have the declared size, uint8, sequence numbers counting up, and timestamps that
    strictly increase and are never in the future; edge reports' timestamps increase too."""
    assert isinstance(driver, FrameGrabber)
    caps = driver.capabilities
    stamps: list[tuple[str, float, int]] = []
    if caps.full_frames:
        for i in range(4):
            try:
                frame: Frame = await bounded(driver, driver.read_frame(), f"read_frame() #{i}")
            except DriverError as err:  # the base refuses a bad frame: say which rule it broke
                raise CheckFailed(f"read_frame() #{i} failed (frames need the declared size, uint8 and strictly "
                                  f"increasing timestamps): {type(err).__name__}: {err}") from err
            if frame.image.dtype != np.uint8 or frame.image.shape != (caps.height, caps.width):
                raise CheckFailed(f"frame #{i} is {frame.image.dtype} {frame.image.shape}, "
                                  f"declared uint8 ({caps.height}, {caps.width})")
            stamps.append((f"frame #{i}", frame.timestamp, frame.seq))
    samples = _samples(contour_in(None, caps.width, caps.height, subject.control_points))
    for i in range(2):
        report = await _call(driver, driver.search_edges(samples, EDGE_PARAMS), f"search_edges() #{i}")
        stamps.append((f"edge report #{i}", report.timestamp, report.seq))
    now = subject.clock.now()
    for (name0, t0, s0), (name1, t1, s1) in itertools.pairwise(stamps):
        if not t1 > t0:
            raise CheckFailed(f"timestamps must strictly increase: {name1} at {t1!r} s, {name0} at {t0!r} s")
        if not s1 > s0:
            raise CheckFailed(f"sequence numbers must increase: {name1} is {s1}, {name0} {s0}")
    if stamps[-1][1] > now:
        raise CheckFailed(f"timestamp {stamps[-1][1]} s is in the future (now {now} s)")


async def _edge_agreement(subject: Subject, driver: Driver) -> None:
    """The edges reported agree with the host kernel on the frame: exactly when the host searched
    the frame that comes with them, within the stated tolerance when a board searched its own
    exposure of the same still scene."""
    assert isinstance(driver, FrameGrabber)
    caps = driver.capabilities
    if not caps.full_frames:
        raise CheckSkipped("the grabber delivers no full frames: there is no frame to run the host kernel on")
    first = await _call(driver, driver.read_frame(), "read_frame()")
    contour = contour_in(first.image, caps.width, caps.height, subject.control_points)
    samples = _samples(contour)
    report = await _call(driver, driver.search_edges(samples, EDGE_PARAMS), "search_edges()")
    if report.frame is not None:
        host = search_edges(report.frame.image, samples.points, samples.normals, EDGE_PARAMS)
        _same_edges(report.edges, host, 1e-9, 1.0, "the host kernel on the report's own frame")
        return
    after = await _call(driver, driver.read_frame(), "read_frame() after the search")
    host = search_edges(after.image, samples.points, samples.normals, EDGE_PARAMS)
    if not host.found.any():
        raise CheckFailed("the host kernel finds no edge along the contour of the object in the frame; "
                          "nothing to compare (is an object in view?)")
    _same_edges(report.edges, host, ONBOARD_OFFSET_TOLERANCE, ONBOARD_FOUND_AGREEMENT,
                "the host kernel on the next exposure")


def _same_edges(got: Edges, want: Edges, offset_tol: float, found_share: float, against: str) -> None:
    agree = float(np.mean(got.found == want.found))
    if agree < found_share:
        raise CheckFailed(f"edge found on {int(got.found.sum())} of {len(got.found)} samples, "
                          f"{against} finds {int(want.found.sum())}: agreement {agree:.0%} < {found_share:.0%}")
    both = got.found & want.found
    if both.any():
        worst = float(np.max(np.abs(got.offsets[both] - want.offsets[both])))
        if worst > offset_tol:
            k = int(np.flatnonzero(both)[np.argmax(np.abs(got.offsets[both] - want.offsets[both]))])
            raise CheckFailed(f"offset at sample {k} is {got.offsets[k]:.3f} px, {against} gives "
                              f"{want.offsets[k]:.3f} px: off by {worst:.3f} px > {offset_tol} px")


async def _no_object(subject: Subject, driver: Driver) -> None:
    """Along the object's contour, a scene without the object gives "no edge" on every sample, not noise."""
    assert isinstance(driver, FrameGrabber)
    hide = subject.hooks.hide_object
    if hide is None:
        raise subject.hooks.missing("hide_object")
    caps = driver.capabilities
    image = (await _call(driver, driver.read_frame(), "read_frame()")).image if caps.full_frames else None
    samples = _samples(contour_in(image, caps.width, caps.height, subject.control_points))
    async with hide():
        report = await _call(driver, driver.search_edges(samples, EDGE_PARAMS), "search_edges() with no object")
    found = report.edges.found
    if found.any():
        raise CheckFailed(f"with no object in view, {int(found.sum())} of {len(found)} samples report an edge "
                          f"(strongest {float(np.max(report.edges.strength)):.1f} grey levels/px)")
    if np.any(np.isfinite(report.edges.offsets)) or np.any(report.edges.confidence != 0):
        raise CheckFailed("samples without an edge must have NaN offsets and zero confidence")


async def _grabber_bad_parameters(subject: Subject, driver: Driver) -> None:
    """Malformed samples raise DriverConfigError and leave the state alone."""
    assert isinstance(driver, FrameGrabber)
    caps = driver.capabilities
    good = _samples(contour_in(None, caps.width, caps.height, subject.control_points))
    bad = {
        "samples whose normals have another shape": Samples(good.points, good.normals[:-1]),
        "samples with a NaN point": Samples(np.vstack([good.points[:-1], [np.nan, 0.0]]), good.normals),
        "no samples": Samples(np.zeros((0, 2)), np.zeros((0, 2))),
    }
    for what, samples in bad.items():
        await expect(driver, driver.search_edges(samples, EDGE_PARAMS), DriverConfigError, f"search_edges({what})")
        expect_state(driver, S.ACTIVE, f"search_edges({what})")


# ---------------------------------------------------------------------------------- arm


async def _arm_capabilities(subject: Subject, driver: Driver) -> None:
    """Joint states have the declared joint count, lie within the declared limits, and are fresh at
    the declared feedback rate."""
    assert isinstance(driver, Arm)
    caps = driver.capabilities
    first = await _call(driver, driver.read_state(), "read_state()")
    if first.position.shape != (caps.joint_count,):
        raise CheckFailed(f"joint state has shape {first.position.shape}, declared {caps.joint_count} joints")
    outside = np.flatnonzero((first.position < caps.position_lower - POSITION_SLACK)
                             | (first.position > caps.position_upper + POSITION_SLACK))
    if outside.size:
        raise CheckFailed(f"joint(s) {outside.tolist()} at {first.position[outside].tolist()} rad, outside "
                          f"the declared limits")
    await sleep_for(subject.clock, 2.0 / caps.feedback_rate)
    second = await _call(driver, driver.read_state(), "read_state() two feedback periods later")
    if not second.timestamp > first.timestamp:
        raise CheckFailed(f"two feedback periods ({2.0 / caps.feedback_rate:.3f} s) later the joint state is "
                          f"still stamped {second.timestamp} s: not fresh at the declared {caps.feedback_rate} Hz")


def _speed_and_sign(arm: Arm, q: NDArray[np.float64], joint: int) -> float:
    """The test speed of ``joint``: at most a quarter of its limit, towards the middle of its range."""
    caps = arm.capabilities
    speed = min(MOTION_SPEED, 0.25 * float(caps.velocity_limits[joint]))
    middle = 0.5 * (caps.position_lower[joint] + caps.position_upper[joint])
    if not math.isfinite(middle):
        return speed
    return speed if q[joint] <= middle else -speed


async def _hold_commands(arm: Arm, clock: Clock, qdot: NDArray[np.float64], seconds: float) -> float:
    """Send ``qdot`` at 20 Hz (or faster, within the watchdog) for ``seconds``; returns the time of the first."""
    timeout = arm.capabilities.command_timeout
    period = min(0.05, timeout / 4) if timeout is not None else 0.05
    t0 = clock.now()
    deadline = t0
    while True:
        await _call(arm, arm.command_velocities(qdot), f"command_velocities({np.round(qdot, 3).tolist()})")
        deadline += period
        if deadline > t0 + seconds:
            break
        await clock.sleep_until(deadline)
    await clock.sleep_until(t0 + seconds)
    return t0


async def _state(arm: Arm, what: str) -> JointState:
    return await _call(arm, arm.read_state(), what)


async def _motion(subject: Subject, driver: Driver) -> None:
    """A velocity on one joint moves that joint, in its sign, by velocity x time within the stated
    tolerance, and the others hardly at all; for each joint in turn."""
    assert isinstance(driver, Arm)
    clock, caps = subject.clock, driver.capabilities
    for j in range(caps.joint_count):
        q0 = (await _state(driver, "read_state()")).position
        qdot = np.zeros(caps.joint_count)
        qdot[j] = _speed_and_sign(driver, q0, j)
        t0 = await _hold_commands(driver, clock, qdot, MOTION_TIME)
        await _call(driver, driver.stop(), "stop()")
        expected = qdot[j] * (clock.now() - t0)
        await sleep_for(clock, SETTLE_TIME)
        moved = (await _state(driver, "read_state() after the motion")).position - q0
        if abs(moved[j] - expected) > MOTION_RELATIVE_TOLERANCE * abs(expected) + MOTION_ABSOLUTE_TOLERANCE:
            direction = "" if np.sign(moved[j]) == np.sign(expected) or abs(moved[j]) < 1e-3 else " (wrong sign)"
            raise CheckFailed(f"joint {j} commanded {qdot[j]:+.3f} rad/s moved {moved[j]:+.4f} rad{direction}, "
                              f"expected {expected:+.4f} rad +- {MOTION_RELATIVE_TOLERANCE:.0%}")
        others = np.delete(np.arange(caps.joint_count), j)
        if not others.size:
            continue
        worst = int(others[np.argmax(np.abs(moved[others]))])
        if abs(moved[worst]) > CROSSTALK * abs(expected) + MOTION_ABSOLUTE_TOLERANCE:
            raise CheckFailed(f"joint {j} was commanded, but joint {worst} moved {moved[worst]:+.4f} rad "
                              f"(allowed {CROSSTALK:.0%} of {abs(expected):.4f} rad)")


async def _limits(subject: Subject, driver: Driver) -> None:
    """Commands beyond the declared velocity limits (or infinite) are refused with DriverLimitError
    and send nothing: the arm stays where it was."""
    assert isinstance(driver, Arm)
    clock, caps = subject.clock, driver.capabilities
    await _call(driver, driver.stop(), "stop()")
    await sleep_for(clock, SETTLE_TIME)
    q0 = (await _state(driver, "read_state()")).position
    for j in range(caps.joint_count):
        for value in (1.5 * caps.velocity_limits[j], -math.inf):
            qdot = np.zeros(caps.joint_count)
            qdot[j] = value
            await expect(driver, driver.command_velocities(qdot), DriverLimitError,
                         f"joint {j} at {value:.3f} rad/s (limit {caps.velocity_limits[j]:.3f})")
            expect_state(driver, S.ACTIVE, "a refused command")
    await sleep_for(clock, SETTLE_TIME)
    moved = (await _state(driver, "read_state() after the refused commands")).position - q0
    if np.max(np.abs(moved)) > HOLD_DRIFT:
        j = int(np.argmax(np.abs(moved)))
        raise CheckFailed(f"refused commands moved joint {j} by {moved[j]:+.4f} rad")


async def _hold(subject: Subject, driver: Driver) -> None:
    """Zero velocity holds the position: no joint drifts over a second of zero commands."""
    assert isinstance(driver, Arm)
    clock, caps = subject.clock, driver.capabilities
    await _call(driver, driver.stop(), "stop()")
    await sleep_for(clock, SETTLE_TIME)
    q0 = (await _state(driver, "read_state()")).position
    await _hold_commands(driver, clock, np.zeros(caps.joint_count), HOLD_TIME)
    state = await _state(driver, "read_state() after holding")
    drift = state.position - q0
    if np.max(np.abs(drift)) > HOLD_DRIFT:
        j = int(np.argmax(np.abs(drift)))
        raise CheckFailed(f"joint {j} drifted {drift[j]:+.4f} rad in {HOLD_TIME} s of zero velocity "
                          f"(allowed {HOLD_DRIFT} rad)")


async def _watchdog(subject: Subject, driver: Driver) -> None:
    """Command loss: one command, then silence; the backend stops the joint by itself within its
    declared ``command_timeout`` (plus the stated grace for the stop to show)."""
    assert isinstance(driver, Arm)
    clock, caps = subject.clock, driver.capabilities
    timeout = caps.command_timeout
    if timeout is None:
        raise CheckSkipped("the arm declares no command watchdog (command_timeout None)")
    q0 = (await _state(driver, "read_state()")).position
    qdot = np.zeros(caps.joint_count)
    j = int(np.argmax(caps.position_upper - caps.position_lower))
    qdot[j] = _speed_and_sign(driver, q0, j)
    await _call(driver, driver.command_velocities(qdot), "command_velocities()")
    t0 = clock.now()
    period = min(0.02, 1.0 / caps.feedback_rate)
    moving_seen = False
    while clock.now() < t0 + timeout + WATCHDOG_GRACE:
        await sleep_for(clock, period)
        v = (await _state(driver, "read_state() while the commands are lost")).velocity[j]
        if abs(v) > 0.5 * abs(qdot[j]):
            moving_seen = True
        elif moving_seen and abs(v) < STOPPED * abs(qdot[j]):
            return
    await _call(driver, driver.stop(), "stop()")
    if not moving_seen:
        raise CheckFailed(f"joint {j} never moved at {qdot[j]:+.3f} rad/s after one command: the watchdog "
                          "cannot be told from a command ignored")
    raise CheckFailed(f"joint {j} still moves {timeout + WATCHDOG_GRACE:.2f} s after the last command; the arm "
                      f"declares a command_timeout of {timeout} s")


async def _arm_bad_parameters(subject: Subject, driver: Driver) -> None:
    """Malformed commands (wrong length, NaN) raise DriverConfigError and leave the state alone."""
    assert isinstance(driver, Arm)
    n = driver.capabilities.joint_count
    for what, qdot in (("n + 1 velocities", np.zeros(n + 1)), ("a NaN velocity", np.r_[np.nan, np.zeros(n - 1)]),
                       ("a matrix", np.zeros((n, 2)))):
        await expect(driver, driver.command_velocities(qdot), DriverConfigError, f"command_velocities({what})")
        expect_state(driver, S.ACTIVE, f"command_velocities({what})")


CHECKS: tuple[Check, ...] = (
    Check("frame_grabber", "lifecycle", _lifecycle, S.UNCONFIGURED),
    Check("frame_grabber", "bad_options", _bad_options),
    Check("frame_grabber", "capabilities", _grabber_capabilities),
    Check("frame_grabber", "frames", _frames),
    Check("frame_grabber", "edge_agreement", _edge_agreement),
    Check("frame_grabber", "no_object", _no_object),
    Check("frame_grabber", "bad_parameters", _grabber_bad_parameters),
    Check("frame_grabber", "stuck_link", _stuck_link),
    Check("frame_grabber", "close", _close),
    Check("arm", "lifecycle", _lifecycle, S.UNCONFIGURED),
    Check("arm", "bad_options", _bad_options),
    Check("arm", "capabilities", _arm_capabilities),
    Check("arm", "motion", _motion),
    Check("arm", "limits", _limits),
    Check("arm", "hold", _hold),
    Check("arm", "watchdog", _watchdog),
    Check("arm", "bad_parameters", _arm_bad_parameters),
    Check("arm", "stuck_link", _stuck_link),
    Check("arm", "close", _close),
)
"""Every check, in the order they run: per role, lifecycle first (from ``UNCONFIGURED``) and close last."""


# -------------------------------------------------------------------------------- runner


async def _bring_to(driver: Driver, state: LifecycleState) -> None:
    """Configure (recovering from ERROR) and activate as far as ``state`` needs."""
    if state is S.UNCONFIGURED:
        if driver.state is not S.UNCONFIGURED:
            raise CheckFailed(f"the driver is {driver.state.value}, not unconfigured as constructed")
        return
    if driver.state in (S.UNCONFIGURED, S.ERROR):
        await _call(driver, driver.configure(), "configure() before the check")
    if driver.state is S.CONFIGURED:
        await _call(driver, driver.activate(), "activate() before the check")
    expect_state(driver, S.ACTIVE, "configure() and activate() before the check")


async def run_check(subject: Subject, item: Check) -> Result:
    """One check on the subject's driver of its role."""
    driver = subject.frame_grabber if item.role == "frame_grabber" else subject.arm
    start = time.perf_counter()
    try:
        if driver is None:
            raise CheckSkipped(f"no {item.role} under test")
        if driver.state is S.CLOSED:
            raise CheckFailed("the driver was closed by an earlier check")
        await _bring_to(driver, item.start)
        await item.fn(subject, driver)
    except CheckSkipped as err:
        return Result(item.name, Outcome.SKIP, str(err), time.perf_counter() - start)
    except CheckFailed as err:
        return Result(item.name, Outcome.FAIL, str(err), time.perf_counter() - start)
    except Exception as err:  # noqa: BLE001 -- whatever a backend raises unexpectedly fails the check, said as such
        return Result(item.name, Outcome.FAIL, f"unexpected {type(err).__name__}: {err}", time.perf_counter() - start)
    finally:
        if isinstance(driver, Arm) and driver.state in (S.ACTIVE, S.CONFIGURED):
            try:
                await bounded(driver, driver.stop(), "stop() after the check")
            except (DriverError, CheckFailed):
                pass  # the next check's preparation reports a driver that cannot be brought back
    return Result(item.name, Outcome.PASS, "", time.perf_counter() - start)


async def iter_checks(subject: Subject, only: set[str] | None = None) -> AsyncIterator[Result]:
    """Each check's result as it completes (``only``: names to run; the rest are not reported)."""
    for item in CHECKS:
        if only is None or item.name in only:
            yield await run_check(subject, item)


async def run_checks(subject: Subject, only: set[str] | None = None) -> list[Result]:
    """Every check on the subject, in order; the drivers are closed at the end whatever happened."""
    try:
        return [result async for result in iter_checks(subject, only)]
    finally:
        for driver in (subject.arm, subject.frame_grabber):
            if driver is not None:
                try:
                    await bounded(driver, driver.aclose(), "aclose()")
                except (DriverError, CheckFailed):
                    driver.close()
