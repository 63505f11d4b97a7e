"""The edge-search kernel: brightness-gradient maxima along contour normals.

The same function runs on the (emulated) frame-grabber board and on the host for grabbers that only
deliver frames, so that the daemon never cares where edges were found. All ``K`` normals are searched
at once with numpy.

For each sample point ``x_k`` with unit normal ``n_k`` the image is sampled bilinearly at
``x_k + o n_k`` for integer ``o`` in ``[-R-1, R+1]``; the directional derivative is the central
difference of that profile, so it is defined for ``o`` in ``[-R, R]``. Of the interior local maxima
of the (polarity-signed) derivative above the threshold and at least ``NEAREST_FRACTION`` as strong
as the strongest, the one nearest the sample point wins, and is refined to sub-pixel precision by
fitting a parabola through it and its two neighbours. Near a corner a normal crosses the adjacent
side as well: taking the strongest alone, a sample there flipped between the two edges with the
image noise (2 px apart, half the frames each), and that one sample moved the tracked contour's mean
0.06 to 0.1 px off the template's at the goal itself, a millimetre of distance at 0.8 m.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

NEAREST_FRACTION = 0.5
"""A maximum at least this share of the strongest one along the normal, and nearer the sample point,
is taken instead of it. Part of the kernel, not of :class:`EdgeSearch`: the boards run it too, and the
VME protocol's CONFIGURE does not carry it."""


class Polarity(str, Enum):
    """Which brightness change along the outward normal counts as an edge."""

    ANY = "any"
    DARK_INSIDE = "dark_inside"  # brightness rises going outwards: a dark object on a light ground
    LIGHT_INSIDE = "light_inside"  # brightness falls going outwards: a light object on a dark ground


@dataclass(frozen=True, slots=True)
class EdgeSearch:
    """Parameters of the search: range ``R`` (pixels each side), acceptance threshold, polarity.

    ``threshold`` is the smallest directional derivative (grey levels per pixel) that counts as an
    edge; ``saturation`` is the derivative at which the confidence reaches 1.
    """

    search_range: int = 10
    threshold: float = 8.0
    saturation: float = 40.0
    polarity: Polarity = Polarity.ANY

    def __post_init__(self) -> None:
        if not 1 <= self.search_range <= 127:
            raise ValueError(f"search_range must be within 1..127 pixels, got {self.search_range}")
        if self.threshold <= 0 or self.saturation <= 0:
            raise ValueError("threshold and saturation must be positive")


@dataclass(frozen=True, slots=True)
class Edges:
    """Result per sample: signed ``offsets`` along the normal (pixels, NaN where no edge), the
    derivative ``strength`` at the peak (grey levels per pixel), ``confidence`` in ``[0, 1]``, and
    ``found``. ``confidence`` is 0 where ``found`` is False."""

    offsets: FloatArray
    strength: FloatArray
    confidence: FloatArray
    found: NDArray[np.bool_]


def bilinear(image: NDArray, xy: FloatArray) -> FloatArray:
    """Bilinear samples of a 2-D image at ``(..., 2)`` pixel positions; NaN outside the image
    (:func:`bilinear_xy`)."""
    return bilinear_xy(image, xy[..., 0], xy[..., 1])


def bilinear_xy(image: NDArray, x: FloatArray, y: FloatArray) -> FloatArray:
    """Bilinear samples of a 2-D image at the positions ``x, y`` (of one shape); NaN outside the image.

    Pixel ``(i, j)`` (row, column) has its centre at ``x = j, y = i``. The four neighbours are
    read in the image's own type and weighed in double precision: converting the whole 256 x 256
    frame first made the edge search's 1840 samples 91 us, against 78.
    """
    img = np.asarray(image)
    h, w = img.shape
    # clipped by np.minimum and np.maximum (np.clip's dispatch cost as much), inside where that left
    # them as they were (NaN equals nothing): four comparisons of strided views took a fifth of the time
    xc = np.minimum(np.maximum(x, 0), w - 1)
    yc = np.minimum(np.maximum(y, 0), h - 1)
    inside = (xc == x) & (yc == y)
    return np.where(inside, bilinear_inside(img, xc, yc), np.nan)


