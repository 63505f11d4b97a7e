"""The first-order relations of daemon/control/geometry.py against full perspective ground truth.

A planar outline of size ``s`` sits at depth ``d`` on the optical axis of a camera that moves by the
exact exponential of a fixating twist; both views are projected with the pinhole model and the 2x2
affine map between them is fitted here by least squares (``tests.perspective.affine_lstsq``). The
measured motion matrix ``(A - I) / dt`` must approach the affine-camera prediction as ``s / d`` and
``dt`` go to zero.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from daemon.control.geometry import (
    DEFAULT_SLANT_DAMPING,
    fixation_rates,
    invariants_from_twist,
    motion_matrix_from_twist,
    perspective_rates,
    plane_rates,
    twist_from_invariants,
)
from daemon.vision.affine import fit_affine, invariants_of
from daemon.vision.tracker import ProjectiveShapeSpace
from protocol.contour import Contour
from protocol.frames import project
from tests import perspective as ps

RATIOS = (0.4, 0.2, 0.1, 0.05)
N_POINTS = 16
DT_SMALL = 1e-5

# (slant deg, tilt deg, d m, spin deg, V m/s, Wz rad/s)
CASES = [
    (0.0, 0.0, 0.6, 10.0, (0.05, -0.03, 0.04), 0.2),
    (20.0, 30.0, 0.5, 20.0, (0.04, 0.02, -0.03), -0.1),
    (40.0, 120.0, 0.8, -35.0, (-0.03, 0.05, 0.02), 0.3),
    (55.0, -60.0, 0.4, 70.0, (0.02, 0.03, 0.05), 0.0),
]


def fixating_twist(V: tuple[float, float, float], Wz: float, d: float) -> tuple[np.ndarray, np.ndarray]:
    V_c = np.asarray(V, dtype=float)
    return V_c, np.r_[fixation_rates(V_c, d), Wz]


def relative_residual(
    slant: float, tilt: float, d: float, spin: float, V, Wz: float, ratio: float, dt: float, shape=ps.blob
) -> float:
    """``|inv_measured - inv_model| / |inv_model|`` for an outline of size ``ratio * d``."""
    cTo = ps.object_pose(slant, tilt, d, spin)
    p, q, d_plane = ps.plane_of(cTo)
    V_c, W_c = fixating_twist(V, Wz, d)
    M_meas, _ = ps.measured_motion(cTo, shape(N_POINTS, ratio * d), V_c, W_c, dt)
    inv_model = invariants_from_twist(V_c, W_c, p, q, d_plane)
    return float(np.linalg.norm(invariants_of(M_meas) - inv_model) / np.linalg.norm(inv_model))


def test_geometry_fixture_places_the_plane_as_asked() -> None:
    cTo = ps.object_pose(30.0, 45.0, 0.7, 15.0)
    p, q, d = ps.plane_of(cTo)
    assert_allclose(np.degrees(np.arctan(np.hypot(p, q))), 30.0, atol=1e-9)
    assert_allclose(np.degrees(np.arctan2(q, p)), 45.0, atol=1e-9)
    assert_allclose(d, 0.7, rtol=1e-12)
    P_c = ps.in_camera(cTo, ps.blob(N_POINTS, 0.1))
    assert_allclose(P_c[:, 2], p * P_c[:, 0] + q * P_c[:, 1] + d, atol=1e-12)
    assert_allclose(P_c.mean(axis=0), [0.0, 0.0, 0.7], atol=1e-12)


def test_fitted_affine_map_agrees_with_daemon_fit() -> None:
    rng = np.random.default_rng(3)
    src = rng.normal(size=(N_POINTS, 2)) * 50 + 300
    dst = src @ np.array([[1.1, 0.2], [-0.1, 0.9]]).T + [4.0, -2.0] + rng.normal(size=src.shape) * 0.5
    A, t = ps.affine_lstsq(src, dst)
    fit = fit_affine(src, dst)
    assert_allclose(fit.A, A, rtol=1e-10)
    assert_allclose(fit.dst_centroid - fit.src_centroid, dst.mean(0) - src.mean(0), rtol=1e-12)


def test_motion_matrix_error_falls_with_object_size() -> None:
    """Linear in ``s/d`` for a generic outline (odd moments), quadratic for a centrally symmetric one."""
    print(f"\nrelative invariant residual |inv_meas - inv_model| / |inv_model|, dt = {DT_SMALL} s")
    print("shape   slant tilt   d    " + "  ".join(f"s/d={r:<5}" for r in RATIOS))
    for case in CASES:
        blob = [relative_residual(*case, ratio=r, dt=DT_SMALL) for r in RATIOS]
        sym = [relative_residual(*case, ratio=r, dt=DT_SMALL, shape=ps.ellipse) for r in RATIOS]
        for name, errs in (("blob", blob), ("ellipse", sym)):
            print(f"{name:7} {case[0]:5.0f} {case[1]:4.0f} {case[2]:4.1f}  " + "  ".join(f"{e:9.2e}" for e in errs))
        # halving s/d removes at least 40 % of the error (linear), 65 % for the symmetric outline
        assert all(b < 0.6 * a for a, b in zip(blob, blob[1:], strict=False)), blob
        assert all(b < 0.35 * a + 1e-5 for a, b in zip(sym, sym[1:], strict=False)), sym
        assert blob[-1] < 1e-2 and sym[-1] < 1e-3
        assert blob[0] < 0.1 and sym[0] < 0.05


def test_contour_centroid_is_still_to_second_order_in_size() -> None:
    """The fixated point is the outline's mean in space, not in the image: the image centroid drifts by O((s/d)^2)."""
    print("\nimage centroid speed (px/s) under fixation, and the fixated point's speed without (5)")
    for slant, tilt, d, spin, V, Wz in CASES:
        cTo = ps.object_pose(slant, tilt, d, spin)
        V_c, W_c = fixating_twist(V, Wz, d)
        speeds = [
            np.linalg.norm(ps.measured_motion(cTo, ps.blob(N_POINTS, r * d), V_c, W_c, DT_SMALL)[1]) for r in RATIOS
        ]
        unfixated = ps.INTRINSICS.f * np.linalg.norm(V_c[:2]) / d
        table = "  ".join(f"s/d={r}: {v:8.2e}" for r, v in zip(RATIOS, speeds, strict=True))
        print(f"slant {slant:4.0f}: {table}  unfixated {unfixated:.1f}")
        assert all(b < 0.35 * a for a, b in zip(speeds, speeds[1:], strict=False)), speeds
        assert speeds[-1] < 1e-3 * unfixated


