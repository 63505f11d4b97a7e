"""The predicted contour's homography from the template (the print's alignment starts there),
against homographies known by construction."""

from __future__ import annotations

import numpy as np

from daemon.vision.appearance_edges import HomographyFrom


def _mapped(H: np.ndarray, points: np.ndarray) -> np.ndarray:
    p = np.column_stack([points, np.ones(len(points))]) @ H.T
    return p[:, :2] / p[:, 2:]


def test_it_recovers_a_homography_from_the_points_it_maps() -> None:
    rng = np.random.default_rng(4)
    theta = np.linspace(0.0, 2.0 * np.pi, 80, endpoint=False)
    outline = np.column_stack([128 + 40 * np.cos(theta) * (1 + 0.2 * np.cos(3 * theta)), 120 + 25 * np.sin(theta)])
    for _ in range(20):
        H = np.eye(3) + np.diag([0.3, 0.3, 0.0]) @ rng.normal(size=(3, 3))
        H[:2, 2] = rng.uniform(-30, 30, 2)
        H[2, :2] = rng.normal(size=2) * 5e-4
        found = HomographyFrom(outline).to(_mapped(H, outline))
        assert found is not None
        assert np.max(np.abs(_mapped(found, outline) - _mapped(H, outline))) < 1e-8


def test_points_on_a_line_fix_no_homography() -> None:
    line = np.column_stack([np.linspace(0, 100, 30), np.linspace(5, 55, 30)])
    assert HomographyFrom(line).to(line + 3.0) is None
    assert HomographyFrom(line[:3]).to(line[:3]) is None
