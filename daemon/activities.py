"""The paper's steps as per-cycle state machines: teach, initialize, move, calibrate, position, track.

An :class:`Activity` does not own a loop. The daemon's control loop (:class:`daemon.service.Service`,
the only loop, which the scenarios run too) senses once per cycle (:func:`sense`: joints, and edges around
the predicted contour or a full frame, as the activity asks), calls :meth:`Activity.step` with what
it sensed, and sends the joint rates the step returns. So one cycle does one thing at one rate
whatever the phase, and a command that arrives between cycles changes the activity, never the loop.

Work too slow for a cycle (finding a silhouette, registering a template) goes to an
:class:`~concurrent.futures.Executor`; the activity holds the arm still and polls the future each
cycle. The daemon passes a thread pool; in lockstep virtual time it passes :class:`Inline`, which runs the work
at once, so that virtual time does not depend on how fast the machine computes.
"""

from __future__ import annotations

import abc
from collections import deque
from collections.abc import Callable
from concurrent.futures import Executor, Future
from dataclasses import dataclass, field, replace
from typing import Any, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from daemon.control.duration import Duration, DurationLimits, shortest_duration
from daemon.control.estimator import CalibrationMove, PlaneEstimate
from daemon.control.estimator import calibrate as calibrate_plane
from daemon.control.estimator import calibrate_linear
from daemon.control.geometry import fixation_rates
from daemon.control.hand_eye import HandEyeMeasurement, measure_mount
from daemon.control.planner import LINEAR, PROFILED, affine_in_the_large, make_plan
from daemon.control.servo import centroid_rates
from daemon.controller import CycleOutput, VisualController, shape_error_px
from daemon.vision.affine import fit_affine, invariants_of
from daemon.templates import Template
from daemon.vision.profiles import taught_profiles
from daemon.vision.silhouette import Box, check_outline, init_contour, init_contours, register_template, teach_fit
from daemon.vision.tracker import ProjectiveShapeSpace, ShapeSpace, TrackerConfig, TrackResult
from drivers.base import Arm, Frame, FrameGrabber, JointState
from protocol.contour import Contour
from protocol.messages import Phase

FloatArray = NDArray[np.float64]
R = TypeVar("R")


class TaskError(RuntimeError):
    """A task could not go on: the contour was lost, or the arm did not get where it was sent."""


class ContourLost(TaskError):
    """The tracker lost the contour; the arm must stop in the same cycle."""


class Inline(Executor):
    """An executor that runs the work when it is submitted (for lockstep virtual time)."""

    def submit(self, fn: Callable[..., R], /, *args: Any, **kwargs: Any) -> Future[R]:
        future: Future[R] = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except Exception as err:  # handed to whoever reads the future, as a thread pool would
            future.set_exception(err)
        return future


@dataclass(frozen=True, slots=True)
class Sensed:
    """What one cycle read: the joints; the tracked contour, if tracking; a frame, if the activity asked
    for one or the host searched the edges in one."""

    t: float
    joints: JointState
    track: TrackResult | None = None
    measured: FloatArray | None = None
    frame: Frame | None = None
    image_time: float | None = None
    """When the image this cycle saw was exposed (s, the driver's clock), if it saw one."""


@dataclass(frozen=True, slots=True)
class Step:
    """What an activity decided this cycle: joint rates (None: hold still), and whether it is done."""

    qdot: FloatArray | None = None
    out: CycleOutput | None = None
    done: bool = False
    converged: bool = True
    reason: str = ""
    result: Any = None


async def sense(grabber: FrameGrabber, arm: Arm, controller: VisualController | None,
                wants_frame: bool, tracks: bool, t: float) -> Sensed:
    """Read the joints, then a frame or the edges around the predicted contour, and track.

    Raises :class:`ContourLost` when the tracker loses the contour: the caller stops the arm.
    """
    joints = await arm.read_state()
    frame = await grabber.read_frame() if wants_frame else None
    if not (tracks and controller is not None and controller.locked):
        return Sensed(t, joints, frame=frame, image_time=frame.timestamp if frame is not None else None)
    samples = controller.predict_samples(joints.timestamp, joints.position, joints.velocity)
    report = await grabber.search_edges(samples, controller.config.tracker.edge)
    edges = controller.correspond(report, samples)
    result, measured = controller.observe(edges, joints.position, joints.timestamp)
    controller.learn_appearance(report, samples, edges)
    if result.lost:
        raise ContourLost(f"contour lost (quality {result.quality:.2f}: {result.n_found} of {len(report.edges.found)} "
                          f"edges found, {result.n_accepted} accepted)")
    return Sensed(t, joints, result, measured, frame if frame is not None else report.frame, report.timestamp)


class Activity(abc.ABC):
    """One step of the sequence, advanced once per cycle. ``t0`` is the clock time it started at."""

    phase: Phase
    tracks = True
    """Whether the cycle must track the contour for it (every servoing step does)."""

    def __init__(self, t0: float) -> None:
        self.t0 = t0

    @property
    def wants_frame(self) -> bool:
        """Whether the next cycle must read a full frame for it."""
        return False

    @abc.abstractmethod
    def step(self, sensed: Sensed) -> Step:
        """Advance by one cycle; raise :class:`TaskError` if the step cannot go on."""

    def describe(self) -> str:
        """What the event that starts it says of it, beyond its phase (empty: nothing)."""
        return ""


TEACH_FRAMES = 16
"""Frames :class:`Teach` averages by default."""


class Teach(Activity):
    """The template: the silhouette found automatically in the current view (in ``box``, if a person
    drew one), as the tracker sees it, with the object's appearance inside it.

    The arm is still, so ``n_frames`` frames are averaged first: the template's own noise is a fixed
    error of every goal reached later, and averaging cuts it by ``sqrt(n_frames)``. The free-form
    contour of :func:`init_contour` is then moved to the tracker's own fixed point on that image (the
    affine fit, with the tracker's samples and edge search, to the edges along its normals): a spline
    never sits exactly on a polygon's corners, and without this the residue there would bias the
    tracker's affine fit at the goal, which the servo would then turn into a pose error.
    """

    phase = Phase.TEACHING
    tracks = False

    def __init__(self, t0: float, n_control: int, tracker: TrackerConfig, executor: Executor,
                 n_frames: int = TEACH_FRAMES, box: Box | None = None, by_print: bool = True) -> None:
        super().__init__(t0)
        self.n_control, self.tracker, self.executor, self.n_frames = n_control, tracker, executor, n_frames
        self.box, self.by_print = box, by_print
        self._frames: list[NDArray[np.float64]] = []
        self._fit: Future[Template] | None = None

    @property
    def wants_frame(self) -> bool:
        return len(self._frames) < self.n_frames

    def step(self, sensed: Sensed) -> Step:
        if sensed.frame is not None:
            self._frames.append(sensed.frame.image.astype(np.float64))
        if self._fit is None and len(self._frames) == self.n_frames:
            self._fit = self.executor.submit(template_from_image, np.mean(self._frames, axis=0), self.n_control,
                                             self.tracker, self.box, self.by_print)
        if self._fit is None or not self._fit.done():
            return Step()
        return Step(done=True, reason="taught", result=_outcome(self._fit, "no silhouette to teach"))


