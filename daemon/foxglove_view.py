"""What a cycle looks like in Foxglove: the channels, and the messages made from a :class:`CycleView`.

The recording and the live view both log through :class:`ViewChannels` on a Foxglove context of
their own, so a file and a live session have the same topics and schemas (Foxglove's own where one
exists, protobuf-encoded by the SDK; JSON with a JSON schema for the daemon's own):

- ``/contour/camera`` (``foxglove.CompressedImage``, frame ``camera``), JPEG or PNG, with
  ``/contour/camera/annotations`` (``foxglove.ImageAnnotations``) and
  ``/contour/camera/calibration`` (``foxglove.CameraCalibration``: the frustum in the 3D panel, from
  the controller's rough focal length, not a calibration), all three at the same timestamp;
- ``/tf`` (``foxglove.FrameTransforms``): ``world`` -> ``link_base`` -> ``link1`` ... ``link6``
  (the flange) -> ``camera`` -> ``object_plane`` (the plane estimate, while there is one);
- ``/robot_description`` (``std_msgs/String``, JSON): the arm's URDF, which the 3D panel draws on
  those frames, once a second (a viewer that connects later gets it too);
- ``/contour/scene`` (``foxglove.SceneUpdate``): the estimated object plane and the arm's skeleton
  (the line through its joints, drawn where no mesh is);
- ``/contour/state``, ``/contour/event``: :class:`protocol.messages.State` and ``Event``;
- ``/contour/invariants`` (div, curl, def1, def2 measured and planned, 1/s) and ``/contour/twist``
  (the commanded camera twist, m/s and rad/s): plottable numbers, the paper's Figs. 4 and 5.

Every message of a cycle carries the cycle's wall-clock time as log time and timestamp, so the
image, its annotations, the transforms and the state of one cycle line up.

Annotation colours (the legend is also written on the image): tracked contour green, with its
control points; the contour the plan wants now orange; the goal (the template while positioning,
the held view while tracking) blue.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import foxglove
import numpy as np
from foxglove import channels as fc
from foxglove import messages as fm
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from daemon.control.kinematics import ArmKinematics
from daemon.service import CycleView
from protocol import messages as m
from protocol.frames import plane_normal

FloatArray = NDArray[np.float64]

CONTOUR_SAMPLES = 80
"""Points a contour is drawn with."""

TRACKED = (0.1, 0.9, 0.1)
PLANNED = (1.0, 0.55, 0.0)
GOAL = (0.2, 0.5, 1.0)
LEGEND = (("tracked", TRACKED), ("planned", PLANNED), ("goal", GOAL))
"""Annotation colours (RGB in [0, 1])."""

STATIC_INTERVAL_NS = 1_000_000_000
"""How often what does not change (the URDF) is sent again, for viewers that come later."""

PLANE_SIZE = 0.3
"""Side (m) of the square drawn for the estimated object plane."""


def _json_schema(name: str, schema: dict[str, Any]) -> foxglove.Schema:
    return foxglove.Schema(name=name, encoding="jsonschema", data=json.dumps(schema).encode())


def _numbers(*names: str) -> dict[str, Any]:
    return {"type": "object", "properties": {n: {"type": "number"} for n in names}}


INVARIANTS = ("div", "curl", "def1", "def2")
TWIST = ("vx", "vy", "vz", "wx", "wy", "wz")
JSON_SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    "/contour/state": ("contourservo.State", m.State.model_json_schema()),
    "/contour/event": ("contourservo.Event", m.Event.model_json_schema()),
    "/contour/invariants": ("contourservo.Invariants", {"type": "object", "properties": {
        "measured": _numbers(*INVARIANTS), "planned": _numbers(*INVARIANTS)}}),
    "/contour/twist": ("contourservo.Twist", _numbers(*TWIST)),
    "/robot_description": ("std_msgs/String", {"type": "object", "properties": {"data": {"type": "string"}}}),
}


class ViewChannels:
    """Every channel of the view, on one Foxglove context (one context per sink: a recording, a server)."""

    def __init__(self, context: foxglove.Context) -> None:
        self.image = fc.CompressedImageChannel("/contour/camera", context=context)
        self.annotations = fc.ImageAnnotationsChannel("/contour/camera/annotations", context=context)
        self.calibration = fc.CameraCalibrationChannel("/contour/camera/calibration", context=context)
        self.transforms = fc.FrameTransformsChannel("/tf", context=context)
        self.scene = fc.SceneUpdateChannel("/contour/scene", context=context)
        self.json = {topic: foxglove.Channel(topic, schema=_json_schema(name, schema), message_encoding="json",
                                             context=context) for topic, (name, schema) in JSON_SCHEMAS.items()}

    def topics(self) -> dict[str, str]:
        """Topic -> schema name, as a viewer sees them advertised."""
        typed = (self.image, self.annotations, self.calibration, self.transforms, self.scene)
        return {c.topic(): c.schema_name() or "" for c in typed} | {
            t: c.schema_name() or "" for t, c in self.json.items()}


@dataclass(frozen=True)
class ArmModel:
    """What the 3D panel draws the arm from: the URDF (path, scale), its flange link and ``fTc``."""

    urdf: Path
    scale: float
    tool_link: str
    fTc: FloatArray


@dataclass(frozen=True)
class ViewOptions:
    """What a sink shows: the arm (None: no 3D arm), the focal length (pixels) the servo assumes, for
    the frustum (None: the image's larger side), and images at most one every ``image_interval`` s
    of the daemon's clock (None: no images)."""

    arm: ArmModel | None = None
    focal_px: float | None = None
    image_interval: float | None = 0.5
    image_format: Literal["jpeg", "png"] = "png"
    jpeg_quality: int = 80


class ViewPainter:
    """Turns cycles and events into messages on :class:`ViewChannels`; runs on a sink's own thread
    (it holds its own kinematics: pinocchio's buffers are not shared across threads)."""

    def __init__(self, channels: ViewChannels, options: ViewOptions) -> None:
        self.channels = channels
        arm = self.arm = options.arm
        self.focal_px = options.focal_px
        self.image_interval = options.image_interval
        self.image_format = options.image_format
        self.jpeg_quality = options.jpeg_quality
        self._kinematics = ArmKinematics(arm.urdf, arm.tool_link, scale=arm.scale) if arm is not None else None
        self._urdf = _scaled_urdf(arm.urdf.read_text(), arm.scale) if arm is not None else None
        self._last_image: float | None = None
        self._last_static: int | None = None

    def event(self, wall_ns: int, event: m.Event) -> None:
        self.channels.json["/contour/event"].log(event.model_dump_json().encode(), log_time=wall_ns)

    def cycle(self, view: CycleView) -> None:
        """All the messages of one cycle, at its wall-clock time."""
        ns, state = view.wall_ns, view.state
        stamp = fm.Timestamp(*divmod(ns, 1_000_000_000))
        self._static(ns)
        if view.image is not None and self._image_due(state.timing.t):
            self._image(stamp, ns, view)
        if self._kinematics is not None and state.joint_positions:
            self._transforms(stamp, ns, state)
        self.channels.json["/contour/state"].log(state.model_dump_json().encode(), log_time=ns)
        signals = self.channels.json
        invariants = {k: dict(zip(INVARIANTS, v)) for k, v in (("measured", state.invariants_measured),
                                                                ("planned", state.invariants_planned)) if v}
        if invariants:
            signals["/contour/invariants"].log(json.dumps(invariants).encode(), log_time=ns)
        if state.twist is not None:
            signals["/contour/twist"].log(json.dumps(dict(zip(TWIST, state.twist))).encode(), log_time=ns)

    def _image_due(self, t: float) -> bool:
        if self.image_interval is None or (self._last_image is not None
                                           and t - self._last_image < self.image_interval - 1e-6):  # 0.7 - 0.6 < 0.1
            return False
        self._last_image = t
        return True

    def _static(self, ns: int) -> None:
        if self._urdf is None or (self._last_static is not None and ns - self._last_static < STATIC_INTERVAL_NS):
            return
        self._last_static = ns
        self.channels.json["/robot_description"].log(json.dumps({"data": self._urdf}).encode(), log_time=ns)

    def _image(self, stamp: fm.Timestamp, ns: int, view: CycleView) -> None:
        assert view.image is not None
        params = [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality] if self.image_format == "jpeg" else []
        ok, data = cv2.imencode(".jpg" if self.image_format == "jpeg" else ".png", view.image, params)
        if not ok:
            raise ValueError(f"{self.image_format} encoding failed")
        self.channels.image.log(fm.CompressedImage(timestamp=stamp, frame_id="camera", data=data.tobytes(),
                                                   format=self.image_format), log_time=ns)
        self.channels.annotations.log(annotations(stamp, view), log_time=ns)
        height, width = view.image.shape[:2]
        f = self.focal_px if self.focal_px is not None else float(max(width, height))
        cx, cy = width / 2.0, height / 2.0
        self.channels.calibration.log(fm.CameraCalibration(
            timestamp=stamp, frame_id="camera", width=width, height=height, distortion_model="plumb_bob",
            D=[0.0] * 5, K=[f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0], R=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
            P=[f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0]), log_time=ns)

    def _transforms(self, stamp: fm.Timestamp, ns: int, state: m.State) -> None:
        assert self._kinematics is not None and self.arm is not None
        q = np.asarray(state.joint_positions, dtype=float)
        links = self._kinematics.link_transforms(q)
        chain = [*links, (self.arm.tool_link, "camera", self.arm.fTc)]
        if state.plane is not None:
            chain.append(("camera", "object_plane", plane_pose(state.plane.p, state.plane.q, state.plane.d)))
        self.channels.transforms.log(fm.FrameTransforms(transforms=[
            _transform(stamp, parent, child, T) for parent, child, T in chain]), log_time=ns)
        self.channels.scene.log(self._scene(stamp, links, state.plane is not None), log_time=ns)

    def _scene(self, stamp: fm.Timestamp, links: list[tuple[str, str, FloatArray]],
               plane: bool) -> fm.SceneUpdate:
        root = links[0][0] if links else "world"
        poses = {root: np.eye(4)}
        for parent, child, T in links:
            poses[child] = poses[parent] @ T
        joints = [fm.Point3(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])) for T in poses.values()]
        entities = [fm.SceneEntity(timestamp=stamp, frame_id=root, id="arm-skeleton", lines=[fm.LinePrimitive(
            type=fm.LinePrimitiveLineType.LineStrip, thickness=4.0, scale_invariant=True, points=joints,
            color=fm.Color(r=0.8, g=0.8, b=0.8, a=1.0))])]
        if plane:
            entities.append(fm.SceneEntity(timestamp=stamp, frame_id="object_plane", id="object-plane",
                                           frame_locked=True, cubes=[fm.CubePrimitive(
                                               size=fm.Vector3(x=PLANE_SIZE, y=PLANE_SIZE, z=0.002),
                                               color=fm.Color(r=GOAL[0], g=GOAL[1], b=GOAL[2], a=0.4))]))
        return fm.SceneUpdate(entities=entities)


