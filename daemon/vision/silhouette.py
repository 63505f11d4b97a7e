"""Contour initialization without marked points: the silhouette near the image centre (paper 3.1).

:func:`init_contour` thresholds the image (Otsu), takes the blob containing (or nearest to) the
centre, fits ``N`` control points to its outline and lets them lock onto the edges with a few
free-form steps along the normals; an outline that is a polygon's keeps its corners instead, its
sides fitted to the edges (:mod:`daemon.vision.corners`). Its numbering is arbitrary, so two such contours of one object
are not homologous. :func:`register_template` places a template's own contour on a new view instead:
matched to the silhouette for a first affine guess, then fitted to the image edges in the template's
affine shape space, so that the result is an exact affine image of the template and ``A_T`` between
the two means what it should.
"""

from __future__ import annotations

from collections.abc import Iterator

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from drivers.edges import EdgeSearch, bilinear, search_edges
from protocol.contour import Contour, basis_matrix, fit_control_points, signed_area

from .appearance import FIND_SCALES, Appearance
from .corners import corners_of, corners_of_curve, polygon_contour, sides_on_edges
from .correspondence import ranked_matches, rotation_angle
from .tracker import ProjectiveShapeSpace, ShapeSpace, affine_of, information, state_of

FloatArray = NDArray[np.float64]

REFINE_EDGES = EdgeSearch(search_range=4)
"""Edge search while locking a fitted outline on: Otsu's outline is within a pixel of the edge."""

REGISTER_EDGES = EdgeSearch(search_range=8)
"""Edge search while fitting a template: its first guess may be a few pixels off."""

AREA_RATIO = 2.0
"""A template fit whose area is more than this factor from its silhouette's is not on the object."""

BORDER_MARGIN = 2.0
"""Pixels an outline must keep from the image's border: one that reaches it is cut by the frame."""

EDGE_SUPPORT = 0.8
"""Share of an outline's samples that must sit on an edge (within :data:`ON_EDGE_PX`) to be taught."""

BACKGROUND_OUTSIDE = 0.8
"""Share of an outline's samples just outside which the background's greys must be seen: an outline
of part of a printed cover has more of the cover outside it."""

OUTSIDE_PX = (3.0, 4.0, 5.0)
"""How far outside the outline the background's greys are looked for, past the edge's blur: a
sample has them outside if any of these has them. A camera that blurs by 1 px leaves a dark print's
halo 3 px out on a third of the L's true outline, none 5 px out."""

ON_EDGE_PX = 1.0


Box = tuple[float, float, float, float]
"""``(x0, y0, x1, y1)`` in pixels: a box a person drew around the object."""

BOX_SLACK = 0.2
"""A box is taken this fraction of its size larger on every side: a person's box is off by up to
15 percent of the object's size, so the object may reach beyond it."""

RING_PX = 8
"""Width of the band of background the background's appearance is learnt from: the image's border,
or the band around a box."""

BACKGROUND_PERCENTILES = (1.0, 99.0)
"""Greys of the background band outside this range (with a margin) are the object's."""

MAX_BACKGROUND_SPREAD = 80.0
"""Grey levels the background band may span for its greys to tell the object: on a table with a
photograph's contrast, only the print's extremes differ from it, and the blob they make is part of
the cover, not the object."""

BOX_FIT = 0.3
"""An outline taught in a box must span it to within this fraction of its size on every side (a
person's box is off by up to 15 percent): a blob of the print, or of the table, does not."""


def find_silhouette(
    image: NDArray,
    *,
    centre: ArrayLike | None = None,
    box: Box | None = None,
    blur_sigma: float = 1.0,
    min_area: float = 100.0,
    min_contrast: float = 20.0,
) -> FloatArray:
    """Outline (M, 2) in pixels of the object blob containing, or else nearest to, ``centre``.

    ``centre`` defaults to the box's centre, or the image's. The object is the Otsu class that
    covers less of the image border; blobs under ``min_area`` px^2 are noise. With ``box``, only
    the box (and :data:`BOX_SLACK` around it) is looked at. Raises ``ValueError`` when the two
    classes differ by less than ``min_contrast`` grey levels (no object) or no blob is left.
    """
    return silhouettes(image, centre=centre, box=box, blur_sigma=blur_sigma, min_area=min_area,
                       min_contrast=min_contrast, background_model=False)[0]


