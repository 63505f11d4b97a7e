"""Printed objects on textured, cluttered tables: the camera image composed from photographs.

Each plane in view may carry an image: the table top, the target's top face (its cover), and the
tops of distractors lying around it (flat prints and thin boxes). Every plane is drawn through its
exact homography, its texture sampled :data:`SAMPLES` x :data:`SAMPLES` times in each pixel and
averaged, so a pixel integrates the light over its area; where an outline crosses a pixel, the
plane on top covers it by the exact share of the pixel's area inside the outline
(:func:`sim.coverage.polygon_coverage`), as the plain area camera does. Photographs are grey at
their own contrast: any file OpenCV reads, or one of scikit-image's bundled sample photographs by
name (:data:`PHOTOS`). The camera's own faults come after: vignetting, light drift and exposure
steps, blur, radial distortion the controller does not know of, and the world's sensor noise.
"""

from __future__ import annotations

import functools
import importlib.util
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from protocol.frames import Intrinsics, project, transform
from sim.coverage import polygon_coverage

FloatArray = NDArray[np.float64]
Image = NDArray[np.float32]

SAMPLES = 2
"""Texture samples per pixel side: a plane's texture is warped this much finer and block-averaged."""

PHOTOS = {
    "astronaut": "astronaut.png", "camera": "camera.png", "coffee": "coffee.png", "brick": "brick.png",
    "grass": "grass.png", "gravel": "gravel.png", "motorcycle": "motorcycle_left.png", "page": "page.png",
    "text": "text.png", "rocket": "rocket.jpg", "chelsea": "chelsea.png", "moon": "moon.png",
}
"""Sample photographs that ship inside scikit-image's wheel (``skimage/data``), by name."""

DISTRACTOR_PHOTOS = ("page", "camera", "rocket", "chelsea", "text", "moon", "coffee", "brick")


class SceneError(ValueError):
    """A scene that cannot be built: a texture that cannot be read, a bad option; the message says what to do."""


