"""The safety gate on the xArm6 model: each limit against the arm's forward kinematics, not the
Jacobian the gate itself uses."""

from __future__ import annotations

import numpy as np
import pytest

from daemon.control.kinematics import ArmKinematics, default_urdf_path
from daemon.safety import SafetyGuard
from drivers.base import ArmCapabilities
from protocol.config import Limits
from protocol.frames import transform

PERIOD = 0.1
HAND_EYE = transform(np.eye(3), [0.06, 0.0, 0.04])
Q = np.array([0.0, -0.4, -0.6, 0.0, 1.0, 0.0])  # a comfortable, non-singular pose


@pytest.fixture(scope="module")
def kinematics() -> ArmKinematics:
    return ArmKinematics(default_urdf_path())


def guard(kinematics: ArmKinematics, period: float = PERIOD, **limits: object) -> SafetyGuard:
    caps = ArmCapabilities(6, kinematics.velocity_limits, kinematics.lower_limits, kinematics.upper_limits,
                           feedback_rate=100.0, command_timeout=0.5)
    return SafetyGuard(Limits(**limits), kinematics, HAND_EYE, caps, period)


def camera_velocity(kinematics: ArmKinematics, q: np.ndarray, qdot: np.ndarray, h: float = 1e-6) -> tuple[float, float]:
    """Linear and angular camera speed by finite differences of the forward kinematics."""
    a, b = kinematics.camera_pose(q, HAND_EYE), kinematics.camera_pose(q + h * qdot, HAND_EYE)
    v = np.linalg.norm(b[:3, 3] - a[:3, 3]) / h
    R = a[:3, :3].T @ b[:3, :3]
    w = np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)) / h
    return float(v), float(w)


def test_a_safe_command_passes_unchanged(kinematics: ArmKinematics) -> None:
    qdot = np.array([0.01, -0.01, 0.01, 0.0, 0.01, 0.0])
    verdict = guard(kinematics).check(Q, qdot)
    assert verdict.hits == {} and np.array_equal(verdict.qdot, qdot)


def test_joint_speed_is_scaled_keeping_the_direction(kinematics: ArmKinematics) -> None:
    qdot = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 10.0])  # joint 6 alone: no camera translation to speak of
    verdict = guard(kinematics, joint_speed_fraction=0.5, max_angular_speed=3.0).check(Q, qdot)
    assert "joint_speed" in verdict.hits
    assert verdict.qdot[5] == pytest.approx(0.5 * kinematics.velocity_limits[5])
    assert np.allclose(np.cross(verdict.qdot[3:], qdot[3:]), 0)


def test_camera_speed_is_held_to_its_limits(kinematics: ArmKinematics) -> None:
    qdot = np.array([0.8, 0.5, -0.6, 0.3, 0.4, 0.2])
    verdict = guard(kinematics, max_linear_speed=0.05, max_angular_speed=0.2).check(Q, qdot)
    v, w = camera_velocity(kinematics, Q, verdict.qdot)
    assert "camera_speed" in verdict.hits
    assert v <= 0.05 * 1.001 and w <= 0.2 * 1.001 and max(v / 0.05, w / 0.2) == pytest.approx(1.0, rel=1e-3)


def test_a_joint_near_its_limit_stops_the_command_outward_only(kinematics: ArmKinematics) -> None:
    q = Q.copy()
    q[0] = kinematics.upper_limits[0] - 0.03
    g = guard(kinematics, joint_margin_rad=0.05)
    out = g.check(q, np.array([0.1, 0, 0, 0, 0, 0]))
    assert "joint_position" in out.hits and not np.any(out.qdot)
    back = g.check(q, np.array([-0.1, 0, 0, 0, 0, 0]))
    assert back.hits == {} and back.qdot[0] == -0.1


