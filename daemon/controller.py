"""One cycle of the paper's control loop (Fig. 2), free of I/O: edges and joints in, joint rates out.

Per cycle: the tracker folds in the edges found around its predicted contour; the change of the
contour since the last cycle gives the measured invariants, which the plane estimator filters
against the camera twist the arm actually made; the plan gives the desired contour and ``M_plan``;
the servo law turns plan plus feedback into a camera twist; resolved-rate control turns that into
joint velocities. The daemon's loop (:mod:`daemon.service`) feeds this from the drivers, through the
activities of :mod:`daemon.activities`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import expm

from daemon.control.duration import DemandProfile
from daemon.control.estimator import EstimatorConfig, PlaneEstimate, PlaneEstimator, interval_invariants
from daemon.control.geometry import motion_matrix_from_twist, plane_rates
from daemon.control.kinematics import ArmKinematics
from daemon.control.planner import LINEAR, Plan, polar_2x2, rotation_2d
from daemon.control.rmrc import RateControlConfig, RateInfo, ResolvedRateController, damped_pinv
from daemon.control.servo import PerspectiveTarget, ServoConfig, ServoLaw
from daemon.vision.affine import fit_affine
from daemon.vision.appearance import Appearance
from daemon.vision.appearance_edges import AppearanceEdges
from daemon.vision.tracker import AffineTracker, TrackerConfig, TrackResult, state_of
from drivers.base import EdgeReport
from drivers.edges import Edges
from protocol.contour import Contour, Samples

FloatArray = NDArray[np.float64]

_MIN_INTERVAL = 1e-3
"""Shortest time (s) between two observations over which a motion is measured."""


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    """Everything the cycle needs to know that is not measured.

    Defaults chosen on the simulated sweep: the projective shape space (it tells a goal from its
    mirror image across the object's normal, which the affine one cannot), a tracker inertia of 5 (planned motions accelerate the
    contour by a few px/s^2, and a stiffer contour jitters less, jitter the servo turns into motion), and
    plane updates only while the camera translates at 3 percent of its distance per second or more
    (below, at rest on the goal, the invariants are the loop's own noise fed back, which biases p, q).
    """

    period: float = 0.1
    tracker: TrackerConfig = field(default_factory=lambda: TrackerConfig(n_samples=80, inertia=5.0, projective=True))
    servo: ServoConfig = field(default_factory=ServoConfig)
    rates: RateControlConfig = field(default_factory=RateControlConfig)
    estimator: EstimatorConfig = field(default_factory=lambda: EstimatorConfig(min_translation_rate=0.03))
    edges: Literal["auto", "gradient", "appearance"] = "auto"
    """``appearance``: where the host has the frame, edges chosen by each sample's profile across
    the outline (:mod:`daemon.vision.profiles`) and anchored by the template's print if it has one
    (:func:`daemon.vision.appearance.anchored`); ``gradient``: the nearest strong gradient, as the
    boards search; ``auto``: appearance for a template with a print, else the gradient."""


@dataclass(frozen=True, slots=True)
class CycleOutput:
    """What one cycle decided, and what it saw, for logs, plots and state messages."""

    t: float
    track: TrackResult
    qdot: FloatArray
    V: FloatArray
    W: FloatArray
    invariants_planned: FloatArray
    invariants_measured: FloatArray
    plane: PlaneEstimate
    rates: RateInfo
    shape_error_px: float
    planned: Contour | None = None
    """The contour the plan (or the held view) wanted this cycle."""
    speed_scale: float = 1.0
    """The factor the camera's speed caps and the joints' rate bounds took the command down by (1: none)."""


@dataclass(frozen=True, slots=True)
class PlanPoint:
    """What the task wants now: the contour, its motion matrix ``M`` (1/s), and, for a projective
    tracker, the perspective terms ``h`` and their rate ``dh`` (1/s)."""

    contour: Contour
    M: FloatArray
    h: FloatArray
    dh: FloatArray
    perspective_weight: float | None = None
    settling: float = 0.0
    """How far the servo's settle gains have taken over from the plan's (:class:`~daemon.control.servo.ServoConfig`):
    0 until the plan ends, 1 from ``settle_blend`` s after."""
    feedback: float = 1.0
    """The factor on the shape and perspective feedback gains: under 1 where a contour at rest after
    the plan jitters more than the settle tolerance (:func:`daemon.activities.settle_gains`)."""


def shape_error_px(current: Contour, goal: Contour) -> float:
    """RMS distance (pixels) between homologous control points of two contours."""
    return float(np.sqrt(np.mean(np.sum((current.control_points - goal.control_points) ** 2, axis=1))))


class VisualController:
    """The per-cycle controller for one camera on one arm.

    ``kinematics`` and ``fTc`` are what the controller *believes* (the URDF model and the hand-eye
    transform, which may be off); nothing here needs the true camera intrinsics except a rough focal
    length in the servo configuration.
    """

    def __init__(
        self, template: Contour, kinematics: ArmKinematics, fTc: ArrayLike, config: ControllerConfig = ControllerConfig(),
        appearance: Appearance | None = None, taught_profiles: FloatArray | None = None,
    ) -> None:
        self.config = config
        self.template = template
        self.goal = template
        """The contour the task must reach: the template when positioning, the held view when tracking."""
        self.tracker = AffineTracker(template, config.tracker)
        self.kinematics = kinematics
        self.fTc = np.asarray(fTc, dtype=float)
        self.rate_control = ResolvedRateController(kinematics, self.fTc, config.rates)
        self.servo = ServoLaw(config.servo)
        self.estimator: PlaneEstimator | None = None
        self.provisional_plane: PlaneEstimate | None = None
        """What :meth:`commanded_motion` assumes while there is no estimate yet (a calibration's guess)."""
        self._previous: Contour | None = None
        self._q_previous: FloatArray | None = None
        self._t_previous = 0.0
        self._appearance_edges: AppearanceEdges | None = None
        self.taught_profiles = taught_profiles
        """The template's profiles across the outline, as taught (:class:`daemon.templates.Template`)."""
        self.appearance = appearance
        """The template's print, if it has one: found in every frame, it anchors the edges."""
        self._crossing = False

    def lock_on(self, contour: Contour, q: ArrayLike, t: float) -> None:
        """Start tracking from ``contour`` (an affine image of the template) at joints ``q``, time ``t`` (s)."""
        self.tracker.reset(contour)
        by_appearance = self.config.edges == "appearance" or (self.config.edges == "auto" and self.appearance is not None)
        self._appearance_edges = (AppearanceEdges(self.template, self.appearance, self.taught_profiles,
                                                  self.config.tracker.edge) if by_appearance else None)
        self._previous = self.tracker.contour
        self._q_previous = np.asarray(q, dtype=float).copy()
        self._t_previous = float(t)

    @property
    def locked(self) -> bool:
        """Whether a contour is being tracked (:meth:`lock_on` was called and :meth:`unlock` was not since)."""
        return self._previous is not None

    def unlock(self) -> None:
        """Stop tracking: the view is about to change without vision (a joint move), or was lost."""
        self._previous = None
        self._q_previous = None

    def set_hand_eye(self, fTc: ArrayLike) -> None:
        """Believe the camera mount ``fTc`` from now on (a hand-eye check measured it)."""
        self.fTc = np.asarray(fTc, dtype=float)
        self.rate_control = ResolvedRateController(self.kinematics, self.fTc, self.config.rates)

    def set_plane(self, estimate: PlaneEstimate) -> None:
        """Start (or restart) the plane estimator from ``estimate``."""
        self.estimator = PlaneEstimator(estimate, config=self.config.estimator)

    def predict_samples(self, t: float, q: ArrayLike | None = None, qdot: ArrayLike | None = None) -> Samples:
        """Advance the tracker to time ``t`` (s) and return the samples to search edges around.

        With the joints ``q`` and their rates ``qdot`` read at ``t`` (the rates the arm held since
        the last cycle), the image motion they make (:meth:`commanded_motion`) is fed into the
        prediction. This is what crosses the link to a frame-grabber board that searches on board.
        """
        dt = max(0.0, t - self._t_previous)
        known = None if q is None or qdot is None else self.commanded_motion(q, qdot, dt)
        self.tracker.predict(dt, known)
        return self.tracker.samples()

    def commanded_motion(self, q: ArrayLike, qdot: ArrayLike, dt: float) -> FloatArray | None:
        """The change of the tracker's shape state over ``dt`` that the camera twist of ``qdot`` at
        ``q`` makes, to first order of the plane estimate: the contour's linear part moves by
        ``expm(M dt)`` (:func:`~daemon.control.geometry.motion_matrix_from_twist`) and its centroid at
        ``f (-Vx/d - Wy, -Vy/d + Wx)`` (``f`` the servo's rough guess; fixation keeps that small).
        None without a plane estimate (or, before there is one, :attr:`provisional_plane`)."""
        plane = self.estimator.estimate if self.estimator is not None else self.provisional_plane
        if plane is None or dt <= 0.0:
            return None
        xi = self.kinematics.camera_jacobian(np.asarray(q, dtype=float), self.fTc) @ np.asarray(qdot, dtype=float)
        V, W = xi[:3], xi[3:]
        M = motion_matrix_from_twist(V, W, plane.p, plane.q, plane.d)
        f = self.config.servo.f_guess
        centroid_rate = f * np.array([-V[0] / plane.d - W[1], -V[1] / plane.d + W[0]])
        A, t = self.tracker.affine
        change = state_of(expm(M * dt) @ A, t + centroid_rate * dt) - state_of(A, t)
        return np.concatenate([change, np.zeros(self.tracker.space.dim - len(change))])

    def camera_twist(self, q0: ArrayLike, q1: ArrayLike, dt: float) -> tuple[FloatArray, FloatArray]:
        """The camera twist (camera frame) the arm made between two joint readings ``dt`` apart."""
        q0 = np.asarray(q0, dtype=float)
        q1 = np.asarray(q1, dtype=float)
        J = self.kinematics.camera_jacobian(0.5 * (q0 + q1), self.fTc)
        xi = J @ (q1 - q0) / dt
        return xi[:3], xi[3:]

    def correspond(self, report: EdgeReport, samples: Samples) -> Edges:
        """The edges to track with: the report's, or, where the host searched a frame and
        :attr:`ControllerConfig.edges` asks for appearance, those of :class:`AppearanceEdges`."""
        if report.frame is None or self._appearance_edges is None:
            return report.edges
        return self._appearance_edges.edges(report.frame.image, samples, lambda: report.edges, self.tracker.homography)

    def learn_appearance(self, report: EdgeReport, samples: Samples, edges: Edges) -> None:
        """After an update: learn or adapt the profiles across the outline (:meth:`AppearanceEdges.learn`)."""
        if report.frame is not None and self._appearance_edges is not None:
            self._appearance_edges.learn(report.frame.image, self.tracker.samples(), samples, edges)

    def observe(self, edges: Edges, q: ArrayLike, t: float) -> tuple[TrackResult, FloatArray]:
        """Fold edges into the tracker and the measured motion into the plane estimate.

        ``q`` and ``t`` are the joints and the time the edges were searched at. Returns the track
        result and the invariants (1/s) measured since the last cycle, NaN where there is nothing to
        measure: the track is lost, no time has passed, or the change is not a camera motion (a flip).
        Time steps come from the clock, so a late cycle is measured over the time it really took.
        """
        if self._previous is None or self._q_previous is None:
            raise RuntimeError("lock_on() first")
        dt = t - self._t_previous
        q = np.asarray(q, dtype=float)
        result = self.tracker.update(edges)
        measured = np.full(4, np.nan)
        if not result.lost and dt >= _MIN_INTERVAL:
            try:
                change = fit_affine(self._previous.control_points, result.contour.control_points).A
                measured = interval_invariants(change, dt)
            except ValueError:  # degenerate or flipping fit: a tracker glitch, not a motion
                pass
            V, W = self.camera_twist(self._q_previous, q, dt)
            if self.estimator is not None:
                self.estimator.predict(V, W, dt)
                if np.all(np.isfinite(measured)):
                    self.estimator.update(measured, V, W, interval=dt)  # skips what the motion cannot inform
        self._previous = result.contour
        self._q_previous = q.copy()
        self._t_previous = float(t)
        return result, measured

    def command(self, t: float, result: TrackResult, measured: FloatArray, q: ArrayLike, want: PlanPoint) -> CycleOutput:
        """Twist and joint rates that move the tracked contour towards ``want``.

        ``want`` is what the plan (or the held view) asks for now; the reported shape error is
        measured against :attr:`goal` of the task.
        """
        if self.estimator is None:
            raise RuntimeError("set_plane() first: the control law needs an estimate of p, q, d")
        plane = self.estimator.estimate
        h = self.tracker.perspective
        perspective = (
            None
            if h is None
            else PerspectiveTarget(h, want.h, want.dh, self._perspective_radius(), want.perspective_weight)
        )
        out = self.servo.command(
            result.contour, want.contour, want.M, (plane.p, plane.q, plane.d), want.contour.centroid(), perspective,
            want.settling, want.feedback,
        )
        qdot, info = self.rate_control.joint_velocities(q, out.V, out.W)
        return CycleOutput(
            t=t,
            track=result,
            qdot=qdot,
            V=out.V,
            W=out.W,
            invariants_planned=out.invariants_planned,
            invariants_measured=measured,
            plane=plane,
            rates=info,
            shape_error_px=shape_error_px(result.contour, self.goal),
            planned=want.contour,
            speed_scale=out.scale * info.scale,
        )

    def _perspective_radius(self) -> float:
        """The rms radius (px) that scales the perspective terms now: the template's, times the scale
        of the current contour relative to it (``h`` is per template radius, the image's perspective
        per image radius)."""
        A, _ = self.tracker.affine
        return self.tracker.space.rms_radius * float(np.sqrt(abs(np.linalg.det(A))))

    def begin_plan(self, h_initial: FloatArray | None) -> bool:
        """Decide how the coming plan steers: mostly by perspective if it crosses the object's normal
        (:meth:`crosses_normal`), else by (8) and perspective together. Returns whether it crosses."""
        self._crossing = h_initial is not None and self.crosses_normal(h_initial)
        return self._crossing

    def crosses_normal(self, h_initial: FloatArray) -> bool:
        """Whether the goal's view lies across the object's normal from the current one.

        To first order lateral motion changes ``h`` as ``k`` times the plane's gradient (``dh/dt =
        -k V / d`` while ``d(p, q)/dt = -V / d`` under fixation), so the goal's gradient is about
        ``(p, q) - h / k`` (``h`` relative to the goal's template, ``k = rho / f`` with ``rho`` the
        current contour's radius, :meth:`_perspective_radius`). When it points clearly against the
        current one, the path crosses the normal, where (8) is singular and the affine contour cannot
        tell the goal from its mirror image. "Clearly": its component along the current gradient is
        below minus half of it, since ``f`` is only a rough guess and a goal on the same side at a
        smaller slant must not be taken for one across.

        ``h`` is measured along the goal template's axes, ``(p, q)`` along the current image's: the
        two differ by the rotation of the contour's affine part ``A`` (its polar decomposition: the
        camera's roll from the goal's), so ``h`` is turned by it first; a mirrored ``A`` (``det A <=
        0``) has no such rotation and no plan (``ValueError``). Without the turn, the second sweep set's pair 7,
        rolled 53 degrees from its goal, read the goal on the same side when it lay across, and the
        servo ran to the mirror image (pair 25 likewise, into a singularity); with it that set holds 29
        of 29 at 10 Hz, against 27.
        """
        if self.estimator is None:
            return False
        g = np.array([self.estimator.estimate.p, self.estimator.estimate.q])
        k = self._perspective_radius() / self.config.servo.f_guess
        theta, _ = polar_2x2(self.tracker.affine[0])
        g_goal = g - rotation_2d(theta) @ np.asarray(h_initial, dtype=float) / k
        return bool(g @ g_goal < -0.5 * (g @ g))

    def plan_step(self, plan: Plan, initial: Contour, h_initial: FloatArray, t: float) -> PlanPoint:
        """What the plan wants at plan time ``t`` (seconds since the plan started).

        The planned shape ends on the goal's exact shape (perspective residual blended in); its
        centroid, and the perspective terms from ``h_initial`` to the goal's (zero: the goal is the
        template), move along the same time law, so that fixation ends where the goal was taught.

        A crossing plan's perspective weight falls with the same law, from
        :attr:`~daemon.control.servo.ServoConfig.crossing_perspective_weight` to the usual
        ``perspective_weight``: perspective must steer across the normal, where (8) is singular, but
        on the goal's side (8) is well conditioned and ``h`` is a weak signal (a lateral centimetre
        changes it by ``k / d``, 0.0015 for the L at 0.6 m, against a jitter of 0.004 at rest). Held
        at the crossing weight, the servo chases that jitter: 2 cm/s of lateral motion at the goal,
        the orientation wandering between 0.8 and 3.2 degrees and the shape error stuck near 0.65 px.
        """
        beta, rate = plan.progress(t)
        shape = plan.contour(initial, t, template=self.goal)
        shift = beta * (self.goal.centroid() - initial.centroid())
        servo = self.config.servo
        weight = (
            servo.crossing_perspective_weight + beta * (servo.perspective_weight - servo.crossing_perspective_weight)
            if self._crossing
            else None
        )
        after = t - plan.duration
        settling = 0.0 if after < 0.0 else 1.0 if servo.settle_blend <= 0.0 else min(1.0, after / servo.settle_blend)
        return PlanPoint(
            Contour(shape.control_points + shift), plan.M(t), (1.0 - beta) * h_initial, -rate * h_initial, weight,
            settling,
        )

    def plan_demands(self, unit: Plan, initial: Contour, h_initial: FloatArray, samples: int = 50) -> DemandProfile:
        """The demands of ``unit`` along its path from the joints last observed, for
        :func:`daemon.control.duration.shortest_duration`. ``unit`` is the plan at ``T = 1`` with the
        time law :data:`~daemon.control.planner.LINEAR` (``beta = tau``), so that what it asks at
        ``tau`` is what the plan asks per unit of ``beta'`` at ``beta = tau``; ``samples`` steps of
        it. Measured: the fastest control point of the planned contour (finite differences, the
        faster of the two steps about each sample), and the feed-forward twist (the servo's command
        on a contour exactly on the plan) with the joint rates the damped inverse (14) at the
        current joints makes of it. The twist is the plan's only: the feedback's share is the
        headroom the duration leaves.

        The twist at each step is inverted through (6) to (8) from the plane as the plan carries it
        there (:func:`~daemon.control.geometry.plane_rates` under the twist of the steps before,
        from the current estimate), as the servo will invert it from an estimator that follows the
        camera: judged from the start's plane throughout, a plan from a small slant to a large one
        asks at its end for the lateral speed the start's small slant would need (pair 13 of the
        sweep: 16.6 s of plan bound by a speed the run never reached). Each sample counts the smaller
        of the two judgements, the start's plane and the carried one: carried alone, from an estimate
        40 percent off, a path passing near the object's normal (pairs 2 and 5: from slant 49 to 23)
        has a small slant mid-plan and asks there for lateral speeds that doubled the plan (6.0 to
        13.5 s) while the runs made the shorter plan within the limits. The joints are judged at the
        start only: carried along the plan from a poor plane estimate, they drift to poses no run
        visits."""
        if self.estimator is None or self._q_previous is None:
            raise RuntimeError("lock_on() and set_plane() first")
        if unit.duration != 1.0 or unit.time_law.name != LINEAR.name:
            raise ValueError("plan_demands() samples the plan at T = 1 with the linear time law")
        plane = self.estimator.estimate.as_array()
        J = self.kinematics.camera_jacobian(self._q_previous, self.fTc)
        K, _ = damped_pinv(J, self.config.rates.eps, self.config.rates.lambda_max)
        rated = self.rate_control.qdot_max
        taus = np.linspace(0.0, 1.0, samples + 1)
        points = [self.plan_step(unit, initial, h_initial, tau) for tau in taus]
        Q = np.array([pt.contour.control_points for pt in points])
        steps = np.max(np.linalg.norm(np.diff(Q, axis=0), axis=2), axis=1) * samples
        image = np.maximum(np.r_[steps[0], steps], np.r_[steps, steps[-1]])
        rho = self._perspective_radius()
        start = plane.copy()
        demands = np.zeros((samples + 1, 3))
        for k, (tau, pt) in enumerate(zip(taus, points)):
            perspective = None if self.tracker.perspective is None else \
                PerspectiveTarget(pt.h, pt.h, pt.dh, rho, pt.perspective_weight)
            judged = []
            for p, q, d in (start, plane):
                out = self.servo.command(pt.contour, pt.contour, pt.M, (p, q, d), pt.contour.centroid(),
                                         perspective)
                xi = np.r_[out.V, out.W] / out.scale
                judged.append((xi, float(np.linalg.norm(xi[:3])), float(np.linalg.norm(xi[3:])),
                               float(np.max(np.abs(K @ xi) / rated))))
            demands[k] = [min(j[m] for j in judged) for m in (1, 2, 3)]
            if tau < 1.0:
                mid = self.plan_step(unit, initial, h_initial, tau + 0.5 / samples)
                plane = self._carried(plane, judged[1][0], mid, rho, 1.0 / samples)
        return DemandProfile(beta=taus, image_px=image, linear=demands[:, 0], angular=demands[:, 1],
                             joint_rated=demands[:, 2])

    def _carried(self, plane: FloatArray, xi: FloatArray, mid_pt: PlanPoint, rho: float, dt: float) -> FloatArray:
        """``plane`` (p, q, d) after ``dt`` under the plan's feed-forward twist (``xi`` at the step's
        start and ``plane``): a midpoint step of :func:`~daemon.control.geometry.plane_rates`, the
        twist judged again at the plan's midpoint ``mid_pt`` and the midpoint's plane, kept within
        the estimator's bounds on ``d`` and the slant."""
        limits = self.config.estimator

        def bounded(x: FloatArray) -> FloatArray:
            x = x.copy()
            x[2] = float(np.clip(x[2], limits.d_min, limits.d_max))
            g, g_max = float(np.hypot(x[0], x[1])), float(np.tan(np.radians(limits.max_slant_deg)))
            if g > g_max:
                x[:2] *= g_max / g
            return x

        mid = bounded(plane + 0.5 * dt * plane_rates(xi[:3], xi[3:], *plane))
        perspective = None if self.tracker.perspective is None else \
            PerspectiveTarget(mid_pt.h, mid_pt.h, mid_pt.dh, rho, mid_pt.perspective_weight)
        out = self.servo.command(mid_pt.contour, mid_pt.contour, mid_pt.M, tuple(mid), mid_pt.contour.centroid(),
                                 perspective)
        xi_mid = np.r_[out.V, out.W] / out.scale
        return bounded(plane + dt * plane_rates(xi_mid[:3], xi_mid[3:], *mid))

    def hold(self, contour: Contour) -> PlanPoint:
        """What tracking wants: ``contour`` and the tracker's perspective terms now, still."""
        h = self.tracker.perspective
        h = np.zeros(2) if h is None else h
        return PlanPoint(contour, np.zeros((2, 2)), h, np.zeros(2))
