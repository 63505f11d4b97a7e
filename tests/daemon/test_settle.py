"""The settle criterion against contours whose offset from the goal and jitter are known by construction."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

import pytest

from daemon.activities import (Settle, settle_gains, settle_tolerance, settle_verdict, settle_window,
                               still_along_axis, timeout_reason, turn_about_object)
from protocol.contour import Contour
from tests import perspective as ps

GOAL = np.array([[np.cos(a) * 40.0 + 128.0, np.sin(a) * 25.0 + 128.0] for a in np.linspace(0, 2 * np.pi, 20, endpoint=False)])
N = 15
TOLERANCE = 0.1


def window(offset: float, sigma: float, fall_per_cycle: float = 0.0, seed: int = 0) -> tuple[list[float], list]:
    """``N`` cycles of the goal moved by ``offset`` px (plus a fall of ``fall_per_cycle`` px each
    cycle towards it) with white jitter ``sigma`` px per coordinate; their RMS errors to the goal."""
    rng = np.random.default_rng(seed)
    points, errors = [], []
    for k in range(N):
        shift = offset + fall_per_cycle * (N - 1 - k)
        X = GOAL + np.array([shift, 0.0]) + rng.normal(0.0, sigma, GOAL.shape)
        points.append(X)
        errors.append(float(np.sqrt(np.mean(np.sum((X - GOAL) ** 2, axis=1)))))
    return errors, points


def test_a_jittery_contour_on_the_goal_has_arrived_though_its_rms_error_is_above_the_tolerance() -> None:
    """At the goal with 0.1 px of jitter per coordinate the RMS error is about 0.14 px, above a fixed
    0.1 px; its systematic part, the jitter taken out, is near zero."""
    for seed in range(20):
        errors, points = window(0.0, 0.1, seed=seed)
        verdict = settle_verdict(errors, points, TOLERANCE)
        assert verdict.mean > TOLERANCE
        assert verdict.arrived, verdict


def test_a_contour_resting_off_the_goal_has_not_arrived_however_it_jitters() -> None:
    """0.15 px off the goal, still, with the same jitter: the offset is not jitter."""
    for seed in range(20):
        errors, points = window(0.15, 0.1, seed=seed)
        verdict = settle_verdict(errors, points, TOLERANCE)
        assert not verdict.arrived, verdict
        assert 0.1 < verdict.systematic < 0.2


def test_a_contour_far_off_and_very_jittery_has_not_arrived() -> None:
    """Jitter explaining most of a large error (0.5 px per coordinate) is beyond the cap."""
    errors, points = window(0.05, 0.5)
    assert not settle_verdict(errors, points, TOLERANCE).arrived


def test_a_contour_coming_in_is_judged_on_where_it_has_come_to() -> None:
    """Falling by 0.02 px a cycle (its jitter 0.005 px, far under the fall) to 0.01 px off the goal:
    the window's mean square is of errors up to 0.29 px, but the contour is within the tolerance
    now, and has arrived over 15 cycles as over the last 5. Falling to 0.15 px off, it has not;
    rising from 0.01 to 0.29 px (going away), it is judged on its mean square, and has not."""
    errors, points = window(0.01, 0.005, fall_per_cycle=0.02)
    assert errors[0] > 0.25 and errors[-1] < 0.02
    assert float(np.sqrt(np.mean(np.square(errors)))) > TOLERANCE
    assert settle_verdict(errors, points, TOLERANCE).arrived
    assert settle_verdict(errors[-5:], points[-5:], TOLERANCE).arrived
    errors, points = window(0.15, 0.005, fall_per_cycle=0.02)
    assert not settle_verdict(errors, points, TOLERANCE).arrived
    errors, points = window(0.29, 0.005, fall_per_cycle=-0.02)
    assert errors[0] < 0.02 and errors[-1] > 0.25
    verdict = settle_verdict(errors, points, TOLERANCE)
    assert verdict.systematic > TOLERANCE
    assert not verdict.arrived


def common_jitter(n: int, offset: float, sigma: float, seed: int) -> tuple[list[float], list]:
    """``n`` cycles of the goal moved by ``offset`` px, the whole contour jittering together by
    ``sigma`` px per coordinate: the noise of a contour placed by one homography a cycle (the
    print's), which averaging over the control points does not take out."""
    rng = np.random.default_rng(seed)
    points, errors = [], []
    for _ in range(n):
        X = GOAL + np.array([offset, 0.0]) + rng.normal(0.0, sigma, 2)
        points.append(X)
        errors.append(float(np.sqrt(np.mean(np.sum((X - GOAL) ** 2, axis=1)))))
    return errors, points


def test_a_window_as_long_as_the_jitter_needs_tells_an_offset_from_it() -> None:
    """A contour jittering as a whole by about twice the tolerance: judged on 5 cycles, one resting
    1.6 tolerances off the goal is taken for arrived in a quarter of the windows; on the window
    :func:`settle_window` asks for (the jitter over the tolerance, squared, times 5 cycles) in under
    a tenth, and one on the goal arrives more often, not less. Under the tolerance the window stays."""
    tol, seeds = 0.025, range(300)

    def arrived(offset: float, longer: bool) -> float:
        count = 0
        for seed in seeds:
            errors, points = common_jitter(40, offset, 0.03, seed)
            verdict = settle_verdict(errors[-5:], points[-5:], tol)
            n = settle_window(verdict.jitter, tol, 5) if longer else 5
            count += settle_verdict(errors[-n:], points[-n:], tol).arrived
        return count / len(seeds)

    assert arrived(0.04, longer=False) > 0.2
    assert arrived(0.04, longer=True) < 0.1
    assert arrived(0.0, longer=True) > arrived(0.0, longer=False)
    assert settle_window(0.02, tol, 5) == 5
    assert settle_window(0.05, tol, 5) == 20
    assert settle_window(1.0, tol, 5) == 40


def test_the_settle_gains_give_way_to_the_plans_as_the_jitter_passes_the_tolerance() -> None:
    """Under the tolerance, the settle gains in full. Above it, while the error still falls, the
    share of the way to them falls as the tolerance over the jitter; at rest, the whole feedback
    is scaled by its square, which keeps the jitter fed back as motion under the tolerance."""
    assert settle_gains(0.01, 0.025, falling=False) == (1.0, 1.0)
    assert settle_gains(0.025, 0.025, falling=True) == (1.0, 1.0)
    assert settle_gains(0.05, 0.025, falling=True) == pytest.approx((0.5, 1.0))
    assert settle_gains(0.05, 0.025, falling=False) == pytest.approx((1.0, 0.25))
    assert settle_gains(2.5, 0.025, falling=False) == pytest.approx((1.0, 1e-4))
    assert settle_gains(0.05, 0.0, falling=False) == (1.0, 1.0)


def correlated_window(n: int, offset: float, sigma: float, rho: float, seed: int) -> tuple[list[float], list]:
    """``n`` cycles of the goal moved by ``offset`` px, the whole contour wandering together by
    ``sigma`` px per coordinate, each cycle's wander ``rho`` of the last one's plus fresh noise
    (a first-order autoregression): a jitter the second differences read low."""
    rng = np.random.default_rng(seed)
    wander = rng.normal(0.0, sigma, 2)
    points, errors = [], []
    for _ in range(n):
        wander = rho * wander + np.sqrt(1.0 - rho * rho) * rng.normal(0.0, sigma, 2)
        X = GOAL + np.array([offset, 0.0]) + wander
        points.append(X)
        errors.append(float(np.sqrt(np.mean(np.sum((X - GOAL) ** 2, axis=1)))))
    return errors, points


def test_a_long_window_s_mean_contour_tells_the_goal_through_a_correlated_jitter() -> None:
    """On the goal, the contour wandering by 1.2 tolerances per coordinate with half of each
    cycle's wander carried to the next: the jitter read from second differences is too low, and the
    systematic part stays above the tolerance in most of 40-cycle windows. Their mean contour is
    within it, and judged by it (the goal given) they arrive. Resting 1.6 tolerances off, the mean
    contour is that far off, and the window's own noise takes it for arrived in 4 percent of the
    draws (2 by the systematic part alone); 2 tolerances off, in 1 percent, as without it."""
    tol, seeds = 0.025, range(200)

    def share(offset: float, by_mean: bool) -> float:
        arrived = 0
        for seed in seeds:
            errors, points = correlated_window(40, offset, 0.03, 0.5, seed)
            arrived += settle_verdict(errors, points, tol, GOAL if by_mean else None).arrived
        return arrived / len(seeds)

    assert share(0.0, by_mean=False) < 0.3
    assert share(0.0, by_mean=True) > 0.95
    assert share(0.04, by_mean=True) < 0.06
    assert share(0.05, by_mean=True) < 0.03
    errors, points = correlated_window(40, 0.0, 0.03, 0.5, 0)
    verdict = settle_verdict(errors, points, tol, GOAL)
    expected = float(np.sqrt(np.mean(np.sum((np.mean(points, axis=0) - GOAL) ** 2, axis=1))))
    assert verdict.held == pytest.approx(expected)


def camera_track(along_mm: list[float], across_mm: list[float]) -> list[np.ndarray]:
    """A camera looking along z (tilted 30 degrees about x) moved by ``along_mm`` along that axis
    and ``across_mm`` across it, cycle by cycle: its axis and position (rows, m)."""
    axis = np.array([0.0, -np.sin(np.radians(30.0)), np.cos(np.radians(30.0))])
    across = np.array([1.0, 0.0, 0.0])
    start = np.array([0.1, 0.2, 0.6])
    return [np.vstack([axis, start + 1e-3 * (a * axis + b * across)]) for a, b in zip(along_mm, across_mm)]


def test_a_camera_moving_along_its_axis_is_not_still_and_one_turning_about_the_object_is() -> None:
    """Half the tolerance is the bound: still, or moving 2 mm across the axis, it is still; moving
    0.6 mm back and forth along it, or resting but now 0.6 mm from its mean place, it is not."""
    n = 20
    assert still_along_axis(camera_track([0.0] * n, [0.0] * n), 1.0)
    assert still_along_axis(camera_track([0.0] * n, list(np.linspace(-1.0, 1.0, n))), 1.0)
    assert not still_along_axis(camera_track([0.6 * (-1) ** k for k in range(n)], [0.0] * n), 1.0)
    assert not still_along_axis(camera_track([0.0] * (n - 1) + [0.63], [0.0] * n), 1.0)
    assert still_along_axis(camera_track([0.6 * (-1) ** k for k in range(n)], [0.0] * n), 2.0)


def orbit(angles_deg: list[float], distance: float) -> list[np.ndarray]:
    """A camera looking at a point ``distance`` m away, turned about it (about the x axis through
    it) by ``angles_deg`` cycle by cycle: its axis and position (rows, m)."""
    point = np.array([0.1, -0.2, 0.0])
    cameras = []
    for a in np.radians(angles_deg):
        axis = np.array([0.0, np.sin(a), -np.cos(a)])  # looking down at the point, tilted by a
        cameras.append(np.vstack([axis, point - distance * axis]))
    return cameras


def test_the_turn_about_the_object_is_the_largest_angle_turned_from_where_the_camera_is_now() -> None:
    """Turned about the fixated point by 0.3 degrees and back by 0.1, the camera is 0.2 degrees at
    most from where it is now (``sin`` of it across the axis, over the distance); moved along its
    axis alone it has not turned at all; a wrong distance scales the reading by its inverse."""
    swing = [0.0, 0.1, 0.2, 0.3, 0.25, 0.2]
    assert turn_about_object(orbit(swing, 0.5), 0.5) == pytest.approx(np.degrees(np.sin(np.radians(0.2))), rel=1e-9)
    assert turn_about_object(orbit(swing, 0.5), 1.0) == pytest.approx(0.5 * np.degrees(np.sin(np.radians(0.2))),
                                                                      rel=1e-9)
    still = orbit([10.0] * 6, 0.5)
    along = [np.vstack([c[0], c[1] + 1e-3 * k * c[0]]) for k, c in enumerate(still)]
    assert turn_about_object(along, 0.5) == pytest.approx(0.0, abs=1e-12)


def test_a_timeout_says_when_the_camera_was_still_turning_about_the_object() -> None:
    """A run whose last window was under the tolerance but turning is told apart from one that never
    came near: the user then knows the loop was moving, not stuck."""
    turning = Settle(0.05, 0.01, 0.04, False, 0.1, 5, turning=0.4)
    assert timeout_reason(0.05, 42.0, 0.1, turning) == (
        "timeout: shape error 0.05 px after 42 s (tolerance 0.100 px), "
        "the camera still turning about the object (0.40 degrees over the last window)")
    for settle in (replace(turning, turning=0.1), replace(turning, turning=None), None):
        assert timeout_reason(0.05, 42.0, 0.1, settle) == "timeout: shape error 0.05 px after 42 s (tolerance 0.100 px)"


def test_the_tolerance_of_a_far_goal_is_the_shape_error_a_millimetre_makes_there() -> None:
    """Against a full perspective projection: an L-sized outline seen head-on at 0.5 and at 1 m,
    then from 1 mm nearer. Along the axis the image scales about the principal point by
    ``d / (d - delta)``, so the views differ by ``r delta / (d - delta)``, of which
    :func:`settle_tolerance`'s ``r delta / d`` is the first order; ``tolerance_px`` caps it where a
    millimetre moves the outline more."""
    outline = ps.blob(20, 0.1)
    delta = 1e-3
    for d, capped in ((0.5, True), (1.0, False)):
        at = ps.image(ps.object_pose(0.0, 0.0, d), outline)
        nearer = ps.image(ps.object_pose(0.0, 0.0, d - delta), outline)
        moved = float(np.sqrt(np.mean(np.sum((nearer - at) ** 2, axis=1))))
        first_order = moved * (d - delta) / d
        goal = Contour(at)
        assert settle_tolerance(goal, d, 10.0, 1.0) == pytest.approx(first_order, rel=1e-9)
        tight = settle_tolerance(goal, d, 0.05, 1.0)
        assert tight == (0.05 if capped else pytest.approx(first_order, rel=1e-9))
    assert settle_tolerance(Contour(at), None, 0.05, 1.0) == 0.05  # no plane estimated: the pixels alone
