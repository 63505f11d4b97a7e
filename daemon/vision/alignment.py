"""Aligning a taught image patch with a view by a homography, to a tenth of a pixel, in milliseconds.

The inverse compositional algorithm (Baker and Matthews, "Lucas-Kanade 20 years on"): the patch's
steepest-descent images are computed once per patch, so each iteration costs one warp of the view
and one small least-squares solve. A gain and an offset of the light are estimated with the warp
(the view's light is not the teach image's), and the result is judged by the zero-mean normalised
correlation of the two over the patch's mask, which neither changes. OpenCV's ECC does the same
alignment but recomputes the gradients every iteration: 4 to 5 ms an iteration on a 100 x 100
patch against a few tenths here.

Iterations run first on both images blurred by :data:`COARSE_SIGMA` (a wider basin, for a start a
few pixels off), then on the images themselves (the precision), each on the patch's pixels of the
strongest gradient at that blur (:data:`MAX_PIXELS`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from drivers.edges import bilinear_inside

FloatArray = NDArray[np.float64]

COARSE_SIGMA = 1.5
"""Blur (px) of the first iterations: the basin of an alignment is about the texture's scale."""

COARSE_ITERATIONS = 6
FINE_ITERATIONS = 16
"""At most; they stop once converged (:data:`CONVERGED_PX`), in 4 or 5 on the tracking benchmark's
prints. With ``cv2.remap`` as the sampler (1/32 px steps) a tenth of them on gravel ran to 16 with
the corners still hopping 0.01 to 0.04 px (:func:`_sample`)."""

CONVERGED_PX = 0.005
"""The fine iterations stop once no corner of the patch moves more than this."""

COARSE_CONVERGED_PX = 0.5
"""The coarse ones stop once a step moves no corner more than half a pixel: the blur shifts the
optimum, and the fine level's first step moved the corners 0.15 to 0.28 px from the coarse one
converged to a twentieth of a pixel (0.05, as it was), well within its basin. On the tracking
benchmark's prints that spared the coarse level's second iteration in nearly every cycle (8.0 to
7.05 views sampled an alignment); the tracked points moved 0.0013 px at most, and the median
errors stayed the same to 1e-4 px."""

MAX_PIXELS = 1000
"""Pixels of the patch each level aligns with: those of the strongest gradient at that level's
blur. A flat pixel adds nothing to the alignment's normal equations, only cost: on the tracking
benchmark's printed covers (4500 to 7500 pixels in the mask) the error was the same to 0.01 px with
500 to 2000 of them. The correlation that judges the result is over the whole mask."""

COARSE_INSET_PX = 3
"""The coarse level aligns only the mask's pixels this far inside its border (2 ``COARSE_SIGMA``):
nearer, the blur mixes in the teach image's background, which the view does not have, and the
coarse result landed 0.4 to 0.8 px from the fine one on a print taught on a plain table and seen
on gravel."""

MIN_COARSE_PIXELS = 30
"""Fewer pixels than this inside :data:`COARSE_INSET_PX` (three for each of the level's ten
parameters), and the coarse level takes the whole mask: a print too thin to inset."""

ROI_MARGIN_PX = 8
"""The view is blurred for the coarse level only around where the patch lands, this far beyond."""


@dataclass(frozen=True)
class _Level:
    """The patch at one blur: its greys at the masked pixels, and their steepest-descent images."""

    pixels: FloatArray  # (3, N): the pixels aligned at this level, homogeneous (x, y, 1) by rows
    greys: FloatArray  # (N,)
    descent_t: FloatArray  # (10, N): the 8 warp parameters, the gain, the offset; by rows, for the matvec
    hessian_inverse: FloatArray  # (10, 10)


