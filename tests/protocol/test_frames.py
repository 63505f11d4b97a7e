"""The conventions of protocol/frames.py against independent constructions."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from protocol.frames import (
    Intrinsics,
    inv_transform,
    plane_from_normal,
    plane_normal,
    project,
    rot_x,
    rot_y,
    rot_z,
    skew,
    slant_deg,
    transform,
    twist_to_frame,
)

INTR = Intrinsics(f=500.0, cx=320.0, cy=240.0, width=640, height=480)
RNG_SEED = 20240611


def random_pose(rng: np.random.Generator) -> np.ndarray:
    return transform(Rotation.random(random_state=rng).as_matrix(), rng.normal(size=3))


def test_project_right_and_down_of_axis_lands_right_and_down_of_principal_point() -> None:
    x_right, y_right = project([0.1, 0.0, 1.0], INTR)
    x_down, y_down = project([0.0, 0.1, 1.0], INTR)
    assert x_right > INTR.cx and y_right == pytest.approx(INTR.cy)
    assert y_down > INTR.cy and x_down == pytest.approx(INTR.cx)
    # a worked example: 0.1 m right, 0.05 m up, 2 m ahead -> 500 * 0.05 = 25 px right, 12.5 px up
    assert_allclose(project([0.1, -0.05, 2.0], INTR), [345.0, 227.5], rtol=0, atol=1e-12)


def test_project_keeps_leading_shape_and_rejects_points_behind() -> None:
    P = np.ones((2, 5, 3))
    assert project(P, INTR).shape == (2, 5, 2)
    with pytest.raises(ValueError):
        project([0.0, 0.0, -1.0], INTR)


def test_plane_from_normal_matches_plane_through_explicit_points() -> None:
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(20):
        pts = rng.normal(size=(3, 3)) * 0.3 + [0.0, 0.0, 1.0]
        n = np.cross(pts[1] - pts[0], pts[2] - pts[0])
        for sign in (1.0, -1.0):
            p, q, d = plane_from_normal(sign * n, pts[rng.integers(3)])
            # every defining point satisfies Z = pX + qY + d
            assert_allclose(pts[:, 2], p * pts[:, 0] + q * pts[:, 1] + d, rtol=0, atol=1e-9)
        # d is where the optical axis meets the plane: solve t * (0, 0, 1) on the plane directly
        t_axis = float(n @ pts[0]) / n[2]
        assert_allclose(d, t_axis, rtol=1e-12)


def test_plane_normal_points_towards_the_camera_and_is_normal_to_the_plane() -> None:
    rng = np.random.default_rng(RNG_SEED + 1)
    for _ in range(20):
        p, q = rng.uniform(-2.0, 2.0, size=2)
        d = rng.uniform(0.2, 3.0)
        n = plane_normal(p, q)
        assert_allclose(np.linalg.norm(n), 1.0, rtol=1e-12)
        P0 = np.array([0.0, 0.0, d])
        P1 = np.array([1.0, 0.0, p + d])
        P2 = np.array([0.0, 1.0, q + d])
        assert_allclose([n @ (P1 - P0), n @ (P2 - P0)], [0.0, 0.0], atol=1e-12)
        # camera origin is on the normal's side: (origin - point on plane) . n > 0
        assert n @ (np.zeros(3) - P0) > 0


def test_slant_is_the_angle_between_normal_and_optical_axis() -> None:
    for p, q in [(0.0, 0.0), (1.0, 0.0), (0.3, -0.4), (-2.0, 1.5)]:
        angle = np.degrees(np.arccos(plane_normal(p, q) @ np.array([0.0, 0.0, -1.0])))
        assert_allclose(slant_deg(p, q), angle, atol=1e-9)


def test_rotations_are_right_handed() -> None:
    e = np.eye(3)
    quarter = np.pi / 2
    assert_allclose(rot_z(quarter) @ e[0], e[1], atol=1e-15)
    assert_allclose(rot_x(quarter) @ e[1], e[2], atol=1e-15)
    assert_allclose(rot_y(quarter) @ e[2], e[0], atol=1e-15)
    for axis, rot in enumerate((rot_x, rot_y, rot_z)):
        for angle in (-2.0, 0.3, 1.1):
            R = rot(angle)
            assert_allclose(R, Rotation.from_rotvec(angle * e[axis]).as_matrix(), atol=1e-14)
            assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
            assert_allclose(np.linalg.det(R), 1.0, atol=1e-14)


def test_skew_is_the_cross_product() -> None:
    rng = np.random.default_rng(RNG_SEED + 2)
    w, v = rng.normal(size=(2, 3))
    assert_allclose(skew(w) @ v, np.cross(w, v), atol=1e-15)


def test_inv_transform_matches_general_inverse() -> None:
    rng = np.random.default_rng(RNG_SEED + 3)
    for _ in range(10):
        aTb = random_pose(rng)
        assert_allclose(inv_transform(aTb), np.linalg.inv(aTb), atol=1e-12)
        P_b = np.r_[rng.normal(size=3), 1.0]
        assert_allclose(inv_transform(aTb) @ (aTb @ P_b), P_b, atol=1e-12)


def test_twist_to_frame_matches_finite_differences_of_a_moving_frame() -> None:
    """Frame ``b`` moves by a body twist; the velocity of a point fixed to ``b`` seen in ``a``."""
    rng = np.random.default_rng(RNG_SEED + 4)
    h = 1e-6
    for _ in range(10):
        aTb0 = random_pose(rng)
        V_b, W_b = rng.normal(size=(2, 3))
        xi = np.zeros((4, 4))
        xi[:3, :3] = skew(W_b)
        xi[:3, 3] = V_b

        def aTb(t: float, aTb0: np.ndarray = aTb0, xi: np.ndarray = xi) -> np.ndarray:
            return aTb0 @ expm(t * xi)

        r_a = rng.normal(size=3)
        Q_a = aTb0[:3, 3] - r_a  # the point, rigidly attached to b
        Q_b = inv_transform(aTb0) @ np.r_[Q_a, 1.0]
        Q_dot = ((aTb(h) @ Q_b) - (aTb(-h) @ Q_b))[:3] / (2 * h)
        R_dot = (aTb(h)[:3, :3] - aTb(-h)[:3, :3]) / (2 * h)
        Wx_a = R_dot @ aTb0[:3, :3].T
        V_a, W_a = twist_to_frame(aTb0[:3, :3], V_b, W_b, r_a)
        assert_allclose(V_a, Q_dot, atol=1e-8)
        assert_allclose(W_a, [Wx_a[2, 1], Wx_a[0, 2], Wx_a[1, 0]], atol=1e-8)


def test_static_point_moves_as_minus_v_minus_w_cross_p_in_the_camera_frame() -> None:
    """The twist convention of the docstring, against an actually moving camera pose."""
    rng = np.random.default_rng(RNG_SEED + 5)
    wTc0 = random_pose(rng)
    V, W = rng.normal(size=(2, 3))
    xi = np.zeros((4, 4))
    xi[:3, :3] = skew(W)
    xi[:3, 3] = V
    P_w = np.r_[rng.normal(size=3), 1.0]
    h = 1e-6

    def P_c(t: float) -> np.ndarray:
        return (inv_transform(wTc0 @ expm(t * xi)) @ P_w)[:3]

    assert_allclose((P_c(h) - P_c(-h)) / (2 * h), -V - np.cross(W, P_c(0.0)), atol=1e-8)


def test_intrinsics_from_fov_puts_the_fov_edges_on_the_image_edges() -> None:
    intr = Intrinsics.from_fov(640, 480, 60.0)
    half = np.radians(30.0)
    top = project([0.0, -np.tan(half), 1.0], intr)
    bottom = project([0.0, np.tan(half), 1.0], intr)
    assert_allclose(top, [320.0, 0.0], atol=1e-9)
    assert_allclose(bottom, [320.0, 480.0], atol=1e-9)
    # square pixels: the same f horizontally, so the right edge is at X/Z = (w/2)/f = tan(30deg) * 640/480
    right = project([np.tan(half) * 640 / 480, 0.0, 1.0], intr)
    assert_allclose(right, [640.0, 240.0], atol=1e-9)
    assert_allclose(intr.centre, [320.0, 240.0])
