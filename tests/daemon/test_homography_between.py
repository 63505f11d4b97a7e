"""The predicted contour's homography from the template (the print's alignment starts there),
against the control points of the state it is taken at."""

from __future__ import annotations

import numpy as np

from daemon.vision.tracker import ProjectiveShapeSpace, ShapeSpace
from protocol.contour import Contour


def _mapped(H: np.ndarray, points: np.ndarray) -> np.ndarray:
    p = np.column_stack([points, np.ones(len(points))]) @ H.T
    return p[:, :2] / p[:, 2:]


def _template() -> Contour:
    theta = np.linspace(0.0, 2.0 * np.pi, 20, endpoint=False)
    return Contour(np.column_stack([128 + 40 * np.cos(theta) * (1 + 0.2 * np.cos(3 * theta)), 120 + 25 * np.sin(theta)]))


def test_it_takes_the_template_to_the_control_points_of_any_state() -> None:
    rng = np.random.default_rng(4)
    for space in (ShapeSpace(_template(), 80), ProjectiveShapeSpace(_template(), 80)):
        for _ in range(20):
            X = np.concatenate([rng.uniform(-30, 30, 2), rng.normal(size=4) * 0.2, rng.normal(size=space.dim - 6) * 0.1])
            found = _mapped(space.homography(X), space.template.control_points)
            assert np.max(np.abs(found - space.control_points(X))) < 1e-9


def test_the_template_itself_is_the_identity() -> None:
    space = ProjectiveShapeSpace(_template(), 80)
    assert np.allclose(space.homography(np.zeros(space.dim)), np.eye(3), atol=1e-12)
