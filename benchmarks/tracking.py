"""Tracking on photographs with ground truth: contourservo's tracker beside OpenCV's and ViSP's.

    python benchmarks/tracking.py [--frames 150] [--json] [--figure FILE]

Each sequence is a flat object (an L, or the 21 x 15 cm book) sliding and turning on a table while
the camera moves about it (distance, slant, azimuth and roll all change), seen at 10 Hz through the
simulated world's camera (256 x 256, 45 degrees). Every frame is composed from planes, each drawn
exactly through its homography (:func:`sim.scene.draw_plane`): the table (uniform, or a
photograph), the distractors lying on it, then the object's top face (uniform, or a photograph
printed on it), plus the world's sensor noise from a seed. So the true outline of every frame is the
object's polygon projected with its true pose.

Every tracker starts from the truth of frame 0 and sees the same frames:

- ``cs-*``: contourservo's own tracker (:class:`daemon.vision.tracker.AffineTracker`) as the daemon
  runs it: ``predict``, ``samples``, :func:`drivers.edges.search_edges`, ``update``, with
  ``contourd``'s default configuration (no file), in its projective and affine shape spaces, and
  with 40 control points. Its template is the spline fitted to the true first outline, moved by
  the teach step's fit (:func:`daemon.vision.silhouette.teach_fit`: to the tracker's own fixed point,
  or onto the outline for a print the tracker aligns) on frame 0's view, 16 frames of it averaged
  as the teach step does (``Clip.taught``). On a textured table that view is
  taught as the product teaches it there, with the table plain and no clutter (as
  ``--teach-plain``): the daemon refuses to teach on gravel, and the fit there is pulled by stones
  (0.24 and 0.33 px before any tracking, the L and the book).
- ``orb``, ``sift``: OpenCV keypoints of frame 0's object region matched in each frame (ratio
  test), a homography by ``cv2.findHomography`` with MAGSAC++, the first outline mapped through it.
- ``ecc``: ``cv2.findTransformECCWithMask`` in ``MOTION_HOMOGRAPHY`` mode to frame 0, masked to
  the object's region there, started from the previous frame's warp.
- ``visp``: ViSP's model-based edge tracker (``vpMbGenericTracker``, moving edges) given the 3D
  polygon, the intrinsics and the true first pose (``benchmarks/visp/``, built by this script from
  Debian's ``libvisp-dev``; left out, with the reason, when it cannot be built).

The error of a frame is the mean distance from 200 points spread along the tracked outline to the
true polygon (px). A frame is lost when the tracker says so (``cs-*``: its ``lost``; ``orb``,
``sift``: fewer than 10 inlier matches; ``ecc``: no convergence; ``visp``: it gave up on the
frame) or its error exceeds 3 px. ``ms`` is the median time a frame of tracking takes in this
process (ViSP's: of its ``track()`` call), the rendering not counted.
"""

from __future__ import annotations

import argparse
import functools
import json
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from datetime import date
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from daemon.activities import TEACH_FRAMES
from daemon.settings import controller_config
from daemon.vision.appearance_edges import AppearanceEdges
from daemon.vision.profiles import taught_profiles
from daemon.vision.corners import corners_of, polygon_contour
from daemon.vision.silhouette import outline_on_edges, silhouettes, teach_fit
from daemon.vision.tracker import AffineTracker, ProjectiveShapeSpace, ShapeSpace, TrackerConfig
from drivers.edges import search_edges
from protocol.config import load
from protocol.contour import fit_control_points, signed_area
from protocol.frames import inv_transform, project, rot_x, rot_z, transform
from sim.scene import Plane, SceneConfig, cover_plane, distractors, draw_plane, load_texture
from sim.targets import THICKNESS, make_target
from sim.world import WorldConfig

FloatArray = NDArray[np.float64]
Frame = NDArray[np.uint8]

INTRINSICS = WorldConfig().intrinsics
NOISE_SIGMA = WorldConfig.noise_sigma
TABLE_GREY, FACE_GREY = 205.0, 29.0
"""The plain simulated world's greys: its table top and its dark target's face, as its renderer lights them."""

