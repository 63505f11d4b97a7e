"""The camera mount's rotation measured from the image: pure turns about the believed camera axes.

A camera turned about its own centre sees the scene move by the homography ``K R^T K^-1``, whatever
the scene's depth: so a turn tells the rotation the camera really made, and the focal length with
it, without a plane estimate or a calibrated camera (the principal point is taken at the image
centre; the turn is about the believed centre, and a mount's translation a few millimetres off
moves the camera by that much, which at half a metre the image hardly shows). Commanded about an
axis ``e`` of the camera frame the controller *believes*, the camera turns about ``R e`` in its
true frame, ``R`` the rotation between the two: two turns about different axes fix ``R``
(:func:`mount_rotation`). The hand-eye transform the controller should believe is then
:func:`corrected_hand_eye`.

Why it matters: the camera twist the controller commands and reads from the joints is rotated by
``R``; fixation (5) then leaves the contour's centroid drifting in proportion to the speed, and the
plane estimator reads the invariants through the wrong twist. On ``python -m sim sweep``, 5 degrees
of it cost 0.4 s of the median time to hold (5.3 s; 4.9 s with it exact or 2 degrees off). Read
from the centroid's drift during a positioning instead, the rotation could not be told from the
plane estimate's own error (fitted offline over whole runs: 7 to 14 degrees for 3 to 5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

FloatArray = NDArray[np.float64]


def turn_between_views(before: ArrayLike, after: ArrayLike, centre: ArrayLike,
                       f_guess: float) -> tuple[FloatArray, float]:
    """The rotation vector (3,) (rad, camera frame) the camera turned by between two views of the
    same points ``before`` and ``after`` (N, 2) px, and the focal length (px) that explains it,
    from a least-squares fit of ``K R^T K^-1`` with the principal point at ``centre``, started at
    ``f_guess`` and no turn. ``ValueError`` if the points cannot tell it (fewer than 4, or a fit
    that does not converge to a positive focal length)."""
    a = np.asarray(before, dtype=float)
    b = np.asarray(after, dtype=float)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 2 or len(a) < 4:
        raise ValueError(f"need two (N >= 4, 2) point sets, got {a.shape} and {b.shape}")
    c = np.asarray(centre, dtype=float)
    ones = np.ones((len(a), 1))

    def residual(x: FloatArray) -> FloatArray:
        f = x[3]
        K = np.array([[f, 0.0, c[0]], [0.0, f, c[1]], [0.0, 0.0, 1.0]])
        K_inv = np.array([[1.0 / f, 0.0, -c[0] / f], [0.0, 1.0 / f, -c[1] / f], [0.0, 0.0, 1.0]])
        h = np.hstack([a, ones]) @ (K @ Rotation.from_rotvec(x[:3]).as_matrix().T @ K_inv).T
        return (h[:, :2] / h[:, 2:] - b).ravel()

    fit = least_squares(residual, np.r_[0.0, 0.0, 0.0, float(f_guess)], x_scale=np.r_[0.1, 0.1, 0.1, f_guess])
    if not fit.success or not fit.x[3] > 0.0:
        raise ValueError(f"the turn does not fit the points ({fit.message})")
    return fit.x[:3].copy(), float(fit.x[3])


def mount_rotation(commanded: ArrayLike, measured: ArrayLike) -> FloatArray:
    """The rotation ``R`` (3, 3) that best takes the ``commanded`` turn axes (K, 3, believed camera
    frame) onto the ``measured`` ones (true camera frame), in least squares over unit vectors
    (Kabsch). Needs two axes that are not parallel."""
    C = np.asarray(commanded, dtype=float)
    M = np.asarray(measured, dtype=float)
    C = C / np.linalg.norm(C, axis=1, keepdims=True)
    M = M / np.linalg.norm(M, axis=1, keepdims=True)
    if np.linalg.matrix_rank(C, tol=1e-6) < 2:
        raise ValueError("the turns must be about two axes that are not parallel")
    U, _, Vt = np.linalg.svd(M.T @ C)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def corrected_hand_eye(fTc: ArrayLike, R: ArrayLike) -> FloatArray:
    """The hand-eye transform to believe once the turns showed the true camera frame rotated by ``R``
    from the believed one (a vector's true coordinates are ``R`` times its believed ones): its
    rotation ``fRc R^T``, its translation kept (a turn about the camera's centre does not tell it)."""
    T = np.array(fTc, dtype=float)
    T[:3, :3] = T[:3, :3] @ np.asarray(R, dtype=float).T
    return T


@dataclass(frozen=True, slots=True)
class HandEyeMeasurement:
    """What the turns told: ``rotation`` (3, 3) from the believed camera frame to the true one, the
    focal length (px) each turn implied, and the measured axes' spread about the fitted rotation
    (degrees: how far apart the turns disagree)."""

    rotation: FloatArray
    focal_px: tuple[float, ...]
    spread_deg: float

    @property
    def angle_deg(self) -> float:
        return float(np.degrees(np.linalg.norm(Rotation.from_matrix(self.rotation).as_rotvec())))

    @property
    def axis(self) -> FloatArray:
        """The unit axis (believed camera frame) of the rotation; x if there is none."""
        w = Rotation.from_matrix(self.rotation).as_rotvec()
        n = float(np.linalg.norm(w))
        return w / n if n > 0.0 else np.array([1.0, 0.0, 0.0])


def measure_mount(turns: list[tuple[FloatArray, FloatArray, FloatArray]], centre: ArrayLike,
                  f_guess: float) -> HandEyeMeasurement:
    """:class:`HandEyeMeasurement` from ``turns``, each ``(commanded axis (3,) scaled by its signed
    angle, points before (N, 2), points after (N, 2))``."""
    commanded, measured, focal = [], [], []
    for axis, before, after in turns:
        w, f = turn_between_views(before, after, centre, f_guess)
        commanded.append(np.asarray(axis, dtype=float))
        measured.append(w)
        focal.append(f)
    R = mount_rotation(commanded, measured)
    C = np.array(commanded) / np.linalg.norm(commanded, axis=1, keepdims=True)
    M = np.array(measured) / np.linalg.norm(measured, axis=1, keepdims=True)
    spread = float(np.degrees(np.max(np.arccos(np.clip(np.sum((C @ R.T) * M, axis=1), -1.0, 1.0)))))
    return HandEyeMeasurement(rotation=R, focal_px=tuple(focal), spread_deg=spread)
