"""Pinocchio kinematics of the xarm6 against PyBullet's own, and the camera Jacobian against finite differences."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pybullet as pb
import pybullet_data
import pytest
from numpy.testing import assert_allclose
from scipy.spatial.transform import Rotation

from daemon.control.kinematics import ArmKinematics, default_urdf_path
from protocol.frames import inv_transform, rot_x, rot_y, rot_z, transform

URDF = Path(pybullet_data.getDataPath()) / "xarm" / "xarm6_robot.urdf"
TOOL = "link6"
FTC = transform(rot_z(np.pi / 2) @ rot_x(0.2) @ rot_y(-0.1), [0.03, -0.02, 0.06])
"""A hand-eye transform with a lever arm and a rotation, so every term of the adjoint matters."""

POSE_ATOL = 1e-6
"""m and rad: pinocchio vs PyBullet, two parsers of the same URDF numbers."""

JAC_ATOL = 1e-6
"""m/rad and 1: analytic Jacobians of the two libraries."""


def pose_from_bullet(position: tuple[float, ...], quat_xyzw: tuple[float, ...]) -> np.ndarray:
    return transform(Rotation.from_quat(quat_xyzw).as_matrix(), position)


class BulletArm:
    """The same URDF in a PyBullet DIRECT client: the independent ground truth."""

    def __init__(self, urdf: Path, scale: float = 1.0) -> None:
        self.cid = pb.connect(pb.DIRECT)
        self.body = pb.loadURDF(str(urdf), useFixedBase=True, globalScaling=scale, physicsClientId=self.cid)
        infos = [pb.getJointInfo(self.body, j, physicsClientId=self.cid) for j in range(self._num_joints())]
        self.joints = [info[0] for info in infos if info[2] != pb.JOINT_FIXED]
        self.joint_names = [infos[j][1].decode() for j in self.joints]
        self.limits = np.array([[infos[j][8], infos[j][9], infos[j][11]] for j in self.joints])
        self.link_index = {info[12].decode(): info[0] for info in infos}

    def _num_joints(self) -> int:
        return pb.getNumJoints(self.body, physicsClientId=self.cid)

    def set(self, q: np.ndarray) -> None:
        for j, qj in zip(self.joints, q, strict=True):
            pb.resetJointState(self.body, j, float(qj), 0.0, physicsClientId=self.cid)

    def link_pose(self, link: str) -> np.ndarray:
        """``wTl`` of the URDF link frame (not the centre-of-mass frame) at the current joint positions."""
        link_index = self.link_index[link]
        state = pb.getLinkState(self.body, link_index, computeForwardKinematics=True, physicsClientId=self.cid)
        return pose_from_bullet(state[4], state[5])

    def point_jacobian(self, link: str, q: np.ndarray, point_l: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World-axes (linear, angular) Jacobians of the point ``point_l`` given in the URDF link frame.

        PyBullet 3.2.7 takes ``localPosition`` in the link frame: at ``(0, 0, 0)`` its Jacobian is
        that of the link origin (not of the centre of mass, the URDF inertial origin).
        """
        self.set(q)
        zeros = [0.0] * len(self.joints)
        lin, ang = pb.calculateJacobian(
            self.body, self.link_index[link], list(map(float, point_l)), list(map(float, q)), zeros, zeros,
            physicsClientId=self.cid,
        )
        return np.array(lin), np.array(ang)

    def close(self) -> None:
        pb.disconnect(physicsClientId=self.cid)


def random_configurations(kin: ArmKinematics, count: int, seed: int) -> np.ndarray:
    """Joint positions uniform within the limits (clipped to +-pi for the multi-turn joints)."""
    rng = np.random.default_rng(seed)
    return rng.uniform(np.maximum(kin.lower_limits, -np.pi), np.minimum(kin.upper_limits, np.pi), size=(count, kin.n))


@pytest.fixture(scope="module", params=[1.0, 1.7], ids=["scale1", "scale1.7"])
def arm_pair(request: pytest.FixtureRequest) -> Iterator[tuple[ArmKinematics, BulletArm]]:
    bullet = BulletArm(URDF, scale=request.param)
    yield ArmKinematics(URDF, TOOL, scale=request.param), bullet
    bullet.close()


def test_joints_and_limits_match_pybullet(arm_pair: tuple[ArmKinematics, BulletArm]) -> None:
    kin, bullet = arm_pair
    assert kin.joint_names == tuple(bullet.joint_names) == tuple(f"joint{i}" for i in range(1, 7))
    assert_allclose(kin.lower_limits, bullet.limits[:, 0], rtol=0, atol=1e-12)
    assert_allclose(kin.upper_limits, bullet.limits[:, 1], rtol=0, atol=1e-12)
    assert_allclose(kin.velocity_limits, bullet.limits[:, 2], rtol=0, atol=1e-12)


