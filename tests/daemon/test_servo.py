"""The servo law against a pure-kinematics closed loop: a planar object seen in full perspective.

Ground truth is the simulated world: the object's control points are projected with the pinhole model
from the true camera pose, and the commanded twist moves the camera exactly (matrix exponential of the
body twist) for each 0.1 s cycle. The law only sees the projected contours and an estimate of (p, q, d).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import expm

from daemon.control.planner import affine_in_the_large, make_plan
from daemon.control.servo import PerspectiveTarget, ServoConfig, ServoLaw, servo_matrix
from daemon.vision.affine import fit_affine, invariants_of
from protocol.contour import Contour
from protocol.frames import (
    Intrinsics,
    inv_transform,
    plane_from_normal,
    project,
    rot_x,
    rot_y,
    rot_z,
    skew,
    transform,
)

INTR = Intrinsics.from_fov(640, 480, 50.0)  # f = 515 px
DT = 0.1  # s, the control cycle


def _object_points() -> np.ndarray:
    """12 control points of an irregular planar outline about 0.25 m x 0.2 m, in the object frame (z = 0)."""
    s = np.linspace(0.0, 2.0 * np.pi, 12, endpoint=False)
    r = 0.09 + 0.02 * np.cos(3.0 * s) + 0.01 * np.sin(s)
    P = np.column_stack([1.3 * r * np.cos(s), r * np.sin(s), np.zeros_like(s)])
    P[:, :2] -= P[:, :2].mean(axis=0)
    return P


OBJECT_o = _object_points()


def camera_pose(slant_deg: float, azimuth_deg: float, distance: float, roll_deg: float) -> np.ndarray:
    """``oTc`` of a camera looking at the object's origin from ``distance`` (m), its axis at ``slant_deg``
    from the object normal, ``azimuth_deg`` about the normal, rolled by ``roll_deg`` about its axis."""
    oRc = rot_z(np.radians(azimuth_deg)) @ rot_y(np.radians(slant_deg)) @ rot_x(np.pi) @ rot_z(np.radians(roll_deg))
    return transform(oRc, -distance * oRc[:, 2])


def view(oTc: np.ndarray) -> Contour:
    """The contour seen from ``oTc``: full perspective projection of the object's control points."""
    cTo = inv_transform(oTc)
    return Contour(project(OBJECT_o @ cTo[:3, :3].T + cTo[:3, 3], INTR))


def true_plane(oTc: np.ndarray) -> tuple[float, float, float]:
    """``(p, q, d)`` of the object plane in the camera frame."""
    cTo = inv_transform(oTc)
    return plane_from_normal(cTo[:3, :3] @ np.array([0.0, 0.0, 1.0]), cTo[:3, 3])


def move(oTc: np.ndarray, V: np.ndarray, W: np.ndarray, dt: float) -> np.ndarray:
    """Apply the body twist ``(V, W)`` (camera frame) exactly for ``dt`` seconds."""
    xi = np.zeros((4, 4))
    xi[:3, :3] = skew(W)
    xi[:3, 3] = V
    return oTc @ expm(dt * xi)


def pose_errors(oTc: np.ndarray, oTg: np.ndarray) -> dict[str, float]:
    """Viewing-direction angle (deg), distance to the object (mm), roll about the axis (deg), position (mm)."""
    axis = np.clip(oTc[:3, 2] @ oTg[:3, 2], -1.0, 1.0)
    gRc = oTg[:3, :3].T @ oTc[:3, :3]
    return {
        "view_deg": float(np.degrees(np.arccos(axis))),
        "distance_mm": 1e3 * abs(np.linalg.norm(oTc[:3, 3]) - np.linalg.norm(oTg[:3, 3])),
        "roll_deg": float(np.degrees(np.arctan2(gRc[1, 0], gRc[0, 0]))),
        "position_mm": 1e3 * float(np.linalg.norm(oTc[:3, 3] - oTg[:3, 3])),
    }


@dataclass
class Run:
    errors: dict[str, float]
    centroid_error_px: np.ndarray  # per cycle
    min_scale: float