def silhouettes(
    image: NDArray,
    *,
    centre: ArrayLike | None = None,
    box: Box | None = None,
    blur_sigma: float = 1.0,
    min_area: float = 100.0,
    min_contrast: float = 20.0,
    background_model: bool = True,
) -> list[FloatArray]:
    """The object's outline near ``centre`` as each segmentation sees it, best first: Otsu's classes
    (a uniform object on a uniform table), then, with ``background_model``, every pixel whose grey
    the background band (the image's border, or the band around ``box``) does not have (a printed
    cover, dark and light, on a table of one grey). Raises ``ValueError`` saying why if none finds
    a blob."""
    img = np.asarray(image)
    if img.ndim != 2:
        raise ValueError(f"expected a 2-D grey image, got shape {img.shape}")
    h, w = img.shape
    region = np.ones((h, w), dtype=bool) if box is None else _box_region((h, w), box, BOX_SLACK)
    if centre is not None:
        c = np.asarray(centre, dtype=float)
    elif box is not None:
        c = np.array([(box[0] + box[2]) / 2.0, (box[1] + box[3]) / 2.0])
    else:
        c = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    smooth = np.clip(img, 0, 255).astype(np.uint8)
    if blur_sigma > 0:
        smooth = cv2.GaussianBlur(smooth, (0, 0), blur_sigma)
    masks, reasons = [], []
    try:
        masks.append(_otsu_object(smooth, region, min_contrast))
    except ValueError as err:
        reasons.append(str(err))
    if background_model:
        try:
            masks.append(_unlike_background(smooth, region, box))
        except ValueError as err:
            reasons.append(str(err))
    outlines = []
    for mask in masks:
        blob = _blob_near(mask & region, c, min_area)
        if blob is not None:
            outlines.append(blob)
    if not outlines:
        raise ValueError(reasons[0] if reasons else f"no silhouette: no blob of at least {min_area} px^2")
    return outlines


def _box_region(shape: tuple[int, int], box: Box, slack: float) -> NDArray[np.bool_]:
    x0, y0, x1, y1 = box
    if not (np.all(np.isfinite(box)) and x1 > x0 and y1 > y0):
        raise ValueError(f"a box must be X0,Y0,X1,Y1 with X1 > X0 and Y1 > Y0, got {box}")
    dx, dy = slack * (x1 - x0), slack * (y1 - y0)
    h, w = shape
    region = np.zeros(shape, dtype=bool)
    r0, r1 = int(max(0, np.floor(y0 - dy))), int(min(h, np.ceil(y1 + dy) + 1))
    c0, c1 = int(max(0, np.floor(x0 - dx))), int(min(w, np.ceil(x1 + dx) + 1))
    if r1 <= r0 or c1 <= c0:
        raise ValueError(f"the box {box} is outside the {w} x {h} image")
    region[r0:r1, c0:c1] = True
    return region