LOST_PX = 3.0
ERROR_SAMPLES = 200
VISP_DIR = Path(__file__).resolve().parent / "visp"


@dataclass(frozen=True)
class Scene:
    """What the planes carry: a photograph (:data:`sim.scene.PHOTOS` name or file) on the object's
    top face and on the table, or None for the plain world's uniform greys; ``clutter``
    distractors on the table (:func:`sim.scene.distractors`)."""

    name: str
    cover: str | None = None
    table: str | None = None
    clutter: int = 0


SCENES = (
    Scene("uniform"),
    Scene("printed", cover="astronaut"),
    Scene("textured", cover="astronaut", table="gravel"),
    Scene("cluttered", cover="astronaut", table="gravel", clutter=12),
)
TARGETS = ("ell", "book")


@dataclass(frozen=True)
class Clip:
    """A rendered sequence: its ``frames`` (uint8) ``dt`` s apart, each frame's true pose ``cTo`` of
    the object, and the object's ``outline`` (M, 2, metres, its own frame, CCW about +z)."""

    frames: list[Frame]
    cTo: list[FloatArray]
    outline: FloatArray
    dt: float
    taught: FloatArray
    """Frame 0's view as contourservo is taught it: :data:`TEACH_FRAMES` frames of it averaged, as
    the daemon's teach step does, on a plain table without clutter where the scene's table is
    textured (the product refuses to teach on one)."""

    def outline_px(self, k: int) -> FloatArray:
        """The true outline (M, 2) of frame ``k`` in pixels."""
        return project_outline(self.outline, self.cTo[k])


def project_outline(outline: FloatArray, cTo: FloatArray) -> FloatArray:
    """The polygon ``outline`` (M, 2, object frame, z = 0) seen from the pose ``cTo``, in pixels."""
    P = np.column_stack([outline, np.zeros(len(outline)), np.ones(len(outline))]) @ cTo.T
    return project(P[:, :3], INTRINSICS)


def camera_pose(t: float) -> FloatArray:
    """``wTc`` at time ``t`` (s): looking at a point near the table's origin from 0.55 to 0.65 m,
    slant 15 to 35 degrees, its azimuth and roll swinging (the view's perspective changes)."""
    d = 0.6 + 0.05 * np.sin(2 * np.pi * t / 11.0)
    slant = np.radians(25.0 + 10.0 * np.sin(2 * np.pi * t / 13.0))
    azimuth = np.radians(30.0 * np.sin(2 * np.pi * t / 17.0))
    roll = np.radians(15.0 * np.sin(2 * np.pi * t / 9.0))
    aim = np.array([0.02 * np.sin(2 * np.pi * t / 7.0), 0.02 * np.cos(2 * np.pi * t / 8.0), 0.0])
    wRc = rot_z(azimuth) @ rot_x(slant) @ rot_x(np.pi) @ rot_z(roll)  # straight down is rot_x(pi)
    return transform(wRc, aim - d * wRc[:, 2])


def object_pose(t: float) -> FloatArray:
    """``wTo`` at time ``t`` (s): the object lying on the table (its top face ``THICKNESS`` above),
    sliding up to 4 cm and turning up to 20 degrees."""
    x, y = 0.04 * np.sin(2 * np.pi * t / 6.0), 0.03 * np.sin(2 * np.pi * t / 5.0)
    return transform(rot_z(np.radians(20.0 * np.sin(2 * np.pi * t / 8.0))), [x, y, THICKNESS])


