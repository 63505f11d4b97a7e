"""Kinematics of the arm from its URDF (pinocchio): flange pose, camera pose and camera Jacobian.

The resolved-rate controller (paper (13), (14)) needs, at each cycle, the Jacobian that maps joint
velocities to the camera twist in the convention of :mod:`protocol.frames`: the linear velocity of the
camera origin, then the angular velocity, both in camera axes. Pinocchio gives the Jacobian of the tool
link in its LOCAL frame (the same ordering and meaning, for the tool link); the camera Jacobian is that
one carried through the hand-eye transform ``fTc`` by the adjoint of ``cTf``.

Frames: ``w`` is the URDF root link (for a fixed-base arm, the base), ``f`` the tool link (flange), ``c``
the camera, rigidly mounted on ``f`` with ``fTc``. The daemon never imports pybullet; the simulation's
URDF path comes from configuration or from :func:`default_urdf_path`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from protocol.frames import inv_transform

FloatArray = NDArray[np.float64]

DEFAULT_URDF = "xarm/xarm6_robot.urdf"
"""The simulated arm, relative to the pybullet_data directory."""

DEFAULT_TOOL_LINK = "link6"
"""The xarm6 flange link."""


def default_urdf_path() -> Path:
    """Path of ``xarm/xarm6_robot.urdf`` in the installed ``pybullet_data`` package.

    ``pybullet_data`` is a plain data package: importing it does not import ``pybullet`` (a test
    checks this), so the daemon may use it.
    """
    try:
        import pybullet_data
    except ImportError as err:
        raise FileNotFoundError("pybullet_data is not installed: give the arm's URDF path explicitly") from err
    path = Path(pybullet_data.getDataPath()) / DEFAULT_URDF
    if not path.is_file():
        raise FileNotFoundError(f"no URDF at {path}")
    return path


def checked_pose(aTb: ArrayLike, name: str) -> FloatArray:
    """A 4x4 rigid transform, checked (rotation orthonormal with det +1, last row 0 0 0 1)."""
    T = np.asarray(aTb, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"{name} must be 4x4, got shape {T.shape}")
    R = T[:3, :3]
    if not (
        np.allclose(T[3], [0.0, 0.0, 0.0, 1.0])
        and np.allclose(R.T @ R, np.eye(3), atol=1e-6)
        and np.linalg.det(R) > 0
    ):
        raise ValueError(f"{name} is not a rigid transform")
    return T


class ArmKinematics:
    """Fixed-base serial arm loaded from a URDF, with 1-DoF actuated joints in URDF (tree) order.

    ``scale`` multiplies every link length (joint and frame placements), like pybullet's
    ``globalScaling`` on the same URDF; inertias are left as they are (only kinematics is used).
    One instance holds one pinocchio ``Data`` buffer: it is not safe to share across threads.
    """

    def __init__(self, urdf_path: str | Path, tool_link: str = DEFAULT_TOOL_LINK, *, scale: float = 1.0) -> None:
        if not scale > 0:
            raise ValueError(f"scale must be positive, got {scale}")
        path = Path(urdf_path)
        if not path.is_file():
            raise FileNotFoundError(f"no URDF at {path}")
        model = pin.buildModelFromUrdf(str(path))
        if not (model.nq == model.nv == model.njoints - 1):
            raise ValueError("only arms whose joints are all revolute or prismatic (1 DoF, nq == nv) are supported")
        if not model.existFrame(tool_link):
            links = [f.name for f in model.frames if f.type == pin.FrameType.BODY]
            raise ValueError(f"no link {tool_link!r} in {path.name}; links: {links}")
        for i in range(1, model.njoints):
            placement = model.jointPlacements[i]
            placement.translation = placement.translation * scale
            model.jointPlacements[i] = placement
        for i in range(len(model.frames)):
            frame = model.frames[i]
            frame.placement = pin.SE3(frame.placement.rotation, frame.placement.translation * scale)
            model.frames[i] = frame
        self._model = model
        self._data = model.createData()
        self._tool = model.getFrameId(tool_link)
        self.urdf_path = path
        self.tool_link = tool_link
        self.scale = float(scale)

    @property
    def n(self) -> int:
        """Number of actuated joints."""
        return int(self._model.nv)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self._model.names[1:])

    @property
    def lower_limits(self) -> FloatArray:
        """Joint position lower limits (rad or m), shape (n,)."""
        return np.array(self._model.lowerPositionLimit, dtype=float)

    @property
    def upper_limits(self) -> FloatArray:
        """Joint position upper limits (rad or m), shape (n,)."""
        return np.array(self._model.upperPositionLimit, dtype=float)

    @property
    def velocity_limits(self) -> FloatArray:
        """Joint velocity limits from the URDF (rad/s or m/s), shape (n,)."""
        return np.array(self._model.velocityLimit, dtype=float)

    def _q(self, q: ArrayLike) -> FloatArray:
        qa = np.asarray(q, dtype=float)
        if qa.shape != (self.n,):
            raise ValueError(f"q must have shape ({self.n},), got {qa.shape}")
        if not np.all(np.isfinite(qa)):
            raise ValueError("q must be finite")
        return qa

    def forward(self, q: ArrayLike) -> FloatArray:
        """``wTf``: pose (4x4) of the tool link in the URDF root frame at joint positions ``q``."""
        pin.framesForwardKinematics(self._model, self._data, self._q(q))
        return np.array(self._data.oMf[self._tool].homogeneous)

    def camera_pose(self, q: ArrayLike, fTc: ArrayLike) -> FloatArray:
        """``wTc = wTf(q) @ fTc`` for a camera rigidly mounted on the tool link (hand-eye ``fTc``)."""
        return self.forward(q) @ checked_pose(fTc, "fTc")

    def camera_jacobian(self, q: ArrayLike, fTc: ArrayLike) -> FloatArray:
        """``J`` (6 x n) with ``(V_c, W_c) = J @ qdot``: camera twist in camera axes (m/s, rad/s).

        ``V_c`` is the velocity of the camera origin, ``W_c`` the angular velocity, as in
        :mod:`protocol.frames`. ``J = Ad(cTf) J_f`` with ``J_f`` the tool link's LOCAL Jacobian.
        """
        cTf = inv_transform(checked_pose(fTc, "fTc"))
        J_f = pin.computeFrameJacobian(self._model, self._data, self._q(q), self._tool, pin.LOCAL)
        return pin.SE3(cTf[:3, :3], cTf[:3, 3]).toActionMatrix() @ J_f

    def link_transforms(self, q: ArrayLike) -> list[tuple[str, str, FloatArray]]:
        """``(parent, link, parentTlink)`` for every URDF link below the root at joints ``q``, parents
        first: what a viewer places the links (and their meshes) by."""
        pin.framesForwardKinematics(self._model, self._data, self._q(q))
        frames = self._model.frames
        out = []
        for i, frame in enumerate(frames):
            if frame.type != pin.FrameType.BODY:
                continue
            parent = frame.parentFrame
            while parent != 0 and frames[parent].type != pin.FrameType.BODY:
                parent = frames[parent].parentFrame
            if parent == 0 and frames[0].type != pin.FrameType.BODY:
                continue  # the URDF's root link: nothing above it
            pTl = self._data.oMf[parent].inverse() * self._data.oMf[i]
            out.append((frames[parent].name, frame.name, np.array(pTl.homogeneous)))
        return out
