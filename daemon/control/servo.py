"""The servo law of paper 2.2: planned shape change plus integral shape feedback plus centroid feedback.

Each cycle the law compares the tracked contour with the planned one, adds the resulting correction
``M_servo`` to the planner's feed-forward ``M_plan``, and turns the four invariants of the sum into a
camera twist by inverting (6) to (8) (:func:`daemon.control.geometry.twist_from_invariants`, fixation
rotations (5) included). Centroid feedback on ``(Wx, Wy)`` then holds fixation against the errors of
(5) (wrong ``d``, perspective, the arm's response).

Frames and signs are those of :mod:`protocol.frames`: twist ``(V, W)`` of the camera in its own frame,
image x right, y down, pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from daemon.control.geometry import DEFAULT_SLANT_DAMPING, twist_from_invariants
from daemon.vision.affine import fit_affine, invariants_of
from protocol.contour import Contour

FloatArray = NDArray[np.float64]


def servo_matrix(current: Contour, planned: Contour, gain: float) -> FloatArray:
    """``M_servo = gain (dA - I)`` (2x2, 1/s), ``dA`` the affine map taking ``current`` onto ``planned``.

    ``dA`` is the least-squares fit on homologous control points about their centroids (A.5 to A.7),
    so the centroid error is left to the centroid feedback. Why "integral": the contour moves as
    ``dx/dt = M x``, so the shape error ``dA - I`` between where the contour is and where the plan
    wants it is, to first order, the time integral of the difference between planned and achieved
    ``M``. Feeding it back is integral action on the velocity command: a persistent velocity error
    (from wrong ``p, q, d`` or the arm) accumulates into a shape error until it is compensated.
    ``gain`` (1/s) is the inverse time constant of the correction.
    """
    if current.n != planned.n:
        raise ValueError(f"contours need the same number of control points, got {current.n} and {planned.n}")
    dA = fit_affine(current.control_points, planned.control_points).A
    return gain * (dA - np.eye(2))


def centroid_rates(error_px: ArrayLike, gain: float, f_guess: float) -> FloatArray:
    """``(Wx, Wy, 0)`` (rad/s) that pull the centroid back by ``-gain * error_px`` (pixels/s).

    About the principal point the centroid moves as ``f (-Vx/d - Wy, -Vy/d + Wx)`` pixels/s
    (:mod:`daemon.control.geometry`, first order). Added rotations ``dWy = gain e_x / f`` and
    ``dWx = -gain e_y / f`` therefore give ``de/dt = -gain e``. ``f_guess`` (pixels) only scales the
    gain, so a rough value will do.
    """
    ex, ey = np.asarray(error_px, dtype=float)
    return np.array([-gain * ey / f_guess, gain * ex / f_guess, 0.0])


@dataclass(frozen=True, slots=True)
class ServoConfig:
    """Gains and limits of the servo law.

    ``servo_gain`` (1/s) scales the shape feedback, ``centroid_gain`` (1/s) the fixation feedback;
    ``f_guess`` is a rough focal length (pixels); ``slant_damping`` damps the inversion of (8) near a
    fronto-parallel plane (a depth gradient); ``max_linear_speed`` (m/s) and ``max_angular_speed``
    (rad/s) bound ``|V|`` and ``|W|``. ``perspective_weight`` weighs the perspective terms against (8)
    when a projective tracker provides them (:func:`daemon.control.geometry.twist_from_invariants`);
    ``crossing_perspective_weight`` replaces it for a task whose goal lies across, or near, the
    object's normal, where (8) fails or points to the goal's mirror image. ``perspective_gain``
    (1/s) scales the feedback on the perspective terms: they come from the contour's second-order
    displacements and jitter more than its affine part: at the shape feedback's gain the camera
    chases that jitter near far goals, so it runs at half of it by default.

    ``settle_gain``, ``settle_perspective_gain`` and ``settle_centroid_gain`` (1/s) replace
    ``servo_gain``, ``perspective_gain`` and ``centroid_gain`` once the plan has ended
    (:attr:`daemon.controller.PlanPoint.settling`): what is left then is only the plan's following
    error, to be removed as fast as the loop allows. The sim's loop has no cycle of delay (the
    image is taken at the cycle's time, the joints reach the commanded rates within the cycle), so
    ``gain * period`` may approach 1 before the error overshoots; 6/s is 0.6 a cycle at 10 Hz, room
    for a plane estimate off by 40 percent. The centroid's loop gain is ``centroid_gain`` times
    ``f / f_guess``: 309 / 500 with the sim's camera, so at 6/s the fixation error fell by only a
    third a cycle (3.7/s), the slowest part of the settling; 8/s makes it 4.9/s there, and 0.8 a
    cycle at 10 Hz for a camera whose focal length is ``f_guess`` (10/s settled no faster than
    8/s on the sweep). On the sweep (29 pairs, 10 Hz) the settling after the plan fell from 1.7 s
    median (5.8 s worst) at the plan's gains to 1.3 s (3.3 s) with the shape and perspective
    settle gains, and to 1.2 s (2.8 s) with the centroid's too. The same gains
    throughout the plan do not: shape gain 4 lost one pair to the joint-limit gate and one to the
    runaway watch (the feedback fighting a fast plan at the speed limits), perspective gain 2 with
    it a third to a lost contour, and centroid gain 10 one to the runaway watch. The perspective
    settle gain is 3/s: behind the shorter trapezoid plan, the goals near the object's normal are
    sensitive to it (the perspective terms are a weak signal there, and the plane estimate may be on
    the wrong side of the normal at the plan's end): at 4/s pair 23 ran away from the plan after its
    end, at 1.5 and 2 pair 24 did, and at 1 pair 24 crept in for 22 s; 3 holds both.

    The settle gains take over from the plan's linearly over ``settle_blend`` s after the plan's end
    (:attr:`daemon.controller.PlanPoint.settling` is their weight). Switched at once, the gains
    stepped the command of a plan ending a few pixels ahead of the camera: at 30 Hz sweep pair 23
    (5.3 px behind) went from 0.09 to 0.25 m/s in a cycle and ran away from its goal. Blended over
    0.5 s it holds, and so does the second set's pair 5, which had crept in at 0.07 px and timed out
    (the sweep at 10 Hz 29 of 29, at 30 Hz 29, the second set 25, the printed scene taught on a plain
    table 27; 0.3 s held one fewer there).
    """

    servo_gain: float = 2.0
    centroid_gain: float = 6.0
    f_guess: float = 500.0
    slant_damping: float = float(DEFAULT_SLANT_DAMPING)
    max_linear_speed: float = 0.25
    max_angular_speed: float = 1.0
    perspective_weight: float = 2.0
    crossing_perspective_weight: float = 10.0
    perspective_gain: float = 1.0
    settle_gain: float = 6.0
    settle_perspective_gain: float = 3.0
    settle_centroid_gain: float = 8.0
    settle_blend: float = 0.5

    def __post_init__(self) -> None:
        for name in ("servo_gain", "centroid_gain", "slant_damping", "perspective_weight", "crossing_perspective_weight",
                     "perspective_gain", "settle_gain", "settle_perspective_gain", "settle_centroid_gain",
                     "settle_blend"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {getattr(self, name)}")
        for name in ("f_guess", "max_linear_speed", "max_angular_speed"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {getattr(self, name)}")


@dataclass(frozen=True, slots=True)
class PerspectiveTarget:
    """Where the contour's perspective terms are and should be (a projective tracker's ``h``).

    ``h`` and ``h_planned`` (2,) are relative to the template, per rms radius ``rho_px`` (pixels);
    ``dh_planned`` (2,) is the plan's rate (1/s).
    """

    h: FloatArray
    h_planned: FloatArray
    dh_planned: FloatArray
    rho_px: float
    weight: float | None = None
    """Weight of perspective against (8) for this task; None takes :attr:`ServoConfig.perspective_weight`."""


@dataclass(frozen=True, slots=True)
class ServoOutput:
    """One cycle's command: twist ``V`` (m/s), ``W`` (rad/s) in the camera frame, and its parts.

    Invariants are ``(div, curl, def1, def2)`` in 1/s, before saturation; ``scale`` in ``(0, 1]`` is
    the factor the whole twist was multiplied by to respect the speed limits (1 when unsaturated).
    """

    V: FloatArray
    W: FloatArray
    invariants_planned: FloatArray
    invariants_servo: FloatArray
    invariants_total: FloatArray
    scale: float


class ServoLaw:
    """``command()`` turns the tracked contour, the plan and the plane estimate into a camera twist."""

    def __init__(self, config: ServoConfig | None = None) -> None:
        self.config = ServoConfig() if config is None else config

    def command(
        self,
        current: Contour,
        planned: Contour,
        M_plan: ArrayLike,
        plane: tuple[float, float, float],
        centroid_target: ArrayLike,
        perspective: PerspectiveTarget | None = None,
        settling: float = 0.0,
        feedback: float = 1.0,
    ) -> ServoOutput:
        """The twist for this cycle.

        ``current``: tracked contour; ``planned``: the plan's contour now (homologous control points);
        ``M_plan``: the plan's motion matrix now (2x2, 1/s); ``plane``: estimate ``(p, q, d)`` of
        ``Z = pX + qY + d`` (d in metres); ``centroid_target``: where the centroid should be (pixels).
        ``perspective``, from a projective tracker, adds the same feed-forward plus integral feedback
        on the perspective terms, which steer the lateral translation where (8) cannot: near a
        fronto-parallel plane, and against poses whose affine image matches the plan's but whose
        perspective does not. ``settling`` in ``[0, 1]`` is how far the settle gains have taken over
        from the plan's (1: the plan has ended ``settle_blend`` s ago or more).
        ``feedback`` scales the shape and perspective gains (a contour that jitters more than the
        settle tolerance, :func:`daemon.activities.settle_gains`).

        The twist is saturated by one common factor for ``V`` and ``W``, so that its direction, and with
        it the fixation relation (5) between ``V`` and ``(Wx, Wy)``, is kept.
        """
        cfg = self.config
        p, q, d = (float(v) for v in plane)
        M_p = np.asarray(M_plan, dtype=float)
        w = float(np.clip(settling, 0.0, 1.0))
        gain, perspective_gain, centroid_gain = (
            following + w * (settle - following) for following, settle in (
                (cfg.servo_gain, cfg.settle_gain), (cfg.perspective_gain, cfg.settle_perspective_gain),
                (cfg.centroid_gain, cfg.settle_centroid_gain)))
        gain, perspective_gain = gain * feedback, perspective_gain * feedback
        M_s = servo_matrix(current, planned, gain)
        inv_total = invariants_of(M_p + M_s)
        steer = None
        if perspective is not None:
            dh = perspective.dh_planned - perspective_gain * (perspective.h - perspective.h_planned)
            weight = cfg.perspective_weight if perspective.weight is None else perspective.weight
            steer = (dh, perspective.rho_px / cfg.f_guess, weight)
        V, W = twist_from_invariants(inv_total, p, q, d, cfg.slant_damping, steer)
        error = current.centroid() - np.asarray(centroid_target, dtype=float)
        W = W + centroid_rates(error, centroid_gain, cfg.f_guess)
        speed_v = float(np.linalg.norm(V))
        speed_w = float(np.linalg.norm(W))
        scale = 1.0
        if speed_v > cfg.max_linear_speed:
            scale = cfg.max_linear_speed / speed_v
        if speed_w > cfg.max_angular_speed:
            scale = min(scale, cfg.max_angular_speed / speed_w)
        return ServoOutput(
            V=scale * V,
            W=scale * W,
            invariants_planned=invariants_of(M_p),
            invariants_servo=invariants_of(M_s),
            invariants_total=inv_total,
            scale=scale,
        )
