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

    def edges(self, image: NDArray, samples: Samples, gradient: Callable[[], Edges], predicted: FloatArray) -> Edges:
        """The edges along ``samples`` (the predicted contour's) in ``image``, from ``gradient``
        (the search for the nearest strong maxima on the same frame, run only where the print does
        not place every sample); ``predicted``, the homography from the template to the predicted
        contour (:attr:`daemon.vision.tracker.AffineTracker.homography`), is where the print's
        alignment starts."""
        located = self._locate(image, samples, predicted) if self.appearance is not None else None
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

    def _locate(self, image: NDArray, samples: Samples, predicted: FloatArray) -> Located | None:
        """The print in ``image``: aligned from where the ``predicted`` contour puts it (a
        millisecond), or else looked for by its keypoints around it (tens of milliseconds)."""
        assert self.appearance is not None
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
