"""The one clock all timing goes through: monotonic when deployed, virtual and lockstep in simulation.

The daemon and the drivers depend only on the narrow :class:`Clock` port: ``now()`` in seconds and
``sleep_until(t)`` for deadline scheduling (a fixed-rate loop does ``next += period; await
clock.sleep_until(next)``, which never drifts).

:class:`MonotonicClock` is ``time.monotonic`` and ``asyncio.sleep``. :class:`PacedClock` is virtual
time held to a pace of the wall clock, for a simulated rig that serves a daemon in real time.

:class:`VirtualClock` is lockstep virtual time. Time only moves when its owner moves it, either
explicitly (:meth:`VirtualClock.advance`, :meth:`VirtualClock.advance_to`) or by sleeping:
``await clock.sleep_until(t)`` advances virtual time to ``t`` at once, running every callback
registered with :meth:`VirtualClock.on_advance` on the way (in ticks of at most ``tick`` seconds),
and then returns after a single yield to the event loop. A simulated world registers its physics
step as such a callback, so it is stepped exactly over the virtual time that passes. Costs follow:

- a 17 s raw-frame transfer over an emulated 38400-baud link is ``sleep_until(now + 17.0)``: 17 s of
  virtual time, and in wall time only the physics steps of those 17 s;
- a 20 s positioning task at 10 Hz is 200 loop cycles plus 20 s of physics ticks, a few wall seconds.

Concurrency rule. The clock has no scheduler: whoever sleeps first moves time. Two tasks that wait on
it concurrently therefore overlap, and both resume at the later of their deadlines (like two links
transferring in parallel); a sleeper whose deadline has already passed returns at once. Periodic
background activity must therefore not run as an independent task sleeping on the virtual clock (a
1 Hz task would pull time 1 s ahead of a 10 Hz loop); hook it on :meth:`VirtualClock.on_advance`
instead, as the simulated arm's command watchdog does.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from typing import Protocol, runtime_checkable

AdvanceCallback = Callable[[float], None]
"""Called with the virtual time ``dt`` (seconds) that has just passed; ``clock.now()`` is already the
end of that interval."""


@runtime_checkable
class Clock(Protocol):
    """The clock port: seconds on a monotonic timeline, and waiting for an absolute deadline."""

    def now(self) -> float:
        """Current time in seconds (arbitrary origin, never decreasing)."""
        ...

    async def sleep_until(self, t: float) -> None:
        """Return once ``now() >= t``; return after a yield to the loop if ``t`` has passed."""
        ...

    def wall_time(self, t: float) -> float | None:
        """The ``time.monotonic()`` at which clock time ``t`` is due, or None if the clock is not
        tied to wall time (free-running virtual time): what a real-time loop measures its jitter by."""
        ...


class MonotonicClock:
    """Wall time from ``time.monotonic`` (the same base as asyncio's loop on Linux)."""

    def now(self) -> float:
        return time.monotonic()

    async def sleep_until(self, t: float) -> None:
        await asyncio.sleep(max(0.0, t - time.monotonic()))

    def wall_time(self, t: float) -> float:
        return t


class VirtualClock:
    """Lockstep virtual time starting at ``start`` seconds (see the module docstring).

    ``tick`` (seconds, optional) is the longest interval handed to one round of advance callbacks: a
    long advance is cut into ticks so that per-tick checks (a watchdog, a controller in the world)
    see time pass in small steps. Without it, each advance is one round.
    """

    def __init__(self, start: float = 0.0, tick: float | None = None) -> None:
        if not math.isfinite(start):
            raise ValueError(f"start must be finite, got {start}")
        if tick is not None and not (math.isfinite(tick) and tick > 0):
            raise ValueError(f"tick must be a positive number of seconds, got {tick}")
        self._now = float(start)
        self._tick = tick
        self._callbacks: list[AdvanceCallback] = []
        self._advancing = False

    def now(self) -> float:
        return self._now

    def on_advance(self, callback: AdvanceCallback) -> Callable[[], None]:
        """Call ``callback(dt)`` after every tick of advancing time, in registration order.

        Returns a function that unregisters the callback (calling it twice is harmless).
        """
        self._callbacks.append(callback)

        def remove() -> None:
            if callback in self._callbacks:
                self._callbacks.remove(callback)

        return remove

    def advance(self, dt: float) -> None:
        """Move time forward by ``dt >= 0`` seconds, running the callbacks tick by tick."""
        if not dt >= 0:
            raise ValueError(f"time cannot go backwards: dt = {dt}")
        self.advance_to(self._now + dt)

    def advance_to(self, t: float) -> None:
        """Move time forward to ``t`` (no-op if ``t`` equals now).

        Raises ``ValueError`` if ``t`` is in the past and ``RuntimeError`` if called from inside an
        advance callback. If a callback raises, time stays at the end of the tick it failed in.
        """
        if not math.isfinite(t):
            raise ValueError(f"cannot advance to {t}")
        if t < self._now:
            raise ValueError(f"time cannot go backwards: now = {self._now}, asked for {t}")
        if self._advancing:
            raise RuntimeError("advance() called from an advance callback")
        if t == self._now:
            return
        start = self._now
        # tick ends on the grid start + k tick (no accumulated rounding), the last one at t exactly
        n = 1 if self._tick is None else max(1, math.ceil((t - start) / self._tick - 1e-6))
        self._advancing = True
        try:
            for k in range(1, n + 1):
                nxt = t if k == n else start + k * self._tick  # type: ignore[operator]
                dt = nxt - self._now
                self._now = nxt
                for callback in tuple(self._callbacks):
                    callback(dt)
        finally:
            self._advancing = False

    async def sleep_until(self, t: float) -> None:
        """Advance to ``t`` if it lies ahead, then yield once to the event loop."""
        if t > self._now:
            self.advance_to(t)
        await asyncio.sleep(0)

    def wall_time(self, t: float) -> None:
        return None

    def __repr__(self) -> str:
        return f"VirtualClock(now={self._now:.6f}, tick={self._tick})"


class PacedClock(VirtualClock):
    """Lockstep virtual time that also keeps pace with the wall: ``speed`` virtual seconds per wall
    second (1: real time, for a simulated rig a daemon serves commands on; 0: free-running).

    ``sleep_until`` advances virtual time first (the physics steps run then) and waits for the wall
    after, so the cost of stepping the world is absorbed by the wait instead of delaying the deadline.
    A machine too slow for the pace falls behind; the wall-time lateness of each deadline then shows
    it (:meth:`wall_time`), and nothing tries to catch up in a burst.
    """

    def __init__(self, start: float = 0.0, tick: float | None = None, speed: float = 1.0) -> None:
        super().__init__(start, tick)
        if not (math.isfinite(speed) and speed >= 0):
            raise ValueError(f"speed must be >= 0 (virtual seconds per wall second), got {speed}")
        self.speed = float(speed)
        self._origin: tuple[float, float] | None = None  # (virtual, wall) at the first sleep

    def wall_time(self, t: float) -> float | None:
        if self.speed == 0.0:
            return None
        if self._origin is None:
            self._origin = (self.now(), time.monotonic())
        return self._origin[1] + (t - self._origin[0]) / self.speed

    async def sleep_until(self, t: float) -> None:
        if self._origin is None:
            self._origin = (self.now(), time.monotonic())  # setting up the world before this is free
        if t > self.now():
            self.advance_to(t)
        due = self.wall_time(t)
        await asyncio.sleep(0.0 if due is None else max(0.0, due - time.monotonic()))

    def __repr__(self) -> str:
        return f"PacedClock(now={self.now():.6f}, speed={self.speed})"