def _otsu_object(smooth: NDArray[np.uint8], region: NDArray[np.bool_], min_contrast: float) -> NDArray[np.bool_]:
    """The Otsu class (of the region's greys) that covers less of the region's border."""
    values = smooth[region]
    threshold, _ = cv2.threshold(values.reshape(1, -1), 0, 1, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    bright = smooth > threshold
    inside = bright[region]
    if inside.all() or not inside.any():
        raise ValueError("no silhouette: the image is uniform")
    contrast = float(values[inside].mean()) - float(values[~inside].mean())
    if contrast < min_contrast:
        raise ValueError(f"no silhouette: contrast {contrast:.1f} grey levels < {min_contrast}")
    rows, cols = np.nonzero(region)
    r0, r1, c0, c1 = rows.min(), rows.max(), cols.min(), cols.max()
    border = np.concatenate([bright[r0, c0:c1 + 1], bright[r1, c0:c1 + 1], bright[r0:r1 + 1, c0],
                             bright[r0:r1 + 1, c1]])
    return ~bright if border.mean() > 0.5 else bright


def background_greys(smooth: NDArray[np.uint8], box: Box | None) -> tuple[NDArray[np.float32], float, float]:
    """The image with the background's slow shading taken out, and the range of greys the
    background has there (with a margin): in the band along the image's border, or around ``box``.

    The shading is a quadratic surface fitted to the band's greys (by least squares, twice, the
    second time without the band's pixels furthest from the first fit): a lens's vignetting or a
    lamp's falloff darkens a plain table by tens of grey levels towards the corners, as much as a
    print's grey differs from it."""
    h, w = smooth.shape
    border = np.zeros((h, w), dtype=bool)
    border[:RING_PX], border[-RING_PX:], border[:, :RING_PX], border[:, -RING_PX:] = True, True, True, True
    band = border
    if box is not None:
        region = _box_region((h, w), box, BOX_SLACK)
        grown = cv2.dilate(region.astype(np.uint8), np.ones((2 * RING_PX + 1, 2 * RING_PX + 1), np.uint8)) > 0
        around = grown & ~region
        if np.count_nonzero(around) >= 4 * RING_PX * RING_PX:  # else the box fills the image: its border then
            band = around
    flat = _without_shading(smooth, band)
    low, high = np.percentile(flat[band], BACKGROUND_PERCENTILES)
    margin = 0.1 * (high - low) + 3.0
    return flat, float(low - margin), float(high + margin)


def _without_shading(smooth: NDArray[np.uint8], band: NDArray[np.bool_]) -> NDArray[np.float32]:
    """``smooth`` minus the quadratic surface fitted to its greys in ``band`` (their mean added back)."""
    h, w = smooth.shape
    v, u = np.mgrid[0:h, 0:w]
    x, y = (u - w / 2.0) / w, (v - h / 2.0) / h
    terms = np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], axis=-1)
    A, b = terms[band], smooth[band].astype(np.float64)
    keep = np.ones(len(b), dtype=bool)
    for _ in range(2):
        coefficients = np.linalg.lstsq(A[keep], b[keep], rcond=None)[0]
        residual = np.abs(b - A @ coefficients)
        keep = residual <= np.percentile(residual, 90)
    return (smooth - terms @ coefficients + b.mean()).astype(np.float32)


