"""The paper's sequence as awaitable steps on a rig, for scenarios, tests and scripts.

Each function runs one :mod:`daemon.activities` activity in its own fixed-rate loop on the rig's
clock with absolute deadlines (``deadline += period``), through :func:`run`. The daemon does not use
these loops: its one control loop steps the same activities itself. They know nothing of where the
drivers come from: the same code runs on the simulation and on an arm.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from daemon.activities import (
    Activity,
    Calibrate,
    Initialize,
    Inline,
    MoveJoints,
    Position,
    PositionSettings,
    Step,
    TaskError,
    TaskReport,
    Teach,
    Track,
    sense,
)
from daemon.control.estimator import PlaneEstimate
from daemon.controller import CycleOutput, VisualController
from daemon.vision.tracker import TrackerConfig
from drivers.base import Arm, FrameGrabber
from drivers.clock import Clock
from protocol.contour import Contour

__all__ = ["PositionSettings", "Rig", "TaskError", "TaskReport", "acquire", "calibrate", "move_joints",
           "position", "run", "teach", "track"]

CycleHook = Callable[[CycleOutput], None]


@dataclass
class Rig:
    """The drivers and the clock one controller runs on, and where slow work goes (:class:`Inline`
    by default: lockstep virtual time must not depend on the machine's speed)."""

    grabber: FrameGrabber
    arm: Arm
    clock: Clock
    executor: Executor = Inline()


async def run(rig: Rig, activity: Activity, controller: VisualController | None = None, period: float = 0.1,
              on_cycle: CycleHook | None = None) -> Step:
    """Step ``activity`` every ``period`` s until it is done; the arm is stopped whatever happens."""
    deadline = rig.clock.now()
    zero = np.zeros(rig.arm.capabilities.joint_count)
    try:
        while True:
            deadline += period
            await rig.clock.sleep_until(deadline)
            sensed = await sense(rig.grabber, rig.arm, controller, activity.wants_frame, activity.tracks,
                                 rig.clock.now())
            step = activity.step(sensed)
            if step.done and step.qdot is None:
                return step
            await rig.arm.command_velocities(zero if step.qdot is None else step.qdot)
            if step.out is not None and on_cycle is not None:
                on_cycle(step.out)
            if step.done:
                return step
    finally:
        await rig.arm.stop()


async def move_joints(rig: Rig, q_target: ArrayLike, speed_fraction: float = 0.3, timeout: float = 60.0) -> None:
    """Joint-space move without vision, then stop."""
    await run(rig, MoveJoints(rig.clock.now(), rig.arm, q_target, speed_fraction=speed_fraction, timeout=timeout))


async def teach(rig: Rig, n_control: int, tracker: TrackerConfig, n_frames: int = 16) -> Contour:
    """The template, taught in the current view (:class:`~daemon.activities.Teach`)."""
    step = await run(rig, Teach(rig.clock.now(), n_control, tracker, rig.executor, n_frames))
    return step.result


async def acquire(rig: Rig, controller: VisualController) -> Contour:
    """Find the template's shape in the current view and start tracking it (homologous control points)."""
    step = await run(rig, Initialize(rig.clock.now(), rig.executor, controller.template, controller.template.n,
                                     controller.config.tracker.projective), controller, controller.config.period)
    contour, joints = step.result
    controller.lock_on(contour, joints.position, joints.timestamp)
    return controller.tracker.contour


async def calibrate(rig: Rig, controller: VisualController, d_guess: float, speed: float = 0.03,
                    move_time: float = 1.5) -> PlaneEstimate:
    """The three fixating translations of (12) (:class:`~daemon.activities.Calibrate`)."""
    step = await run(rig, Calibrate(rig.clock.now(), controller, rig.executor, d_guess, speed, move_time), controller,
                     controller.config.period)
    return step.result


async def position(rig: Rig, controller: VisualController, settings: PositionSettings = PositionSettings(),
                   on_cycle: CycleHook | None = None) -> TaskReport:
    """Plan A_T from the tracked contour to the template and servo along the plan until it matches."""
    activity = Position(rig.clock.now(), controller, settings)
    return await _servo(rig, controller, activity, on_cycle)


async def track(rig: Rig, controller: VisualController, duration: float,
                on_cycle: CycleHook | None = None) -> TaskReport:
    """Hold the current view of the object for ``duration`` s."""
    return await _servo(rig, controller, Track(rig.clock.now(), controller, duration=duration), on_cycle)


async def _servo(rig: Rig, controller: VisualController, activity: Position | Track,
                 on_cycle: CycleHook | None) -> TaskReport:
    try:
        step = await run(rig, activity, controller, controller.config.period, on_cycle)
        report = TaskReport(converged=step.converged, reason=step.reason, cycles=activity.cycles)
    except TaskError as err:
        report = TaskReport(converged=False, reason=str(err), cycles=activity.cycles)
    report.plane = controller.estimator.estimate if controller.estimator else None
    return report
