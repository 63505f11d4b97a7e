"""A goal given as a view SPEC instead of a taught template: the contour that view would show.

The paper's goals are taught by showing. A SPEC (``d=0.5,slant=15,tilt=0,roll=0``) asks for a pose
relative to the object, which the daemon only knows through its estimate of the plane ``p, q, d``
and a guess of the focal length. The object frame is therefore the estimated one:

- origin where the line of sight through the contour's centroid meets the plane;
- ``z`` the plane's normal, towards the camera;
- ``x`` the major principal axis of the contour back-projected onto the plane (its sign: towards the
  first control point's side), so a tilt or roll is measured from the object's long side, whatever
  view it is seen from.

The control points are back-projected onto the plane, moved into the goal camera and projected
again; :func:`affine_goal` then takes the affine image of the current contour nearest to that
prediction, since an affine tracker can reach nothing else (the rest is the perspective the affine
camera model leaves out). The goal is exactly as good as ``p, q, d`` and ``f``: a template taught at
the goal is the accurate way, a SPEC the way to ask for a view nobody has shown.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from daemon.control.estimator import PlaneEstimate
from daemon.vision.affine import fit_affine
from protocol.contour import Contour
from protocol.frames import inv_transform, transform
from protocol.views import ViewSpec

FloatArray = NDArray[np.float64]


def back_project(points: FloatArray, plane: PlaneEstimate, f: float, centre: FloatArray) -> FloatArray:
    """The 3-D points (camera frame, m) of the plane ``Z = pX + qY + d`` seen at pixels ``points``."""
    rays = np.column_stack([(points - centre) / f, np.ones(len(points))])
    denominator = 1.0 - plane.p * rays[:, 0] - plane.q * rays[:, 1]
    if np.any(denominator <= 1e-6):
        raise ValueError("the contour reaches the plane's horizon: the plane estimate cannot be right")
    return rays * (plane.d / denominator)[:, None]


def object_frame(contour: Contour, plane: PlaneEstimate, f: float, centre: FloatArray) -> FloatArray:
    """``cTo``: the estimated object frame in the camera frame (see the module docstring)."""
    P = back_project(contour.control_points, plane, f, centre)
    origin = back_project(contour.centroid()[None, :], plane, f, centre)[0]
    z = np.array([plane.p, plane.q, -1.0])
    z /= np.linalg.norm(z)
    if z @ (-origin) < 0:
        z = -z
    flat = (P - origin) - np.outer((P - origin) @ z, z)
    _, _, Vt = np.linalg.svd(flat, full_matrices=False)
    x = Vt[0] - (Vt[0] @ z) * z
    x /= np.linalg.norm(x)
    if x @ flat[0] < 0:
        x = -x
    return transform(np.column_stack([x, np.cross(z, x), z]), origin)


def template_for_view(contour: Contour, plane: PlaneEstimate, view: ViewSpec, f: float,
                      centre: FloatArray) -> Contour:
    """The contour seen from ``view`` of the estimated object frame, control point by control point."""
    cTo = object_frame(contour, plane, f, centre)
    P = back_project(contour.control_points, plane, f, centre)
    goal_from_now = inv_transform(cTo @ view.oTc())
    Q = P @ goal_from_now[:3, :3].T + goal_from_now[:3, 3]
    if np.any(Q[:, 2] <= 0.05):
        raise ValueError(f"the object would be behind or at the camera at {view}")
    return Contour(f * Q[:, :2] / Q[:, 2:3] + centre)


def affine_goal(contour: Contour, predicted: Contour) -> Contour:
    """The affine image of ``contour`` nearest (least squares over control points) to ``predicted``."""
    fit = fit_affine(contour.control_points, predicted.control_points)
    return Contour((contour.control_points - fit.src_centroid) @ fit.A.T + fit.dst_centroid)
