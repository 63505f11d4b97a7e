"""The taught object's appearance: keypoints on its cover, found again in a new view.

A printed object carries texture inside its outline. SIFT keypoints there, learnt when the template
is taught, are matched in a new view (Lowe's ratio test) and a homography is fitted to the matches
by robust estimation (MAGSAC++): the template's contour mapped through it is the object's contour
in the new view, however cluttered the table around it, and with the control points numbered as the
template's. A centrally symmetric outline (a book) that a silhouette cannot number, since its half
turn looks the same, is numbered by its print. An object with too little texture has no
:class:`Appearance`; the silhouette is used then.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from drivers.edges import Edges
from protocol.contour import Contour, Samples

FloatArray = NDArray[np.float64]

MIN_KEYPOINTS = 12
"""Keypoints a cover must have inside its outline for its appearance to be learnt."""

MIN_INLIERS = 10
"""Matches that must agree with the homography for the object to count as found."""

INSIDE_MARGIN_PX = 3.0
"""Keypoints closer than this to the outline are dropped: their neighbourhoods hold the table, which
differs from view to view."""

RATIO = 0.8
"""Lowe's ratio test: a match must be this much closer than the second-best."""

REPROJECTION_PX = 2.0
"""A match is an inlier of the homography if it maps within this many pixels."""


def _detector() -> cv2.SIFT:
    # A lower contrast threshold than SIFT's 0.04: a cover seen at 256 x 256 has few strong corners.
    # No cap on their number: on a table of stones the strongest would all be the table's.
    return cv2.SIFT_create(contrastThreshold=0.005)


def _grey8(image: NDArray) -> NDArray[np.uint8]:
    return np.clip(np.rint(np.asarray(image, dtype=np.float64)), 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class Located:
    """The taught object found in a view: the homography from the teach image to it, and how many
    of ``matches`` ratio-tested matches agree with it."""

    H: FloatArray
    inliers: int
    matches: int

    def contour(self, template: Contour) -> Contour:
        """The template's control points mapped through the homography (numbered as the template's)."""
        return Contour(_apply(self.H, template.control_points))


@dataclass(frozen=True)
class Appearance:
    """SIFT keypoints (pixels of the teach image) and their descriptors inside the taught outline."""

    points: FloatArray  # (M, 2)
    descriptors: NDArray[np.float32]  # (M, 128)

    @classmethod
    def learn(cls, image: NDArray, contour: Contour) -> Appearance | None:
        """The appearance inside ``contour`` in the teach ``image``, or None if it has too little texture."""
        grey = _grey8(image)
        outline = contour.points(16 * contour.n).astype(np.float32)
        mask = np.zeros(grey.shape, np.uint8)
        cv2.fillPoly(mask, [np.round(outline * 16).astype(np.int32)], 255, shift=4)
        keypoints, descriptors = _detector().detectAndCompute(grey, mask)
        if descriptors is None:
            return None
        points = np.array([k.pt for k in keypoints], dtype=float).reshape(-1, 2)
        inside = np.array([cv2.pointPolygonTest(outline, (float(x), float(y)), True) >= INSIDE_MARGIN_PX
                           for x, y in points], dtype=bool)
        if np.count_nonzero(inside) < MIN_KEYPOINTS:
            return None
        return cls(points[inside], descriptors[inside].astype(np.float32))

    def locate(self, image: NDArray, box: tuple[float, float, float, float] | None = None) -> Located | None:
        """The homography that brings the taught cover onto ``image`` (keypoints within ``box``, if
        given), or None if too few matches agree on one."""
        grey = _grey8(image)
        h, w = grey.shape
        x0, y0, x1, y1 = (0, 0, w, h) if box is None else (int(np.clip(np.floor(v), 0, limit)) for v, limit in
                                                             zip(box, (w, h, w, h)))
        if x1 - x0 < 16 or y1 - y0 < 16:
            return None
        # Detected in the box alone: the image pyramid of a crop costs a fraction of the whole frame's.
        keypoints, descriptors = _detector().detectAndCompute(np.ascontiguousarray(grey[y0:y1, x0:x1]), None)
        if descriptors is None or len(keypoints) < MIN_INLIERS:
            return None
        pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(self.descriptors, descriptors.astype(np.float32), k=2)
        good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < RATIO * p[1].distance]
        if len(good) < MIN_INLIERS:
            return None
        src = self.points[[g.queryIdx for g in good]]
        dst = np.array([keypoints[g.trainIdx].pt for g in good], dtype=float) + [x0, y0]
        H, inlier_mask = cv2.findHomography(src, dst, cv2.USAC_MAGSAC, REPROJECTION_PX, maxIters=5000,
                                            confidence=0.9999)
        if H is None or inlier_mask is None:
            return None
        inliers = int(np.count_nonzero(inlier_mask))
        if inliers < MIN_INLIERS or not _is_a_view_of_a_plane(H, src[inlier_mask.ravel() > 0]):
            return None
        return Located(H / H[2, 2], inliers, len(good))

    def to_json(self) -> dict[str, Any]:
        """For the template's file: points as numbers, descriptors as base64 bytes (SIFT's are 0 to 255)."""
        raw = np.clip(np.rint(self.descriptors), 0, 255).astype(np.uint8)
        return {"points": self.points.tolist(), "descriptors": base64.b64encode(raw.tobytes()).decode("ascii")}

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
        return cls(points, raw.reshape(len(points), 128).astype(np.float32))


AGREE_PX = 1.0
"""An edge within this distance of where the print puts the outline is taken for it: it is sharper."""

PRINT_CONFIDENCE = 0.5
"""Confidence of a sample placed by the print alone, against 1 for a strong edge."""


def anchored(located: Located, template: Contour, samples: Samples, edges: Edges, reach: float) -> Edges:
    """``edges`` (found along the normals of ``samples``, the tracked contour's), anchored by the
    print: each sample's edge is where the template mapped through the homography found from the
    print crosses its normal, or the edge found there if one lies within :data:`AGREE_PX` of it. A
    stone of the table or a line of the print near the outline cannot pull the contour then, while
    the edges keep what they measure best, the outline to a tenth of a pixel. A homography that
    puts the outline further than ``reach`` px (the edge search's range) from the tracked one, in
    the median, is no view the tracker could have come to: ``edges`` stand as they are."""
    placed = located.contour(template).sample(len(samples.points)).points
    offsets = np.sum((placed - samples.points) * samples.normals, axis=1)
    if float(np.median(np.abs(offsets))) > reach:
        return edges
    agree = edges.found & (np.abs(np.nan_to_num(edges.offsets, nan=np.inf) - offsets) <= AGREE_PX)
    return Edges(offsets=np.where(agree, edges.offsets, offsets),
                 strength=np.where(agree, edges.strength, 0.0),
                 confidence=np.where(agree, edges.confidence, PRINT_CONFIDENCE),
                 found=np.ones(len(offsets), dtype=bool))


def _apply(H: FloatArray, points: FloatArray) -> FloatArray:
    p = np.column_stack([points, np.ones(len(points))]) @ H.T
    return p[:, :2] / p[:, 2:]


def _is_a_view_of_a_plane(H: FloatArray, points: FloatArray) -> bool:
    """Whether ``H`` keeps the orientation over the taught keypoints and does not fold them over
    its horizon: a reflection or a fold is no camera's view of the plane."""
    w = np.column_stack([points, np.ones(len(points))]) @ H[2]
    return bool(np.all(w > 0) and np.linalg.det(H) > 0)  # the map's Jacobian determinant is det(H) / w^3
