"""Which control point of one contour goes with which of another: the homology behind ``A_T``.

Two contours of the same object fitted independently number their control points from unrelated
starting points, and maybe in opposite directions. :func:`match_contours` tries every cyclic shift
in both directions and keeps the best affine fit (paper A.6). Mirror images are refused: a camera
in front of a plane never sees it mirrored, so ``det A > 0``. A symmetric shape matches equally well
at several shifts; the smallest rotation wins, the least surprising motion for the servo.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from protocol.contour import Contour

from .affine import AffineFit, fit_affine


def _renumbered(contour: Contour, shift: int, backwards: bool) -> Contour:
    return (contour.reversed() if backwards else contour).shifted(shift)


def rotation_angle(A: ArrayLike) -> float:
    """Angle (rad, in [-pi, pi]) of the rotation in the polar decomposition ``A = R S`` (``det A > 0``)."""
    M = np.asarray(A, dtype=float)
    return float(np.arctan2(M[1, 0] - M[0, 1], M[0, 0] + M[1, 1]))


@dataclass(frozen=True, slots=True)
class Match:
    """``dst`` renumbered by :meth:`aligned` is homologous to ``src``: ``aligned ~ fit`` of ``src``."""

    shift: int
    reversed: bool
    fit: AffineFit

    def aligned(self, dst: Contour) -> Contour:
        """``dst`` with its control points renumbered to correspond one-to-one with ``src``'s."""
        return _renumbered(dst, self.shift, self.reversed)


def ranked_matches(src: Contour, dst: Contour) -> list[Match]:
    """All orientation-preserving numberings of ``dst`` (cyclic shifts, both directions), best fit first.

    Both contours need the same ``N``; a candidate whose least-squares ``A`` has ``det A <= 0`` is dropped.
    """
    if src.n != dst.n:
        raise ValueError(f"contours differ in control points: {src.n} and {dst.n}")
    candidates: list[Match] = []
    for backwards in (False, True):
        for shift in range(dst.n):
            fit = fit_affine(src.control_points, _renumbered(dst, shift, backwards).control_points)
            if np.linalg.det(fit.A) > 0:
                candidates.append(Match(shift=shift, reversed=backwards, fit=fit))
    return sorted(candidates, key=lambda m: m.fit.rms)


def match_contours(src: Contour, dst: Contour, *, tie_tolerance: float = 0.1) -> Match:
    """Best numbering of ``dst``'s control points for an affine fit from ``src``, with ``det A > 0``.

    Among :func:`ranked_matches`, those whose fit residual is within ``tie_tolerance`` px rms of the
    best are ties, and the one whose rotation angle (:func:`rotation_angle`) is smallest in
    magnitude wins.
    """
    candidates = ranked_matches(src, dst)
    if not candidates:
        raise ValueError("no orientation-preserving affine map between the contours")
    best = candidates[0].fit.rms
    ties = [m for m in candidates if m.fit.rms <= best + tie_tolerance]
    return min(ties, key=lambda m: (abs(rotation_angle(m.fit.A)), m.fit.rms))
