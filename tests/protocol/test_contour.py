"""The closed quadratic B-spline against an independent Cox-de Boor evaluation and exact geometry."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from numpy.testing import assert_allclose

from protocol.contour import Contour, basis_matrix, fit_control_points, signed_area
from tests.synthetic import arrow_polygon, blob_polygon, segment_distance


def cox_de_boor(x: np.ndarray, j: int, degree: int) -> np.ndarray:
    """Cardinal B-spline ``B_{j,degree}`` on the integer knots, by the Cox-de Boor recursion."""
    if degree == 0:
        return ((x >= j) & (x < j + 1)).astype(float)
    return (x - j) / degree * cox_de_boor(x, j, degree - 1) + (j + degree + 1 - x) / degree * cox_de_boor(
        x, j + 1, degree - 1
    )


def curve(Q: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Closed curve at parameters ``s`` by Cox-de Boor: control point ``m`` weighs ``B_{0,2}(s - m + 2)``,
    the curve being periodic with period ``N`` (the numbering of protocol.contour)."""
    N = len(Q)
    s = np.mod(np.asarray(s, dtype=float), N)
    out = np.zeros((len(s), 2))
    for m in range(N):
        w = sum(cox_de_boor(s - m + 2 + p * N, 0, 2) for p in (-1, 0, 1))
        out += w[:, None] * Q[m]
    return out


def params(N: int, K: int) -> np.ndarray:
    return np.arange(K) * (N / K)


@pytest.fixture
def arrow() -> Contour:
    """A non-convex contour of 20 control points fitted to the arrow polygon, about (128, 128)."""
    return fit_control_points(arrow_polygon() + 128.0, 20)


@pytest.mark.parametrize(("N", "K"), [(4, 4), (7, 50), (16, 64), (20, 333)])
def test_basis_rows_sum_to_one_and_match_cox_de_boor(N: int, K: int) -> None:
    U = basis_matrix(N, K)
    assert U.shape == (K, N)
    assert_allclose(U.sum(axis=1), 1.0, atol=1e-14)
    # Independent: each column is the Cox-de Boor basis of that control point (curve of a unit vector).
    s = params(N, K)
    for m in range(N):
        e = np.zeros((N, 2))
        e[m, 0] = 1.0
        assert_allclose(U[:, m], curve(e, s)[:, 0], atol=1e-14)


def test_points_match_cox_de_boor(arrow: Contour) -> None:
    K = 97
    assert_allclose(arrow.points(K), curve(arrow.control_points, params(arrow.n, K)), atol=1e-12)


def test_curve_is_c1_at_knots(arrow: Contour) -> None:
    """A quadratic B-spline is C1: one-sided difference quotients agree at every knot."""
    s = np.arange(arrow.n, dtype=float)
    h = 1e-6
    Q = arrow.control_points
    left = (curve(Q, s) - curve(Q, s - h)) / h
    right = (curve(Q, s + h) - curve(Q, s)) / h
    assert_allclose(left, right, atol=1e-3 * np.abs(left).max())


@pytest.mark.parametrize("backwards", [False, True])
def test_normals_unit_perpendicular_and_outward(arrow: Contour, backwards: bool) -> None:
    c = arrow.reversed() if backwards else arrow
    K = 200
    smp = c.sample(K)
    assert_allclose(np.linalg.norm(smp.normals, axis=1), 1.0, atol=1e-12)
    # Perpendicular to the finite-difference tangent of the independent evaluation (the curvature
    # jumps at knots, so there the central difference is only good to O(h)).
    s = params(c.n, K)
    h = 1e-5
    tangent = (curve(c.control_points, s + h) - curve(c.control_points, s - h)) / (2 * h)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    assert_allclose(np.sum(tangent * smp.normals, axis=1), 0.0, atol=1e-5)
    # Outward: 0.3 px along the normal is outside the curve, 0.3 px against it inside.
    outline = c.points(4000).astype(np.float32).reshape(-1, 1, 2)
    outside = [cv2.pointPolygonTest(outline, (float(x), float(y)), True) for x, y in smp.points + 0.3 * smp.normals]
    inside = [cv2.pointPolygonTest(outline, (float(x), float(y)), True) for x, y in smp.points - 0.3 * smp.normals]
    assert max(outside) < 0
    assert min(inside) > 0


