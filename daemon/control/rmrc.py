"""Resolved motion rate control: camera twist to joint velocities (paper (13), (14)).

(13) is ``qdot = J^-1 (V, W)``. Near a singular configuration the paper uses instead the generalized
inverse (14), ``K = J^T (J J^T + lambda I_6)^-1``, with ``lambda`` from the smallest singular value of
``J``. Here the damping enters squared, ``K = J^T (J J^T + lambda^2 I)^-1``, as in the damped least
squares of Nakamura and of Chiaverini, so that ``lambda`` has the unit of a singular value of ``J`` and
``K`` is ``J^+`` with every gain ``1 / s`` along a singular direction replaced by ``s / (s^2 + lambda^2)``. The damping
schedule is the usual one:

    lambda^2 = 0                                    if sigma_min >= eps
    lambda^2 = lambda_max^2 (1 - (sigma_min/eps)^2)  otherwise

continuous in ``sigma_min``. With ``lambda_max >= eps`` every gain ``s / (s^2 + lambda^2)`` is at most
``1 / eps``, so ``|qdot| <= |twist| / eps`` everywhere, singular or not.

Limits: the joint velocities are scaled down uniformly (one factor for the whole vector), so the
camera keeps moving along the commanded twist, only slower. The same factor also enforces the
position-limit guard: a joint that moves towards a limit closer than ``limit_margin`` may move at most
at ``qdot_max * room / margin``. That is a per-joint speed bound folded into the uniform factor, so it
keeps the direction too; the approach to the limit is then exponential and, with each command held
for ``dt``, never overshoots as long as ``qdot_max * dt <= limit_margin``. A joint at its limit stops the whole
motion in that direction (reported, for the supervisor to end the task); motion away is never slowed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from daemon.control.kinematics import ArmKinematics, checked_pose

FloatArray = NDArray[np.float64]

DEFAULT_EPS = 0.04
"""Singular value of the camera Jacobian (mixed units: m/rad and 1) below which damping starts."""

DEFAULT_LAMBDA_MAX = 0.04
"""Damping at an exact singularity; equal to ``DEFAULT_EPS``, so ``|K| <= 1 / eps = 25``."""

DEFAULT_LIMIT_MARGIN = 0.35
"""Position-limit guard margin (rad): at least ``pi rad/s * 0.1 s``, the xarm6 speed over one 10 Hz cycle."""


@dataclass(frozen=True, slots=True)
class DampingInfo:
    """What (14) saw at this Jacobian."""

    sigma_min: float
    damping: float
    """``lambda`` (same unit as ``sigma_min``); ``lambda^2`` is added to ``J J^T``."""
    manipulability: float
    """Yoshikawa's ``sqrt(det(J J^T))``, the product of the singular values."""
    condition: float
    """``sigma_max / sigma_min``; ``inf`` at an exact singularity."""


@dataclass(frozen=True, slots=True)
class RateInfo:
    """How a twist became joint velocities."""

    damping: DampingInfo
    scale: float
    """Uniform factor in [0, 1] applied to ``K @ twist``."""
    saturated: bool
    """A joint velocity limit alone would have needed ``scale < 1``."""
    guarded: bool
    """The position-limit guard made ``scale`` smaller than the velocity limits did."""
    limiting_joint: int | None
    """Index of the joint that set ``scale`` when it is below 1."""
    achieved: FloatArray
    """``J @ qdot``: the twist (6,) the returned joint velocities produce."""


def damped_pinv(
    J: ArrayLike, eps: float = DEFAULT_EPS, lambda_max: float = DEFAULT_LAMBDA_MAX
) -> tuple[FloatArray, DampingInfo]:
    """``K = J^T (J J^T + lambda^2 I)^-1`` (n x m) of an m x n Jacobian (m <= n), damped as in (14).

    Computed from the SVD ``J = U diag(s) V^T`` as ``V diag(s / (s^2 + lambda^2)) U^T``; equal to
    ``J^-1`` for a square ``J`` with ``sigma_min >= eps``.
    """
    Ja = np.asarray(J, dtype=float)
    if Ja.ndim != 2 or Ja.shape[0] > Ja.shape[1]:
        raise ValueError(f"J must be m x n with m <= n, got shape {Ja.shape}")
    if not (eps > 0 and lambda_max >= 0):
        raise ValueError("eps must be positive and lambda_max non-negative")
    U, s, Vt = np.linalg.svd(Ja, full_matrices=False)
    sigma_min = float(s[-1])
    lambda2 = 0.0 if sigma_min >= eps else lambda_max**2 * (1.0 - (sigma_min / eps) ** 2)
    denominator = s**2 + lambda2
    gains = np.divide(s, denominator, out=np.zeros_like(s), where=denominator > 0)
    K = (Vt.T * gains) @ U.T
    info = DampingInfo(
        sigma_min=sigma_min,
        damping=float(np.sqrt(lambda2)),
        manipulability=float(np.prod(s)),
        condition=float(s[0] / sigma_min) if sigma_min > 0 else float("inf"),
    )
    return K, info


@dataclass(frozen=True, slots=True)
class JointLimitGuard:
    """Position limits (n,) and the margin (same unit, > 0) within which motion towards them slows."""

    lower: FloatArray
    upper: FloatArray
    margin: float

    def __post_init__(self) -> None:
        if not self.margin > 0:
            raise ValueError(f"limit margin must be positive, got {self.margin}")

    def speed_bounds(self, q: ArrayLike, qdot: FloatArray, qdot_max: FloatArray) -> FloatArray:
        """Per-joint speed bound: ``qdot_max`` scaled by the room left towards the limit each joint heads for."""
        qa = np.asarray(q, dtype=float)
        room = np.where(qdot > 0, self.upper - qa, qa - self.lower)
        return qdot_max * np.clip(room / self.margin, 0.0, 1.0)


