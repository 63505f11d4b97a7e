"""Affine active-contour tracker: a Kalman filter in the 6-D affine shape space (Blake et al., ref. [2]).

The contour is a template's affine image. Its shape state is

    X = (tx, ty, a11 - 1, a12, a21, a22 - 1),   Q = c0 + t + A (Q0 - c0),

with ``Q0`` the template control points (N, 2) and ``c0`` their centroid, so ``X = 0`` is the template
itself. Samples are ``r_k = U_k Q`` (:func:`protocol.contour.basis_matrix`), linear in ``X``:

    dr_k/dX = [[1, 0, gx, gy, 0, 0], [0, 1, 0, 0, gx, gy]],   g_k = U_k (Q0 - c0),

so the edge offset ``nu_k`` found along the predicted normal ``n_k`` measures ``h_k (X - X_pred)`` with
``h_k = n_k^T dr_k/dX`` (only the normal component: the aperture problem). The filter state is
``[X, dX/dt]`` (12-D) with constant-velocity dynamics: velocity decays at ``damping`` (1/s) and is
driven by random accelerations. The measurement update is in information form: the ``K`` edge
offsets collapse into a 6x6 information matrix and a 6-vector, ``O(K 36)``, and one 6x6 solve
follows, whatever ``K``. Control points enter only through ``g_k``, built once per template.

With ``TrackerConfig(projective=True)`` the shape space is 8-D (:class:`ProjectiveShapeSpace`): two
perspective terms join the affine six, the rows are taken at the current state, and the filter is an
extended Kalman filter. The paper's affine camera holds for objects small against their distance;
a book at half a metre is not, and its perspective is then both a bias of the affine fit and the
only first-order signal of orientation near a fronto-parallel view.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drivers.edges import Edges, EdgeSearch, search_edges
from protocol.contour import Contour, Samples, basis_matrix

from .affine import fit_affine

FloatArray = NDArray[np.float64]

N_SHAPE = 6
N_PROJECTIVE = 8


def state_of(A: ArrayLike, t: ArrayLike) -> FloatArray:
    """Shape state ``X`` (6,) of linear part ``A`` (2x2) and translation ``t`` (px) about the template centroid."""
    M = np.asarray(A, dtype=float)
    tt = np.asarray(t, dtype=float)
    return np.array([tt[0], tt[1], M[0, 0] - 1.0, M[0, 1], M[1, 0], M[1, 1] - 1.0])


def affine_of(X: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """``(A, t)`` of a shape state ``X``: the inverse of :func:`state_of`."""
    x = np.asarray(X, dtype=float)
    return np.array([[1.0 + x[2], x[3]], [x[4], 1.0 + x[5]]]), x[:2].copy()


class ShapeSpace:
    """The affine shape space over a template contour, sampled at ``n_samples`` points.

    Holds ``g_k`` (K, 2), the template samples about the template centroid, from which the
    measurement rows and sample points of any state follow without touching the control points.
    """

    def __init__(self, template: Contour, n_samples: int) -> None:
        self.template = template
        self.n_samples = n_samples
        self.centroid: FloatArray = template.centroid()
        self.offsets: FloatArray = template.control_points - self.centroid  # Q0 - c0, (N, 2)
        self.g: FloatArray = basis_matrix(template.n, n_samples) @ self.offsets  # (K, 2)
        self.rms_radius = float(np.sqrt(np.mean(np.sum(self.g**2, axis=1))))
        if self.rms_radius <= 0:
            raise ValueError("degenerate template: all samples at the centroid")

    def control_points(self, X: ArrayLike) -> FloatArray:
        """Control points ``c0 + t + A (Q0 - c0)`` (N, 2) of state ``X``."""
        A, t = affine_of(X)
        return self.centroid + t + self.offsets @ A.T

    def contour(self, X: ArrayLike) -> Contour:
        return Contour(self.control_points(X))

    def homography(self, X: ArrayLike) -> FloatArray:
        """The plane map (3x3, homogeneous) that takes the template's control points to those of
        state ``X``: here the affine ``x -> c0 + t + A (x - c0)``."""
        A, t = affine_of(X)
        moved = self.centroid + t
        return np.vstack([np.column_stack([A, moved - A @ self.centroid]), [0.0, 0.0, 1.0]])

    dim = N_SHAPE
    """Length of the shape state ``X``."""

    def rows(self, normals: ArrayLike, X: ArrayLike | None = None) -> FloatArray:
        """Measurement rows ``h_k = n_k^T dr_k/dX`` (K, 6) for unit normals ``n_k`` (K, 2).

        The affine space is linear, so the rows do not depend on the state ``X``.
        """
        n = np.asarray(normals, dtype=float)
        gx, gy = self.g[:, 0], self.g[:, 1]
        nx, ny = n[:, 0], n[:, 1]
        return np.column_stack([nx, ny, nx * gx, nx * gy, ny * gx, ny * gy])

    def state_of_contour(self, contour: Contour, tolerance: float) -> FloatArray:
        """State whose contour is ``contour`` (an affine image of the template, same numbering).

        Raises ``ValueError`` if the best affine fit leaves more than ``tolerance`` px rms.
        """
        if contour.n != self.template.n:
            raise ValueError(f"contour has {contour.n} control points, the template {self.template.n}")
        fit = fit_affine(self.template.control_points, contour.control_points)
        if fit.rms > tolerance:
            raise ValueError(
                f"contour is not an affine image of the template: residual {fit.rms:.3f} px rms > {tolerance} px"
            )
        return state_of(fit.A, fit.dst_centroid - self.centroid)


class ProjectiveShapeSpace(ShapeSpace):
    """The template's images under a plane projective map (a homography), 8-D.

    ``X = (tx, ty, a11 - 1, a12, a21, a22 - 1, h1, h2)``: each control point ``Q0_i`` maps to
    ``c0 + t + A g_i / (1 + h . g_i / rho)``, ``g_i = Q0_i - c0``, ``rho`` the template's rms radius
    (so ``h`` is the relative magnification across the contour). ``h = 0`` is the affine space. A
    camera with a planar object a sizeable fraction of its distance away sees such a map: the affine
    camera of the paper is its first-order part. Mapping the control points rather than the curve is
    exact for the affine part and a close approximation for the projective one. Not linear in ``X``:
    the rows are those at the current state (an extended Kalman filter).
    """

    dim = N_PROJECTIVE

    def control_points(self, X: ArrayLike) -> FloatArray:
        x = np.asarray(X, dtype=float)
        A, t = affine_of(x[:N_SHAPE])
        denom = 1.0 + self.offsets @ x[N_SHAPE:] / self.rms_radius
        if np.any(denom <= 0.1):
            raise ValueError("projective state folds the contour over its horizon")
        return self.centroid + t + (self.offsets @ A.T) / denom[:, None]

    def homography(self, X: ArrayLike) -> FloatArray:
        """The homography that takes the template's control points to those of state ``X``:
        ``c0 + t + A g / (1 + h . g / rho)`` with ``g = x - c0`` is ``(M x + c0 + t - M c0) / (h . x / rho
        + 1 - h . c0 / rho)``, ``M = A + (c0 + t) h^T / rho``."""
        x = np.asarray(X, dtype=float)
        A, t = affine_of(x[:N_SHAPE])
        h = x[N_SHAPE:] / self.rms_radius
        moved = self.centroid + t
        M = A + np.outer(moved, h)
        return np.vstack([np.column_stack([M, moved - M @ self.centroid]), [h[0], h[1], 1.0 - h @ self.centroid]])

    def point_jacobian(self, X: ArrayLike) -> FloatArray:
        """``dQ_i / dX`` (N, 2, 8): how each control point moves with the state, at state ``X``."""
        x = np.asarray(X, dtype=float)
        A, _ = affine_of(x[:N_SHAPE])
        g = self.offsets  # (N, 2)
        s = 1.0 + g @ x[N_SHAPE:] / self.rms_radius  # (N,)
        Ag = g @ A.T  # (N, 2)
        J = np.zeros((g.shape[0], 2, N_PROJECTIVE))  # dQ_i / dX
        J[:, 0, 0] = 1.0
        J[:, 1, 1] = 1.0
        J[:, 0, 2] = g[:, 0] / s
        J[:, 0, 3] = g[:, 1] / s
        J[:, 1, 4] = g[:, 0] / s
        J[:, 1, 5] = g[:, 1] / s
        J[:, :, 6:] = -(Ag / s[:, None] ** 2)[:, :, None] * (g / self.rms_radius)[:, None, :]
        return J

    def rows(self, normals: ArrayLike, X: ArrayLike | None = None) -> FloatArray:
        J = self.point_jacobian(np.zeros(N_PROJECTIVE) if X is None else X)
        U = basis_matrix(self.template.n, self.n_samples)
        Jr = (U @ J.reshape(len(J), 2 * N_PROJECTIVE)).reshape(len(U), 2, N_PROJECTIVE)  # dr_k / dX
        n = np.asarray(normals, dtype=float)
        return n[:, :1] * Jr[:, 0] + n[:, 1:] * Jr[:, 1]  # the two einsums took 64 us, this 41

    def state_of_contour(self, contour: Contour, tolerance: float) -> FloatArray:
        """State whose contour is ``contour``, an image of the template under a projective map of this
        space (an affine one included), same numbering: Gauss-Newton on the control points from the
        best affine fit, so that a tracker can be reset onto a projective registration as well.

        Raises ``ValueError`` if the fit leaves more than ``tolerance`` px rms.
        """
        X = np.concatenate([super().state_of_contour(contour, np.inf), np.zeros(N_PROJECTIVE - N_SHAPE)])
        target = contour.control_points
        for _ in range(_POINT_FIT_ITERATIONS):
            J = self.point_jacobian(X).reshape(-1, N_PROJECTIVE)
            step = np.linalg.lstsq(J, (target - self.control_points(X)).ravel(), rcond=None)[0]
            X = X + step
            if np.max(np.abs(J @ step)) < 1e-9:
                break
        rms = float(np.sqrt(np.mean(np.sum((target - self.control_points(X)) ** 2, axis=1))))
        if rms > tolerance:
            raise ValueError(
                f"contour is not a projective image of the template: residual {rms:.3f} px rms > {tolerance} px"
            )
        return X


_POINT_FIT_ITERATIONS = 20
"""Gauss-Newton steps of :meth:`ProjectiveShapeSpace.state_of_contour`: from the affine fit, a view's
perspective (``|h|`` up to about 0.3) converges to 1e-9 px in a handful."""


def median(values: FloatArray) -> float:
    """``np.median`` of finite ``values`` (1-D), to the same number, by a sort: a tenth of its time on a
    cycle's 80 samples, where :meth:`AffineTracker.update` and the print's placement take one each."""
    ordered = np.sort(values)
    half = len(ordered) // 2
    return float(ordered[half]) if len(ordered) % 2 else 0.5 * float(ordered[half - 1] + ordered[half])


def information(rows: FloatArray, offsets: FloatArray, weights: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``(S, z) = (sum w_k h_k^T h_k, sum w_k h_k^T nu_k)``: the 6x6 information matrix and vector of
    ``K`` normal offsets ``nu_k`` (px) with weights ``w_k`` (1/px^2)."""
    Hw = rows * weights[:, None]
    return Hw.T @ rows, Hw.T @ offsets