def bilinear_inside(image: NDArray, x: NDArray, y: NDArray) -> NDArray:
    """Bilinear samples of a 2-D image at positions ``x, y`` known to lie within it
    (``0 <= x <= w - 1``, ``0 <= y <= h - 1``): :func:`bilinear`'s weights, without its checks, for
    callers that check once for all their positions."""
    h, w = image.shape
    x0 = np.minimum(x.astype(np.intp), w - 2)  # non-negative: truncation is the floor
    y0 = np.minimum(y.astype(np.intp), h - 2)
    fx = x - x0
    fy = y - y0
    gx = 1 - fx
    # read by flat index, each weight once: two-index reads and 1 - fx twice were a third of the time
    flat = image.reshape(-1)
    i = y0 * w + x0
    top = flat[i] * gx + flat[i + 1] * fx
    i += w
    bottom = flat[i] * gx + flat[i + 1] * fx
    return top * (1 - fy) + bottom * fy


def along_normals(points: FloatArray, normals: FloatArray, steps: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The positions ``points + s normals`` (both ``(K, 2)``) for each ``s`` of ``steps`` (``S``), as
    their x and their y (``(K, S)`` each): built as ``(K, S, 2)``, numpy's broadcasts ran 2-element
    inner loops, and the 80 samples' 29 positions took 41 us against 13."""
    return points[:, :1] + steps * normals[:, :1], points[:, 1:] + steps * normals[:, 1:]


def search_edges(image: NDArray, points: ArrayLike, normals: ArrayLike, params: EdgeSearch = EdgeSearch()) -> Edges:
    """Find the nearest strong gradient maximum along each normal within ``+-R`` pixels (see the module
    docstring).

    ``image`` is a 2-D 8-bit (or float) grey image; ``points`` and ``normals`` are ``(K, 2)`` in pixels,
    normals of unit length pointing outwards. Returns :class:`Edges` with one entry per sample.
    """
    img = np.asarray(image)
    if img.ndim != 2:
        raise ValueError(f"expected a 2-D grey image, got shape {img.shape}")
    if min(img.shape) < 2:
        raise ValueError("image too small for bilinear sampling")
    P = np.asarray(points, dtype=float).reshape(-1, 2)
    Nrm = np.asarray(normals, dtype=float).reshape(-1, 2)
    if P.shape != Nrm.shape:
        raise ValueError(f"points {P.shape} and normals {Nrm.shape} differ in shape")
    R = params.search_range
    steps = np.arange(-R - 1, R + 2, dtype=float)  # 2R+3 profile samples
    profile = bilinear_xy(img, *along_normals(P, Nrm, steps))  # (K, 2R+3)
    deriv = 0.5 * (profile[:, 2:] - profile[:, :-2])  # (K, 2R+1) at offsets -R..R
    if params.polarity is Polarity.DARK_INSIDE:
        score = deriv
    elif params.polarity is Polarity.LIGHT_INSIDE:
        score = -deriv
    else:
        score = np.abs(deriv)
    score = np.where(np.isnan(score), -np.inf, score)

    # Interior local maxima only: a peak on the border may be the flank of an edge outside the range.
    interior = score[:, 1:-1]
    is_peak = (interior >= score[:, :-2]) & (interior > score[:, 2:])
    candidates = np.where(is_peak, interior, -np.inf)
    floor = np.maximum(NEAREST_FRACTION * candidates.max(axis=1, keepdims=True), params.threshold)
    eligible = np.isfinite(candidates) & (candidates >= floor)
    distance = np.abs(np.arange(1, 2 * R) - R).astype(float)  # interior index i is offset i + 1 - R
    with np.errstate(invalid="ignore"):  # equally near: the stronger
        key = np.where(eligible, distance - 1e-9 * candidates, np.inf)
    j = np.argmin(key, axis=1)  # none eligible: whatever j, its peak is below the threshold
    rows = np.arange(P.shape[0])
    peak = candidates[rows, j]
    found = np.isfinite(peak) & (peak >= params.threshold)

    left = score[rows, j]
    right = score[rows, j + 2]
    # A neighbour off the image (-inf) leaves no parabola: such a peak is not an edge we can place.
    found &= np.isfinite(left) & np.isfinite(right)
    with np.errstate(invalid="ignore", divide="ignore"):
        denom = left - 2.0 * peak + right
        delta = np.where(found & (denom < 0), 0.5 * (left - right) / denom, 0.0)
    delta = np.clip(delta, -0.5, 0.5)
    offsets = np.where(found, (j + 1 - R) + delta, np.nan)
    strength = np.where(found, peak, 0.0)
    confidence = np.where(found, np.clip(peak / params.saturation, 0.0, 1.0), 0.0)
    return Edges(offsets=offsets, strength=strength, confidence=confidence, found=found)
