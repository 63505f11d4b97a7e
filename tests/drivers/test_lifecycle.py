"""The driver base classes: lifecycle, refusals, failures and recovery, timeouts, data checks, and the
clocks they run on.

The drivers under test are small in-memory backends written here against the public hook API (the
role python-can's ``virtual`` bus plays): an arm whose joints integrate the commanded velocity as
the virtual clock advances, and grabbers that deliver a synthetic disc drawn by exact area coverage. Faults are injected
per hook: raise, hang on an event nobody sets, or cost virtual time.
"""

from __future__ import annotations

import asyncio
import gc
import time
import warnings

import numpy as np
import pytest
from numpy.testing import assert_allclose

from drivers.base import (
    Arm,
    ArmCapabilities,
    EdgeReport,
    FrameGrabber,
    FrameGrabberCapabilities,
    JointState,
    LifecycleState,
    PixelFormat,
)
from drivers.clock import Clock, MonotonicClock, VirtualClock
from drivers.edges import Edges, EdgeSearch
from drivers.errors import (
    DriverCapabilityError,
    DriverConfigError,
    DriverConnectionError,
    DriverError,
    DriverLimitError,
    DriverStateError,
    DriverTimeoutError,
)
from protocol.contour import Contour, Samples

S = LifecycleState
VMAX = np.array([1.0, 2.0, 0.5])  # rad/s


def run(coro):
    return asyncio.run(coro)


class Faults:
    """Per-hook fault injection: ``raise_[name]`` raises, ``hang`` waits forever, ``cost[name]``
    spends virtual seconds on the clock."""

    def __init__(self) -> None:
        self.calls: list[str] = []
        self.raise_: dict[str, BaseException] = {}
        self.hang: set[str] = set()
        self.cost: dict[str, float] = {}

    async def enter(self, name: str, clock: Clock) -> None:
        self.enter_sync(name)
        if name in self.hang:
            await asyncio.Event().wait()
        if name in self.cost:
            await clock.sleep_until(clock.now() + self.cost[name])

    def enter_sync(self, name: str) -> None:
        self.calls.append(name)
        if name in self.raise_:
            raise self.raise_[name]


class LoopbackArm(Arm):
    """Three joints in memory: positions integrate the commanded velocities over virtual time."""

    def __init__(self, clock: VirtualClock, *, timeout: float = 1.0) -> None:
        super().__init__(clock=clock, timeout=timeout)
        self.faults = Faults()
        self.q = np.zeros(3)
        self.qdot = np.zeros(3)
        self.commands: list[np.ndarray] = []
        self._unhook = clock.on_advance(self._integrate)

    @property
    def capabilities(self) -> ArmCapabilities:
        return ArmCapabilities(3, VMAX, -np.ones(3) * 3, np.ones(3) * 3, feedback_rate=100.0, command_timeout=None)

    def _integrate(self, dt: float) -> None:
        self.q = self.q + self.qdot * dt

    async def _on_configure(self) -> None:
        await self.faults.enter("configure", self.clock)

    async def _on_activate(self) -> None:
        await self.faults.enter("activate", self.clock)

    async def _on_deactivate(self) -> None:
        await self.faults.enter("deactivate", self.clock)

    def _on_close(self) -> None:
        self.faults.enter_sync("close")
        self.qdot = np.zeros(3)
        self._unhook()

    async def _read_state(self) -> JointState:
        await self.faults.enter("read_state", self.clock)
        return JointState(self.q, self.qdot, self.clock.now())

    async def _command_velocities(self, qdot: np.ndarray) -> None:
        await self.faults.enter("command", self.clock)
        self.commands.append(qdot.copy())
        self.qdot = qdot.copy()


DISC_CENTRE = np.array([70.3, 61.7])  # pixels
DISC_RADIUS = 30.4


def disc_image(width: int = 128, height: int = 120, s: int = 16) -> np.ndarray:
    """A dark disc on a light ground; each pixel's grey is the disc's area coverage, measured on an
    ``s x s`` grid of sub-pixel points (pixel ``(i, j)`` is the unit square centred on ``x = j, y = i``)."""
    sub = (np.arange(s) + 0.5) / s - 0.5
    y = (np.arange(height)[:, None] + sub[None, :]).reshape(-1)
    x = (np.arange(width)[:, None] + sub[None, :]).reshape(-1)
    inside = (x[None, :] - DISC_CENTRE[0]) ** 2 + (y[:, None] - DISC_CENTRE[1]) ** 2 < DISC_RADIUS**2
    coverage = inside.reshape(height, s, width, s).mean(axis=(1, 3))
    return np.rint(200.0 - 160.0 * coverage).astype(np.uint8)


