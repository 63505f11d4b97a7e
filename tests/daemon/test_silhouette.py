"""Automatic initialization and template registration on synthetic views with a known affine map."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose

from daemon.vision import find_silhouette, fit_affine, init_contour, register_template, rotation_angle
from daemon.vision import silhouette as silhouette_module
from daemon.vision.tracker import ShapeSpace
from protocol.contour import Contour, fit_control_points, signed_area
from tests.synthetic import (
    DARK,
    LIGHT,
    affine_matrix,
    apply_affine,
    arrow_polygon,
    blob_polygon,
    disc_polygon,
    render,
    segment_distance,
)

SHAPES = {"blob": blob_polygon(), "arrow": arrow_polygon()}
VIEW_1 = (affine_matrix(0.2, 1.0, 1.05, 0.05), np.array([126.0, 131.0]))
VIEWS_2 = [
    (affine_matrix(0.9, 1.2, 0.85, 0.15), np.array([120.0, 135.0])),
    (affine_matrix(-1.2, 0.8, 0.95, -0.2), np.array([135.0, 122.0])),
    (affine_matrix(-2.8, 0.75, 0.8, 0.25), np.array([130.0, 125.0])),
]


def view(shape: np.ndarray, A: np.ndarray, t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return render([(apply_affine(shape, A, t), DARK)], rng=rng)


def rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


@pytest.mark.parametrize(("name", "bound"), [("blob", 0.15), ("arrow", 0.35)])
def test_init_contour_locks_onto_the_outline(name: str, bound: float) -> None:
    """Distance of the initialized curve to the true outline, 20 control points, noise 3 grey levels.

    Measured: 0.066 px rms (blob), 0.22 px (arrow, whose corners a 20-point spline rounds); Otsu's
    pixel outline alone is 0.49 px off.
    """
    shape = SHAPES[name]
    A, t = VIEW_1
    image = view(shape, A, t, np.random.default_rng(5))
    truth = apply_affine(shape, A, t)
    contour = init_contour(image, 20)
    assert contour.orientation() == 1
    got = rms(segment_distance(contour.points(400), truth))
    raw = rms(segment_distance(find_silhouette(image), truth))
    print(f"init {name}: {got:.3f} px rms from the outline (pixel outline {raw:.3f} px)")
    assert got < bound
    assert got < raw


def test_silhouette_picks_the_blob_at_the_centre_of_either_polarity() -> None:
    rng = np.random.default_rng(1)
    centre_blob = blob_polygon(30.0) + 128.0
    other = disc_polygon((40.0, 40.0), 25.0)
    for background, grey in ((LIGHT, DARK), (DARK, LIGHT)):
        image = render([(centre_blob, grey), (other, grey)], background=background, rng=rng)
        outline = find_silhouette(image)
        assert segment_distance(outline, centre_blob).max() < 1.5
        # Seen from near the other object, that one is picked.
        outline = find_silhouette(image, centre=(45.0, 45.0))
        assert segment_distance(outline, other).max() < 1.5


def test_silhouette_off_centre_takes_the_nearest() -> None:
    disc = disc_polygon((190.0, 70.0), 20.0)
    far = disc_polygon((40.0, 220.0), 20.0)
    image = render([(disc, DARK), (far, DARK)], rng=np.random.default_rng(2))
    assert segment_distance(find_silhouette(image), disc).max() < 1.5


def test_no_silhouette_raises() -> None:
    rng = np.random.default_rng(3)
    with pytest.raises(ValueError):
        find_silhouette(np.full((64, 64), 120, dtype=np.uint8))
    with pytest.raises(ValueError):
        find_silhouette(render([], rng=rng))


@pytest.mark.parametrize("name", ["blob", "arrow"])
@pytest.mark.parametrize("second", range(len(VIEWS_2)))
def test_register_template_recovers_the_affine_between_views(name: str, second: int) -> None:
    """The template is initialized on view 1; registered on view 2, it is an exact affine image of
    itself whose matrix is the true one: within 0.005 per entry and 0.05 px at the centroid
    (measured at most 0.0010 and 0.024 px, rotations of 38 to 180 degrees, shears to 0.25).
    Independent initializations of the two views, compared point by point, are far off (0.15 to 1.5).
    """
    rng = np.random.default_rng(10 + second)
    shape = SHAPES[name]
    A1, t1 = VIEW_1
    A2, t2 = VIEWS_2[second]
    template = init_contour(view(shape, A1, t1, rng), 20)
    image = view(shape, A2, t2, rng)
    placed = register_template(template, image)
    fit = fit_affine(template.control_points, placed.control_points)
    A_true = A2 @ np.linalg.inv(A1)
    centroid_true = A_true @ (template.centroid() - t1) + t2
    err_A = np.abs(fit.A - A_true).max()
    err_c = float(np.linalg.norm(fit.dst_centroid - centroid_true))
    naive = np.abs(fit_affine(template.control_points, init_contour(image, 20).control_points).A - A_true).max()
    print(f"register {name} view {second}: A error {err_A:.5f}, centroid {err_c:.4f} px; independent inits {naive:.3f}")
    assert fit.rms < 1e-9
    assert err_A < 0.005
    assert err_c < 0.05
    assert naive > 20 * err_A


def test_register_symmetric_template_takes_the_smallest_rotation() -> None:
    """A square turned by 100 degrees matches itself at 10 degrees as well, and that one is chosen."""
    square = np.array([[-35.0, -35.0], [35.0, -35.0], [35.0, 35.0], [-35.0, 35.0]])
    rng = np.random.default_rng(6)
    template = init_contour(render([(square + 128.0, DARK)], rng=rng), 16)
    a = np.radians(100.0)
    turned = apply_affine(square, [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]], (128.0, 128.0))
    placed = register_template(template, render([(turned, DARK)], rng=rng))
    A = fit_affine(template.control_points, placed.control_points).A
    assert np.degrees(rotation_angle(A)) == pytest.approx(10.0, abs=0.5)
    assert_allclose(np.linalg.svd(A, compute_uv=False), 1.0, atol=0.01)


def test_register_an_analytic_template() -> None:
    """A template fitted to the true outline (not to an image) registers just as well."""
    shape = SHAPES["arrow"]
    template = fit_control_points(shape + 128.0, 20)
    A2, t2 = VIEWS_2[1]
    placed = register_template(template, view(shape, A2, t2, np.random.default_rng(8)))
    fit = fit_affine(template.control_points, placed.control_points)
    assert_allclose(fit.A, A2, atol=0.005)
    assert isinstance(placed, Contour)


def test_projective_registration_places_the_template_in_a_view_with_perspective() -> None:
    """The arrow drawn through a homography (OpenCV) whose perspective row is 0.3 across the shape's
    width, as a view of a plane from across its normal: registered projectively, the contour sits
    0.54 px rms from the drawn outline (the 20-point spline alone is 0.52 px off); the affine
    registration, whose candidates all leave pixels of perspective, was 7.9 px off."""
    import cv2

    shape = SHAPES["arrow"] + 128.0
    template = fit_control_points(shape, 20)
    H = (
        np.array([[1.0, 0.0, 132.0], [0.0, 1.0, 125.0], [0.0, 0.0, 1.0]])
        @ np.array([[0.9, 0.15, 0.0], [-0.1, 1.05, 0.0], [-0.3 / 40.0, 0.0, 1.0]])
        @ np.array([[1.0, 0.0, -128.0], [0.0, 1.0, -128.0], [0.0, 0.0, 1.0]])
    )
    truth = cv2.perspectiveTransform(shape[None].astype(np.float64), H)[0]
    image = render([(truth, DARK)], rng=np.random.default_rng(1))
    errors = {
        projective: rms(segment_distance(register_template(template, image, projective=projective).points(400), truth))
        for projective in (True, False)
    }
    print(f"registration with perspective: projective {errors[True]:.3f} px, affine {errors[False]:.3f} px rms")
    assert errors[True] < 0.6
    assert errors[False] > 5 * errors[True]


def test_a_fit_collapsed_onto_one_edge_is_not_taken_for_the_object(monkeypatch: pytest.MonkeyPatch) -> None:
    """A view recorded from the sweep's pair 2 (the L 0.68 m away at slant 49, supersampled 3 x 3,
    with its taught template): one of the candidate fits once collapsed onto a straight edge, where
    it cost 0.002 px^2 against the right fit's 0.65, and without the area check it won. Matched as
    splines spread evenly along the curves, no candidate collapses on this view any more; the check
    stays, and the first candidate's fit made to collapse (to a hundredth of the area, at no cost)
    is refused by it."""
    recorded = np.load(Path(__file__).parent / "data" / "collapsing_view.npz")
    template = Contour(recorded["template"])
    silhouette = abs(signed_area(init_contour(recorded["image"], template.n).points(160)))
    placed = register_template(template, recorded["image"])
    assert abs(signed_area(placed.points(160))) == pytest.approx(silhouette, rel=0.02)

    fit, calls = silhouette_module.fit_template, []

    def first_collapses(space: ShapeSpace, X: np.ndarray, image: np.ndarray, **kwargs: Any) -> tuple[np.ndarray, float]:
        calls.append(space.dim)
        fitted, cost = fit(space, X, image, **kwargs)
        if len(calls) > 1:
            return fitted, cost
        return np.concatenate([fitted[:2], [-0.9, 0.0, 0.0, -0.9]]), 0.0  # A = 0.1 I about the centroid

    monkeypatch.setattr(silhouette_module, "fit_template", first_collapses)
    assert abs(signed_area(register_template(template, recorded["image"]).points(160))) == pytest.approx(
        silhouette, rel=0.02)
    calls.clear()
    monkeypatch.setattr(silhouette_module, "AREA_RATIO", np.inf)
    assert abs(signed_area(register_template(template, recorded["image"]).points(160))) < 0.02 * silhouette


def test_an_outline_is_checked_before_it_is_taught() -> None:
    """A good silhouette passes; one cut by the frame, one that crosses itself, one across the
    object (part of it outside) and one drawn where the image has no edges are refused, each saying
    why (daemon.vision.silhouette.check_outline)."""
    rng = np.random.default_rng(3)
    shape = arrow_polygon()
    image = view(shape, *VIEW_1, rng)
    good = init_contour(image, 20)
    silhouette_module.check_outline(good, image, 80)

    cut = render([(apply_affine(shape, np.eye(2) * 1.2, np.array([20.0, 128.0])), DARK)], rng=rng)
    with pytest.raises(ValueError, match="reaches the image's border"):
        silhouette_module.check_outline(fit_control_points(apply_affine(shape, np.eye(2) * 1.2,
                                                                        np.array([20.0, 128.0])), 20), cut, 80)
    t = np.linspace(0.0, 2.0 * np.pi, 400, endpoint=False)
    bow = fit_control_points(np.column_stack([130 + 40 * np.cos(t), 130 + 30 * np.sin(2 * t)]), 16)  # a figure eight
    with pytest.raises(ValueError, match="crosses itself"):
        silhouette_module.check_outline(bow, image, 80)
    across = Contour(good.control_points + [30.0, -25.0])  # across the object: the object outside it
    with pytest.raises(ValueError, match="background's greys just outside"):
        silhouette_module.check_outline(across, image, 80)
    centre = good.centroid()
    beside = Contour(0.5 * (good.control_points - centre) + [50.0, 50.0])  # where the object is not
    with pytest.raises(ValueError, match="of the outline found lies on an edge"):
        silhouette_module.check_outline(beside, image, 80)


def test_an_outline_that_looks_the_same_turned_by_half_a_turn_is_known_as_such() -> None:
    """A rectangle, an ellipse, a parallelogram map onto themselves under a half turn (so a goal
    taught from them cannot be told from its half turn); the arrow and the L do not."""
    t = np.linspace(0.0, 2.0 * np.pi, 800, endpoint=False)
    ellipse = np.column_stack([128 + 50 * np.cos(t), 128 + 30 * np.sin(t)])
    rectangle = np.array([[80.0, 100.0], [180.0, 100.0], [180.0, 160.0], [80.0, 160.0]])
    parallelogram = np.array([[80.0, 100.0], [170.0, 100.0], [190.0, 160.0], [100.0, 160.0]])
    ell = np.array([[80.0, 80.0], [110.0, 80.0], [110.0, 150.0], [190.0, 150.0], [190.0, 180.0], [80.0, 180.0]])
    for outline in (ellipse, rectangle, parallelogram):
        assert silhouette_module.half_turn_symmetric(fit_control_points(outline, 20))
    for outline in (arrow_polygon() + 128.0, ell):
        assert not silhouette_module.half_turn_symmetric(fit_control_points(outline, 20))
