"""Contour vision: affine fit and invariants, the affine active-contour tracker, initialization."""
