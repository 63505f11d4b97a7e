"""Full perspective ground truth for tests: a planar object, a camera pose, exact rigid motion.

Nothing here uses the affine camera or the first-order relations of ``daemon.control.geometry``: the
object is a set of points in its own frame ``o`` (the plane ``z_o = 0``, origin at the point the
camera fixates), the camera moves by the exact exponential of a constant body twist, and points are
projected with the full pinhole :func:`protocol.frames.project`. The tests compare the first-order
relations against what this produces.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import expm

from protocol.frames import Intrinsics, plane_from_normal, project, skew, transform

FloatArray = NDArray[np.float64]

INTRINSICS = Intrinsics.from_fov(640, 480, 50.0)
"""A VGA camera with a 50-degree vertical field of view (f about 515 px)."""


def gradient_of(slant_deg: float, tilt_deg: float) -> tuple[float, float]:
    """Depth gradient ``(p, q)`` of a plane with the given slant and tilt (tilt 0 = depth grows with X)."""
    g = np.tan(np.radians(slant_deg))
    return float(g * np.cos(np.radians(tilt_deg))), float(g * np.sin(np.radians(tilt_deg)))


def object_pose(slant_deg: float, tilt_deg: float, d: float, spin_deg: float = 0.0) -> FloatArray:
    """``cTo``: object frame origin on the optical axis at depth ``d``, object plane ``z_o = 0`` slanted.

    The object's ``z_o`` axis is the plane normal pointing away from the camera; ``spin_deg`` turns
    the object about that normal so that the shape is not aligned with the tilt direction.
    """
    p, q = gradient_of(slant_deg, tilt_deg)
    z_o = np.array([-p, -q, 1.0]) / np.sqrt(1.0 + p * p + q * q)
    x_o = np.array([1.0, 0.0, 0.0]) - z_o[0] * z_o
    x_o /= np.linalg.norm(x_o)
    y_o = np.cross(z_o, x_o)
    spin = np.radians(spin_deg)
    x_s = np.cos(spin) * x_o + np.sin(spin) * y_o
    y_s = np.cross(z_o, x_s)
    return transform(np.column_stack([x_s, y_s, z_o]), [0.0, 0.0, d])


def blob(n: int, size: float) -> FloatArray:
    """``(n, 3)`` points of a closed planar outline of diameter about ``size`` (m) in the object frame.

    The radius carries a third harmonic, so the outline is not centrally symmetric (a symmetric one
    would hide the odd-order perspective terms); the points' mean is the origin, the fixated point.
    """
    theta = 2.0 * np.pi * np.arange(n) / n
    r = 0.5 * size * (1.0 + 0.25 * np.cos(3.0 * theta + 0.4)) * np.array([[1.0], [0.7]])
    P = np.column_stack([r[0] * np.cos(theta), r[1] * np.sin(theta), np.zeros(n)])
    return P - P.mean(axis=0)


def ellipse(n: int, size: float) -> FloatArray:
    """``(n, 3)`` points of a centrally symmetric ellipse, axes ``size`` and ``0.7 size`` (m), centred at the origin."""
    theta = 2.0 * np.pi * np.arange(n) / n
    return np.column_stack([0.5 * size * np.cos(theta), 0.35 * size * np.sin(theta), np.zeros(n)])


def twist_matrix(V: ArrayLike, W: ArrayLike) -> FloatArray:
    """The 4x4 matrix of the body twist ``(V, W)``: ``d/dt wTc = wTc @ twist_matrix(V, W)``."""
    T = np.zeros((4, 4))
    T[:3, :3] = skew(W)
    T[:3, 3] = np.asarray(V, dtype=float)
    return T


def move_camera(cTo: ArrayLike, V: ArrayLike, W: ArrayLike, dt: float) -> FloatArray:
    """The object pose seen from the camera after it moved with the constant twist ``(V, W)`` for ``dt``.

    ``c0Tc1 = expm(dt * twist)`` exactly, so ``c1To = inv(c0Tc1) @ c0To``.
    """
    c0Tc1 = expm(dt * twist_matrix(V, W))
    return np.linalg.solve(c0Tc1, np.asarray(cTo, dtype=float))


def in_camera(cTo: ArrayLike, P_o: ArrayLike) -> FloatArray:
    """``(N, 3)`` camera-frame coordinates of object points ``P_o`` ``(N, 3)``."""
    T = np.asarray(cTo, dtype=float)
    return np.asarray(P_o, dtype=float) @ T[:3, :3].T + T[:3, 3]


def image(cTo: ArrayLike, P_o: ArrayLike, intr: Intrinsics = INTRINSICS) -> FloatArray:
    """``(N, 2)`` pixel positions of object points under full perspective."""
    return project(in_camera(cTo, P_o), intr)


def plane_of(cTo: ArrayLike) -> FloatArray:
    """``(p, q, d)`` of the object plane ``z_o = 0`` in the camera frame."""
    T = np.asarray(cTo, dtype=float)
    return np.array(plane_from_normal(T[:3, 2], T[:3, 3]))


def affine_lstsq(src: ArrayLike, dst: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """``(A, t)`` minimising ``sum |dst - (A src + t)|^2``, one joint 6-parameter solve.

    Written independently of :mod:`daemon.vision.affine` (which centres first): the centroid motion
    is ``mean(dst) - mean(src)``, and ``A`` is the same in both.
    """
    S = np.asarray(src, dtype=float)
    D = np.asarray(dst, dtype=float)
    X = np.column_stack([S, np.ones(len(S))])
    sol, *_ = np.linalg.lstsq(X, D, rcond=None)
    return sol[:2].T, sol[2]


def measured_motion(
    cTo: ArrayLike, P_o: ArrayLike, V: ArrayLike, W: ArrayLike, dt: float, intr: Intrinsics = INTRINSICS
) -> tuple[FloatArray, FloatArray]:
    """``(M, c_dot)``: ``(A - I) / dt`` of the image contour over the move, and its centroid speed (px/s)."""
    x0 = image(cTo, P_o, intr)
    x1 = image(move_camera(cTo, V, W, dt), P_o, intr)
    A, _ = affine_lstsq(x0, x1)
    return (A - np.eye(2)) / dt, (x1.mean(axis=0) - x0.mean(axis=0)) / dt
