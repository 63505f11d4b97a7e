"""Edge correspondence by appearance: each sample's grey profile across the outline, found again.

The nearest strong gradient along a normal is the outline on a uniform object on a uniform table;
on a printed cover lying on a textured table it is as often a line of the print or a stone of the
table. What does not change from frame to frame is what the outline looks like at each of its
points: the cover's print on one side, the patch of table it lies on on the other, fixed to the
object while the camera moves. So each sample keeps the profile of greys across the outline
(:data:`HALF` pixels each side): the one taught with the template, and one learnt where the
contour was locked on and adapted as it is tracked. Of the gradient maxima along its normal (each
placed to sub-pixel as the gradient search places it), the edge is the one whose profile matches
either reference best (normalized cross-correlation), with the contrast test of ViSP's moving
edges: a match with less than half or more than twice the profile's contrast is not the same
edge. A sample whose profile has no contrast (the cover as grey as the table there) keeps the
gradient search's edge.

This needs the frame on the host. The VME boards search on board and send only edge offsets: to
run this there, the board would need each sample's profile (``2 HALF + 1`` bytes, 7 at ``HALF =
3``: 560 bytes for 80 samples, 146 ms at 38400 baud, more than a cycle) every time it adapts, or
once at lock-on and adapted on board; the VME backend keeps the gradient search, and its bandwidth
figures stand.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from drivers.edges import EdgeSearch, Edges, along_normals, bilinear_xy, search_edges
from protocol.contour import Samples

FloatArray = NDArray[np.float64]

HALF = 3
"""Pixels of profile on each side of the outline."""

MIN_SCORE = 0.7
"""Normalized cross-correlation a match needs to be the sample's edge."""

MIN_CONTRAST = 4.0
"""Standard deviation (grey levels) a profile needs to say where the outline is."""

CONTRAST_RANGE = (0.5, 2.0)
"""A match's contrast (its standard deviation) must be within these factors of the profile's."""

ADAPT = 0.2
"""How much of a sample's profile each accepted frame replaces: the view's scale and the light
change slowly, a wrong match once in a while does not."""


class ProfileCorrespondence:
    """Profiles across the outline at each of ``K`` samples (see the module docstring)."""

    def __init__(self, image: NDArray, samples: Samples, edge: EdgeSearch, taught: FloatArray | None = None) -> None:
        self.reference = taught_profiles(image, samples, edge)
        self.usable = np.all(np.isfinite(self.reference), axis=1) & (self.reference.std(axis=1) >= MIN_CONTRAST)
        self.taught = taught if taught is not None and taught.shape == self.reference.shape else None
        """The profiles seen when the template was taught, never adapted: at the goal they pick the
        edges the template itself lies on, whatever way the contour came."""
        self._taught_centred = None if self.taught is None else _centred(self.taught)  # fixed: once, not every search

    def search(self, image: NDArray, samples: Samples, edge: EdgeSearch, gradient: Edges) -> Edges:
        """The edges along ``samples``' normals: of the gradient maxima within the search range (each
        placed to sub-pixel as the gradient search does), the one whose profile matches the
        sample's best; ``gradient`` (the nearest strong maximum) where the profile cannot tell."""
        R = edge.search_range
        K = len(samples.points)
        steps = np.arange(-R - HALF - 1, R + HALF + 2, dtype=float)
        line = bilinear_xy(image, *along_normals(samples.points, samples.normals, steps))
        # gradient maxima at offsets -R..R (index i of ``deriv`` is offset i - R)
        deriv = np.abs(0.5 * (line[:, HALF + 2:HALF + 3 + 2 * R] - line[:, HALF:HALF + 1 + 2 * R]))
        deriv = np.where(np.isfinite(deriv), deriv, -np.inf)
        inner = deriv[:, 1:-1]
        peaks = (inner >= deriv[:, :-2]) & (inner > deriv[:, 2:]) & (inner >= edge.threshold)
        # the window about each offset -R..R, by its pixel (K, 2 HALF + 1, 2 R + 1): with the offsets
        # innermost, numpy's reductions and broadcasts over the 7 pixels run 21-element loops, not 7
        windows = np.lib.stride_tricks.sliding_window_view(line[:, 1:-1], 2 * R + 1, axis=1)
        centred = windows - windows.mean(axis=1, keepdims=True)
        spread = np.sqrt(np.mean(centred**2, axis=1))
        score = _match(centred, spread, self._reference_centred())
        if self._taught_centred is not None:
            score = np.maximum(score, _match(centred, spread, self._taught_centred))
        score = np.where(peaks, score[:, 1:-1], -np.inf)  # at the maxima, offsets -R+1..R-1
        distance = np.abs(np.arange(1, 2 * R) - R)
        key = np.where(score >= MIN_SCORE, -score + 1e-3 * distance, np.inf)  # best match; equal ones: nearest
        j = np.argmin(key, axis=1)
        rows = np.arange(K)
        found = self.usable & np.isfinite(key[rows, j])
        left, peak, right = deriv[rows, j], deriv[rows, j + 1], deriv[rows, j + 2]
        with np.errstate(invalid="ignore"):
            denom = left - 2.0 * peak + right
            delta = np.where(found & (denom < 0), 0.5 * (left - right) / denom, 0.0)
        offsets = np.where(found, j + 1 - R + np.clip(delta, -0.5, 0.5), np.nan)
        with np.errstate(invalid="ignore"):
            confidence = np.where(found, np.clip(peak / edge.saturation, 0.0, 1.0) * score[rows, j], 0.0)
        keep = ~self.usable  # no profile to go by: the gradient's edge
        return Edges(offsets=np.where(keep, gradient.offsets, offsets),
                     strength=np.where(keep, gradient.strength, np.where(found, peak, 0.0)),
                     confidence=np.where(keep, gradient.confidence, np.nan_to_num(confidence)),
                     found=np.where(keep, gradient.found, found))

    def _reference_centred(self) -> tuple[FloatArray, FloatArray]:
        """:func:`_centred` of the adapted reference by plain means, a quarter of the NaN-skipping
        ones' time: its usable rows are finite (:meth:`adapt` keeps them so), and an unusable
        sample's edge is the gradient's whatever its score."""
        ref = self.reference - self.reference.mean(axis=1, keepdims=True)
        return ref, np.sqrt(np.mean(ref**2, axis=1))

    def adapt(self, image: NDArray, samples: Samples, matched: Edges) -> None:
        """Fold the profiles seen at this frame's matched edges into the reference, where the match
        was good. ``samples`` are the ones the edges were searched along."""
        good = matched.found & self.usable & np.isfinite(matched.offsets)
        seen = _profiles(image, samples, np.where(good, matched.offsets, 0.0))
        good &= np.all(np.isfinite(seen), axis=1)
        self.reference[good] = (1.0 - ADAPT) * self.reference[good] + ADAPT * seen[good]


