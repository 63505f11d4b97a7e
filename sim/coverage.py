"""Exact pixel coverage of a polygon: the image a sensor whose pixels integrate light over their area
makes of a flat, uniformly lit shape on a uniform background.

The shape's outline is cut at every pixel row and column it crosses, so that each piece lies in one
pixel. A piece going down by ``dy`` covers, within its own pixel, the trapezoid between itself and the
pixel's right side, ``dy`` times one minus its mean position across the pixel, and the whole ``dy`` of
every pixel further right in its row; summing the pieces' shares of each pixel and accumulating them
along the rows gives each pixel's covered area, up to the sign the outline's orientation gives it
(the signed-area accumulation of outline-font rasterizers).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def polygon_coverage(polygon: ArrayLike, width: int, height: int) -> FloatArray:
    """The share ``(height, width)`` in [0, 1] of each pixel's area inside the simple polygon
    ``polygon`` (M, 2, image px, either orientation), pixel ``(i, j)`` being the unit square centred
    on ``x = j, y = i``. Parts of the polygon outside the image are clipped away."""
    if width < 1 or height < 1:
        raise ValueError("the image must be at least 1 x 1 pixels")
    A = np.asarray(polygon, dtype=float) + 0.5  # pixel (i, j) now spans [j, j + 1) x [i, i + 1)
    if A.ndim != 2 or A.shape[1] != 2 or len(A) < 3 or not np.all(np.isfinite(A)):
        raise ValueError("polygon must be 3 or more finite (x, y) points")
    D = np.roll(A, -1, axis=0) - A
    edges = np.arange(len(A))
    cuts_t, cuts_edge = [np.zeros(len(A)), np.ones(len(A))], [edges, edges]
    for k in (0, 1):  # where each side crosses the integer columns (k = 0), then rows
        lo, hi = np.minimum(A[:, k], A[:, k] + D[:, k]), np.maximum(A[:, k], A[:, k] + D[:, k])
        n = np.where(D[:, k] != 0.0, np.maximum(np.floor(hi) - np.ceil(lo) + 1.0, 0.0), 0.0).astype(int)
        e = np.repeat(edges, n)
        grid = np.repeat(np.ceil(lo), n) + (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n))
        cuts_t.append((grid - A[e, k]) / D[e, k])
        cuts_edge.append(e)
    t, e = np.concatenate(cuts_t), np.concatenate(cuts_edge)
    order = np.lexsort((t, e))
    t, e = t[order], e[order]
    same = e[1:] == e[:-1]
    e, t0, t1 = e[:-1][same], t[:-1][same], t[1:][same]
    p0, p1 = A[e] + t0[:, None] * D[e], A[e] + t1[:, None] * D[e]
    dy = p1[:, 1] - p0[:, 1]
    mid_x = 0.5 * (p0[:, 0] + p1[:, 0])
    row = np.floor(0.5 * (p0[:, 1] + p1[:, 1])).astype(int)
    col = np.floor(mid_x).astype(int)
    keep = (dy != 0.0) & (row >= 0) & (row < height) & (col < width)
    dy, mid_x, row, col = dy[keep], mid_x[keep], row[keep], col[keep]
    across = np.where(col < 0, 0.0, mid_x - col)  # a piece left of the image covers all of its row
    col = np.maximum(col, 0)
    stride = width + 1  # one spare column for the share of the pixel right of the last
    index = row * stride + col
    shares = (np.bincount(index, dy * (1.0 - across), minlength=height * stride)
              + np.bincount(index + 1, dy * across, minlength=height * stride))
    return np.minimum(np.abs(np.cumsum(shares.reshape(height, stride), axis=1)[:, :width]), 1.0)