def render_sequence(scene: Scene, target: str, n_frames: int, seed: int = 0, dt: float = 0.1,
                    noise_sigma: float = NOISE_SIGMA) -> Clip:
    """The ``n_frames`` frames of ``target`` in ``scene`` at ``dt`` s apart, with sensor noise of
    ``noise_sigma`` grey levels drawn from ``seed``."""
    outline = make_target(target).outline_2d
    wTt = np.eye(4)
    if scene.table is None:
        table = Plane(wTt, None, grey=TABLE_GREY)
    else:
        texture = load_texture(scene.table)
        table = Plane(wTt, None, texture, 1.2 / max(texture.shape))  # the photograph spans 1.2 m, as the world's
    radius = float(np.max(np.linalg.norm(outline, axis=1)))
    clutter = distractors(SceneConfig(clutter=scene.clutter, seed=seed), 0.0, object_pose(0.0), radius)
    rng = np.random.default_rng(seed)

    def frame(t: float, planes: Sequence[Plane], noise: np.random.Generator) -> Frame:
        cTw, wTo = inv_transform(camera_pose(t)), object_pose(t)
        canvas = np.empty((INTRINSICS.height, INTRINSICS.width), np.float32)
        for plane in planes:
            draw_plane(canvas, plane, cTw, INTRINSICS)
        face = Plane(wTo, outline, grey=FACE_GREY) if scene.cover is None else \
            cover_plane(load_texture(scene.cover), outline, wTo)
        draw_plane(canvas, face, cTw, INTRINSICS)
        canvas += noise_sigma * noise.standard_normal(canvas.shape, dtype=np.float32)
        return np.clip(np.rint(canvas), 0, 255).astype(np.uint8)

    frames = [frame(k * dt, (table, *clutter), rng) for k in range(n_frames)]
    poses = [inv_transform(camera_pose(k * dt)) @ object_pose(k * dt) for k in range(n_frames)]
    teach_planes = (table, *clutter) if scene.table is None else (Plane(wTt, None, grey=TABLE_GREY),)
    teach_noise = np.random.default_rng(seed + 1)
    taught = np.mean([frame(0.0, teach_planes, teach_noise) for _ in range(TEACH_FRAMES)], axis=0)
    return Clip(frames, poses, outline, dt, taught)


def sample_polygon(vertices: FloatArray, n: int = ERROR_SAMPLES) -> FloatArray:
    """``n`` points spread evenly by arc length along the closed polygon ``vertices`` (M, 2)."""
    closed = np.vstack([vertices, vertices[:1]])
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    s = np.arange(n) * cum[-1] / n
    return np.column_stack([np.interp(s, cum, closed[:, 0]), np.interp(s, cum, closed[:, 1])])


def outline_error(points: FloatArray, polygon: FloatArray) -> float:
    """Mean over ``points`` (K, 2) of the distance to the nearest side of the closed ``polygon`` (M, 2), px."""
    a = polygon[None, :, :]
    ab = np.roll(polygon, -1, axis=0)[None, :, :] - a
    ap = points[:, None, :] - a
    u = np.clip(np.sum(ap * ab, axis=2) / np.sum(ab * ab, axis=2), 0.0, 1.0)
    return float(np.mean(np.min(np.linalg.norm(ap - u[..., None] * ab, axis=2), axis=1)))


@dataclass(frozen=True)
class Track:
    """What a tracker made of a sequence: per frame, points along its outline (K, 2), whether it
    said it was lost, and the milliseconds it took (frame 0 is the start: its time is not counted)."""

    points: list[FloatArray]
    lost: list[bool]
    ms: list[float]


Runner = Callable[[Clip], Track]


def _polygon_mask(polygon: FloatArray) -> Frame:
    """The pixels whose centres lie inside ``polygon``: 255, else 0."""
    mask = np.zeros((INTRINSICS.height, INTRINSICS.width), np.uint8)
    cv2.fillPoly(mask, [np.round(polygon * 256).astype(np.int32)], 255, lineType=cv2.LINE_8, shift=8)
    return mask


