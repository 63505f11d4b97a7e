"""Outlines with corners: a polygonal outline's spline with its corners kept sharp.

A uniform quadratic B-spline is smooth everywhere, so the least-squares fit of
:func:`protocol.contour.fit_control_points` rounds every corner of a polygonal outline: on the
tracking benchmark's L, 0.55 px of mean distance from the true polygon with 20 control points and
0.16 px with 40. The tracker follows the template, so that is its floor. Here a polygon's spline
has two control points :data:`CORNER_PX` apart at each corner, one on each side of it, and the
others on the sides' lines: the curve then follows the sides exactly and turns within
``CORNER_PX / 2`` of each corner (the same L: under 0.01 px). Every shape space of the tracker maps
control points by an affine map or a homography, which keep points on a line on one line, so the
tracked contour keeps its corners in any view.

The corners are found on the silhouette's outline (Douglas-Peucker, then vertices that barely turn
merged away, and a side shorter than :data:`MIN_SIDE_PX`, a blurred corner's, replaced by the
corner its neighbours meet at), and each side is then fitted as a line to the image's edges along
its normals (:func:`sides_on_edges`). An outline whose sides are not straight (a disc, the lumpy
blob of the tests) or whose corners are rounder than a blurred one's keeps the smooth fit.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from drivers.edges import EdgeSearch, search_edges
from protocol.contour import Contour, signed_area

FloatArray = NDArray[np.float64]

CORNER_PX = 0.05
"""How far apart (px) the two control points at a corner are: the curve turns within half of it."""

POLYGON_TOLERANCE_PX = 1.0
"""How far (px) the outline's points along a side's inner part may be from its line: a pixel
boundary's staircase is within half a pixel of it."""

STRAIGHT_SAG_PX = 0.25
"""How far (px) a side's inner part may bow from its line (a parabola fitted to the outline's
offsets from it, at its middle): a disc's 14-gon bows by 0.4 px at a radius of 30 px and more on
a larger disc, a straight side's staircase by a few hundredths."""

CORNER_ROUNDING_PX = 2.0
"""How far (px) the outline may pass from a corner it rounds: the silhouette is thresholded on the
image blurred by 1 px, which rounds a right angle by 1 to 1.5 px."""

SPLINE_ROUNDING_PX = 3.0
"""How far (px) a smooth spline's curve may pass from the corners of the polygon taken from it."""

MIN_TURN_DEG = 25.0
"""A vertex that turns the outline by less than this is not a corner."""

MIN_SIDE_PX = 6.0
"""A side shorter than this is a corner's rounding, not a side: the blurred silhouette cuts a right
angle by a side of 3 to 4 px."""

SIDE_MARGIN = 0.15
"""Share of each side's length at either end left out of its line fit: edges near a corner are
the corner's."""

SIDE_SAMPLES = 24
"""Points along a side's inner part at which its edge is looked for."""


def polygon_of(outline: ArrayLike, max_vertices: int) -> FloatArray | None:
    """The corners of ``outline`` (M, 2), in its order, or None if it is no polygon of at most
    ``max_vertices`` corners: a side that is not straight (:data:`POLYGON_TOLERANCE_PX`,
    :data:`STRAIGHT_SAG_PX`), or a corner the outline passes further from than a blurred
    corner does (:data:`CORNER_ROUNDING_PX`)."""
    P = np.asarray(outline, dtype=float)
    V = cv2.approxPolyDP(P.astype(np.float32).reshape(-1, 1, 2), 0.75 * POLYGON_TOLERANCE_PX, True)
    V = V.reshape(-1, 2).astype(float)
    V = _merged(V)
    if not 3 <= len(V) <= max_vertices:
        return None
    V = _sides_fitted(P, V)
    if V is None or _distance_to_polygon(P, V).max() > CORNER_ROUNDING_PX:
        return None
    return V


