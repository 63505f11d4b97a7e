"""Affine fit between two contours and the differential invariants (paper A.2, A.3, A.5 to A.7)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class AffineFit:
    """``dst ~ dst_centroid + A (src - src_centroid)``; ``rms`` is the residual per point (pixels)."""

    A: FloatArray
    src_centroid: FloatArray
    dst_centroid: FloatArray
    rms: float


def fit_affine(src: ArrayLike, dst: ArrayLike) -> AffineFit:
    """Least-squares 2x2 ``A`` between homologous point sets (A.6), centroids as means (A.7).

    ``src`` and ``dst`` are ``(N, 2)`` arrays of corresponding points, usually control points.
    """
    S = np.asarray(src, dtype=float)
    D = np.asarray(dst, dtype=float)
    if S.shape != D.shape or S.ndim != 2 or S.shape[1] != 2:
        raise ValueError(f"need two (N, 2) arrays of equal shape, got {S.shape} and {D.shape}")
    if S.shape[0] < 3:
        raise ValueError("an affine fit needs at least 3 points")
    cs = S.mean(axis=0)
    cd = D.mean(axis=0)
    Sc = S - cs
    Dc = D - cd
    G = Sc.T @ Sc
    if np.linalg.cond(G) > 1e12:
        raise ValueError("source points are collinear: the affine map is undetermined")
    A = np.linalg.solve(G, Sc.T @ Dc).T
    resid = Dc - Sc @ A.T
    rms = float(np.sqrt(np.mean(np.sum(resid**2, axis=1))))
    return AffineFit(A=A, src_centroid=cs, dst_centroid=cd, rms=rms)


def invariants_of(M: ArrayLike) -> FloatArray:
    """``(div, curl, def1, def2)`` of a 2x2 motion matrix (A.3)."""
    m = np.asarray(M, dtype=float)
    return np.array([m[0, 0] + m[1, 1], m[1, 0] - m[0, 1], m[0, 0] - m[1, 1], m[1, 0] + m[0, 1]])


def matrix_of(invariants: ArrayLike) -> FloatArray:
    """The 2x2 motion matrix with the given ``(div, curl, def1, def2)``: the inverse of :func:`invariants_of`."""
    div, curl, def1, def2 = np.asarray(invariants, dtype=float)
    return 0.5 * np.array([[div + def1, def2 - curl], [def2 + curl, div - def1]])