def _unlike_background(smooth: NDArray[np.uint8], region: NDArray[np.bool_], box: Box | None) -> NDArray[np.bool_]:
    """Pixels whose grey the background band does not have (its shading taken out), closed over the
    print's small gaps."""
    flat, low, high = background_greys(smooth, box)
    if high - low > MAX_BACKGROUND_SPREAD:
        raise ValueError(f"no silhouette: the background spans {high - low:.0f} grey levels (more than "
                         f"{MAX_BACKGROUND_SPREAD:.0f}), too textured to tell the object by its greys")
    unlike = (flat < low) | (flat > high)
    if not unlike[region].any():
        raise ValueError(f"no silhouette: nothing in view differs from the background's greys ({low:.0f} to "
                         f"{high:.0f})")
    closed = cv2.morphologyEx(unlike.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    return closed.astype(bool)


def _blob_near(mask: NDArray[np.bool_], centre: FloatArray, min_area: float) -> FloatArray | None:
    """The outline of ``mask``'s blob containing, or else nearest to, ``centre`` (holes filled)."""
    outlines, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    outlines = [o for o in outlines if cv2.contourArea(o) >= min_area]
    if not outlines:
        return None
    point = (float(centre[0]), float(centre[1]))
    best = max(outlines, key=lambda o: cv2.pointPolygonTest(o, point, True))
    return best[:, 0, :].astype(float)


def outline_support(contour: Contour, image: NDArray, n_samples: int, edge: EdgeSearch = REFINE_EDGES) -> float:
    """Share of the outline's samples that sit on an edge (within :data:`ON_EDGE_PX`)."""
    s = contour.sample(n_samples)
    e = search_edges(np.asarray(image), s.points, s.normals, edge)
    return float(np.mean(e.found & (np.abs(np.nan_to_num(e.offsets, nan=np.inf)) <= ON_EDGE_PX)))


def background_outside(contour: Contour, image: NDArray, n_samples: int, box: Box | None = None) -> float:
    """Share of the outline's samples outside which (:data:`OUTSIDE_PX`) a grey the background has
    is seen (:func:`background_greys`, its shading taken out)."""
    smooth = cv2.GaussianBlur(np.clip(np.asarray(image), 0, 255).astype(np.uint8), (0, 0), 1.0)
    flat, low, high = background_greys(smooth, box)
    s = contour.sample(n_samples)
    greys = np.stack([bilinear(flat, s.points + d * s.normals) for d in OUTSIDE_PX])
    return float(np.mean(np.any((greys >= low) & (greys <= high), axis=0)))


def check_outline(contour: Contour, image: NDArray, n_samples: int, edge: EdgeSearch = REFINE_EDGES,
                  box: Box | None = None) -> None:
    """Raise ``ValueError`` saying why, unless ``contour`` can be taught as a template: wholly inside
    the image, spanning ``box`` if one was drawn (:data:`BOX_FIT`), a simple closed curve (it does
    not cross itself), with the background's greys just outside it (:data:`BACKGROUND_OUTSIDE`),
    and on the image's edges along most of its length (:data:`EDGE_SUPPORT`). A template that fails
    any of these is not the object's outline, and every goal reached with it later would be wrong."""
    img = np.asarray(image)
    h, w = img.shape
    p = contour.sample(n_samples).points
    if np.any(p < BORDER_MARGIN) or np.any(p[:, 0] > w - 1 - BORDER_MARGIN) or np.any(p[:, 1] > h - 1 - BORDER_MARGIN):
        raise ValueError("the outline found reaches the image's border: the object is not wholly in view "
                         "(move the camera back, or teach it where it is wholly in the image)")
    if box is not None:
        x0, y0, x1, y1 = box
        size = np.array([x1 - x0, y1 - y0, x1 - x0, y1 - y0])
        off = np.abs(np.concatenate([p.min(axis=0), p.max(axis=0)]) - np.asarray(box)) / size
        if np.any(off > BOX_FIT):
            raise ValueError(f"the outline found does not fill the box {_box_text(box)} (a side {100 * off.max():.0f} "
                             f"% of its size away): it is not the object; draw the box around the whole object")
    if _crosses_itself(p):
        raise ValueError("the outline found crosses itself: it is no object's silhouette")
    outside = background_outside(contour, img, n_samples, box)
    if outside < BACKGROUND_OUTSIDE:
        raise ValueError(f"only {100 * outside:.0f} % of the outline found has the background's greys just outside "
                         f"it (at least {100 * BACKGROUND_OUTSIDE:.0f} % needed): it is part of the object, or "
                         "runs into another; draw a box around the object (--box)")
    on_edge = outline_support(contour, img, n_samples, edge)
    if on_edge < EDGE_SUPPORT:
        raise ValueError(f"only {100 * on_edge:.0f} % of the outline found lies on an edge (at least "
                         f"{100 * EDGE_SUPPORT:.0f} % needed): it is not the object's outline; give the object "
                         "a background it stands out from")


def _box_text(box: Box) -> str:
    return ",".join(f"{v:.0f}" for v in box)


HALF_TURN_TOLERANCE = 0.25
"""An outline whose half turn lies within this fraction of its rms radius of itself looks the same
turned. Measured on taught templates: a rectangle (the book, the panel) seen in perspective lies
within 3 to 22 percent of itself turned (slants 10 to 45 degrees), the L 55 to 63 percent off."""


def half_turn_symmetric(contour: Contour, n_samples: int = 400) -> bool:
    """Whether the outline maps onto itself when turned by half a turn about its centroid (a book,
    a rectangle, an ellipse): then a view and its half turn give the same contour, and a goal taught
    from it cannot be told from the goal turned by 180 degrees about the camera's axis."""
    p = contour.points(n_samples)
    c = contour.centroid()
    radius = float(np.sqrt(np.mean(np.sum((p - c) ** 2, axis=1))))
    turned = 2.0 * c - p
    gaps = np.min(np.linalg.norm(turned[:, None, :] - p[None, :, :], axis=2), axis=1)
    return float(np.max(gaps)) <= HALF_TURN_TOLERANCE * radius


def _crosses_itself(points: FloatArray) -> bool:
    """Whether the closed polyline through ``points`` (M, 2) has two non-adjacent sides that cross."""
    a = points
    b = np.roll(points, -1, axis=0)
    m = len(a)

    def side(p: FloatArray, q: FloatArray, r: FloatArray) -> FloatArray:
        return np.sign((q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0]))

    for i in range(m):
        j = np.arange(i + 2, m if i > 0 else m - 1)  # not the side itself, nor its neighbours
        if j.size == 0:
            continue
        d1 = side(a[i], b[i], a[j]) * side(a[i], b[i], b[j])
        d2 = side(a[j], b[j], a[i]) * side(a[j], b[j], b[i])
        if np.any((d1 < 0) & (d2 < 0)):
            return True
    return False