def _merged(V: FloatArray) -> FloatArray:
    """``V`` without the vertices that are no corners: a side shorter than :data:`MIN_SIDE_PX`
    becomes the corner where its neighbours' lines meet, and a vertex that turns by less than
    :data:`MIN_TURN_DEG` goes."""
    while len(V) > 3:
        sides = np.roll(V, -1, axis=0) - V
        lengths = np.linalg.norm(sides, axis=1)
        if not lengths.all():  # a corner put where its neighbours meet may land on the next vertex
            V = V[lengths > 0]
            continue
        i = int(np.argmin(lengths))
        if lengths[i] < MIN_SIDE_PX:
            j = (i + 1) % len(V)
            neighbours = np.array([sides[i - 1] / lengths[i - 1], sides[j] / lengths[j]])
            corner = _intersections(np.array([V[i - 1], V[j]]), neighbours)
            if corner is not None:
                V[i] = corner[0]
            V = np.delete(V, j, axis=0)
            continue
        turn = _turn_deg(V - np.roll(V, 1, axis=0), sides)
        i = int(np.argmin(turn))
        if turn[i] >= MIN_TURN_DEG:
            break
        V = np.delete(V, i, axis=0)
    return V


def _sides_fitted(P: FloatArray, V: FloatArray) -> FloatArray | None:
    """``V``'s corners where lines fitted to the outline points along each side's inner part meet
    (Douglas-Peucker's corners are outline points, a corner's rounding away from the true corner),
    or None if a side is not straight."""
    lines = []
    for a, b in zip(V, np.roll(V, -1, axis=0)):
        side = b - a
        length = float(np.linalg.norm(side))
        u = side / length
        along, across = (P - a) @ u, (P - a) @ np.array([-u[1], u[0]])
        inner = ((np.abs(along - 0.5 * length) <= (0.5 - SIDE_MARGIN) * length)
                 & (np.abs(across) <= 2 * POLYGON_TOLERANCE_PX))
        line = _straight_line(P[inner], u)
        if line is None:
            return None
        lines.append(line)
    return _intersections(np.array([c for c, _ in lines]), np.array([d for _, d in lines]))


def _straight_line(points: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray] | None:
    """The total-least-squares line through ``points`` (a point on it, its unit direction along
    ``u``), or None if they are too few (5) or not on a line: one further from it than
    :data:`POLYGON_TOLERANCE_PX`, or a bow (a parabola's, at the middle) beyond
    :data:`STRAIGHT_SAG_PX`."""
    if len(points) < 5:
        return None
    centre = points.mean(axis=0)
    direction = np.linalg.svd(points - centre)[2][0]
    direction = direction if direction @ u > 0 else -direction
    s = (points - centre) @ direction
    r = (points - centre) @ np.array([-direction[1], direction[0]])
    bow = np.polyfit(s, r, 2)[0] * (0.5 * (s.max() - s.min())) ** 2
    if np.abs(r).max() > POLYGON_TOLERANCE_PX or abs(bow) > STRAIGHT_SAG_PX:
        return None
    return centre, direction