def template_from_image(image: NDArray[np.float64], n_control: int, tracker: TrackerConfig,
                        box: Box | None = None, by_print: bool = True) -> Template:
    """The silhouette in ``image`` moved to the tracker's own fixed point (see :class:`Teach`), or
    for a print the tracker will align (``by_print``) onto its outline
    (:func:`~daemon.vision.silhouette.teach_fit`), checked before it is taught
    (:func:`~daemon.vision.silhouette.check_outline`), with the appearance inside it.

    Each segmentation's outline (:func:`~daemon.vision.silhouette.init_contours`, best first) is
    fitted and checked; the first that passes is taught. If none passes, the first one's reason is
    the refusal."""
    space_kind = ProjectiveShapeSpace if tracker.projective else ShapeSpace
    reasons: list[str] = []
    for found in init_contours(image, n_control, box=box):
        contour, appearance = teach_fit(space_kind(found, tracker.n_samples), image, tracker.edge, by_print)
        try:
            check_outline(contour, image, tracker.n_samples, box=box)
        except ValueError as err:
            reasons.append(str(err))
            continue
        profiles = taught_profiles(image, contour.sample(tracker.n_samples), tracker.edge)
        return Template(contour, appearance, profiles)
    raise ValueError(reasons[0])


class Initialize(Activity):
    """Find the contour in the current view: the template's shape if one is given (homologous control
    points; by its appearance first, if it has one), else the silhouette as it is, in ``box`` if a
    person drew one. The result is ``(contour, joints)`` of the frame it was found in, for
    :meth:`~daemon.controller.VisualController.lock_on`. ``projective``: the template is placed with
    the view's perspective, for a projective tracker (see :func:`register_template`)."""

    phase = Phase.INITIALIZING
    tracks = False

    def __init__(self, t0: float, executor: Executor, template: Template | None, n_control: int,
                 projective: bool = False, box: Box | None = None) -> None:
        super().__init__(t0)
        self.executor, self.template, self.n_control, self.projective = executor, template, n_control, projective
        self.box = box
        self._find: Future[Contour] | None = None
        self._joints: JointState | None = None

    @property
    def wants_frame(self) -> bool:
        return self._find is None

    def step(self, sensed: Sensed) -> Step:
        if self._find is None and sensed.frame is not None:
            image = sensed.frame.image.astype(np.float64)
            self._joints = sensed.joints
            if self.template is None:
                self._find = self.executor.submit(init_contour, image, self.n_control, box=self.box)
            else:
                self._find = self.executor.submit(register_template, self.template.contour, image, box=self.box,
                                                  appearance=self.template.appearance, projective=self.projective)
        if self._find is None or not self._find.done():
            return Step()
        contour = _outcome(self._find, "no object found in the view")
        return Step(done=True, reason="contour found", result=(contour, self._joints))


def _outcome(future: Future[R], what: str) -> R:
    try:
        return future.result()
    except (ValueError, RuntimeError) as err:
        raise TaskError(f"{what}: {err}") from err


class MoveJoints(Activity):
    """Joint-space move without vision (proportional on the joint error, speed-limited), then stop."""

    phase = Phase.MOVING
    tracks = False

    def __init__(self, t0: float, arm: Arm, q_target: ArrayLike, gain: float = 1.5, speed_fraction: float = 0.3,
                 tolerance: float = 1e-3, timeout: float = 60.0) -> None:
        super().__init__(t0)
        self.target = np.asarray(q_target, dtype=float)
        self.vmax = speed_fraction * np.asarray(arm.capabilities.velocity_limits, dtype=float)
        self.gain, self.tolerance, self.timeout = gain, tolerance, timeout

    def step(self, sensed: Sensed) -> Step:
        error = self.target - sensed.joints.position
        worst = float(np.max(np.abs(error)))
        if worst < self.tolerance:
            return Step(done=True, reason="arrived")
        if sensed.t - self.t0 > self.timeout:
            raise TaskError(f"joint move did not converge within {self.timeout} s (error {worst:.4f} rad)")
        qdot = self.gain * error
        scale = float(np.max(np.abs(qdot) / self.vmax))
        return Step(qdot=qdot / scale if scale > 1.0 else qdot)


AXIS_LEGS = ((0.0, 0.0, 1.0), (0.0, 0.0, -1.0), (1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, -1.0, 0.0))
"""The paper's calibration (12): along the camera's z, x and y axes, each out and back."""

DIAGONAL_LEG = ((-1.0 / np.sqrt(3.0),) * 3,)
"""One fixating translation along the camera's diagonal, backwards: ``-(1, 1, 1) / sqrt(3)``. It
spans the three axes at once: by (6) to (8) a translation ``V`` with ``Vx, Vy, Vz`` all non-zero
gives ``div = (2 Vz + p Vx + q Vy) / d`` and ``def1, def2, curl`` in ``(p/d, q/d)`` through
``Vx, Vy``, three unknowns in four equations (:func:`~daemon.control.estimator.calibrate_linear`),
so one leg tells what the six of (12) do, with each axis moved ``1 / sqrt(3)`` as far. The way
back told no more and cost 0.4 s: the fit gives the plane where the leg ends, which is where the
positioning plans from. On the sweep's 29 pairs, 4.5 cm at 0.1 m/s, the depth came out 7.5
percent off at the median and 32 percent at worst and the normal 5.5 and 13.5 degrees out and
back; 7.6 and 20 percent, 5.3 and 11.2 degrees out only, towards the object; 8.4 and 18 percent,
6.1 and 12.0 degrees away from it. Away, because the calibration then never takes the camera
nearer the object than it was put, the object shrinking in the image rather than growing out of
it; towards it, the leg left the paper's plan for a 90 degree roll
(``tests/sim/test_closed_loop.py``) held by the safety gate at joint 5's limit."""


