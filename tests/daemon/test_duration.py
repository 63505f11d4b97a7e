"""The plan's duration from the limits: the unit plan's demands against closed forms, and the plan
of the chosen duration within the limit that set it."""

from __future__ import annotations

import numpy as np
import pytest

from numpy.testing import assert_allclose

from daemon.control.duration import DemandProfile, DurationLimits, profiled_law, shortest_duration
from daemon.control.estimator import PlaneEstimate
from daemon.control.planner import LINEAR, PROFILED, make_plan
from tests.daemon.test_controller import controller_at_slant_25

ZOOM = 1.3
"""The goal: the template 1.3 times larger about its centroid (a pure approach along the optical axis)."""


def limits(**override: float) -> DurationLimits:
    base = dict(period=0.1, image_px_per_cycle=5.0, max_linear_speed=0.25, max_angular_speed=1.0,
                joint_speed_fraction=1.0, headroom=0.7, shortest=0.0)
    return DurationLimits(**(base | override))  # type: ignore[arg-type]


def test_a_zooms_demands_along_its_path_are_the_closed_forms() -> None:
    """Scaling by ``s`` with the decomposed law puts a point at radius ``r`` on ``r s^beta``: per
    unit of ``beta'`` it moves at ``r ln(s) s^beta``; the divergence ``2 ln(s) beta'`` asks for
    ``Vz = d ln(s) beta'`` and nothing else (no deformation, no rotation), with ``d`` the distance
    the plan has carried the camera to: ``dd/dbeta = -Vz / beta'`` makes it ``d0 s^-beta`` (the
    image grows as the camera approaches), so the approach asks ``d0 ln(s) s^-beta``."""
    controller = controller_at_slant_25()
    controller.set_plane(PlaneEstimate(0.0, 0.0, 0.6))  # fronto-parallel: a zoom needs no lateral motion
    template = controller.template
    controller.goal = template.transformed(ZOOM * np.eye(2))
    unit = make_plan("decomposed", ZOOM * np.eye(2), 1.0, LINEAR)
    profile = controller.plan_demands(unit, template, np.zeros(2), samples=200)
    beta = profile.beta
    r = float(np.max(np.linalg.norm(template.control_points - template.centroid(), axis=1)))
    # each sample takes the faster of the two steps about it, between the speeds a step before and after
    assert np.all(profile.image_px >= r * np.log(ZOOM) * ZOOM ** (beta - 1 / 200) * (1 - 1e-9))
    assert np.all(profile.image_px <= r * np.log(ZOOM) * ZOOM ** (beta + 1 / 200) * (1 + 1e-9))
    assert_allclose(profile.linear, 0.6 * np.log(ZOOM) * ZOOM**-beta, rtol=1e-3)
    assert_allclose(profile.angular, 0.0, atol=1e-9)


def test_plan_demands_refuses_a_plan_not_sampled_per_unit_of_progress() -> None:
    controller = controller_at_slant_25()
    controller.set_plane(PlaneEstimate(0.0, 0.0, 0.6))
    controller.goal = controller.template.transformed(ZOOM * np.eye(2))
    with pytest.raises(ValueError, match="linear time law"):
        controller.plan_demands(make_plan("decomposed", ZOOM * np.eye(2), 1.0, "trapezoid"), controller.template,
                                np.zeros(2))


def flat(slow: float) -> DemandProfile:
    """A path that asks the same everywhere: camera speed ``slow`` m per unit beta, nothing else."""
    beta = np.linspace(0.0, 1.0, 51)
    zero = np.zeros_like(beta)
    return DemandProfile(beta=beta, image_px=zero, linear=np.full_like(beta, slow), angular=zero, joint_rated=zero)


def test_on_a_flat_path_the_durations_are_the_closed_forms() -> None:
    """At ``1 m`` per unit beta under ``0.7 x 0.25`` m/s the path needs ``s = 1 / 0.175`` s at full
    speed. The profiled law speeds up at constant acceleration over ``ramp`` s (covering half of
    what cruising would), cruises, and slows down alike: ``T = s + ramp``. A fixed law slowed down
    whole peaks at its ``max alpha`` times the mean: ``T = s max alpha``."""
    s = 1.0 / (0.7 * 0.25)
    ramp = 0.4
    profiled = shortest_duration(flat(1.0), limits(ramp=ramp), PROFILED)
    assert profiled.T == pytest.approx(s + ramp, rel=1e-3) and profiled.binding == "camera_linear_speed"
    for name, peak in (("trapezoid", 4.0 / 3.0), ("quintic", 15.0 / 8.0)):
        assert shortest_duration(flat(1.0), limits(), name).T == pytest.approx(s * peak, rel=1e-5)