@dataclass(frozen=True)
class SceneConfig:
    """What the camera sees besides a uniform target on a uniform table, and how it fails.

    ``table_texture`` and ``cover_texture`` are photo names (:data:`PHOTOS`) or image files; the
    table's photograph spans ``table_texture_m`` metres (repeated, mirrored, beyond), the cover's
    fills the target's top face (cropped to its aspect). ``clutter`` distractors are drawn from
    ``seed``: flat prints and thin boxes of other sizes and greys around the target, some right
    next to its outline. ``distortion`` is ``(k1, k2)`` of a radial lens model in the image's
    normalised coordinates (``x_d = x_u (1 + k1 r^2 + k2 r^4)``, ``r`` in units of the focal
    length), which the controller is not told of. ``vignetting`` is the fraction of light lost at
    the image's corners (``cos^4``-like falloff); ``light_drift`` the amplitude of a slow
    brightness change (fraction, period ``light_period_s``); ``exposure_step`` the size of a
    brightness step every ``exposure_period_s`` (up or down, from ``seed``).
    """

    table_texture: str | None = None
    cover_texture: str | None = None
    table_texture_m: float = 1.2
    clutter: int = 0
    distortion: tuple[float, float] = (0.0, 0.0)
    vignetting: float = 0.0
    light_drift: float = 0.0
    light_period_s: float = 17.0
    exposure_step: float = 0.0
    exposure_period_s: float = 7.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.clutter < 0 or self.clutter > 40:
            raise SceneError(f"clutter must be 0 to 40 distractors, got {self.clutter}")
        if not self.table_texture_m > 0:
            raise SceneError(f"table_texture_m must be positive, got {self.table_texture_m}")
        if len(self.distortion) != 2 or not all(np.isfinite(self.distortion)) or \
                not all(abs(k) < 1.0 for k in self.distortion):
            raise SceneError(f"distortion must be two finite numbers K1,K2 within (-1, 1), got {self.distortion}")
        for name in ("vignetting", "light_drift", "exposure_step"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise SceneError(f"{name} must be within [0, 1), got {getattr(self, name)}")

    @property
    def textured(self) -> bool:
        """Whether any plane carries an image or any distractor lies about (else the plain camera draws it)."""
        return self.table_texture is not None or self.cover_texture is not None or self.clutter > 0


@dataclass(frozen=True)
class Preset:
    """A named scene with the world's own image options that go with it: blur (px) and noise (grey
    levels), None for the world's defaults."""

    scene: SceneConfig
    blur_sigma: float | None = None
    noise_sigma: float | None = None

    def scenario_options(self, seed: int, **changes: Any) -> dict[str, Any]:
        """A scenario's ``scene`` (this one drawn from ``seed``, with ``changes`` over its fields) and
        the blur and noise this preset sets, as keywords of :class:`sim.scenarios.Scenario`."""
        options: dict[str, Any] = {"scene": replace(self.scene, seed=seed, **changes)}
        for key in ("blur_sigma", "noise_sigma"):
            if getattr(self, key) is not None:
                options[key] = getattr(self, key)
        return options


SCENES = {
    "plain": Preset(SceneConfig()),
    "cover": Preset(SceneConfig(cover_texture="astronaut")),
    "cover-cluttered": Preset(SceneConfig(cover_texture="astronaut", clutter=6)),
    "printed": Preset(SceneConfig(table_texture="gravel", cover_texture="astronaut")),
    "cluttered": Preset(SceneConfig(table_texture="gravel", cover_texture="astronaut", clutter=6)),
    "camera": Preset(SceneConfig(table_texture="gravel", cover_texture="astronaut", distortion=(-0.12, 0.0),
                                 vignetting=0.2, light_drift=0.25), blur_sigma=1.0, noise_sigma=4.0),
}
"""The presets of ``--scene NAME``: today's plain scene; a photograph on the cover of a plain table,
alone and among six distractors; photographs on the cover and the table; those with six
distractors; those seen through a camera that blurs, is noisy, distorts, vignettes and whose light
drifts by 25 percent."""


def photo_path(name: str) -> Path:
    """The file of a bundled sample photograph, or ``name`` itself if it names a file."""
    if name in PHOTOS:
        spec = importlib.util.find_spec("skimage")
        if spec is None or not spec.submodule_search_locations:
            raise SceneError(f"the photograph {name!r} comes with scikit-image, which is not installed: "
                             "pip install 'contourservo[scenes]', or give an image file")
        return Path(next(iter(spec.submodule_search_locations))) / "data" / PHOTOS[name]
    path = Path(name)
    if not path.is_file():
        raise SceneError(f"no image file {name!r}; give a file OpenCV reads or one of: {', '.join(sorted(PHOTOS))}")
    return path


@functools.lru_cache(maxsize=32)
def load_texture(name: str) -> Image:
    """A photograph as grey float32 in grey levels, at its own contrast (cached: frozen once read)."""
    path = photo_path(name)
    grey = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if grey is None:
        raise SceneError(f"OpenCV cannot read {path} as an image")
    image = grey.astype(np.float32)
    image.setflags(write=False)
    return image


@dataclass(frozen=True)
class Plane:
    """A textured planar patch: ``wTp`` puts its z = 0 plane in the world; ``outline`` (M, 2, metres,
    plane frame) bounds it (None: unbounded, the table); ``texture`` spans ``metres_per_px`` a pixel,
    centred on the plane's origin; ``grey`` paints it uniform instead of a texture."""

    wTp: FloatArray
    outline: FloatArray | None
    texture: Image | None = None
    metres_per_px: float = 1.0
    grey: float = 128.0


def draw_plane(canvas: Image, plane: Plane, cTw: FloatArray, intr: Intrinsics) -> None:
    """Paint ``plane`` over ``canvas`` (H, W grey levels) as the camera at ``cTw`` sees it; a bounded
    plane only within the pixels its outline can touch."""
    cTp = cTw @ plane.wTp
    K = np.array([[intr.f, 0.0, intr.cx], [0.0, intr.f, intr.cy], [0.0, 0.0, 1.0]])
    H_plane = K @ np.column_stack([cTp[:3, 0], cTp[:3, 1], cTp[:3, 3]])  # plane (x, y, 1) -> image
    if plane.outline is None:
        canvas[...] = _layer(plane, H_plane, 0, 0, intr.width, intr.height)
        return
    outline_c = (cTp[:3, :3] @ np.column_stack([plane.outline, np.zeros(len(plane.outline))]).T).T + cTp[:3, 3]
    if np.any(outline_c[:, 2] <= 1e-3):
        return  # reaching behind the lens: nothing on the table comes that close
    xy = project(outline_c, intr)
    x0, y0 = np.clip(np.floor(xy.min(axis=0)).astype(int) - 1, 0, [intr.width, intr.height])
    x1, y1 = np.clip(np.ceil(xy.max(axis=0)).astype(int) + 2, 0, [intr.width, intr.height])
    if x1 <= x0 or y1 <= y0:
        return
    alpha = polygon_coverage(xy - [x0, y0], int(x1 - x0), int(y1 - y0)).astype(np.float32)
    window = canvas[y0:y1, x0:x1]
    window += alpha * (_layer(plane, H_plane, int(x0), int(y0), int(x1 - x0), int(y1 - y0)) - window)


def _layer(plane: Plane, H_plane: FloatArray, x0: int, y0: int, width: int, height: int) -> Image:
    """The plane's grey over the ``width x height`` pixels from ``(x0, y0)``: its uniform grey, or its
    texture through the homography, sampled ``SAMPLES`` times finer and block-averaged."""
    if plane.texture is None:
        return np.full((height, width), np.float32(plane.grey))
    h, w = plane.texture.shape
    m = plane.metres_per_px
    # texture pixel (j, i) -> plane (x, y) in metres, the texture centred on the plane's origin, y up
    S = np.array([[m, 0.0, -m * (w - 1) / 2.0], [0.0, -m, m * (h - 1) / 2.0], [0.0, 0.0, 1.0]])
    s = SAMPLES
    # fine pixel (u, v) of the window sits at image (x0 + (u + 0.5) / s - 0.5, y0 + (v + 0.5) / s - 0.5)
    F = np.array([[1.0 / s, 0.0, x0 + 0.5 / s - 0.5], [0.0, 1.0 / s, y0 + 0.5 / s - 0.5], [0.0, 0.0, 1.0]])
    H = np.linalg.inv(F) @ H_plane @ S  # texture px -> fine window px
    fine = cv2.warpPerspective(plane.texture, H, (width * s, height * s), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REFLECT)
    return cv2.resize(fine, (width, height), interpolation=cv2.INTER_AREA)


def cover_plane(texture: Image, outline: FloatArray, wTo: FloatArray) -> Plane:
    """The target's top face (``wTo``'s z = 0) printed with ``texture``, scaled to cover its
    bounding box and centred on it (the rest of the photograph cropped away)."""
    lo, hi = outline.min(axis=0), outline.max(axis=0)
    h, w = texture.shape
    metres_per_px = max((hi[0] - lo[0]) / w, (hi[1] - lo[1]) / h)
    centre = (lo + hi) / 2.0
    return Plane(wTp=wTo @ transform(np.eye(3), [centre[0], centre[1], 0.0]), outline=outline - centre,
                 texture=texture, metres_per_px=metres_per_px)


def distractors(config: SceneConfig, table_z: float, wTo: FloatArray, target_radius: float) -> list[Plane]:
    """``config.clutter`` flat prints and thin boxes on the table around the target, drawn from
    ``config.seed``: rectangles of 4 to 18 cm, half printed with a photograph and half a uniform grey,
    their centres between 0.6 and 2.5 target radii from the target's (so some lie right against
    its outline, none on it: they are placed so that they do not overlap it)."""
    rng = np.random.default_rng(config.seed + 7919)
    planes: list[Plane] = []
    centre = wTo[:2, 3]
    tries = 0
    while len(planes) < config.clutter and tries < 200 * (config.clutter + 1):
        tries += 1
        w, h = rng.uniform(0.04, 0.18, size=2)
        half_diag = 0.5 * float(np.hypot(w, h))
        distance = rng.uniform(0.6, 2.5) * target_radius + half_diag
        if distance < target_radius + 0.3 * half_diag:
            continue
        angle, yaw = rng.uniform(0.0, 2.0 * np.pi, size=2)
        height = 0.0004 if rng.uniform() < 0.5 else float(rng.uniform(0.005, 0.02))  # a print, or a thin box
        xy = centre + distance * np.array([np.cos(angle), np.sin(angle)])
        c, s = np.cos(yaw), np.sin(yaw)
        wTp = transform(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), [xy[0], xy[1], table_z + height])
        outline = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])
        if rng.uniform() < 0.5:
            texture = load_texture(DISTRACTOR_PHOTOS[int(rng.integers(len(DISTRACTOR_PHOTOS)))])
            tw, th = texture.shape[1], texture.shape[0]
            planes.append(Plane(wTp, outline, texture, max(w / tw, h / th)))
        else:
            planes.append(Plane(wTp, outline, grey=float(rng.uniform(20.0, 235.0))))
    return sorted(planes, key=lambda plane: plane.wTp[2, 3])  # lower first: higher boxes hide what is under


