"""The taught object's appearance: keypoints on its cover, found again in a new view.

A printed object carries texture inside its outline. SIFT keypoints there, learnt when the template
is taught, are matched in a new view (Lowe's ratio test) and a homography is fitted to the matches
by robust estimation (MAGSAC++), then refined by aligning the taught print itself, pixel by pixel,
with the view (:mod:`daemon.vision.alignment`, which a change of light does not disturb): the
template's contour mapped through it is the object's contour in the new view to a few tenths of a
pixel, however cluttered the table around it, and with the control points numbered as the
template's. A centrally symmetric outline (a book) that a silhouette cannot number, since its half
turn looks the same, is numbered by its print. An object with too little texture has no
:class:`Appearance`; the silhouette is used then.
"""

from __future__ import annotations

import base64
import functools
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from drivers.edges import Edges, bilinear
from protocol.contour import Contour, Samples

from .alignment import PatchAligner
from .tracker import median

FloatArray = NDArray[np.float64]

MIN_KEYPOINTS = 12
"""Keypoints a cover must have inside its outline for its appearance to be learnt."""

MIN_INLIERS = 10
"""Matches that must agree with the homography for the object to count as found."""

INSIDE_MARGIN_PX = 3.0
"""Keypoints closer than this to the outline are dropped: their neighbourhoods hold the table, which
differs from view to view."""

RATIO = 0.9
"""Lowe's ratio test: a match must be this much closer than the second-best. Looser than Lowe's
0.8: what the matches' homography finds is checked by aligning the print (:data:`MIN_CORRELATION`);
with the tilted views alone, 0.9 found the print in 27 of the printed sweep's 29 start views
against 26 at 0.8, none wrong."""

REPROJECTION_PX = 2.0
"""A match is an inlier of the homography if it maps within this many pixels."""

LEARN_SCALES = (1, 2)
"""The teach image's keypoints are learnt as it is (first: :meth:`Appearance.learn` judges the
print's texture on it) and enlarged twice (SIFT doubles it once itself): a print taught a metre away spans 40 px, and on the printed sweep's start views the
enlarged image gave 3 to 4 times the keypoints and found the print in the two where none was
found; the image as it is finds it where the view is further than the teach view."""

SIMULATED_TILTS = (2.0 ** 0.5, 2.0)
"""Tilts of the teach image simulated when learning (ASIFT's first two, besides the image itself):
a plane seen at slant ``s`` is foreshortened by ``1 / cos s``, and two views 50 degrees each side of
the normal differ by tilts of 2 and more. Each tilt is simulated at longitudes ``72 / t`` degrees
apart, as ASIFT does. On the printed sweep's 29 start views (the print taught at the goal on a
plain table, seen on gravel), the print is found in 20 from the teach image alone, in 27 with
these, and in all 29 with :data:`LEARN_SCALES` too."""


FIND_SCALES: tuple[float, ...] = (1, 2, 0.5)
"""The scales :meth:`Appearance.locate` looks at a view in when finding the object (``init``): as
it is, then enlarged twice where that found nothing, then reduced by half. A print seen a metre away spans 40 px, and
its keypoints there are as few as the teach image's were before :data:`LEARN_SCALES`. On the
printed sweep taught on a plain table (``--scene printed --teach-plain``) the view as it is left
the print unfound in 2 start views 0.9 and 0.97 m away; enlarged, it is found in all 28 runs (printed
28 of 29 held, up from 27; ``cluttered`` 28 from 27; ``camera`` 25 from 24, one view still
unfound). That one is the other way round: a print taught small (0.97 m away, 40 px, through the
`camera` preset's blur) seen 0.44 m away (90 px, sweep pair 20); the view reduced by half shows it
at about the size and the blur it was taught at (anti-aliased as :func:`_enlarged` says), and
its keypoints' descriptors then match the taught ones: on 13 renderings of that pair (other noise)
10 to 15 matches agree, found and aligned in 12, against 5 to 9 as it is or enlarged, found in none.
The loop's quick re-find of a print lost while tracking looks at the view as it is: a
second look would take more of the cycle's budget."""


MIN_CORRELATION = 0.9
"""The print aligned with the view must correlate this well with it (zero-mean normalised
correlation, 1 for a perfect match whatever the light's gain and offset), else the alignment is
not taken. On the printed and camera sweeps' start views the print aligned where it is correlates
at 0.97 to 1.0; a homography from 8 matches, 53 px off, aligned onto gravel at 0.80."""

