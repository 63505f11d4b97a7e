"""The plan's duration, and its speed along its path, from the loop's limits.

Every demand a plan makes at a point of its path is proportional to the speed of its progress
``beta' = d beta / dt``: the motion matrix ``M`` and the perspective rates are ``beta'`` times a
function of ``beta``, the feed-forward twist is linear in them, and the contour's points move at
``beta'`` times their displacement per unit ``beta``. So a limit ``L`` on a quantity whose demand
per unit ``beta'`` at ``beta`` is ``d(beta)`` bounds the speed, ``beta' <= L / d(beta)``; its
inverse ``s = d / L`` is the limit's *slowness* (s per unit beta). The limits:

- the tracker: a contour point may move at most ``image_px_per_cycle`` in one period, what the
  edge search and its gate follow;
- motion blur: at most ``blur_px`` during the camera's exposure;
- the camera's speed, at ``headroom`` of the safety gate's limits (the rest is left to the feedback);
- each joint's speed, the planned twist mapped through the resolved-rate inverse at the start, at
  ``headroom`` of the rate controller's bound (:attr:`~daemon.control.rmrc.ResolvedRateController.qdot_max`,
  the rated speeds within the step a cycle allows) and of the gate's ``joint_speed_fraction``.

Two ways to go along the path (:func:`shortest_duration`):

- a fixed time law (``"quintic"``, ``"cubic"``, ``"trapezoid"``) slowed down as a whole: the
  smallest ``T`` for which ``alpha(tau) / T`` stays within every bound, ``T = max alpha(tau)
  s(beta(tau))``. Its speed has the law's shape wherever the demand is, so only one point of the
  path meets a limit and the rest goes slower than it could.
- ``"profiled"`` (:func:`profiled_law`): the fastest speed within the bounds at every ``beta``, from
  rest to rest, with each limited quantity brought up to its limit from rest in no less than
  ``ramp`` s (``|d beta'/dt| <= beta'_max(beta) / ramp``), as time-optimal path parameterization
  does in the phase plane (a forward pass from the start, a backward one from the end, the lower of
  the two). The path is the same; where it asks little the plan goes through fast. On the sweep's
  pairs the uniform trapezoid's ``T`` was 1.3 to 2.2 times the integral of the slowness.

``shortest`` is a floor under ``T`` either way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from daemon.control.planner import PROFILED, TimeLaw, tabulated_law, time_law

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class DemandProfile:
    """A plan's demands along its path, per unit of ``beta'`` (1/s), at the progress ``beta``
    (increasing from 0 to 1): the fastest control point's image speed (px), the camera's speeds
    (m, rad) and the fastest joint's rate as a multiple of its bound (s); one value per ``beta``."""

    beta: FloatArray
    image_px: FloatArray
    linear: FloatArray
    angular: FloatArray
    joint_rated: FloatArray


@dataclass(frozen=True, slots=True)
class DurationLimits:
    """What a plan must stay within; see the module docstring. Speeds in m/s, rad/s; ``exposure``
    in s (None: not known, no blur bound); ``ramp`` (s) is how fast a profiled plan may bring a
    limited speed up from rest to its limit, and down again."""

    period: float
    image_px_per_cycle: float
    max_linear_speed: float
    max_angular_speed: float
    joint_speed_fraction: float
    exposure: float | None = None
    blur_px: float = 1.0
    headroom: float = 0.85
    shortest: float = 1.0
    ramp: float = 0.4


@dataclass(frozen=True, slots=True)
class Duration:
    """The plan's ``T`` (s), its time law ``law`` (``beta`` against ``tau = t / T``), and the
    duration each limit alone would have set (s), by name."""

    T: float
    bounds: dict[str, float]
    law: TimeLaw

    @property
    def binding(self) -> str:
        """The limit that set ``T`` (of them all, the one that alone asks the longest)."""
        return max(self.bounds, key=lambda name: self.bounds[name])


def slowness(profile: DemandProfile, limits: DurationLimits) -> dict[str, FloatArray]:
    """Each limit's slowness along the path (s per unit beta, at ``profile.beta``): the least time a
    unit of progress may take there."""
    h = limits.headroom
    out = {
        "tracker": limits.period * profile.image_px / limits.image_px_per_cycle,
        "camera_linear_speed": profile.linear / (h * limits.max_linear_speed),
        "camera_angular_speed": profile.angular / (h * limits.max_angular_speed),
        "joint_speed": profile.joint_rated / (h * limits.joint_speed_fraction),
    }
    if limits.exposure is not None:
        out["motion_blur"] = limits.exposure * profile.image_px / limits.blur_px
    return out


def profiled_law(beta: FloatArray, slow: FloatArray, ramp: float, steps: int = 400) -> tuple[float, TimeLaw]:
    """``(T, law)`` of the fastest progress from rest to rest within the slowness ``slow`` (s per
    unit beta, linear between the samples ``beta``), its speed changing by at most its bound over
    ``ramp`` s; see the module docstring. The phase plane is walked in about ``steps`` steps of
    ``beta`` (the samples among them), each at constant acceleration, so the time law's ``alpha``
    is piecewise linear in ``tau``. Between two steps' ends the speed is between theirs, and the
    bound no lower than the lower of the two ends' (the slowness is linear there): each end is held
    under its neighbours' bounds too, so the speed is within the bound everywhere, not only at the
    steps' ends."""
    b = np.union1d(np.linspace(0.0, 1.0, steps + 1), np.clip(beta, 0.0, 1.0))
    db = np.diff(b)
    bound = 1.0 / np.maximum(np.interp(b, beta, slow), 1e-9)
    accel = bound / ramp
    v_max = np.minimum(bound, np.minimum(np.r_[bound[1:], bound[-1]], np.r_[bound[0], bound[:-1]]))
    n = len(db)
    forward, backward = np.zeros_like(b), np.zeros_like(b)
    for i in range(n):
        forward[i + 1] = min(v_max[i + 1], np.sqrt(forward[i] ** 2 + 2.0 * accel[i] * db[i]))
        j = n - 1 - i
        backward[j] = min(v_max[j], np.sqrt(backward[j + 1] ** 2 + 2.0 * accel[j + 1] * db[j]))
    v = np.minimum(forward, backward)
    t = np.r_[0.0, np.cumsum(2.0 * db / (v[:-1] + v[1:]))]
    T = float(t[-1])
    return T, tabulated_law(PROFILED, t / T, v * T)


def shortest_duration(profile: DemandProfile, limits: DurationLimits, law: str = PROFILED) -> Duration:
    """The shortest plan along ``profile`` that stays within ``limits``, with the time law ``law``
    (a name of :data:`daemon.control.planner.TIME_LAWS`, or ``"profiled"``)."""
    slow = slowness(profile, limits)
    if law == PROFILED:
        bounds = {name: profiled_law(profile.beta, s, limits.ramp)[0] for name, s in slow.items()}
        T, shape = profiled_law(profile.beta, np.max(np.vstack(list(slow.values())), axis=0), limits.ramp)
    else:
        shape = time_law(law)
        tau = np.linspace(0.0, 1.0, 2001)
        alpha, beta = np.asarray(shape.alpha(tau)), np.asarray(shape.beta(tau))
        bounds = {name: float(np.max(alpha * np.interp(beta, profile.beta, s))) for name, s in slow.items()}
        T = max(bounds.values())
    bounds["shortest"] = limits.shortest
    return Duration(T=max(T, limits.shortest), bounds=bounds, law=shape)
