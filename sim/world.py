"""The simulated world: an xArm6 with a flange camera, a table and a planar target, in PyBullet.

Frames: the world frame ``w`` is the robot's base frame (z up); ``f`` is the flange, the URDF frame
of ``link6``; ``c`` is the camera (OpenCV axes, :mod:`protocol.frames`), fixed to the flange by the
hand-eye transform ``fTc``; ``o`` is the target's own frame (:mod:`sim.targets`).

Time is virtual and lockstep: nothing here reads a clock. :meth:`World.step` advances the physics by
``dt`` in fixed substeps of ``1 / physics_hz``, carrying any fraction of a substep over to the next
call, so that ``step(0.1)`` at 240 Hz is exactly 24 substeps.

Images: the default ``area`` camera integrates light over each pixel's area, as a real sensor
does: the target's top face, projected exactly, covers each pixel by its exact share
(:mod:`sim.coverage`), in the greys PyBullet's software renderer (``ER_TINY_RENDERER``, no GPU)
shades the face and the table with. The ``rendered`` camera takes its pixels from that renderer
itself, ``supersample x supersample`` point samples a pixel averaged; so does the area camera when a
body other than the world's own is in the scene, or the target reaches the near plane. The renderer
samples pixel ``(i, j)`` at window coordinates ``(j, H - 1 - i)`` (integer positions, rows
flipped); the projection matrix built by :func:`gl_projection_matrix` puts that sample at image
point ``x = j, y = i`` of the pinhole model ``x = f X / Z + cx``, which ``tests/sim/test_world.py``
checks against the silhouette edges of rendered targets.

The arm's own meshes are not drawn: from a camera on its flange the arm is never in view, and
drawing them costs about a third of a frame.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from types import TracebackType

import cv2
import numpy as np
import pybullet as p
import pybullet_data
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation, Slerp

from protocol.frames import Intrinsics, inv_transform, project, rot_x, rot_z, transform
from sim.coverage import polygon_coverage
from sim.scene import Lens, Plane, SceneConfig, cover_plane, distractors, draw_plane, light_factor, load_texture, vignette
from sim.targets import TARGET_NAMES, create_target_body, make_target, triangulate

FloatArray = NDArray[np.float64]

URDF = "xarm/xarm6_robot.urdf"
FLANGE_LINK = "link6"
LIFT = 0.0002  # m: how far the target's top face stands above the table top
NEAR, FAR = 0.02, 20.0  # m: clipping planes of the renderer
LIGHT_DIRECTION = (0.4, 0.3, 1.0)  # towards the light, world frame
LIGHT_AMBIENT, LIGHT_DIFFUSE = 0.6, 0.4
GREY_WEIGHTS = np.array([0.299, 0.587, 0.114])  # ITU-R BT.601 luma
DARK, LIGHT = (0.12, 0.12, 0.14, 1.0), (0.85, 0.85, 0.82, 1.0)
CLEAR_RGB = (255, 255, 255)  # TinyRenderer's background where nothing is drawn
CLEAR_RGBA_WORD = np.frombuffer(bytes([*CLEAR_RGB, 255]), dtype=np.uint32)[0]  # the same, one pixel as a word
WINDOW_MARGIN = 1  # px around the target's projected prism rendered with it
CAMERAS = ("area", "rendered")  # WorldConfig.camera
CAMERA = CAMERAS[0]  # the default of WorldConfig.camera
SUPERSAMPLE = 2  # the default of WorldConfig.supersample
MAX_SUPERSAMPLE = 8
FACE_PROBE_HEIGHT = 0.05  # m above the top face, looking straight down, to measure its grey
EXPOSURE = 0.01  # s: the default of WorldConfig.exposure
BLUR_STEP_PX = 0.25
"""px the target's image may move between two samples of an exposure. Against a reference sampled
every 0.02 px, frames of the printed scene moving along the sweep's first pair differ by 0.04 to 0.05
grey levels on average (2 at most, the rounding) at 0.25 px, 0.02 at 0.1 px, well under the sensor's
noise of 2 to 4; 0.25 px halves the cost of a moving textured frame (20 to 9 ms, 33 to 17)."""
MAX_EXPOSURE_SAMPLES = 16

IK_POSITION_TOL = 1e-3  # m, camera position
IK_ANGLE_TOL = np.radians(0.1)  # rad, camera orientation
IK_RESTARTS = 12
IK_PYBULLET_ROUNDS = 2
IK_NEWTON_STEPS = 30
IK_DAMPING = 0.01  # DLS damping of the Newton steps
IK_BRANCHES = 4  # IK solutions of the first pose tried by placement

# Placement of the target (lengths scale with the arm)
# (r, z) of the camera midpoint in front of the base (m, before arm_scale), preferred first: found
# by scanning the score over a grid for the scenario range (distances 0.4-1.0 m, slants up to 50 deg).
PLACEMENT_POINTS = (
    (0.35, 0.0), (0.3, -0.15), (0.4, -0.15), (0.3, 0.45), (0.4, 0.45),
    (0.25, 0.3), (0.2, 0.45), (0.45, 0.0), (0.3, 0.15),
)
PLACEMENT_YAW_OFFSETS = tuple(np.radians([0.0, -25.0, 25.0, -50.0, 50.0]))
TABLE_CLEARANCE = 0.02  # m, smallest distance of the arm from the table and target
CLEARANCE_PROBE = 0.5  # m, distance beyond which clearance is not measured
MIN_JOINT_MARGIN = np.radians(3.0)
MIN_SIGMA_MIN = 0.01  # m/rad
COMFORTABLE_JOINT_MARGIN = np.radians(20.0)
COMFORTABLE_SIGMA_MIN = 0.06  # m/rad
COMFORTABLE_CLEARANCE = 0.10  # m
SHOULDER_HEIGHT = 0.267  # m, joint 2 above the base (URDF)
REACH = 0.2895 + 0.3512 + 0.1232  # m, sum of the URDF's link offsets from joint 2 to the flange


def _default_fTc() -> tuple[tuple[float, ...], ...]:
    """Camera 6 cm off the flange axis, 4 cm in front of the flange, image x along the flange y
    axis and the optical axis tilted 2 degrees off the flange z axis (a mount is never perfect)."""
    T = transform(rot_z(np.pi / 2) @ rot_x(np.radians(2.0)), [0.06, 0.0, 0.04])
    return tuple(tuple(float(v) for v in row) for row in T)


def _check_rigid(T: FloatArray, name: str) -> None:
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"{name} must be a finite 4x4 matrix")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0 or not np.allclose(T[3], [0, 0, 0, 1]):
        raise ValueError(f"{name} must be a rigid transform (rotation, translation, last row 0 0 0 1)")


@dataclass(frozen=True)
class WorldConfig:
    """Everything that makes one simulated run; frozen so that a config can key a cache or a report.

    ``noise_sigma``, ``blur_sigma`` (grey levels, pixels) and ``light_gain`` (image brightness
    factor) shape the images; the noise draws from a generator seeded by ``seed``. ``fTc`` is the
    camera pose in the flange frame as nested tuples (``np.asarray(config.fTc)`` is the 4x4 matrix).
    ``arm_scale`` scales the arm's URDF (``globalScaling``). ``camera`` is ``"area"`` (the default:
    every pixel the exact share of its area the target's top face covers, as a real sensor's pixels
    integrate light) or ``"rendered"`` (TinyRenderer's own pixels). A point-sampled image quantises
    an edge to its samples, and an edge along their grid moves in steps of ``1 / supersample`` px
    with nothing in between: the sweep's goals 0.75 m and more away drifted by up to 3 mm within that
    step at 2 x 2, and ended up to 4 degrees off at one sample a pixel. ``supersample`` is the
    rendered camera's samples per pixel side, also used by the area camera's full-frame renders
    (another body in the scene, the target at the near plane). ``dark_target`` puts a dark target on
    a light table, else a light one on a dark table. ``scene`` prints the table and the target, lays
    distractors about and gives the camera its faults (:mod:`sim.scene`); the default is the plain
    scene, drawn as above. ``exposure`` (s) is the camera's: each frame is the mean of the images
    over that time about its timestamp while the camera moves at the joints' rates (motion blur;
    0: none).
    """

    seed: int = 0
    image_width: int = 256
    image_height: int = 256
    fov_y_deg: float = 45.0
    target: str = "book"
    physics_hz: float = 240.0
    noise_sigma: float = 2.0
    blur_sigma: float = 0.0
    light_gain: float = 1.0
    fTc: tuple[tuple[float, ...], ...] = field(default_factory=_default_fTc)
    arm_scale: float = 1.0
    camera: str = CAMERA
    supersample: int = SUPERSAMPLE
    dark_target: bool = True
    scene: SceneConfig = SceneConfig()
    exposure: float = EXPOSURE

    def __post_init__(self) -> None:
        T = np.asarray(self.fTc, dtype=float)
        _check_rigid(T, "fTc")
        object.__setattr__(self, "fTc", tuple(tuple(float(v) for v in row) for row in T))
        if self.image_width < 2 or self.image_height < 2:
            raise ValueError("image must be at least 2 x 2 pixels")
        if not 1.0 <= self.fov_y_deg <= 150.0:
            raise ValueError(f"fov_y_deg must be within 1..150 degrees, got {self.fov_y_deg}")
        if self.target not in TARGET_NAMES:
            raise ValueError(f"unknown target {self.target!r}; choose one of {', '.join(TARGET_NAMES)}")
        if self.physics_hz <= 0:
            raise ValueError("physics_hz must be positive")
        if self.noise_sigma < 0 or self.blur_sigma < 0 or not 0 <= self.exposure <= 1.0:
            raise ValueError("noise_sigma and blur_sigma must be >= 0, exposure within 0 to 1 s")
        if self.light_gain <= 0 or self.arm_scale <= 0:
            raise ValueError("light_gain and arm_scale must be positive")
        if self.camera not in CAMERAS:
            raise ValueError(f"unknown camera {self.camera!r}; choose one of {', '.join(CAMERAS)}")
        if not 1 <= self.supersample <= MAX_SUPERSAMPLE:
            raise ValueError(f"supersample must be within 1..{MAX_SUPERSAMPLE}")

    @property
    def intrinsics(self) -> Intrinsics:
        """The camera's pinhole: the image's size and its vertical field of view."""
        return Intrinsics.from_fov(self.image_width, self.image_height, self.fov_y_deg)


class UnreachableError(RuntimeError):
    """No joint configuration puts the camera at the asked pose (out of reach, limits, collision)."""


def pose_matrix(position: Sequence[float], quaternion: Sequence[float]) -> FloatArray:
    """4x4 pose from a PyBullet position and ``(x, y, z, w)`` quaternion."""
    return transform(Rotation.from_quat(quaternion).as_matrix(), position)


def pose_tuple(T: ArrayLike) -> tuple[list[float], list[float]]:
    """PyBullet position and ``(x, y, z, w)`` quaternion of a 4x4 pose."""
    M = np.asarray(T, dtype=float)
    return M[:3, 3].tolist(), Rotation.from_matrix(M[:3, :3]).as_quat().tolist()


def rotation_angle(R: ArrayLike) -> float:
    """Angle (rad) of a rotation matrix, robust near 0 and pi."""
    return float(np.linalg.norm(Rotation.from_matrix(np.asarray(R, dtype=float)).as_rotvec()))


def gl_view_matrix(wTc: ArrayLike) -> list[float]:
    """PyBullet (OpenGL, column-major) view matrix of an OpenCV camera at ``wTc``.

    The OpenGL camera frame ``g`` has Y up and looks along -Z: ``gTc = diag(1, -1, -1)``.
    """
    gTw = np.diag([1.0, -1.0, -1.0, 1.0]) @ inv_transform(wTc)
    return gTw.T.reshape(-1).tolist()


def gl_projection_matrix(intr: Intrinsics, near: float = NEAR, far: float = FAR) -> list[float]:
    """PyBullet (column-major) projection matrix that renders the pinhole ``intr`` exactly.

    The tiny renderer samples pixel column ``j`` at NDC ``x = 2 j / W - 1`` and row ``i`` at NDC
    ``y = 1 - 2 (i + 1) / H``; equating these with the projection of a camera point ``(X, Y, Z)``
    (OpenGL point ``(X, -Y, -Z)``) at ``x = f X / Z + cx``, ``y = f Y / Z + cy`` gives the entries.
    """
    W, H = intr.width, intr.height
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * intr.f / W
    P[0, 2] = 1.0 - 2.0 * intr.cx / W
    P[1, 1] = 2.0 * intr.f / H
    P[1, 2] = 2.0 * (intr.cy + 1.0) / H - 1.0
    P[2, 2] = -(far + near) / (far - near)
    P[2, 3] = -2.0 * far * near / (far - near)
    P[3, 2] = -1.0
    return P.T.reshape(-1).tolist()


def interpolate_path(poses: Sequence[FloatArray], steps: int) -> list[FloatArray]:
    """The poses with ``steps`` more between each consecutive pair: positions interpolated in
    direction (great circle about the target origin) and distance, orientations by slerp."""
    if steps < 0:
        raise ValueError("steps must be >= 0")
    out = [poses[0]]
    for A, B in zip(poses[:-1], poses[1:], strict=True):
        slerp = Slerp([0.0, 1.0], Rotation.from_matrix([A[:3, :3], B[:3, :3]]))
        ra, rb = np.linalg.norm(A[:3, 3]), np.linalg.norm(B[:3, 3])
        ua, ub = A[:3, 3] / ra, B[:3, 3] / rb
        omega = np.arccos(np.clip(ua @ ub, -1.0, 1.0))
        for u in np.arange(1, steps + 2) / (steps + 1):
            if omega > 1e-9:
                direction = (np.sin((1 - u) * omega) * ua + np.sin(u * omega) * ub) / np.sin(omega)
            else:
                direction = ua
            out.append(transform(slerp([u]).as_matrix()[0], ((1 - u) * ra + u * rb) * direction))
    return out


def supersampled(intr: Intrinsics, s: int) -> Intrinsics:
    """Intrinsics of an ``s``-times finer image whose ``s x s`` block means give the image of ``intr``.

    Fine pixel ``J`` has its centre at coarse ``x = (J + 0.5) / s - 0.5``; a block's mean sits on
    the coarse pixel centre.
    """
    return Intrinsics(
        f=intr.f * s,
        cx=s * (intr.cx + 0.5) - 0.5,
        cy=s * (intr.cy + 0.5) - 0.5,
        width=intr.width * s,
        height=intr.height * s,
    )


def _inside_point(poly: ArrayLike) -> FloatArray:
    """A point well inside the simple CCW polygon ``poly`` (M, 2): the centroid of the largest
    triangle of its triangulation."""
    P = np.asarray(poly, dtype=float)
    T = triangulate(P)
    a, b, c = P[T[:, 0]], P[T[:, 1]], P[T[:, 2]]
    areas = (b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]
    k = int(np.argmax(areas))
    return (a[k] + b[k] + c[k]) / 3.0


def _in_camera(poly: ArrayLike, cTo: FloatArray, z: float = 0.0) -> FloatArray:
    """Camera-frame points (M, 3) of target-frame points ``poly`` (M, 2) at height ``z`` (m)."""
    P = np.asarray(poly, dtype=float)
    return np.column_stack([P, np.full(len(P), z)]) @ cTo[:3, :3].T + cTo[:3, 3]


class World:
    """One PyBullet client in DIRECT mode holding the arm, its camera, a table and a target.

    ``light_gain`` starts at the config's value and may be changed between frames (a lighting
    change); ``time`` is the virtual time in seconds; ``placement_joints`` holds the joint angles
    found by the last :meth:`place_object_for`. Close it (or use it as a context manager).
    """

    def __init__(self, config: WorldConfig = WorldConfig()) -> None:
        self.config = config
        self.intrinsics = config.intrinsics
        self.fTc: FloatArray = np.asarray(config.fTc, dtype=float)
        self.target = make_target(config.target)
        self.light_gain = config.light_gain  # may be changed between frames for a lighting change
        self.time = 0.0
        self.placement_joints: list[FloatArray] = []  # set by place_object_for
        self._rng = np.random.default_rng(config.seed)
        self._carry = 0.0  # substeps owed to the physics by earlier step() calls
        self._face_grey: float | None = None  # measured when first needed after the target moved
        self._planes: list[Plane] | None = None  # the scene's table and distractors, laid once the target is placed
        self._still: tuple[bytes, NDArray[np.float32]] | None = None
        """The last textured scene drawn, by the camera's and the target's poses: an arm at rest sees
        it again (:meth:`_scene_grey`)."""
        self._lay(config.scene)
        self._closed = False
        self.client: int = p.connect(p.DIRECT)
        try:
            self._build()
        except BaseException:
            p.disconnect(physicsClientId=self.client)
            self._closed = True
            raise

    # ----------------------------------------------------------------- scene
    def _build(self) -> None:
        c = self.client
        cfg = self.config
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=c)
        # No gravity: a real arm's joint velocity loops compensate it, while PyBullet's velocity motors
        # let a loaded joint sag by ~1e-4 rad/s, a velocity disturbance no drive would have.
        p.setGravity(0.0, 0.0, 0.0, physicsClientId=c)
        p.setTimeStep(1.0 / cfg.physics_hz, physicsClientId=c)
        self.robot: int = p.loadURDF(URDF, useFixedBase=True, globalScaling=cfg.arm_scale, physicsClientId=c)
        revolute = []
        for j in range(p.getNumJoints(self.robot, physicsClientId=c)):
            info = p.getJointInfo(self.robot, j, physicsClientId=c)
            if info[2] == p.JOINT_REVOLUTE:
                revolute.append((j, info[8], info[9], info[10], info[11]))
            if info[12].decode() == FLANGE_LINK:
                self.flange_link = j
        if len(revolute) != 6:
            raise RuntimeError(f"{URDF} should have 6 revolute joints, found {len(revolute)}")
        self.joint_indices: list[int] = [r[0] for r in revolute]
        self._lower = np.array([r[1] for r in revolute])
        self._upper = np.array([r[2] for r in revolute])
        self._max_force = np.array([r[3] for r in revolute])
        self._max_velocity = np.array([r[4] for r in revolute])
        for link in range(-1, p.getNumJoints(self.robot, physicsClientId=c)):  # never in view: not drawn
            p.changeVisualShape(self.robot, link, rgbaColor=[1, 1, 1, 0], physicsClientId=c)
        self.command_joint_velocities(np.zeros(6))

        target_rgba, table_rgba = (DARK, LIGHT) if cfg.dark_target else (LIGHT, DARK)
        s = cfg.arm_scale
        stand_half = [0.1 * s, 0.1 * s, 0.75]
        stand = p.createCollisionShape(p.GEOM_BOX, halfExtents=stand_half, physicsClientId=c)
        # Not drawn either: with the table top painted rather than rasterized (see _show_table), the
        # stand's part below the table top would show through it.
        stand_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=stand_half, rgbaColor=[0.5, 0.5, 0.5, 0], physicsClientId=c)
        self.stand = p.createMultiBody(0.0, stand, stand_vis, basePosition=[0, 0, -0.75], physicsClientId=c)
        # The stand only carries the arm: joint-space moves between views may pass its links close by,
        # and a contact there would jam the velocity motors, so the arm does not collide with it.
        for link in range(-1, p.getNumJoints(self.robot, physicsClientId=c)):
            p.setCollisionFilterPair(self.robot, self.stand, link, -1, 0, physicsClientId=c)
        self._table_half = [2.5, 2.5, 0.025]
        table = p.createCollisionShape(p.GEOM_BOX, halfExtents=self._table_half, physicsClientId=c)
        table_vis = p.createVisualShape(
            p.GEOM_BOX,
            halfExtents=self._table_half,
            rgbaColor=list(table_rgba),
            specularColor=[0, 0, 0],
            physicsClientId=c,
        )
        self.table = p.createMultiBody(0.0, table, table_vis, physicsClientId=c)
        self._table_rgba = list(table_rgba)
        self.object = create_target_body(self.target, c, target_rgba)
        self._face_probe = _inside_point(self.target.outline_2d)
        self._place(transform(np.eye(3), [0.5 * s, 0.0, -0.3 * s]))
        self.reset_joints(self.home_joints())
        self._table_grey = self._measure_table_grey()
        self._show_table(False)
        self._n_bodies = p.getNumBodies(physicsClientId=c)

    # The table top is flat and lit by a directional light, so the renderer shades it one uniform grey.
    # Rasterizing its two 5 m triangles costs TinyRenderer about 16 of 20 ms a frame, so it is hidden
    # and that grey, measured once from the renderer itself, is painted where nothing else was drawn
    # (the renderer's clear colour). ``render(rasterize_table=True)`` draws it for comparison.
    def _show_table(self, visible: bool) -> None:
        self._show(self.table, self._table_rgba, visible)

    def _show(self, body: int, rgba: Sequence[float], visible: bool) -> None:
        """Show or hide ``body`` (of colour ``rgba``) by its alpha: TinyRenderer skips what is clear."""
        p.changeVisualShape(body, -1, rgbaColor=[*rgba[:3], 1.0 if visible else 0.0], physicsClientId=self.client)

    def _face(self) -> float:
        """Grey level (before noise and gain) of the target's top face, lit as it lies now."""
        if self._face_grey is None:
            x, y = self._face_probe
            oTc = transform(np.diag([1.0, -1.0, -1.0]), [x, y, FACE_PROBE_HEIGHT])
            rgb = self._render_rgba(self.object_pose() @ oTc, Intrinsics.from_fov(8, 8, 4.0))[..., :3]
            self._face_grey = float(np.median(rgb @ GREY_WEIGHTS))
        return self._face_grey

    def _measure_table_grey(self) -> float:
        """Grey level (before noise and gain) of the table top, rendered looking straight down at it."""
        z = self.table_height()
        x, y = self.object_pose()[:2, 3] + 1.0  # a metre off the target, still on the 5 m table
        wTc = transform(np.diag([1.0, -1.0, -1.0]), [x, y, z + 0.3])
        intr = Intrinsics.from_fov(8, 8, 10.0)
        rgb = self._render_rgba(wTc, intr)[..., :3]
        return float(np.median(rgb @ GREY_WEIGHTS))

    def home_joints(self) -> FloatArray:
        """A comfortable configuration: the flange in front of the base, pointing down and forwards."""
        return np.array([0.0, -0.3, -1.2, 0.0, 1.0, 0.0])

    # ---------------------------------------------------------------- joints
    def joint_positions(self) -> FloatArray:
        """Joint angles (rad), shape (6,)."""
        states = p.getJointStates(self.robot, self.joint_indices, physicsClientId=self.client)
        return np.array([s[0] for s in states])

    def joint_velocities(self) -> FloatArray:
        """Joint rates (rad/s), shape (6,)."""
        states = p.getJointStates(self.robot, self.joint_indices, physicsClientId=self.client)
        return np.array([s[1] for s in states])

    def joint_limits(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(lower, upper, max_velocity)`` from the URDF (rad, rad, rad/s), each (6,)."""
        return self._lower.copy(), self._upper.copy(), self._max_velocity.copy()

    def reset_joints(self, q: ArrayLike) -> None:
        """Teleport the arm to ``q`` (rad) at rest; the velocity command is reset to zero."""
        qv = self._check_joints(q, "q")
        for j, qj in zip(self.joint_indices, qv, strict=True):
            p.resetJointState(self.robot, j, float(qj), 0.0, physicsClientId=self.client)
        self.command_joint_velocities(np.zeros(6))

    def command_joint_velocities(self, qdot: ArrayLike) -> None:
        """Velocity motors at ``qdot`` (rad/s), clipped to the joints' rated speed and driven with at
        most their rated torque; the command holds until the next one."""
        v = np.clip(self._check_joints(qdot, "qdot"), -self._max_velocity, self._max_velocity)
        p.setJointMotorControlArray(
            self.robot,
            self.joint_indices,
            p.VELOCITY_CONTROL,
            targetVelocities=v.tolist(),
            forces=self._max_force.tolist(),
            physicsClientId=self.client,
        )

    def _check_joints(self, q: ArrayLike, name: str) -> FloatArray:
        qv = np.asarray(q, dtype=float).reshape(-1)
        if qv.shape != (6,) or not np.all(np.isfinite(qv)):
            raise ValueError(f"{name} must be 6 finite numbers, got {np.asarray(q).tolist()}")
        return qv

    # ------------------------------------------------------------------ time
    def step(self, dt: float) -> None:
        """Advance the virtual time by ``dt`` seconds (physics in fixed substeps)."""
        if not np.isfinite(dt) or dt < 0:
            raise ValueError(f"dt must be finite and >= 0, got {dt}")
        self._carry += dt * self.config.physics_hz
        n = int(np.floor(self._carry + 1e-6))
        self._carry -= n
        for _ in range(n):
            p.stepSimulation(physicsClientId=self.client)
        self.time += dt

    # ----------------------------------------------------------------- poses
    def flange_pose(self) -> FloatArray:
        """``wTf``: the URDF frame of link6 in the world, 4x4."""
        s = p.getLinkState(self.robot, self.flange_link, computeForwardKinematics=True, physicsClientId=self.client)
        return pose_matrix(s[4], s[5])

    def camera_pose(self) -> FloatArray:
        """``wTc``: the camera in the world (ground truth), 4x4."""
        return self.flange_pose() @ self.fTc

    def object_pose(self) -> FloatArray:
        """``wTo``: the target frame in the world, 4x4."""
        pos, quat = p.getBasePositionAndOrientation(self.object, physicsClientId=self.client)
        return pose_matrix(pos, quat)

    def set_object_pose(self, wTo: ArrayLike) -> None:
        """Place the target at ``wTo`` (the table stays where it is)."""
        T = np.asarray(wTo, dtype=float)
        _check_rigid(T, "wTo")
        pos, quat = pose_tuple(T)
        p.resetBasePositionAndOrientation(self.object, pos, quat, physicsClientId=self.client)
        self._face_grey = None  # a turned face is lit otherwise

    def set_scene(self, scene: SceneConfig) -> None:
        """Lay ``scene`` around the target from now on: a person takes the object from the plain
        sheet it was taught on to the table it is used on (the target keeps its pose)."""
        self.config = replace(self.config, scene=scene)
        self._lay(scene)

    def _lay(self, scene: SceneConfig) -> None:
        for texture in (scene.table_texture, scene.cover_texture):
            if texture is not None:
                load_texture(texture)  # a file that cannot be read is an error now, not in some later frame
        self._lens = Lens.build(*scene.distortion, self.intrinsics) if any(scene.distortion) else None
        self._vignette = vignette(self.intrinsics, scene.vignetting) if scene.vignetting else None
        self._planes = self._still = None

    def set_table_height(self, z_top: float, centre_xy: ArrayLike = (0.0, 0.0)) -> None:
        """Put the table's top face at height ``z_top`` (m, world), centred under ``centre_xy``."""
        x, y = np.asarray(centre_xy, dtype=float)
        pos = [float(x), float(y), float(z_top) - self._table_half[2]]
        p.resetBasePositionAndOrientation(self.table, pos, [0, 0, 0, 1], physicsClientId=self.client)

    def table_height(self) -> float:
        """Height of the table's top face (m, world)."""
        pos, _ = p.getBasePositionAndOrientation(self.table, physicsClientId=self.client)
        return float(pos[2] + self._table_half[2])

    def target_outline(self) -> FloatArray:
        """The target's outline ``(M, 3)`` in its own frame (m)."""
        return self.target.outline.copy()

    # ---------------------------------------------------------------- images
    def render(self, rasterize_table: bool = False) -> NDArray[np.uint8]:
        """The camera's grey image ``(H, W)`` uint8 at the current joint state.

        The target is the only thing in view (the arm is hidden and the table top painted its
        measured grey, see ``_show_table``), so only the window of pixels its silhouette can touch is
        computed (the area camera) or rendered (the rendered camera, and the area camera with other
        bodies in the scene); the rest is the table's grey.
        ``rasterize_table`` renders the whole frame, target and table drawn, for comparison.
        """
        cfg = self.config
        poses = self._exposure_poses() if cfg.exposure > 0 and not rasterize_table else [self.camera_pose()]
        grey = self._grey(poses[0], rasterize_table)
        for wTc in poses[1:]:
            grey += self._grey(wTc, rasterize_table)
        if len(poses) > 1:
            grey /= np.float32(len(poses))
        grey *= self.light_gain * light_factor(cfg.scene, self.time)
        if self._vignette is not None:
            grey *= self._vignette
        if cfg.blur_sigma > 0:
            grey = cv2.GaussianBlur(grey, (0, 0), cfg.blur_sigma, borderType=cv2.BORDER_REPLICATE)
        if self._lens is not None:
            grey = self._lens.apply(grey)
        if cfg.noise_sigma > 0:
            grey += cfg.noise_sigma * self._rng.standard_normal(grey.shape, dtype=np.float32)
        return np.clip(np.rint(grey), 0, 255).astype(np.uint8)

    def _grey(self, wTc: FloatArray, rasterize_table: bool) -> NDArray[np.float32]:
        """The scene's grey (before gain, lens and noise) seen from the camera at ``wTc``."""
        cfg = self.config
        cTo = inv_transform(wTc) @ self.object_pose()
        window = self._target_window(cTo)
        if cfg.scene.textured and not rasterize_table:
            return self._scene_grey(wTc)
        if window is None or rasterize_table:
            return self._render_grey(wTc, 0, 0, cfg.image_width, cfg.image_height, rasterize_table)
        grey = np.full((cfg.image_height, cfg.image_width), self._table_grey, dtype=np.float32)
        x0, y0, x1, y1 = window
        if x1 > x0 and y1 > y0:
            if cfg.camera == "area":
                grey[y0:y1, x0:x1] = self._area_grey(cTo, x0, y0, x1 - x0, y1 - y0)
            else:
                grey[y0:y1, x0:x1] = self._render_grey(wTc, x0, y0, x1 - x0, y1 - y0, False)
        return grey

    def _exposure_poses(self) -> list[FloatArray]:
        """Camera poses over the exposure, centred on now, the joints at their current rates: as many
        as keep the target's image within :data:`BLUR_STEP_PX` from one to the next (at most
        :data:`MAX_EXPOSURE_SAMPLES`), one when it hardly moves. The frame is their mean image, so
        an edge that moves is smeared over its path, centred where it is at the frame's time."""
        q, qdot = self.joint_positions(), self.joint_velocities()
        half = 0.5 * self.config.exposure
        if not np.any(qdot):
            return [self.camera_pose()]
        with self._joints_restored():
            ends = []
            for s in (-half, half):
                self._set_joints_quietly(q + s * qdot)
                ends.append(self.camera_pose())
            outline = [project(_in_camera(self.target.outline_2d, inv_transform(wTc) @ self.object_pose()),
                               self.intrinsics) for wTc in ends]
            n = int(min(MAX_EXPOSURE_SAMPLES, max(1, np.ceil(np.max(np.abs(outline[1] - outline[0])) / BLUR_STEP_PX))))
            if n == 1:
                return [self.camera_pose_at(q)]
            poses = []
            for s in -half + (np.arange(n) + 0.5) * (2.0 * half / n):
                self._set_joints_quietly(q + s * qdot)
                poses.append(self.camera_pose())
        return poses

    def camera_pose_at(self, q: ArrayLike) -> FloatArray:
        """``wTc`` with the joints at ``q`` (the arm is left as it is)."""
        with self._joints_restored():
            self._set_joints_quietly(np.asarray(q, dtype=float))
            return self.camera_pose()

    def _scene_grey(self, wTc: FloatArray) -> NDArray[np.float32]:
        """The printed, cluttered scene (before gain and noise): the table, its distractors, then the
        target's top face, each plane through its homography (:func:`sim.scene.draw_plane`). With the
        camera and the target where they were for the last one (an arm at rest: teaching's frames,
        a held pose, the loop idle between requests) it is the last one again, at a copy's cost."""
        scene, intr = self.config.scene, self.intrinsics
        wTo = self.object_pose()
        key = wTc.tobytes() + wTo.tobytes()
        if self._still is not None and self._still[0] == key:  # at rest: the same image, before light and noise
            return self._still[1].copy()
        if self._planes is None:
            wTt = transform(np.eye(3), [0.0, 0.0, self.table_height()])
            if scene.table_texture is not None:
                texture = load_texture(scene.table_texture)
                table = Plane(wTt, None, texture, scene.table_texture_m / max(texture.shape))
            else:
                table = Plane(wTt, None, grey=self._table_grey)
            radius = float(np.max(np.linalg.norm(self.target.outline_2d, axis=1)))
            self._planes = [table, *distractors(scene, self.table_height(), wTo, radius)]
        cTw = inv_transform(wTc)
        canvas = np.empty((intr.height, intr.width), dtype=np.float32)
        for plane in self._planes:
            draw_plane(canvas, plane, cTw, intr)
        outline = self.target.outline_2d
        if scene.cover_texture is not None:
            draw_plane(canvas, cover_plane(load_texture(scene.cover_texture), outline, wTo), cTw, intr)
        else:
            draw_plane(canvas, Plane(wTo, outline, grey=self._face()), cTw, intr)
        self._still = (key, canvas.copy())
        return canvas

    def _target_window(self, cTo: FloatArray) -> tuple[int, int, int, int] | None:
        """``(x0, y0, x1, y1)``: the pixels (clipped to the image, maybe empty) that the target's prism
        can cover, with a pixel of margin; None when part of it is behind the camera's near plane, or
        when bodies other than the world's own have been added."""
        cfg = self.config
        if p.getNumBodies(physicsClientId=self.client) != self._n_bodies:
            return None  # a body added from outside (an occluder) may be anywhere in view
        outline = self.target.outline_2d
        P = np.vstack([_in_camera(outline, cTo), _in_camera(outline, cTo, z=-self.target.thickness)])
        if np.any(P[:, 2] <= NEAR):
            return None
        xy = project(P, self.intrinsics)
        lo = np.floor(xy.min(axis=0)).astype(int) - WINDOW_MARGIN
        hi = np.ceil(xy.max(axis=0)).astype(int) + WINDOW_MARGIN + 1
        x0, y0 = np.clip(lo, 0, [cfg.image_width, cfg.image_height])
        x1, y1 = np.clip(hi, 0, [cfg.image_width, cfg.image_height])
        return int(x0), int(y0), int(max(x1, x0)), int(max(y1, y0))

    def _area_grey(self, cTo: FloatArray, x0: int, y0: int, width: int, height: int) -> NDArray[np.float32]:
        """Grey (before gain and noise) of the ``width x height`` pixels from ``(x0, y0)``: the table's,
        and the face's in the share of each pixel that the target's top face at ``cTo`` covers."""
        outline = project(_in_camera(self.target.outline_2d, cTo), self.intrinsics) - [x0, y0]
        covered = polygon_coverage(outline, width, height).astype(np.float32)
        return np.float32(self._table_grey) + covered * np.float32(self._face() - self._table_grey)

    def _render_grey(self, wTc: FloatArray, x0: int, y0: int, width: int, height: int,
                     rasterize_table: bool) -> NDArray[np.float32]:
        """Grey (before gain and noise) of the ``width x height`` pixels from ``(x0, y0)`` of the camera
        at ``wTc``, rendered ``supersample`` times finer through an off-centre pinhole and
        block-averaged; where nothing was drawn, the table's grey (unless it is drawn)."""
        s = self.config.supersample
        base = self.intrinsics
        window = Intrinsics(f=base.f, cx=base.cx - x0, cy=base.cy - y0, width=width, height=height)
        if rasterize_table:
            self._show_table(True)
        try:
            rgba = self._render_rgba(wTc, supersampled(window, s) if s > 1 else window)
        finally:
            if rasterize_table:
                self._show_table(False)
        grey = cv2.cvtColor(rgba.astype(np.float32), cv2.COLOR_RGBA2GRAY)  # a strided RGB view took 5x as long
        if not rasterize_table:
            grey[rgba.view(np.uint32)[..., 0] == CLEAR_RGBA_WORD] = self._table_grey
        if s > 1:
            grey = cv2.resize(grey, (width, height), interpolation=cv2.INTER_AREA)  # exact s x s block means
        return grey

    def _render_rgba(self, wTc: FloatArray, intr: Intrinsics) -> NDArray[np.uint8]:
        _, _, rgba, _, _ = p.getCameraImage(
            intr.width,
            intr.height,
            viewMatrix=gl_view_matrix(wTc),
            projectionMatrix=gl_projection_matrix(intr),
            lightDirection=list(LIGHT_DIRECTION),
            lightColor=[1.0, 1.0, 1.0],
            lightAmbientCoeff=LIGHT_AMBIENT,
            lightDiffuseCoeff=LIGHT_DIFFUSE,
            lightSpecularCoeff=0.0,
            shadow=0,
            flags=p.ER_NO_SEGMENTATION_MASK,
            renderer=p.ER_TINY_RENDERER,
            physicsClientId=self.client,
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(intr.height, intr.width, 4)

    # ---------------------------------------------------------------- IK
    def solve_ik(self, wTc: ArrayLike) -> FloatArray:
        """Joint angles (6,) that put the camera at ``wTc``, verified to 1 mm and 0.1 degree.

        Tries PyBullet's damped least-squares IK (within the joint limits) from the current state,
        the home configuration and a fixed sequence of random ones, each refined by damped Newton
        steps on the camera pose; the arm's state is left as it was. Raises
        :class:`UnreachableError` if none converges.
        """
        wTc_goal = np.asarray(wTc, dtype=float)
        _check_rigid(wTc_goal, "wTc")
        with self._joints_restored():
            for seed in self._ik_seeds(self.joint_positions()):
                q = self._ik_from(seed, wTc_goal)
                if q is not None:
                    return q
        pos = np.round(wTc_goal[:3, 3], 3).tolist()
        raise UnreachableError(f"no joint configuration puts the camera at {pos} with the asked orientation")

    def move_camera_to(self, wTc: ArrayLike) -> FloatArray:
        """Teleport the arm so that the camera is at ``wTc``; returns the joint angles."""
        q = self.solve_ik(wTc)
        self.reset_joints(q)
        return q

    @contextmanager
    def _joints_restored(self) -> Iterator[None]:
        q0, qd0 = self.joint_positions(), self.joint_velocities()
        try:
            yield
        finally:
            for j, qj, vj in zip(self.joint_indices, q0, qd0, strict=True):
                p.resetJointState(self.robot, j, float(qj), float(vj), physicsClientId=self.client)

    def _ik_seeds(self, q_now: FloatArray | None) -> Iterator[FloatArray]:
        if q_now is not None:
            yield q_now
        yield self.home_joints()
        rng = np.random.default_rng(20240607)  # a fixed sequence: IK is a function of its inputs
        lo, hi = np.maximum(self._lower, -np.pi), np.minimum(self._upper, np.pi)
        for _ in range(IK_RESTARTS):
            yield rng.uniform(lo, hi)

    def _ik_solutions(self, wTc_goal: FloatArray, n: int) -> list[FloatArray]:
        """Up to ``n`` distinct verified solutions (different branches or wrist turns)."""
        found: list[FloatArray] = []
        for seed in self._ik_seeds(None):
            q = self._ik_from(seed, wTc_goal)
            if q is not None and all(np.max(np.abs(q - other)) > 0.3 for other in found):
                found.append(q)
                if len(found) == n:
                    break
        return found

    def _set_joints_quietly(self, q: FloatArray) -> None:
        for j, qj in zip(self.joint_indices, q, strict=True):
            p.resetJointState(self.robot, j, float(qj), 0.0, physicsClientId=self.client)

    def _camera_error(self, q: FloatArray, wTc_goal: FloatArray) -> FloatArray:
        """Pose error (6,) at ``q``: camera position error (m) and rotation vector (rad), world frame."""
        self._set_joints_quietly(q)
        wTc = self.camera_pose()
        e_rot = Rotation.from_matrix(wTc_goal[:3, :3] @ wTc[:3, :3].T).as_rotvec()
        return np.concatenate([wTc_goal[:3, 3] - wTc[:3, 3], e_rot])

    def _camera_jacobian(self, q: FloatArray) -> FloatArray:
        """6x6 world-frame Jacobian of the camera point's velocity and the flange's angular velocity."""
        Jv, Jw = p.calculateJacobian(
            self.robot,
            self.flange_link,
            self.fTc[:3, 3].tolist(),
            q.tolist(),
            [0.0] * 6,
            [0.0] * 6,
            physicsClientId=self.client,
        )
        return np.vstack([np.asarray(Jv), np.asarray(Jw)])

    def _ik_from(self, seed: FloatArray, wTc_goal: FloatArray) -> FloatArray | None:
        """PyBullet's IK from ``seed`` to get close, then :meth:`_newton` to converge."""
        pos, quat = pose_tuple(wTc_goal @ inv_transform(self.fTc))
        q = np.asarray(seed, dtype=float)
        for _ in range(IK_PYBULLET_ROUNDS):
            self._set_joints_quietly(q)
            q = np.array(
                p.calculateInverseKinematics(
                    self.robot,
                    self.flange_link,
                    pos,
                    quat,
                    lowerLimits=self._lower.tolist(),
                    upperLimits=self._upper.tolist(),
                    jointRanges=(self._upper - self._lower).tolist(),
                    restPoses=np.clip(seed, self._lower, self._upper).tolist(),
                    maxNumIterations=100,
                    residualThreshold=1e-8,
                    physicsClientId=self.client,
                )
            )
            q = np.clip(q, self._lower, self._upper)
        return self._newton(q, wTc_goal)

    def _newton(self, q_start: FloatArray, wTc_goal: FloatArray) -> FloatArray | None:
        """Damped Newton steps on the camera pose from ``q_start`` within the joint limits: the
        solution connected to ``q_start`` (None if it does not converge to the IK tolerances)."""
        q = np.asarray(q_start, dtype=float)
        for _ in range(IK_NEWTON_STEPS):
            e = self._camera_error(q, wTc_goal)
            if np.linalg.norm(e[:3]) < 0.1 * IK_POSITION_TOL and np.linalg.norm(e[3:]) < 0.1 * IK_ANGLE_TOL:
                return q
            J = self._camera_jacobian(q)
            q = np.clip(q + J.T @ np.linalg.solve(J @ J.T + IK_DAMPING**2 * np.eye(6), e), self._lower, self._upper)
        e = self._camera_error(q, wTc_goal)
        if np.linalg.norm(e[:3]) < IK_POSITION_TOL and np.linalg.norm(e[3:]) < IK_ANGLE_TOL:
            return q
        return None

    # ---------------------------------------------------------- placement
    def place_object_for(self, oTc_list: Sequence[ArrayLike], path_steps: int = 8) -> FloatArray:
        """Choose and set a pose ``wTo`` of the target on the table from which the camera can reach
        every pose in ``oTc_list`` (target frame) and follow a path through them; returns ``wTo``.

        The path has ``path_steps`` poses between each consecutive pair (:func:`interpolate_path`).
        Candidates put the mean of the camera positions at a few points in front of the arm, the
        target farther out and yawed so that the cameras lie between it and the base (the camera
        looks out and down). For each, a few IK branches of the first pose are followed along the
        path by damped Newton steps (as resolved-rate control would) and scored by their margins
        (:meth:`margins`); the first candidate that is comfortable all along, else the best, wins.
        The table top is moved to the target's height, the arm is left at the first pose, and the
        joint angles of the given poses on the chosen path are kept in :attr:`placement_joints`.
        Raises :class:`UnreachableError` (and leaves the scene as it was) if no candidate is feasible.
        """
        oTcs = [np.asarray(T, dtype=float) for T in oTc_list]
        if not oTcs:
            raise ValueError("need at least one camera pose")
        for T in oTcs:
            _check_rigid(T, "oTc")
            if T[2, 3] <= 0:
                raise UnreachableError("a camera pose is below the target plane (z <= 0 in the target frame)")
        path = interpolate_path(oTcs, path_steps)
        given = [k * (path_steps + 1) for k in range(len(oTcs))]
        m_o = np.mean([T[:3, 3] for T in oTcs], axis=0)
        phi = float(np.arctan2(m_o[1], m_o[0])) if np.hypot(m_o[0], m_o[1]) > 1e-6 else 0.0
        best: tuple[float, FloatArray, list[FloatArray]] | None = None
        wTo_before = self.object_pose()
        table_before = p.getBasePositionAndOrientation(self.table, physicsClientId=self.client)
        with self._joints_restored():
            for M, yaw_offset in self._placement_candidates():
                R = rot_z(np.pi - phi + yaw_offset)
                wTo = transform(R, M - R @ m_o)
                score, qs = self._placement_score(wTo, path)
                if score > 0 and (best is None or score > best[0]):
                    best = (score, wTo, qs)
                    if score >= 1.0:
                        break
        if best is None:
            self.set_object_pose(wTo_before)
            p.resetBasePositionAndOrientation(self.table, *table_before, physicsClientId=self.client)
            raise UnreachableError(f"no placement of the target makes all {len(oTcs)} camera poses reachable")
        _, wTo, qs = best
        self._place(wTo)
        self.placement_joints = [qs[k] for k in given]
        self.reset_joints(qs[0])
        return wTo

    def _placement_candidates(self) -> Iterator[tuple[FloatArray, float]]:
        """Camera-midpoint positions (m, world) and target yaw offsets (rad), preferred first."""
        s = self.config.arm_scale
        for r, z in PLACEMENT_POINTS:
            for yaw_offset in PLACEMENT_YAW_OFFSETS:
                yield np.array([r * s, 0.0, z * s]), yaw_offset

    def _place(self, wTo: FloatArray) -> None:
        self.set_object_pose(wTo)
        self.set_table_height(wTo[2, 3] - LIFT, wTo[:2, 3])
        self._planes = self._still = None  # the distractors lie around where the target is put down, not where it is moved to

    def _placement_score(self, wTo: FloatArray, path: Sequence[FloatArray]) -> tuple[float, list[FloatArray]]:
        """Best score over IK branches of the first pose, and that branch's joint path."""
        s = self.config.arm_scale
        if wTo[2, 3] - LIFT > -TABLE_CLEARANCE * s:
            return 0.0, []  # the table would cut through the arm's base
        flange_positions = np.array([(wTo @ oTc @ inv_transform(self.fTc))[:3, 3] for oTc in path])
        if np.max(np.linalg.norm(flange_positions - [0.0, 0.0, SHOULDER_HEIGHT * s], axis=1)) > REACH * s:
            return 0.0, []  # some flange pose is farther from the shoulder than the stretched arm
        self._place(wTo)
        best: tuple[float, list[FloatArray]] = (0.0, [])
        for q0 in self._ik_solutions(wTo @ path[0], IK_BRANCHES):
            score, qs = self._track(q0, [wTo @ oTc for oTc in path])
            if score > best[0]:
                best = (score, qs)
                if score >= 1.0:
                    break
        return best

    def _track(self, q0: FloatArray, wTc_path: Sequence[FloatArray]) -> tuple[float, list[FloatArray]]:
        """Follow the camera path from ``q0``: ``min`` over it of the margins (each scaled to 1 =
        comfortable, capped at 1), or 0 if it loses the path, hits the table or a joint limit."""
        s = self.config.arm_scale
        score, q, qs = 1.0, q0, []
        for k, wTc in enumerate(wTc_path):
            if k > 0:
                q_next = self._newton(q, wTc)
                if q_next is None:
                    return 0.0, []
                q = q_next
            m = self.margins(q)
            if (
                m["clearance"] < TABLE_CLEARANCE * s
                or m["joint_limit"] < MIN_JOINT_MARGIN
                or m["sigma_min"] < MIN_SIGMA_MIN * s
            ):
                return 0.0, []
            score = min(
                score,
                m["joint_limit"] / COMFORTABLE_JOINT_MARGIN,
                m["sigma_min"] / (COMFORTABLE_SIGMA_MIN * s),
                m["clearance"] / (COMFORTABLE_CLEARANCE * s),
            )
            qs.append(q)
        return score, qs

    def margins(self, q: ArrayLike) -> dict[str, float]:
        """How far ``q`` is from trouble: ``joint_limit`` (rad, smallest distance to a limit),
        ``sigma_min`` (smallest singular value of the camera Jacobian with the angular rows times
        0.2 m, in m/rad) and ``clearance`` (m, arm to table and target, up to 0.5 m). Leaves the
        arm at ``q``."""
        qv = self._check_joints(q, "q")
        self._set_joints_quietly(qv)
        J = self._camera_jacobian(qv)
        J[3:] *= 0.2 * self.config.arm_scale
        clearance = CLEARANCE_PROBE * self.config.arm_scale
        for body in (self.table, self.object):
            points = p.getClosestPoints(self.robot, body, clearance, physicsClientId=self.client)
            clearance = min([clearance] + [c[8] for c in points])
        return {
            "joint_limit": float(np.min(np.minimum(qv - self._lower, self._upper - qv))),
            "sigma_min": float(np.linalg.svd(J, compute_uv=False)[-1]),
            "clearance": float(clearance),
        }

    # ---------------------------------------------------------------- life
    def close(self) -> None:
        """Disconnect the PyBullet client; safe to call more than once."""
        if not self._closed:
            self._closed = True
            p.disconnect(physicsClientId=self.client)

    def __enter__(self) -> World:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
