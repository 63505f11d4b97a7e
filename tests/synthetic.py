"""Synthetic grey images with an exactly known boundary, for the vision tests.

Shapes are closed polygons in pixels (image axes, x right, y down; pixel ``(i, j)`` has its centre at
``x = j, y = i`` as in :func:`drivers.edges.bilinear`). A smooth blob is a polygon of 1440 vertices on
an analytic radius function, close enough to the curve (sagitta below 2e-4 px) to be its ground truth.
Moving a shape by an affine map moves its vertices, so the true boundary in every frame is exact.

Rendering is area sampling: each pixel gets the fraction of its square covered by the shape,
estimated on an 8x supersampled grid. ``cv2.fillPoly`` is not used for that fill: it rasterises
conservatively and inflates every shape by about 0.6 supersampled pixels (0.074 px at 8x, measured
on a disc), a bias as large as the sub-pixel errors the tests measure. The fill here counts the
winding number at each supersampled pixel centre, which is exact; OpenCV then box-averages it to the
final grid (``cv2.resize``, ``INTER_AREA``), blurs it (``cv2.GaussianBlur``), and noise is added.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

SIZE = 256
SUPERSAMPLE = 8
DARK = 60.0
LIGHT = 190.0


def coverage(polygon: ArrayLike, size: int = SIZE, supersample: int = SUPERSAMPLE) -> NDArray[np.float32]:
    """Fraction of each pixel of a ``size x size`` grid inside the closed ``polygon`` (M, 2), in [0, 1].

    Non-zero winding rule, evaluated at the centres of a ``supersample``-times finer grid.
    """
    s = supersample
    V = np.asarray(polygon, dtype=float)
    out = np.zeros((size, size), dtype=np.float32)
    # Work on the coarse pixels of the bounding box only; everything outside is uncovered.
    lo = np.clip(np.floor(V.min(axis=0)).astype(int) - 1, 0, size)
    hi = np.clip(np.ceil(V.max(axis=0)).astype(int) + 2, 0, size)
    w, h = hi - lo
    if w <= 0 or h <= 0:
        return out
    # Fine pixel centre J of the box sits at coarse x = lo + (J + 0.5) / s - 0.5.
    P = (V - lo + 0.5) * s - 0.5
    P1 = np.roll(P, -1, axis=0)
    y0, y1 = P[:, 1], P1[:, 1]
    # Fine rows i with min(y0, y1) <= i < max(y0, y1): half-open, so a vertex on a row counts once.
    first = np.clip(np.ceil(np.minimum(y0, y1)), 0, h * s).astype(np.int64)
    last = np.clip(np.ceil(np.maximum(y0, y1)), 0, h * s).astype(np.int64)
    count = np.maximum(last - first, 0)
    edge = np.repeat(np.arange(len(P)), count)
    row = first[edge] + (np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count))
    frac = (row - y0[edge]) / (y1[edge] - y0[edge])
    x = P[edge, 0] + frac * (P1[edge, 0] - P[edge, 0])
    col = np.clip(np.ceil(x), 0, w * s).astype(np.int64)  # first fine centre at or right of the crossing
    direction = np.where(y1[edge] > y0[edge], 1, -1).astype(np.int32)
    winding = np.zeros((h * s, w * s + 1), dtype=np.int32)
    np.add.at(winding, (row, col), direction)
    inside = (np.cumsum(winding[:, : w * s], axis=1) != 0).astype(np.float32)
    out[lo[1] : hi[1], lo[0] : hi[0]] = cv2.resize(inside, (int(w), int(h)), interpolation=cv2.INTER_AREA)
    return out


def render(
    layers: Sequence[tuple[ArrayLike, float]],
    *,
    background: float = LIGHT,
    blur_sigma: float = 1.0,
    noise_sigma: float = 3.0,
    rng: np.random.Generator | None = None,
    size: int = SIZE,
) -> NDArray[np.uint8]:
    """An 8-bit image of opaque polygons ``(vertices, grey)`` painted in order over ``background``.

    Optical blur (Gaussian, ``blur_sigma`` px) comes before the sensor noise (Gaussian,
    ``noise_sigma`` grey levels, from ``rng``); the result is rounded and clipped to 0..255.
    """
    img = np.full((size, size), background, dtype=np.float32)
    for polygon, grey in layers:
        cov = coverage(polygon, size)
        img = img * (1.0 - cov) + np.float32(grey) * cov
    if blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
    if noise_sigma > 0:
        if rng is None:
            raise ValueError("noise needs a random generator")
        img = img + rng.normal(0.0, noise_sigma, img.shape).astype(np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def arrow_polygon() -> FloatArray:
    """A non-convex, non-symmetric 9-gon about the origin, about 90 x 70 px (clockwise on screen)."""
    return np.array(
        [
            [-42.0, -30.0],
            [-5.0, -34.0],
            [8.0, -14.0],
            [44.0, -24.0],
            [30.0, 8.0],
            [40.0, 33.0],
            [2.0, 22.0],
            [-20.0, 36.0],
            [-30.0, 4.0],
        ]
    )


def blob_radius(theta: ArrayLike, radius: float = 40.0) -> FloatArray:
    """Radius (px) of the smooth blob at polar angle ``theta`` (rad, image axes): a lumpy, skewed circle."""
    th = np.asarray(theta, dtype=float)
    return radius * (1.0 + 0.16 * np.cos(3.0 * th) + 0.10 * np.sin(2.0 * th + 0.7) + 0.04 * np.cos(5.0 * th - 0.3))


def blob_polygon(radius: float = 40.0, n_vertices: int = 1440) -> FloatArray:
    """Dense polygon on :func:`blob_radius` about the origin (clockwise on screen)."""
    th = np.arange(n_vertices) * (2.0 * np.pi / n_vertices)
    r = blob_radius(th, radius)
    return np.column_stack([r * np.cos(th), r * np.sin(th)])


def disc_polygon(centre: ArrayLike, radius: float, n_vertices: int = 2880) -> FloatArray:
    """Dense polygon on a circle (clockwise on screen); its area is within 1e-6 of ``pi r^2``."""
    th = np.arange(n_vertices) * (2.0 * np.pi / n_vertices)
    c = np.asarray(centre, dtype=float)
    return np.column_stack([c[0] + radius * np.cos(th), c[1] + radius * np.sin(th)])


def apply_affine(points: ArrayLike, A: ArrayLike, t: ArrayLike) -> FloatArray:
    """``x -> A x + t`` on ``(M, 2)`` points."""
    return np.asarray(points, dtype=float) @ np.asarray(A, dtype=float).T + np.asarray(t, dtype=float)


def affine_matrix(angle: float, sx: float, sy: float, shear: float) -> FloatArray:
    """``R(angle) @ [[1, shear], [0, 1]] @ diag(sx, sy)``: rotation (rad), scales and shear; det > 0."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]]) @ np.array([[1.0, shear], [0.0, 1.0]]) @ np.diag([sx, sy])