def test_forward_and_camera_pose_match_pybullet(arm_pair: tuple[ArmKinematics, BulletArm]) -> None:
    kin, bullet = arm_pair
    for q in random_configurations(kin, 25, seed=1):
        bullet.set(q)
        wTf = bullet.link_pose(TOOL)
        assert_allclose(kin.forward(q), wTf, rtol=0, atol=POSE_ATOL)
        assert_allclose(kin.camera_pose(q, FTC), wTf @ FTC, rtol=0, atol=POSE_ATOL)


def test_scaled_model_is_the_unscaled_one_with_longer_links() -> None:
    """With ``scale`` the flange moves ``scale`` times as far from the base; orientations do not change."""
    unit, big = ArmKinematics(URDF, TOOL), ArmKinematics(URDF, TOOL, scale=1.7)
    for q in random_configurations(unit, 5, seed=2):
        assert_allclose(big.forward(q)[:3, :3], unit.forward(q)[:3, :3], rtol=0, atol=1e-12)
        assert_allclose(big.forward(q)[:3, 3], 1.7 * unit.forward(q)[:3, 3], rtol=0, atol=1e-12)


def test_flange_jacobian_matches_pybullet(arm_pair: tuple[ArmKinematics, BulletArm]) -> None:
    """With ``fTc = I`` the camera Jacobian is the flange's LOCAL one; rotated to world axes it is PyBullet's."""
    kin, bullet = arm_pair
    for q in random_configurations(kin, 25, seed=3):
        J_f = kin.camera_jacobian(q, np.eye(4))
        wRf = kin.forward(q)[:3, :3]
        lin, ang = bullet.point_jacobian(TOOL, q, np.zeros(3))
        assert_allclose(wRf @ J_f[:3], lin, rtol=0, atol=JAC_ATOL)
        assert_allclose(wRf @ J_f[3:], ang, rtol=0, atol=JAC_ATOL)


def test_camera_jacobian_matches_pybullet_at_the_camera_origin(arm_pair: tuple[ArmKinematics, BulletArm]) -> None:
    """PyBullet's Jacobian of the camera origin (a point of the flange), in camera axes."""
    kin, bullet = arm_pair
    fTc = FTC.copy()
    fTc[:3, 3] *= kin.scale
    for q in random_configurations(kin, 25, seed=4):
        J_c = kin.camera_jacobian(q, fTc)
        cRw = kin.camera_pose(q, fTc)[:3, :3].T
        lin, ang = bullet.point_jacobian(TOOL, q, fTc[:3, 3])
        assert_allclose(J_c[:3], cRw @ lin, rtol=0, atol=JAC_ATOL)
        assert_allclose(J_c[3:], cRw @ ang, rtol=0, atol=JAC_ATOL)


def body_twist(c0Tc1: np.ndarray, dt: float) -> np.ndarray:
    """``(V, W)`` in frame 0 of the relative motion over ``dt``, to first order: translation and rotation vector."""
    return np.concatenate([c0Tc1[:3, 3], Rotation.from_matrix(c0Tc1[:3, :3]).as_rotvec()]) / dt


def test_camera_jacobian_matches_finite_differences_of_camera_pose() -> None:
    """Column i of J is the camera's body twist when joint i alone moves at 1 rad/s (central differences)."""
    kin = ArmKinematics(URDF, TOOL)
    h = 1e-6
    for q in random_configurations(kin, 10, seed=5):
        wTc = kin.camera_pose(q, FTC)
        cTw = inv_transform(wTc)
        J_fd = np.empty((6, kin.n))
        for i in range(kin.n):
            e = np.zeros(kin.n)
            e[i] = h
            forward_step = body_twist(cTw @ kin.camera_pose(q + e, FTC), h)
            backward_step = body_twist(cTw @ kin.camera_pose(q - e, FTC), h)
            J_fd[:, i] = 0.5 * (forward_step - backward_step)
        assert_allclose(kin.camera_jacobian(q, FTC), J_fd, rtol=0, atol=1e-8)


def test_default_urdf_path_does_not_import_pybullet() -> None:
    """The daemon may resolve the simulation's URDF without pulling in the physics engine."""
    code = (
        "import sys\n"
        "from daemon.control.kinematics import ArmKinematics, default_urdf_path\n"
        "path = default_urdf_path()\n"
        "ArmKinematics(path).forward([0.0] * 6)\n"
        "assert 'pybullet' not in sys.modules, 'pybullet was imported'\n"
        "print(path)\n"
    )
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, check=True)
    assert Path(out.stdout.strip()) == default_urdf_path() == URDF


def test_bad_inputs_are_refused_with_clear_errors() -> None:
    kin = ArmKinematics(URDF, TOOL)
    with pytest.raises(ValueError, match="no link 'flange'"):
        ArmKinematics(URDF, "flange")
    with pytest.raises(ValueError, match="shape"):
        kin.forward(np.zeros(5))
    with pytest.raises(ValueError, match="finite"):
        kin.forward([0.0, np.nan, 0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="rigid"):
        kin.camera_jacobian(np.zeros(6), 2.0 * np.eye(4))
    with pytest.raises(FileNotFoundError):
        ArmKinematics(URDF.with_name("missing.urdf"))
    with pytest.raises(ValueError, match="scale"):
        ArmKinematics(URDF, scale=0.0)
