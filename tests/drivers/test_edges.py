"""The edge-search kernel on synthetic images whose boundary is known exactly."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.ndimage import map_coordinates
from scipy.special import erf

from drivers.edges import EdgeSearch, Polarity, bilinear, search_edges
from tests.synthetic import (
    DARK,
    LIGHT,
    affine_matrix,
    apply_affine,
    arrow_polygon,
    coverage,
    disc_polygon,
    polygon_area,
    polygon_centroid,
    render,
)

CENTRE = np.array([128.3, 127.6])
RADIUS = 40.3


def radial_probes(rng: np.random.Generator, n: int, spread: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points at ``RADIUS + delta`` from the disc centre with outward radial normals, and ``delta``."""
    theta = rng.uniform(0, 2 * np.pi, n)
    normals = np.column_stack([np.cos(theta), np.sin(theta)])
    delta = rng.uniform(-spread, spread, n)
    return CENTRE + (RADIUS + delta)[:, None] * normals, normals, delta


@pytest.mark.parametrize(
    "polygon",
    [disc_polygon(CENTRE, RADIUS), apply_affine(arrow_polygon(), affine_matrix(0.3, 1.1, 0.9, 0.1), (120.2, 130.7))],
)
def test_synthetic_coverage_is_exact(polygon: np.ndarray) -> None:
    """The helper's area sampling: area within 0.3 px^2 of the shoelace area (a mean boundary error
    under 0.002 px), centroid within 0.003 px."""
    cov = coverage(polygon).astype(float)
    ys, xs = np.mgrid[: cov.shape[0], : cov.shape[1]]
    area = cov.sum()
    assert abs(area - polygon_area(polygon)) < 0.3
    assert_allclose([(cov * xs).sum() / area, (cov * ys).sum() / area], polygon_centroid(polygon), atol=3e-3)


def test_bilinear_against_scipy_and_exact_on_a_plane() -> None:
    rng = np.random.default_rng(3)
    img = rng.uniform(0, 255, (40, 50))
    xy = rng.uniform([0, 0], [49, 39], (500, 2))
    assert_allclose(bilinear(img, xy), map_coordinates(img, [xy[:, 1], xy[:, 0]], order=1), atol=1e-9)
    ys, xs = np.mgrid[:40, :50]
    plane = 3.0 + 0.7 * xs - 1.3 * ys
    assert_allclose(bilinear(plane, xy), 3.0 + 0.7 * xy[:, 0] - 1.3 * xy[:, 1], atol=1e-9)
    outside = bilinear(img, np.array([[-0.01, 5.0], [49.01, 5.0], [5.0, -0.5], [5.0, 39.2]]))
    assert np.all(np.isnan(outside))


@pytest.mark.parametrize(("noise", "rms_bound", "max_bound"), [(0.0, 0.05, 0.12), (3.0, 0.12, 0.4)])
def test_disc_edge_sub_pixel(noise: float, rms_bound: float, max_bound: float) -> None:
    """A dark disc (r = 40.3 px, blur 1 px): edges found from up to 8 px off, within sub-pixel error.

    Measured: rms 0.033 px, max 0.081 px without noise; rms 0.090 px, max 0.29 px with noise of
    3 grey levels. The blur moves the gradient peak of a curved edge inwards by about
    sigma^2 / 2r = 0.012 px, inside these bounds.
    """
    rng = np.random.default_rng(0)
    img = render([(disc_polygon(CENTRE, RADIUS), DARK)], noise_sigma=noise, rng=rng)
    points, normals, delta = radial_probes(rng, 360, 8.0)
    e = search_edges(img, points, normals, EdgeSearch(search_range=10, polarity=Polarity.DARK_INSIDE))
    assert e.found.all()
    err = e.offsets + delta  # the edge is delta px back along the normal
    rms = float(np.sqrt(np.mean(err**2)))
    print(f"disc edge, noise {noise}: rms {rms:.4f} px, max {np.abs(err).max():.4f} px")
    assert rms < rms_bound
    assert np.abs(err).max() < max_bound