def lock_on(
    contour: Contour,
    image: NDArray,
    *,
    iterations: int = 5,
    edge: EdgeSearch = REFINE_EDGES,
    n_samples: int | None = None,
    ridge: float = 1e-3,
) -> Contour:
    """Move each control point freely so the curve sits on the image edges along its normals.

    Each iteration solves ``min sum_k c_k (n_k . U_k dQ - nu_k)^2 + ridge K |dQ|^2`` for the control
    point steps ``dQ``: ``nu_k`` are the edge offsets at ``K`` samples (default ``8 N``), ``c_k``
    their confidences. The ridge keeps control points still where edges say nothing (sliding along
    a straight edge).
    """
    K = 8 * contour.n if n_samples is None else n_samples
    U = basis_matrix(contour.n, K)
    for _ in range(iterations):
        s = contour.sample(K)
        e = search_edges(image, s.points, s.normals, edge)
        use = e.found & np.isfinite(e.offsets)
        if not np.any(use):
            break
        J = np.hstack([s.normals[:, :1] * U, s.normals[:, 1:] * U])[use]  # (k, 2N): x block, y block
        Jw = J * e.confidence[use, None]
        G = Jw.T @ J + ridge * K * np.eye(2 * contour.n)
        step = np.linalg.solve(G, Jw.T @ e.offsets[use])
        contour = Contour(contour.control_points + step.reshape(2, contour.n).T)
    return contour


def init_contour(
    image: NDArray,
    n_control: int = 16,
    *,
    centre: ArrayLike | None = None,
    box: Box | None = None,
    iterations: int = 5,
    edge: EdgeSearch = REFINE_EDGES,
) -> Contour:
    """A contour of ``n_control`` points on the silhouette near ``centre``, clockwise on screen.

    The numbering starts wherever the outline did: see :func:`register_template` for a homologous one.
    """
    return next(init_contours(image, n_control, centre=centre, box=box, iterations=iterations, edge=edge,
                              background_model=False))


def init_contours(
    image: NDArray,
    n_control: int = 16,
    *,
    centre: ArrayLike | None = None,
    box: Box | None = None,
    iterations: int = 5,
    edge: EdgeSearch = REFINE_EDGES,
    background_model: bool = True,
) -> Iterator[Contour]:
    """:func:`init_contour` on each outline :func:`silhouettes` finds, best first, one at a time: a
    caller that takes the first that works locks no other on. ``ValueError`` (at the first) if
    there is none."""
    for outline in silhouettes(image, centre=centre, box=box, background_model=background_model):
        smooth, polygon = outline_on_edges(outline, image, n_control, iterations=iterations, edge=edge)
        yield smooth if polygon is None else polygon_contour(polygon, n_control)


