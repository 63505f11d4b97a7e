"""A polygonal outline's spline keeps its corners: checked against the true polygon, computed apart."""

from __future__ import annotations

import warnings

import cv2
import numpy as np
import pytest

from daemon.vision import init_contour, register_template
from daemon.vision.corners import CORNER_PX, _merged, corners_of, polygon_contour
from protocol.contour import Contour, fit_control_points
from daemon.vision.silhouette import silhouettes
from tests.synthetic import DARK, arrow_polygon, blob_polygon, disc_polygon, render, segment_distance

L_SHAPE = np.array([[0.0, 0.0], [60.0, 0.0], [60.0, 25.0], [25.0, 25.0], [25.0, 70.0], [0.0, 70.0]])
"""An L about 60 x 70 px, clockwise on screen (y down)."""


def dense(polygon: np.ndarray, n: int = 2000) -> np.ndarray:
    closed = np.vstack([polygon, polygon[:1]])
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    s = np.arange(n) * cum[-1] / n + 0.37  # no sample on a corner
    return np.column_stack([np.interp(s, cum, closed[:, 0]), np.interp(s, cum, closed[:, 1])])


@pytest.mark.parametrize("n_control", [12, 20, 40])
def test_the_corners_of_a_polygon_are_found_where_its_sides_meet(n_control: int) -> None:
    L = L_SHAPE + [98.0, 93.0]
    V = corners_of(dense(L), n_control)
    assert V is not None and len(V) == 6
    nearest = np.min(np.linalg.norm(V[:, None, :] - L[None, :, :], axis=2), axis=1)
    assert nearest.max() < 1e-6
    curve = polygon_contour(V, n_control).points(4000)
    assert segment_distance(curve, L).max() < CORNER_PX / 2
    smooth = fit_control_points(dense(L), n_control).points(4000)
    print(f"{n_control} control points: mean distance from the L, smooth {segment_distance(smooth, L).mean():.3f} px, "
          f"with corners {segment_distance(curve, L).mean():.5f} px")
    assert segment_distance(smooth, L).mean() > 0.1


@pytest.mark.parametrize("shape", ["disc 20", "disc 40", "disc 80", "blob", "arrow"])
def test_an_outline_with_curved_or_bent_sides_keeps_the_smooth_spline(shape: str) -> None:
    """Discs of 20 to 80 px radius and the lumpy blob, rendered: no polygon; nor the arrow, whose
    ninth vertex bends a side by 2 degrees."""
    polygon = {"disc 20": disc_polygon((128.0, 128.0), 20.0), "disc 40": disc_polygon((128.0, 128.0), 40.0),
               "disc 80": disc_polygon((128.0, 128.0), 80.0), "blob": blob_polygon() + 128.0,
               "arrow": arrow_polygon() + 128.0}[shape]
    outline = silhouettes(render([(polygon, DARK)], rng=np.random.default_rng(1)))[0]
    assert corners_of(outline, 40) is None


def test_a_polygon_with_more_corners_than_the_control_points_allow_keeps_the_smooth_spline() -> None:
    assert corners_of(dense(L_SHAPE + 100.0), 12) is not None
    assert corners_of(dense(L_SHAPE + 100.0), 11) is None  # 6 corners need 12


def test_the_spline_of_a_polygon_stays_on_it_under_a_homography() -> None:
    """The tracker's projective shape space maps control points by a homography: the curve of the
    mapped control points is the mapped polygon (cv2 maps the true vertices)."""
    L = L_SHAPE + [98.0, 93.0]
    H = np.array([[0.9, 0.2, 20.0], [-0.1, 1.1, 5.0], [8e-4, -5e-4, 1.0]])
    Q = polygon_contour(corners_of(dense(L), 20), 20).control_points
    curve = Contour(cv2.perspectiveTransform(Q[None], H)[0]).points(4000)
    assert segment_distance(curve, cv2.perspectiveTransform(L[None], H)[0]).max() < CORNER_PX


def test_the_silhouette_of_a_rendered_polygon_is_taken_with_its_corners() -> None:
    """An L rendered with exact pixel coverage: its contour from the image (the teach step's
    :func:`init_contour`) lies on the true L far closer than the smooth spline can."""
    L = L_SHAPE * 1.3 + [88.0, 80.0]
    image = render([(L, DARK)], rng=np.random.default_rng(3))
    contour = init_contour(image, 20)
    error = segment_distance(contour.points(2000), L)
    smooth = segment_distance(fit_control_points(dense(L), 20).points(2000), L)
    print(f"from the image: {error.mean():.3f} px mean, {error.max():.3f} worst; the smooth spline of the true L "
          f"{smooth.mean():.3f} px mean")
    assert error.mean() < 0.05 and error.max() < 0.2  # the smooth spline from the image: 0.18 and 1.1
    assert smooth.mean() > 5 * error.mean()


def test_a_template_with_corners_is_registered_on_another_view_with_them() -> None:
    """Taught with its corners on one view, the L is found on a view under a homography (its
    control points matched to the silhouette's spread evenly along both curves): the contour lies
    on the true L of that view, corners and all."""
    L = L_SHAPE * 1.3 + [88.0, 80.0]
    template = init_contour(render([(L, DARK)], rng=np.random.default_rng(3)), 20)
    H = np.array([[0.9, 0.25, 10.0], [-0.15, 1.0, 30.0], [6e-4, -4e-4, 1.0]])
    seen = cv2.perspectiveTransform(L[None], H)[0]
    placed = register_template(template, render([(seen, DARK)], rng=np.random.default_rng(4)), projective=True)
    error = segment_distance(placed.points(2000), seen)
    print(f"registered: {error.mean():.3f} px mean, {error.max():.3f} worst")
    assert error.mean() < 0.1 and error.max() < 0.4


def test_vertices_that_coincide_are_merged_without_dividing_by_zero() -> None:
    """A corner put where its neighbours' lines meet can land on the next vertex (seen on the outline
    of a textured view): three coincident vertices once divided 0 by 0."""
    square = np.array([[0.0, 0.0], [40.0, 0.0], [40.0, 0.0], [40.0, 0.0], [40.0, 40.0], [0.0, 40.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        merged = _merged(square.copy())
    assert np.array_equal(merged, square[[0, 1, 4, 5]])