def test_motion_matrix_entries_match_at_small_size() -> None:
    for slant, tilt, d, spin, V, Wz in CASES:
        cTo = ps.object_pose(slant, tilt, d, spin)
        p, q, d_plane = ps.plane_of(cTo)
        V_c, W_c = fixating_twist(V, Wz, d)
        M_meas, _ = ps.measured_motion(cTo, ps.blob(N_POINTS, 0.01 * d), V_c, W_c, DT_SMALL)
        M_model = motion_matrix_from_twist(V_c, W_c, p, q, d_plane)
        assert_allclose(M_meas, M_model, rtol=0, atol=2e-3 * np.abs(M_model).max())


def test_printed_equations_without_one_over_d_disagree_with_perspective() -> None:
    """(6) and (7) as printed (``p Vx`` without ``1/d``) are wrong unless ``d = 1 m``."""
    slant, tilt, d, spin, V, Wz = CASES[3]
    cTo = ps.object_pose(slant, tilt, d, spin)
    p, q, _ = ps.plane_of(cTo)
    V_c, W_c = fixating_twist(V, Wz, d)
    M_meas, _ = ps.measured_motion(cTo, ps.blob(N_POINTS, 0.02 * d), V_c, W_c, DT_SMALL)
    div, curl, _, _ = invariants_of(M_meas)
    Vx, Vy, Vz = V_c
    printed_div = 2 * Vz / d + p * Vx + q * Vy
    printed_curl = -2 * Wz - q * Vx + p * Vy
    model = invariants_from_twist(V_c, W_c, p, q, d)
    assert abs(div - model[0]) < 0.01 * abs(model[0])
    assert abs(curl - model[1]) < 0.01 * abs(model[1])
    assert abs(printed_div - div) > 0.1 * abs(div)
    assert abs(printed_curl - curl) > 0.1 * abs(curl)