def outline_on_edges(outline: ArrayLike, image: NDArray, n_control: int, *, iterations: int = 5,
                     edge: EdgeSearch = REFINE_EDGES) -> tuple[Contour, FloatArray | None]:
    """A silhouette's ``outline`` (M, 2) on the image's edges: the smooth spline of ``n_control``
    points locked on (:func:`lock_on`), clockwise on screen, and, if the object is a polygon of at
    most ``n_control / 2`` corners, its corners with the sides on the edges
    (:mod:`daemon.vision.corners`: found on the outline, or on the smooth spline where the outline
    is too ragged), else None."""
    contour = fit_control_points(outline, n_control)
    if contour.orientation() < 0:
        contour = contour.reversed()
    smooth = lock_on(contour, image, iterations=iterations, edge=edge)
    corners = corners_of(outline, n_control)
    if corners is None:
        corners = corners_of_curve(smooth)
    return smooth, None if corners is None else sides_on_edges(corners, image, edge)


def fit_template(
    space: ShapeSpace,
    X: ArrayLike,
    image: NDArray,
    *,
    iterations: int = 20,
    edge: EdgeSearch = REGISTER_EDGES,
    gate: float = 3.0,
    min_spread: float | None = None,
    tolerance: float = 1e-3,
) -> tuple[FloatArray, float]:
    """Gauss-Newton fit of the shape state ``X`` (``space.dim``,) to the image edges along the template's normals.

    Weighted least squares over the shape space (rows of :meth:`ShapeSpace.rows` at the current state);
    an offset more than 3 robust standard deviations (1.4826 MAD, at least ``min_spread`` px,
    ``gate / 3`` unless given) from the median is dropped. Stops when no control point moves more than ``tolerance`` px. Returns the state and its cost:
    the mean over all samples of the squared edge offset truncated at ``gate`` px (a sample with no
    edge costs ``gate^2``), in px^2, so that fits of different starts compare.
    """
    x = np.asarray(X, dtype=float).copy()
    for _ in range(iterations):
        s = space.contour(x).sample(space.n_samples)
        e = search_edges(image, s.points, s.normals, edge)
        use = e.found & np.isfinite(e.offsets)
        if np.count_nonzero(use) < 6:
            break
        nu = e.offsets[use]
        spread = max(1.4826 * float(np.median(np.abs(nu - np.median(nu)))),
                     gate / 3.0 if min_spread is None else min_spread)
        keep = np.abs(nu - np.median(nu)) <= 3.0 * spread
        S, z = information(space.rows(s.normals, x)[use][keep], nu[keep], e.confidence[use][keep])
        before = space.control_points(x)
        x += np.linalg.lstsq(S, z, rcond=None)[0]
        if np.max(np.linalg.norm(space.control_points(x) - before, axis=1)) < tolerance:
            break
    s = space.contour(x).sample(space.n_samples)
    e = search_edges(image, s.points, s.normals, edge)
    cost = float(np.mean(np.minimum(np.where(e.found & np.isfinite(e.offsets), e.offsets, np.inf) ** 2, gate**2)))
    return x, cost


PRINT_FIT_SPREAD_PX = 0.5
"""The least robust spread (px) of :func:`teach_fit`'s second fit, on a print: its gate is 1.5 px."""