def position(
    start: tuple[float, ...],
    goal: tuple[float, ...],
    plan_name: str,
    factors: tuple[float, float, float] = (1.0, 1.0, 1.0),
    config: ServoConfig | None = None,
    T: float = 10.0,
    total: float = 25.0,
) -> Run:
    """Plan from the start view to the goal view and servo for ``total`` seconds; ``factors`` scale the
    true ``(p, q, d)`` handed to the law."""
    oTc = camera_pose(*start)
    oTg = camera_pose(*goal)
    initial, template = view(oTc), view(oTg)
    plan = make_plan(plan_name, affine_in_the_large(initial, template), T)
    law = ServoLaw(config or ServoConfig(servo_gain=1.0, centroid_gain=5.0, f_guess=400.0))
    target = template.centroid()
    errors, scales = [], []
    for k in range(int(round(total / DT))):
        t = k * DT
        current = view(oTc)
        p, q, d = true_plane(oTc)
        estimate = (p * factors[0], q * factors[1], d * factors[2])
        out = law.command(current, plan.contour(initial, t, template), plan.M(t), estimate, target)
        errors.append(np.linalg.norm(current.centroid() - target))
        scales.append(out.scale)
        oTc = move(oTc, out.V, out.W, DT)
    return Run(pose_errors(oTc, oTg), np.array(errors), min(scales))


# Start and goal views (slant deg, azimuth deg, distance m, roll deg). The second turns the image by
# -75 degrees and makes the paper law saturate the speed; all stay away from a fronto-parallel view.
PAIRS = {
    "approach-turn": ((30.0, 0.0, 0.6, 0.0), (25.0, 50.0, 0.45, 20.0)),
    "approach-big-roll": ((40.0, 200.0, 0.8, -15.0), (20.0, 150.0, 0.55, 10.0)),
    "retreat-steeper": ((35.0, 90.0, 0.5, 5.0), (45.0, 120.0, 0.7, -25.0)),
}
ESTIMATES = {"exact": (1.0, 1.0, 1.0), "all+40%": (1.4, 1.4, 1.4), "all-40%": (0.6, 0.6, 0.6), "mixed": (1.4, 0.6, 0.6)}


@pytest.mark.parametrize("estimate", sorted(ESTIMATES))
@pytest.mark.parametrize("plan_name", ["paper", "decomposed"])
@pytest.mark.parametrize("pair", sorted(PAIRS))
def test_positioning_reaches_the_goal_pose(pair: str, plan_name: str, estimate: str) -> None:
    start, goal = PAIRS[pair]
    run = position(start, goal, plan_name, ESTIMATES[estimate])
    e = run.errors
    assert e["view_deg"] < 1.0 and abs(e["roll_deg"]) < 1.0, e
    assert e["distance_mm"] < 1.0 and e["position_mm"] < 1.0, e
    if estimate == "exact":
        # Fixation: within the initial offset of the two views' centroids (<= 2.6 px here) at the start,
        # and within half a pixel once the centroid feedback has acted (1 s).
        assert run.centroid_error_px.max() <= run.centroid_error_px[0] + 0.1
        assert run.centroid_error_px[10:].max() < 0.5
    else:
        # With a depth 40 % off, (5) mis-sizes the fixation rotations; the feedback bounds the drift.
        assert run.centroid_error_px.max() < 10.0


def test_centroid_feedback_is_what_holds_fixation_with_a_wrong_depth() -> None:
    start, goal = PAIRS["retreat-steeper"]
    off = ServoConfig(servo_gain=1.0, centroid_gain=0.0)
    without = position(start, goal, "decomposed", ESTIMATES["all-40%"], config=off)
    with_feedback = position(start, goal, "decomposed", ESTIMATES["all-40%"])
    assert without.centroid_error_px.max() > 50.0  # pixels: fixation lost
    assert without.errors["position_mm"] > 5.0  # and the camera ends elsewhere
    assert with_feedback.centroid_error_px.max() < 5.0
    assert with_feedback.errors["position_mm"] < 1.0


def test_servo_matrix_is_gain_times_the_map_minus_identity() -> None:
    current = view(camera_pose(30.0, 10.0, 0.6, 0.0))
    B = np.array([[1.02, -0.03], [0.04, 0.97]])
    planned = current.transformed(B, t=(5.0, -3.0))  # the centroid offset is not the shape servo's business
    assert_allclose(servo_matrix(current, planned, 0.8), 0.8 * (B - np.eye(2)), atol=1e-12)


