"""Affine camera fixating a plane: image invariants from the camera twist, and back (paper 5 to 8).

Frames and signs are those of :mod:`protocol.frames`. Derivation (normalized image coordinates
``u = X/Z, v = Y/Z``, static scene, ``dP/dt = -V - W x P``, plane ``1/Z = (1 - p u - q v) / d``):

    du/dt = (-Vx + u Vz) / Z + u v Wx - (1 + u^2) Wy + v Wz
    dv/dt = (-Vy + v Vz) / Z + (1 + v^2) Wx - u v Wy - u Wz

To first order about the fixated point ``u = v = 0``:

    du/dt = -Vx/d - Wy + u (Vz + p Vx)/d + v (q Vx/d + Wz)
    dv/dt = -Vy/d + Wx + u (p Vy/d - Wz) + v (Vz + q Vy)/d

The constant term vanishes (fixation, (4)) when ``Wx = Vy/d`` and ``Wy = -Vx/d``: relation (5). The
linear part is the motion matrix ``M``, whose invariants are

    div  = (2 Vz + p Vx + q Vy) / d
    curl = -2 Wz + (p Vy - q Vx) / d
    def1 = (p Vx - q Vy) / d
    def2 = (q Vx + p Vy) / d

that is (6) and (7) with the factor ``1/d`` on the ``p`` and ``q`` terms that the printed equations
drop, and (8) as printed. ``M`` is the same in pixels, so ``f`` is not needed.

Inverting: (8) gives ``(Vx, Vy)`` through the matrix ``[[p, -q], [q, p]] / d`` whose determinant
``(p^2 + q^2) / d^2`` vanishes for a fronto-parallel plane; there the inverse is damped.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

DEFAULT_SLANT_DAMPING = np.tan(np.radians(3.0))
"""Damping of the (8) inversion, as a depth gradient: about a 3-degree slant."""


def motion_matrix_from_twist(V: ArrayLike, W: ArrayLike, p: float, q: float, d: float) -> FloatArray:
    """First-order motion matrix ``M`` (1/s) of the fixated plane's image under twist ``(V, W)``."""
    Vx, Vy, Vz = np.asarray(V, dtype=float)
    Wz = float(np.asarray(W, dtype=float)[2])
    return np.array([[(Vz + p * Vx) / d, q * Vx / d + Wz], [p * Vy / d - Wz, (Vz + q * Vy) / d]])


def invariants_from_twist(V: ArrayLike, W: ArrayLike, p: float, q: float, d: float) -> FloatArray:
    """``(div, curl, def1, def2)`` (1/s) for an affine camera fixating the plane ``Z = pX + qY + d``.

    ``V`` (m/s) and ``W`` (rad/s) are the camera twist in the camera frame; ``d`` in metres. Only
    ``V`` and ``Wz`` enter: ``Wx`` and ``Wy`` move the centroid, which fixation holds still.
    """
    Vx, Vy, Vz = np.asarray(V, dtype=float)
    Wz = float(np.asarray(W, dtype=float)[2])
    return np.array(
        [
            (2.0 * Vz + p * Vx + q * Vy) / d,
            -2.0 * Wz + (p * Vy - q * Vx) / d,
            (p * Vx - q * Vy) / d,
            (q * Vx + p * Vy) / d,
        ]
    )


def fixation_rates(V: ArrayLike, d: float) -> FloatArray:
    """``(Wx, Wy)`` that keep the fixated point still in the image under translation ``V`` (5)."""
    Vx, Vy, _ = np.asarray(V, dtype=float)
    return np.array([Vy / d, -Vx / d])


def perspective_rates(V: ArrayLike, p: float, q: float, d: float, rho_over_f: float) -> FloatArray:
    """``dh/dt`` (1/s) of the perspective terms of the contour under a fixating translation ``V``.

    Second order of the motion field above: the quadratic terms are those of a homography
    ``x -> x / (1 + h . x)``, with ``dh/dt = (Vz (p, q) - (Vx, Vy)) / d`` in normalized coordinates
    when ``(Wx, Wy)`` fixate. The tracker's ``h`` (:class:`daemon.vision.tracker.ProjectiveShapeSpace`)
    is per rms radius ``rho`` (px), so it is that times ``rho / f``. Unlike (8), it does not vanish for
    a fronto-parallel plane: lateral translation always shows in perspective, with weight ``rho / f``.
    """
    Vx, Vy, Vz = np.asarray(V, dtype=float)
    return rho_over_f * (Vz * np.array([p, q]) - np.array([Vx, Vy])) / d


