"""The paper's sequence as async steps on the driver interfaces: teach, acquire, calibrate, position, track.

Each step runs its own fixed-rate loop on the rig's clock with absolute deadlines
(``deadline += period``), reads joints and edges through the drivers, and commands the arm. They know
nothing of where the drivers come from: the same code runs on the simulation and on an arm. The
daemon's state machine calls them; the scenarios of ``sim`` call them directly.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from daemon.control.estimator import CalibrationMove, PlaneEstimate
from daemon.control.estimator import calibrate as calibrate_plane
from daemon.control.geometry import fixation_rates
from daemon.control.planner import affine_in_the_large, make_plan
from daemon.control.servo import centroid_rates
from daemon.controller import CycleOutput, VisualController
from daemon.vision.affine import fit_affine, invariants_of
from daemon.vision.silhouette import fit_template, init_contour, register_template
from daemon.vision.tracker import ProjectiveShapeSpace, ShapeSpace, TrackerConfig, TrackResult
from drivers.base import Arm, FrameGrabber, JointState
from drivers.clock import Clock
from protocol.contour import Contour

FloatArray = NDArray[np.float64]


class TaskError(RuntimeError):
    """A task could not go on: the contour was lost, or the arm did not get where it was sent."""


@dataclass
class Rig:
    """The drivers and the clock one controller runs on."""

    grabber: FrameGrabber
    arm: Arm
    clock: Clock


@dataclass(frozen=True, slots=True)
class PositionSettings:
    """How a positioning task is planned and when it is done.

    ``duration`` is the plan's T (s). The camera lags the plan by the servo's time constant and the
    arm's response, so the loop servos on the template for at least ``settle_time`` s more, then until
    the RMS control-point error, averaged over windows of ``settle_cycles`` cycles (the tracker jitters
    by a few hundredths of a pixel), is under ``tolerance_px`` and has stopped falling, or ``timeout``
    (s, from the start) passes. ``plan`` names the
    law of :func:`daemon.control.planner.make_plan`: the decomposed law keeps large rolls from making
    the camera retreat (the paper's law stays available as ``"paper"``).
    """

    plan: str = "decomposed"
    law: str = "quintic"
    duration: float = 20.0
    tolerance_px: float = 0.1
    settle_cycles: int = 20
    settle_time: float = 5.0
    timeout: float = 60.0


@dataclass
class TaskReport:
    """What a closed-loop task did, cycle by cycle."""

    converged: bool
    reason: str
    cycles: list[CycleOutput] = field(default_factory=list)
    plane: PlaneEstimate | None = None


CycleHook = Callable[[CycleOutput], None]


async def move_joints(rig: Rig, q_target: ArrayLike, period: float = 0.1, gain: float = 1.5,
                      speed_fraction: float = 0.3, tolerance: float = 1e-3, timeout: float = 60.0) -> None:
    """Joint-space move without vision (proportional on the joint error, speed-limited), then stop."""
    target = np.asarray(q_target, dtype=float)
    vmax = speed_fraction * np.asarray(rig.arm.capabilities.velocity_limits, dtype=float)
    start = rig.clock.now()
    deadline = start
    while True:
        state = await rig.arm.read_state()
        error = target - state.position
        if np.max(np.abs(error)) < tolerance:
            break
        if rig.clock.now() - start > timeout:
            await rig.arm.stop()
            raise TaskError(f"joint move did not converge within {timeout} s (error {np.max(np.abs(error)):.4f} rad)")
        qdot = gain * error
        scale = float(np.max(np.abs(qdot) / vmax))
        if scale > 1.0:
            qdot = qdot / scale
        await rig.arm.command_velocities(qdot)
        deadline += period
        await rig.clock.sleep_until(deadline)
    await rig.arm.stop()


async def teach(rig: Rig, n_control: int, tracker: TrackerConfig, n_frames: int = 16) -> Contour:
    """The template: the silhouette found automatically in the current view, as the tracker sees it.

    The arm is still, so ``n_frames`` frames are averaged first: the template's own noise is a fixed
    error of every goal reached later, and averaging cuts it by ``sqrt(n_frames)``. The free-form
    contour of :func:`init_contour` is then moved to the tracker's own fixed point on that image (the
    affine fit, with the tracker's samples and edge search, to the edges along its normals): a spline
    never sits exactly on a polygon's corners, and without this the residue there would bias the
    tracker's affine fit at the goal, which the servo would then turn into a pose error.
    """
    frames = [(await rig.grabber.read_frame()).image.astype(np.float64) for _ in range(n_frames)]
    image = np.mean(frames, axis=0)
    space = (ProjectiveShapeSpace if tracker.projective else ShapeSpace)(init_contour(image, n_control), tracker.n_samples)
    X, _ = fit_template(space, np.zeros(space.dim), image, edge=tracker.edge)
    return space.contour(X)


async def acquire(rig: Rig, controller: VisualController) -> Contour:
    """Find the template's shape in the current view and start tracking it (homologous control points)."""
    frame = await rig.grabber.read_frame()
    state = await rig.arm.read_state()
    contour = register_template(controller.template, frame.image)
    controller.lock_on(contour, state.position, state.timestamp)
    return controller.tracker.contour


async def _track_cycle(rig: Rig, controller: VisualController) -> tuple[JointState, TrackResult, FloatArray]:
    """Read the joints, search edges around the predicted contour, and fold both in; stop if lost."""
    state = await rig.arm.read_state()
    samples = controller.predict_samples(state.timestamp)
    report = await rig.grabber.search_edges(samples, controller.config.tracker.edge)
    result, measured = controller.observe(report.edges, state.position, state.timestamp)
    if result.lost:
        await rig.arm.stop()
        raise TaskError(f"contour lost (quality {result.quality:.2f})")
    return state, result, measured


async def calibrate(rig: Rig, controller: VisualController, d_guess: float, speed: float = 0.03,
                    move_time: float = 1.5) -> PlaneEstimate:
    """The three fixating translations of (12): along the camera's z, x and y axes, each out and back.

    Each leg translates at ``speed`` (m/s) for ``move_time`` s with the fixation rotations (5) for the
    current depth estimate plus centroid feedback. The six legs, with the invariants measured over each,
    go to :func:`daemon.control.estimator.calibrate`, which fits the plane through the exact model of
    the moves; the result is the plane at the end, which is where the positioning starts.
    """
    period = controller.config.period
    servo = controller.config.servo
    n = max(1, int(round(move_time / period)))
    centre = controller.tracker.contour.centroid()
    moves: list[CalibrationMove] = []
    d = d_guess
    deadline = rig.clock.now()
    state, result, _ = await _track_cycle(rig, controller)
    for axis in (2, 0, 1):
        for sign in (1.0, -1.0):
            V = np.zeros(3)
            V[axis] = sign * speed
            before, q_before, t_before = result.contour, state.position, state.timestamp
            for _ in range(n):
                W = np.r_[fixation_rates(V, d), 0.0] + centroid_rates(
                    result.contour.centroid() - centre, servo.centroid_gain, servo.f_guess
                )
                qdot, _ = controller.rate_control.joint_velocities(state.position, V, W)
                await rig.arm.command_velocities(qdot)
                deadline += period
                await rig.clock.sleep_until(deadline)
                state, result, _ = await _track_cycle(rig, controller)
            elapsed = state.timestamp - t_before
            V_made, _ = controller.camera_twist(q_before, state.position, elapsed)  # the arm's, not the command
            A = fit_affine(before.control_points, result.contour.control_points).A
            moves.append(CalibrationMove(V=V_made, duration=elapsed, invariants=invariants_of((A - np.eye(2)) / elapsed)))
            if axis == 2 and sign > 0 and moves[-1].invariants[0] > 0:
                d = 2.0 * V_made[2] / moves[-1].invariants[0]  # (12), for the fixation of the lateral moves
        await rig.arm.stop()
    limits = controller.config.estimator
    estimate = calibrate_plane(moves, d_range=(limits.d_min, limits.d_max), max_slant_deg=limits.max_slant_deg)
    controller.set_plane(estimate)
    return estimate


async def position(rig: Rig, controller: VisualController, settings: PositionSettings = PositionSettings(),
                   on_cycle: CycleHook | None = None) -> TaskReport:
    """Plan A_T from the tracked contour to the template and servo along the plan until it matches."""
    period = controller.config.period
    initial = controller.tracker.contour
    h_initial = controller.tracker.perspective
    controller.begin_plan(h_initial)
    h_initial = np.zeros(2) if h_initial is None else h_initial
    controller.goal = controller.template
    plan = make_plan(settings.plan, affine_in_the_large(initial, controller.goal), settings.duration, settings.law)
    report = TaskReport(converged=False, reason="timeout")
    t0 = rig.clock.now()
    deadline = t0
    recent: deque[float] = deque(maxlen=2 * settings.settle_cycles)
    try:
        while True:
            deadline += period
            await rig.clock.sleep_until(deadline)
            t = rig.clock.now() - t0
            state, result, measured = await _track_cycle(rig, controller)
            want = controller.plan_step(plan, initial, h_initial, t)
            out = controller.command(t, result, measured, state.position, want)
            await _apply(rig, out, report, on_cycle)
            recent.append(out.shape_error_px)
            settled = _settled(recent, settings)
            if t >= settings.duration + settings.settle_time and settled:
                report.converged, report.reason = True, "converged"
                break
            if t >= settings.timeout:
                break
    except TaskError as err:
        report.reason = str(err)
    finally:
        await rig.arm.stop()
    report.plane = controller.estimator.estimate if controller.estimator else None
    return report


BLOCKED_CYCLES = 10
"""Cycles in a row the joint-limit guard may hold the arm still before a task gives up."""


async def _apply(rig: Rig, out: CycleOutput, report: TaskReport, on_cycle: CycleHook | None) -> None:
    """Send the cycle's joint rates, record the cycle, and end the task if a joint limit blocks it."""
    await rig.arm.command_velocities(out.qdot)
    report.cycles.append(out)
    if on_cycle is not None:
        on_cycle(out)
    last = report.cycles[-BLOCKED_CYCLES:]
    if len(last) == BLOCKED_CYCLES and all(c.rates.guarded and c.rates.scale == 0.0 for c in last):
        raise TaskError(f"the arm is held at a joint limit (joint {out.rates.limiting_joint}) and cannot go on")


def _settled(errors: deque[float], settings: PositionSettings) -> bool:
    """Whether the shape error has stopped falling, under ``tolerance_px``.

    Compares the mean of the last ``settle_cycles`` errors with that of the ``settle_cycles`` before:
    once it falls by less than a fifth per window, the loop is at the floor the image noise sets, and
    servoing longer only moves the camera about that floor.
    """
    n = settings.settle_cycles
    if len(errors) < 2 * n:
        return False
    values = list(errors)
    before, now = sum(values[:n]) / n, sum(values[n:]) / n
    return now < settings.tolerance_px and now > 0.8 * before


async def track(rig: Rig, controller: VisualController, duration: float,
                on_cycle: CycleHook | None = None) -> TaskReport:
    """Hold the current view of the object (the tracking task: a plan with one, static, target)."""
    period = controller.config.period
    hold = controller.tracker.contour
    controller.goal = hold
    want = controller.hold(hold)
    report = TaskReport(converged=True, reason="held")
    t0 = rig.clock.now()
    deadline = t0
    try:
        while rig.clock.now() - t0 < duration:
            deadline += period
            await rig.clock.sleep_until(deadline)
            state, result, measured = await _track_cycle(rig, controller)
            out = controller.command(rig.clock.now() - t0, result, measured, state.position, want)
            await _apply(rig, out, report, on_cycle)
    except TaskError as err:
        report.converged, report.reason = False, str(err)
    finally:
        await rig.arm.stop()
    report.plane = controller.estimator.estimate if controller.estimator else None
    return report