def offsets_to_disc(samples: Samples) -> np.ndarray:
    """Exact signed distance along each normal from the sample point to the disc's circle."""
    d = samples.points - DISC_CENTRE
    b = np.sum(d * samples.normals, axis=1)
    return -b + np.sqrt(b**2 - np.sum(d * d, axis=1) + DISC_RADIUS**2)


def circle_samples(radius: float, k: int = 48) -> Samples:
    angles = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    Q = DISC_CENTRE + radius * np.column_stack([np.cos(angles), np.sin(angles)])
    return Contour(Q).sample(k)


class DiscGrabber(FrameGrabber):
    """Full frames of the disc; ``timestamps`` (if set) overrides the clock's stamps, ``shape`` the size."""

    def __init__(self, clock: VirtualClock, *, timeout: float = 1.0) -> None:
        super().__init__(clock=clock, timeout=timeout)
        self.faults = Faults()
        self.timestamps: list[float] = []
        self.image = disc_image()

    @property
    def capabilities(self) -> FrameGrabberCapabilities:
        return FrameGrabberCapabilities(width=128, height=120, full_frames=True, onboard_edge_search=False)

    async def _on_configure(self) -> None:
        await self.faults.enter("configure", self.clock)

    def _on_close(self) -> None:
        self.faults.enter_sync("close")

    async def _read_frame(self) -> tuple[np.ndarray, float]:
        await self.faults.enter("read_frame", self.clock)
        t = self.timestamps.pop(0) if self.timestamps else self.clock.now()
        return self.image, t


class OnboardGrabber(FrameGrabber):
    """Edges only, found "on the board" exactly (from the disc's geometry), exposed 5 ms before reply."""

    @property
    def capabilities(self) -> FrameGrabberCapabilities:
        return FrameGrabberCapabilities(width=128, height=120, full_frames=False, onboard_edge_search=True)

    async def _on_configure(self) -> None:
        pass

    def _on_close(self) -> None:
        pass

    async def _search_edges(self, samples: Samples, params: EdgeSearch) -> tuple[Edges, float]:
        exposure = self.clock.now()
        await self.clock.sleep_until(exposure + 0.005)
        k = len(samples.points)
        return Edges(offsets_to_disc(samples), np.full(k, 50.0), np.ones(k), np.ones(k, bool)), exposure


@pytest.fixture
def clock() -> VirtualClock:
    return VirtualClock(tick=0.01)


@pytest.fixture
def arm(clock: VirtualClock):
    driver = LoopbackArm(clock)
    yield driver
    driver.close()


@pytest.fixture
def grabber(clock: VirtualClock):
    driver = DiscGrabber(clock)
    yield driver
    driver.close()


# ---------------------------------------------------------------------------- transitions


def test_lifecycle_runs_through_its_states_and_stops_the_arm_when_leaving_active(arm: LoopbackArm) -> None:
    async def scenario() -> list[S]:
        seen = [arm.state]
        await arm.configure()
        seen.append(arm.state)
        await arm.activate()
        seen.append(arm.state)
        await arm.command_velocities([0.5, -1.0, 0.25])
        await arm.deactivate()
        seen.append(arm.state)
        arm.close()
        seen.append(arm.state)
        return seen

    assert run(scenario()) == [S.UNCONFIGURED, S.CONFIGURED, S.ACTIVE, S.CONFIGURED, S.CLOSED]
    assert arm.faults.calls == ["configure", "activate", "command", "command", "deactivate", "close"]
    assert_allclose(arm.commands[-1], np.zeros(3), atol=0.0)  # the stop came before deactivation


@pytest.mark.parametrize(
    ("prepare", "action"),
    [
        ([], "activate"),
        ([], "deactivate"),
        ([], "read_state"),
        ([], "stop"),
        (["configure"], "configure"),
        (["configure"], "deactivate"),
        (["configure", "activate"], "activate"),
        (["configure", "activate"], "configure"),
        (["close"], "configure"),
        (["close"], "read_state"),
        (["close"], "stop"),
    ],
)
def test_transitions_and_requests_out_of_order_are_refused_and_change_nothing(
    arm: LoopbackArm, prepare: list[str], action: str
) -> None:
    async def scenario() -> None:
        for step in prepare:
            result = getattr(arm, step)()
            if asyncio.iscoroutine(result):
                await result
        before, calls = arm.state, list(arm.faults.calls)
        with pytest.raises(DriverStateError):
            await getattr(arm, action)()
        assert arm.state is before
        assert arm.faults.calls == calls  # no hook was reached

    run(scenario())