class Calibrate(Activity):
    """Fixating translations along ``legs`` (unit directions in the camera frame): by default the
    three of (12), along the camera's z, x and y axes, each out and back (:data:`AXIS_LEGS`).

    Each leg translates ``length`` (m) at ``speed`` (m/s) with the fixation rotations (5) for the
    current depth estimate plus centroid feedback, and is measured as it ends, on the move, the next
    leg starting in the same cycle, while the tracker predicts the image motion from a fronto-parallel
    plane at that depth (:attr:`~daemon.controller.VisualController.provisional_plane`). With that
    prediction the contour keeps up with the moving image: holding still 0.2 s after each leg, for a
    contour that lagged, made the quick calibration no better (on the sweep's 29 pairs, the depth
    7.9 percent off at the median and 32 percent at worst, the normal 7.0 and 20.9 degrees, against
    7.5 percent and 32 percent, 5.5 and 13.5 degrees measured on the move) and 0.4 s longer. The
    legs, with the invariants measured over each, go to :func:`daemon.control.estimator.calibrate`,
    which fits the plane through the exact model of the moves; the result is the plane at the end,
    which is where the positioning starts. That fit integrates every move many times (about 0.16 s),
    so it goes to ``executor`` while the arm holds still, like the other slow work: in the loop it
    made a cycle late, and with the cycle's I/O budget around it, a loaded machine took it for a
    driver that did not answer. Once the legs so far span the three axes, the depth used for
    fixation is the one they imply (:func:`~daemon.control.estimator.calibrate_linear`).
    """

    phase = Phase.CALIBRATING

    def __init__(self, t0: float, controller: VisualController, executor: Executor, d_guess: float,
                 speed: float = 0.03, length: float = 0.045,
                 legs: tuple[tuple[float, float, float], ...] = AXIS_LEGS,
                 fallback: tuple[tuple[float, float, float], ...] = ()) -> None:
        super().__init__(t0)
        self.controller, self.executor, self.d, self.speed = controller, executor, d_guess, speed
        self.legs = tuple(np.asarray(leg, dtype=float) for leg in legs)
        self.fallback = tuple(np.asarray(leg, dtype=float) for leg in fallback)
        self.fell_back: str | None = None
        """Why the ``legs`` alone did not do and the ``fallback`` legs were added, if they were."""
        self._restart = False
        period = controller.config.period
        self.cycles_per_leg = max(2, int(round(length / speed / period)))
        self.centre = controller.tracker.contour.centroid()
        self.moves: list[CalibrationMove] = []
        self._leg = -1
        self._count = 0
        self._before: Sensed | None = None
        self._fit: Future[PlaneEstimate] | None = None

    @property
    def tracks(self) -> bool:
        """Not while the plane fit runs: the arm holds still, and edge searches would only compete
        with the fit for the interpreter (a VME link's reads run on threads too), which on a loaded
        machine made the searches miss the cycle's I/O budget."""
        return self._fit is None

    def step(self, sensed: Sensed) -> Step:
        if self._fit is not None:
            if not self._fit.done():
                return Step(qdot=np.zeros_like(sensed.joints.position))
            try:
                estimate = self._fit.result()
                self._check(estimate)
            except (ValueError, RuntimeError) as err:
                if not self.fallback:
                    raise TaskError(f"calibration: {err}: the contour did not move as a plane's would; check that "
                                    "it is on the object (init) and try again") from err
                self.fell_back = str(err)
                self.legs, self.fallback = self.legs + self.fallback, ()
                self._fit, self._restart = None, True
                return Step(qdot=np.zeros_like(sensed.joints.position))  # the next cycle tracks again
            self.controller.set_plane(estimate)
            reason = "calibrated" if self.fell_back is None else f"calibrated with the axes' legs ({self.fell_back})"
            return Step(done=True, reason=reason, result=estimate)
        assert sensed.track is not None, "calibration tracks the contour"
        if self._restart:  # the fallback legs go on from here
            self._restart = False
            self._count, self._before = 0, sensed
        elif self._leg >= 0 and self._count == self.cycles_per_leg:
            self._close_leg(sensed)
        if self._leg < 0 or self._count == self.cycles_per_leg:
            self._leg += 1
            self._count, self._before = 0, sensed
            if self._leg == len(self.legs):
                limits = self.controller.config.estimator
                self._fit = self.executor.submit(calibrate_plane, self.moves, d_range=(limits.d_min, limits.d_max),
                                                 max_slant_deg=limits.max_slant_deg)
                return self.step(sensed)
        self._count += 1
        self.controller.provisional_plane = PlaneEstimate(0.0, 0.0, self.d)  # the tracker's prediction, for now
        V = self.speed * self.legs[self._leg]
        servo = self.controller.config.servo
        W = np.r_[fixation_rates(V, self.d), 0.0] + centroid_rates(
            sensed.track.contour.centroid() - self.centre, servo.centroid_gain, servo.f_guess
        )
        qdot, _ = self.controller.rate_control.joint_velocities(sensed.joints.position, V, W)
        return Step(qdot=qdot)

    def _check(self, estimate: PlaneEstimate) -> None:
        """Raise ``ValueError`` for a fit pinned at the estimator's bounds: the moves did not tell
        the plane (the fit stops at a bound it was not allowed past). The diagonal leg's fit falls
        back to the axes' legs; theirs, or the full calibration's, is refused rather than believed."""
        limits = self.controller.config.estimator
        if not 1.05 * limits.d_min < estimate.d < 0.95 * limits.d_max or estimate.slant_deg > limits.max_slant_deg - 1.0:
            raise ValueError(f"the fit is pinned at a bound: d {estimate.d:.3f} m, slant {estimate.slant_deg:.1f} deg")

    def _close_leg(self, sensed: Sensed) -> None:
        before = self._before
        assert before is not None and before.track is not None and sensed.track is not None
        elapsed = sensed.joints.timestamp - before.joints.timestamp
        V_made, _ = self.controller.camera_twist(before.joints.position, sensed.joints.position, elapsed)
        A = fit_affine(before.track.contour.control_points, sensed.track.contour.control_points).A
        invariants = invariants_of((A - np.eye(2)) / elapsed)
        self.moves.append(CalibrationMove(V=V_made, duration=elapsed, invariants=invariants))
        leg = self.legs[self._leg]
        if np.allclose(leg, (0.0, 0.0, 1.0)) and invariants[0] > 0:
            self.d = 2.0 * V_made[2] / invariants[0]  # (12), for the fixation of the lateral moves
        elif np.all(leg != 0.0):
            limits = self.controller.config.estimator
            try:
                d = calibrate_linear(self.moves).d
            except ValueError:  # a divergence that says nothing sensible: keep the guess
                return
            if limits.d_min <= d <= limits.d_max:
                self.d = d