def contourservo(config: TrackerConfig, n_control: int, by_appearance: bool = False) -> Runner:
    """The daemon's tracker with ``config`` over a template of ``n_control`` points (see the module
    docstring); with ``by_appearance``, its edges chosen and anchored by appearance as the daemon
    does where the host has the frame (:class:`daemon.vision.appearance_edges.AppearanceEdges`,
    the print and the profiles taught on frame 0)."""

    def run(seq: Clip) -> Track:
        dense = sample_polygon(seq.outline_px(0), 40 * len(seq.outline))
        # The teach step's kind of spline, with corners if it finds them on the taught view's
        # silhouette, placed on the true outline.
        _, found = outline_on_edges(silhouettes(seq.taught)[0], seq.taught, n_control)
        corners = None if found is None else corners_of(dense, n_control)
        first = fit_control_points(dense, n_control) if corners is None else polygon_contour(corners, n_control)
        space = (ProjectiveShapeSpace if config.projective else ShapeSpace)(first, config.n_samples)
        template, appearance = teach_fit(space, seq.taught, config.edge, by_print=by_appearance)  # the teach step's
        tracker = AffineTracker(template, config)
        chooser = AppearanceEdges(template, appearance, taught_profiles(
            seq.taught, template.sample(config.n_samples), config.edge), config.edge) if by_appearance else None
        points, lost, ms = [tracker.contour.points(ERROR_SAMPLES)], [False], [0.0]
        for frame in seq.frames[1:]:
            t0 = time.perf_counter()
            tracker.predict(seq.dt)
            s = tracker.samples()
            gradient = functools.partial(search_edges, frame, s.points, s.normals, config.edge)  # run where used
            edges = chooser.edges(frame, s, gradient, tracker.homography) if chooser is not None else gradient()
            result = tracker.update(edges)
            if chooser is not None:
                chooser.learn(frame, tracker.samples(), s, edges)
            ms.append(1e3 * (time.perf_counter() - t0))
            points.append(result.contour.points(ERROR_SAMPLES))
            lost.append(result.lost)
        return Track(points, lost, ms)

    return run


MIN_INLIERS = 10


def features(kind: str) -> Runner:
    """Keypoints (``"orb"`` or ``"sift"``) of frame 0's object region matched in every frame, and the
    homography MAGSAC++ finds from them; a frame with fewer than :data:`MIN_INLIERS` keeps the last one."""

    def run(seq: Clip) -> Track:
        detector = cv2.ORB_create(nfeatures=2000) if kind == "orb" else cv2.SIFT_create()
        matcher = cv2.BFMatcher(cv2.NORM_HAMMING if kind == "orb" else cv2.NORM_L2)
        outline0 = seq.outline_px(0)
        kp0, des0 = detector.detectAndCompute(seq.frames[0], _polygon_mask(outline0))
        H = np.eye(3)
        points, lost, ms = [sample_polygon(outline0)], [False], [0.0]
        for frame in seq.frames[1:]:
            t0 = time.perf_counter()
            kp, des = detector.detectAndCompute(frame, None)
            good = []
            if des0 is not None and des is not None and len(kp0) >= 2 and len(kp) >= 2:
                good = [m for m, n in matcher.knnMatch(des0, des, k=2) if m.distance < 0.8 * n.distance]
            found = None
            if len(good) >= MIN_INLIERS:
                src = np.float32([kp0[m.queryIdx].pt for m in good])
                dst = np.float32([kp[m.trainIdx].pt for m in good])
                found, inliers = cv2.findHomography(src, dst, cv2.USAC_MAGSAC, 1.5)
                if found is not None and int(np.count_nonzero(inliers)) < MIN_INLIERS:
                    found = None
            ms.append(1e3 * (time.perf_counter() - t0))
            if found is not None:
                H = found
            points.append(sample_polygon(_apply(H, outline0)))
            lost.append(found is None)
        return Track(points, lost, ms)

    return run


def _apply(H: FloatArray, xy: FloatArray) -> FloatArray:
    """Points ``xy`` (M, 2) mapped through the homography ``H``."""
    return cv2.perspectiveTransform(xy.reshape(-1, 1, 2).astype(np.float64), H).reshape(-1, 2)


ECC_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-5)
ECC_MARGIN = 8
"""Pixels kept about the object's box in frame 0: ECC's cost grows with its template's pixels, masked or not."""


