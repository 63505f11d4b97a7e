"""Estimation of the object plane ``Z = p X + q Y + d`` (camera frame): calibration (12) and an EKF.

Frames and signs are those of :mod:`protocol.frames`; the relations are those of
:mod:`daemon.control.geometry` (with the ``1/d`` factor that the printed (6) and (7) drop).

Calibration. Three fixating translations, each with ``Wz = 0`` and the rotation (5), give by (6) to (8)

    Vz alone:  div = 2 Vz / d                       (curl = def1 = def2 = 0)
    Vx alone:  div = def1 = p Vx / d,   def2 = -curl = q Vx / d
    Vy alone:  div = -def1 = q Vy / d,  def2 = curl = p Vy / d

so ``d = 2 Vz / div``, ``p = d div / Vx`` and ``q = d div / Vy``: (12) with ``div`` read as in (6).
:func:`calibrate_paper` is that form. :func:`calibrate_linear` solves all four invariants of all
moves for ``(p/d, q/d, 1/d)`` in least squares, which they enter linearly: each of ``p/d`` and
``q/d`` is then seen four times instead of once (half the noise) and any set of moves spanning the
three axes will do. Both treat a move as instantaneous, yet over a move of length ``L`` the camera
turns by ``L / d`` about the fixated point and the slant changes by as much, which biases ``p`` by
about ``L / (2 d)`` (17 % of ``p`` for 3 cm at 0.5 m and 10 degrees of slant). :func:`calibrate`
removes that: it fits the plane at the start of the moves to the measured invariants through the
exact finite-move model (:func:`fixating_move`), starting from :func:`calibrate_linear`, and
returns the plane at the end of the last move, the one the loop goes on from.

Filtering. :class:`PlaneEstimator` is a Kalman filter of the plane: the prediction integrates the
exact plane dynamics (those of :func:`~daemon.control.geometry.plane_rates`) with their transition
Jacobian; the update compares the invariants measured between consecutive frames with
:func:`~daemon.control.geometry.invariants_from_twist`. Its state is the inverse-depth form
``(p/d, q/d, 1/d)``, in which that measurement is linear (analytic Jacobian, no linearisation error);
it reads out in ``(p, q, d)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import solve_ivp
from scipy.optimize import least_squares
from scipy.stats import chi2

from daemon.control.geometry import fixation_rates, invariants_from_twist, motion_matrix_from_twist, plane_rates
from daemon.vision.affine import invariants_of
from protocol.frames import plane_normal, skew, slant_deg

FloatArray = NDArray[np.float64]

_ODE = {"method": "DOP853", "rtol": 1e-12, "atol": 1e-14}


@dataclass(frozen=True, slots=True)
class PlaneEstimate:
    """The plane ``Z = p X + q Y + d`` in the camera frame: depth gradient ``(p, q)``, depth ``d`` (m)."""

    p: float
    q: float
    d: float

    @classmethod
    def from_slant_tilt(cls, slant_deg: float, tilt_deg: float, d: float) -> PlaneEstimate:
        """Tilt is the image direction in which depth grows fastest, 0 along x, 90 along y (down)."""
        g = np.tan(np.radians(slant_deg))
        t = np.radians(tilt_deg)
        return cls(float(g * np.cos(t)), float(g * np.sin(t)), float(d))

    @classmethod
    def from_array(cls, x: ArrayLike) -> PlaneEstimate:
        p, q, d = np.asarray(x, dtype=float)
        return cls(float(p), float(q), float(d))

    def as_array(self) -> FloatArray:
        return np.array([self.p, self.q, self.d])

    @property
    def slant_deg(self) -> float:
        """Angle between the plane normal and the optical axis (0 = fronto-parallel)."""
        return slant_deg(self.p, self.q)

    @property
    def tilt_deg(self) -> float:
        """Direction of the depth gradient in the image, ``atan2(q, p)`` in degrees (0 when fronto-parallel)."""
        return float(np.degrees(np.arctan2(self.q, self.p)))

    @property
    def normal(self) -> FloatArray:
        """Unit normal, camera frame, pointing from the plane towards the camera."""
        return plane_normal(self.p, self.q)

    def angle_to_deg(self, other: PlaneEstimate) -> float:
        """Angle between the two planes' normals: the relative-orientation error, degrees."""
        return float(np.degrees(np.arccos(np.clip(self.normal @ other.normal, -1.0, 1.0))))


