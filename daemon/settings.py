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

GAIN_REFERENCE_PERIOD = 0.1
"""The loop period (s, 10 Hz) the ``[servo]`` gains are given for."""

LOOP_LAG = 1.0 / 30.0
"""What the loop's feedback lags by besides its period (s): the tracker's filter and the arm's
response. The gains go as one over the period plus this (:func:`gain_factor`), chosen by
measurement: at 30 Hz and 0.5 m/s the sweep held 28 of 29 within 1 degree and 1 mm in 3.5 s
(median) at the 10 Hz gains, 28 in 3.0 s at 1.73 times them, 29 in 2.9 s at 2 (this lag), 28 in
2.9 s at 2.5 and at 3 (the same share of the error a cycle as at 10 Hz: a run held 1.5 mm off).
At 30 Hz and the default 0.25 m/s it held 27 of 29 where the 10 Hz gains held 29: two goals near
frontal swung through the goal, turning about the object, and were taken for held 1.1 and 1.2 mm
off; the settle criterion now waits for the turn to end (:func:`daemon.activities.turn_about_object`)
and they hold (``docs/simulation.md``, "Time to hold")."""


def gain_factor(period: float) -> float:
    """The factor on the ``[servo]`` gains at a loop ``period`` (s): 1 at 10 Hz, 2 at 30 Hz, 0.57
    at 5 Hz. A faster loop sees its error sooner and may correct it faster; a pure share of the
    error a cycle (gain times period) would make it 3 at 30 Hz, but the rest of the loop's lag
    (:data:`LOOP_LAG`) does not shrink with the period."""
    return (GAIN_REFERENCE_PERIOD + LOOP_LAG) / (period + LOOP_LAG)


def quick_calibration_speed(config: DaemonConfig) -> float:
    """The speed (m/s) of the calibration leg before a positioning: ``[task]
    quick_calibration_speed``, a 10 Hz loop's like the ``[servo]`` gains, times :func:`gain_factor`
    (0.2 m/s at 30 Hz by default), and never above the safety gate's camera speed. The leg must last
    enough cycles to tell the plane (at 10 Hz, 0.15 m/s told it worse than 0.1: ``[task]``'s
    docstring); at 30 Hz and 0.2 m/s it lasts 7 cycles, where the 10 Hz one lasts 4.5. At 30 Hz the
    sweep held 29 of 29 within 1 degree and 1 mm in 3.0 s (median) at 0.5 m/s, 3.1 s with the leg at
    0.1 m/s, and 29 in 4.0 s at 0.25 m/s (4.2 s)."""
    return min(gain_factor(config.period) * config.task.quick_calibration_speed, config.limits.max_linear_speed)


FOLLOW_FRACTION = 0.5
"""The share of the edge search's range a contour point may move in one cycle along the plan; the
rest is the margin for the tracker's prediction error."""


def controller_config(config: DaemonConfig) -> ControllerConfig:
    """The per-cycle controller's configuration: the rate, the tracker's samples and shape space,
    the servo's gains (the file's, for a 10 Hz loop, times :func:`gain_factor` of the rate's period)
    and the camera speed limits; what the file does not say stays as tuned in
    :class:`~daemon.controller.ControllerConfig`."""
    base = ControllerConfig()
    tracker = replace(base.tracker, n_samples=config.vision.samples, projective=config.vision.tracker == "projective")
    k, gains = gain_factor(config.period), config.servo
    servo = replace(base.servo, servo_gain=k * gains.gain, centroid_gain=k * gains.centroid_gain,
                    perspective_gain=k * gains.perspective_gain, settle_gain=k * gains.settle_gain,
                    settle_perspective_gain=k * gains.settle_perspective_gain,
                    settle_centroid_gain=k * gains.settle_centroid_gain,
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