def test_motion_matrix_error_falls_linearly_with_dt() -> None:
    """``(A - I) / dt = M + O(dt)``: the finite interval is a first-order error, ``|M| dt / 2`` in size."""
    dts = (0.2, 0.1, 0.05, 0.025)
    print("\nrelative invariant residual vs dt at s/d = 0.005")
    for case in CASES:
        errs = [relative_residual(*case, ratio=0.005, dt=dt) for dt in dts]
        print(f"slant {case[0]:4.0f}: " + "  ".join(f"dt={dt}: {e:8.2e}" for dt, e in zip(dts, errs, strict=True)))
        assert all(1.7 < a / b < 2.3 for a, b in zip(errs, errs[1:], strict=False)), errs
        assert errs[-1] < 0.02


def test_fixation_rates_hold_the_fixated_point_still_to_second_order() -> None:
    """The image of the fixated point moves by O(dt^2) with (5), by O(dt) without it."""
    dts = np.array([0.08, 0.04, 0.02, 0.01])
    origin = np.zeros((1, 3))
    print("\nimage displacement (px) of the fixated point")
    for slant, tilt, d, spin, V, Wz in CASES:
        cTo = ps.object_pose(slant, tilt, d, spin)
        V_c, W_c = fixating_twist(V, Wz, d)
        x0 = ps.image(cTo, origin)
        fix = np.array([np.linalg.norm(ps.image(ps.move_camera(cTo, V_c, W_c, dt), origin) - x0) for dt in dts])
        free = np.array(
            [np.linalg.norm(ps.image(ps.move_camera(cTo, V_c, [0.0, 0.0, Wz], dt), origin) - x0) for dt in dts]
        )
        print(
            f"slant {slant:4.0f}: fixating {np.array2string(fix, precision=4)}"
            f"  unfixated {np.array2string(free, precision=2)}"
        )
        assert_allclose(fix[:-1] / fix[1:], 4.0, rtol=0.1)
        assert_allclose(free[:-1] / free[1:], 2.0, rtol=0.1)
        assert np.all(fix < 0.05 * free)


def test_twist_from_invariants_inverts_exactly_without_damping() -> None:
    rng = np.random.default_rng(11)
    for _ in range(50):
        slant = rng.uniform(2.0, 70.0)
        p, q = ps.gradient_of(slant, rng.uniform(-180, 180))
        d = rng.uniform(0.2, 2.0)
        V = rng.normal(size=3) * 0.05
        W = np.r_[fixation_rates(V, d), rng.normal() * 0.3]
        V_r, W_r = twist_from_invariants(invariants_from_twist(V, W, p, q, d), p, q, d, slant_damping=0.0)
        assert_allclose(V_r, V, rtol=0, atol=1e-12)
        assert_allclose(W_r, W, rtol=0, atol=1e-12)


def test_twist_from_perspective_invariants_recovers_the_twist() -> None:
    for slant, tilt, d, spin, V, Wz in CASES[1:]:
        cTo = ps.object_pose(slant, tilt, d, spin)
        p, q, d_plane = ps.plane_of(cTo)
        V_c, W_c = fixating_twist(V, Wz, d)
        M_meas, _ = ps.measured_motion(cTo, ps.blob(N_POINTS, 0.05 * d), V_c, W_c, DT_SMALL)
        V_r, W_r = twist_from_invariants(invariants_of(M_meas), p, q, d_plane, slant_damping=0.0)
        assert_allclose(V_r, V_c, rtol=0, atol=0.02 * np.linalg.norm(V_c) / np.tan(np.radians(slant)))
        assert_allclose(W_r, W_c, rtol=0, atol=0.02 * np.linalg.norm(W_c) / np.tan(np.radians(slant)))