@dataclass(frozen=True, slots=True)
class CalibrationMove:
    """One fixating translation of the calibration and what the tracker measured over it.

    ``V`` (3,) is the camera's translation velocity (m/s, camera frame), constant over the move, the
    rotation being the fixation (5) with no ``Wz``; ``duration`` in s; ``invariants`` (4,) are
    ``(div, curl, def1, def2)`` (1/s) of ``(A - I) / duration``, with ``A`` the affine map fitted
    between the contour before and after the move. Moves are consecutive, in the order given.
    """

    V: FloatArray
    duration: float
    invariants: FloatArray

    def __post_init__(self) -> None:
        V = np.asarray(self.V, dtype=float)
        inv = np.asarray(self.invariants, dtype=float)
        if V.shape != (3,) or inv.shape != (4,):
            raise ValueError(f"need V (3,) and invariants (4,), got {V.shape} and {inv.shape}")
        if not self.duration > 0:
            raise ValueError(f"duration must be positive, got {self.duration}")
        object.__setattr__(self, "V", V)
        object.__setattr__(self, "invariants", inv)


def _invariant_rows(V: FloatArray) -> FloatArray:
    """``H`` (4, 3) with ``invariants = H @ (p/d, q/d, 1/d)`` for a translation ``V`` without ``Wz``: (6) to (8)."""
    Vx, Vy, Vz = V
    return np.array([[Vx, Vy, 2.0 * Vz], [Vy, -Vx, 0.0], [Vx, -Vy, 0.0], [Vy, Vx, 0.0]])


def calibrate_paper(moves: Sequence[CalibrationMove]) -> PlaneEstimate:
    """(12) as printed, divergence only: one move mainly along each camera axis, in any order."""
    by_axis = {int(np.argmax(np.abs(m.V))): m for m in moves}
    if len(moves) != 3 or sorted(by_axis) != [0, 1, 2]:
        raise ValueError("calibrate_paper needs exactly one move along each of X, Y and Z")
    d = 2.0 * by_axis[2].V[2] / by_axis[2].invariants[0]
    p = d * by_axis[0].invariants[0] / by_axis[0].V[0]
    q = d * by_axis[1].invariants[0] / by_axis[1].V[1]
    return PlaneEstimate(float(p), float(q), float(d))


def calibrate_linear(moves: Sequence[CalibrationMove]) -> PlaneEstimate:
    """Least squares of all four invariants of all moves for ``(p/d, q/d, 1/d)``, moves taken as instantaneous."""
    H = np.vstack([_invariant_rows(m.V) for m in moves])
    z = np.concatenate([m.invariants for m in moves])
    if np.linalg.matrix_rank(H) < 3:
        raise ValueError("the moves must span all three camera axes (a Vz component is needed for d)")
    theta, *_ = np.linalg.lstsq(H, z, rcond=None)
    if theta[2] <= 0:
        raise ValueError(f"measured divergence gives a non-positive inverse depth {theta[2]:.3g} 1/m")
    d = 1.0 / theta[2]
    return PlaneEstimate(float(theta[0] * d), float(theta[1] * d), float(d))