def ecc(seq: Clip) -> Track:
    """Direct alignment of each frame to frame 0 over the object's region there (ECC, a homography),
    from the previous frame's warp; a frame where it does not converge keeps that warp. The template
    is frame 0 cropped to the object's box (with a margin) and masked to the object."""
    outline0 = seq.outline_px(0)
    x, y, w, h = cv2.boundingRect(_polygon_mask(outline0))
    x0, y0 = max(x - ECC_MARGIN, 0), max(y - ECC_MARGIN, 0)
    x1, y1 = min(x + w + ECC_MARGIN, INTRINSICS.width), min(y + h + ECC_MARGIN, INTRINSICS.height)
    template = seq.frames[0][y0:y1, x0:x1].astype(np.float32)
    template_mask = _polygon_mask(outline0)[y0:y1, x0:x1]
    input_mask = np.full_like(seq.frames[0], 255)
    W = np.array([[1.0, 0.0, x0], [0.0, 1.0, y0], [0.0, 0.0, 1.0]], np.float32)  # template px -> frame px
    outline_t = outline0 - [x0, y0]
    points, lost, ms = [sample_polygon(outline0)], [False], [0.0]
    for frame in seq.frames[1:]:
        t0 = time.perf_counter()
        try:
            _, W = cv2.findTransformECCWithMask(template, frame.astype(np.float32), template_mask, input_mask,
                                                W.copy(), cv2.MOTION_HOMOGRAPHY, ECC_CRITERIA, 5)
            failed = False
        except cv2.error:
            failed = True
        ms.append(1e3 * (time.perf_counter() - t0))
        points.append(sample_polygon(_apply(W.astype(np.float64), outline_t)))
        lost.append(failed)
    return Track(points, lost, ms)


def build_visp(directory: Path) -> Path | str:
    """The ViSP tracker built into ``directory`` by ``benchmarks/visp/build.sh``, or why it could not be."""
    binary = directory / "track_edges"
    done = subprocess.run(["sh", str(VISP_DIR / "build.sh"), str(binary)], check=False, capture_output=True, text=True)
    if done.returncode != 0:
        return (done.stderr.strip().splitlines() or [f"build.sh exited {done.returncode}"])[-1]
    return binary


def visp_version() -> str:
    """The version of the ViSP the tracker was built against."""
    done = subprocess.run(["pkg-config", "--modversion", "visp"], check=False, capture_output=True, text=True)
    return done.stdout.strip()


def cao_model(outline: FloatArray) -> str:
    """ViSP's .cao model of the planar polygon: its points (z = 0) and one face through them, in
    order (counter-clockwise seen from the side its normal points to, the camera's)."""
    lines = ["V1", f"{len(outline)}", *(f"{x:.9f} {y:.9f} 0" for x, y in outline),
             "0", "0", "1", " ".join(str(i) for i in [len(outline), *range(len(outline))]), "0", "0"]
    return "\n".join(lines) + "\n"


def visp(binary: Path) -> Runner:
    """ViSP's edge tracker (``benchmarks/visp/track_edges.cpp``) in a process of its own, on the frames
    as PGM files; frames after it stopped (why is printed on stderr) count as lost at its last pose."""

    def run(seq: Clip) -> Track:
        with tempfile.TemporaryDirectory(prefix="visp-") as tmp:
            root = Path(tmp)
            for k, frame in enumerate(seq.frames):
                cv2.imwrite(str(root / f"{k:04d}.pgm"), frame)
            (root / "model.cao").write_text(cao_model(seq.outline))
            np.savetxt(root / "pose.txt", seq.cTo[0])
            out = root / "out.txt"
            done = subprocess.run([str(binary), str(root / "model.cao"), str(root), str(len(seq.frames)),
                                   repr(INTRINSICS.f), repr(INTRINSICS.cx), repr(INTRINSICS.cy), str(root / "pose.txt"),
                                   str(out)], check=False, capture_output=True, text=True)
            if done.returncode != 0:
                print(f"visp stopped: {done.stderr.strip()}", file=sys.stderr)
            rows = np.loadtxt(out, ndmin=2) if out.exists() and out.stat().st_size else np.empty((0, 15))
        points, lost, ms = [], [], []
        cTo = seq.cTo[0]
        for k in range(len(seq.frames)):
            if k < len(rows):
                cTo = np.vstack([rows[k, 3:15].reshape(3, 4), [0.0, 0.0, 0.0, 1.0]])
            points.append(sample_polygon(project_outline(seq.outline, cTo)))
            lost.append(k >= len(rows) or bool(rows[k, 1]))
            ms.append(float(rows[k, 2]) if k < len(rows) else float("nan"))
        return Track(points, lost, ms)

    return run