def test_the_profiled_law_goes_from_rest_to_rest_within_every_bound() -> None:
    """A path that asks five times as much about ``beta = 0.3``: the profiled law's speed stays
    under ``1 / slowness`` everywhere, changes by at most its bound over ``ramp`` s, starts and ends
    at rest, its ``beta`` is the integral of its ``alpha``; it takes more than the path's slowness
    integrated (no law is faster) and less than the trapezoid slowed down whole."""
    beta = np.linspace(0.0, 1.0, 101)
    slow = 1.0 + 4.0 * np.exp(-(((beta - 0.3) / 0.08) ** 2))
    ramp = 0.3
    T, law = profiled_law(beta, slow, ramp)
    tau = np.linspace(0.0, 1.0, 200_001)
    b, speed = law.beta(tau), law.alpha(tau) / T
    v_max = 1.0 / np.interp(b, beta, slow)
    assert np.all(speed <= v_max * (1 + 1e-9))
    assert speed[0] == 0.0 and speed[-1] == 0.0 and b[0] == 0.0 and b[-1] == pytest.approx(1.0, abs=1e-12)
    integral = np.r_[0.0, np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(tau) * T)]
    assert_allclose(b, integral, atol=1e-9)
    accel = np.abs(np.diff(speed) / (np.diff(tau) * T))
    # each step of the law (1/400 of beta) accelerates at the bound of one of its ends: the largest
    # bound within a step of each point
    grid = np.linspace(0.0, 1.0, 4001)
    bound = 1.0 / np.interp(grid, beta, slow)
    near = np.max(np.lib.stride_tricks.sliding_window_view(np.pad(bound, 10, mode="edge"), 21), axis=1)
    assert np.all(accel <= np.interp(b[:-1], grid, near) / ramp * (1 + 1e-6))
    assert np.max(accel) > 0.99 / ramp  # and it does speed up as fast as it may
    lower = float(np.sum(0.5 * (slow[1:] + slow[:-1]) * np.diff(beta)))
    trapezoid = 4.0 / 3.0 * float(np.max(slow)) * 1.0  # the peak of the slowness met at the cruise speed
    assert lower < T < lower + 2 * ramp
    assert T < 0.5 * trapezoid


BUDGET = {"tracker": 0.5, "camera_linear_speed": 50.0}
"""The tracker's px a cycle that make it bind, and not (the joints, at zero, are left out)."""


@pytest.mark.parametrize("law", ["trapezoid", PROFILED])
@pytest.mark.parametrize("binding", ["tracker", "camera_linear_speed"])
def test_the_plan_of_the_chosen_duration_meets_the_limit_that_set_it(binding: str, law: str) -> None:
    """Stepped at the loop's period, the plan of the chosen ``T`` and law moves no control point by
    more than the tracker's budget, and its peak camera speed stays within the headroom of the
    gate's: the binding one met within the sampling of the plan."""
    controller = controller_at_slant_25()
    controller.set_plane(PlaneEstimate(0.0, 0.0, 0.6))  # fronto-parallel: a zoom needs no lateral motion
    template = controller.template
    controller.goal = template.transformed(ZOOM * np.eye(2))
    unit = make_plan("decomposed", ZOOM * np.eye(2), 1.0, LINEAR)
    profile = controller.plan_demands(unit, template, np.zeros(2))
    chosen = shortest_duration(profile, limits(image_px_per_cycle=BUDGET[binding], joint_speed_fraction=1e3,
                                               ramp=0.2), law)
    assert chosen.binding == binding and chosen.T >= max(chosen.bounds.values())
    plan = make_plan("decomposed", ZOOM * np.eye(2), chosen.T, chosen.law)
    times = np.arange(0.0, chosen.T + 0.1, 0.1)
    Q = np.array([controller.plan_step(plan, template, np.zeros(2), t).contour.control_points for t in times])
    per_cycle = float(np.max(np.linalg.norm(np.diff(Q, axis=0), axis=2)))
    # the camera as far as the plan has carried it: d = 0.6 ZOOM^-beta (see the test above)
    speeds = [controller.servo.command(p.contour, p.contour, p.M, (0.0, 0.0, 0.6 * ZOOM ** -plan.progress(t)[0]),
                                       p.contour.centroid())
              for p, t in ((controller.plan_step(plan, template, np.zeros(2), t), t) for t in times)]
    linear = max(float(np.linalg.norm(s.V)) / s.scale for s in speeds)
    assert per_cycle <= BUDGET["tracker"] * 1.001 if binding == "tracker" else linear <= 0.7 * 0.25 * 1.001
    if binding == "tracker":
        assert per_cycle > 0.97 * BUDGET["tracker"]
    else:
        assert linear > 0.97 * 0.7 * 0.25