def taught_profiles(image: NDArray, samples: Samples, edge: EdgeSearch) -> FloatArray:
    """The profiles (K, 2 HALF + 1) across a contour locked on to the outline, each centred on the
    nearest gradient maximum within 2 px of its sample (on the sample where there is none)."""
    e = search_edges(image, samples.points, samples.normals, replace(edge, search_range=2))
    return _profiles(image, samples, np.where(e.found & np.isfinite(e.offsets), e.offsets, 0.0))


def _centred(reference: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Each sample's reference profile less its mean (0 where missing), and its standard deviation
    (NaN where missing): the reference's side of :func:`_match`."""
    ref = reference - np.nanmean(reference, axis=1, keepdims=True)
    return np.nan_to_num(ref), np.sqrt(np.nanmean(ref**2, axis=1))


def _match(centred: FloatArray, spread: FloatArray, reference: tuple[FloatArray, FloatArray]) -> FloatArray:
    """Normalized cross-correlation (K, offsets) of the image's windows (``centred``: (K, pixels,
    offsets), and their ``spread``) with each sample's reference (:func:`_centred`), -inf where the
    contrast test fails or a profile is missing."""
    ref, ref_spread = reference
    with np.errstate(invalid="ignore", divide="ignore"):
        score = np.einsum("kwo,kw->ko", centred, ref) / (centred.shape[1] * spread * ref_spread[:, None])
        ratio = spread / ref_spread[:, None]
    good = np.isfinite(score) & (ratio >= CONTRAST_RANGE[0]) & (ratio <= CONTRAST_RANGE[1])
    return np.where(good, score, -np.inf)


def _profiles(image: NDArray, samples: Samples, offsets: FloatArray) -> FloatArray:
    """The greys at ``-HALF..HALF`` px along each normal around ``points + offsets * normals``, read
    in the frame's own type (:func:`drivers.edges.bilinear_xy`: a copy of the frame as floats took
    a seventh of this)."""
    steps = np.arange(-HALF, HALF + 1, dtype=float)
    centres = samples.points + offsets[:, None] * samples.normals
    return bilinear_xy(image, *along_normals(centres, samples.normals, steps))