def trackers(visp_binary: Path | None) -> dict[str, Runner]:
    """The trackers compared, by name: contourservo's with ``contourd``'s defaults (no configuration
    file), its affine space, and 40 control points; then the peers."""
    base = load(None)
    cfg = controller_config(base).tracker
    n = base.vision.control_points
    n40 = load(None, vision={"control_points": 40}).vision.control_points  # refused if the schema does not allow it
    runners: dict[str, Runner] = {
        f"cs-projective-{n}": contourservo(cfg, n),
        f"cs-appearance-{n}": contourservo(cfg, n, by_appearance=True),
        f"cs-affine-{n}": contourservo(replace(cfg, projective=False), n),
        f"cs-projective-{n40}": contourservo(cfg, n40),
        f"cs-appearance-{n40}": contourservo(cfg, n40, by_appearance=True),
        "orb": features("orb"),
        "sift": features("sift"),
        "ecc": ecc,
    }
    if visp_binary is not None:
        runners["visp"] = visp(visp_binary)
    return runners


def score(seq: Clip, track: Track) -> dict[str, float | int]:
    """The figures of one tracker on one sequence: the start's error, the median and worst error
    over the tracked frames (1 on), the lost frames among them, and the median ms a frame (of the
    frames it ran on)."""
    errors = np.array([outline_error(p, seq.outline_px(k)) for k, p in enumerate(track.points)])
    lost = np.asarray(track.lost) | (errors > LOST_PX)
    timed = [t for t in track.ms[1:] if np.isfinite(t)]
    return {"start_px": float(errors[0]), "median_px": float(np.median(errors[1:])),
            "worst_px": float(np.max(errors[1:])), "lost": int(np.count_nonzero(lost[1:])),
            "ms": float(np.median(timed)) if timed else float("nan")}


def outline_edges(seq: Clip, config: TrackerConfig) -> dict[str, float]:
    """Where the daemon's edge search (:func:`search_edges`, ``config.edge``) puts the edge along
    normals across the true outline, ``config.n_samples`` a frame: the shares of normals on which it
    is within 1 px of the outline (``on``), further inside the object (``inside``), outside it
    (``outside``), or found nowhere. What any tracker built on that search can hold on to."""
    counts = np.zeros(3)
    for k, frame in enumerate(seq.frames):
        polygon = seq.outline_px(k)
        closed = np.vstack([polygon, polygon[:1]])
        cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
        side = np.searchsorted(cum, np.arange(config.n_samples) * cum[-1] / config.n_samples, side="right") - 1
        tangents = (np.roll(polygon, -1, axis=0) - polygon)[side]
        tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
        outward = np.sign(signed_area(polygon)) * np.column_stack([tangents[:, 1], -tangents[:, 0]])  # as Contour's
        edges = search_edges(frame, sample_polygon(polygon, config.n_samples), outward, config.edge)
        offsets = np.where(edges.found, edges.offsets, np.nan)
        with np.errstate(invalid="ignore"):
            counts += [np.count_nonzero(np.abs(offsets) <= 1.0), np.count_nonzero(offsets < -1.0),
                       np.count_nonzero(offsets > 1.0)]
    on, inside, outside = counts / (len(seq.frames) * config.n_samples)
    return {"on": float(on), "inside": float(inside), "outside": float(outside)}


