"""Planning the contour's change of shape from the initial view to the template (paper 2.2, (2), (10), (11)).

The planner turns the affine map "in the large" ``A_T`` (2x2, initial contour onto template, about
their centroids) into a smooth path ``A(t)``, ``A(0) = I``, ``A(T) = A_T``, and the motion matrix
``M(t) = dA/dt A(t)^-1`` (1/s) that the servo law feeds forward: a contour point moving as
``dx/dt = M(t) (x - c)`` about the fixed centroid ``c`` follows ``x(t) = c + A(t) (x0 - c)``.

Time laws (``tau = t / T`` clipped to ``[0, 1]``; ``alpha = d beta / d tau``, so ``d beta/dt = alpha / T``):

- ``"quintic"``: ``beta = tau^3 (6 tau^2 - 15 tau + 10)``, ``alpha = 30 tau^2 (1 - tau)^2``; speed and
  acceleration vanish at both ends.
- ``"cubic"``: ``beta = tau^2 (3 - 2 tau)``, ``alpha = 6 tau (1 - tau)``; only the speed vanishes at the
  ends (the acceleration jumps to ``6 / T^2 (A_T - I)``), as the paper says.
- ``"trapezoid"``: a constant speed between two blends of :data:`BLEND` each, over which the speed
  rises and falls as a half cosine (:func:`trapezoid_alpha`); speed and acceleration vanish at both
  ends, as the quintic's do. Its peak speed is ``1 / (1 - BLEND)`` times the mean (4/3), where the
  quintic's is 15/8 and the cubic's 3/2, so a plan whose duration a speed limit sets is 29 percent
  shorter than the quintic's.
- ``"profiled"``: not a fixed shape but one made for each plan from the limits along its path
  (:func:`daemon.control.duration.profiled_law`), tabulated (:func:`tabulated_law`).

Two laws for ``A(t)``:

- ``"paper"``: the straight line ``A = I + beta (A_T - I)`` of (10), with (11) read correctly.
- ``"decomposed"``: rotation and stretch interpolated separately, ``A = R(beta theta) S^beta`` with
  ``A_T = R(theta) S`` (polar decomposition). A pure roll then keeps the contour's area (the camera does
  not back away and return), which the straight line cannot: midway through a roll by ``theta`` it
  shrinks the contour by ``cos(theta / 2)``, and a half turn passes through a singular ``A``.

Frames: image axes (x right, y down, pixels). ``R(theta) = [[cos, -sin], [sin, cos]]`` turns the
contour clockwise on screen for ``theta > 0`` (curl ``> 0``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from daemon.vision.affine import fit_affine, invariants_of
from protocol.contour import Contour

FloatArray = NDArray[np.float64]

J = np.array([[0.0, -1.0], [1.0, 0.0]])
"""Generator of plane rotations: ``dR(theta)/dtheta = J R(theta)``."""


@dataclass(frozen=True, slots=True)
class TimeLaw:
    """``beta(tau)`` in ``[0, 1]`` from 0 to 1, and its derivative ``alpha(tau) = d beta / d tau``."""

    name: str
    beta: Callable[[float], float]
    alpha: Callable[[float], float]


BLEND = 0.25
"""The fraction of a trapezoid plan spent speeding up, and again slowing down. Shorter blends make the
plan shorter under a speed limit (``T`` scales with ``1 / (1 - BLEND)``) but its acceleration
larger (the peak is ``pi / (2 BLEND (1 - BLEND))``, 8.4 against the quintic's 5.8): at a quarter,
a 0.5 m camera travel planned in 2.6 s peaks at 0.6 m/s^2."""


def trapezoid_alpha(tau: ArrayLike) -> FloatArray:
    """``d beta / d tau`` of the trapezoid law: ``v (1 - cos(pi tau / BLEND)) / 2`` over the first
    blend, ``v = 1 / (1 - BLEND)`` between the blends, the mirror image over the last."""
    v = 1.0 / (1.0 - BLEND)
    u = np.minimum(tau, 1.0 - np.asarray(tau, dtype=float))
    blend = 0.5 * v * (1.0 - np.cos(np.pi * np.minimum(u, BLEND) / BLEND))
    return np.where(u >= BLEND, v, blend)[()]


def trapezoid_beta(tau: ArrayLike) -> FloatArray:
    """``beta`` of the trapezoid law, the integral of :func:`trapezoid_alpha` from 0: ``beta(1 - tau)
    = 1 - beta(tau)``."""
    v = 1.0 / (1.0 - BLEND)
    t = np.asarray(tau, dtype=float)
    u = np.minimum(t, 1.0 - t)
    blend = 0.5 * v * (u - BLEND / np.pi * np.sin(np.pi * np.minimum(u, BLEND) / BLEND))
    ramp = np.where(u < BLEND, blend, v * (u - 0.5 * BLEND))
    return np.where(t <= 0.5, ramp, 1.0 - ramp)[()]


TIME_LAWS: dict[str, TimeLaw] = {
    "quintic": TimeLaw(
        "quintic",
        beta=lambda tau: tau**3 * (6.0 * tau**2 - 15.0 * tau + 10.0),
        alpha=lambda tau: 30.0 * tau**2 * (1.0 - tau) ** 2,
    ),
    "cubic": TimeLaw(
        "cubic",
        beta=lambda tau: tau**2 * (3.0 - 2.0 * tau),
        alpha=lambda tau: 6.0 * tau * (1.0 - tau),
    ),
    "trapezoid": TimeLaw("trapezoid", beta=trapezoid_beta, alpha=trapezoid_alpha),
}


PROFILED = "profiled"
"""The time law shaped for each plan by its limits (:mod:`daemon.control.duration`)."""

LINEAR = TimeLaw("linear", beta=lambda tau: tau, alpha=lambda tau: np.ones_like(np.asarray(tau, dtype=float))[()])
"""``beta = tau``: no plan moves so (it starts at speed), but sampled at ``T = 1`` its demands are
those per unit of ``beta'`` at ``beta = tau`` (:meth:`daemon.controller.VisualController.plan_demands`)."""


def time_law(name: str) -> TimeLaw:
    """The time law called ``name``; ``ValueError`` naming the known ones otherwise."""
    try:
        return TIME_LAWS[name]
    except KeyError:
        raise ValueError(f"unknown time law {name!r}; known: {sorted(TIME_LAWS)}") from None


def tabulated_law(name: str, tau: ArrayLike, alpha: ArrayLike) -> TimeLaw:
    """The time law whose ``alpha`` is linear between the knots ``(tau, alpha)`` (``tau`` from 0 to
    1, increasing), and ``beta`` its exact integral, piecewise quadratic; the knots' ``alpha`` must
    integrate to 1."""
    knots = np.asarray(tau, dtype=float)
    speed = np.asarray(alpha, dtype=float)
    width = np.diff(knots)
    at_knots = np.r_[0.0, np.cumsum(0.5 * (speed[:-1] + speed[1:]) * width)]
    if knots[0] != 0.0 or knots[-1] != 1.0 or np.any(width <= 0.0) or not np.isclose(at_knots[-1], 1.0):
        raise ValueError("a tabulated time law needs increasing knots from 0 to 1 and a speed integrating to 1")

    def beta(t: ArrayLike) -> FloatArray:
        x = np.clip(np.asarray(t, dtype=float), 0.0, 1.0)
        i = np.clip(np.searchsorted(knots, x, side="right") - 1, 0, len(width) - 1)
        u = x - knots[i]
        return np.minimum(at_knots[i] + speed[i] * u + 0.5 * (speed[i + 1] - speed[i]) / width[i] * u * u, 1.0)[()]

    def rate(t: ArrayLike) -> FloatArray:
        return np.interp(np.clip(np.asarray(t, dtype=float), 0.0, 1.0), knots, speed)[()]

    return TimeLaw(name, beta=beta, alpha=rate)


def rotation_2d(theta: float) -> FloatArray:
    """``R(theta)`` in image axes (clockwise on screen for ``theta > 0``, y pointing down)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def affine_in_the_large(initial: Contour, template: Contour) -> FloatArray:
    """``A_T`` (2x2) of (2): least squares on control points, about their centroids (A.6, A.7).

    Control point ``i`` of ``initial`` must be the image of the same object point as control point ``i``
    of ``template`` (homologous points, same count, same start and direction): establishing that
    correspondence is the caller's job, this function does not search for it.
    """
    if initial.n != template.n:
        raise ValueError(f"contours need the same number of control points, got {initial.n} and {template.n}")
    return fit_affine(initial.control_points, template.control_points).A


def polar_2x2(A: ArrayLike) -> tuple[float, FloatArray]:
    """``(theta, S)`` with ``A = R(theta) S``, ``S`` symmetric positive definite, ``theta`` in ``(-pi, pi]``.

    ``R(-theta) A`` is symmetric iff ``tan theta = (a21 - a12) / (a11 + a22)``; of the two roots, ``theta =
    atan2(a21 - a12, a11 + a22)`` gives ``tr S > 0``, and ``det S = det A > 0`` then makes ``S`` positive
    definite. This is the shorter rotation. A half turn (``a21 = a12``, ``a11 + a22 < 0``) is taken as
    ``+pi`` whatever the sign of the zero; just off it, ``theta`` is continuous on each side and jumps from
    ``+pi`` to ``-pi`` across it.
    """
    M = np.asarray(A, dtype=float)
    if M.shape != (2, 2) or not np.all(np.isfinite(M)):
        raise ValueError(f"need a finite 2x2 matrix, got shape {M.shape}")
    det = float(np.linalg.det(M))
    if det <= 0.0:
        raise ValueError(
            f"det A_T = {det:.3g} <= 0: the template is a mirror image or a degenerate view of the "
            "initial contour, no camera motion produces it"
        )
    theta = float(np.arctan2(M[1, 0] - M[0, 1], M[0, 0] + M[1, 1]))
    if theta <= -np.pi:
        theta = float(np.pi)
    S = rotation_2d(-theta) @ M
    return theta, 0.5 * (S + S.T)


class Plan(ABC):
    """A planned path ``A(t)`` from ``I`` to ``A_T`` over ``duration`` seconds; ``t`` is clipped to it."""

    def __init__(self, A_T: ArrayLike, T: float, law: TimeLaw) -> None:
        A = np.array(A_T, dtype=float)
        if A.shape != (2, 2) or not np.all(np.isfinite(A)):
            raise ValueError(f"A_T must be a finite 2x2 matrix, got shape {A.shape}")
        if not (np.isfinite(T) and T > 0.0):
            raise ValueError(f"duration T must be positive and finite, got {T}")
        A.setflags(write=False)
        self._A_T = A
        self._T = float(T)
        self._law = law

    @property
    def A_T(self) -> FloatArray:
        return self._A_T

    @property
    def duration(self) -> float:
        """``T`` in seconds."""
        return self._T

    @property
    def time_law(self) -> TimeLaw:
        return self._law

    def progress(self, t: float) -> tuple[float, float]:
        """``(beta, d beta/dt)`` at time ``t`` (s); ``d beta/dt`` in 1/s."""
        tau = min(max(float(t) / self._T, 0.0), 1.0)
        return self._law.beta(tau), self._law.alpha(tau) / self._T

    @abstractmethod
    def A(self, t: float) -> FloatArray:
        """Planned map ``A(t)`` (2x2) from the initial contour, about its centroid."""

    @abstractmethod
    def M(self, t: float) -> FloatArray:
        """Planned motion matrix ``dA/dt A^-1`` (2x2, 1/s)."""

    def contour(self, initial: Contour, t: float, template: Contour | None = None) -> Contour:
        """The planned contour at ``t``: ``initial`` mapped by ``A(t)`` about its (fixed) centroid.

        With ``template`` (homologous control points), the part of the template's shape that no affine
        map of ``initial`` reaches (perspective, noise: ``template - A_T initial`` about the centroids) is
        blended in with ``beta(t)``, so the plan ends on the template's exact shape and the servo drives
        the camera to the template's view rather than to its affine approximation. The centroid stays
        that of ``initial`` either way; ``M(t)`` is unchanged.
        """
        planned = initial.transformed(self.A(t))
        if template is None:
            return planned
        if template.n != initial.n:
            raise ValueError(f"contours need the same number of control points, got {initial.n} and {template.n}")
        X0 = initial.control_points - initial.centroid()
        residual = template.control_points - template.centroid() - X0 @ self._A_T.T
        return Contour(planned.control_points + self.progress(t)[0] * residual)

    def invariants(self, t: float) -> FloatArray:
        """Planned ``(div, curl, def1, def2)`` (1/s) at ``t``."""
        return invariants_of(self.M(t))


class PaperPlan(Plan):
    """The paper's law: ``A(t) = I + beta (A_T - I)``, ``M`` in the closed form (11).

    With ``B = A_T - I``, ``dA/dt = beta' B`` (``beta' = alpha / T``). Cayley-Hamilton for a 2x2 matrix
    gives ``A^-1 = (tr A I - A) / det A`` and ``B^2 = Delta B - Gamma I``, where ``Delta = tr B = tr A_T - 2``
    and ``Gamma = det B = det A_T - tr A_T + 1``. Then ``tr A = 2 + beta Delta``,
    ``det A = 1 + beta Delta + beta^2 Gamma`` and

        B (tr A I - A) = (1 + beta Delta) B - beta B^2 = B + beta Gamma I = A_T + (beta Gamma - 1) I,

    so ``M = alpha [A_T + (beta Gamma - 1) I] / (T (beta^2 Gamma + beta Delta + 1))``: (11) with ``alpha``
    multiplying the whole bracket (as printed it reads as if only ``A_T``, which would make ``M(0) = -I/T``).
    ``A(t)`` is a polynomial in ``A_T``, so ``M`` also equals ``A^-1 dA/dt``.

    The path must stay invertible: ``det A`` is the quadratic above in ``beta``, and it reaches 0 on
    ``[0, 1]`` for e.g. a half-turn roll; such an ``A_T`` is refused.
    """

    def __init__(self, A_T: ArrayLike, T: float, law: TimeLaw) -> None:
        super().__init__(A_T, T, law)
        tr = float(np.trace(self._A_T))
        self._delta = tr - 2.0
        self._gamma = float(np.linalg.det(self._A_T)) - tr + 1.0
        if self.min_det() <= 0.0:
            raise ValueError(
                f"the straight-line path I + beta (A_T - I) becomes singular (min det {self.min_det():.3g}); "
                "use the 'decomposed' law"
            )

    def _det(self, beta: float) -> float:
        return beta * beta * self._gamma + beta * self._delta + 1.0

    def min_det(self) -> float:
        """Smallest ``det A(t)`` over the path (the contour's smallest relative area)."""
        candidates = [0.0, 1.0]
        if self._gamma != 0.0:
            vertex = -self._delta / (2.0 * self._gamma)
            if 0.0 < vertex < 1.0:
                candidates.append(vertex)
        return min(self._det(b) for b in candidates)

    def A(self, t: float) -> FloatArray:
        beta, _ = self.progress(t)
        return np.eye(2) + beta * (self._A_T - np.eye(2))

    def M(self, t: float) -> FloatArray:
        beta, rate = self.progress(t)
        return rate * (self._A_T + (beta * self._gamma - 1.0) * np.eye(2)) / self._det(beta)


class DecomposedPlan(Plan):
    """Rotation and stretch interpolated apart: ``A(t) = R(beta theta) expm(beta L)``, ``L = log S``.

    ``A_T = R(theta) S`` by :func:`polar_2x2` (``det A_T > 0`` required, ``theta`` the shorter rotation,
    a half turn taken as ``+pi``). With ``S = V diag(s) V^T``, ``expm(beta L) = V diag(s^beta) V^T``.
    Since ``L`` commutes with ``expm(beta L)``, ``d/dt expm(beta L) = beta' L expm(beta L)``, and
    ``dR(beta theta)/dt = beta' theta J R``; with ``J`` commuting with ``R``,

        M = dA/dt A^-1 = beta' (theta J + R(beta theta) L R(beta theta)^T),   beta' = alpha / T.

    ``tr M = beta' tr L``: a pure roll (``S = I``) keeps the area, ``det A(t) = 1``.
    """

    def __init__(self, A_T: ArrayLike, T: float, law: TimeLaw) -> None:
        super().__init__(A_T, T, law)
        self._theta, S = polar_2x2(self._A_T)
        s, self._V = np.linalg.eigh(S)
        self._s = s
        self._L = self._V @ np.diag(np.log(s)) @ self._V.T
        self._S = S

    @property
    def theta(self) -> float:
        """Rotation of ``A_T`` (rad, in ``(-pi, pi]``)."""
        return self._theta

    @property
    def S(self) -> FloatArray:
        """Symmetric positive definite stretch of ``A_T = R(theta) S``."""
        return self._S

    def A(self, t: float) -> FloatArray:
        beta, _ = self.progress(t)
        stretch = self._V @ np.diag(self._s**beta) @ self._V.T
        return rotation_2d(beta * self._theta) @ stretch

    def M(self, t: float) -> FloatArray:
        beta, rate = self.progress(t)
        R = rotation_2d(beta * self._theta)
        return rate * (self._theta * J + R @ self._L @ R.T)


PLANS: dict[str, type[Plan]] = {"paper": PaperPlan, "decomposed": DecomposedPlan}


def make_plan(name: str, A_T: ArrayLike, T: float, law: str | TimeLaw = "quintic") -> Plan:
    """The plan ``name`` (``"paper"`` or ``"decomposed"``) from ``I`` to ``A_T`` in ``T`` seconds, with
    the time law ``law`` (one of :data:`TIME_LAWS` by name, or a law made for it)."""
    try:
        cls = PLANS[name]
    except KeyError:
        raise ValueError(f"unknown plan {name!r}; known: {sorted(PLANS)}") from None
    return cls(A_T, T, time_law(law) if isinstance(law, str) else law)
