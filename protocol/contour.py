"""The contour both ends of the frame-grabber link agree on: a closed quadratic B-spline.

A contour is ``N`` control points ``Q`` (shape ``(N, 2)``, pixels, paper A.4). The curve is the uniform
periodic quadratic B-spline through them, parametrised by ``s`` in ``[0, N)``; span ``i`` blends
control points ``i, i+1, i+2`` (mod N). Samples are taken at ``K`` uniformly spaced parameter values,
which an affine map of the control points carries onto the samples of the mapped curve: that is why
the board's edge offsets, measured along these normals, mean the same thing on the host.

Everything is linear in ``Q``: ``samples = U @ Q`` with a fixed ``(K, N)`` basis matrix ``U``, which
the tracker relies on.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

MIN_CONTROL_POINTS = 4


def _spans(n_control: int, n_samples: int) -> tuple[NDArray[np.int64], FloatArray]:
    s = np.arange(n_samples) * (n_control / n_samples)
    span = np.floor(s).astype(np.int64)
    return span, s - span


@lru_cache(maxsize=64)
def _basis(n_control: int, n_samples: int) -> tuple[FloatArray, FloatArray]:
    """``(U, dU)``: position and parameter-derivative basis matrices, each ``(K, N)``."""
    if n_control < MIN_CONTROL_POINTS:
        raise ValueError(f"a closed quadratic B-spline needs at least {MIN_CONTROL_POINTS} control points")
    if n_samples < 1:
        raise ValueError("need at least one sample")
    span, t = _spans(n_control, n_samples)
    U = np.zeros((n_samples, n_control))
    dU = np.zeros((n_samples, n_control))
    rows = np.arange(n_samples)
    weights = (0.5 * (1 - t) ** 2, 0.5 + t - t**2, 0.5 * t**2)
    dweights = (t - 1.0, 1.0 - 2.0 * t, t)
    for k in range(3):
        cols = (span + k) % n_control
        np.add.at(U, (rows, cols), weights[k])
        np.add.at(dU, (rows, cols), dweights[k])
    U.setflags(write=False)
    dU.setflags(write=False)
    return U, dU


def basis_matrix(n_control: int, n_samples: int) -> FloatArray:
    """The ``(K, N)`` matrix ``U`` with ``samples = U @ Q``; each row sums to 1."""
    return _basis(n_control, n_samples)[0]


def derivative_matrix(n_control: int, n_samples: int) -> FloatArray:
    """The ``(K, N)`` matrix ``dU`` with ``tangents = dU @ Q`` (derivative in the spline parameter)."""
    return _basis(n_control, n_samples)[1]


def signed_area(points: ArrayLike) -> float:
    """Shoelace area of a closed polygon in image axes: positive when it runs clockwise on screen.

    With y pointing down, a loop that looks clockwise to a viewer has positive area here.
    """
    P = np.asarray(points, dtype=float)
    x, y = P[:, 0], P[:, 1]
    cross = np.empty(len(P))  # x_i y_(i+1) - x_(i+1) y_i by slices: np.roll's copies took two thirds of the time
    cross[:-1] = x[:-1] * y[1:] - x[1:] * y[:-1]
    cross[-1] = x[-1] * y[0] - x[0] * y[-1]
    return 0.5 * float(np.sum(cross))


@dataclass(frozen=True, slots=True)
class Samples:
    """``K`` contour samples: ``points`` and unit outward ``normals``, both ``(K, 2)`` pixels."""

    points: FloatArray
    normals: FloatArray


class Contour:
    """A closed quadratic B-spline with ``N`` control points (immutable)."""

    __slots__ = ("control_points",)

    def __init__(self, control_points: ArrayLike) -> None:
        Q = np.array(control_points, dtype=float)
        if Q.ndim != 2 or Q.shape[1] != 2:
            raise ValueError(f"control points must have shape (N, 2), got {Q.shape}")
        if Q.shape[0] < MIN_CONTROL_POINTS:
            raise ValueError(f"need at least {MIN_CONTROL_POINTS} control points, got {Q.shape[0]}")
        if not np.all(np.isfinite(Q)):
            raise ValueError("control points must be finite")
        Q.setflags(write=False)
        self.control_points: FloatArray = Q

    @property
    def n(self) -> int:
        return self.control_points.shape[0]

    def centroid(self) -> FloatArray:
        """Mean of the control points (paper A.7)."""
        return self.control_points.mean(axis=0)

    def orientation(self) -> int:
        """+1 if the control polygon runs clockwise on screen (positive :func:`signed_area`), else -1."""
        return 1 if signed_area(self.control_points) >= 0 else -1

    def points(self, n_samples: int) -> FloatArray:
        """``K`` points uniformly spaced in the spline parameter, shape ``(K, 2)``."""
        return basis_matrix(self.n, n_samples) @ self.control_points

    def sample(self, n_samples: int) -> Samples:
        """Points and unit outward normals at ``K`` uniformly spaced parameter values."""
        U, dU = _basis(self.n, n_samples)
        pts = U @ self.control_points
        tangent = dU @ self.control_points
        norm = np.sqrt(tangent[:, 0] * tangent[:, 0] + tangent[:, 1] * tangent[:, 1])
        if norm.min() < 1e-12:
            raise ValueError("degenerate contour: zero tangent at a sample")
        tangent /= norm[:, None]
        # For a loop clockwise on screen (y down), the outward normal is the tangent turned by
        # -90 degrees on screen: (tx, ty) -> (ty, -tx).
        sign = float(self.orientation())
        normals = tangent[:, ::-1] * np.array([sign, -sign])
        return Samples(points=pts, normals=normals)

    def transformed(self, A: ArrayLike, t: ArrayLike = (0.0, 0.0), about: ArrayLike | None = None) -> Contour:
        """The contour mapped by ``x -> about + A (x - about) + t``; ``about`` defaults to the centroid."""
        c = self.centroid() if about is None else np.asarray(about, dtype=float)
        Q = (self.control_points - c) @ np.asarray(A, dtype=float).T + c + np.asarray(t, dtype=float)
        return Contour(Q)

    def reversed(self) -> Contour:
        """The same curve run the other way round."""
        return Contour(self.control_points[::-1])

    def shifted(self, k: int) -> Contour:
        """The same curve with its control points renumbered to start ``k`` places later."""
        return Contour(np.roll(self.control_points, -k, axis=0))

    def __repr__(self) -> str:
        c = self.centroid()
        return f"Contour(n={self.n}, centroid=({c[0]:.2f}, {c[1]:.2f}))"


def fit_control_points(points: ArrayLike, n_control: int) -> Contour:
    """Least-squares closed B-spline with ``n_control`` points through a dense closed polyline.

    The polyline is resampled uniformly in arc length to ``max(8 N, len)`` points, which are assigned
    uniformly spaced parameters; the control points then solve ``U Q = points`` in least squares.
    """
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 2 or P.shape[0] < 3:
        raise ValueError("need a closed polyline of at least 3 points, shape (M, 2)")
    closed = np.vstack([P, P[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = cum[-1]
    if total <= 0:
        raise ValueError("degenerate polyline: zero length")
    m = max(8 * n_control, P.shape[0])
    s = np.arange(m) * total / m
    resampled = np.column_stack([np.interp(s, cum, closed[:, 0]), np.interp(s, cum, closed[:, 1])])
    U = basis_matrix(n_control, m)
    Q, *_ = np.linalg.lstsq(U, resampled, rcond=None)
    return Contour(Q)
