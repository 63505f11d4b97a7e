"""The patch alignment against a homography known by construction, independently of the code under test."""

from __future__ import annotations

import cv2
import numpy as np

from daemon.vision.alignment import PatchAligner


def _texture(seed: int, size: int = 256) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.uniform(0, 255, (size, size)).astype(np.float32), (0, 0), 2.0) * 3.0 - 255.0


def test_it_recovers_a_known_homography_and_light_to_a_hundredth_of_a_pixel() -> None:
    """A view made by warping a textured image through a known homography (cv2.warpPerspective,
    not the aligner's sampler), with its light scaled by 0.7 and offset by 20 greys; started 2 px
    and a degree off, the aligned corners land within 0.02 px of the true ones."""
    scene = _texture(1)
    H_true = np.array([[0.9, 0.12, 30.0], [-0.08, 1.05, 22.0], [2e-4, -1e-4, 1.0]])
    view = 0.7 * cv2.warpPerspective(scene, H_true, (256, 256), flags=cv2.INTER_CUBIC) + 20.0
    x0, y0, size = 60, 50, 90
    patch = scene[y0:y0 + size, x0:x0 + size]
    mask = np.zeros(patch.shape, np.uint8)
    cv2.circle(mask, (45, 45), 40, 255, -1)
    to_scene = np.array([[1.0, 0.0, x0], [0.0, 1.0, y0], [0.0, 0.0, 1.0]])
    c, s = np.cos(np.radians(1.0)), np.sin(np.radians(1.0))
    nudge = np.array([[c, -s, 2.0], [s, c, -2.0], [0.0, 0.0, 1.0]])
    found = PatchAligner(patch, mask).align(view, nudge @ H_true @ to_scene)
    assert found is not None
    H, correlation = found
    corners = np.array([[[0.0, 0.0], [size, 0.0], [size, size], [0.0, size]]])
    off = cv2.perspectiveTransform(corners, H) - cv2.perspectiveTransform(corners, H_true @ to_scene)
    assert np.max(np.linalg.norm(off, axis=2)) < 0.02, off
    assert correlation > 0.99


def test_another_texture_does_not_correlate() -> None:
    patch = _texture(2)[50:140, 60:150]
    mask = np.full(patch.shape, 255, np.uint8)
    found = PatchAligner(patch, mask).align(_texture(3), np.array([[1.0, 0.0, 60.0], [0.0, 1.0, 50.0], [0.0, 0.0, 1.0]]))
    assert found is None or found[1] < 0.5


def test_a_warp_that_leaves_the_view_is_refused() -> None:
    patch = _texture(2)[50:140, 60:150]
    mask = np.full(patch.shape, 255, np.uint8)
    assert PatchAligner(patch, mask).align(_texture(2), np.array([[1.0, 0.0, 200.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])) is None


def test_a_start_that_is_not_a_homography_is_refused_not_raised() -> None:
    """A start with NaNs in it (no view) aligns to nothing, and says so by None."""
    patch = _texture(2)[50:140, 60:150]
    mask = np.full(patch.shape, 255, np.uint8)
    assert PatchAligner(patch, mask).align(_texture(2), np.full((3, 3), np.nan)) is None


def test_a_shift_of_a_hundredth_of_a_pixel_is_told_to_a_thousandth() -> None:
    """A smooth scene given as a formula, sampled at the pixels for the patch and 0.014 px right and
    0.021 px up for the view (no warping code involved): the aligned corners land within 0.002 px
    of the true ones. A sampler that rounds positions to 1/32 px (``cv2.remap``) missed by 0.017."""
    def scene(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return 60 * np.sin(0.31 * x + 0.17 * y) + 50 * np.cos(0.23 * x - 0.37 * y) + 30 * np.sin(0.1 * x + 0.41 * y)

    yy, xx = np.mgrid[0:128, 0:128].astype(float)
    shift = np.array([0.0137, -0.0213])
    patch = scene(xx[20:110, 20:110], yy[20:110, 20:110]).astype(np.float32)
    view = scene(xx - shift[0], yy - shift[1]).astype(np.float32)
    mask = np.zeros(patch.shape, np.uint8)
    cv2.circle(mask, (45, 45), 40, 255, -1)
    found = PatchAligner(patch, mask).align(view, np.array([[1.0, 0.0, 20.3], [0.0, 1.0, 19.8], [0.0, 0.0, 1.0]]))
    assert found is not None
    corners = np.array([[[0.0, 0.0], [90.0, 0.0], [90.0, 90.0], [0.0, 90.0]]])
    off = cv2.perspectiveTransform(corners, found[0]) - (corners + 20.0 + shift)
    assert np.max(np.linalg.norm(off, axis=2)) < 0.002, off


def test_a_print_too_thin_to_inset_is_aligned_on_all_of_it() -> None:
    """A strip 5 px wide keeps no pixel 3 px inside its border, where the coarse level works; that
    level then takes the whole strip (not a single pixel, as it did), and a start 1.5 px off lands
    within 0.2 px (a strip this thin pins the perspective terms loosely: 0.10 px at 8 px wide). The
    warp is known by construction: a shift of a textured scene made by cv2.warpAffine."""
    scene = _texture(5)
    view = cv2.warpAffine(scene, np.array([[1.0, 0.0, 12.25], [0.0, 1.0, -7.5]]), (256, 256), flags=cv2.INTER_CUBIC)
    x0, y0 = 60, 80
    patch = scene[y0:y0 + 40, x0:x0 + 90]
    mask = np.zeros(patch.shape, np.uint8)
    mask[18:23, 5:85] = 255
    aligner = PatchAligner(patch, mask)
    assert len(aligner._levels[0].greys) == np.count_nonzero(mask)
    H_true = np.array([[1.0, 0.0, x0 + 12.25], [0.0, 1.0, y0 - 7.5], [0.0, 0.0, 1.0]])
    found = aligner.align(view, H_true + np.array([[0.0, 0.0, 1.2], [0.0, 0.0, -0.9], [0.0, 0.0, 0.0]]))
    assert found is not None
    corners = np.array([[[5.0, 18.0], [85.0, 18.0], [85.0, 23.0], [5.0, 23.0]]])
    off = cv2.perspectiveTransform(corners, found[0]) - cv2.perspectiveTransform(corners, H_true)
    assert np.max(np.linalg.norm(off, axis=2)) < 0.2, off