@dataclass(frozen=True)
class Lens:
    """The radial distortion of :class:`SceneConfig` as a remap from the ideal image, built once."""

    map_x: NDArray[np.float32]
    map_y: NDArray[np.float32]

    @classmethod
    def build(cls, k1: float, k2: float, intr: Intrinsics) -> Lens:
        """Each distorted pixel's source in the ideal image: ``undistort`` of its own position,
        inverting ``x_d = x_u (1 + k1 r_u^2 + k2 r_u^4)`` by fixed-point iteration."""
        v, u = np.mgrid[0:intr.height, 0:intr.width].astype(np.float64)
        xd, yd = (u - intr.cx) / intr.f, (v - intr.cy) / intr.f
        xu, yu = xd.copy(), yd.copy()
        for _ in range(30):
            r2 = xu * xu + yu * yu
            factor = 1.0 + k1 * r2 + k2 * r2 * r2
            xu, yu = xd / factor, yd / factor
        return cls((xu * intr.f + intr.cx).astype(np.float32), (yu * intr.f + intr.cy).astype(np.float32))

    def apply(self, image: Image) -> Image:
        return cv2.remap(image, self.map_x, self.map_y, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def distort_point(xy: FloatArray, k1: float, k2: float, intr: Intrinsics) -> FloatArray:
    """Where the lens puts an ideal pixel ``xy`` (..., 2): the forward radial model."""
    n = (np.asarray(xy, dtype=float) - intr.centre) / intr.f
    r2 = np.sum(n * n, axis=-1, keepdims=True)
    return n * (1.0 + k1 * r2 + k2 * r2 * r2) * intr.f + intr.centre


def vignette(intr: Intrinsics, strength: float) -> Image:
    """The brightness factor of each pixel: 1 at the centre, ``1 - strength`` in the corners."""
    v, u = np.mgrid[0:intr.height, 0:intr.width].astype(np.float64)
    r2 = ((u - intr.cx) ** 2 + (v - intr.cy) ** 2) / (intr.cx ** 2 + intr.cy ** 2)
    return (1.0 - strength * r2).astype(np.float32)


def light_factor(config: SceneConfig, t: float) -> float:
    """The scene's brightness at time ``t`` (s): the slow drift, times the exposure's current step."""
    drift = 1.0 + config.light_drift * float(np.sin(2.0 * np.pi * t / config.light_period_s))
    if config.exposure_step == 0.0:
        return drift
    k = int(t // config.exposure_period_s)
    signs = np.random.default_rng(config.seed + 104729).choice([-1.0, 1.0], size=k + 1)
    level = float(np.clip(np.sum(signs), -2, 2))  # a random walk of steps, held within two steps
    return drift * (1.0 + config.exposure_step * level)
