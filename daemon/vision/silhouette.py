"""Contour initialization without marked points: the silhouette near the image centre (paper 3.1).

:func:`init_contour` thresholds the image (Otsu), takes the blob containing (or nearest to) the
centre, fits ``N`` control points to its outline and lets them lock onto the edges with a few
free-form steps along the normals. Its numbering is arbitrary, so two such contours of one object
are not homologous. :func:`register_template` places a template's own contour on a new view instead:
matched to the silhouette for a first affine guess, then fitted to the image edges in the template's
affine shape space, so that the result is an exact affine image of the template and ``A_T`` between
the two means what it should.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from drivers.edges import EdgeSearch, search_edges
from protocol.contour import Contour, basis_matrix, fit_control_points, signed_area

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

ON_EDGE_PX = 1.0


def find_silhouette(
    image: NDArray,
    *,
    centre: ArrayLike | None = None,
    blur_sigma: float = 1.0,
    min_area: float = 100.0,
    min_contrast: float = 20.0,
) -> FloatArray:
    """Outline (M, 2) in pixels of the object blob containing, or else nearest to, ``centre``.

    ``centre`` defaults to the image centre. The object is the Otsu class that covers less of the
    image border; blobs under ``min_area`` px^2 are noise. Raises ``ValueError`` when the two
    classes differ by less than ``min_contrast`` grey levels (no object) or no blob is left.
    """
    img = np.asarray(image)
    if img.ndim != 2:
        raise ValueError(f"expected a 2-D grey image, got shape {img.shape}")
    h, w = img.shape
    c = np.array([(w - 1) / 2.0, (h - 1) / 2.0]) if centre is None else np.asarray(centre, dtype=float)
    smooth = np.clip(img, 0, 255).astype(np.uint8)
    if blur_sigma > 0:
        smooth = cv2.GaussianBlur(smooth, (0, 0), blur_sigma)
    _, bright = cv2.threshold(smooth, 0, 1, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    bright = bright.astype(bool)
    if bright.all() or not bright.any():
        raise ValueError("no silhouette: the image is uniform")
    contrast = float(smooth[bright].mean()) - float(smooth[~bright].mean())
    if contrast < min_contrast:
        raise ValueError(f"no silhouette: contrast {contrast:.1f} grey levels < {min_contrast}")
    border = np.concatenate([bright[0], bright[-1], bright[:, 0], bright[:, -1]])
    mask = ~bright if border.mean() > 0.5 else bright
    outlines, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    outlines = [o for o in outlines if cv2.contourArea(o) >= min_area]
    if not outlines:
        raise ValueError(f"no silhouette: no blob of at least {min_area} px^2")
    point = (float(c[0]), float(c[1]))
    best = max(outlines, key=lambda o: cv2.pointPolygonTest(o, point, True))
    return best[:, 0, :].astype(float)


def check_outline(contour: Contour, image: NDArray, n_samples: int, edge: EdgeSearch = REFINE_EDGES) -> None:
    """Raise ``ValueError`` saying why, unless ``contour`` can be taught as a template: wholly inside
    the image, a simple closed curve (it does not cross itself), and on the image's edges along most
    of its length (:data:`EDGE_SUPPORT`). A template that fails any of these is not the object's
    outline, and every goal reached with it later would be wrong."""
    img = np.asarray(image)
    h, w = img.shape
    s = contour.sample(n_samples)
    p = s.points
    if np.any(p < BORDER_MARGIN) or np.any(p[:, 0] > w - 1 - BORDER_MARGIN) or np.any(p[:, 1] > h - 1 - BORDER_MARGIN):
        raise ValueError("the outline found reaches the image's border: the object is not wholly in view "
                         "(move the camera back, or teach it where it is wholly in the image)")
    if _crosses_itself(p):
        raise ValueError("the outline found crosses itself: it is no object's silhouette")
    e = search_edges(img, p, s.normals, edge)
    on_edge = float(np.mean(e.found & (np.abs(np.nan_to_num(e.offsets, nan=np.inf)) <= ON_EDGE_PX)))
    if on_edge < EDGE_SUPPORT:
        raise ValueError(f"only {100 * on_edge:.0f} % of the outline found lies on an edge (at least "
                         f"{100 * EDGE_SUPPORT:.0f} % needed): it is not the object's outline; give the object "
                         "a background it stands out from")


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
    iterations: int = 5,
    edge: EdgeSearch = REFINE_EDGES,
) -> Contour:
    """A contour of ``n_control`` points on the silhouette near ``centre``, clockwise on screen.

    The numbering starts wherever the outline did: see :func:`register_template` for a homologous one.
    """
    outline = find_silhouette(image, centre=centre)
    contour = fit_control_points(outline, n_control)
    if contour.orientation() < 0:
        contour = contour.reversed()
    return lock_on(contour, image, iterations=iterations, edge=edge)


def fit_template(
    space: ShapeSpace,
    X: ArrayLike,
    image: NDArray,
    *,
    iterations: int = 20,
    edge: EdgeSearch = REGISTER_EDGES,
    gate: float = 3.0,
    tolerance: float = 1e-3,
) -> tuple[FloatArray, float]:
    """Gauss-Newton fit of the shape state ``X`` (``space.dim``,) to the image edges along the template's normals.

    Weighted least squares over the shape space (rows of :meth:`ShapeSpace.rows` at the current state);
    an offset more than 3 robust standard deviations (1.4826 MAD, at least ``gate / 3`` px) from the
    median is dropped. Stops when no control point moves more than ``tolerance`` px. Returns the state and its cost:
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
        spread = max(1.4826 * float(np.median(np.abs(nu - np.median(nu)))), gate / 3.0)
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


def register_template(
    template: Contour,
    image: NDArray,
    *,
    centre: ArrayLike | None = None,
    n_candidates: int = 8,
    n_samples: int | None = None,
    edge: EdgeSearch = REGISTER_EDGES,
    tie_tolerance: float = 0.1,
    projective: bool = False,
) -> Contour:
    """The template's contour placed on the object in ``image``: an affine image of ``template``.

    The silhouette near ``centre`` gives a contour with the template's ``N``. Its ``n_candidates``
    best numberings (:func:`~daemon.vision.correspondence.ranked_matches`) each give a first affine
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
    silhouette = init_contour(image, template.n, centre=centre)
    area = abs(signed_area(silhouette.points(8 * template.n)))
    candidates = ranked_matches(template, silhouette)[:n_candidates]
    if not candidates:
        raise ValueError("the silhouette is no orientation-preserving affine image of the template")
    space = ShapeSpace(template, 8 * template.n if n_samples is None else n_samples)
    perspective = ProjectiveShapeSpace(template, space.n_samples) if projective else None
    final = space if perspective is None else perspective
    fits = []
    for match in candidates:
        X, cost = fit_template(space, state_of(match.fit.A, match.fit.dst_centroid - space.centroid), image, edge=edge)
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