def teach_fit(space: ShapeSpace, image: NDArray, edge: EdgeSearch,
              by_print: bool = True) -> tuple[Contour, Appearance | None]:
    """The teach step's contour: ``space``'s own fitted to the edges in ``image``, and the
    appearance inside it (None for a uniform cover).

    The template is what the tracker measures at the goal, so it is fitted as the tracker will
    measure. Where the tracker's edges are the gradient's (a uniform cover, or not ``by_print``:
    edges searched on board, or ``[vision] edges = "gradient"``), all of them weighed, the template
    must be their fixed point: :func:`fit_template`'s gate as it is. On a print whose alignment
    places every sample from the template itself, the template is best the true outline: a second
    fit drops the edges more than 1.5 px from the others (:data:`PRINT_FIT_SPREAD_PX`), the print's
    own near the outline (7 to 9 of 80 normals take one more than 2 px off on the tracking
    benchmark's cover), which the first fit's 3 px keeps. The print is learnt once, inside the
    contour taught (half a second with a print; a uniform cover is told in its first detection).
    """
    X, _ = fit_template(space, np.zeros(space.dim), image, edge=edge)
    if not by_print:
        return space.contour(X), Appearance.learn(image, space.contour(X))
    X_print, _ = fit_template(space, X, image, edge=edge, min_spread=PRINT_FIT_SPREAD_PX)
    appearance = Appearance.learn(image, space.contour(X_print))
    return (space.contour(X), None) if appearance is None else (space.contour(X_print), appearance)


def register_template(
    template: Contour,
    image: NDArray,
    *,
    centre: ArrayLike | None = None,
    box: Box | None = None,
    appearance: Appearance | None = None,
    n_candidates: int = 8,
    n_samples: int | None = None,
    edge: EdgeSearch = REGISTER_EDGES,
    tie_tolerance: float = 0.1,
    projective: bool = False,
) -> Contour:
    """The template's contour placed on the object in ``image``: an affine image of ``template``
    (or a projective one, with ``projective``).

    With the taught ``appearance``, the object is first looked for by its print
    (:meth:`~daemon.vision.appearance.Appearance.locate`, within ``box`` if given): the template
    mapped through the homography found is the result, refined on the edges unless the print
    itself was aligned with the view (that is closer than the edges on a textured table). Otherwise, or if the
    print is not found, each silhouette near ``centre`` (or in ``box``; :func:`silhouettes`) in
    turn gives a contour with the template's ``N``; for a template with a print, that contour must
    pass :func:`check_outline` too (on a textured table the silhouette is not the object's, and a
    contour on it would be calibrated and servoed into a runaway). Its ``n_candidates`` best numberings (:func:`~daemon.vision.correspondence.ranked_matches`) each give a first affine
    guess, refined by a fit to the edges in the template's shape space (:func:`fit_template`, ``K``
    samples, default ``8 N``): a lumpy, nearly symmetric shape can match its silhouette's control
    points best at a wrong shift, but not its edges. The lowest cost wins; fits within
    ``tie_tolerance`` px^2 of it are ties (a symmetric shape), settled by the smallest rotation. The
    control points of the result correspond one-to-one with the template's.

    With ``projective`` each affine fit is refined further in :class:`ProjectiveShapeSpace`, and the
    costs compare there: the contour a projective tracker starts from then carries the view's
    perspective, and a view whose perspective differs much from the template's (across the normal
    from it) is not left to affine fits alone. Those leave several pixels there (on the L, from
    slant 35 at tilt 180 to slant 25 at tilt 0, costs of 3.4 px^2 and more), and one that had
    collapsed onto a single straight edge (an area of 0.8 % of the template's) then cost less (1.7)
    and won; projectively the right numbering costs 0.14 and the collapsed one folds. Affine fits
    collapse too (on the L seen from 0.68 m at slant 49: an area of 0.6 px^2 at a cost of 0.002, where
    the right one cost 0.65), and a collapsed contour costs almost nothing, since all its samples
    lie on one edge: a fit whose area is more than ``AREA_RATIO`` times off the silhouette's (the
    same object in the same image) is dropped.
    """
    space = ShapeSpace(template, 8 * template.n if n_samples is None else n_samples)
    perspective = ProjectiveShapeSpace(template, space.n_samples) if projective else None
    final = space if perspective is None else perspective
    if appearance is not None:
        located = appearance.locate(image, None if box is None else _grown(box, BOX_SLACK), FIND_SCALES)
        if located is not None and located.correlation is not None:  # aligned: closer than any edge fit
            return final.contour(final.state_of_contour(located.contour(template), np.inf))
        if located is not None:
            return _refined(final, located.contour(template), image, edge)
    reasons = []
    for silhouette in init_contours(image, template.n, centre=centre, box=box):
        try:
            found = _register_on(silhouette, template, image, space, perspective, n_candidates, edge, tie_tolerance)
            if appearance is not None:  # a printed object whose print is not in view: a textured scene, maybe
                check_outline(found, image, space.n_samples, box=box)
            return found
        except ValueError as err:
            reasons.append(str(err))
    if appearance is not None:
        raise ValueError(f"the template's print is not found in the view, and {reasons[0]}")
    raise ValueError(reasons[0])


