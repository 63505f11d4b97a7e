"""The plan's duration from the loop's limits: the shortest ``T`` that every one of them allows.

A plan of duration ``T`` is the plan of duration 1 slowed down: at ``tau = t / T`` its contour is
the same, its image velocities and its camera twist are those of the unit plan divided by ``T``
(the motion matrix ``M`` and the perspective rates scale as ``1 / T``, and the twist is linear in
them). So each limit gives a bound on ``T`` from the unit plan's peak demand:

- the tracker: a contour point may move at most ``image_px_per_cycle`` in one period, what the
  edge search and its gate follow (``T >= period * peak px per unit tau / budget``);
- motion blur: at most ``blur_px`` during the camera's exposure (``T >= exposure * peak / blur_px``);
- the camera's speed, at ``headroom`` of the safety gate's limits (the rest is left to the feedback);
- each joint's speed, the planned twist mapped through the resolved-rate inverse at the start, at
  ``headroom`` of the rate controller's bound (:attr:`~daemon.control.rmrc.ResolvedRateController.qdot_max`,
  the rated speeds within the step a cycle allows) and of the gate's ``joint_speed_fraction``.

The longest of these bounds is the shortest plan that respects them all (never below ``shortest``).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Demands:
    """Peaks of the unit plan (``T = 1``): image speed of the fastest control point (px per unit
    tau), camera speeds (m and rad per unit tau), and the fastest joint's rate as a multiple of its
    bound (s per unit tau)."""

    image_px: float
    linear: float
    angular: float
    joint_rated: float


@dataclass(frozen=True, slots=True)
class DurationLimits:
    """What a plan must stay within; see the module docstring. Speeds in m/s, rad/s; ``exposure``
    in s (None: not known, no blur bound)."""

    period: float
    image_px_per_cycle: float
    max_linear_speed: float
    max_angular_speed: float
    joint_speed_fraction: float
    exposure: float | None = None
    blur_px: float = 1.0
    headroom: float = 0.85
    shortest: float = 1.0


@dataclass(frozen=True, slots=True)
class Duration:
    """The plan's ``T`` (s) and the bound each limit set (s), by name."""

    T: float
    bounds: dict[str, float]

    @property
    def binding(self) -> str:
        """The limit that set ``T``."""
        return max(self.bounds, key=lambda name: self.bounds[name])


def shortest_duration(demands: Demands, limits: DurationLimits) -> Duration:
    """The shortest ``T`` for which the plan of ``demands`` stays within ``limits``."""
    h = limits.headroom
    bounds = {
        "shortest": limits.shortest,
        "tracker": limits.period * demands.image_px / limits.image_px_per_cycle,
        "camera_linear_speed": demands.linear / (h * limits.max_linear_speed),
        "camera_angular_speed": demands.angular / (h * limits.max_angular_speed),
        "joint_speed": demands.joint_rated / (h * limits.joint_speed_fraction),
    }
    if limits.exposure is not None:
        bounds["motion_blur"] = limits.exposure * demands.image_px / limits.blur_px
    return Duration(T=max(bounds.values()), bounds=bounds)
