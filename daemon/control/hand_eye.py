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


@dataclass(frozen=True, slots=True)
class Turns:
    """What turns' pairs of views tell: the rotation vector (3,) the camera turned by in each
    (rad, its own frame), and the focal length (px) and radial distortion ``k1`` that explain them."""

    rotvecs: FloatArray
    focal_px: float
    k1: float


def _radial(points: FloatArray, centre: FloatArray, f: float, k1: float, inverse: bool = False) -> FloatArray:
    """``x_d = x_u (1 + k1 r^2)`` in coordinates normalised by ``f`` about ``centre``, or (``inverse``)
    its inverse by fixed-point iteration (8 steps: within 1e-9 for ``|k1| r^2`` up to 0.1)."""
    x = (points - centre) / f
    if not inverse:
        return centre + f * x * (1.0 + k1 * np.sum(x * x, axis=1, keepdims=True))
    u = x.copy()
    for _ in range(8):
        u = x / (1.0 + k1 * np.sum(u * u, axis=1, keepdims=True))
    return centre + f * u


K1_PRIOR = 0.1
"""The spread of lenses' radial distortion ``k1`` the fit assumes before the points tell it (a
prior at 0): where the contour is small and near the centre the points hardly tell ``k1``, and a
free one traded against the turns. On the printed scene's goal 0.98 m away the mount came out 1.8
degrees off with ``k1`` free, 0.4 with no lens fitted, 0.8 with this prior; through the faulty
camera's lens (``k1 = -0.12``) 0.78 degrees in the median with no lens fitted, 0.59 free, 0.60
with the prior (``python -m sim sweep --hand-eye-check``)."""

POINT_NOISE_PX = 0.1
"""The tracked points' noise (px) the prior on ``k1`` is weighed against."""


def turns_between_views(views: list[tuple[ArrayLike, ArrayLike]], centre: ArrayLike, f_guess: float) -> Turns:
    """The :class:`Turns` of ``views``, pairs of the same points before and after a turn ((N, 2)
    px each): one least-squares fit of ``K R_i^T K^-1`` for every turn ``i`` with the principal
    point at ``centre`` and one lens (``f``, radial ``k1``) for all, started at ``f_guess``, no turn
    and no distortion. The lens is fitted because no one told it: 0.12 of ``k1`` left out tilts the
    axes read by 0.8 degrees. ``ValueError`` if the points cannot tell it (a pair with fewer than 5
    points, or a fit that does not converge to a positive focal length)."""
    pairs = [(np.asarray(a, dtype=float), np.asarray(b, dtype=float)) for a, b in views]
    for a, b in pairs:
        if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 2 or len(a) < 5:
            raise ValueError(f"need two (N >= 5, 2) point sets a turn, got {a.shape} and {b.shape}")
    c = np.asarray(centre, dtype=float)
    n = len(pairs)

    def residual(x: FloatArray) -> FloatArray:
        f, k1 = x[3 * n], x[3 * n + 1]
        K = np.array([[f, 0.0, c[0]], [0.0, f, c[1]], [0.0, 0.0, 1.0]])
        K_inv = np.array([[1.0 / f, 0.0, -c[0] / f], [0.0, 1.0 / f, -c[1] / f], [0.0, 0.0, 1.0]])
        out = []
        for i, (a, b) in enumerate(pairs):
            H = K @ Rotation.from_rotvec(x[3 * i:3 * i + 3]).as_matrix().T @ K_inv
            h = np.hstack([_radial(a, c, f, k1, inverse=True), np.ones((len(a), 1))]) @ H.T
            out.append((_radial(h[:, :2] / h[:, 2:], c, f, k1) - b).ravel())
        out.append(np.array([k1 * POINT_NOISE_PX / K1_PRIOR]))
        return np.concatenate(out)

    fit = least_squares(residual, np.r_[np.zeros(3 * n), float(f_guess), 0.0],
                        x_scale=np.r_[np.full(3 * n, 0.1), f_guess, 0.1])
    if not fit.success or not fit.x[3 * n] > 0.0:
        raise ValueError(f"the turns do not fit the points ({fit.message})")
    return Turns(rotvecs=fit.x[:3 * n].reshape(n, 3).copy(), focal_px=float(fit.x[3 * n]), k1=float(fit.x[3 * n + 1]))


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
    lens that explains them (focal length in px, radial ``k1``), and the measured axes' spread about
    the fitted rotation (degrees: how far apart the turns disagree)."""

    rotation: FloatArray
    focal_px: float
    k1: float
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
    commanded = np.array([np.asarray(axis, dtype=float) for axis, _, _ in turns])
    seen = turns_between_views([(before, after) for _, before, after in turns], centre, f_guess)
    R = mount_rotation(commanded, seen.rotvecs)
    C = commanded / np.linalg.norm(commanded, axis=1, keepdims=True)
    M = seen.rotvecs / np.linalg.norm(seen.rotvecs, axis=1, keepdims=True)
    spread = float(np.degrees(np.max(np.arccos(np.clip(np.sum((C @ R.T) * M, axis=1), -1.0, 1.0)))))
    return HandEyeMeasurement(rotation=R, focal_px=seen.focal_px, k1=seen.k1, spread_deg=spread)
