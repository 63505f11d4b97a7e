"""The planner against independent truths: numerical integration of dx/dt = M x, finite differences, areas."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from daemon.control.planner import (
    TIME_LAWS,
    Plan,
    TimeLaw,
    affine_in_the_large,
    make_plan,
    polar_2x2,
    rotation_2d,
    tabulated_law,
    time_law,
)
from protocol.contour import Contour, signed_area

T = 4.0
LAWS = ["paper", "decomposed"]
TIMES = ["quintic", "cubic", "trapezoid"]

# A few maps in the large with det > 0: roll + anisotropic stretch, a retreat with shear, a 160-degree
# roll with an approach, and a roll the long way round (350 degrees).
TARGETS = {
    "roll-stretch": rotation_2d(np.radians(40.0)) @ np.array([[1.3, 0.2], [0.2, 0.7]]),
    "retreat-shear": np.array([[0.6, 0.25], [-0.05, 0.5]]),
    "roll160-approach": 1.4 * rotation_2d(np.radians(160.0)),
    "roll350": rotation_2d(np.radians(350.0)) @ np.array([[0.9, -0.1], [-0.1, 1.1]]),
}


def initial_contour() -> Contour:
    """An irregular 12-point contour about (320, 240) pixels."""
    s = np.linspace(0.0, 2.0 * np.pi, 12, endpoint=False)
    r = 60.0 + 15.0 * np.cos(3.0 * s) + 8.0 * np.sin(s)
    return Contour(np.column_stack([320.0 + 1.4 * r * np.cos(s), 240.0 + r * np.sin(s)]))


def test_time_laws_start_and_end_and_alpha_is_the_derivative() -> None:
    for law in TIME_LAWS.values():
        assert law.beta(0.0) == 0.0 and law.beta(1.0) == 1.0
        assert_allclose(law.beta(0.5), 0.5, atol=1e-15)
        tau = np.linspace(0.01, 0.99, 50)
        h = 1e-6
        fd = (law.beta(tau + h) - law.beta(tau - h)) / (2 * h)
        assert_allclose(law.alpha(tau), fd, atol=1e-8)
        assert np.all(np.diff(law.beta(np.linspace(0, 1, 101))) > 0)


@pytest.mark.parametrize("target", sorted(TARGETS))
@pytest.mark.parametrize("time", TIMES)
@pytest.mark.parametrize("law", LAWS)
def test_integrating_the_motion_matrix_lands_on_the_template(law: str, time: str, target: str) -> None:
    A_T = TARGETS[target]
    plan = make_plan(law, A_T, T, time)
    x0 = initial_contour()
    X0 = x0.control_points - x0.centroid()  # (N, 2), centred

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        return (y.reshape(-1, 2) @ plan.M(t).T).ravel()

    t_eval = np.linspace(0.0, T, 9)
    sol = solve_ivp(rhs, (0.0, T), X0.ravel(), method="DOP853", rtol=1e-11, atol=1e-10, t_eval=t_eval)
    assert sol.success
    X_end = sol.y[:, -1].reshape(-1, 2)
    # Ground truth of the end point: A_T applied to the centred control points, i.e. the template.
    assert_allclose(X_end, X0 @ A_T.T, atol=1e-6)  # pixels, on a contour ~150 px across
    # Along the way the integral follows the planned contour, whose centroid stays put.
    for k, t in enumerate(t_eval):
        planned = plan.contour(x0, t)
        assert_allclose(sol.y[:, k].reshape(-1, 2) + x0.centroid(), planned.control_points, atol=1e-6)
        assert_allclose(planned.centroid(), x0.centroid(), atol=1e-9)


@pytest.mark.parametrize("law", LAWS)
def test_plan_starts_at_identity_and_ends_exactly_on_A_T(law: str) -> None:
    A_T = TARGETS["roll-stretch"]
    plan = make_plan(law, A_T, T)
    assert_allclose(plan.A(0.0), np.eye(2), rtol=0, atol=1e-15)
    assert_allclose(plan.A(T), A_T, rtol=0, atol=1e-15)
    # Outside [0, T] the plan holds its end points and is at rest.
    assert_allclose(plan.A(-1.0), np.eye(2), rtol=0, atol=1e-15)
    assert_allclose(plan.A(T + 3.0), A_T, rtol=0, atol=1e-15)
    assert_allclose(plan.M(-1.0), 0.0, atol=0)
    assert_allclose(plan.M(T + 3.0), 0.0, atol=0)
    assert plan.duration == T


def dM_dt(plan: Plan, t: float, h: float = 1e-4) -> np.ndarray:
    """One-sided at the ends (the plan is clipped outside [0, T]), central inside."""
    if t <= 0.0:
        return (plan.M(h) - plan.M(0.0)) / h
    if t >= plan.duration:
        return (plan.M(plan.duration) - plan.M(plan.duration - h)) / h
    return (plan.M(t + h) - plan.M(t - h)) / (2 * h)


@pytest.mark.parametrize("time", ["quintic", "trapezoid"])
@pytest.mark.parametrize("law", LAWS)
def test_speed_and_acceleration_vanish_at_both_ends(law: str, time: str) -> None:
    plan = make_plan(law, TARGETS["roll-stretch"], T, time)
    for t in (0.0, T):
        assert_allclose(plan.M(t), 0.0, atol=1e-15)
        assert_allclose(dM_dt(plan, t, h=1e-6), 0.0, atol=1e-5)  # 1/s^2; a one-sided difference is O(h)
    assert np.abs(dM_dt(plan, 0.125 * T)).max() > 0.05  # while speeding up it does accelerate


def test_the_trapezoids_peak_speed_is_four_thirds_of_its_mean_and_held_between_the_blends() -> None:
    """Integrated numerically, the trapezoid's speed averages 1 (beta goes from 0 to 1) and peaks at
    4/3 of that, flat over the middle half, where the quintic's peaks at 15/8: under a speed limit
    its plan is shorter by the ratio of the two."""
    tau = np.linspace(0.0, 1.0, 400_001)
    for name, peak in (("trapezoid", 4.0 / 3.0), ("quintic", 15.0 / 8.0)):
        alpha = time_law(name).alpha(tau)
        mean = float(np.sum(0.5 * (alpha[1:] + alpha[:-1]) * np.diff(tau)))
        assert_allclose(mean, 1.0, atol=1e-9)
        assert_allclose(alpha.max() / mean, peak, rtol=1e-9)
    alpha = time_law("trapezoid").alpha(tau)
    middle = (tau >= 0.25) & (tau <= 0.75)
    assert_allclose(alpha[middle], 4.0 / 3.0, rtol=1e-12)
    assert np.all(np.diff(alpha[tau <= 0.25]) >= 0) and np.all(np.diff(alpha[tau >= 0.75]) <= 0)


@pytest.mark.parametrize("law", LAWS)
def test_cubic_speed_vanishes_but_acceleration_does_not(law: str) -> None:
    plan = make_plan(law, TARGETS["roll-stretch"], T, "cubic")
    for t in (0.0, T):
        assert_allclose(plan.M(t), 0.0, atol=1e-15)
    # At t = 0, A = I and dA/dt = 0, so dM/dt = d2A/dt2: a forward second difference of A.
    h = 1e-4
    d2A = (plan.A(2 * h) - 2 * plan.A(h) + plan.A(0.0)) / h**2
    assert_allclose(dM_dt(plan, 0.0, h=1e-7), d2A, rtol=1e-3, atol=1e-6)
    assert np.abs(d2A).max() > 0.1  # 1/s^2: the cubic law starts with a jolt


@pytest.mark.parametrize("law", LAWS)
@pytest.mark.parametrize("time", TIMES)
def test_closed_form_equals_finite_difference_of_A(law: str, time: str) -> None:
    plan = make_plan(law, TARGETS["retreat-shear"], T, time)
    h = 1e-6
    for t in np.linspace(0.05 * T, 0.95 * T, 11):
        fd = (plan.A(t + h) - plan.A(t - h)) / (2 * h) @ np.linalg.inv(plan.A(t))
        assert_allclose(plan.M(t), fd, atol=1e-8)


def uneven_law() -> TimeLaw:
    """A tabulated law that is slow, then fast, then slow: knots as a profiled plan has them."""
    tau = np.array([0.0, 0.1, 0.35, 0.4, 0.8, 1.0])
    shape = np.array([0.0, 0.6, 0.6, 1.6, 1.6, 0.0])
    return tabulated_law("uneven", tau, shape / np.sum(0.5 * (shape[1:] + shape[:-1]) * np.diff(tau)))


@pytest.mark.parametrize("law", LAWS)
def test_a_tabulated_laws_plan_is_its_integral_and_its_closed_form_the_finite_difference(law: str) -> None:
    time = uneven_law()
    tau = np.linspace(0.0, 1.0, 100_001)
    alpha = time.alpha(tau)
    assert_allclose(time.beta(tau), np.r_[0.0, np.cumsum(0.5 * (alpha[1:] + alpha[:-1]) * np.diff(tau))], atol=1e-12)
    plan = make_plan(law, TARGETS["retreat-shear"], T, time)
    h = 1e-6
    for t in np.linspace(0.05 * T, 0.95 * T, 11):
        fd = (plan.A(t + h) - plan.A(t - h)) / (2 * h) @ np.linalg.inv(plan.A(t))
        assert_allclose(plan.M(t), fd, atol=1e-6)
    assert_allclose(plan.A(T), TARGETS["retreat-shear"], atol=1e-12)


def test_a_tabulated_law_that_does_not_reach_the_end_is_refused() -> None:
    with pytest.raises(ValueError, match="integrating to 1"):
        tabulated_law("short", [0.0, 0.5, 1.0], [0.0, 1.0, 0.0])


def test_eq_11_misread_with_alpha_on_A_T_only_is_wrong() -> None:
    """(11) as printed, read with alpha multiplying only A_T, is not at rest at t = 0 (M = -I/T)."""
    A_T = TARGETS["retreat-shear"]
    plan = make_plan("paper", A_T, T)
    law = time_law("quintic")
    gamma = np.linalg.det(A_T) - np.trace(A_T) + 1.0
    delta = np.trace(A_T) - 2.0
    tau = 0.0
    a, b = law.alpha(tau), law.beta(tau)
    misread = (a * A_T + (b * gamma - 1.0) * np.eye(2)) / (T * (b * b * gamma + b * delta + 1.0))
    assert_allclose(misread, -np.eye(2) / T)
    assert_allclose(plan.M(0.0), 0.0, atol=1e-15)


@pytest.mark.parametrize("law", LAWS)
def test_divergence_is_the_rate_of_log_area(law: str) -> None:
    """Independent check of invariants(): for an affine flow d ln(area)/dt = tr M = div."""
    plan = make_plan(law, TARGETS["roll-stretch"], T)
    x0 = initial_contour()
    h = 1e-5
    for t in np.linspace(0.1 * T, 0.9 * T, 5):
        la = [np.log(signed_area(plan.contour(x0, s).control_points)) for s in (t - h, t + h)]
        assert_allclose(plan.invariants(t)[0], (la[1] - la[0]) / (2 * h), atol=1e-7)


@pytest.mark.parametrize("deg, paper_scale", [(60.0, np.cos(np.radians(30.0))), (160.0, np.cos(np.radians(80.0)))])
def test_pure_roll_midway_scale(deg: float, paper_scale: float) -> None:
    A_T = rotation_2d(np.radians(deg))
    x0 = initial_contour()
    area0 = signed_area(x0.control_points)

    def scale(law: str, t: float) -> float:
        return float(np.sqrt(signed_area(make_plan(law, A_T, T).contour(x0, t).control_points) / area0))

    assert_allclose(scale("paper", T / 2), paper_scale, rtol=1e-12)  # 0.866 and 0.174: the camera backs off
    for t in np.linspace(0.0, T, 21):  # the decomposed law keeps the area all the way
        assert_allclose(scale("decomposed", t), 1.0, rtol=1e-12)


def test_shorter_rotation_is_chosen() -> None:
    S = np.array([[0.9, -0.1], [-0.1, 1.1]])
    plan = make_plan("decomposed", TARGETS["roll350"], T)
    assert_allclose(np.degrees(plan.theta), -10.0, atol=1e-12)
    assert_allclose(plan.S, S, atol=1e-14)
    # Midway: half the (short) rotation, the geometric mean of the stretch.
    w, V = np.linalg.eigh(S)
    assert_allclose(plan.A(T / 2), rotation_2d(np.radians(-5.0)) @ V @ np.diag(np.sqrt(w)) @ V.T, atol=1e-14)


def test_half_turn_is_taken_positive_and_the_straight_line_refuses_it() -> None:
    for A_T in (rotation_2d(np.pi), -np.eye(2), np.array([[-1.0, 0.0], [-0.0, -1.0]]), 2.0 * rotation_2d(np.pi)):
        theta, _ = polar_2x2(A_T)
        assert theta == np.pi
        plan = make_plan("decomposed", A_T, T)
        # Midway the contour has turned a quarter turn clockwise on screen (positive theta).
        R = plan.A(T / 2) / np.sqrt(np.linalg.det(plan.A(T / 2)))
        assert_allclose(R, rotation_2d(np.pi / 2), atol=1e-12)
        with pytest.raises(ValueError, match="singular"):
            make_plan("paper", A_T, T)
    # Just off the half turn the direction follows the shorter way, continuously on each side.
    assert_allclose(np.degrees(polar_2x2(rotation_2d(np.radians(179.9)))[0]), 179.9, atol=1e-9)
    assert_allclose(np.degrees(polar_2x2(rotation_2d(np.radians(180.1)))[0]), -179.9, atol=1e-9)


def test_decomposed_refuses_a_mirror_or_degenerate_map() -> None:
    with pytest.raises(ValueError, match="det A_T"):
        make_plan("decomposed", np.diag([1.0, -1.0]), T)
    with pytest.raises(ValueError, match="det A_T"):
        make_plan("decomposed", np.array([[1.0, 2.0], [0.5, 1.0]]), T)


def test_unknown_names_list_the_known_ones() -> None:
    with pytest.raises(ValueError, match=r"unknown plan 'linear'.*decomposed.*paper"):
        make_plan("linear", np.eye(2), T)
    with pytest.raises(ValueError, match=r"unknown time law 'septic'.*cubic.*quintic"):
        make_plan("paper", np.eye(2), T, "septic")
    with pytest.raises(ValueError, match="positive"):
        make_plan("paper", np.eye(2), 0.0)


def test_affine_in_the_large_recovers_a_known_map() -> None:
    x0 = initial_contour()
    A = TARGETS["retreat-shear"]
    template = x0.transformed(A, t=(12.0, -7.0))  # the template may sit elsewhere in the image
    assert_allclose(affine_in_the_large(x0, template), A, atol=1e-12)
    with pytest.raises(ValueError, match="same number"):
        affine_in_the_large(x0, Contour(template.control_points[:-1]))


@pytest.mark.parametrize("law", LAWS)
def test_plan_with_template_ends_on_its_exact_shape(law: str) -> None:
    """A template no affine map reaches (a perspective-like bend): the plan still ends on it."""
    x0 = initial_contour()
    Q = x0.transformed(TARGETS["roll-stretch"], t=(30.0, 10.0)).control_points
    bend = 4e-4 * (Q[:, 0:1] - Q[:, 0].mean()) ** 2 * np.array([[0.0, 1.0]])  # pixels, not affine
    template = Contour(Q + bend)
    plan = make_plan(law, affine_in_the_large(x0, template), T)
    assert_allclose(plan.contour(x0, 0.0, template).control_points, x0.control_points, atol=1e-12)
    end = plan.contour(x0, T, template)
    # The template's own control points, moved to the initial centroid (fixation keeps it).
    assert_allclose(end.control_points, template.control_points - template.centroid() + x0.centroid(), atol=1e-9)
    assert np.abs(plan.contour(x0, T).control_points - end.control_points).max() > 1.0  # the affine part alone misses
    for t in np.linspace(0.0, T, 7):
        assert_allclose(plan.contour(x0, t, template).centroid(), x0.centroid(), atol=1e-9)