PATCH_MARGIN_PX = 2
"""Pixels of the teach image kept around the outline's box with the print, for the alignment."""

PATCH_INSIDE_PX = 2
"""The print's pixels the alignment compares lie at least this far inside the taught outline: its
edge holds the table, which differs from view to view (a plain sheet when taught, gravel in use).
Nearer than the keypoints' :data:`INSIDE_MARGIN_PX`, whose descriptors reach further: at a goal
0.98 m away at a slant of 44 degrees the L's arms are 14 to 22 px across, 3 px off each side took
a third of the print away, and the contour the print places jittered by 0.037 px with the camera
still; 2 px, by 0.025 (the cover scene, sweep pair 22's goal). Over the sweep, taught on a
plain sheet: `printed` 29 of 29 held (28), `camera` 26 (25) and none of them held more than 1 mm
off (2), `cluttered` 29 in 5.0 s median (5.3), `cover` 28. Not 1 px: there, under the `camera`
preset's blur, the gravel beside the outline pulled the alignment, and 9 of its runs were held 1.1
to 5.4 mm off (2 of 29 within 1 mm). A camera that blurs more takes more (:func:`print_inset`)."""

BLUR_REACH = 3.0
"""Standard deviations of the outline's blur within which the alignment takes no print pixel:
the table's share of a pixel that far inside is about a thousandth (:func:`print_inset`)."""

BLUR_MIN_STEP = 30.0
"""Grey levels a step across the outline needs to tell its blur (:func:`outline_blur`)."""


def _detector() -> cv2.SIFT:
    # A lower contrast threshold than SIFT's 0.04: a cover seen at 256 x 256 has few strong corners.
    # No cap on their number: on a table of stones the strongest would all be the table's.
    return cv2.SIFT_create(contrastThreshold=0.005)


def _enlarged(grey: NDArray[np.uint8], k: float) -> NDArray[np.uint8]:
    """``grey`` enlarged ``k`` times (bicubic; itself for 1; for ``k`` under 1 reduced, smoothed
    first as the simulated tilts are, :func:`_anti_aliased`), so that SIFT finds the keypoints of a
    small print, or of a large one at the scale it was taught at: pixel centre ``x`` lands on
    ``(x + 0.5) k - 0.5``."""
    if k == 1:
        return grey
    if k < 1:
        return cv2.resize(_anti_aliased(grey, 1.0 / k), None, fx=k, fy=k, interpolation=cv2.INTER_LINEAR)
    return cv2.resize(grey, None, fx=k, fy=k, interpolation=cv2.INTER_CUBIC)


def _anti_aliased(grey: NDArray[np.uint8], reduction: float) -> NDArray[np.uint8]:
    """``grey`` smoothed before it is shrunk ``reduction`` times (along one direction or all):
    ASIFT's Gaussian of ``0.8 sqrt(reduction^2 - 1)`` px; itself for no reduction."""
    return grey if reduction == 1.0 else cv2.GaussianBlur(grey, (0, 0), 0.8 * np.sqrt(reduction * reduction - 1.0))


def _to_enlarged(points: FloatArray, k: float) -> FloatArray:
    """Pixel positions of the image in the image :func:`_enlarged` ``k`` times."""
    return (points + 0.5) * k - 0.5


def _from_enlarged(points: FloatArray, k: float) -> FloatArray:
    """Pixel positions in an image :func:`_enlarged` ``k`` times, back in the image's own pixels."""
    return (points + 0.5) / k - 0.5