def test_motion_commands_need_active_while_states_are_readable_when_configured(
    arm: LoopbackArm, clock: VirtualClock
) -> None:
    async def scenario() -> None:
        await arm.configure()
        with pytest.raises(DriverStateError):
            await arm.command_velocities([0.1, 0.0, 0.0])
        state = await arm.read_state()
        assert state.timestamp == clock.now()
        await arm.stop()  # a stop is never refused while the link is up
        await arm.activate()
        await arm.command_velocities([0.1, 0.0, 0.0])
        await clock.sleep_until(2.0)
        state = await arm.read_state()
        assert state.timestamp == 2.0
        assert_allclose(state.position, [0.2, 0.0, 0.0], rtol=1e-9)  # q = qdot t, integrated in 0.01 s ticks

    run(scenario())
    assert arm.commands and not np.any(arm.commands[0])  # the first command reaching the arm was the stop


def test_commands_beyond_the_declared_limits_are_refused_not_clipped(arm: LoopbackArm) -> None:
    async def scenario() -> None:
        await arm.configure()
        await arm.activate()
        await arm.command_velocities(VMAX)  # exactly at the limits is allowed
        await arm.command_velocities(-VMAX)
        sent = len(arm.commands)
        for bad in ([1.0 + 1e-12, 0.0, 0.0], [0.0, -2.5, 0.0], [0.0, 0.0, np.inf]):
            with pytest.raises(DriverLimitError) as info:
                await arm.command_velocities(bad)
            assert isinstance(info.value, ValueError)
        for malformed in ([0.1, 0.2], [[0.1, 0.2, 0.3]], [np.nan, 0.0, 0.0]):
            with pytest.raises(DriverConfigError):
                await arm.command_velocities(malformed)
        assert len(arm.commands) == sent  # nothing was sent
        assert arm.state is S.ACTIVE
        assert_allclose(arm.qdot, -VMAX, atol=0.0)  # the last valid command stays in force

    run(scenario())


# ----------------------------------------------------------------------- close and cleanup


def test_close_is_idempotent_and_both_context_managers_close(clock: VirtualClock) -> None:
    arm = LoopbackArm(clock)
    with arm:
        run(arm.configure())
    assert arm.state is S.CLOSED
    arm.close()
    assert arm.faults.calls.count("close") == 1

    async def scenario() -> LoopbackArm:
        async with LoopbackArm(clock) as other:
            await other.configure()
            await other.activate()
            await other.command_velocities([0.3, 0.0, 0.0])
        return other

    other = run(scenario())
    assert other.state is S.CLOSED
    assert other.faults.calls[-3:] == ["command", "deactivate", "close"]  # stopped, deactivated, closed
    assert not np.any(other.commands[-1])


def test_a_driver_dropped_with_its_link_open_warns_and_is_closed() -> None:
    with warnings.catch_warnings():  # what earlier tests left to the collector is not this test's to judge
        warnings.simplefilter("ignore", ResourceWarning)
        gc.collect()
    clock = VirtualClock()  # holds the arm through its advance callback: dropped together
    arm = LoopbackArm(clock)
    run(arm.configure())
    faults = arm.faults
    with pytest.warns(ResourceWarning, match="without close"):
        del arm, clock
        gc.collect()
    assert faults.calls[-1] == "close"

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        clock = VirtualClock()
        closed, fresh = LoopbackArm(clock), LoopbackArm(clock)
        closed.close()
        del closed, fresh, clock  # closed, or never configured: nothing to warn about
        gc.collect()
    assert [w for w in caught if issubclass(w.category, ResourceWarning)] == []


# --------------------------------------------------------------------- failures, recovery


