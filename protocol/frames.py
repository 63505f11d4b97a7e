"""Frames and signs, fixed once for the whole project.

Every other module takes these conventions from here; the test in ``tests/protocol/test_frames.py``
checks them against an independent construction.

Camera frame ``c`` (OpenCV): X right, Y down, Z along the optical axis, away from the camera.

Image: x right, y down, in pixels. A pinhole camera with focal length ``f`` (pixels) and principal
point ``(cx, cy)`` maps a point ``(X, Y, Z)`` of the camera frame to ``x = f X / Z + cx``,
``y = f Y / Z + cy``. The affine camera of the paper is the first-order expansion of this map about
the fixated point; since an affine motion matrix ``M`` is the same in pixels and in normalized
coordinates (the two differ by a scaling and a shift), nothing in the control law needs ``f``.

Twist: a camera twist ``(V, W)`` is the camera's own linear velocity ``V`` (m/s) and angular velocity
``W`` (rad/s), both expressed in the camera frame. The scene is static, so a point ``P`` fixed in the
world moves in the camera frame as ``dP/dt = -V - W x P``.

Object plane: ``Z = p X + q Y + d`` in the camera frame; ``d`` is the depth of the plane on the optical
axis (the fixated point, under fixation), ``p`` and ``q`` its depth gradient. Its normal, pointing
from the plane towards the camera, is ``(p, q, -1) / sqrt(1 + p^2 + q^2)``.

Poses: ``aTb`` is a 4x4 homogeneous transform taking coordinates in frame ``b`` to frame ``a``
(robotics-toolbox style): ``P_a = aTb @ P_b``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """Pinhole intrinsics in pixels: focal length ``f`` and principal point ``(cx, cy)``."""

    f: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def from_fov(cls, width: int, height: int, fov_y_deg: float) -> Intrinsics:
        """Square pixels, principal point at the image centre, vertical field of view ``fov_y_deg``."""
        f = 0.5 * height / np.tan(np.radians(fov_y_deg) / 2.0)
        return cls(f=float(f), cx=width / 2.0, cy=height / 2.0, width=width, height=height)

    @property
    def centre(self) -> FloatArray:
        return np.array([self.cx, self.cy])


def project(points_c: ArrayLike, intr: Intrinsics) -> FloatArray:
    """Full perspective projection of ``(..., 3)`` camera-frame points to ``(..., 2)`` pixels."""
    P = np.asarray(points_c, dtype=float)
    Z = P[..., 2:3]
    if np.any(Z <= 0):
        raise ValueError("point behind the camera (Z <= 0)")
    return intr.f * P[..., :2] / Z + intr.centre


def plane_from_normal(n_c: ArrayLike, point_c: ArrayLike) -> tuple[float, float, float]:
    """``(p, q, d)`` of the plane through ``point_c`` with normal ``n_c`` (camera frame, any sign)."""
    n = np.asarray(n_c, dtype=float)
    P0 = np.asarray(point_c, dtype=float)
    if abs(n[2]) < 1e-12:
        raise ValueError("plane contains the optical axis direction: no depth gradient form")
    # n . (P - P0) = 0 with P = (X, Y, pX + qY + d)
    p = -n[0] / n[2]
    q = -n[1] / n[2]
    d = float(n @ P0) / n[2]
    return float(p), float(q), float(d)


def plane_normal(p: float, q: float) -> FloatArray:
    """Unit normal of ``Z = pX + qY + d`` pointing from the plane towards the camera."""
    n = np.array([p, q, -1.0])
    return n / np.linalg.norm(n)


def slant_deg(p: float, q: float) -> float:
    """Angle between the optical axis and the plane normal (0 for a fronto-parallel plane)."""
    return float(np.degrees(np.arctan(np.hypot(p, q))))


def skew(w: ArrayLike) -> FloatArray:
    """The matrix ``[w]x`` with ``[w]x @ v == cross(w, v)``."""
    x, y, z = np.asarray(w, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rot_x(a: float) -> FloatArray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> FloatArray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> FloatArray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def transform(R: ArrayLike, t: ArrayLike) -> FloatArray:
    """4x4 homogeneous transform from a rotation and a translation."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=float)
    T[:3, 3] = np.asarray(t, dtype=float)
    return T


def inv_transform(aTb: ArrayLike) -> FloatArray:
    """``bTa`` from ``aTb``, without a general matrix inverse."""
    T = np.asarray(aTb, dtype=float)
    R, t = T[:3, :3], T[:3, 3]
    return transform(R.T, -R.T @ t)


def twist_to_frame(aRb: ArrayLike, V_b: ArrayLike, W_b: ArrayLike, r_a: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Express a twist given in frame ``b`` (velocity of ``b``'s origin) in frame ``a``.

    ``r_a`` is the vector, in frame ``a``, from the point whose velocity is wanted to the origin of
    ``b``; the returned linear velocity is that of the point ``origin_b - r_a``. With ``r_a = 0`` it is
    a plain rotation of both vectors.
    """
    R = np.asarray(aRb, dtype=float)
    W_a = R @ np.asarray(W_b, dtype=float)
    V_a = R @ np.asarray(V_b, dtype=float) - np.cross(W_a, np.asarray(r_a, dtype=float))
    return V_a, W_a