def fixating_move(plane: PlaneEstimate, V: ArrayLike, duration: float) -> tuple[PlaneEstimate, FloatArray]:
    """The plane after a fixating translation ``V`` (m/s) for ``duration`` s, and the image's affine map ``A``.

    Exact for the affine camera with fixation held throughout (``W = ((5), 0)`` at the current ``d``):
    the plane follows :func:`plane_rates` and the image ``dA/dt = M(t) A`` from ``A = I``.
    """
    V_c = np.asarray(V, dtype=float)

    def rates(_t: float, y: FloatArray) -> FloatArray:
        p, q, d = y[:3]
        W = np.r_[fixation_rates(V_c, d), 0.0]
        M = motion_matrix_from_twist(V_c, W, p, q, d)
        return np.concatenate([plane_rates(V_c, W, p, q, d), (M @ y[3:].reshape(2, 2)).ravel()])

    y0 = np.concatenate([plane.as_array(), np.eye(2).ravel()])
    sol = solve_ivp(rates, (0.0, duration), y0, **_ODE)
    if not sol.success or sol.y[2, -1] <= 0:
        raise ValueError(f"move integration failed: {sol.message}, final depth {sol.y[2, -1]:.3g} m")
    y1 = sol.y[:, -1]
    return PlaneEstimate.from_array(y1[:3]), y1[3:].reshape(2, 2)


def _predicted_invariants(start: PlaneEstimate, moves: Sequence[CalibrationMove]) -> tuple[FloatArray, PlaneEstimate]:
    plane = start
    out = []
    for m in moves:
        plane, A = fixating_move(plane, m.V, m.duration)
        out.append(invariants_of((A - np.eye(2)) / m.duration))
    return np.concatenate(out), plane


def calibrate(
    moves: Sequence[CalibrationMove], *, d_range: tuple[float, float] = (0.05, 5.0), max_slant_deg: float = 80.0
) -> PlaneEstimate:
    """The plane at the end of the last move, from fixating translations and their measured invariants.

    Nonlinear least squares over the plane at the start, through the exact finite-move model, started
    from :func:`calibrate_linear`; ``d`` is kept in ``d_range`` (m) and ``|p|, |q|`` below
    ``tan(max_slant_deg)``. Three moves, one along each axis, are the paper's procedure; more are welcome.
    Raises ``ValueError`` when the moves do not span the three axes or imply a plane behind the camera.
    """
    z = np.concatenate([m.invariants for m in moves])
    g_max = np.tan(np.radians(max_slant_deg))
    lo = np.array([-g_max, -g_max, d_range[0]])
    hi = np.array([g_max, g_max, d_range[1]])
    # the linear solution is about the plane in the middle of the moves: a start inside the bounds is all it needs
    x0 = np.clip(calibrate_linear(moves).as_array(), lo + 1e-6, hi - 1e-6)

    def residual(x: FloatArray) -> FloatArray:
        return _predicted_invariants(PlaneEstimate.from_array(x), moves)[0] - z

    fit = least_squares(residual, x0, bounds=(lo, hi), x_scale=np.array([0.3, 0.3, 0.3 * x0[2]]), diff_step=1e-6)
    return _predicted_invariants(PlaneEstimate.from_array(fit.x), moves)[1]


def interval_invariants(A: ArrayLike, dt: float) -> FloatArray:
    """``(div, curl, def1, def2)`` (1/s) of the affine map ``A`` between two frames ``dt`` s apart, as ``log(A) / dt``.

    (A.2) reads them off ``(A - I) / dt``, which is ``M + M^2 dt / 2``: a bias of ``|M| dt / 2``, about
    1 % at 10 Hz that puts 2 % on ``d``. The logarithm is exact for a constant ``M`` and, for a slowly
    changing one, equals ``M`` in the middle of the interval, where :meth:`PlaneEstimator.update`
    evaluates it when told the interval.
    """
    A_m = np.asarray(A, dtype=float)
    if A_m.shape != (2, 2) or np.linalg.det(A_m) <= 0:
        raise ValueError("need a 2x2 affine map with positive determinant (the contour cannot flip)")
    return invariants_of(log_2x2(A_m)) / dt