def test_a_failing_hook_puts_the_driver_in_error_and_reconfigure_recovers(arm: LoopbackArm) -> None:
    async def scenario() -> None:
        await arm.configure()
        await arm.activate()
        arm.faults.raise_["read_state"] = ConnectionResetError("serial line dropped")
        with pytest.raises(DriverConnectionError) as info:
            await arm.read_state()
        assert isinstance(info.value.__cause__, ConnectionResetError)
        assert arm.state is S.ERROR and arm.last_error is info.value
        with pytest.raises(DriverStateError):
            await arm.activate()
        with pytest.raises(DriverStateError):
            await arm.command_velocities([0.0, 0.0, 0.0])
        await arm.stop()  # still tried in ERROR
        assert not np.any(arm.commands[-1])

        del arm.faults.raise_["read_state"]
        n_calls = len(arm.faults.calls)
        await arm.configure()
        assert arm.faults.calls[n_calls:] == ["close", "configure"]  # cleaned up, then configured afresh
        assert arm.state is S.CONFIGURED and arm.last_error is None
        await arm.activate()
        await arm.read_state()

    run(scenario())


def test_foreign_exceptions_become_driver_errors_chained_to_the_original(arm: LoopbackArm) -> None:
    async def scenario() -> None:
        await arm.configure()
        arm.faults.raise_["read_state"] = RuntimeError("checksum mismatch")
        with pytest.raises(DriverError, match="checksum mismatch") as info:
            await arm.read_state()
        assert type(info.value) is DriverError
        assert isinstance(info.value.__cause__, RuntimeError)

    run(scenario())
    assert arm.state is S.ERROR


def test_a_refusal_from_a_hook_keeps_the_state_but_a_failed_transition_does_not(arm: LoopbackArm) -> None:
    async def scenario() -> None:
        await arm.configure()
        await arm.activate()
        arm.faults.raise_["command"] = DriverLimitError("joint 2 at its end stop")
        with pytest.raises(DriverLimitError):
            await arm.command_velocities([0.0, 0.0, 0.1])
        assert arm.state is S.ACTIVE
        del arm.faults.raise_["command"]
        await arm.deactivate()
        arm.faults.raise_["activate"] = DriverStateError("drive reports an emergency stop")
        with pytest.raises(DriverStateError):
            await arm.activate()
        assert arm.state is S.ERROR

    run(scenario())


def test_a_configure_that_fails_leaves_error_and_close_still_cleans_up(arm: LoopbackArm) -> None:
    arm.faults.raise_["configure"] = FileNotFoundError("/dev/ttyUSB0")
    with pytest.raises(DriverConnectionError):
        run(arm.configure())
    assert arm.state is S.ERROR
    arm.close()
    assert arm.state is S.CLOSED and arm.faults.calls == ["configure", "close"]


def test_a_hanging_hook_is_cut_off_by_the_timeout(clock: VirtualClock) -> None:
    arm = LoopbackArm(clock, timeout=0.05)
    try:
        run(arm.configure())
        arm.faults.hang.add("read_state")
        started = time.monotonic()
        with pytest.raises(DriverTimeoutError) as info:
            run(arm.read_state())
        waited = time.monotonic() - started
        assert isinstance(info.value, TimeoutError)
        assert 0.04 <= waited < 1.0  # bounded by the 0.05 s timeout, not hung on
        assert arm.state is S.ERROR
    finally:
        arm.close()


def test_a_reply_that_costs_more_virtual_time_than_the_timeout_is_a_timeout(clock: VirtualClock) -> None:
    arm = LoopbackArm(clock, timeout=1.0)
    try:
        run(arm.configure())
        arm.faults.cost["read_state"] = 0.9
        run(arm.read_state())  # within the timeout
        arm.faults.cost["read_state"] = 17.0  # e.g. a raw frame over the 38400-baud link
        with pytest.raises(DriverTimeoutError, match="on the clock"):
            run(arm.read_state())
        assert_allclose(clock.now(), 17.9, rtol=1e-12)
        assert arm.state is S.ERROR
    finally:
        arm.close()


# ---------------------------------------------------------------------------- grabbers


def test_frames_carry_clock_timestamps_and_sequence_numbers(grabber: DiscGrabber, clock: VirtualClock) -> None:
    async def scenario() -> list:
        await grabber.configure()
        frames = []
        for k in range(3):
            await clock.sleep_until(0.1 * (k + 1))
            frames.append(await grabber.read_frame())
        return frames

    frames = run(scenario())
    assert [f.seq for f in frames] == [0, 1, 2]
    assert_allclose([f.timestamp for f in frames], [0.1, 0.2, 0.3], rtol=1e-12)
    assert frames[0].image.shape == (120, 128) and frames[0].image.dtype == np.uint8
    assert not frames[0].image.flags.writeable


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda g: setattr(g, "image", np.zeros((120, 127), np.uint8)), "declared"),
        (lambda g: setattr(g, "image", np.zeros((120, 128), np.float32)), "declared"),
        (lambda g: g.timestamps.extend([0.0, 0.0]), "not after"),
        (lambda g: g.timestamps.append(5.0), "now is"),
    ],
    ids=["width", "dtype", "repeated-timestamp", "future-timestamp"],
)
def test_malformed_frames_are_failures(grabber: DiscGrabber, change, message: str) -> None:
    async def scenario() -> None:
        await grabber.configure()
        change(grabber)
        with pytest.raises(DriverError, match=message):
            for _ in range(2):
                await grabber.read_frame()

    run(scenario())
    assert grabber.state is S.ERROR