APPEARANCE_AGREEMENT_PX = 2.0
"""An edge fit that moves the contour found by its print further than this (rms over the control
points) has been pulled onto other edges (the table's, the print's own): the print's contour stands."""


def _refined(space: ShapeSpace, target: Contour, image: NDArray, edge: EdgeSearch) -> Contour:
    """``target`` (the template's control points mapped by a homography) in ``space``, refined on the
    image's edges unless that moves it away from what the print said."""
    X0 = space.state_of_contour(target, np.inf)
    start = space.contour(X0)
    try:
        X, _ = fit_template(space, X0, image, edge=edge)
        fitted = space.contour(X)
    except ValueError:  # folded over its horizon
        return start
    moved = float(np.sqrt(np.mean(np.sum((fitted.control_points - target.control_points) ** 2, axis=1))))
    before = float(np.sqrt(np.mean(np.sum((start.control_points - target.control_points) ** 2, axis=1))))
    return fitted if moved <= before + APPEARANCE_AGREEMENT_PX else start


def _grown(box: Box, slack: float) -> Box:
    x0, y0, x1, y1 = box
    dx, dy = slack * (x1 - x0), slack * (y1 - y0)
    return (x0 - dx, y0 - dy, x1 + dx, y1 + dy)


def _spread_evenly(contour: Contour) -> Contour:
    """The same curve fitted by a spline of as many control points spread evenly along it."""
    return fit_control_points(contour.points(8 * contour.n), contour.n)


def _register_on(silhouette: Contour, template: Contour, image: NDArray, space: ShapeSpace,
                 perspective: ProjectiveShapeSpace | None, n_candidates: int, edge: EdgeSearch,
                 tie_tolerance: float) -> Contour:
    """:func:`register_template` from one silhouette's contour (see there)."""
    area = abs(signed_area(silhouette.points(8 * template.n)))
    # Matched as splines spread evenly along their curves: a polygon's control points bunch at its
    # corners, in numbers per side that differ from view to view.
    evenly_template, evenly_silhouette = _spread_evenly(template), _spread_evenly(silhouette)
    candidates = ranked_matches(evenly_template, evenly_silhouette)[:n_candidates]
    if not candidates:
        raise ValueError("the silhouette is no orientation-preserving affine image of the template")
    final = space if perspective is None else perspective
    fits = []
    for match in candidates:
        A = match.fit.A  # maps the evenly spread template about its centroid; the state is about the template's
        t = match.fit.dst_centroid - space.centroid + A @ (space.centroid - evenly_template.centroid())
        X, cost = fit_template(space, state_of(A, t), image, edge=edge)
        if perspective is not None:
            try:
                X, cost = fit_template(perspective, np.concatenate([X, np.zeros(perspective.dim - space.dim)]), image,
                                       edge=edge)
            except ValueError:  # folded over its horizon: no view of a plane
                continue
        fitted = abs(signed_area(final.contour(X).points(space.n_samples)))
        if np.linalg.det(affine_of(X[: space.dim])[0]) > 0 and area / AREA_RATIO <= fitted <= area * AREA_RATIO:
            fits.append((cost, X))
    if not fits:
        raise ValueError("no fit of the template to the image keeps its orientation and covers its silhouette")
    best = min(cost for cost, _ in fits)
    ties = [X for cost, X in fits if cost <= best + tie_tolerance]
    X = min(ties, key=lambda X: abs(rotation_angle(affine_of(X[: space.dim])[0])))
    return final.contour(X)
