"""The per-cycle controller's plan points: how much a plan across the object's normal steers by perspective."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from daemon.activities import Position, PositionSettings, TaskError
from daemon.control.estimator import PlaneEstimate
from daemon.control.kinematics import ArmKinematics, default_urdf_path
from daemon.control.planner import make_plan
from daemon.controller import ControllerConfig, VisualController
from protocol.contour import Contour, fit_control_points
from protocol.frames import Intrinsics, inv_transform
from protocol.views import ViewSpec
from tests import perspective as ps
from tests.synthetic import arrow_polygon

T = 20.0


def controller_at_slant_25() -> VisualController:
    """A projective controller locked on its template, the plane estimated at slant 25, tilt 0."""
    default = ControllerConfig()
    config = replace(default, tracker=replace(default.tracker, projective=True))
    template = fit_control_points(arrow_polygon() + 128.0, 20)
    controller = VisualController(template, ArmKinematics(default_urdf_path()), np.eye(4), config)
    controller.lock_on(template, np.zeros(6), 0.0)
    controller.set_plane(PlaneEstimate.from_slant_tilt(25.0, 0.0, 0.6))
    return controller


def perspective_towards(controller: VisualController, slant_deg: float, tilt_deg: float) -> np.ndarray:
    """The perspective terms ``h`` (relative to the goal's) of a goal at that slant and tilt, to first
    order ``k`` times the difference of the gradients (:meth:`VisualController.crosses_normal`)."""
    k = controller.tracker.space.rms_radius / controller.config.servo.f_guess
    g = np.array([controller.estimator.estimate.p, controller.estimator.estimate.q])
    goal = PlaneEstimate.from_slant_tilt(slant_deg, tilt_deg, 0.6)
    return k * (g - np.array([goal.p, goal.q]))


def test_a_crossing_plan_hands_steering_back_to_the_affine_shape_along_the_plan() -> None:
    """Across the normal the plan starts at the crossing weight and ends at the usual one, falling
    as the plan's progress: held at the crossing weight on the goal's side, the servo chased the
    perspective terms' jitter (README, crossing the normal)."""
    controller = controller_at_slant_25()
    h = perspective_towards(controller, 35.0, 180.0)
    assert controller.begin_plan(h)
    plan = make_plan("decomposed", np.eye(2), T)
    servo = controller.config.servo
    weights = [controller.plan_step(plan, controller.template, h, t).perspective_weight for t in np.linspace(0, T, 21)]
    assert weights[0] == pytest.approx(servo.crossing_perspective_weight)
    assert weights[-1] == pytest.approx(servo.perspective_weight)
    assert np.all(np.diff(weights) <= 0.0)
    for t in (0.25 * T, 0.5 * T, 0.75 * T):
        beta, _ = plan.progress(t)
        w0, w1 = servo.crossing_perspective_weight, servo.perspective_weight
        expected = w0 + beta * (w1 - w0)
        assert controller.plan_step(plan, controller.template, h, t).perspective_weight == pytest.approx(expected)


def test_a_plan_on_the_same_side_keeps_the_usual_weight() -> None:
    controller = controller_at_slant_25()
    h = perspective_towards(controller, 35.0, 20.0)
    assert not controller.begin_plan(h)
    plan = make_plan("decomposed", np.eye(2), T)
    assert all(controller.plan_step(plan, controller.template, h, t).perspective_weight is None for t in (0.0, 10.0, T))


def plane_homography(view: ViewSpec, intr: Intrinsics) -> np.ndarray:
    """Full perspective: the homography from the target plane's ``(x, y)`` (m) to ``view``'s pixels."""
    cTo = inv_transform(view.oTc())
    K = np.array([[intr.f, 0.0, intr.cx], [0.0, intr.f, intr.cy], [0.0, 0.0, 1.0]])
    return K @ np.column_stack([cTo[:3, 0], cTo[:3, 1], cTo[:3, 3]])


def project_through(H: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``points`` (N, 2) mapped by the homography ``H``."""
    x = np.column_stack([points, np.ones(len(points))]) @ H.T
    return x[:, :2] / x[:, 2:]


def test_a_goal_across_the_normal_is_found_at_any_roll_of_the_camera_from_it() -> None:
    """The goal is across the object's normal when the camera's lean from the normal points the other
    way, read in the target's frame: ``tan(slant_goal) cos(tilt_goal - tilt_now) < 0``, "clearly" below
    minus half ``tan(slant_now)``. Views of a flat L projected in full perspective through the sim's
    pinhole (f = 309 px against the default guess of 500), the goal's as the template, the current
    one locked on through the homography between them, the plane known: every goal clearly across
    is found so, and none on the same side is, with the camera rolled up to 60 degrees from the goal
    (sweep pair 7 of the second set, rolled 53 degrees, had been read on the same side and run to
    the goal's mirror image)."""
    intr = Intrinsics.from_fov(256, 256, 45.0)
    default = ControllerConfig()
    config = replace(default, tracker=replace(default.tracker, projective=True))
    kinematics = ArmKinematics(default_urdf_path())
    ell = np.array([[0.0, 0.0], [0.12, 0.0], [0.12, 0.04], [0.04, 0.04], [0.04, 0.16], [0.0, 0.16]]) - [0.04, 0.06]
    rng = np.random.default_rng(1)
    clearly_across = same_side = 0
    for _ in range(120):
        tilt = rng.uniform(0.0, 360.0)
        now = ViewSpec(d=rng.uniform(0.4, 1.0), slant=rng.uniform(10, 50), tilt=tilt, roll=rng.uniform(-60, 60))
        goal = ViewSpec(d=rng.uniform(0.4, 1.0), slant=rng.uniform(10, 50), tilt=(tilt + rng.uniform(-180, 180)) % 360)
        lean = np.tan(np.radians(goal.slant)) * np.cos(np.radians(goal.tilt - now.tilt)) / np.tan(np.radians(now.slant))
        if -0.5 <= lean < 0.0:
            continue  # across, but not clearly: either reading is allowed
        template = fit_control_points(project_through(plane_homography(goal, intr), ell), 20)
        H = plane_homography(now, intr) @ np.linalg.inv(plane_homography(goal, intr))
        controller = VisualController(template, kinematics, np.eye(4), config)
        controller.lock_on(Contour(project_through(H, template.control_points)), np.zeros(6), 0.0)
        controller.set_plane(PlaneEstimate(*ps.plane_of(inv_transform(now.oTc()))))
        crosses = controller.crosses_normal(controller.tracker.perspective)
        assert crosses == (lean < -0.5), (now, goal, lean)
        clearly_across += lean < -0.5
        same_side += lean >= 0.0
    assert clearly_across > 25 and same_side > 40  # both kinds were drawn


def test_the_plan_points_settle_once_the_plan_has_ended() -> None:
    """The servo's settle gains take over from the plan's end, not before, linearly over the blend."""
    controller = controller_at_slant_25()
    plan = make_plan("decomposed", np.eye(2), T)
    h = np.zeros(2)
    blend = controller.config.servo.settle_blend
    weights = [controller.plan_step(plan, controller.template, h, t).settling
               for t in (0.0, 0.5 * T, 0.999 * T, T, T + 0.5 * blend, T + blend, T + 10.0)]
    assert weights == pytest.approx([0.0, 0.0, 0.0, 0.0, 0.5, 1.0, 1.0])


def test_a_goal_no_smooth_plan_reaches_is_a_task_error_not_a_bug() -> None:
    """A mirrored goal (det A_T < 0: a contour locked on the wrong way round) cannot be planned to:
    the positioning ends with the reason, as any step that cannot go on does, rather than raising
    the planner's ValueError into the daemon's cycle as an internal error."""
    controller = controller_at_slant_25()
    mirrored = Contour(controller.template.control_points * [-1.0, 1.0] + [512.0, 0.0])
    with pytest.raises(TaskError, match="cannot plan from the contour tracked to the goal: .*det A_T"):
        Position(0.0, controller, PositionSettings(), goal=mirrored)