def test_a_grabber_without_onboard_search_gets_the_shared_kernel_on_its_own_frame(grabber: DiscGrabber) -> None:
    samples = circle_samples(DISC_RADIUS - 4.0)  # a contour about 4 px inside the disc's edge
    truth = offsets_to_disc(samples)

    async def scenario() -> EdgeReport:
        await grabber.configure()
        return await grabber.search_edges(samples, EdgeSearch(search_range=8))

    report = run(scenario())
    assert report.seq == 0 and report.timestamp == 0.0
    assert np.all(report.edges.found)
    assert np.all((truth > 3.0) & (truth < 5.5))  # the test itself is set up as intended
    # area-sampled edge, parabolic sub-pixel peak: within 0.15 px of the exact circle (measured 0.085)
    assert_allclose(report.edges.offsets, truth, atol=0.15)


def test_an_onboard_grabber_answers_edges_itself_and_refuses_frames(clock: VirtualClock) -> None:
    samples = circle_samples(DISC_RADIUS + 3.0, k=20)

    async def scenario() -> list[EdgeReport]:
        await grabber.configure()
        with pytest.raises(DriverCapabilityError):
            await grabber.read_frame()
        return [await grabber.search_edges(samples, EdgeSearch()) for _ in range(2)]

    with OnboardGrabber(clock=clock) as grabber:
        reports = run(scenario())
    assert [r.seq for r in reports] == [0, 1]
    assert_allclose([r.timestamp for r in reports], [0.0, 0.005], rtol=1e-12)  # exposure, not reply time
    assert_allclose(reports[1].edges.offsets, offsets_to_disc(samples), atol=1e-12)


def test_bad_samples_are_refused_before_anything_is_asked(grabber: DiscGrabber) -> None:
    async def scenario() -> None:
        await grabber.configure()
        with pytest.raises(DriverConfigError):
            await grabber.search_edges(Samples(np.zeros((4, 2)), np.zeros((5, 2))), EdgeSearch())
        with pytest.raises(DriverConfigError):
            await grabber.search_edges(Samples(np.full((4, 2), np.nan), np.zeros((4, 2))), EdgeSearch())

    run(scenario())
    assert grabber.state is S.CONFIGURED and grabber.faults.calls == ["configure"]


def test_capabilities_are_checked_when_declared() -> None:
    with pytest.raises(DriverConfigError):
        FrameGrabberCapabilities(width=64, height=64, full_frames=False, onboard_edge_search=False)
    with pytest.raises(DriverConfigError):
        ArmCapabilities(2, [1.0, 0.0], [-1, -1], [1, 1], feedback_rate=100.0, command_timeout=None)
    with pytest.raises(DriverConfigError):
        ArmCapabilities(2, [1.0, 1.0, 1.0], [-1, -1], [1, 1], feedback_rate=100.0, command_timeout=None)
    with pytest.raises(DriverConfigError):
        ArmCapabilities(2, [1.0, 1.0], [1, -1], [-1, 1], feedback_rate=100.0, command_timeout=0.5)
    caps = ArmCapabilities(2, [1.0, 1.0], [-1, -1], [1, 1], feedback_rate=100.0, command_timeout=0.5)
    assert not caps.velocity_limits.flags.writeable


# ------------------------------------------------------------------------------- clocks


def test_virtual_clock_runs_callbacks_tick_by_tick_and_lands_exactly_on_the_deadline() -> None:
    clock = VirtualClock(tick=0.01)
    seen: list[tuple[float, float]] = []
    remove = clock.on_advance(lambda dt: seen.append((dt, clock.now())))
    clock.advance(0.1)
    assert len(seen) == 10 and clock.now() == 0.1
    assert_allclose([dt for dt, _ in seen], 0.01, rtol=1e-9)
    assert_allclose([t for _, t in seen], np.arange(1, 11) * 0.01, rtol=1e-9)  # now() is the tick's end
    clock.advance_to(0.125)  # a partial tick at the end
    assert_allclose(seen[-1][0], 0.005, rtol=1e-9)
    assert clock.now() == 0.125
    remove()
    remove()
    clock.advance(1.0)
    assert len(seen) == 13 and clock.now() == 1.125


