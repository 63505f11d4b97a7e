"""Goals given as views: the predicted template against a full perspective projection computed
separately, in 3-D, from the scene itself."""

from __future__ import annotations

import numpy as np
import pytest

from daemon.control.estimator import PlaneEstimate
from daemon.control.goals import affine_goal, template_for_view
from protocol.contour import Contour
from protocol.frames import Intrinsics, inv_transform, plane_from_normal, project, transform
from protocol.views import ViewSpec

INTR = Intrinsics.from_fov(256, 256, 45.0)
# an L-shaped outline on the plane z = 0 of its own frame, longer along x
SHAPE = np.array([[-0.08, -0.04], [0.08, -0.04], [0.08, 0.0], [0.0, 0.0], [0.0, 0.04], [-0.08, 0.04]])


def _scene(view: ViewSpec) -> tuple[np.ndarray, np.ndarray]:
    """The object's points in the camera frame of ``view`` and the camera pose ``cTo``."""
    P_o = np.column_stack([SHAPE, np.zeros(len(SHAPE))])
    cTo = inv_transform(view.oTc())
    return P_o @ cTo[:3, :3].T + cTo[:3, 3], cTo


def _expected(start: ViewSpec, goal: ViewSpec) -> np.ndarray:
    """Ground truth in 3-D: the frame the goal is relative to is built from the scene (line of sight
    through the image centroid meets the plane; principal axis of the 3-D points), the goal camera
    put there, the points projected."""
    P, cTo = _scene(start)
    image_centroid = project(P, INTR).mean(axis=0)
    ray = np.array([(image_centroid[0] - INTR.cx) / INTR.f, (image_centroid[1] - INTR.cy) / INTR.f, 1.0])
    n, p0 = cTo[:3, 2], cTo[:3, 3]
    origin = ray * (n @ p0) / (n @ ray)
    z = n if n @ -origin > 0 else -n
    centred = P - origin
    x = np.linalg.svd(centred - np.outer(centred @ z, z))[2][0]
    x = x if x @ centred[0] > 0 else -x
    frame = transform(np.column_stack([x, np.cross(z, x), z]), origin)
    camera = frame @ goal.oTc()
    return project(P @ inv_transform(camera)[:3, :3].T + inv_transform(camera)[:3, 3], INTR)


@pytest.mark.parametrize(("start", "goal"), [
    ("d=0.6,slant=30,tilt=40,roll=12", "d=0.5,slant=15,tilt=0,roll=0"),
    ("d=0.5,slant=10", "d=0.8,slant=40,tilt=-120,roll=30"),
    ("d=0.7,slant=45,tilt=90", "d=0.4,slant=0"),
])
def test_the_predicted_template_is_the_projection_from_the_goal_view(start: str, goal: str) -> None:
    s, g = ViewSpec.parse(start), ViewSpec.parse(goal)
    P, cTo = _scene(s)
    plane = PlaneEstimate(*plane_from_normal(cTo[:3, 2], cTo[:3, 3]))
    current = Contour(project(P, INTR))
    predicted = template_for_view(current, plane, g, INTR.f, np.array([INTR.cx, INTR.cy]))
    np.testing.assert_allclose(predicted.control_points, _expected(s, g), atol=1e-6)


def test_the_affine_goal_is_exact_for_an_affine_prediction_and_nearest_otherwise() -> None:
    rng = np.random.default_rng(1)
    current = Contour(rng.uniform(50, 200, size=(10, 2)))
    A, t = np.array([[1.1, 0.2], [-0.1, 0.9]]), np.array([5.0, -3.0])
    exact = Contour(current.control_points @ A.T + t)
    np.testing.assert_allclose(affine_goal(current, exact).control_points, exact.control_points, atol=1e-9)
    noisy = Contour(exact.control_points + rng.normal(0, 1.0, size=(10, 2)))
    best = affine_goal(current, noisy).control_points
    for _ in range(20):  # no other affine image is nearer
        B = A + rng.normal(0, 0.01, size=(2, 2))
        other = (current.control_points - current.control_points.mean(0)) @ B.T + noisy.control_points.mean(0)
        assert np.sum((best - noisy.control_points) ** 2) <= np.sum((other - noisy.control_points) ** 2)