def test_servo_matrix_alone_pulls_the_contour_onto_the_plan() -> None:
    """Integral feedback in the image: flowing the contour with M_servo for 0.1 s steps converges."""
    planned = view(camera_pose(30.0, 10.0, 0.6, 0.0))
    current = planned.transformed(np.array([[1.2, 0.1], [-0.15, 0.9]]))
    for _ in range(150):  # 15 s at gain 1/s: the shape error shrinks by about 0.9 per cycle
        current = current.transformed(expm(DT * servo_matrix(current, planned, 1.0)))
    assert_allclose(current.control_points, planned.control_points, atol=1e-3)  # pixels


@pytest.mark.parametrize("offset", [(20.0, 0.0), (0.0, 20.0), (-12.0, 9.0)])
def test_centroid_feedback_moves_the_centroid_towards_the_target(offset: tuple[float, float]) -> None:
    """Signs of ``dWy = k e_x / f`` and ``dWx = -k e_y / f`` checked in perspective, not against geometry.py."""
    oTc = camera_pose(30.0, 40.0, 0.6, 10.0)
    k = 2.0
    law = ServoLaw(ServoConfig(centroid_gain=k, f_guess=INTR.f))
    current = view(oTc)
    target = current.centroid() - np.asarray(offset)  # error e = centroid - target = offset
    out = law.command(current, current, np.zeros((2, 2)), true_plane(oTc), target)
    assert_allclose(out.V, 0.0, atol=1e-12)
    h = 1e-3
    rate = (view(move(oTc, out.V, out.W, h)).centroid() - current.centroid()) / h
    assert_allclose(rate, -k * np.asarray(offset), rtol=0.03, atol=0.3)  # px/s; first order about the axis
    # Closed loop at 10 Hz: the error decays by about (1 - k dt) per cycle.
    for _ in range(20):
        current = view(oTc)
        out = law.command(current, current, np.zeros((2, 2)), true_plane(oTc), target)
        oTc = move(oTc, out.V, out.W, DT)
    residual = np.linalg.norm(view(oTc).centroid() - target)
    assert residual < 0.02 * np.linalg.norm(offset)  # (0.8)^20 = 1.2 %


def test_commanded_twist_produces_the_commanded_invariants() -> None:
    """The whole chain, servo law plus inversion of (6) to (8), measured on the perspective image."""
    oTc = camera_pose(35.0, 60.0, 0.6, 0.0)
    current = view(oTc)
    planned = current.transformed(np.array([[1.01, 0.02], [-0.01, 0.99]]))
    M_plan = np.array([[0.05, -0.08], [0.06, 0.02]])  # 1/s
    law = ServoLaw(ServoConfig(servo_gain=1.0, slant_damping=0.0, max_linear_speed=10.0, max_angular_speed=10.0))
    out = law.command(current, planned, M_plan, true_plane(oTc), current.centroid())
    assert out.scale == 1.0
    assert_allclose(out.invariants_total, out.invariants_planned + out.invariants_servo, atol=1e-15)
    h = 1e-3
    after = view(move(oTc, out.V, out.W, h))
    fit = fit_affine(current.control_points, after.control_points)
    measured = invariants_of((fit.A - np.eye(2)) / h)
    # Perspective on a 0.25 m object at 0.6 m departs from the affine model by a few percent.
    assert_allclose(measured, out.invariants_total, atol=0.05 * np.abs(out.invariants_total).max())
    assert np.linalg.norm(fit.dst_centroid - fit.src_centroid) / h < 1.0  # px/s: fixation holds


def test_saturation_scales_the_whole_twist_by_one_factor() -> None:
    oTc = camera_pose(35.0, 60.0, 0.6, 0.0)
    current = view(oTc)
    big = np.array([[0.5, -2.0], [1.5, 0.8]])  # 1/s, far beyond the limits
    free = ServoLaw(ServoConfig(max_linear_speed=1e6, max_angular_speed=1e6))
    capped = ServoLaw(ServoConfig(max_linear_speed=0.05, max_angular_speed=0.2))
    target = current.centroid() + (8.0, -4.0)
    a = free.command(current, current, big, true_plane(oTc), target)
    b = capped.command(current, current, big, true_plane(oTc), target)
    assert a.scale == 1.0 and 0.0 < b.scale < 1.0
    assert np.linalg.norm(b.V) <= 0.05 + 1e-12 and np.linalg.norm(b.W) <= 0.2 + 1e-12
    assert max(np.linalg.norm(b.V) / 0.05, np.linalg.norm(b.W) / 0.2) == pytest.approx(1.0)
    assert_allclose(np.concatenate([b.V, b.W]), b.scale * np.concatenate([a.V, a.W]), rtol=1e-12)