def log_2x2(A: ArrayLike) -> FloatArray:
    """Principal real logarithm of a 2x2 matrix, in closed form (a general ``logm`` costs a millisecond).

    With eigenvalues ``l1 != l2`` (complex for a rotation), Sylvester's formula
    ``log A = (log l1 (A - l2 I) - log l2 (A - l1 I)) / (l1 - l2)``; with a double eigenvalue ``l``,
    ``A - l I`` is nilpotent and ``log A = log(l) I + (A - l I) / l`` exactly.
    """
    A_m = np.asarray(A, dtype=float)
    half_tr = 0.5 * (A_m[0, 0] + A_m[1, 1])
    det = A_m[0, 0] * A_m[1, 1] - A_m[0, 1] * A_m[1, 0]
    root = np.sqrt(complex(half_tr * half_tr - det))
    l1, l2 = half_tr + root, half_tr - root
    if (l1.imag == 0.0 and min(l1.real, l2.real) <= 0.0) or det <= 0.0:
        raise ValueError("no real logarithm: the map has a non-positive real eigenvalue")
    eye = np.eye(2)
    if abs(root) < 1e-9 * max(1.0, abs(half_tr)):
        return np.log(half_tr) * eye + (A_m - half_tr * eye) / half_tr
    L = (np.log(l1) * (A_m - l2 * eye) - np.log(l2) * (A_m - l1 * eye)) / (l1 - l2)
    return np.real(L)


def invariant_covariance(points: ArrayLike, pixel_noise: float, dt: float) -> FloatArray:
    """(4, 4) covariance (1/s^2) of the invariants of an affine map fitted on ``points`` ``(N, 2)`` px.

    ``pixel_noise`` (px) is the std of each coordinate of the residual between the two frames
    (``sqrt(2)`` times the per-frame noise when both frames are noisy). The least-squares fit (A.6)
    gives each row of ``A`` the covariance ``pixel_noise^2 (Xc^T Xc)^-1``, ``Xc`` the centred points.
    """
    X = np.asarray(points, dtype=float)
    Xc = X - X.mean(axis=0)
    G_inv = np.linalg.inv(Xc.T @ Xc)
    cov_A = pixel_noise**2 * np.kron(np.eye(2), G_inv)  # (a11, a12, a21, a22)
    J = np.array([[1.0, 0.0, 0.0, 1.0], [0.0, -1.0, 1.0, 0.0], [1.0, 0.0, 0.0, -1.0], [0.0, 1.0, 1.0, 0.0]])
    return J @ cov_A @ J.T / dt**2


@dataclass(frozen=True, slots=True)
class EstimatorConfig:
    """Noise levels and limits of :class:`PlaneEstimator`.

    ``invariant_noise`` is the default std (1/s) of each invariant measured frame to frame at 10 Hz:
    about 0.3 px of edge noise on a 100 px contour gives a few hundredths (use
    :func:`invariant_covariance` for the figure of an actual contour). Over another interval it
    scales as ``0.1 s / interval``: the contour's noise in two frames is the same whatever their
    time apart, and the invariants are its change divided by that time (at 30 Hz, taken as at 10 Hz,
    the filter trusted each measurement nine times too much and drove the depth of a sweep pair
    from 0.6 to 1.8 m within 0.3 s of plan). ``slant_rate_noise``
    (1/sqrt(s)) and ``depth_rate_noise`` (m/sqrt(s)) are the process noise densities of ``p, q`` and
    ``d`` that cover what the model leaves out (a not quite planar object, arm lag). An update is
    skipped when ``|V| / d < min_translation_rate`` (1/s): the invariants then hardly depend on the
    plane (a pure rotation only shows ``Wz``), and what they would teach is below the noise. A
    measurement whose normalised innovation squared exceeds the ``gate_probability`` quantile of
    chi-square with 4 degrees of freedom is rejected as a tracker glitch.

    ``mount_error_std_deg`` is the prior std (degrees, about each camera axis) of the rotation
    between the camera mount the controller believes and the real one, which the filter estimates
    with the plane (:class:`PlaneEstimator`); 0 leaves it out. ``mount_drift_deg`` (degrees per
    sqrt(s)) is its process noise: the mount does not move, but the model is first order in it.
    """

    invariant_noise: float = 0.03
    slant_rate_noise: float = 0.01
    depth_rate_noise: float = 0.002
    d_min: float = 0.05
    d_max: float = 5.0
    max_slant_deg: float = 75.0
    min_translation_rate: float = 0.01
    gate_probability: float = 0.9999
    mount_error_std_deg: float = 3.0
    mount_drift_deg: float = 0.05