def test_the_workspace_box_stops_leaving_and_allows_returning(kinematics: ArmKinematics) -> None:
    position = kinematics.camera_pose(Q, HAND_EYE)[:3, 3]
    box = {"workspace_min": tuple(position - 0.5), "workspace_max": tuple(position + [0.5, 0.5, 0.001])}
    g = guard(kinematics, **box)
    for _ in range(50):  # find a joint rate that raises the camera, and its opposite
        qdot = np.random.default_rng(_).normal(0, 0.2, 6)
        rise = kinematics.camera_pose(Q + 0.1 * qdot, HAND_EYE)[2, 3] - position[2]
        if abs(rise) > 0.003:
            break
    up, down = (qdot, -qdot) if rise > 0 else (-qdot, qdot)
    assert "workspace" in g.check(Q, up * 0.5).hits
    assert "workspace" not in g.check(Q, down * 0.5).hits


def _sigma_min(kinematics: ArmKinematics, q: np.ndarray) -> float:
    return float(np.linalg.svd(kinematics.camera_jacobian(q, HAND_EYE), compute_uv=False)[-1])


def _aligned_wrist(kinematics: ArmKinematics) -> np.ndarray:
    """Q with joint 5 where the wrist aligns (joints 4 and 6 on one axis): the smallest singular value."""
    candidates = []
    for v in np.linspace(kinematics.lower_limits[4], kinematics.upper_limits[4], 721):
        q = Q.copy()
        q[4] = v
        candidates.append((_sigma_min(kinematics, q), q))
    return min(candidates, key=lambda c: c[0])[1]


def test_near_a_singularity_the_command_stops(kinematics: ArmKinematics) -> None:
    q = _aligned_wrist(kinematics)
    sigma = _sigma_min(kinematics, q)
    assert sigma < 0.005
    verdict = guard(kinematics).check(q, np.array([0, 0, 0, 0.1, 0, -0.1]))
    assert "singularity" in verdict.hits and not np.any(verdict.qdot)
    # moving joint 5 off the aligned wrist raises the singular value: let through, or the arm could never leave
    away = np.array([0, 0, 0, 0, 0.3, 0])
    assert _sigma_min(kinematics, q + away * PERIOD) > sigma
    verdict = guard(kinematics).check(q, away)
    assert "singularity" not in verdict.hits and np.any(verdict.qdot)


@pytest.mark.parametrize("rate_hz", [10.0, 30.0])
def test_a_way_through_a_singularity_passes_at_any_rate(kinematics: ArmKinematics, rate_hz: float) -> None:
    """A command still heading into the singular band, that takes the arm out past it within 0.1 s,
    passes whatever the loop's rate; judged over one 30 Hz cycle it was held inside the band."""
    exact = _aligned_wrist(kinematics)
    speed = 0.3  # rad/s on joint 5: 0.03 rad in 0.1 s, 0.01 in a 30 Hz cycle
    g = guard(kinematics, period=1.0 / rate_hz)
    stop = g.limits.singular_stop
    side = np.array([0, 0, 0, 0, 1.0, 0])
    q = next(exact - side * offset for offset in np.linspace(0.001, 0.05, 500)
             if _sigma_min(kinematics, exact - side * offset) >= 0.5 * stop)  # in the band, short of its middle
    sigma = _sigma_min(kinematics, q)
    assert sigma < stop
    through = side * speed
    assert _sigma_min(kinematics, q + through / 30.0) < sigma + 0.1 * stop  # a 30 Hz cycle ahead: no way out yet
    assert _sigma_min(kinematics, q + through * 0.1) > sigma + 0.1 * stop  # 0.1 s ahead: out
    verdict = g.check(q, through)
    assert "singularity" not in verdict.hits and np.allclose(verdict.qdot, through)
    assert "singularity" in g.check(q, np.array([0, 0, 0, 0.1, 0, -0.1])).hits  # a null motion is still held


def test_nonsense_becomes_zero(kinematics: ArmKinematics) -> None:
    for bad in (np.array([np.nan, 0, 0, 0, 0, 0]), np.array([np.inf] * 6), np.zeros(5)):
        verdict = guard(kinematics).check(Q, bad)
        assert "command" in verdict.hits and verdict.qdot.shape == (6,) and not np.any(verdict.qdot)