def _grey8(image: NDArray) -> NDArray[np.uint8]:
    return np.clip(np.rint(np.asarray(image, dtype=np.float64)), 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class Located:
    """The taught object found in a view: the homography from the teach image to it, how many of
    ``matches`` ratio-tested matches agree with it, and how well the print, aligned, correlates."""

    H: FloatArray
    inliers: int
    matches: int
    correlation: float | None = None  # of the print aligned with the view (None: by the keypoints alone)

    def contour(self, template: Contour) -> Contour:
        """The template's control points mapped through the homography (numbered as the template's)."""
        return Contour(_apply(self.H, template.control_points))


@dataclass(frozen=True)
class Appearance:
    """SIFT keypoints (pixels of the teach image) and their descriptors inside the taught outline,
    and the print itself: the teach image's ``patch`` from pixel ``origin`` (x, y), with the
    ``mask`` of its pixels inside the outline by :func:`print_inset` (None in a template taught
    before the print was kept: then found by its keypoints alone)."""

    points: FloatArray  # (M, 2)
    descriptors: NDArray[np.float32]  # (M, 128)
    patch: NDArray[np.uint8] | None = None
    mask: NDArray[np.uint8] | None = None
    origin: tuple[int, int] = (0, 0)

    @classmethod
    def learn(cls, image: NDArray, contour: Contour) -> Appearance | None:
        """The appearance inside ``contour`` in the teach ``image``, or None if it has too little texture.

        Keypoints are detected in the teach image at :data:`LEARN_SCALES`, and in views
        of it simulated as seen tilted (:data:`SIMULATED_TILTS`, Morel and Yu's ASIFT), each mapped
        back to the teach image: SIFT follows a change of scale and rotation, not the
        foreshortening of a plane seen from 50 degrees on the other side, and the keypoints of the
        simulated views are the ones found then.
        """
        grey = _grey8(image)
        outline = contour.points(16 * contour.n).astype(np.float32)
        points, descriptors = [], []
        for k in LEARN_SCALES:
            large = _enlarged(grey, k)
            large_outline = _to_enlarged(outline, k).astype(np.float32)
            for A in _simulated_views():
                found, described = _keypoints_seen_through(A, large, large_outline, k * INSIDE_MARGIN_PX)
                if not points and len(found) < MIN_KEYPOINTS:  # the first: the teach image itself, as it is
                    return None  # a uniform cover: the teach image itself shows too little
                points.append(_from_enlarged(found, k))
                descriptors.append(described)
        patch, mask, origin = _print_patch(grey, outline, print_inset(outline_blur(image, contour)))
        return cls(np.vstack(points), np.vstack(descriptors).astype(np.float32), patch, mask, origin)

    def locate(self, image: NDArray, box: tuple[float, float, float, float] | None = None,
               scales: tuple[float, ...] = (1,)) -> Located | None:
        """The homography that brings the taught cover onto ``image`` (keypoints within ``box``, if
        given), aligned (:meth:`align`); None if too few matches agree on one, or if the print does
        not align there (with 6 inliers, two of the printed sweep's start views were "found" 53 px
        and further off by the keypoints alone). The view's keypoints are looked for at each of
        ``scales`` in turn (the view enlarged, or under 1 reduced, so many times) until the print is found:
        :data:`FIND_SCALES` where the cost of a second look does not matter (``init``)."""
        grey = _grey8(image)
        h, w = grey.shape
        x0, y0, x1, y1 = (0, 0, w, h) if box is None else (int(np.clip(np.floor(v), 0, limit)) for v, limit in
                                                             zip(box, (w, h, w, h)))
        if x1 - x0 < 16 or y1 - y0 < 16:
            return None
        # Detected in the box alone: the image pyramid of a crop costs a fraction of the whole frame's.
        crop = np.ascontiguousarray(grey[y0:y1, x0:x1])
        for k in scales:
            found = self._locate_in(image, _enlarged(crop, k), k, (x0, y0))
            if found is not None:
                return found
        return None

    def _locate_in(self, image: NDArray, crop: NDArray[np.uint8], k: float, origin: tuple[int, int]) -> Located | None:
        """:meth:`locate` on ``crop``, the view's pixels from ``origin`` enlarged ``k`` times."""
        keypoints, descriptors = _detector().detectAndCompute(crop, None)
        if descriptors is None or len(keypoints) < MIN_INLIERS:
            return None
        pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(self.descriptors, descriptors.astype(np.float32), k=2)
        good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < RATIO * p[1].distance]
        best: dict[int, cv2.DMatch] = {}
        for g in good:  # a view keypoint matched from several of the taught views counts once
            if g.trainIdx not in best or g.distance < best[g.trainIdx].distance:
                best[g.trainIdx] = g
        good = list(best.values())
        if len(good) < MIN_INLIERS:
            return None
        src = self.points[[g.queryIdx for g in good]]
        dst = _from_enlarged(np.array([keypoints[g.trainIdx].pt for g in good], dtype=float), k) + origin
        H, inlier_mask = cv2.findHomography(src, dst, cv2.USAC_MAGSAC, REPROJECTION_PX, maxIters=5000,
                                            confidence=0.9999)
        if H is None or inlier_mask is None:
            return None
        inliers = int(np.count_nonzero(inlier_mask))
        if inliers < MIN_INLIERS or not _is_a_view_of_a_plane(H, src[inlier_mask.ravel() > 0]):
            return None
        found = Located(H / H[2, 2], inliers, len(good))
        if self._aligner is None:  # taught before the print was kept: the keypoints alone say
            return found
        return self.align(found.H, image, found)  # a print that does not align is not there

    def align(self, H: FloatArray, image: NDArray, keypoints: Located | None = None) -> Located | None:
        """The homography ``H`` (teach image to ``image``, a few pixels off at most) refined by
        aligning the taught print with ``image`` (:mod:`daemon.vision.alignment`), or None if the
        print has no pixels kept or does not correlate to :data:`MIN_CORRELATION` once aligned.
        ``keypoints``: what found ``H``."""
        if self._aligner is None:
            return None
        x0, y0 = self.origin
        to_teach = np.array([[1.0, 0.0, x0], [0.0, 1.0, y0], [0.0, 0.0, 1.0]])
        found = self._aligner.align(image, np.asarray(H, dtype=float) @ to_teach)
        if found is None or not found[1] >= MIN_CORRELATION:
            return None
        aligned = found[0] @ np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])  # to_teach's inverse
        if not _is_a_view_of_a_plane(aligned, self.points):
            return None
        inliers, matches = (keypoints.inliers, keypoints.matches) if keypoints is not None else (0, 0)
        return Located(aligned / aligned[2, 2], inliers, matches, found[1])

    @functools.cached_property
    def _aligner(self) -> PatchAligner | None:
        """The print ready to be aligned (its gradients computed once), None without one."""
        return None if self.patch is None or self.mask is None else PatchAligner(self.patch, self.mask)

    def to_json(self) -> dict[str, Any]:
        """For the template's file: points as numbers, descriptors as base64 bytes (SIFT's are 0 to 255)."""
        raw = np.clip(np.rint(self.descriptors), 0, 255).astype(np.uint8)
        record: dict[str, Any] = {"points": self.points.tolist(),
                                  "descriptors": base64.b64encode(raw.tobytes()).decode("ascii")}
        if self.patch is not None and self.mask is not None:
            record["print"] = {"origin": list(self.origin), "shape": list(self.patch.shape),
                               "grey": base64.b64encode(self.patch.tobytes()).decode("ascii"),
                               "mask": base64.b64encode(np.packbits(self.mask > 0).tobytes()).decode("ascii")}
        return record

    @classmethod
    def from_json(cls, record: dict[str, Any]) -> Appearance:
        """Inverse of :meth:`to_json`; ``ValueError`` if the record is damaged."""
        try:
            points = np.asarray(record["points"], dtype=float)
            raw = np.frombuffer(base64.b64decode(record["descriptors"], validate=True), dtype=np.uint8)
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"appearance unreadable: {err}") from None
        if points.ndim != 2 or points.shape[1] != 2 or raw.size != 128 * len(points) or not np.all(np.isfinite(points)):
            raise ValueError("appearance damaged: its points and descriptors do not agree")
        patch, mask, origin = _patch_from_json(record.get("print"))
        return cls(points, raw.reshape(len(points), 128).astype(np.float32), patch, mask, origin)


