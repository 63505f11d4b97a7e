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
        self._taught: dict[int, FloatArray] = {}  # the template's samples, by their number

    def edges(self, image: NDArray, samples: Samples, gradient: Edges) -> Edges:
        """The edges along ``samples`` (the predicted contour's) in ``image``, from ``gradient``
        (the nearest strong maxima, searched on the same frame)."""
        located = self._locate(image, samples) if self.appearance is not None else None
        if located is not None:
            placed = placed_by_print(located, self.template, samples, self.edge.search_range)
            if placed is not None:  # aligned: the profiles' choice would not count
                return placed
        edges = gradient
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
        taught = self._taught.get(n)
        if taught is None:
            taught = self._taught[n] = self.template.sample(n).points
        predicted = homography_between(taught, samples.points)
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


def homography_between(src: FloatArray, dst: FloatArray) -> FloatArray | None:
    """The homography that maps ``src`` (N, 2) nearest to ``dst`` in the algebraic least squares
    (the normalised DLT; Hartley and Zisserman, 4.4), or None where the points do not fix one. A
    third of ``cv2.findHomography``'s time on the 80 samples of a contour, where it was a tenth of
    a tracking cycle: the print's alignment refines the start anyway."""
    if len(src) < 4:
        return None
    Ts, Td = _normalising(src), _normalising(dst)
    if Ts is None or Td is None:
        return None
    a, b = src @ Ts[:2, :2].T + Ts[:2, 2], dst @ Td[:2, :2].T + Td[:2, 2]
    x, y, u, v = a[:, 0], a[:, 1], b[:, 0], b[:, 1]
    zero, one = np.zeros(len(a)), np.ones(len(a))
    rows = np.vstack([np.column_stack([x, y, one, zero, zero, zero, -u * x, -u * y, -u]),
                      np.column_stack([zero, zero, zero, x, y, one, -v * x, -v * y, -v])])
    values, vectors = np.linalg.eigh(rows.T @ rows)
    if values[1] <= 1e-12 * max(float(values[-1]), 1e-300):  # more than one solution: degenerate points
        return None
    H = np.linalg.solve(Td, vectors[:, 0].reshape(3, 3) @ Ts)
    return H / H[2, 2] if abs(H[2, 2]) > 1e-12 else None


def _normalising(points: FloatArray) -> FloatArray | None:
    """The similarity that takes ``points`` to their centroid at the origin, sqrt(2) from it on average."""
    centre = points.mean(axis=0)
    spread = float(np.mean(np.linalg.norm(points - centre, axis=1)))
    if not spread > 0.0:
        return None
    k = np.sqrt(2.0) / spread
    return np.array([[k, 0.0, -k * centre[0]], [0.0, k, -k * centre[1]], [0.0, 0.0, 1.0]])
