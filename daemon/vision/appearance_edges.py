"""The edges a tracker updates with where the host has the frame: chosen and anchored by appearance.

One object per lock-on, so that the daemon's controller and the tracking benchmark run the same
thing: each cycle, the template's print is aligned from where the tracker predicts it, and where
it aligns it places every sample (:func:`daemon.vision.appearance.placed_by_print`); where it does
not, the gradient search's edges are re-chosen by each sample's profile across the outline
(:mod:`daemon.vision.profiles`) and anchored by the print found again by its keypoints, if it is
(:func:`daemon.vision.appearance.anchored`). After the update, the profiles are learnt (the first
frame) or adapted.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from daemon.vision.appearance import Appearance, Located, anchored, placed_by_print
from daemon.vision.profiles import ProfileCorrespondence
from drivers.edges import EdgeSearch, Edges
from protocol.contour import Contour, Samples

FloatArray = NDArray[np.float64]

PRINT_MARGIN = 0.25
"""The print is looked for in the tracked contour's box grown by this fraction of its size (and the
edge search's range): where the object can be one cycle later."""


class AppearanceEdges:
    """Edges by appearance for a tracker over ``template`` (its ``appearance`` and ``taught``
    profiles from the template, either may be None)."""

    def __init__(self, template: Contour, appearance: Appearance | None, taught: FloatArray | None,
                 edge: EdgeSearch) -> None:
        self.template, self.appearance, self.taught, self.edge = template, appearance, taught, edge
        self._profiles: ProfileCorrespondence | None = None  # learnt from the first frame tracked
        self._from_taught: dict[int, HomographyFrom] = {}  # from the template's samples, by their number

    def edges(self, image: NDArray, samples: Samples, gradient: Callable[[], Edges]) -> Edges:
        """The edges along ``samples`` (the predicted contour's) in ``image``, from ``gradient``
        (the search for the nearest strong maxima on the same frame, run only where the print does
        not place every sample)."""
        located = self._locate(image, samples) if self.appearance is not None else None
        if located is not None:
            placed = placed_by_print(located, self.template, samples, self.edge.search_range)
            if placed is not None:  # aligned: the profiles' choice would not count
                return placed
        edges = gradient()
        if self._profiles is not None:
            edges = self._profiles.search(image, samples, self.edge, edges)
        if located is not None:
            edges = anchored(located, self.template, samples, edges, self.edge.search_range)
        return edges

    def _locate(self, image: NDArray, samples: Samples) -> Located | None:
        """The print in ``image``: aligned from where the predicted contour puts it (a few
        milliseconds), or else looked for by its keypoints around it (tens of milliseconds)."""
        assert self.appearance is not None
        n = len(samples.points)
        from_taught = self._from_taught.get(n)
        if from_taught is None:
            from_taught = self._from_taught[n] = HomographyFrom(self.template.sample(n).points)
        predicted = from_taught.to(samples.points)
        if predicted is not None:
            aligned = self.appearance.align(predicted, image)
            if aligned is not None:
                return aligned
        (x0, y0), (x1, y1) = samples.points.min(axis=0), samples.points.max(axis=0)
        margin = PRINT_MARGIN * max(x1 - x0, y1 - y0) + self.edge.search_range
        return self.appearance.locate(image, (x0 - margin, y0 - margin, x1 + margin, y1 + margin))

    def learn(self, image: NDArray, updated: Samples, searched: Samples, edges: Edges) -> None:
        """After the update: learn the profiles at the ``updated`` contour's samples (the first
        frame), or adapt them at ``edges``, found along the ``searched`` samples."""
        if self._profiles is None:
            self._profiles = ProfileCorrespondence(image, updated, self.edge, self.taught)
        else:
            self._profiles.adapt(image, searched, edges)


class HomographyFrom:
    """The homographies that map the fixed points ``src`` (N, 2) nearest to others in the algebraic
    least squares (the normalised DLT; Hartley and Zisserman, 4.4). A third of
    ``cv2.findHomography``'s time on the 80 samples of a contour, where it was a tenth of a tracking
    cycle: the print's alignment refines the start anyway. ``src``'s normalisation and its share of
    the normal equations are computed once: the template's samples are the same every cycle."""

    def __init__(self, src: FloatArray) -> None:
        self._Ts = _normalising(src) if len(src) >= 4 else None  # None: these points fix no homography
        a = (np.zeros((0, 3)) if self._Ts is None  # normalised, homogeneous (x, y, 1)
             else np.column_stack([src, np.ones(len(src))]) @ self._Ts.T)
        self._outer = (a[:, :, None] * a[:, None, :]).reshape(len(a), 9)  # each point's a a^T, a = (x, y, 1)
        self._square = a.T @ a

    def to(self, dst: FloatArray) -> FloatArray | None:
        """The homography to ``dst`` (N, 2), or None where the points do not fix one."""
        Td = _normalising(dst)
        if self._Ts is None or Td is None:
            return None
        b = dst @ Td[:2, :2].T + Td[:2, 2]
        u, v = b[:, 0], b[:, 1]
        # the normal equations of the DLT's rows [a 0 -u a] and [0 a -v a], by blocks (each symmetric)
        su, sv, suv = (np.stack([u, v, u * u + v * v]) @ self._outer).reshape(3, 3, 3)
        normal = np.zeros((9, 9))
        normal[:3, :3] = normal[3:6, 3:6] = self._square
        normal[:3, 6:] = normal[6:, :3] = -su
        normal[3:6, 6:] = normal[6:, 3:6] = -sv
        normal[6:, 6:] = suv
        values, vectors = np.linalg.eigh(normal)
        if values[1] <= 1e-12 * max(float(values[-1]), 1e-300):  # more than one solution: degenerate points
            return None
        H = _inverse_up_to_scale(Td) @ (vectors[:, 0].reshape(3, 3) @ self._Ts)
        return H / H[2, 2] if abs(H[2, 2]) > 1e-12 else None


def _normalising(points: FloatArray) -> FloatArray | None:
    """The similarity that takes ``points`` to their centroid at the origin, sqrt(2) from it on average."""
    n = len(points)
    centre = points.sum(axis=0) / n  # np.mean's sums, without its overhead (a tenth of the homography)
    d = points - centre
    spread = float(np.sqrt(np.sum(d * d, axis=1)).sum()) / n
    if not spread > 0.0:
        return None
    k = np.sqrt(2.0) / spread
    return np.array([[k, 0.0, -k * centre[0]], [0.0, k, -k * centre[1]], [0.0, 0.0, 1.0]])


def _inverse_up_to_scale(T: FloatArray) -> FloatArray:
    """The inverse of a :func:`_normalising` similarity times its scale, exact from its entries."""
    return np.array([[1.0, 0.0, -T[0, 2]], [0.0, 1.0, -T[1, 2]], [0.0, 0.0, T[0, 0]]])