def test_damped_inversion_degrades_gracefully_near_fronto_parallel() -> None:
    d = 0.5
    V = np.array([0.03, -0.04, 0.02])
    W = np.r_[fixation_rates(V, d), 0.1]
    slants = (0.0, 1.0, 3.0, 10.0, 30.0)
    rel = []
    damping_deg = np.degrees(np.arctan(DEFAULT_SLANT_DAMPING))
    print(f"\nrelative error of recovered lateral velocity, damping = {damping_deg:.1f} deg")
    for slant in slants:
        p, q = ps.gradient_of(slant, 40.0)
        V_r, _ = twist_from_invariants(invariants_from_twist(V, W, p, q, d), p, q, d)
        err = np.linalg.norm(V_r[:2] - V[:2]) / np.linalg.norm(V[:2])
        rel.append(err)
        ratio = np.linalg.norm(V_r[:2]) / np.linalg.norm(V[:2])
        print(f"slant {slant:4.0f} deg: {err:.4f}  |V_lat| recovered / true = {ratio:.4f}")
        # damping shrinks the lateral velocity towards zero, it never amplifies it
        assert np.linalg.norm(V_r[:2]) <= np.linalg.norm(V[:2]) * (1 + 1e-12)
    assert all(b < a for a, b in zip(rel, rel[1:], strict=False))
    assert rel[0] <= 1.0 + 1e-12
    assert rel[-1] < 0.01


def test_damped_inversion_stays_bounded_on_noisy_invariants() -> None:
    """Near p = q = 0 a deformation that is pure noise maps to at most ``d |def| / (2 lambda)``."""
    rng = np.random.default_rng(5)
    d = 0.5
    lam = DEFAULT_SLANT_DAMPING
    worst_damped = worst_undamped = 0.0
    for _ in range(200):
        p, q = ps.gradient_of(rng.uniform(0.0, 0.5), rng.uniform(-180, 180))
        inv = rng.normal(size=4) * 0.05
        V_r, W_r = twist_from_invariants(inv, p, q, d)
        assert np.all(np.isfinite(V_r)) and np.all(np.isfinite(W_r))
        bound = d * np.hypot(inv[2], inv[3]) / (2 * lam)
        assert np.linalg.norm(V_r[:2]) <= bound * (1 + 1e-9)
        worst_damped = max(worst_damped, np.linalg.norm(V_r[:2]))
        V_u, _ = twist_from_invariants(inv, p, q, d, slant_damping=0.0)
        worst_undamped = max(worst_undamped, np.linalg.norm(V_u[:2]))
    print(
        f"\nnoise 0.05/s on the invariants, slant < 0.5 deg: worst |V_lat| damped {worst_damped:.3f} m/s,"
        f" undamped {worst_undamped:.1f} m/s"
    )
    assert worst_undamped > 20 * worst_damped


def exact_plane_derivative(cTo: np.ndarray, V: np.ndarray, W: np.ndarray, h: float = 1e-5) -> np.ndarray:
    """Central difference of the plane seen from the exactly moving camera."""
    return (ps.plane_of(ps.move_camera(cTo, V, W, h)) - ps.plane_of(ps.move_camera(cTo, V, W, -h))) / (2 * h)


def test_plane_rates_match_finite_differences_of_exact_motion() -> None:
    rng = np.random.default_rng(21)
    for fixating in (True, False):
        for _ in range(20):
            d = rng.uniform(0.3, 1.5)
            cTo = ps.object_pose(rng.uniform(0, 60), rng.uniform(-180, 180), d, rng.uniform(-90, 90))
            V = rng.normal(size=3) * 0.05
            W = np.r_[fixation_rates(V, d), rng.normal() * 0.3] if fixating else rng.normal(size=3) * 0.3
            rates = plane_rates(V, W, *ps.plane_of(cTo))
            assert_allclose(rates, exact_plane_derivative(cTo, V, W), rtol=1e-6, atol=1e-8)


def test_integrated_plane_rates_match_exponential_motion_over_a_second() -> None:
    """No first-order approximation left: integrating the rates gives the exactly moved plane."""
    rng = np.random.default_rng(22)
    for _ in range(5):
        cTo = ps.object_pose(rng.uniform(0, 50), rng.uniform(-180, 180), 0.7)
        V = rng.normal(size=3) * 0.05
        W = rng.normal(size=3) * 0.2
        sol = solve_ivp(
            lambda _t, x, V=V, W=W: plane_rates(V, W, *x),
            (0.0, 1.0),
            ps.plane_of(cTo),
            method="DOP853",
            rtol=1e-12,
            atol=1e-12,
        )
        assert_allclose(sol.y[:, -1], ps.plane_of(ps.move_camera(cTo, V, W, 1.0)), rtol=1e-9, atol=1e-10)


