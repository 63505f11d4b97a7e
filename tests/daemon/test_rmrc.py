"""Resolved motion rate control (paper (13), (14)): damped inverse, limits, and the camera motion it produces."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import expm
from scipy.optimize import minimize_scalar

from daemon.control.kinematics import ArmKinematics
from daemon.control.rmrc import (
    DEFAULT_EPS,
    DEFAULT_LAMBDA_MAX,
    JointLimitGuard,
    RateControlConfig,
    ResolvedRateController,
    damped_pinv,
    joint_rates,
)
from protocol.frames import inv_transform, skew
from tests.daemon.test_kinematics import FTC, TOOL, URDF, BulletArm, body_twist, random_configurations

Q_REGULAR = np.array([0.0, -0.5, -1.0, 0.3, 0.8, 0.2])
"""A working configuration of the xarm6, far from singularities (sigma_min of the camera Jacobian about 0.17)."""

V_CMD = np.array([0.02, -0.01, 0.03])
W_CMD = np.array([0.05, -0.10, 0.08])


@pytest.fixture(scope="module")
def kin() -> ArmKinematics:
    return ArmKinematics(URDF, TOOL)


def sigma_min(J: np.ndarray) -> float:
    return float(np.linalg.svd(J, compute_uv=False)[-1])


def regular_configurations(kin: ArmKinematics, count: int, seed: int) -> list[np.ndarray]:
    """Random configurations whose camera Jacobian has ``sigma_min >= 2 eps``: no damping expected."""
    candidates = random_configurations(kin, 20 * count, seed)
    qs = [q for q in candidates if sigma_min(kin.camera_jacobian(q, FTC)) >= 2 * DEFAULT_EPS]
    assert len(qs) >= count
    return qs[:count]


def stretched_arm(kin: ArmKinematics) -> np.ndarray:
    """``Q_REGULAR`` with joint 3 moved to where the forearm lines up with link 2 (rank-deficient J).

    Found by minimizing ``sigma_min`` over joint 3 alone; about -2.7386 rad for this arm, close to
    the angle at which the link 2 and forearm offsets of the URDF are collinear (-2.733 rad).
    """

    def smin(q3: float) -> float:
        q = Q_REGULAR.copy()
        q[2] = q3
        return sigma_min(kin.camera_jacobian(q, FTC))

    best = minimize_scalar(smin, bracket=(-2.9, -2.7, -2.6), tol=1e-12)
    assert best.fun < 1e-9, "no singular configuration found along joint 3"
    q = Q_REGULAR.copy()
    q[2] = best.x
    return q


def test_away_from_singularities_K_is_the_exact_inverse(kin: ArmKinematics) -> None:
    for q in regular_configurations(kin, 15, seed=11):
        J = kin.camera_jacobian(q, FTC)
        K, info = damped_pinv(J)
        assert info.damping == 0.0
        assert_allclose(K, np.linalg.inv(J), rtol=1e-9, atol=1e-9)
        assert_allclose(info.sigma_min, sigma_min(J), rtol=1e-12)
        assert_allclose(info.manipulability, np.sqrt(np.linalg.det(J @ J.T)), rtol=1e-9)
        assert_allclose(info.condition, np.linalg.cond(J), rtol=1e-9)


def test_near_singularities_K_is_the_squared_damping_form_of_14(kin: ArmKinematics) -> None:
    """``K = J^T (J J^T + lambda^2 I)^-1``, ``lambda^2 = lambda_max^2 (1 - (sigma_min/eps)^2)``: normal equations."""
    q_sing = stretched_arm(kin)
    for dq3 in (0.0, 0.05, 0.15, 0.25):
        q = q_sing.copy()
        q[2] += dq3
        J = kin.camera_jacobian(q, FTC)
        s = sigma_min(J)
        assert s < DEFAULT_EPS
        lambda2 = DEFAULT_LAMBDA_MAX**2 * (1.0 - (s / DEFAULT_EPS) ** 2)
        K, info = damped_pinv(J)
        assert_allclose(info.damping**2, lambda2, rtol=1e-9)
        assert_allclose(K, J.T @ np.linalg.inv(J @ J.T + lambda2 * np.eye(6)), rtol=1e-7, atol=1e-9)
    # a wide Jacobian (3 x 6): the same form with I_3, and the minimum-norm exact solution when undamped
    J3 = kin.camera_jacobian(Q_REGULAR, FTC)[:3]
    K3, info3 = damped_pinv(J3)
    assert info3.damping == 0.0
    assert_allclose(K3, np.linalg.pinv(J3), rtol=1e-9, atol=1e-12)


def test_damping_engages_smoothly_and_bounds_qdot_through_the_stretched_arm(kin: ArmKinematics) -> None:
    q_sing = stretched_arm(kin)
    twist = np.concatenate([V_CMD, W_CMD])
    sweep = np.linspace(-0.6, 0.6, 241)
    sigmas, dampings, qdots, undamped = [], [], [], []
    for s in sweep:
        q = q_sing.copy()
        q[2] += s
        J = kin.camera_jacobian(q, FTC)
        K, info = damped_pinv(J)
        sigmas.append(sigma_min(J))
        dampings.append(info.damping)
        qdots.append(K @ twist)
        if sigmas[-1] > 1e-9:
            undamped.append(np.linalg.solve(J, twist))
    sig, lam, qd = np.array(sigmas), np.array(dampings), np.array(qdots)
    # off exactly where sigma_min >= eps, on below it, and largest at the singularity
    assert np.all(lam[sig >= DEFAULT_EPS] == 0.0) and np.all(lam[sig < DEFAULT_EPS] > 0.0)
    assert np.any(sig >= DEFAULT_EPS) and np.any(sig < 1e-6)
    assert_allclose(lam[np.argmin(sig)], DEFAULT_LAMBDA_MAX, rtol=1e-6)
    # continuity: lambda^2 is Lipschitz in sigma_min with constant 2 lambda_max^2 / eps
    lipschitz = 2 * DEFAULT_LAMBDA_MAX**2 / DEFAULT_EPS
    assert np.max(np.abs(np.diff(lam**2))) <= lipschitz * np.max(np.abs(np.diff(sig))) + 1e-15
    # bounded: with lambda_max >= eps every gain s / (s^2 + lambda^2) is at most 1/eps
    norms = np.linalg.norm(qd, axis=1)
    assert np.all(norms <= np.linalg.norm(twist) / DEFAULT_EPS * (1 + 1e-9))
    # while the exact inverse (13), at the samples where it exists, blows up (44 rad/s against 0.69)
    assert np.max(np.linalg.norm(undamped, axis=1)) > 20 * np.max(norms)
    # and smooth: no jump in qdot between neighbouring samples (0.005 rad apart in joint 3)
    assert np.max(np.linalg.norm(np.diff(qd, axis=0), axis=1)) < 0.1 * np.max(norms)


def test_achieved_camera_twist_matches_the_command_away_from_singularities(kin: ArmKinematics) -> None:
    controller = ResolvedRateController(kin, FTC)
    for q in regular_configurations(kin, 15, seed=12):
        qdot, info = controller.joint_velocities(q, V_CMD, W_CMD)
        assert info.scale == 1.0 and not info.saturated and not info.guarded
        assert_allclose(kin.camera_jacobian(q, FTC) @ qdot, np.concatenate([V_CMD, W_CMD]), rtol=0, atol=1e-12)
        assert_allclose(info.achieved, np.concatenate([V_CMD, W_CMD]), rtol=0, atol=1e-12)


def test_velocity_limits_are_respected_and_the_direction_preserved(kin: ArmKinematics) -> None:
    J = kin.camera_jacobian(Q_REGULAR, FTC)
    qdot_max = np.array([1.0, 1.0, 1.5, 2.0, 2.0, 3.0])
    twist = np.array([0.8, -0.4, 0.6, 1.5, -2.0, 1.0])
    exact = np.linalg.solve(J, twist)
    assert np.any(np.abs(exact) > qdot_max)
    qdot, info = joint_rates(J, twist, qdot_max)
    assert info.saturated and 0.0 < info.scale < 1.0
    assert np.all(np.abs(qdot) <= qdot_max * (1 + 1e-12))
    assert_allclose(np.max(np.abs(qdot) / qdot_max), 1.0, rtol=1e-12)
    assert info.limiting_joint == int(np.argmax(np.abs(exact) / qdot_max))
    assert_allclose(qdot / np.linalg.norm(qdot), exact / np.linalg.norm(exact), rtol=0, atol=1e-12)
    assert_allclose(info.achieved, info.scale * twist, rtol=0, atol=1e-12)
    # a slow command passes untouched
    slow, slow_info = joint_rates(J, 1e-3 * twist, qdot_max)
    assert slow_info.scale == 1.0 and not slow_info.saturated and slow_info.limiting_joint is None
    assert_allclose(slow, 1e-3 * exact, rtol=1e-9, atol=1e-15)


def test_joint_limit_guard_slows_the_approach_and_never_crosses(kin: ArmKinematics) -> None:
    """A command that drives joint 3 into its upper limit at 10 rad/s, stepped at 10 Hz."""
    J = kin.camera_jacobian(Q_REGULAR, FTC)
    qdot_max = kin.velocity_limits
    guard = JointLimitGuard(kin.lower_limits, kin.upper_limits, margin=0.35)
    dt = 0.1
    assert np.all(qdot_max * dt <= guard.margin)
    push = np.array([0.0, 0.0, 10.0, 2.0, 0.0, 0.0])
    twist = J @ push
    q = Q_REGULAR.copy()
    q[2] = kin.upper_limits[2] - 1.0
    rooms = []
    for _ in range(40):
        qdot, info = joint_rates(J, twist, qdot_max, q=q, guard=guard)
        assert_allclose(qdot, info.scale * push, rtol=0, atol=1e-9)
        q = q + qdot * dt
        rooms.append(kin.upper_limits[2] - q[2])
        assert rooms[-1] >= 0.0
    assert info.guarded and info.saturated and info.limiting_joint == 2
    assert rooms[-1] < 1e-3 * rooms[0]
    # moving away from the limit is not slowed by the guard
    _, away = joint_rates(J, -1e-2 * twist, qdot_max, q=q, guard=guard)
    assert away.scale == 1.0 and not away.guarded
    # the controller wires the same guard from the URDF limits
    controller = ResolvedRateController(kin, FTC, RateControlConfig(limit_margin=0.35))
    q_near = Q_REGULAR.copy()
    q_near[2] = kin.upper_limits[2] - 0.01
    V, W = (J @ push)[:3] * 0.05, (J @ push)[3:] * 0.05
    _, near = controller.joint_velocities(q_near, V, W)
    assert near.guarded and near.limiting_joint == 2
    with pytest.raises(ValueError, match="positions q"):
        joint_rates(J, twist, qdot_max, guard=guard)


def twist_matrix(V: np.ndarray, W: np.ndarray) -> np.ndarray:
    xi = np.zeros((4, 4))
    xi[:3, :3] = skew(W)
    xi[:3, 3] = V
    return xi


@pytest.mark.parametrize("scale", [1.0, 1.7])
def test_end_to_end_camera_moves_with_the_commanded_twist_in_pybullet(scale: float) -> None:
    """Integrate the controller's joint rates in a PyBullet world; the camera (link pose @ fTc) follows the twist."""
    kin = ArmKinematics(URDF, TOOL, scale=scale)
    fTc = FTC.copy()
    fTc[:3, 3] *= scale
    controller = ResolvedRateController(kin, fTc)
    bullet = BulletArm(URDF, scale=scale)
    try:
        bullet.set(Q_REGULAR)
        wTc0 = bullet.link_pose(TOOL) @ fTc
        # one small step: the measured body twist is the command
        dt = 1e-3
        qdot, info = controller.joint_velocities(Q_REGULAR, V_CMD, W_CMD)
        assert info.scale == 1.0 and info.damping.damping == 0.0
        bullet.set(Q_REGULAR + qdot * dt)
        measured = body_twist(inv_transform(wTc0) @ bullet.link_pose(TOOL) @ fTc, dt)
        assert_allclose(measured, np.concatenate([V_CMD, W_CMD]), rtol=0, atol=2e-4)
        # closed loop for 0.5 s at 200 Hz: a constant body twist moves the camera by expm(T xi)
        q = Q_REGULAR.copy()
        dt, steps = 5e-3, 100
        for _ in range(steps):
            qdot, _ = controller.joint_velocities(q, V_CMD, W_CMD)
            q = q + qdot * dt
        bullet.set(q)
        c0Tc = inv_transform(wTc0) @ bullet.link_pose(TOOL) @ fTc
        expected = expm(steps * dt * twist_matrix(V_CMD, W_CMD))
        assert_allclose(c0Tc[:3, 3], expected[:3, 3], rtol=0, atol=2e-4)
        assert_allclose(c0Tc[:3, :3], expected[:3, :3], rtol=0, atol=2e-4)
    finally:
        bullet.close()


def test_bad_inputs_are_refused(kin: ArmKinematics) -> None:
    J = kin.camera_jacobian(Q_REGULAR, FTC)
    with pytest.raises(ValueError, match="m <= n"):
        damped_pinv(np.ones((6, 3)))
    with pytest.raises(ValueError, match="twist"):
        joint_rates(J, np.zeros(5), 1.0)
    with pytest.raises(ValueError, match="qdot_max"):
        joint_rates(J, np.zeros(6), 0.0)
    with pytest.raises(ValueError, match="margin"):
        JointLimitGuard(kin.lower_limits, kin.upper_limits, margin=0.0)
    with pytest.raises(ValueError, match="qdot_max"):
        ResolvedRateController(kin, FTC, RateControlConfig(qdot_max=(1.0, 1.0)))
    with pytest.raises(ValueError, match="shape"):
        ResolvedRateController(kin, FTC).joint_velocities(Q_REGULAR, [0.0, 0.0], W_CMD)
