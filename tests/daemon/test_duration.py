"""The plan's duration from the limits: the unit plan's demands against closed forms, and the plan
of the chosen duration within the limit that set it."""

from __future__ import annotations

import numpy as np
import pytest

from daemon.control.duration import DurationLimits, shortest_duration
from daemon.control.estimator import PlaneEstimate
from daemon.control.planner import make_plan, time_law
from tests.daemon.test_controller import controller_at_slant_25

ZOOM = 1.3
"""The goal: the template 1.3 times larger about its centroid (a pure approach along the optical axis)."""


def limits(**override: float) -> DurationLimits:
    base = dict(period=0.1, image_px_per_cycle=5.0, max_linear_speed=0.25, max_angular_speed=1.0,
                joint_speed_fraction=1.0, headroom=0.7, shortest=0.0)
    return DurationLimits(**(base | override))  # type: ignore[arg-type]


@pytest.mark.parametrize("law_name", ["quintic", "trapezoid"])
def test_a_zooms_demands_are_the_closed_forms_of_its_time_law(law_name: str) -> None:
    """Scaling by ``s`` with the decomposed law puts a point at radius ``r`` on ``r s^beta``: its
    speed per unit tau peaks at ``r ln(s) s^beta alpha``; the divergence ``2 ln(s) alpha`` asks for
    ``Vz = d ln(s) alpha`` and nothing else (no deformation, no rotation), with ``d`` the distance
    the plan has carried the camera to: ``dd/dtau = -Vz`` makes it ``d0 s^-beta`` (the image grows
    as the camera approaches), so the approach's speed peaks at ``d0 ln(s) s^-beta alpha``."""
    controller = controller_at_slant_25()
    controller.set_plane(PlaneEstimate(0.0, 0.0, 0.6))  # fronto-parallel: a zoom needs no lateral motion
    template = controller.template
    goal = template.transformed(ZOOM * np.eye(2))
    controller.goal = goal
    unit = make_plan("decomposed", ZOOM * np.eye(2), 1.0, law_name)
    demands = controller.plan_demands(unit, template, np.zeros(2), samples=200)  # the trapezoid peaks between 50
    law = time_law(law_name)
    tau = np.linspace(0.0, 1.0, 100_001)
    beta, alpha = np.vectorize(law.beta)(tau), np.vectorize(law.alpha)(tau)
    r = float(np.max(np.linalg.norm(template.control_points - template.centroid(), axis=1)))
    assert demands.image_px == pytest.approx(float(np.max(r * np.log(ZOOM) * ZOOM**beta * alpha)), rel=0.01)
    assert demands.linear == pytest.approx(0.6 * np.log(ZOOM) * float(np.max(ZOOM**-beta * alpha)), rel=1e-3)
    assert demands.angular == pytest.approx(0.0, abs=1e-9)


BUDGET = {"tracker": 0.5, "camera_linear_speed": 50.0}
"""The tracker's px a cycle that make it bind, and not (the joints, at zero, are left out)."""


@pytest.mark.parametrize("binding", ["tracker", "camera_linear_speed"])
def test_the_plan_of_the_chosen_duration_meets_the_limit_that_set_it(binding: str) -> None:
    """Stepped at the loop's period, the plan of the chosen ``T`` moves no control point by more than
    the tracker's budget, and its peak camera speed stays within the headroom of the gate's: the
    binding one met within the sampling of the plan."""
    controller = controller_at_slant_25()
    controller.set_plane(PlaneEstimate(0.0, 0.0, 0.6))  # fronto-parallel: a zoom needs no lateral motion
    template = controller.template
    controller.goal = template.transformed(ZOOM * np.eye(2))
    unit = make_plan("decomposed", ZOOM * np.eye(2), 1.0)
    demands = controller.plan_demands(unit, template, np.zeros(2))
    chosen = shortest_duration(demands, limits(image_px_per_cycle=BUDGET[binding], joint_speed_fraction=1e3))
    assert chosen.binding == binding and chosen.T == max(chosen.bounds.values())
    plan = make_plan("decomposed", ZOOM * np.eye(2), chosen.T)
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
