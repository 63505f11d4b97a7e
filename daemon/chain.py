"""The chaining of the paper's steps: a command queues activities, each started as the one before ends.

``position goal`` from a fresh start is *initialize* (find the template's shape in the view),
*calibrate* (the plane by fixating translations, (12): along the camera's diagonal before a
positioning, the three axes otherwise), *position* (plan and servo),
then *holding*. Each step is built when it starts, from what the steps before it left (the locked
contour, the plane estimate), never when it is queued. What a finished step leaves is applied here
too: a taught template saved and locked on, a contour found locked on, a calibrated plane handed to
the controller, a converged positioning held.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from daemon import phases
from daemon.activities import (
    AXIS_LEGS,
    DIAGONAL_LEG,
    Activity,
    Calibrate,
    CalibrateHandEye,
    Initialize,
    MoveJoints,
    Position,
    PositionSettings,
    Step,
    TaskError,
    Teach,
    Track,
)
from daemon.control.goals import affine_goal, template_for_view
from daemon.control.hand_eye import HandEyeMeasurement, corrected_hand_eye
from daemon.controller import VisualController
from daemon.errors import Refused
from daemon.settings import controller_config, quick_calibration_speed
from daemon.templates import Template
from daemon.vision.silhouette import Box, half_turn_symmetric
from drivers.base import JointState
from protocol.contour import Contour
from protocol.messages import Phase
from protocol.views import ViewSpec

if TYPE_CHECKING:
    from daemon.service import Service

StepFactory = Callable[[], Activity]

HALF_TURN_NOTE = ("its outline looks the same turned by half a turn, so this view cannot be told from its half "
                  "turn about the camera's axis")
"""Said of a centrally symmetric template when it is taught and whenever a goal is reached with it."""


@dataclass
class Chain:
    """The steps a command queued that have not started yet, and what they work towards."""

    goal: str
    todo: list[StepFactory] = field(default_factory=list)


def _described(activity: Activity) -> str:
    note = activity.describe()
    return f": {note}" if note else ""


class Sequencer:
    """The activity the loop steps, the chain it belongs to, and what each finished step leaves.

    It owns the service's controller: a new one for each template locked on (keeping the plane
    estimate when the camera has not moved), none while no contour was ever found.
    """

    def __init__(self, service: Service) -> None:
        self.service = service
        self.activity: Activity | None = None
        self.chain: Chain | None = None
        self.controller: VisualController | None = None
        self.template_name: str | None = None
        self._teaching: str | None = None
        self._init_template: tuple[str | None, Template] | None = None
        self.symmetric = False
        """Whether the controller's template looks the same turned by half a turn (:data:`HALF_TURN_NOTE`)."""

    @property
    def goal(self) -> str | None:
        """What the running chain works towards (``template 'goal'``, a view SPEC), if any."""
        return self.chain.goal if self.chain is not None else None

    # -- starting and ending -------------------------------------------------------------------

    def queue(self, goal: str, steps: list[StepFactory]) -> None:
        """Start the first step now (its transition checked first) and keep the rest for later.

        Raises :class:`Refused`, changing nothing, if the first step cannot start."""
        try:
            first = steps[0]()
        except TaskError as err:
            raise Refused(str(err)) from None
        phases.check(self.service.phase, first.phase)
        self.chain = Chain(goal=goal, todo=steps[1:])
        self._start(first, f"{first.phase.value} towards {goal}" + _described(first))

    def teach(self, name: str, box: Box | None = None) -> None:
        """Teach the current view (the object in ``box``, if given) as template ``name`` (saved, and
        locked on, once taught)."""
        config = self.service.config
        by_print = config.vision.edges != "gradient" and not self.service.grabber.capabilities.onboard_edge_search
        self.queue(f"template {name!r}", [lambda: Teach(self.service.clock.now(), config.vision.control_points,
                                                        controller_config(config).tracker, self.service.executor,
                                                        box=box, by_print=by_print)])
        self._teaching = name

    def clear(self, unlock: bool) -> None:
        """Forget the activity and the chain (a loss, a fault, an emergency stop; the caller says
        why), and with ``unlock`` the tracked contour too."""
        self.activity, self.chain, self._teaching = None, None, None
        if unlock and self.controller is not None:
            self.controller.unlock()

    def end(self, phase: Phase, message: str, kind: str = "transition") -> None:
        """End the chain and go to ``phase``, saying ``message``."""
        self.clear(unlock=False)
        self.service.transition(phase, message, kind)

    def _start(self, activity: Activity, message: str) -> None:
        self.service.transition(activity.phase, message)
        self.activity = activity
        self.service.forget_last_output()

    async def finish(self, activity: Activity, step: Step) -> None:
        """What follows a finished activity: its result applied, then the chain's next step, or idle."""
        if isinstance(activity, Teach):
            self._taught(step.result)
        elif isinstance(activity, Initialize):
            contour, joints = step.result
            self._locked_on(contour, joints)
        elif isinstance(activity, CalibrateHandEye):
            self._mount_measured(step.result)
        elif isinstance(activity, Calibrate) and self.service.calibrated is not None:
            assert self.controller is not None
            self.controller.set_plane(self.service.calibrated(step.result))
        elif isinstance(activity, Position):
            if not step.converged:
                await self.service.stop_arm()
                self.end(Phase.IDLE, f"positioning did not converge: {step.reason}", kind="fault")
                return
            assert self.controller is not None
            error = activity.settled_px if activity.settled_px is not None else float("nan")
            cycles = activity.settle.cycles if activity.settle is not None else activity.settle_cycles
            self.service.transition(Phase.HOLDING, f"{self.goal or 'the goal'} reached: shape error {error:.3f} px "
                                    f"(beyond its jitter, over the last {cycles} cycles)"
                                    + ("; " + HALF_TURN_NOTE if self.symmetric else ""))
            self.activity = Track(self.service.clock.now(), self.controller, self.controller.goal, phase=Phase.HOLDING)
            return
        chain = self.chain
        if chain is not None and chain.todo:
            try:
                nxt = chain.todo.pop(0)()
            except TaskError as err:
                await self.service.stop_arm()
                self.end(Phase.IDLE, f"cannot go on towards {chain.goal}: {err}", kind="fault")
                return
            self._start(nxt, f"{step.reason}; now {nxt.phase.value}" + _described(nxt))
            return
        self.end(Phase.IDLE, step.reason)

    # -- the steps -----------------------------------------------------------------------------

    def init_step(self, name: str | None, template: Template | None, box: Box | None = None) -> StepFactory:
        """Find ``template``'s shape in the view (homologous control points), or the silhouette as it
        is; in ``box``, if given."""
        def make() -> Activity:
            self._init_template = (name, template) if template is not None else None
            config = self.service.config
            n = template.contour.n if template is not None else config.vision.control_points
            projective = controller_config(config).tracker.projective
            return Initialize(self.service.clock.now(), self.service.executor, template, n, projective, box)
        return make

    def calibrate_step(self) -> Activity:
        """The paper's calibration, its legs at ``calibration_speed``: where the plane estimate is
        the goal itself (a view SPEC predicted from it) or all a task has (``calibrate``, ``track``)."""
        task = self.service.config.task
        return Calibrate(self.service.clock.now(), self.locked_controller(), self.service.executor, task.d_guess,
                         task.calibration_speed)

    def hand_eye_step(self) -> Activity:
        """The hand-eye check: pure turns of the camera, its mount's rotation from what they show."""
        caps = self.service.grabber.capabilities
        return CalibrateHandEye(self.service.clock.now(), self.locked_controller(), self.service.executor,
                                self.service.config.task.d_guess, (caps.width, caps.height))

    def quick_calibrate_step(self) -> Activity:
        """The calibration before positioning to a taught template: one fixating translation back
        along the camera's diagonal (:data:`~daemon.activities.DIAGONAL_LEG`), 4.5 cm at
        :func:`~daemon.settings.quick_calibration_speed`, the positioning planning from where it
        ends; the paper's three axes follow only when that leg does not tell the plane (a divergence
        that implies no depth, a fit pinned at a bound): the loop's integral feedback reaches the
        template with the estimate 40 percent off, and the plane is estimated on line during the
        approach."""
        task = self.service.config.task
        return Calibrate(self.service.clock.now(), self.locked_controller(), self.service.executor, task.d_guess,
                         quick_calibration_speed(self.service.config), legs=DIAGONAL_LEG, fallback=AXIS_LEGS)

    def position_step(self, settings: PositionSettings) -> StepFactory:
        return lambda: Position(self.service.clock.now(), self.locked_controller(), settings)

    def position_to_view_step(self, view: ViewSpec, settings: PositionSettings) -> StepFactory:
        """Position to the contour ``view`` would show, predicted from the plane estimate."""
        def make() -> Activity:
            ctl = self.locked_controller()
            if ctl.estimator is None:
                raise TaskError("no plane estimate to predict the view from; calibrate first")
            caps = self.service.grabber.capabilities
            try:
                predicted = template_for_view(ctl.tracker.contour, ctl.estimator.estimate, view, ctl.config.servo.f_guess,
                                              np.array([caps.width / 2.0, caps.height / 2.0]))
            except ValueError as err:  # the view cannot be seen from the plane estimated
                raise TaskError(str(err)) from None
            goal = affine_goal(ctl.tracker.contour, predicted)
            if not np.all((goal.control_points > 0) & (goal.control_points < [caps.width, caps.height])):
                raise TaskError(f"the object would leave the image at {view}")
            return Position(self.service.clock.now(), ctl, settings, goal=goal)
        return make

    def track_step(self) -> Activity:
        return Track(self.service.clock.now(), self.locked_controller())

    def move_step(self, q: NDArray[np.float64]) -> StepFactory:
        """A joint-space move without vision: the view changes, so the contour and the plane are dropped."""
        speed = self.service.config.task.move_speed_fraction

        def make() -> Activity:
            if self.controller is not None:
                self.controller.unlock()
                self.controller.estimator = None
            return MoveJoints(self.service.clock.now(), self.service.arm, q, speed_fraction=speed)
        return make

    # -- the controller --------------------------------------------------------------------------

    def locked_controller(self) -> VisualController:
        if self.controller is None or not self.controller.locked:
            raise TaskError("no contour is tracked")
        return self.controller

    @property
    def locked(self) -> bool:
        return self.controller is not None and self.controller.locked

    @property
    def has_plane(self) -> bool:
        return self.controller is not None and self.controller.estimator is not None

    def _mount_measured(self, measured: HandEyeMeasurement) -> None:
        """Believe the mount the hand-eye check measured, and say how to keep it."""
        s = self.service
        fTc = corrected_hand_eye(s.hand_eye, measured.rotation)
        s.set_hand_eye(fTc)
        axis = ", ".join(f"{v:.2f}" for v in measured.axis)
        rows = ", ".join("[" + ", ".join(f"{v:.6g}" for v in row) + "]" for row in fTc)
        s.emit("info", f"the camera mount was {measured.angle_deg:.2f} deg off about ({axis}) (the turns agree within "
                       f"{measured.spread_deg:.2f} deg; focal length about {measured.focal_px:.0f} px, "
                       f"lens k1 about {measured.k1:.2f}); "
                       f"believed until restart: to keep it, [model] hand_eye = [{rows}]")

    def _taught(self, template: Template) -> None:
        assert self._teaching is not None
        name, contour = self._teaching, template.contour
        self.service.store.save(name, template, self.service.config.robot_id)
        joints = self.service.joints
        assert joints is not None
        self._replace_controller(name, template)
        assert self.controller is not None
        self.controller.lock_on(contour, joints.position, joints.timestamp)
        print_note = (f"; its print ({len(template.appearance.points)} keypoints) finds it again in clutter"
                      if template.appearance is not None else "")
        self.service.emit("info", f"template {name!r} taught ({contour.n} control points) and saved{print_note}"
                          + ("; " + HALF_TURN_NOTE if self.symmetric else ""))

    def _locked_on(self, contour: Contour, joints: JointState) -> None:
        """Lock on to the template initialized on (or to the contour itself, if none was given)."""
        name, template = self._init_template or (None, Template(contour))
        self._replace_controller(name, template)
        assert self.controller is not None
        self.controller.lock_on(contour, joints.position, joints.timestamp)

    def _replace_controller(self, name: str | None, template: Template) -> None:
        """A new controller for ``template``, keeping the plane estimate: finding or teaching a
        contour does not move the camera. A symmetric outline's half turns are told apart only by
        its print, if it has one."""
        plane = self.controller.estimator.estimate if self.has_plane else None  # type: ignore[union-attr]
        s = self.service
        self.controller = VisualController(template.contour, s.kinematics, s.hand_eye, controller_config(s.config),
                                           template.appearance, template.profiles)
        self.template_name = name
        self.symmetric = half_turn_symmetric(template.contour) and template.appearance is None
        if plane is not None:
            self.controller.set_plane(plane)