def twist_from_invariants(
    invariants: ArrayLike,
    p: float,
    q: float,
    d: float,
    slant_damping: float = DEFAULT_SLANT_DAMPING,
    perspective: tuple[ArrayLike, float, float] | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Camera twist ``(V, W)`` producing the invariants, with the fixation rotations (5) included.

    Damped least squares on (8): ``(Vx, Vy) = d [[p, q], [-q, p]] (def1, def2) / (p^2 + q^2 + lambda^2)``
    with ``lambda = slant_damping``; exact when ``lambda = 0`` and the plane is slanted.

    With ``perspective = (dh_dt, rho_over_f, weight)`` the wanted rates of the perspective terms join
    the least squares, two equations of :func:`perspective_rates` beside the two of (8), in the same
    units (relative displacement at the rms radius per second) times ``weight = w``. (6) stays exact:
    with ``Vz = (d div - g . V) / 2``, ``g = (p, q)``, the perspective equations read
    ``-(k / d) B V = dh_dt - k div g / 2`` with ``B = I + g g^T / 2`` and ``k = rho / f``, and

        V = d (G^T G + lambda^2 I + w^2 k^2 B^T B)^-1 (G^T (def1, def2) - w^2 k B^T (dh_dt - k div g / 2))

    for the lateral ``V = (Vx, Vy)``, ``G = [[p, -q], [q, p]]``. It is regular at ``p = q = 0``, where
    (8) says nothing and perspective steers alone. ``w > 1`` trusts perspective over (8), whose ``p, q``
    are only estimates and whose signal is of second order near the normal.
    """
    div, curl, def1, def2 = np.asarray(invariants, dtype=float)
    if d <= 0:
        raise ValueError(f"depth d must be positive, got {d}")
    g = np.array([p, q])
    normal = (p * p + q * q + slant_damping * slant_damping) * np.eye(2)  # G^T G + lambda^2 I
    rhs = np.array([p * def1 + q * def2, -q * def1 + p * def2])  # G^T (def1, def2)
    if perspective is not None:
        dh_dt, k, w = np.asarray(perspective[0], dtype=float), float(perspective[1]), float(perspective[2])
        B = np.eye(2) + 0.5 * np.outer(g, g)
        normal = normal + (w * k) ** 2 * B.T @ B
        rhs = rhs - w * w * k * B.T @ (dh_dt - 0.5 * k * div * g)
    if np.linalg.det(normal) <= 0:
        raise ValueError("fronto-parallel plane with no damping: lateral translation undetermined")
    Vx, Vy = d * np.linalg.solve(normal, rhs)
    Vz = 0.5 * (d * div - p * Vx - q * Vy)
    Wz = 0.5 * ((p * Vy - q * Vx) / d - curl)
    Wx, Wy = fixation_rates((Vx, Vy, Vz), d)
    return np.array([Vx, Vy, Vz]), np.array([Wx, Wy, Wz])


def plane_rates(V: ArrayLike, W: ArrayLike, p: float, q: float, d: float) -> FloatArray:
    """``(dp/dt, dq/dt, dd/dt)`` of the plane seen from a camera moving with ``(V, W)``.

    Exact for a static plane (derived from ``m = (-p, -q, 1)/d``, ``dm/dt = m x W + (m . V) m``);
    with fixation it reduces to (9) plus the second-order slant terms the paper drops:
    ``dd/dt = -Vz``, ``dp/dt = q Wz - (1 + p^2) Vx/d - p q Vy/d``, ``dq/dt = -p Wz - (1 + q^2) Vy/d - p q Vx/d``.
    """
    Vx, Vy, Vz = np.asarray(V, dtype=float)
    Wx, Wy, Wz = np.asarray(W, dtype=float)
    dd = d * (p * Wy - q * Wx) + p * Vx + q * Vy - Vz
    dp = q * Wz + (1.0 + p * p) * Wy - p * q * Wx
    dq = -p * Wz - (1.0 + q * q) * Wx + p * q * Wy
    return np.array([dp, dq, dd])