CHI2_1_MEDIAN = 0.4549
"""The median of a chi-square variable with one degree of freedom: of a well-predicted edge's
squared offset, in units of its predicted variance."""

MAX_INFLATION = 100.0
"""The most :attr:`TrackerConfig.inflate_at` scales the prediction's covariance by in one update
(ten times its standard deviations)."""


@dataclass(frozen=True, slots=True)
class TrackerConfig:
    """Tuning of :class:`AffineTracker`.

    Accelerations are standard deviations of the random acceleration held over one step, in px/s^2:
    ``accel_translation`` for the centroid, ``accel_shape`` for the linear part measured as the motion
    it causes at the template's rms radius, ``accel_perspective`` likewise for the perspective terms
    of a projective tracker (they change slowly: the view's slant, not its position). ``inertia`` divides both: a higher inertia smooths out
    jolts and makes the contour less reactive (paper, 3.2). ``measurement_sigma`` (px) is the noise of
    one edge offset at confidence 1; lower confidence scales its variance up by ``1/confidence``.
    A found edge is rejected when its offset is more than ``gate_sigmas`` standard deviations from the
    prediction. The track is ``lost`` after ``lost_frames`` consecutive updates with fewer than a
    ``lost_quality`` fraction of samples accepted. ``projective`` tracks in the 8-D space of
    :class:`ProjectiveShapeSpace` (the two perspective terms take the translation's process noise
    per rms radius) instead of the 6-D affine one.

    ``inflate_at``: where the found edges sit further from the prediction than its covariance
    allows (their median squared offset, in units of the predicted variance, over this many times
    the median of a chi-square with one degree of freedom), the prediction's whole covariance is
    scaled up by that ratio (at most :data:`MAX_INFLATION`) before the gate: the adaptive fading of
    a filter whose model misses a motion (covariance matching; Mehra 1972). What the model misses
    here is what the believed mount and plane get wrong of the known motion (:meth:`AffineTracker.predict`):
    at 0.5 m/s and 30 Hz, with the mount 5 degrees off, the outline ran 1 to 2 px a cycle ahead
    of the prediction, the gate, sure of it, rejected the true edges, and 4 of the sweep's 29
    contours were lost. 0 turns it off.
    """

    n_samples: int = 64
    edge: EdgeSearch = field(default_factory=EdgeSearch)
    projective: bool = False
    accel_translation: float = 100.0
    accel_shape: float = 100.0
    accel_perspective: float = 30.0
    inertia: float = 1.0
    damping: float = 0.5
    measurement_sigma: float = 1.0
    gate_sigmas: float = 3.0
    reset_sigma: float = 2.0
    reset_velocity_sigma: float = 50.0
    reset_tolerance: float = 1.0
    lost_quality: float = 0.3
    lost_frames: int = 3
    inflate_at: float = 2.0

    def __post_init__(self) -> None:
        if self.n_samples < 6:
            raise ValueError("need at least 6 samples to observe a 6-D shape")
        positive = ("inertia", "measurement_sigma", "gate_sigmas", "reset_sigma", "reset_tolerance")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive")
        for name in ("accel_translation", "accel_shape", "accel_perspective", "damping", "reset_velocity_sigma",
                     "inflate_at"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must not be negative")
        if not 0 <= self.lost_quality <= 1 or self.lost_frames < 1:
            raise ValueError("lost_quality must be within [0, 1] and lost_frames at least 1")


@dataclass(frozen=True, slots=True)
class TrackResult:
    """Outcome of one update: the new ``contour``; ``quality``, the fraction of the ``K`` samples whose
    edge was accepted; ``n_accepted`` of the ``n_found`` edges found (the rest failed the gate);
    ``mean_confidence`` over all ``K`` samples (0 where rejected); ``lost``; and ``innovation_rms``
    (px) of the accepted offsets before the update (NaN if none)."""

    contour: Contour
    quality: float
    n_accepted: int
    n_found: int
    mean_confidence: float
    lost: bool
    innovation_rms: float


class AffineTracker:
    """Kalman-filtered affine active contour over ``template``.

    Use: :meth:`reset` onto the object, then per frame :meth:`step` (from an image), or
    :meth:`predict`, hand :meth:`samples` to a board's edge search, and :meth:`update` with its edges.
    """

    def __init__(self, template: Contour, config: TrackerConfig = TrackerConfig()) -> None:
        self.config = config
        self.space = (ProjectiveShapeSpace if config.projective else ShapeSpace)(template, config.n_samples)
        rho = self.space.rms_radius
        n = self._n = self.space.dim
        # Per-component scale from pixels at the rms radius to state units (px for t, 1 for A and h).
        self._unit = np.array([1.0, 1.0] + [1.0 / rho] * (n - 2))
        self._x = np.zeros(2 * n)
        self._P = np.zeros((2 * n, 2 * n))
        self._low_quality_updates = 0
        self._accel = np.array(
            [config.accel_translation] * 2 + [config.accel_shape] * (N_SHAPE - 2)
            + [config.accel_perspective] * (n - N_SHAPE)
        ) * self._unit / config.inertia
        self._shape: tuple[bytes, Contour, Samples] | None = None  # of the last shape state sampled
        self._motion: tuple[float, FloatArray, FloatArray] | None = None  # the last dt's (F, noise)
        self.reset(template)

    @property
    def template(self) -> Contour:
        return self.space.template

    @property
    def state(self) -> FloatArray:
        """Filter state ``[X, dX/dt]`` (12 or 16,), a copy; ``dX/dt`` in px/s and 1/s."""
        return self._x.copy()

    @property
    def covariance(self) -> FloatArray:
        """Filter covariance (12, 12) or (16, 16), a copy."""
        return self._P.copy()

    @property
    def contour(self) -> Contour:
        """The current contour (predicted or updated, whichever came last)."""
        return self._sampled()[0]

    @property
    def affine(self) -> tuple[FloatArray, FloatArray]:
        """``(A, t)``: the current contour is ``template.transformed(A, t)`` (about the template centroid),
        but for the perspective terms of a projective tracker."""
        return affine_of(self._x[:N_SHAPE])

    @property
    def homography(self) -> FloatArray:
        """The homography from the template to the current contour, exact at the control points
        (:meth:`ShapeSpace.homography`): where the print's alignment starts."""
        return self.space.homography(self._x[: self._n])

    @property
    def perspective(self) -> FloatArray | None:
        """The perspective terms ``h`` (2,) of a projective tracker's current contour, else None."""
        return self._x[N_SHAPE : self._n].copy() if self._n > N_SHAPE else None

    @property
    def lost(self) -> bool:
        return self._low_quality_updates >= self.config.lost_frames

    def reset(self, contour: Contour) -> None:
        """Put the contour at ``contour`` (an affine image of the template, same numbering), at rest.

        The position uncertainty is ``reset_sigma`` px and the velocity one ``reset_velocity_sigma``
        px/s, both at the rms radius for the linear part. Raises ``ValueError`` if ``contour`` is not
        an affine image of the template within ``reset_tolerance`` px rms.
        """
        cfg = self.config
        X = self.space.state_of_contour(contour, cfg.reset_tolerance)
        self._x = np.concatenate([X, np.zeros(self._n)])
        sd = np.concatenate([cfg.reset_sigma * self._unit, cfg.reset_velocity_sigma * self._unit])
        self._P = np.diag(sd**2)
        self._low_quality_updates = 0

    def predict(self, dt: float, known: ArrayLike | None = None) -> None:
        """Advance the state by ``dt`` seconds under the damped constant-velocity model, plus ``known``:
        the change of the shape state ``X`` over ``dt`` that a known camera motion makes (a control
        input). The velocity state then models only what the known motion does not explain, so a fast
        commanded motion is not left to the random accelerations of an inert contour to catch."""
        if dt < 0:
            raise ValueError("dt must not be negative")
        n = self._n
        F, noise = self._dynamics(dt)
        self._x = F @ self._x
        if known is not None:
            self._x[:n] += np.asarray(known, dtype=float)
        if n > N_SHAPE:  # the velocity may carry the perspective terms past folding, as an update may
            self._limit_perspective()
        self._P = F @ self._P @ F.T + noise

    def _dynamics(self, dt: float) -> tuple[FloatArray, FloatArray]:
        """The transition ``F`` over ``dt`` s and the process noise ``G G^T``, ``G = [dt^2/2; dt] diag(accel)``
        the random accelerations' effect: built from their diagonals (``np.block`` and the products
        of the full matrices took most of :meth:`predict`), to the same numbers; kept for the next
        cycle, which often has the same ``dt``."""
        if self._motion is not None and self._motion[0] == dt:
            return self._motion[1], self._motion[2]
        decay = np.exp(-self.config.damping * dt)
        drift = dt if self.config.damping == 0 else (1.0 - decay) / self.config.damping
        n = self._n
        i = np.arange(n)
        F = np.eye(2 * n)
        F[i, n + i] = drift
        F[n + i, n + i] = decay
        position, velocity = 0.5 * dt**2 * self._accel, dt * self._accel  # G's two diagonals
        noise = np.zeros((2 * n, 2 * n))
        noise[i, i] = position * position
        noise[i, n + i] = noise[n + i, i] = position * velocity
        noise[n + i, n + i] = velocity * velocity
        self._motion = (dt, F, noise)
        return F, noise

    def samples(self) -> Samples:
        """The ``K`` points and outward normals of the current contour: where edges are to be searched."""
        return self._sampled()[1]

    def _sampled(self) -> tuple[Contour, Samples]:
        """The current contour and its samples, computed once per shape state: a cycle asks for the
        predicted ones twice (the search, :meth:`update`) and for the updated ones twice (its result,
        learning the profiles). The samples' arrays are read-only, being shared."""
        X = self._x[: self._n]
        key = X.tobytes()
        if self._shape is None or self._shape[0] != key:
            contour = self.space.contour(X)
            samples = contour.sample(self.config.n_samples)
            samples.points.setflags(write=False)
            samples.normals.setflags(write=False)
            self._shape = (key, contour, samples)
        return self._shape[1], self._shape[2]

    def update(self, edges: Edges) -> TrackResult:
        """Correct the state with edges searched along :meth:`samples` of the current contour.

        Needs no image: the edges may come from a frame-grabber board.
        """
        cfg = self.config
        K = cfg.n_samples
        offsets = np.asarray(edges.offsets, dtype=float)
        if offsets.shape != (K,):
            raise ValueError(f"expected {K} edge offsets, got shape {offsets.shape}")
        H = self.space.rows(self.samples().normals, self._x[: self._n])
        found = np.asarray(edges.found, dtype=bool) & np.isfinite(offsets)
        found &= np.asarray(edges.confidence, dtype=float) > 0
        nu = np.where(found, offsets, 0.0)
        weights = np.where(found, np.asarray(edges.confidence, dtype=float), 0.0) / cfg.measurement_sigma**2
        # Validation gate: an edge further from the prediction than ``gate_sigmas`` standard deviations
        # of the predicted normal position (plus measurement noise) is clutter or an occluder.
        predicted_var = self._predicted_var(H, self._P) + cfg.measurement_sigma**2
        if cfg.inflate_at > 0 and np.count_nonzero(found) >= N_SHAPE:
            ratio = median(nu[found] ** 2 / predicted_var[found]) / CHI2_1_MEDIAN
            if ratio > cfg.inflate_at:
                self._P = self._P * min(ratio, MAX_INFLATION)
                predicted_var = self._predicted_var(H, self._P) + cfg.measurement_sigma**2
        accepted = found & (nu**2 <= cfg.gate_sigmas**2 * predicted_var)
        n_accepted = int(np.count_nonzero(accepted))
        if n_accepted:
            dx, self._P = self._posterior(H, nu, weights, accepted)
            self._x = self._x + dx
            if self._n > N_SHAPE:
                self._limit_perspective()
            innovation_rms = float(np.sqrt(np.mean(nu[accepted] ** 2)))
        else:
            innovation_rms = float("nan")
        confidence = np.where(accepted, np.asarray(edges.confidence, dtype=float), 0.0)
        quality = n_accepted / K
        if quality < cfg.lost_quality:
            self._low_quality_updates += 1
        else:
            self._low_quality_updates = 0
        return TrackResult(
            contour=self.contour,
            quality=quality,
            n_accepted=n_accepted,
            n_found=int(np.count_nonzero(found)),
            mean_confidence=float(np.sum(confidence) / K),
            lost=self.lost,
            innovation_rms=innovation_rms,
        )

    def _limit_perspective(self) -> None:
        """Keep the perspective terms from folding the contour: at most a factor of 2 across it."""
        h = self._x[N_SHAPE : self._n]
        reach = float(np.max(np.abs(self.space.offsets @ h))) / self.space.rms_radius
        if reach > 0.5:
            self._x[N_SHAPE : self._n] *= 0.5 / reach

    def _predicted_var(self, H: FloatArray, P: FloatArray) -> FloatArray:
        """Variance (px^2) of each sample's normal position under the shape covariance in ``P``."""
        return np.sum((H @ P[: self._n, : self._n]) * H, axis=1)  # the 3-way einsum took 16 us, this 10

    def _posterior(
        self, H: FloatArray, nu: FloatArray, weights: FloatArray, use: NDArray[np.bool_]
    ) -> tuple[FloatArray, FloatArray]:
        """State correction (12,) and posterior covariance (12, 12) from the prior and the ``use`` samples.

        Information form: with ``(S, z)`` the summed information of the samples and ``H = [I 0]``,
        ``P+ = P - P H^T (I + S Pxx)^-1 S H P`` and ``dx = P H^T (I + S Pxx)^-1 z``: one 6x6 (8x8) solve.
        """
        n = self._n
        S, z = information(H[use], nu[use], weights[use])
        PHt = self._P[:, :n]
        gain = np.linalg.solve(np.eye(n) + S @ self._P[:n, :n], np.column_stack([z, S]))
        P = self._P - PHt @ gain[:, 1:] @ PHt.T
        return PHt @ gain[:, 0], 0.5 * (P + P.T)

    def step(self, image: NDArray, dt: float) -> TrackResult:
        """One frame from an image: predict by ``dt`` s, search edges along the predicted contour, update."""
        self.predict(dt)
        s = self.samples()
        return self.update(search_edges(image, s.points, s.normals, self.config.edge))