def test_polygon_edges_sub_pixel() -> None:
    """Probes on the straight sides of an affinely mapped arrow, 2 to 6 px off, away from corners,
    with noise of 3 grey levels: rms error under 0.1 px, max under 0.3 px (measured 0.083 and 0.20)."""
    rng = np.random.default_rng(1)
    poly = apply_affine(arrow_polygon(), affine_matrix(0.4, 1.2, 0.9, 0.15), (127.4, 128.9))
    img = render([(poly, DARK)], rng=rng)
    ends = np.roll(poly, -1, axis=0)
    side = ends - poly
    length = np.linalg.norm(side, axis=1)
    # The arrow is clockwise on screen: the outward normal is the side direction turned to (ty, -tx).
    outward = np.column_stack([side[:, 1], -side[:, 0]]) / length[:, None]
    points, normals, delta = [], [], []
    for i in range(len(poly)):
        margin = 12.0 / length[i]  # stay clear of the corners by more than the search range
        for u in np.linspace(margin, 1 - margin, 6) if margin < 0.5 else []:
            d = rng.uniform(2.0, 6.0) * rng.choice([-1, 1])
            points.append(poly[i] + u * side[i] + d * outward[i])
            normals.append(outward[i])
            delta.append(d)
    e = search_edges(img, np.array(points), np.array(normals), EdgeSearch(search_range=10))
    assert e.found.all()
    err = e.offsets + np.array(delta)
    print(f"polygon edges: rms {np.sqrt(np.mean(err**2)):.4f} px, max {np.abs(err).max():.4f} px, {len(err)} probes")
    assert np.sqrt(np.mean(err**2)) < 0.1
    assert np.abs(err).max() < 0.3


def test_strength_matches_blurred_step() -> None:
    """A straight step of 130 grey levels at x = 100.25, area-sampled and blurred by sigma = 1 px.

    The continuous profile is 130 (box * Gaussian) CDF; its central difference at the best integer
    offset is the expected strength. Confidence is strength / saturation, capped at 1.
    """
    poly = np.array([[100.25, -5.0], [300.0, -5.0], [300.0, 300.0], [100.25, 300.0]])
    img = render([(poly, LIGHT)], background=DARK, noise_sigma=0.0)

    def profile(x: np.ndarray) -> np.ndarray:
        # CDF of a unit box convolved with a unit Gaussian, by numerical integration over the box.
        u = np.linspace(-0.5, 0.5, 2001)
        return np.mean(0.5 * (1 + erf((x[:, None] - 100.25 - u) / np.sqrt(2.0))), axis=1)

    offsets = np.arange(-10, 11)
    x0 = 96.0
    deriv = 130.0 * (profile(x0 + offsets + 1.0) - profile(x0 + offsets - 1.0)) / 2.0
    params = EdgeSearch(search_range=10, saturation=60.0)
    e = search_edges(img, [[x0, 128.0]], [[1.0, 0.0]], params)
    assert e.found[0]
    assert e.strength[0] == pytest.approx(deriv.max(), rel=0.01)
    assert e.confidence[0] == pytest.approx(min(deriv.max() / 60.0, 1.0), rel=0.01)
    assert e.offsets[0] == pytest.approx(4.25, abs=0.05)


def test_polarity() -> None:
    """A dark band between x = 120 and 126 on a light ground: along +x from x = 123 the edge at 126 is
    a rise (dark inside), the one at 120 a fall."""
    band = np.array([[120.0, -5.0], [126.0, -5.0], [126.0, 300.0], [120.0, 300.0]])
    img = render([(band, DARK)], noise_sigma=0.0)
    probe = ([[123.0, 100.0]], [[1.0, 0.0]])
    rise = search_edges(img, *probe, EdgeSearch(polarity=Polarity.DARK_INSIDE))
    fall = search_edges(img, *probe, EdgeSearch(polarity=Polarity.LIGHT_INSIDE))
    assert rise.offsets[0] == pytest.approx(3.0, abs=0.05)
    assert fall.offsets[0] == pytest.approx(-3.0, abs=0.05)
    # A dark disc seen with the wrong polarity has no edge at all.
    disc = render([(disc_polygon(CENTRE, RADIUS), DARK)], noise_sigma=0.0)
    points, normals, _ = radial_probes(np.random.default_rng(2), 50, 5.0)
    wrong = search_edges(disc, points, normals, EdgeSearch(polarity=Polarity.LIGHT_INSIDE))
    assert not wrong.found.any()


