"""The tracking benchmark's ground truth, and its trackers on a short sequence.

The truth must be the picture: an object printed with a uniform white photograph on a black table,
without noise, must cover exactly the polygon the benchmark projects with the true pose (its area
and centroid, computed here by the shoelace formula, independently of the renderer's pixel
coverage). Then ten frames of each tracker, on the scene where it is meant to work.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from benchmarks.tracking import (
    SCENES,
    TABLE_GREY,
    Clip,
    Scene,
    build_visp,
    outline_edges,
    outline_error,
    render_sequence,
    sample_polygon,
    score,
    trackers,
)
from daemon.settings import controller_config
from protocol.config import load


def shoelace(polygon: np.ndarray) -> tuple[float, np.ndarray]:
    """Area (px^2, unsigned) and area centroid (px) of a simple polygon."""
    x, y = polygon[:, 0], polygon[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = 0.5 * np.sum(cross)
    return abs(float(area)), np.array([np.sum((x + xn) * cross), np.sum((y + yn) * cross)]) / (6.0 * area)


@pytest.fixture(scope="module")
def plain_photos(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, str]:
    """A white and a black photograph, as files any scene can be given."""
    root = tmp_path_factory.mktemp("photos")
    white, black = root / "white.png", root / "black.png"
    cv2.imwrite(str(white), np.full((300, 400), 255, np.uint8))
    cv2.imwrite(str(black), np.zeros((300, 400), np.uint8))
    return str(white), str(black)


@pytest.mark.parametrize("target", ["ell", "book"])
def test_the_rendered_cover_fills_exactly_the_projected_polygon(target: str, plain_photos: tuple[str, str]) -> None:
    white, black = plain_photos
    clip = render_sequence(Scene("check", cover=white, table=black), target, 40, noise_sigma=0.0)
    v, u = np.mgrid[0:clip.frames[0].shape[0], 0:clip.frames[0].shape[1]]
    for k in (0, 13, 39):
        share = clip.frames[k] / 255.0
        area, centroid = shoelace(clip.outline_px(k))
        partial = np.count_nonzero((share > 0) & (share < 1))
        rounding = partial * 0.5 / 255.0  # each partly covered pixel is rounded to a grey level
        assert abs(share.sum() - area) <= rounding + 1e-6
        assert area > 2000.0  # the object is well inside the view, not clipped away
        # the rounding moves the centroid by at most its mass times the farthest a pixel can lie, over the area
        np.testing.assert_allclose([np.sum(share * u), np.sum(share * v)] / share.sum(), centroid,
                                   atol=rounding * np.hypot(*share.shape) / area)


def test_on_a_textured_table_the_tracker_is_taught_the_same_view_on_a_plain_one(plain_photos: tuple[str, str]) -> None:
    """As the product teaches where the table is textured (``--teach-plain``): frame 0's view, the
    object as it lies there, the table and the clutter taken away; and on any table, 16 frames of
    that view averaged, as the teach step does (a quarter of one frame's noise)."""
    white, black = plain_photos
    clip = render_sequence(Scene("check", cover=white, table=black, clutter=6), "ell", 2, noise_sigma=0.0)
    inside = np.zeros(clip.taught.shape, np.uint8)
    cv2.fillPoly(inside, [np.round(clip.outline_px(0)).astype(np.int32)], 1)
    inside = cv2.erode(inside, np.ones((5, 5), np.uint8)).astype(bool)
    outside = ~cv2.dilate(inside.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool)
    assert np.all(clip.taught[inside] == clip.frames[0][inside])  # the object, where it lies
    assert np.all(np.abs(clip.taught[outside].astype(float) - TABLE_GREY) <= 0.5)  # a plain table
    assert np.mean(clip.frames[0][outside]) < 20.0  # where frame 0 has the black table
    noiseless = render_sequence(Scene("uniform"), "ell", 1, noise_sigma=0.0).frames[0].astype(float)
    uniform = render_sequence(Scene("uniform"), "ell", 2)
    assert np.std(uniform.taught - noiseless) < 0.35 * np.std(uniform.frames[0] - noiseless)


def test_the_error_of_an_outline_is_its_distance_to_the_truth() -> None:
    square = np.array([[-10.0, -10.0], [10.0, -10.0], [10.0, 10.0], [-10.0, 10.0]])
    assert outline_error(sample_polygon(square), square) == pytest.approx(0.0, abs=1e-12)
    assert outline_error(sample_polygon(0.97 * square), square) == pytest.approx(0.3)


@pytest.fixture(scope="module")
def clips() -> dict[str, Clip]:
    return {scene.name: render_sequence(scene, "ell", 10) for scene in SCENES[:3]}


def test_the_edges_of_the_uniform_scene_lie_on_the_true_outline(clips: dict[str, Clip]) -> None:
    """In the noisy frames themselves: along every normal across the projected polygon, the
    daemon's edge search finds the object's edge within a pixel of it."""
    assert outline_edges(clips["uniform"], controller_config(load(None)).tracker)["on"] == 1.0


@pytest.mark.parametrize(("tracker", "scene"), [
    ("cs-projective-20", "uniform"), ("cs-affine-20", "uniform"), ("cs-projective-40", "uniform"),
    ("orb", "printed"), ("sift", "printed"), ("ecc", "printed"), ("cs-appearance-20", "textured"),
])
def test_each_tracker_follows_ten_frames_of_its_easy_scene(tracker: str, scene: str, clips: dict[str, Clip]) -> None:
    """contourservo's on a uniform object, the appearance trackers on a printed one (a uniform one
    gives keypoints nothing to hold on to), and contourservo's with its edges by appearance on a
    printed one lying on gravel, where the nearest gradient loses it."""
    figures = score(clips[scene], trackers(None)[tracker](clips[scene]))
    assert figures["lost"] == 0
    assert figures["median_px"] < 1.0
    assert figures["ms"] > 0.0


def test_visp_follows_ten_frames_of_a_uniform_object(tmp_path: Path, clips: dict[str, Clip]) -> None:
    built = build_visp(tmp_path)
    if not isinstance(built, Path):
        pytest.skip(f"ViSP's tracker cannot be built here: {built}")
    figures = score(clips["uniform"], trackers(built)["visp"](clips["uniform"]))
    assert figures["lost"] == 0
    assert figures["median_px"] < 1.0
