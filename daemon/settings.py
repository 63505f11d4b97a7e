"""From the configuration a user writes (:mod:`protocol.config`) to the settings the control code takes.

One function for each mapping, used by ``contourd`` and by every scenario alike, so that a scenario
given the same TOML file runs exactly the daemon's settings, and with no file, its defaults.
"""

from __future__ import annotations

from dataclasses import replace

from daemon.activities import PositionSettings
from daemon.control.duration import DurationLimits
from daemon.controller import ControllerConfig
from protocol.config import DaemonConfig

FOLLOW_FRACTION = 0.5
"""The share of the edge search's range a contour point may move in one cycle along the plan; the
rest is the margin for the tracker's prediction error."""


def controller_config(config: DaemonConfig) -> ControllerConfig:
    """The per-cycle controller's configuration: the rate, the tracker's samples and shape space,
    the servo's gains and the camera speed limits; what the file does not say stays as tuned in
    :class:`~daemon.controller.ControllerConfig`."""
    base = ControllerConfig()
    tracker = replace(base.tracker, n_samples=config.vision.samples, projective=config.vision.tracker == "projective")
    servo = replace(base.servo, servo_gain=config.servo.gain, centroid_gain=config.servo.centroid_gain,
                    perspective_gain=config.servo.perspective_gain, settle_gain=config.servo.settle_gain,
                    settle_perspective_gain=config.servo.settle_perspective_gain,
                    settle_centroid_gain=config.servo.settle_centroid_gain,
                    max_linear_speed=config.limits.max_linear_speed, max_angular_speed=config.limits.max_angular_speed)
    rates = replace(base.rates, period=config.period)
    return replace(base, period=config.period, tracker=tracker, servo=servo, rates=rates,
                   edges=config.vision.edges)


def duration_limits(config: DaemonConfig, exposure: float | None = None) -> DurationLimits:
    """What a plan of ``[task] duration = "auto"`` must stay within: the tracker's follow budget
    (:data:`FOLLOW_FRACTION` of its search range a cycle), the safety gate's camera and joint speeds,
    and the blur of the camera's ``exposure`` (s, as its grabber declares it; None: not known)."""
    limits = config.limits
    search = controller_config(config).tracker.edge.search_range
    return DurationLimits(period=config.period, image_px_per_cycle=FOLLOW_FRACTION * search,
                          max_linear_speed=limits.max_linear_speed, max_angular_speed=limits.max_angular_speed,
                          joint_speed_fraction=limits.joint_speed_fraction, exposure=exposure)


def position_settings(config: DaemonConfig, duration: float | None = None,
                      exposure: float | None = None) -> PositionSettings:
    """How a positioning is planned and when it is done; ``duration`` (a request's) overrides the
    plan's T of ``[task]``, whose ``"auto"`` leaves it to the limits (:func:`duration_limits`); the
    settling time allowed after the plan stays ``settle_timeout``."""
    task = config.task
    T = duration or task.duration
    return PositionSettings(plan=task.plan, law=task.law, duration=None if T == "auto" else float(T),
                            limits=duration_limits(config, exposure), tolerance_px=task.tolerance_px,
                            tolerance_mm=task.tolerance_mm,
                            settle_timeout=task.settle_timeout)
