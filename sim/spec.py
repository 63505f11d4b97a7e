"""The errors between two camera views of a target, from ground-truth poses."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation


def pose_errors(oTc_achieved: ArrayLike, oTc_goal: ArrayLike) -> dict[str, float]:
    """How far a camera pose is from the goal, both in the target frame.

    ``orientation_deg``: angle between the two optical axes; ``roll_deg``: the signed rotation about
    the goal's optical axis left after turning the achieved camera by the smallest rotation that
    aligns its optical axis with the goal's (positive: the achieved camera is rolled by a positive
    angle about its optical axis); ``distance_mm``: absolute difference of the camera-to-origin
    distances; ``position_mm``: distance between the two camera positions.
    """
    A = np.asarray(oTc_achieved, dtype=float)
    G = np.asarray(oTc_goal, dtype=float)
    z_a, z_g = A[:3, 2], G[:3, 2]
    cos = float(np.clip(z_a @ z_g, -1.0, 1.0))
    axis = np.cross(z_a, z_g)
    sin = float(np.linalg.norm(axis))
    angle = math.atan2(sin, cos)
    if sin > 1e-12:
        align = Rotation.from_rotvec(axis / sin * angle).as_matrix()
    else:  # parallel (nothing to align) or opposite (turn about the goal's x axis)
        align = np.eye(3) if cos > 0 else Rotation.from_rotvec(np.pi * G[:3, 0]).as_matrix()
    residual = G[:3, :3].T @ align @ A[:3, :3]  # a rotation about z
    roll = math.atan2(residual[1, 0], residual[0, 0])
    return {
        "orientation_deg": math.degrees(angle),
        "roll_deg": math.degrees(roll),
        "distance_mm": 1000.0 * abs(float(np.linalg.norm(A[:3, 3]) - np.linalg.norm(G[:3, 3]))),
        "position_mm": 1000.0 * float(np.linalg.norm(A[:3, 3] - G[:3, 3])),
    }