def _uniform_scale(qdot: FloatArray, bound: FloatArray) -> tuple[float, int | None]:
    """Largest factor in [0, 1] with ``|factor * qdot| <= bound``, and the joint that sets it."""
    moving = np.abs(qdot) > 0
    ratio = np.full(qdot.shape, np.inf)
    ratio[moving] = bound[moving] / np.abs(qdot[moving])
    j = int(np.argmin(ratio))
    return (1.0, None) if ratio[j] >= 1.0 else (float(ratio[j]), j)


def joint_rates(
    J: ArrayLike,
    twist: ArrayLike,
    qdot_max: ArrayLike,
    *,
    eps: float = DEFAULT_EPS,
    lambda_max: float = DEFAULT_LAMBDA_MAX,
    q: ArrayLike | None = None,
    guard: JointLimitGuard | None = None,
) -> tuple[FloatArray, RateInfo]:
    """Joint velocities (n,) for a twist (m,) through the damped inverse, uniformly scaled to the limits.

    ``qdot_max`` (n,) > 0 are the velocity limits; the position-limit ``guard`` needs the joint
    positions ``q`` (n,).
    """
    Ja = np.asarray(J, dtype=float)
    K, damping = damped_pinv(Ja, eps, lambda_max)
    xi = np.asarray(twist, dtype=float)
    if xi.shape != (Ja.shape[0],):
        raise ValueError(f"twist must have shape ({Ja.shape[0]},), got {xi.shape}")
    vmax = np.broadcast_to(np.asarray(qdot_max, dtype=float), (Ja.shape[1],))
    if not np.all(vmax > 0):
        raise ValueError("qdot_max must be positive")
    qdot = K @ xi
    velocity_scale, joint = _uniform_scale(qdot, vmax)
    scale = velocity_scale
    if guard is not None:
        if q is None:
            raise ValueError("the joint-limit guard needs the joint positions q")
        scale, guard_joint = _uniform_scale(qdot, guard.speed_bounds(q, qdot, vmax))
        joint = guard_joint if scale < velocity_scale else joint
    qdot = scale * qdot
    info = RateInfo(
        damping=damping,
        scale=scale,
        saturated=velocity_scale < 1.0,
        guarded=scale < velocity_scale,
        limiting_joint=joint,
        achieved=Ja @ qdot,
    )
    return qdot, info


@dataclass(frozen=True, slots=True)
class RateControlConfig:
    """Tuning of the resolved-rate controller; ``None`` for ``qdot_max`` means the URDF limits."""

    eps: float = DEFAULT_EPS
    lambda_max: float = DEFAULT_LAMBDA_MAX
    qdot_max: tuple[float, ...] | None = None
    max_joint_step: float | None = 0.1
    """Radians any joint may turn in one cycle (``qdot_max`` capped at it over ``period``): the
    twist goes through the Jacobian at the cycle's joints, which holds to first order only, and
    near a wrist singularity two joints turn fast against each other."""
    period: float = 0.1
    limit_margin: float | None = DEFAULT_LIMIT_MARGIN
    """``None`` turns the position-limit guard off."""


class ResolvedRateController:
    """Camera twist (camera frame) to joint velocities for a camera on the arm's flange (hand-eye ``fTc``)."""

    def __init__(
        self, kinematics: ArmKinematics, fTc: ArrayLike, config: RateControlConfig = RateControlConfig()
    ) -> None:
        self._kin = kinematics
        self._fTc = checked_pose(fTc, "fTc")
        self._config = config
        qdot_max = kinematics.velocity_limits if config.qdot_max is None else np.asarray(config.qdot_max, dtype=float)
        if qdot_max.shape != (kinematics.n,) or not np.all(qdot_max > 0):
            raise ValueError(f"qdot_max needs {kinematics.n} positive values, got {qdot_max}")
        if config.max_joint_step is not None:
            qdot_max = np.minimum(qdot_max, config.max_joint_step / config.period)
        self._qdot_max = qdot_max
        self._guard = (
            None
            if config.limit_margin is None
            else JointLimitGuard(kinematics.lower_limits, kinematics.upper_limits, config.limit_margin)
        )

    @property
    def qdot_max(self) -> FloatArray:
        """Joint velocity limits in use (n,)."""
        return self._qdot_max.copy()

    def joint_velocities(self, q: ArrayLike, V_c: ArrayLike, W_c: ArrayLike) -> tuple[FloatArray, RateInfo]:
        """``qdot`` (rad/s) at joint positions ``q`` for camera twist ``V_c`` (m/s), ``W_c`` (rad/s), camera frame."""
        V, W = np.asarray(V_c, dtype=float), np.asarray(W_c, dtype=float)
        if V.shape != (3,) or W.shape != (3,):
            raise ValueError(f"V_c and W_c must have shape (3,), got {V.shape} and {W.shape}")
        J = self._kin.camera_jacobian(q, self._fTc)
        cfg = self._config
        return joint_rates(
            J, np.concatenate([V, W]), self._qdot_max, eps=cfg.eps, lambda_max=cfg.lambda_max, q=q, guard=self._guard
        )