def _patch_from_json(record: Any) -> tuple[NDArray[np.uint8] | None, NDArray[np.uint8] | None, tuple[int, int]]:
    if record is None:
        return None, None, (0, 0)
    try:
        h, w = (int(v) for v in record["shape"])
        x0, y0 = (int(v) for v in record["origin"])
        grey = np.frombuffer(base64.b64decode(record["grey"], validate=True), dtype=np.uint8)
        bits = np.unpackbits(np.frombuffer(base64.b64decode(record["mask"], validate=True), dtype=np.uint8))
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"appearance's print unreadable: {err}") from None
    if h <= 0 or w <= 0 or grey.size != h * w or bits.size < h * w:
        raise ValueError("appearance's print damaged: its size and its pixels do not agree")
    return grey.reshape(h, w).copy(), (bits[: h * w].reshape(h, w) * 255).astype(np.uint8), (x0, y0)


def outline_blur(image: NDArray, contour: Contour, n_samples: int = 80) -> float | None:
    """The blur (px, a Gaussian's standard deviation) of the step in grey across ``contour`` in
    ``image``: the median over its samples of the step's height over its steepest slope, divided by
    ``sqrt(2 pi)``; None where no sample steps by :data:`BLUR_MIN_STEP`. It includes the pixels' own
    area: the simulated camera's sharp outline measures 0.5 px, with a blur of 1 px 1.05 to 1.1,
    of 2 px 1.8 to 2.0 (on a print, at 0.5 and 0.98 m)."""
    s = contour.sample(n_samples)
    t = np.arange(-5.0, 5.0 + 1e-9, 0.25)
    greys = bilinear(image, (s.points[:, None, :] + t[None, :, None] * s.normals[:, None, :]).reshape(-1, 2))
    greys = greys.reshape(n_samples, t.size)
    step = greys[:, -4:].mean(axis=1) - greys[:, :4].mean(axis=1)
    slope = np.max(np.abs(np.diff(greys, axis=1)), axis=1) / (t[1] - t[0])
    clear = np.isfinite(step) & (np.abs(step) >= BLUR_MIN_STEP) & (slope > 0.0)
    if not np.any(clear):
        return None
    return float(np.median(np.abs(step[clear]) / slope[clear])) / np.sqrt(2.0 * np.pi)