NOISE_INTERVAL = 0.1
"""The interval (s) :attr:`EstimatorConfig.invariant_noise` is given for: a cycle at 10 Hz."""

_SIGN = np.array([-1.0, -1.0, 1.0])
"""``m = _SIGN * theta``: the plane as ``m . P = 1``, ``m = (-p, -q, 1) / d``, from ``theta = (p, q, 1) / d``."""


def _plane_of(theta: FloatArray) -> PlaneEstimate:
    a, b, rho = theta
    return PlaneEstimate(float(a / rho), float(b / rho), float(1.0 / rho))


def _theta_jacobian(x: FloatArray) -> FloatArray:
    """``d theta / d (p, q, d)`` (3, 3) at ``x = (p, q, d)``."""
    p, q, d = x
    return np.array([[1.0 / d, 0.0, -p / d**2], [0.0, 1.0 / d, -q / d**2], [0.0, 0.0, -1.0 / d**2]])


_FLOW_SUBSTEPS = 4
"""Classical RK4 substeps per prediction: at 10 Hz, ``|W| dt`` of a few hundredths of a radian per
substep leaves an error near 1e-10, far below the process noise, at a fraction of a millisecond."""


def _theta_flow(theta: FloatArray, V: FloatArray, W: FloatArray, dt: float) -> tuple[FloatArray, FloatArray]:
    """``theta`` after ``dt`` s (either sign) of the constant twist, and the transition Jacobian (3, 3).

    The exact dynamics of :func:`~daemon.control.geometry.plane_rates`, written for ``m``:
    ``dm/dt = m x W + (m . V) m``, whose Jacobian is ``-[W]x + m V^T + (m . V) I``; integrated with
    fixed-step RK4 (the loop's budget allows no adaptive solver).
    """
    S = np.diag(_SIGN)
    Wx = skew(W)

    def rates(m: FloatArray, Phi: FloatArray) -> tuple[FloatArray, FloatArray]:
        mV = float(m @ V)
        J_m = -Wx + np.outer(m, V) + mV * np.eye(3)
        return Wx.T @ m + mV * m, J_m @ Phi  # m x W = -[W]x m = [W]x^T m

    m = _SIGN * theta
    Phi = np.eye(3)
    h = dt / _FLOW_SUBSTEPS
    for _ in range(_FLOW_SUBSTEPS):
        k1m, k1P = rates(m, Phi)
        k2m, k2P = rates(m + 0.5 * h * k1m, Phi + 0.5 * h * k1P)
        k3m, k3P = rates(m + 0.5 * h * k2m, Phi + 0.5 * h * k2P)
        k4m, k4P = rates(m + h * k3m, Phi + h * k3P)
        m = m + h / 6.0 * (k1m + 2.0 * k2m + 2.0 * k3m + k4m)
        Phi = Phi + h / 6.0 * (k1P + 2.0 * k2P + 2.0 * k3P + k4P)
    # Phi is d m(dt) / d m(0); in theta = S m coordinates it is S Phi S.
    return _SIGN * m, S @ Phi @ S