def test_virtual_clock_refuses_to_go_back_or_to_be_advanced_from_a_callback() -> None:
    clock = VirtualClock(start=5.0)
    with pytest.raises(ValueError):
        clock.advance_to(4.0)
    with pytest.raises(ValueError):
        clock.advance(-0.1)
    clock.on_advance(lambda dt: clock.advance(1.0))
    with pytest.raises(RuntimeError):
        clock.advance(1.0)
    with pytest.raises(ValueError):
        VirtualClock(tick=0.0)


def test_a_long_virtual_wait_costs_virtual_time_not_wall_time() -> None:
    clock = VirtualClock(tick=1 / 240)
    ticks = []
    clock.on_advance(ticks.append)

    async def scenario() -> None:
        await clock.sleep_until(17.0)  # a raw 256 x 256 frame at 38400 baud
        await clock.sleep_until(3.0)  # already past: returns at once, time stays

    started = time.monotonic()
    run(scenario())
    assert clock.now() == 17.0 and len(ticks) == 17 * 240
    assert_allclose(sum(ticks), 17.0, rtol=1e-12)
    assert time.monotonic() - started < 1.0


def test_concurrent_sleepers_on_a_virtual_clock_overlap() -> None:
    clock = VirtualClock()
    woke: dict[str, float] = {}

    async def sleeper(name: str, t: float) -> None:
        await clock.sleep_until(t)
        woke[name] = clock.now()

    async def scenario() -> None:
        await asyncio.gather(sleeper("frame link", 0.05), sleeper("arm link", 0.01))

    run(scenario())
    assert woke == {"frame link": 0.05, "arm link": 0.05} and clock.now() == 0.05


def test_monotonic_clock_sleeps_until_its_deadline() -> None:
    clock = MonotonicClock()
    assert isinstance(clock, Clock) and isinstance(VirtualClock(), Clock)
    deadline = clock.now() + 0.02
    run(clock.sleep_until(deadline))
    assert clock.now() >= deadline


def test_malformed_hook_replies_put_the_driver_in_error() -> None:
    """A reply of the wrong kind is a fault of the device, reported as a DriverError, not a crash."""

    class BadGrabber(FrameGrabber):
        @property
        def capabilities(self) -> FrameGrabberCapabilities:
            return FrameGrabberCapabilities(width=4, height=4, full_frames=True, onboard_edge_search=False,
                                            pixel_format=PixelFormat.MONO8)

        async def _on_configure(self) -> None:
            pass

        def _on_close(self) -> None:
            pass

        async def _read_frame(self):  # type: ignore[override]
            return np.zeros((4, 4), np.uint8)  # no timestamp

    class BadArm(Arm):
        @property
        def capabilities(self) -> ArmCapabilities:
            return ArmCapabilities(joint_count=1, velocity_limits=np.ones(1), position_lower=-np.ones(1),
                                   position_upper=np.ones(1), feedback_rate=100.0, command_timeout=None)

        async def _on_configure(self) -> None:
            pass

        def _on_close(self) -> None:
            pass

        async def _read_state(self):  # type: ignore[override]
            return (np.zeros(1), np.zeros(1), 0.0)  # not a JointState

        async def _command_velocities(self, qdot) -> None:  # type: ignore[override]
            pass

    async def main() -> None:
        for driver, call in ((BadGrabber(clock=VirtualClock()), "read_frame"), (BadArm(clock=VirtualClock()), "read_state")):
            await driver.configure()
            with pytest.raises(DriverError, match="reply"):
                await getattr(driver, call)()
            assert driver.state is LifecycleState.ERROR
            driver.close()

    asyncio.run(main())


def test_from_options_builds_with_keywords_and_names_bad_keys():
    clock = VirtualClock()
    arm = LoopbackArm.from_options(clock, {"timeout": 0.25})
    assert arm.timeout == 0.25 and arm.clock is clock
    arm.close()
    with pytest.raises(DriverConfigError, match="speed"):
        LoopbackArm.from_options(clock, {"speed": 3})
    with pytest.raises(DriverConfigError, match="timeout must be positive"):
        LoopbackArm.from_options(clock, {"timeout": -1.0})