TURN_AXES = ((1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, -1.0, 0.0))
"""The hand-eye check's turns, about the believed camera's x axis out and back, then its y axis:
two axes fix the mount's rotation (:func:`~daemon.control.hand_eye.mount_rotation`), and each way
back is a second reading of its axis that leaves the camera where it started."""


TURN_ANGLE = float(np.radians(8.0))
"""The hand-eye check's largest turn: the larger the turn, the less the contour's noise tilts the
axis read from it. At five of the sweep's goals, from 5 degrees off, turns of 4 degrees held 0.3 s
left the mount 1.5 degrees off in the median (3.1 at worst), 8 degrees held 0.5 s 0.39 (0.76), 12
degrees at 0.15 rad/s held 0.5 s 0.28 (1.06), and 8 degrees held 0.8 s 0.19 (0.31)."""

TURN_MARGIN_PX = 8.0
"""Pixels the contour keeps from the image's border at the end of a turn."""

MIN_TURN_ANGLE = float(np.radians(2.0))
"""The smallest turn the check makes: less tells the axis no better than the mount's error."""

TURN_HOLD_S = 0.8
"""Seconds held still before and after each turn, so that the contour read has caught up (see
:data:`TURN_ANGLE`: 0.5 s left twice the error)."""


class CalibrateHandEye(Activity):
    """The camera turned about its own centre about each of :data:`TURN_AXES` at ``speed`` (rad/s),
    by :data:`TURN_ANGLE` or less where the contour has less room to the image's border (at the
    servo's rough focal length, which errs long), holding still :data:`TURN_HOLD_S` before and after
    each turn so that the tracked contour has caught up when it is read. Each turn as the joints
    made it (read through the believed kinematics and mount) and the contour before and after it go to
    :func:`~daemon.control.hand_eye.measure_mount` on ``executor``; the result is a
    :class:`~daemon.control.hand_eye.HandEyeMeasurement`. A pure turn needs no plane estimate: the
    tracker predicts it from a fronto-parallel plane at ``d_guess``, whose depth the turn does not
    see."""

    phase = Phase.CALIBRATING

    def __init__(self, t0: float, controller: VisualController, executor: Executor, d_guess: float,
                 size: tuple[int, int], speed: float = 0.1) -> None:
        super().__init__(t0)
        self.controller, self.executor, self.speed = controller, executor, speed
        width, height = size
        self.centre = np.array([width / 2.0, height / 2.0])
        points = controller.tracker.contour.control_points
        room = float(min(points[:, 0].min(), width - points[:, 0].max(), points[:, 1].min(),
                         height - points[:, 1].max())) - TURN_MARGIN_PX
        angle = min(TURN_ANGLE, room / controller.config.servo.f_guess)
        if angle < MIN_TURN_ANGLE:
            raise TaskError(f"hand-eye check: the contour has {room + TURN_MARGIN_PX:.0f} px to the image's border, "
                            f"too little to turn the camera {np.degrees(MIN_TURN_ANGLE):.0f} degrees; move the "
                            "camera back or centre the object and try again")
        self.angle = angle
        period = controller.config.period
        turn_cycles = max(2, int(round(angle / speed / period)))
        hold_cycles = max(2, int(round(TURN_HOLD_S / period)))
        self._schedule: list[int | None] = []  # per cycle: the turn's index, or None to hold still
        for k in range(len(TURN_AXES)):
            self._schedule += [None] * hold_cycles + [k] * turn_cycles
        self._schedule += [None] * hold_cycles
        self._reads = {i for i, now in enumerate(self._schedule)  # the last cycle of each hold
                       if now is None and (i + 1 == len(self._schedule) or self._schedule[i + 1] is not None)}
        self._cycle = 0
        self._views: list[tuple[FloatArray, FloatArray]] = []  # (control points, joints) at each turn's ends
        self._fit: Future[HandEyeMeasurement] | None = None
        controller.provisional_plane = PlaneEstimate(0.0, 0.0, d_guess)  # the tracker's prediction

    @property
    def tracks(self) -> bool:
        """Not while the fit runs: the arm holds still (as :class:`Calibrate`)."""
        return self._fit is None

    def describe(self) -> str:
        return f" (the camera turns {np.degrees(self.angle):.1f} degrees about its x and y axes, out and back)"

    def step(self, sensed: Sensed) -> Step:
        still = np.zeros_like(sensed.joints.position)
        if self._fit is not None:
            if not self._fit.done():
                return Step(qdot=still)
            try:
                measured = self._fit.result()
            except ValueError as err:
                raise TaskError(f"hand-eye check: {err}") from err
            return Step(qdot=still, done=True, result=measured,
                        reason=f"hand-eye rotation measured: {measured.angle_deg:.2f} deg off")
        assert sensed.track is not None, "the hand-eye check tracks the contour"
        if self._cycle == len(self._schedule):
            self._fit = self.executor.submit(self._measure)
            return Step(qdot=still)
        i, self._cycle = self._cycle, self._cycle + 1
        if i in self._reads:
            self._views.append((sensed.track.contour.control_points.copy(), sensed.joints.position.copy()))
        turn = self._schedule[i]
        if turn is None:
            return Step(qdot=still)
        W = self.speed * np.asarray(TURN_AXES[turn])
        qdot, _ = self.controller.rate_control.joint_velocities(sensed.joints.position, np.zeros(3), W)
        return Step(qdot=qdot)

    def _measure(self) -> HandEyeMeasurement:
        kin, fTc = self.controller.kinematics, self.controller.fTc
        turns = []
        for (points0, q0), (points1, q1) in zip(self._views, self._views[1:]):
            R0, R1 = kin.camera_pose(q0, fTc)[:3, :3], kin.camera_pose(q1, fTc)[:3, :3]
            made = Rotation.from_matrix(R0.T @ R1).as_rotvec()  # as the controller believes it turned
            turns.append((made, points0, points1))
        return measure_mount(turns, self.centre, self.controller.config.servo.f_guess)


BLOCKED_TIME = 1.0
"""Seconds in a row the joint-limit guard (or the safety gate) may hold the arm still before a task
gives up: 10 cycles at the paper's 10 Hz."""


def blocked_cycles(period: float) -> int:
    """:data:`BLOCKED_TIME` in cycles of ``period`` (s)."""
    return max(1, round(BLOCKED_TIME / period))


