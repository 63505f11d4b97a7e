"""Homologous numbering of two contours: shifts, reversal, mirrors and symmetric shapes."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from daemon.vision import match_contours, ranked_matches, rotation_angle
from protocol.contour import Contour, fit_control_points
from tests.synthetic import affine_matrix, arrow_polygon


@pytest.fixture
def arrow() -> Contour:
    return fit_control_points(arrow_polygon() + 128.0, 16)


def rotation(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


@pytest.mark.parametrize(("shift", "backwards"), [(0, False), (5, False), (11, True), (0, True), (15, True)])
def test_recovers_shift_direction_and_affine(arrow: Contour, shift: int, backwards: bool) -> None:
    A = affine_matrix(1.9, 1.2, 0.8, 0.2)
    image = arrow.transformed(A, (7.0, -3.0))
    # Renumber the image: start `shift` places later, maybe run the other way.
    renumbered = image.shifted(shift).reversed() if backwards else image.shifted(shift)
    match = match_contours(arrow, renumbered)
    assert match.reversed == backwards
    assert_allclose(match.aligned(renumbered).control_points, image.control_points, atol=1e-9)
    assert_allclose(match.fit.A, A, atol=1e-9)
    assert match.fit.rms < 1e-9


def test_noise_does_not_change_the_answer(arrow: Contour) -> None:
    rng = np.random.default_rng(0)
    A = affine_matrix(-0.7, 0.9, 1.1, -0.1)
    image = arrow.transformed(A, (2.0, 5.0))
    noisy = Contour(image.control_points + rng.normal(0, 0.5, image.control_points.shape)).shifted(9)
    match = match_contours(arrow, noisy)
    assert (match.shift, match.reversed) == (-9 % 16, False)  # undoes the renumbering
    assert_allclose(match.fit.A, A, atol=0.03)


def test_mirror_image_is_never_matched_as_a_mirror(arrow: Contour) -> None:
    """The exact mirror fits with det A < 0; that candidate is refused and the best left keeps det > 0."""
    mirror = np.diag([-1.0, 1.0]) @ rotation(20.0)
    image = arrow.transformed(mirror)
    for m in ranked_matches(arrow, image):
        assert np.linalg.det(m.fit.A) > 0
    match = match_contours(arrow, image)
    assert np.linalg.det(match.fit.A) > 0
    assert match.fit.rms > 1.0  # no orientation-preserving map explains a mirror image


def square_contour(n_per_side: int = 4) -> Contour:
    """A square with 4-fold symmetry: control points evenly spaced round it, N = 4 n_per_side."""
    u = np.arange(n_per_side) / n_per_side
    side = 60.0
    top = np.column_stack([-30 + side * u, np.full(n_per_side, -30.0)])
    pts = np.vstack([top @ rotation(90.0 * k).T for k in range(4)])
    return Contour(pts + 128.0)


@pytest.mark.parametrize(("deg", "expected"), [(100.0, 10.0), (-130.0, -40.0), (44.0, 44.0), (-44.0, -44.0)])
def test_symmetric_shape_takes_the_smallest_rotation(deg: float, expected: float) -> None:
    square = square_contour()
    image = square.transformed(rotation(deg)).shifted(3)
    match = match_contours(square, image)
    assert np.degrees(rotation_angle(match.fit.A)) == pytest.approx(expected, abs=1e-6)
    assert match.fit.rms < 1e-9


def test_rotation_angle_of_polar_decomposition() -> None:
    """Against scipy's polar decomposition A = R S."""
    from scipy.linalg import polar

    rng = np.random.default_rng(5)
    for _ in range(20):
        A = np.eye(2) + 0.6 * rng.standard_normal((2, 2))
        if np.linalg.det(A) <= 0:
            continue
        R, _ = polar(A)
        assert rotation_angle(A) == pytest.approx(np.arctan2(R[1, 0], R[0, 0]), abs=1e-12)


def test_different_sizes_are_refused(arrow: Contour) -> None:
    with pytest.raises(ValueError):
        match_contours(arrow, fit_control_points(arrow_polygon(), 12))
