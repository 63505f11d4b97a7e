"""Contour vision: affine fit and invariants, the affine active-contour tracker, initialization."""

from .affine import AffineFit, fit_affine, invariants_of, matrix_of
from .correspondence import Match, match_contours, ranked_matches, rotation_angle
from .silhouette import find_silhouette, fit_template, init_contour, lock_on, register_template
from .tracker import AffineTracker, ShapeSpace, TrackerConfig, TrackResult, affine_of, information, state_of

__all__ = [
    "AffineFit",
    "AffineTracker",
    "Match",
    "ShapeSpace",
    "TrackResult",
    "TrackerConfig",
    "affine_of",
    "find_silhouette",
    "fit_affine",
    "fit_template",
    "information",
    "init_contour",
    "invariants_of",
    "lock_on",
    "match_contours",
    "matrix_of",
    "ranked_matches",
    "register_template",
    "rotation_angle",
    "state_of",
]