def annotations(stamp: fm.Timestamp, view: CycleView) -> fm.ImageAnnotations:
    """The tracked, planned and goal contours of ``view`` as points annotations, with a legend."""
    points = []
    for contour, rgb in ((view.goal, GOAL), (view.planned, PLANNED), (view.tracked, TRACKED)):
        if contour is not None:
            points.append(_points(stamp, contour.points(CONTOUR_SAMPLES), rgb, fm.PointsAnnotationType.LineLoop))
    if view.tracked is not None:
        points.append(_points(stamp, view.tracked.control_points, TRACKED, fm.PointsAnnotationType.Points, 3.0))
    texts = [fm.TextAnnotation(timestamp=stamp, position=fm.Point2(x=4.0, y=12.0 + 12.0 * i), text=name,
                               font_size=10.0, text_color=_color(rgb), background_color=fm.Color(a=0.5))
             for i, (name, rgb) in enumerate(LEGEND)]
    return fm.ImageAnnotations(timestamp=stamp, points=points, texts=texts)


def _points(stamp: fm.Timestamp, xy: FloatArray, rgb: tuple[float, float, float],
            kind: fm.PointsAnnotationType, thickness: float = 1.5) -> fm.PointsAnnotation:
    return fm.PointsAnnotation(timestamp=stamp, type=kind, points=[fm.Point2(x=float(x), y=float(y)) for x, y in xy],
                               outline_color=_color(rgb), thickness=thickness)


