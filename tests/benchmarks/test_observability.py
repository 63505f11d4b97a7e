"""The observability benchmark against what is known of the geometry without its derivatives.

Seen square on, a camera 1 mm further away scales the image about the principal point by
``d / (d + 1 mm)``: the RMS change is computed here from the projected points alone. Whatever the
goal, an error hidden by the others cannot change the image more than the same error alone.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from benchmarks.observability import INTRINSICS, image_jacobian, main, outline_points, sensitivity
from protocol.frames import inv_transform, project
from protocol.views import ViewSpec
from sim.sweep import sweep_pairs


def pixels(oTc: np.ndarray) -> np.ndarray:
    return project((outline_points() @ inv_transform(oTc).T)[:, :3], INTRINSICS)


def test_a_millimetre_square_on_scales_the_image_about_the_principal_point() -> None:
    d = 0.6
    oTc = ViewSpec(d=d, slant=0.0, tilt=0.0, roll=0.0).oTc()
    x = pixels(oTc)
    radius = np.sqrt(np.mean(np.sum((x - [INTRINSICS.cx, INTRINSICS.cy]) ** 2, axis=1)))
    alone, hidden, _ = sensitivity(oTc, outline_points())
    assert abs(alone / (radius * 1e-3 / d) - 1) < 1e-3  # to first order in 1 mm / d
    assert hidden < alone


def test_the_jacobian_predicts_a_small_move_of_the_camera() -> None:
    oTc = sweep_pairs()[17][1].oTc()
    delta = np.array([0.4e-3, -0.3e-3, 0.5e-3, *np.radians([0.2, -0.1, 0.15])])
    moved = np.eye(4)
    moved[:3, :3] = Rotation.from_rotvec(delta[3:]).as_matrix()
    moved[:3, 3] = delta[:3]
    exact = (pixels(oTc @ moved) - pixels(oTc)).ravel()
    linear = image_jacobian(oTc, outline_points()) @ delta
    assert np.max(np.abs(exact - linear)) < 0.01 * np.max(np.abs(exact))


def test_hidden_errors_change_the_image_less_than_alone_at_every_goal(capsys: pytest.CaptureFixture[str]) -> None:
    points = outline_points()
    for _, goal in sweep_pairs()[:10]:
        oTc = goal.oTc()
        alone, hidden, deg = sensitivity(oTc, points)
        turn = image_jacobian(oTc, points)[:, 3:] * np.radians(1.0)  # a turn, the camera not moved
        least_turn = np.sqrt(np.linalg.eigvalsh(turn.T @ turn)[0] / len(points))
        assert 0 < hidden <= alone and 0 < deg <= least_turn, str(goal)
    assert main([]) == 0
    assert "goals under 0.1 px a degree" in capsys.readouterr().out