def test_perspective_feedback_runs_at_its_own_gain() -> None:
    """With the contour on its plan and the plane fronto-parallel, where (8) asks for nothing, only the
    perspective error steers: the lateral speed follows ``perspective_gain``, not ``servo_gain``, and
    points the way that shrinks the error (``dh/dt = -(rho / f) (Vx, Vy) / d`` at ``p = q = 0``)."""
    current = view(camera_pose(0.0, 0.0, 0.6, 0.0))
    error = np.array([0.004, -0.002])
    target = PerspectiveTarget(h=error, h_planned=np.zeros(2), dh_planned=np.zeros(2), rho_px=40.0)

    def lateral(**gains: float) -> np.ndarray:
        law = ServoLaw(ServoConfig(slant_damping=0.0, max_linear_speed=10.0, **gains))
        return law.command(current, current, np.zeros((2, 2)), (0.0, 0.0, 0.6), current.centroid(), target).V[:2]

    base = lateral(perspective_gain=0.5)
    assert_allclose(lateral(perspective_gain=1.0), 2.0 * base, rtol=1e-12)
    assert_allclose(lateral(perspective_gain=0.5, servo_gain=3.0), base, rtol=1e-12)
    k = 40.0 / ServoConfig().f_guess
    dh_dt = -k * base / 0.6
    assert_allclose(dh_dt, -0.5 * error, rtol=1e-12)  # the error decays at the perspective gain


def test_settling_takes_the_settle_gains() -> None:
    """Once the plan has ended the shape, centroid and perspective feedback run at the settle gains:
    the twist is that of a law whose plan gains are the settle gains."""
    oTc = camera_pose(35.0, 60.0, 0.6, 0.0)
    current = view(oTc)
    planned = current.transformed(np.array([[1.01, 0.02], [-0.01, 0.99]]))
    target = PerspectiveTarget(h=np.array([0.004, -0.002]), h_planned=np.zeros(2), dh_planned=np.zeros(2),
                               rho_px=40.0)
    limits = dict(max_linear_speed=10.0, max_angular_speed=10.0)
    scheduled = ServoLaw(ServoConfig(settle_gain=6.0, settle_centroid_gain=8.0, settle_perspective_gain=4.0, **limits))
    plain = ServoLaw(ServoConfig(servo_gain=6.0, centroid_gain=8.0, perspective_gain=4.0, **limits))
    centroid = current.centroid() + (3.0, -2.0)
    args = (current, planned, np.zeros((2, 2)), true_plane(oTc), centroid, target)
    settling, following = scheduled.command(*args, settling=1.0), scheduled.command(*args)
    reference = plain.command(*args)
    assert_allclose(np.r_[settling.V, settling.W], np.r_[reference.V, reference.W], rtol=1e-12)
    assert_allclose(following.invariants_servo, settling.invariants_servo * 2.0 / 6.0, rtol=1e-12)
    # half-way through the blend: each gain half-way between the plan's and the settle one
    halfway = scheduled.command(*args, settling=0.5)
    between = ServoLaw(ServoConfig(servo_gain=4.0, centroid_gain=7.0, perspective_gain=2.5, **limits)).command(*args)
    assert_allclose(np.r_[halfway.V, halfway.W], np.r_[between.V, between.W], rtol=1e-12)


def test_config_and_inputs_are_checked() -> None:
    with pytest.raises(ValueError, match="servo_gain"):
        ServoConfig(servo_gain=-1.0)
    with pytest.raises(ValueError, match="f_guess"):
        ServoConfig(f_guess=0.0)
    with pytest.raises(ValueError, match="perspective_gain"):
        ServoConfig(perspective_gain=-0.5)
    current = view(camera_pose(30.0, 0.0, 0.6, 0.0))
    with pytest.raises(ValueError, match="same number"):
        servo_matrix(current, Contour(current.control_points[:-1]), 1.0)
