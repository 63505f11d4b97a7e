"""The control service of one robot: its drivers, the loop, and the phases.

The verbs' handlers are :mod:`daemon.commands` (a table checked against the request models), the
chaining of the paper's steps and what each finished step leaves is :mod:`daemon.chain`. This is
the only control loop: ``contourd`` runs it, and so do the scenarios, the demo and the tests,
commanding it with the requests ``contourctl`` sends.

One asyncio task owns the loop (:meth:`Service.run`). Each cycle, at its deadline on the clock:

1. read the joints, and the edges around the predicted contour (or a full frame, if the activity
   asks for one); track, and fold the measured motion into the plane estimate;
2. step the activity of the phase (:mod:`daemon.activities`);
3. command the arm: the activity's joint rates in a motion phase, zero otherwise;
4. publish the state (and events), ping systemd's watchdog.

A lost contour stops the arm in the cycle it is lost in (phase ``lost``); a driver error stops it
(``fault``). Commands from outside (:meth:`Service.submit`, which zenoh's queries reach) are
validated against :mod:`protocol.messages` at once, and a malformed one is refused at once; a valid
one that changes anything waits in an inbox for the start of the next cycle, where the phase table
(:mod:`daemon.phases`) decides. Commands therefore never land while a cycle waits on a driver (a
real link's I/O yields to the loop), never touch a driver themselves, so a driver serves one call
at a time, and a bad request cannot disturb the cycle. Reads (status, templates, config) are
answered at once. A reset from ``fault`` reconfigures the drivers inside the cycle and answers
when done.

Timing is measured against the wall (the clock's :meth:`~drivers.clock.Clock.wall_time`): lateness
of each cycle's start after its deadline, compute time from its start to the arm command, and
overruns (a cycle that ends after the next deadline). A cycle more than a period late skips the
deadlines it missed, counting them, instead of running a burst of late cycles: on the wall clock,
and on a free-running virtual clock too, where a long read (raw frames over a slow link) moves
time on by itself.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daemon import logs, phases
from daemon.activities import Activity, ContourLost, Position, Sensed, TaskError, blocked_cycles, sense
from daemon.chain import Sequencer
from daemon.commands import HANDLERS, READ_ONLY
from daemon.control.estimator import PlaneEstimate
from daemon.control.kinematics import ArmKinematics
from daemon.controller import CycleOutput, VisualController
from daemon.errors import Refused
from daemon.safety import SafetyGuard
from daemon.settings import controller_config
from daemon.templates import TemplateStore
from drivers.base import Arm, FrameGrabber, JointState, LifecycleState, bring_up
from drivers.clock import Clock
from drivers.errors import DriverError
from protocol import messages as m
from protocol.config import RELOADABLE, DaemonConfig
from protocol.contour import Contour
from protocol.messages import Phase

log = logging.getLogger("contourd")

INBOX_LIMIT = 64
"""Commands that may wait for the next cycle; more are refused as busy (a flood cannot queue up)."""


STALE_CYCLES = 1.5
"""An image older than this many cycle periods means the camera has frozen: a fault two cycles
after the last fresh image at most (a live camera's image is at most one link transfer old)."""
FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class CycleView:
    """What a viewer shows of one cycle (the recording, the live view): its state, the frame it read
    if any, the tracked contour, the one the plan wanted and the goal's; ``wall_ns`` is the wall
    clock (Unix ns) when the cycle handed it over, the time every message of the cycle carries."""

    wall_ns: int
    state: m.State
    image: NDArray[np.uint8] | None = None
    tracked: Contour | None = None
    planned: Contour | None = None
    goal: Contour | None = None


@dataclass
class Outputs:
    """Where a cycle's state and the events go (zenoh, the recording, the live view, tests); each
    may be None. ``cycle`` gets the state with what a viewer draws: it must only hand it on."""

    state: Callable[[m.State], None] | None = None
    event: Callable[[m.Event], None] | None = None
    cycle: Callable[[CycleView], None] | None = None
    tick: Callable[[], None] | None = None


class Service:
    """The daemon's core, free of zenoh and signals (``daemon.contourd`` wires those).

    ``calibrated``, if given, is what a calibration's plane estimate becomes before the controller
    uses it: the daemon passes none; scenarios spoil it to show the loop's tolerance of a poor
    calibration (``python -m sim position --guess-error``).
    """

    def __init__(self, config: DaemonConfig, clock: Clock, grabber: FrameGrabber, arm: Arm,
                 kinematics: ArmKinematics, hand_eye: FloatArray, store: TemplateStore, executor: Executor,
                 outputs: Outputs | None = None,
                 calibrated: Callable[[PlaneEstimate], PlaneEstimate] | None = None) -> None:
        self.config = config
        self.clock, self.grabber, self.arm = clock, grabber, arm
        self.kinematics, self.hand_eye = kinematics, np.asarray(hand_eye, dtype=float)
        self.store, self.executor = store, executor
        self.outputs = outputs or Outputs()
        self.calibrated = calibrated
        self.guard = SafetyGuard(config.limits, kinematics, self.hand_eye, arm.capabilities, config.period)
        self._limits_in_force: dict[str, str] = {}
        self._held = 0
        self._held_cycles = blocked_cycles(config.period)
        """Cycles in a row the safety gate may stop every command of a task before the task ends
        (:data:`~daemon.activities.BLOCKED_TIME`): a task the gate holds still cannot go on (a joint
        at its limit, a singularity, the workspace's edge), and servoing on against a plan that
        moves on would only time out."""
        self.phase = Phase.IDLE
        self.sequencer = Sequencer(self)
        self._zero = np.zeros(arm.capabilities.joint_count)
        self._commanded = self._zero
        self.joints: JointState | None = None
        """The joints the last cycle read."""
        self._last_out: CycleOutput | None = None
        self._sensed: Sensed | None = None
        self._frame: NDArray[np.uint8] | None = None
        """The image the current cycle read, if it read one."""
        self._reset_waiters: list[asyncio.Future[m.Reply]] = []
        self._inbox: deque[tuple[str, Any, asyncio.Future[m.Reply]]] = deque()
        self._estop_fault: str | None = None
        self.cycle_index = 0
        self.refusals = 0
        self.overruns = 0
        self.missed = 0
        self._last_start: float | None = None
        self._last_timing: m.Timing | None = None
        self._stop = asyncio.Event()

    @property
    def activity(self) -> Activity | None:
        """What the loop steps now, if anything."""
        return self.sequencer.activity

    @property
    def controller(self) -> VisualController | None:
        return self.sequencer.controller

    def set_hand_eye(self, fTc: FloatArray) -> None:
        """Believe the camera mount ``fTc`` from now on, everywhere the daemon uses it: the
        controllers made from here on, the one in use, and the safety gate."""
        self.hand_eye = np.asarray(fTc, dtype=float)
        self.guard.hand_eye = self.hand_eye
        if self.controller is not None:
            self.controller.set_hand_eye(self.hand_eye)

    @property
    def template_name(self) -> str | None:
        """The template the controller was made for (None: a contour locked on as it was)."""
        return self.sequencer.template_name

    # -- the loop ------------------------------------------------------------------------------

    async def run(self) -> None:
        """Cycle at the configured rate until :meth:`shutdown`; the arm is stopped on the way out."""
        period = self.config.period
        deadline = self.clock.now()
        try:
            while not self._stop.is_set():
                deadline += period
                await self.clock.sleep_until(deadline)
                if self._stop.is_set():
                    break
                deadline = self._skip_missed(deadline, period)
                await self._cycle(deadline, period)
        finally:
            if await self.stop_arm():
                self.emit("info", "shutting down: zero velocity sent to the arm")
            for _, _, waiter in self._inbox:
                if not waiter.done():
                    waiter.set_result(m.Reply(ok=False, error="the daemon is shutting down"))
            self._inbox.clear()

    def shutdown(self) -> None:
        """Make :meth:`run` return after the current cycle (with the arm stopped)."""
        self._stop.set()

    def _skip_missed(self, deadline: float, period: float) -> float:
        """The deadline to run at: a cycle more than a period late (against the wall, or on a
        free-running virtual clock against the clock itself, which a long read such as a raw frame
        moves on) skips the deadlines it missed rather than running a burst of cycles back to back."""
        due = self.clock.wall_time(deadline)
        late = time.monotonic() - due if due is not None else self.clock.now() - deadline
        if late > period:
            skipped = int(late // period)
            self.missed += skipped
            log.warning("cycle %d started %.0f ms late: skipping %d deadlines", self.cycle_index, 1e3 * late, skipped,
                        extra={"fields": {"event": "overrun"}})
            return deadline + skipped * period
        return deadline

    async def _cycle(self, deadline: float, period: float) -> None:
        wall_start = time.monotonic()
        due = self.clock.wall_time(deadline)
        lateness = max(0.0, wall_start - due) if due is not None else 0.0
        t = self.clock.now()
        qdot = self._zero
        self._frame = None
        self._drain()
        if self._reset_waiters and self.phase is Phase.FAULT:
            await self._recover()
        failed = [d for d in (self.grabber, self.arm) if d.state is LifecycleState.ERROR]
        if failed and self.phase is Phase.ESTOP:
            await self.stop_arm()  # latched, and a driver is down: nothing to read, only stop to send
        elif failed and self.phase is not Phase.FAULT:
            await self._fault(f"{type(failed[0]).__name__} is in error: {failed[0].last_error}")
        elif self.phase is not Phase.FAULT:
            reads_frame = self.activity is not None and self.activity.wants_frame
            budget = None if reads_frame else self.config.limits.io_budget
            try:
                async with asyncio.timeout(budget):
                    qdot = await self._command(await self._sense_and_step(t))
            except DriverError as err:  # first: a driver's own timeout is a TimeoutError too, and says more
                await self._fault(f"{type(err).__name__}: {err}")
                qdot = self._zero
            except TimeoutError:
                await self._fault(f"a driver did not answer within the cycle's I/O budget ({budget} s)")
                qdot = self._zero
            except Exception as err:  # a bug: stop the arm and say so, but keep the loop (and zenoh) alive
                log.exception("cycle %d failed", self.cycle_index)
                await self._fault(f"internal error: {type(err).__name__}: {err}")
                qdot = self._zero
        compute = time.monotonic() - wall_start
        if due is not None and wall_start + compute > due + period:
            self.overruns += 1
        period_s = period if self._last_start is None or due is None else wall_start - self._last_start
        self._last_start = wall_start
        self._last_timing = m.Timing(index=self.cycle_index, t=t, period_s=period_s, compute_s=compute,
                                     lateness_s=lateness, overruns=self.overruns + self.missed)
        self._publish_state(qdot)
        self.cycle_index += 1
        if self.outputs.tick is not None:
            self.outputs.tick()

    async def _sense_and_step(self, t: float) -> FloatArray:
        """One cycle's I/O and decision; returns the joint rates to command."""
        activity = self.activity
        wants_frame = activity is not None and activity.wants_frame
        tracks = activity.tracks if activity is not None else self.phase is Phase.IDLE
        if self.phase in (Phase.LOST, Phase.ESTOP):
            tracks = False
        try:
            sensed = await sense(self.grabber, self.arm, self.controller, wants_frame, tracks, t)
        except ContourLost as err:
            await self.stop_arm()
            self._lost(str(err))
            return self._zero
        self.joints, self._sensed = sensed.joints, sensed
        self._frame = sensed.frame.image if sensed.frame is not None else None
        if sensed.image_time is not None and t - sensed.image_time > STALE_CYCLES * self.config.period:
            await self._fault(f"the camera is stale: its newest image is {t - sensed.image_time:.2f} s old")
            return self._zero
        if activity is None:
            return self._zero
        try:
            step = activity.step(sensed)
        except TaskError as err:
            await self.stop_arm()
            self.sequencer.end(Phase.IDLE, f"{activity.phase.value} failed: {err}", kind="fault")
            return self._zero
        if step.out is not None:
            self._last_out = step.out
        if step.done:
            await self.sequencer.finish(activity, step)
        if step.qdot is None or self.phase not in phases.MOTION or self.activity is None:
            return self._zero
        return step.qdot

    async def _command(self, qdot: FloatArray) -> FloatArray:
        """Send ``qdot`` through the safety gate; returns what was sent."""
        if self.phase is Phase.ESTOP:
            await self.stop_arm()  # latched: the arm gets nothing but stop until reset
            return self._zero
        if self.joints is None:
            qdot = self._zero
        else:
            verdict = self.guard.check(self.joints.position, qdot)
            self._held = self._held + 1 if np.any(qdot) and not np.any(verdict.qdot) else 0
            qdot = verdict.qdot
            if verdict.hits.keys() != self._limits_in_force.keys():
                for name in verdict.hits.keys() - self._limits_in_force.keys():
                    self.emit("limit", f"safety limit {name}: {verdict.hits[name]}")
                self._limits_in_force = verdict.hits
            if self._held >= self._held_cycles and self.activity is not None:
                limits = "; ".join(f"{name}: {why}" for name, why in verdict.hits.items())
                self.sequencer.end(Phase.IDLE, f"{self.phase.value} ended: the safety gate has held the arm "
                                   f"still for {self._held} cycles ({limits})", kind="fault")
                self._held = 0
        self._commanded = qdot
        await self.arm.command_velocities(qdot)
        return qdot

    async def stop_arm(self) -> bool:
        """Zero velocity to the arm, whatever state it is in; False if it could not be sent (logged).

        Bounded by the arm's own timeout: a hung arm cannot hang the loop here either."""
        self._commanded = self._zero
        if self.arm.state not in (LifecycleState.CONFIGURED, LifecycleState.ACTIVE, LifecycleState.ERROR):
            return False
        try:
            async with asyncio.timeout(self.arm.timeout):
                await self.arm.stop()
        except TimeoutError:
            log.error("the arm does not answer stop within %s s", self.arm.timeout, extra={"fields": {"event": "fault"}})
            return False
        except DriverError as err:
            log.error("cannot stop the arm: %s", err, extra={"fields": {"event": "fault"}})
            return False
        return True

    # -- phases --------------------------------------------------------------------------------

    def transition(self, target: Phase, message: str, kind: str = "transition") -> None:
        """Go to ``target`` (checked against the phase table) and say so in an event."""
        previous = self.phase
        phases.check(previous, target)
        self.phase = target
        if previous is Phase.ESTOP:
            self._estop_fault = None
        self.emit(kind, message, previous)

    def forget_last_output(self) -> None:
        """A new activity starts: the state shows no plan or twist until it has decided one."""
        self._last_out = None

    def command_zero(self) -> None:
        """The next cycle commands zero (what a stop between cycles asks for)."""
        self._commanded = self._zero

    def emit(self, kind: str, message: str, previous: Phase | None = None) -> None:
        """An event to the outputs and the log."""
        event = m.Event(robot_id=self.config.robot_id, t=self.clock.now(), kind=kind, phase=self.phase,
                        previous=previous, message=message)
        level = logging.WARNING if kind in ("fault", "refused", "limit") else logging.INFO
        log.log(level, message, extra={"fields": {"event": kind, "phase": self.phase.value,
                                                  **({"from": previous.value} if previous else {})}})
        if self.outputs.event is not None:
            self.outputs.event(event)

    def _lost(self, why: str) -> None:
        self.sequencer.clear(unlock=True)
        self.transition(Phase.LOST, why + "; the arm is stopped")

    async def _fault(self, why: str) -> None:
        await self.stop_arm()
        self.sequencer.clear(unlock=True)
        if self.phase is Phase.ESTOP:  # the emergency stop outranks a fault: it stays latched
            if why != self._estop_fault:  # said once, not every cycle the driver keeps failing
                self._estop_fault = why
                self.emit("fault", why + "; the emergency stop stays latched")
        elif self.phase is not Phase.FAULT:
            self.transition(Phase.FAULT, why + "; the arm is stopped", kind="fault")

    # -- commands ------------------------------------------------------------------------------

    def submit(self, verb: str, payload: bytes) -> m.Reply | asyncio.Future[m.Reply]:
        """A command from outside the loop's cycle (zenoh): refused at once if malformed, answered at
        once if it only reads, else queued for the start of the next cycle (the future's result)."""
        try:
            request = m.parse_request(verb, payload)
        except ValueError as err:
            return self._refuse(verb, str(err))
        if verb in READ_ONLY:
            return self._dispatch(verb, request)
        if len(self._inbox) >= INBOX_LIMIT:
            return self._refuse(verb, f"busy: {INBOX_LIMIT} commands already wait for the next cycle")
        waiter: asyncio.Future[m.Reply] = asyncio.get_running_loop().create_future()
        self._inbox.append((verb, request, waiter))
        return waiter

    def handle(self, verb: str, payload: bytes) -> m.Reply | asyncio.Future[m.Reply]:
        """Answer one command now: for the loop's own thread between cycles (tests, a stopped
        service). Never raises: a bad request is an error reply, and changes nothing."""
        try:
            request = m.parse_request(verb, payload)
        except ValueError as err:
            return self._refuse(verb, str(err))
        return self._dispatch(verb, request)

    def _drain(self) -> None:
        """Apply the commands queued since the last cycle, in order, and answer each."""
        while self._inbox:
            verb, request, waiter = self._inbox.popleft()
            reply = self._dispatch(verb, request)
            if isinstance(reply, asyncio.Future):
                reply.add_done_callback(lambda done, w=waiter: w.done() or w.set_result(done.result()))
            elif not waiter.done():
                waiter.set_result(reply)

    def _dispatch(self, verb: str, request: Any) -> m.Reply | asyncio.Future[m.Reply]:
        try:
            return HANDLERS[verb](self, request)
        except Refused as err:
            message = str(err)
        except Exception as err:  # a bug must not take the loop down; say so and change nothing more
            log.exception("command %s failed", verb)
            message = f"internal error: {type(err).__name__}: {err}"
        return self._refuse(verb, message)

    def _refuse(self, verb: str, message: str) -> m.Reply:
        self.refusals += 1
        self.emit("refused", f"{verb} refused: {message}")
        return m.Reply(ok=False, error=message)

    def poses(self) -> dict[str, tuple[float, ...]]:
        """Named joint configurations: the arm's own, and the configuration's (which win)."""
        return {**self.arm.capabilities.poses, **{k: tuple(v) for k, v in self.config.poses.items()}}

    def await_recovery(self) -> asyncio.Future[m.Reply]:
        """A reset from ``fault``: answered once the next cycle has reconfigured the drivers (or failed to)."""
        waiter: asyncio.Future[m.Reply] = asyncio.get_running_loop().create_future()
        self._reset_waiters.append(waiter)
        return waiter

    async def _recover(self) -> None:
        """Reconfigure the drivers that failed and go back to idle; answer every waiting reset."""
        try:
            await bring_up(self.grabber, self.arm)
            async with asyncio.timeout(self.config.limits.io_budget):  # a driver that hung must answer now
                await self.arm.read_state()
            await self.arm.stop()
        except TimeoutError:
            reply = m.Reply(ok=False, error="reset: a driver still does not answer within the cycle's I/O budget")
            self.emit("refused", reply.error or "")
        except DriverError as err:
            reply = m.Reply(ok=False, error=f"reset: the drivers do not recover: {err}")
            self.emit("refused", reply.error or "")
        else:
            self.transition(Phase.IDLE, "reset from fault: drivers reconfigured")
            reply = m.Reply(ok=True, data={"phase": self.phase.value})
        for waiter in self._reset_waiters:
            if not waiter.done():
                waiter.set_result(reply)
        self._reset_waiters.clear()

    # -- reload --------------------------------------------------------------------------------

    def reload(self, new: DaemonConfig) -> list[str]:
        """Apply the live-changeable sections of ``new``; return what changed (and what needs a restart)."""
        old = self.config.model_dump()
        fresh = new.model_dump()
        changed = [k for k in fresh if fresh[k] != old[k]]
        applied = [k for k in changed if k in RELOADABLE]
        ignored = [k for k in changed if k not in RELOADABLE]
        self.config = self.config.model_copy(update={k: getattr(new, k) for k in applied})
        if "log_level" in applied:
            logs.set_level(self.config.log_level)
        if "limits" in applied:
            self.guard.limits = self.config.limits
        if "limits" in applied or "servo" in applied:
            if self.controller is not None:
                self.controller.servo.config = controller_config(self.config).servo
        notes = [f"applied: {', '.join(applied) or 'nothing'}"]
        if ignored:
            notes.append(f"need a restart, unchanged: {', '.join(ignored)}")
        self.emit("reload", "configuration reloaded; " + "; ".join(notes))
        return notes

    # -- state ---------------------------------------------------------------------------------

    def snapshot(self, qdot: FloatArray) -> m.State:
        timing = self._last_timing or m.Timing(index=0, t=self.clock.now(), period_s=0.0, compute_s=0.0,
                                               lateness_s=0.0, overruns=0)
        joints = self.joints
        ctl = self.controller
        track = self._sensed.track if self._sensed is not None else None
        out = self._last_out if self.phase in phases.MOTION else None
        plane = ctl.estimator.estimate if ctl is not None and ctl.estimator is not None else None
        return m.State(
            robot_id=self.config.robot_id,
            phase=self.phase,
            task=self.sequencer.goal,
            timing=timing,
            control_points=[tuple(p) for p in track.contour.control_points.tolist()] if track else None,
            centroid=tuple(track.contour.centroid().tolist()) if track else None,
            invariants_measured=_finite4(out.invariants_measured) if out else None,
            invariants_planned=_finite4(out.invariants_planned) if out else None,
            twist=tuple(float(v) for v in np.r_[out.V, out.W]) if out else None,
            joint_positions=joints.position.tolist() if joints else [],
            joint_velocities=joints.velocity.tolist() if joints else [],
            commanded_velocities=np.asarray(qdot, dtype=float).tolist(),
            plane=m.Plane(p=plane.p, q=plane.q, d=plane.d) if plane else None,
            quality=float(track.quality) if track else None,
            shape_error_px=out.shape_error_px if out else None,
            progress=self.activity.progress if isinstance(self.activity, Position) else None,
        )

    def _publish_state(self, qdot: FloatArray) -> None:
        if self.outputs.state is None and self.outputs.cycle is None:
            return
        state = self.snapshot(qdot)
        if self.outputs.state is not None:
            self.outputs.state(state)
        if self.outputs.cycle is not None:
            track = self._sensed.track if self._sensed is not None and state.control_points else None
            out = self._last_out if self.phase in phases.MOTION else None
            ctl = self.controller
            self.outputs.cycle(CycleView(time.time_ns(), state, self._frame, track.contour if track else None,
                                         out.planned if out else None, ctl.goal if ctl is not None else None))

    def status(self) -> dict[str, Any]:
        state = self.snapshot(self._commanded)
        return {"state": state.model_dump(mode="json"), "template": self.template_name, "locked": self.sequencer.locked,
                "template_half_turn_symmetric": self.sequencer.symmetric,
                "templates": self.store.names(), "backends": {"frame_grabber": self.config.frame_grabber.backend,
                                                              "arm": self.config.arm.backend},
                "poses": sorted(self.poses()), "overruns": self.overruns, "missed": self.missed,
                "refusals": self.refusals}


def _finite4(v: FloatArray) -> tuple[float, float, float, float] | None:
    values = [float(x) for x in np.asarray(v, dtype=float)[:4]]
    return None if not all(math.isfinite(x) for x in values) else (values[0], values[1], values[2], values[3])