def test_signed_area_is_positive_clockwise_on_screen() -> None:
    # (0,0) -> (1,0) -> (1,1) -> (0,1) runs right, down, left: clockwise with y pointing down.
    square = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    assert signed_area(square) == pytest.approx(100.0)
    assert signed_area(square[::-1]) == pytest.approx(-100.0)
    assert abs(signed_area(arrow_polygon())) == pytest.approx(cv2.contourArea(arrow_polygon().astype(np.float32)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_affine_map_of_control_points_maps_samples(arrow: Contour, seed: int) -> None:
    rng = np.random.default_rng(seed)
    A = np.eye(2) + 0.4 * rng.standard_normal((2, 2))
    t = rng.normal(0, 20, 2)
    about = rng.normal(128, 10, 2)
    K = 120
    mapped = arrow.transformed(A, t, about)
    before = arrow.sample(K)
    after = mapped.sample(K)
    assert_allclose(after.points, (before.points - about) @ A.T + about + t, atol=1e-9)
    # Normals are covectors: they map by A^-T, and stay outward whatever the sign of det A.
    expected = before.normals @ np.linalg.inv(A)
    expected /= np.linalg.norm(expected, axis=1, keepdims=True)
    assert_allclose(after.normals, expected, atol=1e-9)


def test_mirror_keeps_normals_outward(arrow: Contour) -> None:
    mirrored = arrow.transformed(np.diag([-1.0, 1.0]))
    assert mirrored.orientation() == -arrow.orientation()
    smp = mirrored.sample(100)
    outline = mirrored.points(4000).astype(np.float32).reshape(-1, 1, 2)
    probes = smp.points + 0.3 * smp.normals
    assert all(cv2.pointPolygonTest(outline, (float(x), float(y)), False) < 0 for x, y in probes)


def test_centroid_is_mean_and_parameter_average(arrow: Contour) -> None:
    Q = arrow.control_points
    assert_allclose(arrow.centroid(), [np.mean(Q[:, 0]), np.mean(Q[:, 1])], atol=1e-12)
    # Each basis function integrates to 1 over the period, so the control-point mean is the curve's
    # average over its parameter; with K a multiple of N, uniform samples average it exactly.
    assert_allclose(arrow.points(7 * arrow.n).mean(axis=0), arrow.centroid(), atol=1e-10)
    dense = curve(Q, np.linspace(0, arrow.n, 200001)[:-1])
    assert_allclose(dense.mean(axis=0), arrow.centroid(), atol=1e-6)
    # Renumbering does not move it; an affine map moves it like a point.
    assert_allclose(arrow.shifted(5).centroid(), arrow.centroid(), atol=1e-12)
    assert_allclose(arrow.reversed().centroid(), arrow.centroid(), atol=1e-12)
    A = np.array([[1.2, 0.3], [-0.1, 0.8]])
    about = np.array([10.0, -4.0])
    assert_allclose(arrow.transformed(A, (3, 4), about).centroid(), A @ (arrow.centroid() - about) + about + (3, 4))


def test_reversed_and_shifted_are_the_same_curve(arrow: Contour) -> None:
    dense = arrow.points(8000)
    assert segment_distance(arrow.reversed().points(300), dense).max() < 1e-3
    K = 4 * arrow.n
    assert_allclose(arrow.shifted(3).points(K), np.roll(arrow.points(K), -12, axis=0), atol=1e-12)


def test_fit_control_points_to_circle() -> None:
    """16 control points hold a 50 px circle to within 0.05 px (the measured error is 0.02 px)."""
    th = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    circle = np.column_stack([100 + 50 * np.cos(th), 90 + 50 * np.sin(th)])
    c = fit_control_points(circle, 16)
    r = np.linalg.norm(c.points(1000) - [100, 90], axis=1)
    assert np.abs(r - 50).max() < 0.05
    assert c.orientation() == 1  # the circle runs clockwise on screen, and so does the fit
    assert fit_control_points(circle[::-1], 16).orientation() == -1


def test_fit_control_points_reproduces_a_smooth_spline() -> None:
    """Refitting a smooth spline's own dense outline gives back the curve within 0.05 px (measured
    0.026 px for 20 points on the 40 px blob). Parameters by arc length are the limit: on the arrow's
    tight corners the same refit is off by 1.6 px."""
    smooth = fit_control_points(blob_polygon() + 128.0, 20)
    refit = fit_control_points(smooth.points(2000), smooth.n)
    assert segment_distance(refit.points(500), smooth.points(8000)).max() < 0.05


@pytest.mark.parametrize(
    "points",
    [np.zeros((3, 2)), np.ones((5, 3)), [[0.0, 0.0], [1.0, 0.0], [np.nan, 1.0], [0.0, 1.0]]],
)
def test_contour_rejects_bad_control_points(points: object) -> None:
    with pytest.raises(ValueError):
        Contour(points)


def test_degenerate_inputs_raise() -> None:
    with pytest.raises(ValueError):
        basis_matrix(3, 10)
    with pytest.raises(ValueError):
        basis_matrix(5, 0)
    with pytest.raises(ValueError):
        fit_control_points(np.zeros((10, 2)), 8)
    with pytest.raises(ValueError):
        Contour(np.zeros((6, 2))).sample(12)