def motion(frame: int, n_frames: int = 100) -> tuple[FloatArray, FloatArray]:
    """Ground-truth pose ``(A, t)`` of the object (object -> image) at ``frame`` of a smooth sequence.

    Translation up to about 4 px/frame, rotation 0 to 35 degrees, scales 0.85 to 1.15, shear +-0.15,
    all varying smoothly; the object stays inside a 256 x 256 image.
    """
    u = frame / n_frames
    w = 2.0 * np.pi * u
    t = np.array([128.0 + 55.0 * np.sin(w), 128.0 + 30.0 * np.sin(2.0 * w)])
    angle = np.radians(35.0) * np.sin(0.5 * w) ** 2
    sx = 1.0 + 0.15 * np.sin(w + 0.4)
    sy = 1.0 - 0.12 * np.sin(1.5 * w)
    shear = 0.15 * np.sin(w)
    return affine_matrix(angle, sx, sy, shear), t


def segment_distance(points: ArrayLike, polygon: ArrayLike) -> FloatArray:
    """Distance (px) from each of ``(K, 2)`` points to the closed polygon's boundary, exactly."""
    X = np.asarray(points, dtype=float)[:, None, :]
    P0 = np.asarray(polygon, dtype=float)
    d = np.roll(P0, -1, axis=0) - P0
    along = np.einsum("kmi,mi->km", X - P0, d) / np.einsum("mi,mi->m", d, d)
    foot = P0 + np.clip(along, 0.0, 1.0)[..., None] * d
    return np.min(np.linalg.norm(X - foot, axis=2), axis=1)


def polygon_area(polygon: ArrayLike) -> float:
    """Unsigned shoelace area (px^2)."""
    P = np.asarray(polygon, dtype=float)
    return 0.5 * abs(float(np.sum(P[:, 0] * np.roll(P[:, 1], -1) - np.roll(P[:, 0], -1) * P[:, 1])))


def polygon_centroid(polygon: ArrayLike) -> FloatArray:
    """Area centroid (px) of a simple polygon, from the shoelace decomposition."""
    P = np.asarray(polygon, dtype=float)
    Q = np.roll(P, -1, axis=0)
    cross = P[:, 0] * Q[:, 1] - Q[:, 0] * P[:, 1]
    a = 0.5 * np.sum(cross)
    return np.array([np.sum((P[:, 0] + Q[:, 0]) * cross), np.sum((P[:, 1] + Q[:, 1]) * cross)]) / (6.0 * a)