class RunawayWatch:
    """The following error (tracked against planned contour, rms px) of a positioning once its plan
    stands still: from plan progress ``beta >= still`` the planned contour hardly moves, so an error
    that grows there is the loop running away, not the camera lagging a fast plan (the paper's law
    at a 135 degree roll lags by more than the contour's size mid-plan, and converges).

    :meth:`check` raises :class:`TaskError` once the error exceeds both ``factor`` times and ``px``
    more than its least since then. Converging runs only shrink it there; a loop whose plane
    estimate has drifted near the normal grows it at the arm's speed limit until the timeout.
    """

    def __init__(self, still: float = 0.95, factor: float = 3.0, px: float = 3.0) -> None:
        self.still, self.factor, self.px = still, factor, px
        self.least = float("inf")

    def check(self, beta: float, following_px: float, t: float) -> None:
        if beta < self.still:
            return
        self.least = min(self.least, following_px)
        if following_px > max(self.factor * self.least, self.least + self.px):
            raise TaskError(f"running away from the plan: the contour is {following_px:.1f} px from it, "
                            f"{self.least:.1f} px at the least since the plan came to rest, at {t:.1f} s")


@dataclass(frozen=True, slots=True)
class PositionSettings:
    """How a positioning task is planned and when it is done.

    ``duration`` is the plan's T (s); None makes it the shortest within ``limits``
    (:func:`daemon.control.duration.shortest_duration`). Once the plan has ended the task is done
    as soon as the last ``settle_window`` s (and at least :data:`SETTLE_MIN_CYCLES` cycles) of the
    RMS control-point error say it has arrived
    (:func:`settle_verdict`: the part of the error the contour's jitter does not explain is under
    the tolerance): no fixed wait, the loop is as fast as its
    error; it gives up ``settle_timeout`` s after
    the plan's end. ``plan`` names the law of :func:`daemon.control.planner.make_plan`: the
    decomposed law keeps large rolls from making the camera retreat (the paper's law stays
    available as ``"paper"``); ``law`` is its time law (:data:`daemon.control.planner.TIME_LAWS`, or
    ``"profiled"``: shaped by ``limits`` along the path, and stretched to ``duration`` if that is
    given). The tolerance is ``tolerance_px``, or less where the shape error a distance error of
    ``tolerance_mm`` makes is less (:func:`settle_tolerance`). The daemon's come from its configuration
    (:func:`daemon.settings.position_settings`).
    """

    plan: str = "decomposed"
    law: str = PROFILED
    duration: float | None = None
    limits: DurationLimits | None = None
    tolerance_px: float = 0.1
    tolerance_mm: float | None = 1.0
    settle_window: float = 0.3
    settle_timeout: float = 40.0


class _Servoing(Activity):
    """Shared by the steps that servo on the contour: the record of cycles and the joint-limit check."""

    def __init__(self, t0: float, controller: VisualController) -> None:
        super().__init__(t0)
        self.controller = controller
        self.cycles: list[CycleOutput] = []

    def _record(self, out: CycleOutput) -> None:
        self.cycles.append(out)
        n = blocked_cycles(self.controller.config.period)
        last = self.cycles[-n:]
        if len(last) == n and all(c.rates.guarded and c.rates.scale == 0.0 for c in last):
            raise TaskError(f"the arm is held at a joint limit (joint {out.rates.limiting_joint}) and cannot go on")


class Position(_Servoing):
    """Plan A_T from the tracked contour to the goal (the template) and servo along the plan until it
    matches (see :class:`PositionSettings`); ``progress`` is the fraction of the plan's time elapsed
    on its own clock (:attr:`plan_t`), which slows down while the camera's speed caps or the joints'
    rate bounds hold the command back: a plan that ran on regardless left the camera 9 px behind at
    its end on sweep pairs whose speed limit the plan's estimate of its demand had missed, and two
    of them ran away from it there."""

    phase = Phase.POSITIONING

    def __init__(self, t0: float, controller: VisualController, settings: PositionSettings = PositionSettings(),
                 goal: Contour | None = None) -> None:
        super().__init__(t0, controller)
        self.settings = settings
        self.initial = controller.tracker.contour
        h = controller.tracker.perspective
        self.h_initial = np.zeros(2) if h is None else h
        controller.goal = controller.template if goal is None else goal
        self.duration: Duration | None = None
        """The limits' bounds on the plan's T, when they chose it."""
        try:
            controller.begin_plan(h)
            A_T = affine_in_the_large(self.initial, controller.goal)
            unit = make_plan(settings.plan, A_T, 1.0, LINEAR)  # refuses an A_T no smooth path reaches
            T, law = settings.duration, settings.law
            if T is None or law == PROFILED:
                if settings.limits is None:
                    raise ValueError(f"no limits to choose the plan's {'speed' if T else 'duration'} within")
                chosen = shortest_duration(controller.plan_demands(unit, self.initial, self.h_initial),
                                           settings.limits, law)
                law = chosen.law
                if T is None:
                    self.duration, T = chosen, chosen.T
            self.plan = make_plan(settings.plan, A_T, T, law)
        except ValueError as err:  # no smooth path from this contour to the goal (a mirror image, a half turn)
            raise TaskError(f"cannot plan from the contour tracked to the goal: {err}") from err
        self.settle_cycles = max(SETTLE_MIN_CYCLES, round(settings.settle_window / controller.config.period))
        """The settling window in cycles of the loop's period."""
        self._recent: deque[float] = deque(maxlen=SETTLE_MAX_WINDOW * self.settle_cycles)
        self._points: deque[FloatArray] = deque(maxlen=SETTLE_MAX_WINDOW * self.settle_cycles)
        self._camera: deque[FloatArray] = deque(maxlen=SETTLE_MAX_WINDOW * self.settle_cycles)
        """The camera's optical axis and position (rows of a (2, 3), the arm's base frame, m, as the
        controller's model of the arm puts them) each cycle: :func:`still_along_axis`."""
        self.runaway = RunawayWatch()
        self.plan_t = 0.0
        """The plan's own clock (s): it runs at the pace the command was allowed last cycle, so a
        camera held back by a speed limit is not left behind by its plan."""
        self._t_last = 0.0
        self._pace = 1.0
        self._ended: float | None = None
        """When the plan's clock reached its end (s since the task began)."""
        self.progress = 0.0
        self.settled_px: float | None = None
        """The shape error's systematic part over the last window once converged (px): the criterion met."""
        self.settle: Settle | None = None
        """The settle criterion's verdict on the last window, once the plan has ended."""

    def tolerance(self) -> float:
        """The settle tolerance (px) now: :func:`settle_tolerance` of the goal at the plane's estimated
        depth, for :data:`HELD_MM_SHARE` of ``tolerance_mm``."""
        estimator = self.controller.estimator
        mm = self.settings.tolerance_mm
        return settle_tolerance(self.controller.goal, None if estimator is None else estimator.estimate.d,
                                self.settings.tolerance_px, None if mm is None else HELD_MM_SHARE * mm)

    def describe(self) -> str:
        T = self.plan.duration
        return f"plan of {T:.2f} s" + (f" ({self.duration.binding} limit)" if self.duration is not None else "")

    def step(self, sensed: Sensed) -> Step:
        assert sensed.track is not None and sensed.measured is not None
        t = sensed.t - self.t0
        self.plan_t += (t - self._t_last) * self._pace
        self._t_last = t
        want = self.controller.plan_step(self.plan, self.initial, self.h_initial, self.plan_t)
        if want.settling > 0.0 and self.settle is not None:
            share, feedback = settle_gains(self.settle.jitter, self.settle.tolerance, self.settle.falling)
            want = replace(want, settling=want.settling * share, feedback=feedback)
        out = self.controller.command(t, sensed.track, sensed.measured, sensed.joints.position, want)
        self._pace = out.speed_scale
        self._record(out)
        self.runaway.check(self.plan.progress(self.plan_t)[0], shape_error_px(sensed.track.contour, want.contour), t)
        T = self.plan.duration
        self.progress = min(1.0, self.plan_t / T)
        self._recent.append(out.shape_error_px)
        self._points.append(sensed.track.contour.control_points)
        pose = self.controller.kinematics.camera_pose(sensed.joints.position, self.controller.fTc)
        self._camera.append(pose[:3, 2:4].T.copy())  # its optical axis, its position
        if self.plan_t >= T and self._ended is None:
            self._ended = t
        if self._ended is None:
            return Step(qdot=out.qdot, out=out)
        tolerance = self.tolerance()
        if len(self._recent) >= self.settle_cycles:
            self.settle = self._judge(self.settle_cycles, tolerance)
            n = settle_window(self.settle.jitter, tolerance, self.settle_cycles)
            if n > self.settle_cycles:
                self.settle = self._judge(n, tolerance) if len(self._recent) >= n else replace(self.settle, arrived=False)
            if self.settle.arrived:
                self.settled_px = self.settle.offset
                return Step(qdot=out.qdot, out=out, done=True, reason="converged")
        if t >= self._ended + self.settings.settle_timeout:
            return Step(qdot=out.qdot, out=out, done=True, converged=False,
                        reason=timeout_reason(out.shape_error_px, t, tolerance, self.settle))
        return Step(qdot=out.qdot, out=out)

    def _judge(self, n: int, tolerance: float) -> Settle:
        """:func:`settle_verdict` on the last ``n`` cycles; a window longer than the shortest is
        judged by its mean contour too, if the camera has stayed still along its axis over it. A
        window over which the camera has turned about the object by :data:`STILL_TURN_DEG` or more
        has not arrived, whatever its shape error says."""
        recent, points, cameras = list(self._recent)[-n:], list(self._points)[-n:], list(self._camera)[-n:]
        mm = self.settings.tolerance_mm
        still = n > self.settle_cycles and mm is not None and still_along_axis(cameras, mm)
        verdict = settle_verdict(recent, points, tolerance, self.controller.goal.control_points if still else None)
        estimator = self.controller.estimator
        if estimator is None:
            return verdict
        turning = turn_about_object(cameras, estimator.estimate.d)
        return replace(verdict, arrived=verdict.arrived and turning < STILL_TURN_DEG, turning=turning)


