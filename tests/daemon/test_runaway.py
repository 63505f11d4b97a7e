"""The positioning's runaway watch: a following error that grows once the plan stands still ends the
task; lagging a moving plan, settling, and the image noise at the goal do not."""

from __future__ import annotations

import numpy as np
import pytest

from daemon.activities import RunawayWatch, TaskError


def feed(watch: RunawayWatch, betas: np.ndarray, errors: np.ndarray) -> None:
    for k, (beta, error) in enumerate(zip(betas, errors, strict=True)):
        watch.check(float(beta), float(error), 0.1 * k)


def test_lagging_a_moving_plan_by_more_than_the_contour_is_not_a_runaway() -> None:
    """The paper's law at a 135 degree roll: 20 px behind mid-plan, then catching up."""
    betas = np.linspace(0.0, 1.0, 200)
    errors = 20.0 * np.sin(np.pi * betas) ** 2 + 0.05
    feed(RunawayWatch(), betas, errors)


def test_settling_and_the_noise_at_the_goal_are_not_a_runaway() -> None:
    rng = np.random.default_rng(3)
    betas = np.r_[np.linspace(0.9, 1.0, 50), np.ones(400)]
    errors = np.r_[np.linspace(2.0, 0.05, 50), 0.05 + 0.03 * np.abs(rng.standard_normal(400))]
    feed(RunawayWatch(), betas, errors)


def test_a_small_growth_at_the_goal_is_left_to_the_settle_criterion() -> None:
    """From 0.5 px to 3 px is six times the least but not 3 px more: not a runaway."""
    feed(RunawayWatch(), np.ones(30), np.r_[np.full(10, 0.5), np.linspace(0.5, 3.0, 20)])


def test_a_growing_error_while_the_plan_stands_still_ends_the_task() -> None:
    """As pair 9 of the sweep with a sample budget did: 1.3 px at the least, then away."""
    watch = RunawayWatch()
    with pytest.raises(TaskError, match=r"4\.4 px from it, 1\.3 px at the least"):
        feed(watch, np.full(12, 0.97), np.r_[np.linspace(2.0, 1.3, 6), [1.4, 1.6, 2.1, 2.9, 3.8, 4.4]])