class PatchAligner:
    """A ``patch`` (grey image) and its ``mask`` (non-zero: pixels that belong to it), ready to be
    aligned with views by :meth:`align`."""

    def __init__(self, patch: NDArray, mask: NDArray) -> None:
        h, w = patch.shape
        self._corners = np.array([[0.0, 0.0, 1.0], [w, 0.0, 1.0], [w, h, 1.0], [0.0, h, 1.0]])
        rows, cols = np.nonzero(mask)
        self._xy = np.column_stack([cols, rows]).astype(np.float64)
        self._size = (w, h)  # the patch's box, as cv2.warpPerspective takes it
        self._flat = rows * w + cols  # the mask's pixels in the box, by flat index
        self._hull = _homogeneous(cv2.convexHull(np.column_stack([cols, rows]).astype(np.int32)).reshape(-1, 2))
        greys = patch.astype(np.float64)[rows, cols]
        self._centred = greys - greys.mean()  # the patch's side of the correlation, fixed
        self._spread = float(np.sum(self._centred * self._centred))
        inner = cv2.erode((np.asarray(mask) != 0).astype(np.uint8), np.ones((3, 3), np.uint8),
                          iterations=COARSE_INSET_PX)[rows, cols] != 0
        if np.count_nonzero(inner) < MIN_COARSE_PIXELS:
            inner = np.ones(len(rows), bool)
        self._levels = [self._level(cv2.GaussianBlur(patch.astype(np.float32), (0, 0), COARSE_SIGMA), rows, cols, inner),
                        self._level(patch.astype(np.float32), rows, cols, np.ones(len(rows), bool))]

    def _level(self, image: NDArray[np.float32], rows: NDArray[np.intp], cols: NDArray[np.intp],
               usable: NDArray[np.bool_]) -> _Level:
        gx = cv2.Sobel(image, cv2.CV_64F, 1, 0, ksize=3)[rows, cols] / 8.0
        gy = cv2.Sobel(image, cv2.CV_64F, 0, 1, ksize=3)[rows, cols] / 8.0
        strength = np.where(usable, gx * gx + gy * gy, -1.0)
        keep = np.argsort(-strength, kind="stable")[:min(MAX_PIXELS, int(np.count_nonzero(usable)))]
        ix, iy, xy = gx[keep], gy[keep], self._xy[keep]
        x, y = xy[:, 0], xy[:, 1]
        greys = image.astype(np.float64)[rows[keep], cols[keep]]
        # d W / d p at the identity, for H = I + [[p0 p1 p2] [p3 p4 p5] [p6 p7 0]]
        descent = np.column_stack([ix * x, ix * y, ix, iy * x, iy * y, iy, -(ix * x + iy * y) * x,
                                   -(ix * x + iy * y) * y, greys, np.ones_like(greys)])
        return _Level(_homogeneous(xy), greys, np.ascontiguousarray(descent.T), np.linalg.pinv(descent.T @ descent))

    def align(self, view: NDArray, H0: FloatArray) -> tuple[FloatArray, float] | None:
        """The homography from patch pixels to ``view`` pixels that best aligns the patch with the
        view, started from ``H0``, and the zero-mean normalised correlation there; None if the warp
        degenerates."""
        image = np.asarray(view, dtype=np.float32)
        H = np.asarray(H0, dtype=np.float64) / H0[2, 2]
        mapped = self._corners @ H.T
        coarse, origin = _blurred_around(image, mapped)
        placed = mapped[:, :2] / mapped[:, 2:]  # the corners, to tell when the iterations converge
        levels = ((self._levels[0], coarse, origin, COARSE_ITERATIONS, COARSE_CONVERGED_PX),
                  (self._levels[1], image, (0, 0), FINE_ITERATIONS, CONVERGED_PX))
        for level, source, (x0, y0), n, converged in levels:
            to_source = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
            gain, offset = 1.0, 0.0
            for _ in range(n):
                warped = _sample(source, level.pixels, to_source @ H)
                if warped is None:
                    return None
                residual = warped - (gain * level.greys + offset)
                step = (level.hessian_inverse @ (level.descent_t @ residual)).tolist()
                gain, offset = gain + step[8], offset + step[9]
                H_next = _composed_with_inverse(H, step)
                if H_next is None:
                    return None
                mapped = self._corners @ H_next.T
                placed_next = mapped[:, :2] / mapped[:, 2:]
                moved = _largest_distance(placed, placed_next)
                H, placed = H_next, placed_next
                if moved < converged:
                    break
        warped = self._over_mask(image, H)
        if warped is None:
            return None
        return H, self._correlation(warped)

    def _over_mask(self, image: NDArray[np.float32], H: FloatArray) -> FloatArray | None:
        """The view's greys at every pixel of the mask mapped through ``H``, for the correlation that
        judges the alignment; None if any falls outside the view or behind the horizon. Warped over
        the patch's box by ``cv2.warpPerspective``: on the tracking benchmark's masks (4500 and 7500
        pixels) 84 and 91 us against 118 and 174 by :func:`_sample`. Its positions rounded to 1/32 px
        (:func:`_sample` says why the iterations do not take it) moved the correlation by 8e-5 at
        most over the benchmark's 894 alignments (all 0.987 or more), against a threshold of 0.9.
        Whether all the pixels land inside is told by the corners of their convex hull: a homography
        with its horizon beyond them maps the hull onto the hull of the mapped pixels."""
        if _inside(image, self._hull, H) is None:
            return None
        warped = cv2.warpPerspective(image, H, self._size, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
        return warped.reshape(-1)[self._flat].astype(np.float64)

    def _correlation(self, warped: FloatArray) -> float:
        """The zero-mean normalised correlation of the ``warped`` view with the patch over its mask."""
        centred = warped - warped.mean()
        denominator = float(np.sqrt(np.sum(centred * centred) * self._spread))
        return float(np.sum(centred * self._centred) / denominator) if denominator > 0 else 0.0


def _homogeneous(xy: FloatArray) -> FloatArray:
    """Points (N, 2) as the rows x, y, 1 (3, N): mapped by one product, each coordinate contiguous."""
    return np.ascontiguousarray(np.vstack([xy.T, np.ones(len(xy))]))


def _largest_distance(a: FloatArray, b: FloatArray) -> float:
    """The largest distance between matching rows of ``a`` and ``b`` (M, 2): for the 4 corners, in
    Python's floats a third of numpy's time."""
    return max(math.sqrt(dx * dx + dy * dy) for dx, dy in (a - b).tolist())


def _composed_with_inverse(H: FloatArray, step: list[float]) -> FloatArray | None:
    """``H`` composed with the inverse of the warp ``step`` (its first 8 parameters; inverse
    compositional: W(p) o W(dp)^-1), scaled to ``[2, 2] = 1``; None if that warp is singular. The
    inverse is the adjugate, in closed form on Python's floats, since the scale goes anyway:
    ``np.linalg.inv`` and building ``I + dp`` as arrays took a sixth of an iteration."""
    a, b, c, d, e, f, g, k = step[0] + 1.0, step[1], step[2], step[3], step[4] + 1.0, step[5], step[6], step[7]
    c00, c10, c20 = e - f * k, f * g - d, d * k - e * g  # the cofactors of the first row
    if a * c00 + b * c10 + c * c20 == 0.0:  # the determinant
        return None
    adjugate = np.array([[c00, c * k - b, b * f - c * e],
                         [c10, a - c * g, c * d - a * f],
                         [c20, b * g - a * k, a * e - b * d]])
    H_next = H @ adjugate
    return H_next / H_next[2, 2]


def _blurred_around(image: NDArray[np.float32], corners: FloatArray) -> tuple[NDArray[np.float32], tuple[int, int]]:
    """The view blurred by :data:`COARSE_SIGMA` where the patch lands (its ``corners`` mapped into
    the view, homogeneous (4, 3)), and the crop's origin (x, y) in the view."""
    hgt, wid = image.shape
    xy = corners[:, :2] / np.where(np.abs(corners[:, 2:]) > 1e-9, corners[:, 2:], 1e-9)
    (x_min, y_min), (x_max, y_max) = xy.min(axis=0).tolist(), xy.max(axis=0).tolist()
    if not all(math.isfinite(v) for v in (x_min, y_min, x_max, y_max)):
        return cv2.GaussianBlur(image, (0, 0), COARSE_SIGMA), (0, 0)
    x0, y0 = (min(max(math.floor(v) - ROI_MARGIN_PX, 0), limit) for v, limit in ((x_min, wid), (y_min, hgt)))
    x1, y1 = (min(max(math.ceil(v) + ROI_MARGIN_PX + 1, 0), limit) for v, limit in ((x_max, wid), (y_max, hgt)))
    if x1 - x0 < 2 or y1 - y0 < 2:  # the patch lands off the view: the samples will say so
        return cv2.GaussianBlur(image, (0, 0), COARSE_SIGMA), (0, 0)
    return cv2.GaussianBlur(image[y0:y1, x0:x1], (0, 0), COARSE_SIGMA), (x0, y0)


def _inside(image: NDArray, pixels: FloatArray, H: FloatArray) -> tuple[FloatArray, FloatArray] | None:
    """The ``pixels`` (homogeneous, (3, N)) mapped through ``H``, their x and y, if all land inside
    ``image`` in front of the horizon; else None."""
    x, y, wz = H @ pixels
    if not wz.min() > 1e-9:  # behind the horizon, or no number at all
        return None
    x /= wz
    y /= wz
    hgt, wid = image.shape
    if not (x.min() >= 0 and x.max() <= wid - 1 and y.min() >= 0 and y.max() <= hgt - 1):
        return None
    return x, y


def _sample(image: NDArray[np.float32], pixels: FloatArray, H: FloatArray) -> FloatArray | None:
    """The image's greys at the patch ``pixels`` (homogeneous, (3, N)) mapped through ``H``, bilinear
    in double precision; None if any falls outside the image or behind the horizon.

    Not ``cv2.remap``: it rounds the position to 1/32 px (``INTER_BITS``), which made the alignment's
    objective a staircase: the fine iterations hopped 0.01 to 0.04 px between its steps until they
    ran out, where the 1 mm of a goal 0.98 m away is 0.023 px. The same weights as the edge
    search's :func:`drivers.edges.bilinear`, which clips every position and marks those outside;
    here they are checked once, all inside or None, then read by
    :func:`drivers.edges.bilinear_inside`: 60 to 70 us for 1000 pixels against 90 to 100 through
    ``bilinear``, and an alignment samples 6 or 7 times a cycle. The pixels homogeneous by rows,
    mapped by one product and checked by their least and greatest coordinates, took 0.6 of the time
    of mapping them as (N, 2) and comparing each pixel."""
    mapped = _inside(image, pixels, H)
    if mapped is None:
        return None
    return bilinear_inside(image, *mapped)