def _color(rgb: tuple[float, float, float]) -> fm.Color:
    return fm.Color(r=rgb[0], g=rgb[1], b=rgb[2], a=1.0)


def plane_pose(p: float, q: float, d: float) -> FloatArray:
    """``cTp``: a frame on the plane ``Z = pX + qY + d`` at its point on the optical axis, its z axis
    the normal towards the camera, its x axis the camera's X laid on the plane."""
    n = plane_normal(p, q)
    x = np.array([1.0, 0.0, p])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(n, x), n])
    T[:3, 3] = (0.0, 0.0, d)
    return T


def _transform(stamp: fm.Timestamp, parent: str, child: str, T: FloatArray) -> fm.FrameTransform:
    x, y, z, w = (float(v) for v in Rotation.from_matrix(T[:3, :3]).as_quat())
    return fm.FrameTransform(timestamp=stamp, parent_frame_id=parent, child_frame_id=child,
                             translation=fm.Vector3(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
                             rotation=fm.Quaternion(x=x, y=y, z=z, w=w))


def _scaled_urdf(text: str, scale: float) -> str:
    """The URDF as the viewer must draw it: meshes scaled like the kinematics (``[model] scale``)."""
    if scale == 1.0:
        return text
    root = ET.fromstring(text)
    for visual in root.iter("visual"):
        for mesh in visual.iter("mesh"):
            mesh.set("scale", " ".join(f"{scale * float(v):g}" for v in (mesh.get("scale") or "1 1 1").split()))
        origin = visual.find("origin")
        if origin is not None and origin.get("xyz"):
            origin.set("xyz", " ".join(f"{scale * float(v):g}" for v in origin.get("xyz", "").split()))
    return ET.tostring(root, encoding="unicode")