def motion_px(seq: Clip) -> tuple[float, float]:
    """The true outline's motion between frames: median and largest of the vertices' mean step (px)."""
    steps = [float(np.mean(np.linalg.norm(seq.outline_px(k) - seq.outline_px(k - 1), axis=1)))
             for k in range(1, len(seq.frames))]
    return float(np.median(steps)), float(np.max(steps))


FIGURE_FRAME = 20
"""The frame each scene shows in ``--figure``: two seconds in, when a tracker that slips has slipped."""


FIGURE_WINDOW = (176, 128)
"""Width and height (px) of the part of each frame ``--figure`` shows, about the true outline's centre."""


def draw_figure(path: Path, shots: Sequence[tuple[str, Frame, FloatArray, FloatArray]]) -> None:
    """``(title, frame, true outline, tracked points)`` side by side, each the window about the
    object at twice the size: the truth in green, the tracked outline in red."""
    tiles = []
    w, h = FIGURE_WINDOW
    for title, frame, truth, tracked in shots:
        x0 = int(np.clip(np.mean(truth[:, 0]) - w / 2, 0, frame.shape[1] - w))
        y0 = int(np.clip(np.mean(truth[:, 1]) - h / 2, 0, frame.shape[0] - h))
        tile = cv2.resize(cv2.cvtColor(frame[y0:y0 + h, x0:x0 + w], cv2.COLOR_GRAY2BGR), None, fx=2, fy=2,
                          interpolation=cv2.INTER_NEAREST)
        for outline, colour in ((truth, (0, 200, 0)), (tracked, (0, 0, 255))):
            # pixel centres at integer coordinates: x at 2 (x - x0) + 0.5 in the doubled window, 4 fractional bits
            xy = 2 * (outline - [x0, y0]) + 0.5
            cv2.polylines(tile, [np.round(xy * 16).astype(np.int32)], True, colour, 1, cv2.LINE_AA, 4)
        cv2.putText(tile, title, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 255, 255), 1, cv2.LINE_AA)
        tiles.append(tile)
    if not cv2.imwrite(str(path), np.hstack(tiles)):
        raise ValueError(f"cannot write the figure to {path}")


def benchmark(n_frames: int, scenes: Sequence[Scene], targets: Sequence[str], names: Sequence[str] | None,
              seed: int, figure: Path | None = None) -> dict:
    """Every tracker (or those ``names``) on every sequence, frames ``contourd``'s period apart; the
    report as a JSON-able dict. ``figure``: a picture of the first tracker on the first target,
    frame :data:`FIGURE_FRAME` of each scene (:func:`draw_figure`)."""
    period, edge_config = load(None).period, controller_config(load(None)).tracker
    with tempfile.TemporaryDirectory(prefix="visp-build-") as build:
        built = build_visp(Path(build))
        runners = trackers(built if isinstance(built, Path) else None)
        if names is not None:
            unknown = set(names) - set(runners)
            if unknown:
                raise ValueError(f"no tracker {', '.join(sorted(unknown))} here; choose from {', '.join(runners)}")
            runners = {name: runners[name] for name in names}
        rows, shots = [], []
        for scene in scenes:
            for target in targets:
                seq = render_sequence(scene, target, n_frames, seed, dt=period)
                median_step, max_step = motion_px(seq)
                held = outline_edges(seq, edge_config)
                for name, runner in runners.items():
                    track = runner(seq)
                    rows.append({"scene": scene.name, "target": target, "tracker": name, "motion_px": median_step,
                                 "max_motion_px": max_step, "outline_edges": held, **score(seq, track)})
                    if target == targets[0] and name == next(iter(runners)):
                        k = min(FIGURE_FRAME, n_frames - 1)
                        shots.append((f"{scene.name}, {name}, frame {k}", seq.frames[k], seq.outline_px(k),
                                      track.points[k]))
    if figure is not None:
        draw_figure(figure, shots)
    return {"date": date.today().isoformat(), "machine": machine(), "python": platform.python_version(),
            "opencv": cv2.__version__, "frames": n_frames, "seed": seed, "lost_px": LOST_PX,
            "visp": visp_version() if isinstance(built, Path) else None,
            "skipped": {} if isinstance(built, Path) else {"visp": built}, "rows": rows}


