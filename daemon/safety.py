"""The one gate every joint command passes before it reaches the arm's driver.

Whatever computed the command (the servo, a joint move, a future task), :meth:`SafetyGuard.check`
applies, in order:

1. a command that is not finite, or not one value per joint, becomes zero;
2. joint speed: each joint at most ``joint_speed_fraction`` of its rated speed (one factor scales
   the whole vector, so the camera keeps its direction and only slows);
3. joint position: a joint that would pass within ``joint_margin_rad`` of its limit in the next
   cycle stops the whole command (motion away from the limit is never held back);
4. camera speed: the twist the command makes, ``J qdot``, at most ``max_linear_speed`` (m/s) and
   ``max_angular_speed`` (rad/s), scaled as in 2;
5. workspace: a command that would take the camera out of the box ``workspace_min``..``max`` (base
   frame, m) in the next cycle is stopped (motion back in is allowed);
6. singularity: when the smallest singular value of the camera Jacobian is below ``singular_stop``
   (where the damped inverse of (14) can no longer steer the camera), the command is stopped,
   unless it raises that value by :data:`ESCAPE_FRACTION` of the stop within
   :data:`ESCAPE_HORIZON_S` (motion out of the singularity is allowed; a null motion of aligned
   joints is not).

Each limit reports a short name and a message; the daemon publishes an event when the set of
limits in force changes, so a hit is said once, not every cycle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from daemon.control.kinematics import ArmKinematics
from drivers.base import ArmCapabilities
from protocol.config import Limits

FloatArray = NDArray[np.float64]

SPEED_TOLERANCE = 1e-6
"""A camera speed over its limit by less than this fraction is the servo's own clamp to the limit,
mapped through the Jacobian and back: rounding, not a hit."""

ESCAPE_FRACTION = 0.1
"""A command near a singularity passes if it lifts the smallest singular value by this fraction of
``singular_stop`` within :data:`ESCAPE_HORIZON_S`: a move out, not the numerical change of a motion along the singular axes."""

ESCAPE_HORIZON_S = 0.1
"""How far ahead (s, at least a cycle) the gate looks for a command's way out of a singularity: the
10 Hz loop's cycle, for which the rule was made. Judged over one cycle of a faster loop, a motion
through the singular band is held inside it: the 30 Hz sweep's pair 21 of the second set
(``--pairs-seed 7``) stopped at 0.0028, the servo still commanding the way through that the
10 Hz loop had taken (0.0083 to 0.0149 in a cycle, 0.0002 between), and the task ended there."""


@dataclass(frozen=True, slots=True)
class Verdict:
    """The command to send, and the limits that changed it (name -> why)."""

    qdot: FloatArray
    hits: dict[str, str]


class SafetyGuard:
    """Limits of :class:`protocol.config.Limits` on one arm, checked every cycle."""

    def __init__(self, limits: Limits, kinematics: ArmKinematics, hand_eye: ArrayLike, caps: ArmCapabilities,
                 period: float) -> None:
        self.limits, self.kinematics, self.period = limits, kinematics, period
        self.hand_eye = np.asarray(hand_eye, dtype=float)
        self.vmax = np.asarray(caps.velocity_limits, dtype=float)
        self.lower = np.asarray(caps.position_lower, dtype=float)
        self.upper = np.asarray(caps.position_upper, dtype=float)
        self.n = caps.joint_count

    def check(self, q: ArrayLike, qdot: ArrayLike) -> Verdict:
        q = np.asarray(q, dtype=float)
        cmd = np.asarray(qdot, dtype=float)
        zero = np.zeros(self.n)
        hits: dict[str, str] = {}
        if cmd.shape != (self.n,) or not np.all(np.isfinite(cmd)):
            return Verdict(zero, {"command": f"not {self.n} finite joint rates: {cmd.tolist()}"})
        if not np.any(cmd):
            return Verdict(cmd, hits)
        L = self.limits
        bound = L.joint_speed_fraction * self.vmax
        ratio = float(np.max(np.abs(cmd) / bound))
        if ratio > 1.0:
            cmd = cmd / ratio
            hits["joint_speed"] = f"joint {int(np.argmax(np.abs(cmd) / bound))} at {ratio:.2f} x its allowed speed"
        ahead = q + cmd * self.period
        outward = ((ahead < self.lower + L.joint_margin_rad) & (cmd < 0)) | \
                  ((ahead > self.upper - L.joint_margin_rad) & (cmd > 0))
        if np.any(outward):
            j = int(np.flatnonzero(outward)[0])
            return Verdict(zero, hits | {"joint_position": f"joint {j} would come within {L.joint_margin_rad} rad "
                                                           f"of its limit"})
        J = self.kinematics.camera_jacobian(q, self.hand_eye)
        twist = J @ cmd
        v, w = float(np.linalg.norm(twist[:3])), float(np.linalg.norm(twist[3:]))
        scale = min(1.0, L.max_linear_speed / v if v > 0 else 1.0, L.max_angular_speed / w if w > 0 else 1.0)
        if scale < 1.0 - SPEED_TOLERANCE:
            cmd, twist = cmd * scale, twist * scale
            hits["camera_speed"] = f"camera at {v:.3f} m/s, {w:.3f} rad/s, scaled by {scale:.2f}"
        sigma_min = float(np.linalg.svd(J, compute_uv=False)[-1])
        horizon = max(self.period, ESCAPE_HORIZON_S)
        escaping = sigma_min < L.singular_stop and \
            self._sigma_min(q + cmd * horizon) >= sigma_min + ESCAPE_FRACTION * L.singular_stop
        if sigma_min < L.singular_stop and not escaping:
            return Verdict(zero, hits | {"singularity": f"smallest singular value {sigma_min:.4f} below "
                                                        f"{L.singular_stop}"})
        if L.workspace_min is not None and L.workspace_max is not None:
            wTc = self.kinematics.camera_pose(q, self.hand_eye)
            position = wTc[:3, 3]
            velocity = wTc[:3, :3] @ twist[:3]  # the twist is in the camera frame; the box in the base frame
            ahead_p = position + velocity * self.period
            low, high = np.asarray(L.workspace_min), np.asarray(L.workspace_max)
            leaving = ((ahead_p < low) & (velocity < 0)) | ((ahead_p > high) & (velocity > 0))
            if np.any(leaving):
                return Verdict(zero, hits | {"workspace": f"the camera would leave the workspace box at "
                                                          f"{np.round(ahead_p, 3).tolist()} m"})
        return Verdict(cmd, hits)

    def _sigma_min(self, q: FloatArray) -> float:
        return float(np.linalg.svd(self.kinematics.camera_jacobian(q, self.hand_eye), compute_uv=False)[-1])