def print_inset(blur: float | None) -> int:
    """How far inside the outline (px) the alignment's print begins: :data:`PATCH_INSIDE_PX`, or
    :data:`BLUR_REACH` times the outline's ``blur`` if that is further. Under the `camera` preset's
    blur of 1 px (measured 1.05 px), taught on a plain sheet and seen on gravel at a goal 0.98 m
    away, the print 2 px in placed the outline 0.058 px off (0.10 at worst), the gravel drawing it,
    and the loop rested 5 to 8 mm off; 3 px in, 0.010 px."""
    if blur is None:
        return PATCH_INSIDE_PX
    return max(PATCH_INSIDE_PX, int(round(BLUR_REACH * blur)))


def _print_patch(grey: NDArray[np.uint8], outline: NDArray[np.float32], inside: int
                 ) -> tuple[NDArray[np.uint8], NDArray[np.uint8], tuple[int, int]]:
    """The teach image's pixels around ``outline`` (its box and :data:`PATCH_MARGIN_PX`), the mask
    of those ``inside`` it by that many pixels (the rest hold the table), and the box's origin."""
    h, w = grey.shape
    x0, y0 = (int(v) for v in np.clip(np.floor(outline.min(axis=0)) - PATCH_MARGIN_PX, 0, [w, h]))
    x1, y1 = (int(v) for v in np.clip(np.ceil(outline.max(axis=0)) + PATCH_MARGIN_PX + 1, 0, [w, h]))
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.fillPoly(mask, [np.round((outline - [x0, y0]) * 16).astype(np.int32)], 255, shift=4)
    mask = cv2.erode(mask, np.ones((2 * inside + 1, 2 * inside + 1), np.uint8))
    return np.ascontiguousarray(grey[y0:y1, x0:x1]), mask, (x0, y0)


AGREE_PX = 1.0
"""An edge within this distance of where the keypoints' homography puts the outline is taken for
it: it is sharper."""

PRINT_CONFIDENCE = 0.5
"""Confidence of a sample placed by the keypoints' homography alone, against 1 for a strong edge
(and for one placed by the aligned print)."""


def anchored(located: Located, template: Contour, samples: Samples, edges: Edges, reach: float) -> Edges:
    """``edges`` (found along the normals of ``samples``, the tracked contour's), anchored by the
    print: each sample's edge is where the template mapped through the homography found from the
    print crosses its normal. Once the print is aligned that is every sample's edge, with full
    confidence: the tracked contour is then the template's image under that homography, and the
    servo compares like with like (letting edges within a quarter of a pixel stand instead left 2
    runs a scene held 1 to 2.3 mm off, with a shape error under the tolerance: the two disagree by
    that much on a print). From the keypoints alone, an edge found within :data:`AGREE_PX` stands
    (it is sharper), and the others get :data:`PRINT_CONFIDENCE`. A stone of the table or a line of
    the print near the outline cannot pull the contour either way. A homography that puts the
    outline further than ``reach`` px (the edge search's range) from the tracked one, in the
    median, is no view the tracker could have come to: ``edges`` stand as they are."""
    offsets = _offsets_to(located, template, samples)
    if median(np.abs(offsets)) > reach:
        return edges
    everywhere = np.ones(len(offsets), dtype=bool)
    if located.correlation is not None:  # aligned
        return _placed(offsets)
    agree = edges.found & (np.abs(np.nan_to_num(edges.offsets, nan=np.inf) - offsets) <= AGREE_PX)
    return Edges(offsets=np.where(agree, edges.offsets, offsets),
                 strength=np.where(agree, edges.strength, 0.0),
                 confidence=np.where(agree, edges.confidence, PRINT_CONFIDENCE),
                 found=everywhere)


