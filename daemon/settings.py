"""From the configuration a user writes (:mod:`protocol.config`) to the settings the control code takes.

One function for each mapping, used by ``contourd`` and by every scenario alike, so that a scenario
given the same TOML file runs exactly the daemon's settings, and with no file, its defaults.
"""

from __future__ import annotations

from dataclasses import replace

from daemon.activities import PositionSettings
from daemon.controller import ControllerConfig
from protocol.config import DaemonConfig, Task


def controller_config(config: DaemonConfig) -> ControllerConfig:
    """The per-cycle controller's configuration: the rate, the tracker's samples and shape space,
    the servo's gains and the camera speed limits; what the file does not say stays as tuned in
    :class:`~daemon.controller.ControllerConfig`."""
    base = ControllerConfig()
    tracker = replace(base.tracker, n_samples=config.vision.samples, projective=config.vision.tracker == "projective")
    servo = replace(base.servo, servo_gain=config.servo.gain, centroid_gain=config.servo.centroid_gain,
                    perspective_gain=config.servo.perspective_gain,
                    max_linear_speed=config.limits.max_linear_speed, max_angular_speed=config.limits.max_angular_speed)
    return replace(base, period=config.period, tracker=tracker, servo=servo,
                   appearance_edges=config.vision.edges == "appearance")


def position_settings(task: Task, duration: float | None = None) -> PositionSettings:
    """How a positioning is planned and when it is done; ``duration`` (a request's) overrides the
    plan's T of ``[task]``, and the settling time allowed after the plan stays ``settle_timeout``."""
    return PositionSettings(plan=task.plan, law=task.law, duration=duration or task.duration,
                            tolerance_px=task.tolerance_px, settle_timeout=task.settle_timeout)
