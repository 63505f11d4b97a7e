"""Exact pixel coverage: against areas known in closed form, and against an independent fine sampling."""

from __future__ import annotations

import numpy as np
import pytest

from sim.coverage import polygon_coverage
from tests.synthetic import coverage as sampled_coverage


def _rectangle(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def _overlap(a0: float, a1: float, b0: float, b1: float) -> float:
    return max(0.0, min(a1, b1) - max(a0, b0))


@pytest.mark.parametrize("box", [(2.3, 1.7, 7.6, 5.2), (2.0, 1.0, 7.0, 5.0), (-3.2, 4.4, 3.1, 12.9), (0.1, 0.2, 0.3, 0.4)])
def test_an_axis_aligned_rectangle_covers_each_pixel_by_its_overlap(box: tuple[float, float, float, float]) -> None:
    """Pixel (i, j) is the unit square centred on (j, i): its covered share is the product of the
    rectangle's overlaps with it along x and y, clipped at the image's border."""
    width, height = 12, 10
    x0, y0, x1, y1 = box
    want = np.array([[_overlap(x0, x1, j - 0.5, j + 0.5) * _overlap(y0, y1, i - 0.5, i + 0.5)
                      for j in range(width)] for i in range(height)])
    for poly in (_rectangle(*box), _rectangle(*box)[::-1]):  # either orientation
        np.testing.assert_allclose(polygon_coverage(poly, width, height), want, atol=1e-12)


def test_a_slanted_edge_covers_its_pixels_by_the_trapezoids_it_cuts() -> None:
    """A half-plane below the line y = 3.3 + 0.25 (x - 2), cut to a big triangle: a pixel wholly
    crossed by the line is covered by the line's height over its bottom at the pixel's centre."""
    poly = np.array([[-10.0, 3.3 + 0.25 * -12], [30.0, 3.3 + 0.25 * 28], [30.0, 40.0], [-10.0, 40.0]])
    cover = polygon_coverage(poly, 16, 16)
    for j in range(16):
        line = 3.3 + 0.25 * (j - 2)  # the line's height at the pixel's centre
        i = int(np.floor(line + 0.5))  # the pixel row holding it
        lo, hi = line - 0.125, line + 0.125  # where the line enters and leaves the pixel's column
        if np.floor(lo + 0.5) == np.floor(hi + 0.5) == i:  # crosses only this pixel of the column
            assert cover[i, j] == pytest.approx(i + 0.5 - line, abs=1e-12)
            assert cover[i - 1, j] == pytest.approx(0.0, abs=1e-12)
            assert cover[i + 1, j] == pytest.approx(1.0, abs=1e-12)


def test_random_polygons_match_a_fine_sampling_of_their_winding_number() -> None:
    """Star-shaped polygons, some reaching past the border: the winding number counted at 64 x 64
    sample centres a pixel (``tests.synthetic``) converges on the exact share, within a sixty-fourth."""
    rng = np.random.default_rng(3)
    for _ in range(12):
        n = int(rng.integers(3, 12))
        angles = np.sort(rng.uniform(0.0, 2.0 * np.pi, n))
        radii = rng.uniform(4.0, 20.0, n)
        centre = rng.uniform(-4.0, 36.0, 2)
        poly = centre + np.column_stack([radii * np.cos(angles), radii * np.sin(angles)])
        exact = polygon_coverage(poly, 32, 32)
        sampled = sampled_coverage(poly, size=32, supersample=64)
        assert np.abs(exact - sampled).max() < 1.0 / 64
        assert exact.min() >= 0.0 and exact.max() <= 1.0


def test_the_covered_area_is_the_polygons_area_when_it_lies_inside() -> None:
    t = np.linspace(0.0, 2.0 * np.pi, 40, endpoint=False)
    poly = np.column_stack([20.0 + 9.3 * np.cos(t), 17.0 + 6.1 * np.sin(t)])
    x, y = poly[:, 0], poly[:, 1]
    area = 0.5 * abs(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    assert polygon_coverage(poly, 40, 40).sum() == pytest.approx(area, rel=1e-12)


@pytest.mark.parametrize(("poly", "size", "message"), [
    (np.zeros((2, 2)), (4, 4), "3 or more"),
    (np.array([[0.0, 0.0], [1.0, np.nan], [2.0, 0.0]]), (4, 4), "finite"),
    (np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]]), (0, 4), "at least 1 x 1"),
])
def test_bad_input_is_refused(poly: np.ndarray, size: tuple[int, int], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        polygon_coverage(poly, *size)