def placed_by_print(located: Located, template: Contour, samples: Samples, reach: float) -> Edges | None:
    """What :func:`anchored` makes of any edges once the print is aligned (every sample placed by
    it), without searching for them; None if ``located`` was not aligned or is further than
    ``reach`` from the tracked contour."""
    if located.correlation is None:
        return None
    offsets = _offsets_to(located, template, samples)
    return _placed(offsets) if median(np.abs(offsets)) <= reach else None


def _offsets_to(located: Located, template: Contour, samples: Samples) -> FloatArray:
    """Where the template mapped through the located homography crosses each sample's normal."""
    placed = located.contour(template).points(len(samples.points))  # not .sample(): no normals needed
    return np.sum((placed - samples.points) * samples.normals, axis=1)


def _placed(offsets: FloatArray) -> Edges:
    """Every sample's edge at ``offsets``, with full confidence: where the aligned print puts it."""
    n = len(offsets)
    return Edges(offsets=offsets, strength=np.zeros(n), confidence=np.ones(n), found=np.ones(n, dtype=bool))


def _simulated_views() -> list[FloatArray]:
    """The 2 x 2 maps of the teach image to the views :meth:`Appearance.learn` simulates: the
    identity, and each tilt of :data:`SIMULATED_TILTS` (a compression by ``1 / t`` across) at
    longitudes ``72 / t`` degrees apart."""
    views = [np.eye(2)]
    for t in SIMULATED_TILTS:
        for phi in np.radians(np.arange(0.0, 180.0, 72.0 / t)):
            c, s = np.cos(phi), np.sin(phi)
            views.append(np.diag([1.0 / t, 1.0]) @ np.array([[c, -s], [s, c]]))
    return views


def _keypoints_seen_through(A: FloatArray, grey: NDArray[np.uint8], outline: NDArray[np.float32], margin: float
                            ) -> tuple[FloatArray, NDArray[np.float32]]:
    """SIFT keypoints inside ``outline`` (by ``margin`` px there) in the image mapped by ``A``
    (anti-aliased along the compression, as ASIFT does), their positions mapped back into
    ``grey``'s pixels."""
    h, w = grey.shape
    corners = np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]]) @ A.T
    offset = -corners.min(axis=0)
    size = tuple(int(v) for v in np.ceil(corners.max(axis=0) + offset))
    M = np.hstack([A, offset[:, None]])
    tilt = 1.0 / float(np.linalg.svd(A, compute_uv=False).min())
    view = cv2.warpAffine(_anti_aliased(grey, tilt), M, size, flags=cv2.INTER_LINEAR)
    seen = (outline @ A.T + offset).astype(np.float32)
    mask = np.zeros(view.shape, np.uint8)
    cv2.fillPoly(mask, [np.round(seen * 16).astype(np.int32)], 255, shift=4)
    keypoints, descriptors = _detector().detectAndCompute(view, mask)
    if descriptors is None:
        return np.zeros((0, 2)), np.zeros((0, 128), np.float32)
    found = np.array([k.pt for k in keypoints], dtype=float).reshape(-1, 2)
    inside = np.array([cv2.pointPolygonTest(seen, (float(x), float(y)), True) >= margin for x, y in found], dtype=bool)
    return (found[inside] - offset) @ np.linalg.inv(A).T, descriptors[inside]


def _apply(H: FloatArray, points: FloatArray) -> FloatArray:
    p = np.column_stack([points, np.ones(len(points))]) @ H.T
    return p[:, :2] / p[:, 2:]


def _is_a_view_of_a_plane(H: FloatArray, points: FloatArray) -> bool:
    """Whether ``H`` keeps the orientation over the taught keypoints and does not fold them over
    its horizon: a reflection or a fold is no camera's view of the plane. ``H`` and ``-H`` are the
    same map, and the estimator's scale (``H[2, 2] = 1``) says nothing of which side of its
    horizon the print lies: the map's Jacobian determinant, ``det(H) / w^3``, must be positive at
    every point, and ``w`` of one sign (else the points straddle the horizon). A homography from
    keypoints in a narrow band (a print taught foreshortened, sweep pair 20 under `camera`: 15
    matches agreeing, 2.5 px off along the outline in the median) may have its horizon between the
    print and the teach image's corner, ``w`` then negative over the print; aligned, it is the
    print's true place."""
    w = points @ H[2, :2] + H[2, 2]
    side = np.sign(np.linalg.det(H))
    return bool(side != 0 and np.all(side * w > 0))  # the map's Jacobian determinant is det(H) / w^3