def timeout_reason(shape_error_px: float, t: float, tolerance: float, settle: Settle | None) -> str:
    """Why a positioning gave up at ``t`` s: the shape error against the tolerance (px), and the
    camera's turn about the object where that is what kept the last window from arriving."""
    reason = f"timeout: shape error {shape_error_px:.2f} px after {t:.0f} s (tolerance {tolerance:.3f} px)"
    if settle is not None and settle.turning is not None and settle.turning >= STILL_TURN_DEG:
        reason += f", the camera still turning about the object ({settle.turning:.2f} degrees over the last window)"
    return reason


def still_along_axis(cameras: list[FloatArray], tolerance_mm: float) -> bool:
    """Whether the camera has stayed within half of ``tolerance_mm`` of its mean place along its
    optical axis over a window, and is there now: ``cameras`` are its axis and position (rows of a
    (2, 3), m) each cycle. A window's mean contour says where the camera was on average; where the
    loop feeds the contour's jitter back as motion it is somewhere else each cycle: on the printed
    scene's goal 0.98 m away a mean contour within the tolerance was taken for held 1.4 mm off,
    the camera moving 1 mm a cycle about it. Across the axis the motion is a turn about the object
    at the fixation's distance (1 mm at 1 m is 0.06 degrees), which the distance to it does not see."""
    track = np.asarray(cameras, dtype=float)
    along = (track[:, 1] - track[:, 1].mean(axis=0)) @ track[-1, 0] * 1e3
    return max(float(np.sqrt(np.mean(along**2))), abs(float(along[-1]))) < STILL_SHARE * tolerance_mm


def turn_about_object(cameras: list[FloatArray], distance: float) -> float:
    """How far (degrees) the camera has turned over a window about the point ``distance`` m ahead
    of it on its axis: its largest travel across its axis from where it is now, over that distance.
    ``cameras`` are its axis and position (rows of a (2, 3), m) each cycle.

    Near a frontal goal such a turn, with the fixation keeping the object centred, changes the
    outline only by its perspective (about 0.1 px a degree: ``benchmarks/observability.py``), so
    a shape error under the tolerance does not say the turn has ended. At 30 Hz the sweep's pair 17
    (19 degrees from frontal) swung 1.4 degrees through its goal after the plan, its shape error
    under 0.1 px throughout, and was taken for held 1.13 degrees and 1.11 mm off, turning 0.36
    degrees a window (0.3 s); waiting until the turn is under :data:`STILL_TURN_DEG` it holds
    0.6 s later, 0.26 degrees and 0.33 mm off."""
    track = np.asarray(cameras, dtype=float)
    axis = track[-1, 0]
    moved = track[:, 1] - track[-1, 1]
    across = moved - np.outer(moved @ axis, axis)
    return float(np.degrees(np.max(np.linalg.norm(across, axis=1)) / distance)) if distance > 0.0 else float("inf")


HELD_MM_SHARE = 0.8
"""The share of ``[task] tolerance_mm`` whose shape error (:func:`settle_tolerance`) a positioning
settles under. The shape error reads the distance error 5 to 6 percent low (the conversion is the
first order of a pure change of distance; the rest of the pose's error, the estimated depth and
the contour's own offset share the same pixels): at 30 Hz three runs of the second set held while
still coming in, at 0.86 to 0.98 of the whole tolerance, were 0.90, 1.01 and 1.04 mm off. This
leaves a tenth beyond that; at 0.9 the second set's worst held 0.95 mm off."""