def test_fixated_point_stays_at_principal_point_in_pixels() -> None:
    """Sanity of the fixture: the object origin is imaged at the principal point before any motion."""
    cTo = ps.object_pose(35.0, 10.0, 0.6)
    assert_allclose(project(cTo[:3, 3], ps.INTRINSICS), ps.INTRINSICS.centre, atol=1e-12)


def _fit_projective(space: ProjectiveShapeSpace, points: np.ndarray) -> np.ndarray:
    """Gauss-Newton fit of the projective state whose control points best match ``points`` (N, 2)."""
    x = np.zeros(space.dim)
    for _ in range(30):
        Q = space.control_points(x)
        J = np.zeros((Q.size, space.dim))
        for j in range(space.dim):
            dx = np.zeros(space.dim)
            dx[j] = 1e-7
            J[:, j] = (space.control_points(x + dx) - Q).ravel() / 1e-7
        step = np.linalg.lstsq(J, (points - Q).ravel(), rcond=None)[0]
        x += step
        if np.max(np.abs(step)) < 1e-13:
            break
    return x


@pytest.mark.parametrize("slant, tilt", [(0.0, 0.0), (10.0, 30.0), (30.0, 120.0)])
def test_perspective_rates_match_the_perspective_image(slant: float, tilt: float) -> None:
    """The projective terms of a plane's image move as perspective_rates says, even fronto-parallel.

    Ground truth: the outline projected through a full pinhole before and after an exact fixating
    translation; the tracker's projective shape space is fitted to both.
    """
    p, q = ps.gradient_of(slant, tilt)
    d = 0.6
    cTo = ps.object_pose(slant, tilt, d, spin_deg=20.0)
    P = ps.blob(20, 0.15)
    space = ProjectiveShapeSpace(Contour(ps.image(cTo, P)), 80)
    k = space.rms_radius / ps.INTRINSICS.f
    dt = 1e-4
    for V in (np.array([0.05, 0.0, 0.0]), np.array([0.0, 0.05, 0.0]), np.array([0.0, 0.0, 0.05])):
        W = np.r_[fixation_rates(V, d), 0.0]
        x = _fit_projective(space, ps.image(ps.move_camera(cTo, V, W, dt), P))
        assert_allclose(x[6:] / dt, perspective_rates(V, p, q, d, k), atol=2e-4)


def test_perspective_steers_lateral_motion_at_the_singularity_of_8() -> None:
    """With p = q = 0, (8) says nothing; the perspective terms recover the lateral speed exactly."""
    d, k = 0.5, 0.2
    V = np.array([0.03, -0.02, 0.01])
    W = np.r_[fixation_rates(V, d), 0.0]
    inv = invariants_from_twist(V, W, 0.0, 0.0, d)
    dh = perspective_rates(V, 0.0, 0.0, d, k)
    V_damped, _ = twist_from_invariants(inv, 0.0, 0.0, d)
    V_steered, W_steered = twist_from_invariants(inv, 0.0, 0.0, d, slant_damping=0.0, perspective=(dh, k, 1.0))
    assert np.linalg.norm(V_damped[:2]) < 1e-12  # the paper's inversion cannot move laterally here
    assert_allclose(V_steered, V, atol=1e-12)
    assert_allclose(W_steered, W, atol=1e-12)


def test_perspective_and_8_agree_on_a_slanted_plane() -> None:
    """Given consistent rates, the joint least squares returns the twist that produced them."""
    p, q, d, k = 0.3, -0.4, 0.7, 0.15
    V = np.array([-0.02, 0.04, 0.015])
    W = np.array([*fixation_rates(V, d), 0.1])
    inv = invariants_from_twist(V, W, p, q, d)
    V_out, W_out = twist_from_invariants(inv, p, q, d, 0.0, (perspective_rates(V, p, q, d, k), k, 3.0))
    assert_allclose(V_out, V, atol=1e-9)
    assert_allclose(W_out, W, atol=1e-9)