def machine() -> str:
    """The CPU's model and count, and the OS, for the report."""
    cpuinfo = Path("/proc/cpuinfo")
    names = [line.split(":", 1)[1].strip() for line in cpuinfo.read_text().splitlines()
             if line.startswith("model name")] if cpuinfo.exists() else []
    cpu = f"{names[0]} x {len(names)}" if names else platform.processor() or platform.machine()
    return f"{cpu}, {platform.platform(terse=True)}"


def print_table(report: dict) -> None:
    print(f"{report['date']} on {report['machine']}; OpenCV {report['opencv']}, ViSP {report['visp'] or '-'}")
    print(f"{report['frames']} frames a sequence, seed {report['seed']}; lost: the tracker says so, or error > "
          f"{report['lost_px']} px")
    for name, reason in report["skipped"].items():
        print(f"{name}: left out: {reason}")
    header = f"{'scene':<10} {'target':<6} {'tracker':<17} {'start px':>8} {'median px':>9} {'worst px':>9} " \
             f"{'lost':>5} {'ms':>7}"
    previous = None
    for r in report["rows"]:
        if (r["scene"], r["target"]) != previous:
            previous = (r["scene"], r["target"])
            print(f"\n{r['scene']} / {r['target']}: the outline moves {r['motion_px']:.1f} px a frame "
                  f"(median; at most {r['max_motion_px']:.1f})")
            e = r["outline_edges"]
            print(f"  along normals across the true outline the daemon's edge search takes an edge within 1 px of "
                  f"it on {100 * e['on']:.0f} %, inside the object on {100 * e['inside']:.0f} %, outside on "
                  f"{100 * e['outside']:.0f} %")
            print(header)
        print(f"{r['scene']:<10} {r['target']:<6} {r['tracker']:<17} {r['start_px']:>8.3f} {r['median_px']:>9.3f} "
              f"{r['worst_px']:>9.2f} {r['lost']:>5d} {r['ms']:>7.2f}")
    print_summary(report)


def print_summary(report: dict) -> None:
    """Tracker by scene: the larger median error of the two outlines, the lost frames of both, and
    the median of the ms a frame."""
    rows = report["rows"]
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    print("\nsummary: median px (the worse outline) / lost frames (both) / ms a frame (median)")
    print(f"{'tracker':<17}" + "".join(f" {scene:>20}" for scene in scenes))
    for name in dict.fromkeys(r["tracker"] for r in rows):
        cells = []
        for scene in scenes:
            mine = [r for r in rows if r["tracker"] == name and r["scene"] == scene]
            cells.append(f"{max(r['median_px'] for r in mine):.2f} / {sum(r['lost'] for r in mine)} / "
                         f"{np.median([r['ms'] for r in mine]):.1f}")
        print(f"{name:<17}" + "".join(f" {cell:>20}" for cell in cells))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenes", default=",".join(s.name for s in SCENES),
                        help="comma-separated, of: " + ", ".join(s.name for s in SCENES))
    parser.add_argument("--targets", default=",".join(TARGETS))
    parser.add_argument("--trackers", default=None, help="comma-separated names (default: all)")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--figure", type=Path, default=None,
                        help="PNG: the first tracker on the first target in each scene, the truth in green")
    args = parser.parse_args()
    if args.frames < 2:
        parser.error("--frames must be at least 2: frame 0 is the start, the rest are tracked")
    by_name = {s.name: s for s in SCENES}
    try:
        scenes = [by_name[name] for name in args.scenes.split(",")]
    except KeyError as err:
        sys.exit(f"unknown scene {err}; choose from {', '.join(by_name)}")
    names = args.trackers.split(",") if args.trackers else None
    try:
        report = benchmark(args.frames, scenes, args.targets.split(","), names, args.seed, args.figure)
    except ValueError as err:
        sys.exit(str(err))
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print_table(report)


if __name__ == "__main__":
    main()