STILL_TURN_DEG = 0.25
"""The turn about the object (degrees, :func:`turn_about_object`) under which a settle window may
have arrived: a quarter of the degree the sweep judges the pose by. Half a degree still held the
30 Hz sweep's pair 17 1.13 degrees off."""

STILL_SHARE = 0.5
"""The share of ``[task] tolerance_mm`` the camera may move along its axis over a settle window
judged by its mean contour (:func:`still_along_axis`)."""


def settle_window(jitter: float, tolerance: float, cycles: int) -> int:
    """The cycles a settle window needs to tell an offset of ``tolerance`` (px) from a contour that
    jitters by ``jitter`` (px) a cycle: ``cycles`` while the jitter is under the tolerance, and
    ``cycles (jitter / tolerance)^2`` above it, up to :data:`SETTLE_MAX_WINDOW` times ``cycles``:
    the offset is read from the window's mean, whose noise falls as the square root of its length.
    On the camera preset a window of 5 cycles, at a jitter 1.8 times the tolerance, took a goal
    0.98 m away for held 1.5 mm off."""
    ratio = jitter / tolerance if tolerance > 0.0 else float("inf")
    if ratio <= 1.0:
        return cycles
    return int(min(SETTLE_MAX_WINDOW * cycles, np.ceil(cycles * ratio**2)))


def settle_gains(jitter: float, tolerance: float, falling: bool) -> tuple[float, float]:
    """How the feedback runs after the plan's end while the contour jitters by ``jitter`` (px,
    cycle to cycle) against ``tolerance`` (px): the share of the way from the plan's gains to the
    settle gains, and a factor on the shape and perspective gains (1 and 1 under the tolerance).

    A loop cannot correct what it cannot resolve, and at the settle gains it feeds the jitter back
    as motion: on the printed cover's goal 0.98 m away (jitter 0.037 px, tolerance 0.023) it
    wandered 5 to 10 mm about the goal. While the error is still ``falling`` beyond what the
    jitter explains, the settle gains come in by ``tolerance / jitter`` (the sweep held 29 of 29 in
    5.8 s median, 6.0 at full gain). Once it no longer falls, what the gain still moves the camera by is
    the jitter fed back: a loop that takes a share ``k`` of the error a cycle scatters about the
    goal by ``jitter sqrt(k / (2 - k))``, so under the tolerance only at ``k`` of the order of
    ``(tolerance / jitter)^2``, and the whole feedback is scaled by that. At the plan's gains
    instead, the camera preset's goal 0.98 m away (jitter 0.11 px, tolerance 0.032) was moved
    1.5 mm a cycle about it and timed out; scaled, the sweep holds it 0.08 mm off in 21.4 s.
    Scaled while still falling, 20 of the printed sweep's 29 runs held 0.1 to 0.5 s later."""
    if tolerance <= 0.0 or jitter <= tolerance:
        return 1.0, 1.0
    ratio = tolerance / jitter
    return (ratio, 1.0) if falling else (1.0, ratio**2)


SETTLE_MAX_WINDOW = 8
"""The longest settle window, in windows of :attr:`Position.settle_cycles` (4 s at 10 Hz)."""


def settle_tolerance(goal: Contour, depth: float | None, tolerance_px: float, tolerance_mm: float | None) -> float:
    """The shape error (px) under which a positioning to ``goal`` may have arrived: ``tolerance_px``,
    or, if less, the error a distance error of ``tolerance_mm`` along the camera's axis makes at
    ``depth`` (m, the plane's estimate): the outline scales by ``1 + delta / d``, which moves its
    points by their radius times ``delta / d``, ``r delta / d`` in the RMS. A far goal's outline is
    small, and a millimetre moves it little: at 0.98 m the L's outline (27 px) moves by 0.028 px a
    millimetre, and under 0.1 px a textured cover's goal held 6.4 mm off."""
    if tolerance_mm is None or depth is None or depth <= 0.0:
        return tolerance_px
    X = goal.control_points - goal.centroid()
    radius = float(np.sqrt(np.mean(np.sum(X**2, axis=1))))
    return min(tolerance_px, radius * 1e-3 * tolerance_mm / depth)


SETTLE_MIN_CYCLES = 5
"""The fewest cycles a settle window holds, whatever the rate: the jitter comes from second
differences, which need cycles, and 3 (0.3 s at 10 Hz) doubled the sweep's median errors at
arrival. At 10 Hz the window is these 5 cycles
(0.5 s); at 30 Hz, :attr:`PositionSettings.settle_window`'s 0.3 s (9 cycles): 0.5 s there settled
0.4 s later in the median (5.7 against 5.3 s, 29 of 29 either way; 24 of 29 on the second set
either way), 5 cycles (0.17 s) 0.3 s sooner but 0.09 degrees off in the median, not 0.04."""

SETTLE_TREND_SIGMAS = 2.0
"""A window's fall counts (:func:`settle_verdict` judges it at its last cycle) when its slope is
beyond this many of its standard errors: a long window of a jittery contour resting 1.6
tolerances off the goal, its noise read as a fall, was taken for arrived in 16 percent of the
draws (under a tenth judged on its mean)."""

SETTLE_CAP = 3.0
"""However much of it the jitter explains, a window whose mean shape error is above this many
tolerances has not arrived."""

@dataclass(frozen=True, slots=True)
class Settle:
    """What a window of cycles says of the shape error (px): its ``mean``, the ``jitter`` the tracked
    contour's own cycle-to-cycle scatter accounts for, and the ``systematic`` part left (the offset
    from the goal the jitter does not explain); ``arrived`` is the verdict (:func:`settle_verdict`)."""

    mean: float
    jitter: float
    systematic: float
    arrived: bool
    tolerance: float
    """The tolerance (px) the window was judged against."""
    cycles: int
    """The window's length (cycles): :func:`settle_window`."""
    falling: bool = False
    """Whether the error falls over the window by more than its jitter explains
    (:data:`SETTLE_TREND_SIGMAS`)."""
    held: float | None = None
    """The window's mean contour's RMS distance from the goal (px), where it was judged by it
    (None elsewhere): the offset with the jitter averaged out, not subtracted."""
    turning: float | None = None
    """How far the camera has turned about the object over the window (degrees,
    :func:`turn_about_object`), where the plane's distance is estimated (None elsewhere)."""

    @property
    def offset(self) -> float:
        """The offset from the goal the verdict rests on (px): the smaller of the two readings."""
        return self.systematic if self.held is None else min(self.systematic, self.held)