class PlaneEstimator:
    """Kalman filter of the fixated plane, driven by the camera twist, fed by measured invariants.

    The state is kept as ``theta = (p/d, q/d, 1/d)`` (inverse depth), in which the invariants are
    linear, ``invariants = H(V) theta + (0, -2 Wz, 0, 0)`` by (6) to (8): the update is then the exact
    Kalman update, not a linearisation about a possibly poor estimate, so a 40 % wrong start costs
    less than with an EKF on ``(p, q, d)``. Estimate and covariance are reported in ``(p, q, d)``.

    The twist comes from the joints through the camera mount the controller believes. A mount
    rotated by ``delta`` (a small rotation vector) from it makes the camera really move by
    ``V + delta x V`` (and ``W + delta x W``): a lateral translation then also moves the camera along
    its axis. The filter estimates ``delta`` with the plane (:attr:`mount_error`), as the invariants
    over-determine the plane: under a translation ``Vx`` alone the divergence and the first
    deformation are both ``p Vx / d`` by (6) and (8), and ``delta`` makes them differ (by ``-2
    delta_y Vx / d``). Fitting the plane alone to them, the printed sweep, its mount believed 5
    degrees off, ended with the depth 15 to 31 percent off on 6 of 29 pairs (4.3 percent in the
    median), and its far goal's loop took 11.2 s to hold on a depth 22 percent off; with the mount
    in the state, 1 pair (2.8 percent in the median), and the far goal held in 5.9 s, 2 percent off.
    The measurement is then bilinear in ``theta`` and ``delta``: the update is linearised about the
    mount's estimate (exact again where :attr:`EstimatorConfig.mount_error_std_deg` is 0).
    """

    def __init__(
        self, initial: PlaneEstimate, initial_std: ArrayLike | None = None, config: EstimatorConfig | None = None
    ) -> None:
        """``initial_std`` is ``(std p, std q, std d)`` (-, -, m); by default ``(0.5, 0.5, 0.3 d)``, a rough guess."""
        self.config = config or EstimatorConfig()
        x = initial.as_array()
        if x[2] <= 0:
            raise ValueError(f"initial depth must be positive, got {x[2]}")
        std = np.array([0.5, 0.5, 0.3 * x[2]]) if initial_std is None else np.asarray(initial_std, dtype=float)
        J = _theta_jacobian(x)
        self._theta = np.array([x[0], x[1], 1.0]) / x[2]
        self._delta = np.zeros(3)
        mount_std = np.radians(self.config.mount_error_std_deg)
        self._with_mount = mount_std > 0.0
        P_theta = J @ np.diag(std**2) @ J.T
        self._P = np.block([[P_theta, np.zeros((3, 3))], [np.zeros((3, 3)), mount_std**2 * np.eye(3)]]) \
            if self._with_mount else P_theta
        """The covariance of ``theta``, and of ``delta`` after it where the mount is estimated."""
        self._gate = float(chi2.ppf(self.config.gate_probability, df=4))
        self._clamp()

    @property
    def estimate(self) -> PlaneEstimate:
        return _plane_of(self._theta)

    @property
    def covariance(self) -> FloatArray:
        """(3, 3) covariance of ``(p, q, d)``, to first order."""
        J_inv = np.linalg.inv(_theta_jacobian(self.estimate.as_array()))
        return J_inv @ self._P[:3, :3] @ J_inv.T

    @property
    def mount_error(self) -> FloatArray:
        """The rotation (vector, rad, camera frame) from the believed camera mount to the real one,
        as estimated: the camera really moves by ``V + delta x V`` when the joints say ``V``. Zeros
        where :attr:`EstimatorConfig.mount_error_std_deg` is 0."""
        return self._delta.copy()

    def _real(self, V: FloatArray, W: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The twist the camera really makes when the believed mount says ``(V, W)``."""
        return V + np.cross(self._delta, V), W + np.cross(self._delta, W)

    def predict(self, V: ArrayLike, W: ArrayLike, dt: float) -> PlaneEstimate:
        """Propagate over ``dt`` s under the constant camera twist ``(V, W)`` (m/s, rad/s, camera
        frame, through the believed mount)."""
        V_b, W_b = np.asarray(V, dtype=float), np.asarray(W, dtype=float)
        V_c, W_c = self._real(V_b, W_b)
        theta, Phi = _theta_flow(self._theta, V_c, W_c, dt)
        c = self.config
        self._theta = theta
        J = _theta_jacobian(self.estimate.as_array())
        Q = J @ np.diag([c.slant_rate_noise**2, c.slant_rate_noise**2, c.depth_rate_noise**2]) @ J.T * dt
        if self._with_mount:
            # theta's rate under the real twist is S (m x W + (m . V) m), m = S theta: its derivative
            # in delta (V' = V - [V]x delta, W' = W - [W]x delta), over dt, to first order
            m = _SIGN * theta
            D = -dt * np.diag(_SIGN) @ (np.outer(m, m) @ skew(V_b) + skew(m) @ skew(W_b))
            Phi = np.block([[Phi, D], [np.zeros((3, 3)), np.eye(3)]])
            drift = np.radians(c.mount_drift_deg) ** 2 * dt * np.eye(3)
            Q = np.block([[Q, np.zeros((3, 3))], [np.zeros((3, 3)), drift]])
        self._P = Phi @ self._P @ Phi.T + Q
        self._clamp()
        return self.estimate

    def update(
        self,
        measured_invariants: ArrayLike,
        V: ArrayLike,
        W: ArrayLike,
        R: ArrayLike | None = None,
        interval: float = 0.0,
    ) -> bool:
        """Correct with ``(div, curl, def1, def2)`` (1/s) measured under the twist ``(V, W)``.

        With ``interval > 0`` the invariants are those of the change over the last ``interval`` s
        (already predicted through), best taken with :func:`interval_invariants`, and the model is
        evaluated in the middle of that interval; with 0, at the current state. ``R`` is their
        (4, 4) covariance, by default ``invariant_noise^2 I`` scaled to ``interval`` (see
        :class:`EstimatorConfig`). Returns whether the measurement was
        used: not when the translation is too small to inform, nor when the gate rejects it.
        """
        V_b = np.asarray(V, dtype=float)
        W_b = np.asarray(W, dtype=float)
        if np.linalg.norm(V_b) * self._theta[2] < self.config.min_translation_rate:
            return False
        V_c, W_c = self._real(V_b, W_b)
        H_V = _invariant_rows(V_c)
        if interval > 0:
            theta_m, Phi = _theta_flow(self._theta, V_c, W_c, -0.5 * interval)
        else:
            theta_m, Phi = self._theta, np.eye(3)
        H = H_V @ Phi
        if self._with_mount:
            # the invariants' derivative in delta: through V' (H(V') theta is linear in V') and Wz'
            G = np.column_stack([_invariant_rows(axis) @ theta_m for axis in np.eye(3)])
            B = -G @ skew(V_b)
            B[1] += 2.0 * skew(W_b)[2]
            H = np.hstack([H, B])
        if R is None:
            sigma = self.config.invariant_noise * (NOISE_INTERVAL / interval if interval > 0 else 1.0)
            R_m = np.eye(4) * sigma**2
        else:
            R_m = np.asarray(R, dtype=float)
        p, q, d = _plane_of(theta_m).as_array()
        innovation = np.asarray(measured_invariants, dtype=float) - invariants_from_twist(V_c, W_c, p, q, d)
        S = H @ self._P @ H.T + R_m
        if innovation @ np.linalg.solve(S, innovation) > self._gate:
            return False
        K = np.linalg.solve(S, H @ self._P).T
        I_KH = np.eye(len(self._P)) - K @ H
        step = K @ innovation
        self._theta = self._theta + step[:3]
        if self._with_mount:
            self._delta = self._delta + step[3:]
        self._P = I_KH @ self._P @ I_KH.T + K @ R_m @ K.T
        self._clamp()
        return True

    def _clamp(self) -> None:
        """Keep ``d`` in ``[d_min, d_max]`` and the slant below ``max_slant_deg``, by scaling ``(p, q)``."""
        c = self.config
        self._theta[2] = np.clip(self._theta[2], 1.0 / c.d_max, 1.0 / c.d_min)
        g = np.hypot(self._theta[0], self._theta[1]) / self._theta[2]
        g_max = np.tan(np.radians(c.max_slant_deg))
        if g > g_max:
            self._theta[:2] *= g_max / g