def _turn_deg(incoming: FloatArray, outgoing: FloatArray) -> FloatArray:
    cos = np.sum(incoming * outgoing, axis=1) / (np.linalg.norm(incoming, axis=1) * np.linalg.norm(outgoing, axis=1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _distance_to_polygon(points: FloatArray, V: FloatArray) -> FloatArray:
    """Each point's distance to the nearest side of the closed polygon ``V``."""
    a = V[None, :, :]
    ab = np.roll(V, -1, axis=0)[None, :, :] - a
    ap = points[:, None, :] - a
    u = np.clip(np.sum(ap * ab, axis=2) / np.sum(ab * ab, axis=2), 0.0, 1.0)
    return np.min(np.linalg.norm(ap - u[..., None] * ab, axis=2), axis=1)


def _intersections(points: FloatArray, directions: FloatArray) -> FloatArray | None:
    """Where each line ``i - 1`` meets line ``i`` (a point and a unit direction each), or None if two
    neighbours are nearly parallel."""
    corners = []
    for i in range(len(points)):
        A = np.column_stack([directions[i - 1], -directions[i]])
        if abs(np.linalg.det(A)) < np.sin(np.radians(MIN_TURN_DEG / 2)):
            return None
        s = np.linalg.solve(A, points[i] - points[i - 1])
        corners.append(points[i - 1] + s[0] * directions[i - 1])
    return np.array(corners)


def sides_on_edges(V: ArrayLike, image: NDArray, edge: EdgeSearch, iterations: int = 3) -> FloatArray | None:
    """The polygon ``V`` (clockwise on screen) with each side moved onto the image's edges: a line
    fitted to the edges found along its inner part's normals (those within 1 px of their median
    offset), the corners where neighbouring lines meet. None if a side finds edges at fewer than
    half its normals, or they are not straight (:func:`_straight_line`: a disc's polygon, a print's
    edge taken for the outline), or two sides turn parallel."""
    V = np.asarray(V, dtype=float)
    for _ in range(iterations):
        lines = []
        for a, b in zip(V, np.roll(V, -1, axis=0)):
            side = b - a
            u = side / np.linalg.norm(side)
            outward = np.array([u[1], -u[0]])  # clockwise on screen (y down): the side's right
            at = a + np.linspace(SIDE_MARGIN, 1.0 - SIDE_MARGIN, SIDE_SAMPLES)[:, None] * side
            offsets = search_edges(image, at, np.tile(outward, (SIDE_SAMPLES, 1)), edge).offsets  # NaN: no edge
            if np.count_nonzero(np.isfinite(offsets)) < SIDE_SAMPLES // 2:
                return None
            keep = np.abs(offsets - np.nanmedian(offsets)) <= 1.0
            if np.count_nonzero(keep) < SIDE_SAMPLES // 2:
                return None
            line = _straight_line(at[keep] + offsets[keep, None] * outward, u)
            if line is None:
                return None
            lines.append(line)
        corners = _intersections(np.array([c for c, _ in lines]), np.array([d for _, d in lines]))
        if corners is None:
            return None
        V = corners
    return V


def polygon_contour(V: ArrayLike, n_control: int) -> Contour:
    """The spline of ``n_control`` points on the closed polygon ``V`` (at most ``n_control / 2``
    corners): two control points :data:`CORNER_PX` apart at each corner, the rest spread along the
    sides in proportion to their lengths."""
    V = np.asarray(V, dtype=float)
    sides = np.roll(V, -1, axis=0) - V
    lengths = np.linalg.norm(sides, axis=1)
    spare = n_control - 2 * len(V)
    if spare < 0:
        raise ValueError(f"{len(V)} corners need at least {2 * len(V)} control points, not {n_control}")
    share = spare * lengths / lengths.sum()
    count = np.floor(share).astype(int)
    count[np.argsort(count - share)[: spare - count.sum()]] += 1  # largest remainders
    Q = []
    for i, (corner, side, length) in enumerate(zip(V, sides, lengths)):
        Q.append(corner - 0.5 * CORNER_PX * sides[i - 1] / lengths[i - 1])
        Q.append(corner + 0.5 * CORNER_PX * side / length)
        Q.extend(corner + side * (j + 1) / (count[i] + 1) for j in range(count[i]))
    return Contour(np.array(Q))


def corners_of(outline: ArrayLike, n_control: int) -> FloatArray | None:
    """The corners of ``outline`` (M, 2), clockwise on screen, if it is a polygon's of at most
    ``n_control / 2`` corners (:func:`polygon_of`); else None."""
    return _clockwise(polygon_of(outline, n_control // 2))


def corners_of_curve(contour: Contour) -> FloatArray | None:
    """Where the corners of ``contour``, a smooth spline locked onto an outline, would be: its
    curve's Douglas-Peucker polygon within :data:`SPLINE_ROUNDING_PX` (a spline rounds a corner
    by up to a quarter of its control points' spacing), its non-corners merged away; clockwise on
    screen; None if more than ``N / 2``. For an outline too ragged for :func:`corners_of` (a
    print's greys at its edge); only :func:`sides_on_edges` tells whether the sides are straight."""
    curve = contour.points(16 * contour.n).astype(np.float32).reshape(-1, 1, 2)
    V = _merged(cv2.approxPolyDP(curve, SPLINE_ROUNDING_PX, True).reshape(-1, 2).astype(float))
    return _clockwise(V) if 3 <= len(V) <= contour.n // 2 else None


def _clockwise(V: FloatArray | None) -> FloatArray | None:
    if V is None:
        return None
    return V if signed_area(V) > 0 else V[::-1].copy()