def settle_verdict(errors: list[float], points: list[FloatArray], tolerance_px: float,
                   goal: FloatArray | None = None) -> Settle:
    """Whether a positioning has arrived, judged on the last window's shape errors ``errors`` (px, the
    RMS control-point distance to the goal, cycle by cycle) and the tracked control points ``points``
    ((N, 2) px each, the same cycles); given the ``goal``'s control points, by the window's mean
    contour as well (below: :meth:`Position._judge` gives them for a long window over which the
    camera stayed still along its axis).

    The RMS error of a contour that jitters about the goal by ``sigma`` per coordinate is
    ``sqrt(offset^2 + 2 sigma^2)``, not its offset: a textured edge, which jitters more than a
    clean one, sits above a fixed tolerance at the goal itself. ``sigma`` comes from the
    contour's cycle-to-cycle scatter: the second differences of each control point (a steady
    approach, linear over three cycles, drops out of them) have the variance ``6 sigma^2`` of white
    noise. The tracker's filter smooths its jitter over cycles, so this reads ``sigma`` low, and
    the offset high: on the side of waiting. Arrived means both of:

    - the systematic part ``sqrt(e^2 - 2 sigma^2)`` is under ``tolerance_px``, ``e^2`` where the
      error has come to: the window's mean square, or where it falls over the window by more
      than its jitter explains (:data:`SETTLE_TREND_SIGMAS`), its linear trend at the last cycle,
      but never less than the last cycle's own square;
    - the mean error is under :data:`SETTLE_CAP` tolerances, however jittery the contour.

    A pose whose contour sits still off the goal has a systematic part the jitter does not explain,
    so it is never taken for the goal. One still coming in is judged on where it has come to, not
    on the window's average of where it was: on the mean square, a contour reaching the tolerance
    was held 2 or 3 cycles after it got there. Judged on the trend, the sweep (10 Hz, 29 pairs)
    holds 29 in 5.0 / 7.6 s (5.3 / 9.6), at 0.11 degrees and 0.18 mm in the median (0.07 and 0.08;
    0.49 degrees and 0.55 mm at worst); the printed and cluttered scenes 29 in 4.9 and 4.8 s (29
    and 28 in 5.4 and 5.15 s); the faulty camera 24 (23); the second set 26 in 6.55 s (26 in
    6.9). Without the floor of the last cycle's square the trend ran below zero on a steep fall,
    and the second set had two runs held 1.5 mm and 1.0 degree off. Waiting as well until the
    error no longer fell (its trend
    over the window under 0.3 tolerances a second) made the sweep hold 0.5 s later in the median
    (5.8 against 5.3 s), the errors at arrival 0.024 degrees and 0.05 mm in the median against
    0.06 and 0.07, and no run more or fewer within 1 degree and 1 mm on any scene. That wait dates
    from a fixed tolerance of 0.1 px, under which a goal 0.88 m away, with the wait at 0.9
    tolerances a second, was taken for held 1.33 mm off; the tolerance is now at most what 1 mm of
    distance makes (:func:`settle_tolerance`), and that goal holds 0.38 mm off without the wait. A
    user who wants the pose closer sets ``[task] tolerance_mm`` lower.

    Where the contour jitters above the tolerance, the window is long (:func:`settle_window`) and
    its own mean tells the offset directly: the mean contour's RMS distance from the ``goal``, whose
    jitter falls as the square root of the window's length and only ever adds to it. A window
    whose mean contour lies within the tolerance has arrived too, if its mean error is under
    :data:`SETTLE_CAP` times the tolerance or the jitter, whichever is more. The subtraction above
    reads a jitter correlated from cycle to cycle low: on the camera preset's goal 0.98 m away
    (pair 22), 40 cycles 0.74 mm from the goal read 0.10 px of systematic error against a tolerance
    of 0.032, their mean contour 0.024 px from the goal, and the run timed out.
    """
    e = np.asarray(errors, dtype=float)
    n = len(e)
    if n < 3 or len(points) != n:
        raise ValueError(f"need at least 3 cycles of errors and as many contours, got {n} and {len(points)}")
    X = np.asarray(points, dtype=float)
    second = X[2:] - 2.0 * X[1:-1] + X[:-2]
    jitter2 = float(np.mean(np.sum(second**2, axis=2))) / 6.0  # 2 sigma^2: both coordinates of a point
    mean = float(np.mean(e))
    k = np.arange(n) - (n - 1) / 2.0
    square = float(np.mean(e**2))
    slope = float(np.sum(k * e**2) / np.sum(k * k))
    spread = float(np.sqrt(np.sum((e**2 - square - slope * k) ** 2) / max(n - 2, 1) / np.sum(k * k)))
    falling = slope < -SETTLE_TREND_SIGMAS * spread
    if falling:  # a fall the jitter does not explain: judged where it has come to
        square = min(square, max(square + slope * (n - 1) / 2.0, float(e[-1] ** 2)))
    systematic = float(np.sqrt(max(0.0, square - jitter2)))
    jitter = float(np.sqrt(jitter2))
    arrived = systematic < tolerance_px and mean < SETTLE_CAP * tolerance_px
    held = None
    if goal is not None:
        held = float(np.sqrt(np.mean(np.sum((X.mean(axis=0) - goal) ** 2, axis=1))))
        arrived = arrived or (held < tolerance_px and mean < SETTLE_CAP * max(tolerance_px, jitter))
    return Settle(mean, jitter, systematic, arrived, tolerance_px, n, falling, held)


class Track(_Servoing):
    """Hold a view of the object: the tracking task (a plan with one, static, target).

    Holds the view tracked when it starts, or ``contour`` (the goal, once a positioning is done: the
    ``holding`` phase), for ``duration`` s or until stopped.
    """

    def __init__(self, t0: float, controller: VisualController, contour: Contour | None = None,
                 duration: float | None = None, phase: Phase = Phase.TRACKING) -> None:
        super().__init__(t0, controller)
        self.phase = phase
        self.duration = duration
        controller.goal = controller.tracker.contour if contour is None else contour
        self.want = controller.hold(controller.goal)

    def step(self, sensed: Sensed) -> Step:
        assert sensed.track is not None and sensed.measured is not None
        out = self.controller.command(sensed.t - self.t0, sensed.track, sensed.measured, sensed.joints.position,
                                      self.want)
        self._record(out)
        done = self.duration is not None and sensed.t - self.t0 >= self.duration
        return Step(qdot=out.qdot, out=out, done=done, reason="held")


@dataclass
class TaskReport:
    """What a closed-loop task did, cycle by cycle."""

    converged: bool
    reason: str
    cycles: list[CycleOutput] = field(default_factory=list)
    plane: PlaneEstimate | None = None