def test_no_edge_on_flat_image_or_noise_below_threshold() -> None:
    rng = np.random.default_rng(4)
    points = rng.uniform(20, 236, (300, 2))
    theta = rng.uniform(0, 2 * np.pi, 300)
    normals = np.column_stack([np.cos(theta), np.sin(theta)])
    flat = np.full((256, 256), 128, dtype=np.uint8)
    e = search_edges(flat, points, normals)
    assert not e.found.any()
    assert np.all(np.isnan(e.offsets))
    assert np.all(e.confidence == 0) and np.all(e.strength == 0)
    # Noise of 2 grey levels: a central difference has sigma 1.4 grey/px; a threshold of 12 is 8.5 sigma.
    noise = np.clip(128 + rng.normal(0, 2.0, (256, 256)), 0, 255).astype(np.uint8)
    e = search_edges(noise, points, normals, EdgeSearch(threshold=12.0))
    assert not e.found.any()
    # The same search does find a real edge in that noise.
    img = render([(disc_polygon(CENTRE, RADIUS), DARK)], noise_sigma=2.0, rng=rng)
    p, n, _ = radial_probes(rng, 100, 5.0)
    assert search_edges(img, p, n, EdgeSearch(threshold=12.0)).found.all()


def test_normals_pointing_out_of_the_image() -> None:
    """Profiles that leave the image are searched where they are inside."""
    img = render([(disc_polygon((44.0, 128.0), 40.0), DARK)], noise_sigma=0.0)  # leftmost at x = 4
    # Outwards from x = 8 and x = 2: the profiles run off the image at x = 0; the edge at x = 4 is
    # 4 px ahead of the first point and 2 px behind the second.
    e = search_edges(img, [[8.0, 128.0], [2.0, 128.0]], [[-1.0, 0.0], [-1.0, 0.0]])
    assert e.found.all()
    assert_allclose(e.offsets, [4.0, -2.0], atol=0.05)


def test_profile_wholly_outside_the_image_has_no_edge() -> None:
    img = np.full((64, 64), 100.0)
    outside = search_edges(img, [[-30.0, 10.0], [100.0, 50.0]], [[-1.0, 0.0], [0.0, 1.0]])
    assert not outside.found.any()
    assert np.all(np.isnan(outside.offsets))


def test_found_edges_have_finite_offsets_at_the_border() -> None:
    img = np.full((64, 64), 50.0)
    img[:, 63:] = 200.0  # step between columns 62 and 63; the last central difference is at x = 62
    e = search_edges(img, [[55.0, 30.0]], [[1.0, 0.0]])
    assert not e.found[0] or np.isfinite(e.offsets[0])


def test_input_validation() -> None:
    img = np.zeros((32, 32))
    with pytest.raises(ValueError):
        search_edges(np.zeros((32, 32, 3)), [[1.0, 1.0]], [[1.0, 0.0]])
    with pytest.raises(ValueError):
        search_edges(img, [[1.0, 1.0], [2.0, 2.0]], [[1.0, 0.0]])
    with pytest.raises(ValueError):
        EdgeSearch(search_range=0)
    with pytest.raises(ValueError):
        EdgeSearch(threshold=0.0)


def _two_steps(first: float, second: float) -> np.ndarray:
    """Columns 0..29 at 50 grey levels, then a step of ``first`` at x = 29.5 and ``second`` at x = 33.5."""
    row = np.full(64, 50.0)
    row[30:] += first
    row[34:] += second
    return np.tile(row, (64, 1))


def test_the_nearest_strong_maximum_wins_over_a_stronger_one_further_out() -> None:
    """A sample at x = 31 looking along +x sees both steps: the one 1.5 px behind it (70 grey levels)
    is nearer than the stronger one 2.5 px ahead (80), and at least half as strong, so it wins. Near a
    corner such a pair is the sample's own side and the adjacent one, and taking the strongest made
    the sample flip between them with the noise."""
    point, normal = np.array([[31.0, 32.0]]), np.array([[1.0, 0.0]])
    edges = search_edges(_two_steps(70.0, 80.0), point, normal, EdgeSearch(search_range=6))
    assert edges.found[0] and edges.offsets[0] == pytest.approx(-1.5, abs=1e-9)
    assert edges.strength[0] == pytest.approx(35.0)


def test_a_nearer_maximum_under_half_the_strongest_does_not_win() -> None:
    point, normal = np.array([[31.0, 32.0]]), np.array([[1.0, 0.0]])
    weak = search_edges(_two_steps(30.0, 80.0), point, normal, EdgeSearch(search_range=6))
    assert weak.found[0] and weak.offsets[0] == pytest.approx(2.5, abs=1e-9)  # 15 < 40 / 2: the strongest
    # the nearer one above half the strongest but below the threshold: the strongest, above it, is taken
    below = search_edges(_two_steps(12.0, 20.0), point, normal, EdgeSearch(search_range=6, threshold=8.0))
    assert below.found[0] and below.offsets[0] == pytest.approx(2.5, abs=1e-9)
