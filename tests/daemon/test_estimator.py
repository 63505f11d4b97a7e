"""Plane estimation (calibration (12) and the filter) against full perspective ground truth."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import expm

from daemon.control.estimator import (
    CalibrationMove,
    EstimatorConfig,
    PlaneEstimate,
    PlaneEstimator,
    calibrate,
    calibrate_linear,
    calibrate_paper,
    fixating_move,
    interval_invariants,
    invariant_covariance,
)
from daemon.control.geometry import fixation_rates, invariants_from_twist
from daemon.vision.affine import invariants_of
from tests import perspective as ps

N_POINTS = 24
CAL_LENGTH = 0.04  # m per calibration move
CAL_TIME = 1.0  # s


def paper_plan(length: float = CAL_LENGTH, duration: float = CAL_TIME) -> list[tuple[np.ndarray, float]]:
    """The three fixating translations of (12): towards the object, then right, then down."""
    v = length / duration
    return [(np.array(V), duration) for V in ([0.0, 0.0, v], [v, 0.0, 0.0], [0.0, v, 0.0])]


def perspective_moves(
    cTo: np.ndarray, P_o: np.ndarray, plan: list[tuple[np.ndarray, float]]
) -> tuple[list[CalibrationMove], np.ndarray]:
    """Execute single-axis fixating moves exactly (constant twist, (5) at the true depth) and measure them."""
    moves = []
    for V, T in plan:
        W = np.r_[fixation_rates(V, ps.plane_of(cTo)[2]), 0.0]
        cT1 = ps.move_camera(cTo, V, W, T)
        A, _ = ps.affine_lstsq(ps.image(cTo, P_o), ps.image(cT1, P_o))
        moves.append(CalibrationMove(V=V, duration=T, invariants=invariants_of((A - np.eye(2)) / T)))
        cTo = cT1
    return moves, cTo


def plane(cTo: np.ndarray) -> PlaneEstimate:
    return PlaneEstimate.from_array(ps.plane_of(cTo))


# ---------------------------------------------------------------- PlaneEstimate


def test_plane_estimate_slant_tilt_and_angles() -> None:
    e = PlaneEstimate.from_slant_tilt(30.0, 120.0, 0.6)
    assert_allclose([e.slant_deg, e.tilt_deg, e.d], [30.0, 120.0, 0.6], atol=1e-12)
    # the fixture builds the same plane independently
    assert_allclose(e.as_array(), ps.plane_of(ps.object_pose(30.0, 120.0, 0.6)), atol=1e-12)
    assert e.normal @ np.array([0.0, 0.0, -0.6]) > 0  # towards the camera
    def angle(a: tuple[float, float], b: tuple[float, float]) -> float:
        return PlaneEstimate.from_slant_tilt(*a, 1.0).angle_to_deg(PlaneEstimate.from_slant_tilt(*b, 0.3))

    assert_allclose(angle((10.0, 40.0), (35.0, 40.0)), 25.0, atol=1e-9)  # same tilt: slants subtract
    assert_allclose(angle((20.0, 0.0), (20.0, 180.0)), 40.0, atol=1e-9)  # opposite tilts: slants add


# ---------------------------------------------------------------- finite moves


@pytest.mark.parametrize("V", [(0.0, 0.0, 0.05), (0.05, 0.0, 0.0), (0.0, -0.04, 0.0), (0.03, 0.04, 0.0)])
def test_fixating_move_matches_exact_motion(V: tuple[float, float, float]) -> None:
    """Plane after the move exactly, image map to the affine-camera accuracy of a small outline."""
    cTo = ps.object_pose(35.0, 60.0, 0.5, 25.0)
    V_c = np.array(V)
    W = np.r_[fixation_rates(V_c, 0.5), 0.0]  # constant: these moves keep d, or have no rotation
    cT1 = ps.move_camera(cTo, V_c, W, 1.0)
    after, A = fixating_move(plane(cTo), V_c, 1.0)
    assert_allclose(after.as_array(), ps.plane_of(cT1), rtol=1e-9, atol=1e-10)
    P_o = ps.blob(N_POINTS, 0.005)
    A_meas, _ = ps.affine_lstsq(ps.image(cTo, P_o), ps.image(cT1, P_o))
    assert_allclose(A, A_meas, atol=2e-3)


# ---------------------------------------------------------------- calibration


def test_paper_form_is_consistent_with_the_geometry_relations() -> None:
    """(12) with ``div`` as in geometry.py recovers the plane from instantaneous invariants exactly."""
    truth = PlaneEstimate.from_slant_tilt(25.0, -70.0, 0.8)
    moves = [
        CalibrationMove(V, T, invariants_from_twist(V, np.r_[fixation_rates(V, truth.d), 0.0], *truth.as_array()))
        for V, T in paper_plan()
    ]
    for estimate in (calibrate_paper(moves), calibrate_linear(moves)):
        assert_allclose(estimate.as_array(), truth.as_array(), rtol=1e-12, atol=1e-12)


def test_paper_form_recovers_the_plane_from_tiny_perspective_moves() -> None:
    cTo = ps.object_pose(30.0, 20.0, 0.6, 10.0)
    moves, _ = perspective_moves(cTo, ps.blob(N_POINTS, 0.006), paper_plan(length=1e-4, duration=1e-3))
    truth = plane(cTo)
    for estimate in (calibrate_paper(moves), calibrate_linear(moves)):
        assert estimate.angle_to_deg(truth) < 0.1
        assert_allclose(estimate.d, truth.d, rtol=1e-3)


CAL_SLANTS = (10.0, 30.0, 50.0)
CAL_DEPTHS = (0.4, 0.7, 1.0)
OBJECT_SIZE = 0.06  # m: s/d from 0.06 to 0.15


def test_calibrate_recovers_the_plane_from_exact_finite_moves() -> None:
    """4 cm moves: the exact finite-move model is needed; the instantaneous forms are off by degrees."""
    print(f"\ncalibration, {CAL_LENGTH * 100:.0f} cm moves, {OBJECT_SIZE * 100:.0f} cm outline:", end=" ")
    print("orientation error deg / depth error %")
    print("slant   d    paper (12)        linear            calibrate")
    worst = np.zeros(4)
    for i, slant in enumerate(CAL_SLANTS):
        for d in CAL_DEPTHS:
            cTo = ps.object_pose(slant, 40.0 + 70.0 * i, d, 15.0)
            moves, cT_end = perspective_moves(cTo, ps.blob(N_POINTS, OBJECT_SIZE), paper_plan())
            truth = plane(cT_end)
            row = []
            for estimate in (calibrate_paper(moves), calibrate_linear(moves), calibrate(moves)):
                row.append((estimate.angle_to_deg(truth), 100 * (estimate.d - truth.d) / truth.d))
            print(f"{slant:5.0f} {d:4.1f}  " + "  ".join(f"{a:6.2f} / {e:6.2f}  " for a, e in row))
            worst = np.maximum(worst, [*np.abs(row[2]), *np.abs(calibrate(moves).as_array()[:2] - truth.as_array()[:2])])
    print(f"calibrate worst: {worst[0]:.2f} deg, {worst[1]:.2f} %, |p error| {worst[2]:.4f}, |q error| {worst[3]:.4f}")
    assert worst[0] < 0.5
    assert worst[1] < 1.0
    assert np.all(worst[2:] < 0.01)


def start_for_end(cT_end: np.ndarray, plan: list[tuple[np.ndarray, float]]) -> np.ndarray:
    """The object pose from which ``plan`` ends at ``cT_end``: the single-axis moves run backwards exactly."""
    cTo = cT_end
    for V, T in reversed(plan):
        cTo = ps.move_camera(cTo, V, np.r_[fixation_rates(V, ps.plane_of(cTo)[2]), 0.0], -T)
    return cTo


def test_calibrate_near_fronto_parallel() -> None:
    """The moves turn the camera by about L/d per lateral move: start so that the plane ends near slant 0."""
    print("\ncalibration ending near slant 0 (d = 0.5 m): estimated slant and orientation error, deg")
    for slant in (0.0, 1.0, 2.0, 5.0):
        cTo = start_for_end(ps.object_pose(slant, 30.0, 0.5, 15.0), paper_plan())
        moves, cT_end = perspective_moves(cTo, ps.blob(N_POINTS, OBJECT_SIZE), paper_plan())
        truth = plane(cT_end)
        assert_allclose(truth.slant_deg, slant, atol=1e-9)
        paper, fit = calibrate_paper(moves), calibrate(moves)
        print(
            f"slant {slant:3.0f} (start {plane(cTo).slant_deg:4.1f}):"
            f" calibrate {fit.slant_deg:5.2f} err {fit.angle_to_deg(truth):5.2f}"
            f"   paper {paper.slant_deg:5.2f} err {paper.angle_to_deg(truth):5.2f}"
            f"   depth err {100 * (fit.d - truth.d) / truth.d:+.2f} %"
        )
        assert fit.angle_to_deg(truth) < 0.5
        assert abs(fit.d - truth.d) < 0.01 * truth.d


def test_all_four_invariants_halve_the_calibration_noise() -> None:
    """Monte Carlo: noise on the measured invariants of the three moves, paper form vs least squares."""
    rng = np.random.default_rng(7)
    cTo = ps.object_pose(30.0, 45.0, 0.6, 15.0)
    moves, cT_end = perspective_moves(cTo, ps.blob(N_POINTS, OBJECT_SIZE), paper_plan())
    truth = plane(cT_end)
    sigma = 0.002  # 1/s: 0.2 px on a 100 px outline over a 1 s move

    def noisy() -> list[CalibrationMove]:
        return [CalibrationMove(m.V, m.duration, m.invariants + rng.normal(size=4) * sigma) for m in moves]

    paper = np.array([calibrate_paper(noisy()).as_array() for _ in range(300)])
    linear = np.array([calibrate_linear(noisy()).as_array() for _ in range(300)])
    full = np.array([calibrate(noisy()).as_array() for _ in range(20)])
    sd = {name: est.std(axis=0) for name, est in (("paper", paper), ("linear", linear), ("calibrate", full))}
    for name, s in sd.items():
        print(f"{name:9}: std p {s[0]:.4f}  q {s[1]:.4f}  d {1000 * s[2]:.2f} mm")
    err_full = [PlaneEstimate.from_array(x).angle_to_deg(truth) for x in full]
    print(f"calibrate: orientation error mean {np.mean(err_full):.2f} deg")
    assert np.all(sd["linear"][:2] < 0.7 * sd["paper"][:2])
    assert np.all(sd["calibrate"][:2] < 0.8 * sd["paper"][:2])
    assert np.mean(err_full) < 1.5


def test_calibration_rejects_moves_that_do_not_span_the_axes() -> None:
    lateral = [CalibrationMove(np.array([0.04, 0.0, 0.0]), 1.0, np.array([0.1, 0.0, 0.1, 0.0]))] * 3
    with pytest.raises(ValueError):
        calibrate_linear(lateral)
    with pytest.raises(ValueError):
        calibrate_paper(lateral)
    with pytest.raises(ValueError):
        CalibrationMove(np.zeros(2), 1.0, np.zeros(4))


# ---------------------------------------------------------------- measurement helpers


def test_interval_invariants_are_exact_for_a_constant_motion_matrix() -> None:
    M = np.array([[0.3, -0.2], [0.5, -0.1]])
    assert_allclose(interval_invariants(expm(M * 0.1), 0.1), invariants_of(M), atol=1e-12)
    # (A - I) / dt carries the M^2 dt / 2 bias that the logarithm removes
    assert np.linalg.norm(invariants_of((expm(M * 0.1) - np.eye(2)) / 0.1) - invariants_of(M)) > 0.005


def test_invariant_covariance_matches_monte_carlo_of_the_fit() -> None:
    rng = np.random.default_rng(9)
    src = ps.image(ps.object_pose(30.0, 10.0, 0.6), ps.blob(N_POINTS, 0.1))
    dst = 300 + (src - 300) @ np.array([[1.01, 0.003], [-0.002, 0.995]]).T
    sigma, dt, n = 0.3, 0.1, 4000
    # all fits at once: the joint 6-parameter least squares of tests.perspective.affine_lstsq, vectorised
    X_pinv = np.linalg.pinv(np.column_stack([src, np.ones(len(src))]))
    noisy = dst[None] + rng.normal(size=(n, *dst.shape)) * sigma
    A = np.einsum("kn,snj->sjk", X_pinv[:2], noisy)  # (n, 2, 2), rows of A per sample
    assert_allclose(A[0], ps.affine_lstsq(src, noisy[0])[0], atol=1e-12)
    samples = np.array([invariants_of((a - np.eye(2)) / dt) for a in A])
    predicted = invariant_covariance(src, sigma, dt)
    assert_allclose(np.cov(samples.T), predicted, rtol=0, atol=0.1 * np.abs(predicted).max())


# ---------------------------------------------------------------- the filter


def quintic_rate(tau: float) -> float:
    """d beta / d tau of the quintic time law of the planner: zero speed and acceleration at both ends."""
    return 30.0 * tau**2 * (1.0 - tau) ** 2


SEGMENTS = (  # start s, end s, displacement in the camera frame m, rotation about the optical axis rad
    (0.0, 4.0, np.array([0.10, -0.06, 0.12]), 0.4),
    (4.0, 8.0, np.array([-0.08, 0.10, -0.05]), -0.2),
)
DT = 0.1


def planned_twist(t: float) -> tuple[np.ndarray, float]:
    for t0, t1, dX, rot in SEGMENTS:
        if t0 <= t < t1:
            rate = quintic_rate((t - t0) / (t1 - t0)) / (t1 - t0)
            return rate * dX, rate * rot
    return np.zeros(3), 0.0


def fixating_twist(cTo: np.ndarray, V: np.ndarray, Wz: float, dt: float = DT) -> np.ndarray:
    """(5) at the true depth plus the centroid feedback that keeps the fixated point on the axis."""
    u = (ps.image(cTo, np.zeros((1, 3)))[0] - ps.INTRINSICS.centre) / ps.INTRINSICS.f
    return np.r_[fixation_rates(V, ps.plane_of(cTo)[2]), Wz] + 0.5 * np.r_[-u[1], u[0], 0.0] / dt


START_POSE = (35.0, 30.0, 0.7, 20.0)
WRONG_BY = np.array([1.4, 0.6, 1.4])  # initial guess: p and d 40 % high, q 40 % low
PLANE_ONLY = EstimatorConfig(mount_error_std_deg=0.0)
"""The filter of the plane alone: the camera mount taken as exact."""


def run_filter(seed: int, pixel_noise: float, size: float = 0.1, dt: float = DT, measured_noise: bool = True,
               config: EstimatorConfig = PLANE_ONLY, mount: np.ndarray | None = None,
               estimator: list[PlaneEstimator] | None = None) -> list[tuple[float, float, float, bool, float]]:
    """Fly the planned path at one frame every ``dt`` s; per frame ``(t, orientation error deg,
    depth error, update used, z-score)``. Each update is told the invariants' covariance computed
    from the outline and the noise (``measured_noise``), or left to the filter's default.
    ``mount`` (a rotation vector, rad) turns the twist the camera really makes from the one the
    filter is told, as a camera mount that far from the believed one does; ``estimator``, if
    given, receives the filter.

    The z-score is the largest ``|error| / std`` of ``p, q, d``: how consistent the filter's covariance is.
    """
    rng = np.random.default_rng(seed)
    cTo = ps.object_pose(*START_POSE)
    P_o = ps.blob(N_POINTS, size)
    est = PlaneEstimator(PlaneEstimate.from_array(ps.plane_of(cTo) * WRONG_BY), config=config)
    if estimator is not None:
        estimator.append(est)
    real = np.eye(3) if mount is None else expm(np.array([[0.0, -mount[2], mount[1]], [mount[2], 0.0, -mount[0]],
                                                          [-mount[1], mount[0], 0.0]]))

    def record(t: float, used: bool) -> tuple[float, float, float, bool, float]:
        truth, e = plane(cTo), est.estimate
        z = np.abs(e.as_array() - truth.as_array()) / np.sqrt(np.diag(est.covariance))
        return (t, e.angle_to_deg(truth), e.d / truth.d - 1.0, used, float(z.max()))

    x_prev = ps.image(cTo, P_o) + rng.normal(size=(N_POINTS, 2)) * pixel_noise
    out = [record(0.0, False)]
    for k in range(int(round(SEGMENTS[-1][1] / dt))):
        V, Wz = planned_twist((k + 0.5) * dt)
        W = fixating_twist(cTo, V, Wz, dt)
        cTo = ps.move_camera(cTo, real @ V, real @ W, dt)
        x = ps.image(cTo, P_o) + rng.normal(size=(N_POINTS, 2)) * pixel_noise
        A, _ = ps.affine_lstsq(x_prev, x)
        R = invariant_covariance(x_prev, np.sqrt(2.0) * pixel_noise, dt) + np.eye(4) * 1e-4 if measured_noise else None
        est.predict(V, W, dt)
        used = est.update(interval_invariants(A, dt), V, W, R=R, interval=dt)
        x_prev = x
        out.append(record((k + 1) * dt, used))
    return out


def test_the_default_invariant_noise_follows_the_frame_interval() -> None:
    """With the noise the default is given for at 10 Hz (the pixel noise whose invariants scatter by
    ``invariant_noise`` over 0.1 s on this outline), the filter left to its default stays consistent
    at 30 Hz as at 10: the same noise over a third of the time is three times the invariants' scatter."""
    x = ps.image(ps.object_pose(*START_POSE), ps.blob(N_POINTS, 0.1))
    unit = float(np.sqrt(np.mean(np.diag(invariant_covariance(x, np.sqrt(2.0), DT)))))
    pixel_noise = EstimatorConfig().invariant_noise / unit
    for dt in (DT, DT / 3):
        runs = [run_filter(seed, pixel_noise, dt=dt, measured_noise=False) for seed in range(3)]
        worst_z = max(f[4] for r in runs for f in r[len(r) // 4:])  # once the 40 % wrong guess is forgotten
        print(f"\n{1 / dt:.0f} Hz, {pixel_noise:.2f} px: worst |error|/std {worst_z:.2f}")
        assert worst_z < 3.5


@pytest.mark.parametrize(("pixel_noise", "max_deg", "max_depth"), [(0.2, 3.5, 0.06), (0.05, 1.5, 0.02)])
def test_filter_converges_from_a_40_percent_wrong_guess(pixel_noise: float, max_deg: float, max_depth: float) -> None:
    times = (0.0, 1.0, 2.0, 4.0, 6.0, 8.0)
    runs = [run_filter(seed, pixel_noise) for seed in range(4)]
    print(f"\nfilter on the planned path, {pixel_noise} px noise per frame, 10 cm outline at 0.5-0.7 m:", end=" ")
    print("orientation deg / depth %")
    for t in times:
        k = int(round(t / DT))
        print(f"t = {t:3.0f} s: " + "  ".join(f"{r[k][1]:5.2f} / {100 * r[k][2]:+6.2f}" for r in runs))
    used = np.mean([np.mean([f[3] for f in r[1:]]) for r in runs])
    final = np.array([[r[-1][1], abs(r[-1][2])] for r in runs])
    worst_z = max(f[4] for r in runs for f in r)
    print(
        f"updates used {100 * used:.0f} %, final median {np.median(final[:, 0]):.2f} deg"
        f" {100 * np.median(final[:, 1]):.2f} %, worst |error|/std {worst_z:.2f}"
    )
    start = runs[0][0]
    assert start[1] > 11.0 and abs(start[2]) > 0.39
    assert np.all(final[:, 0] < max_deg)
    assert np.all(final[:, 1] < max_depth)
    assert used > 0.75
    assert worst_z < 3.0


def _mount_errors(n: int, degrees: float = 5.0) -> list[np.ndarray]:
    """``n`` rotations of ``degrees`` about axes drawn from a fixed seed (rotation vectors, rad)."""
    axes = np.random.default_rng(100).normal(size=(n, 3))
    return [np.radians(degrees) * a / np.linalg.norm(a) for a in axes]


def test_the_filter_finds_the_mount_error_and_the_plane_despite_it() -> None:
    """The camera mount 5 degrees from the believed one (the twist the camera makes is the told one
    turned by it): the plane alone absorbs it into the plane, the default filter finds the mount
    and keeps the plane."""
    mounts = _mount_errors(6)
    alone, both, found = [], [], []
    for seed, mount in enumerate(mounts):
        alone.append(run_filter(seed, 0.05, mount=mount)[-1])
        estimators: list[PlaneEstimator] = []
        both.append(run_filter(seed, 0.05, config=EstimatorConfig(), mount=mount, estimator=estimators)[-1])
        found.append(np.degrees(np.linalg.norm(estimators[0].mount_error - mount)))
    depth_alone = np.abs([r[2] for r in alone])
    depth_both = np.abs([r[2] for r in both])
    print(f"\nmount 5 deg off, 0.05 px: depth error median / worst, plane alone {100 * np.median(depth_alone):.1f}"
          f" / {100 * depth_alone.max():.1f} %, with the mount {100 * np.median(depth_both):.1f} /"
          f" {100 * depth_both.max():.1f} %; orientation {np.median([r[1] for r in alone]):.2f} /"
          f" {np.median([r[1] for r in both]):.2f} deg; mount found to {np.median(found):.2f} deg (median)")
    assert np.median(depth_alone) > 0.05  # what there is to correct
    assert np.median(depth_both) < 0.5 * np.median(depth_alone) and depth_both.max() < 0.6 * depth_alone.max()
    assert np.median([r[1] for r in both]) < np.median([r[1] for r in alone])
    assert np.median(found) < 2.5


def test_estimating_a_mount_that_is_right_costs_little() -> None:
    """The mount exact, the default filter estimates it anyway: its three more unknowns leave the
    plane a little less sure than the plane alone (0.07 % of depth) after the same 8 s."""
    runs = [run_filter(seed, 0.05, config=EstimatorConfig())[-1] for seed in range(4)]
    print(f"\nmount exact, 0.05 px, mount estimated: orientation {max(r[1] for r in runs):.2f} deg,"
          f" depth {100 * max(abs(r[2]) for r in runs):.2f} % at worst")
    assert max(r[1] for r in runs) < 1.5
    assert max(abs(r[2]) for r in runs) < 0.025


def test_filter_without_noise_converges_to_the_truth() -> None:
    run = run_filter(0, pixel_noise=0.0, size=0.01)
    print(
        f"\nnoise-free, 1 cm outline: after 2 s {run[20][1]:.3f} deg {100 * run[20][2]:+.3f} %,"
        f" end {run[-1][1]:.3f} deg {100 * run[-1][2]:+.3f} %"
    )
    assert run[-1][1] < 0.2 and abs(run[-1][2]) < 0.003


def test_prediction_alone_follows_the_exact_motion() -> None:
    """No updates: the prediction integrates the exact plane dynamics, including non-fixating rotations."""
    rng = np.random.default_rng(13)
    cTo = ps.object_pose(20.0, -40.0, 0.6)
    est = PlaneEstimator(plane(cTo))
    for _ in range(30):
        V = rng.normal(size=3) * 0.05
        W = rng.normal(size=3) * 0.2
        cTo = ps.move_camera(cTo, V, W, DT)
        est.predict(V, W, DT)
    assert_allclose(est.estimate.as_array(), ps.plane_of(cTo), rtol=1e-8, atol=1e-9)


def test_one_exact_update_with_a_vague_prior_lands_on_the_truth() -> None:
    """The measurement is linear in (p/d, q/d, 1/d): with Vz and a lateral V, one update is enough
    for the plane alone (with the mount too, six unknowns, it is not)."""
    truth = PlaneEstimate.from_slant_tilt(40.0, 200.0, 0.45)
    V = np.array([0.03, -0.02, 0.04])
    W = np.r_[fixation_rates(V, truth.d), 0.1]
    est = PlaneEstimator(PlaneEstimate(0.0, 0.0, 0.9), initial_std=(3.0, 3.0, 2.0), config=PLANE_ONLY)
    assert est.update(invariants_from_twist(V, W, *truth.as_array()), V, W, R=np.eye(4) * 1e-14)
    assert_allclose(est.estimate.as_array(), truth.as_array(), rtol=1e-6, atol=1e-6)
    assert np.all(np.sqrt(np.diag(est.covariance)) < 1e-4)


def test_update_skips_uninformative_and_rejects_outlying_measurements() -> None:
    truth = PlaneEstimate.from_slant_tilt(30.0, 0.0, 0.5)
    est = PlaneEstimator(truth, initial_std=(0.1, 0.1, 0.05))
    before = est.estimate
    # pure rotation: the rule |V| / d < min_translation_rate
    assert not est.update([0.0, -0.4, 0.0, 0.0], np.zeros(3), np.array([0.0, 0.0, 0.2]))
    V = np.array([0.0, 0.0, 0.5 * 0.005])  # |V| / d = 0.005 1/s
    assert not est.update(invariants_from_twist(V, np.zeros(3), *truth.as_array()), V, np.zeros(3))
    # a tracker glitch: invariants 10 times what the motion explains
    V = np.array([0.04, 0.0, 0.02])
    W = np.r_[fixation_rates(V, truth.d), 0.0]
    assert not est.update(10 * invariants_from_twist(V, W, *truth.as_array()), V, W)
    assert est.estimate == before
    assert est.update(invariants_from_twist(V, W, *truth.as_array()), V, W)


def test_state_is_clamped_to_sane_depth_and_slant() -> None:
    cfg = EstimatorConfig(d_min=0.1, d_max=2.0, max_slant_deg=70.0, gate_probability=1.0 - 1e-15)
    V = np.array([0.05, 0.0, 0.05])
    W = np.r_[fixation_rates(V, 0.5), 0.0]
    est = PlaneEstimator(PlaneEstimate(0.0, 0.0, 0.5), initial_std=(5.0, 5.0, 5.0), config=cfg)
    est.update(invariants_from_twist(V, W, 0.0, 0.0, 0.01), V, W, R=np.eye(4) * 1e-8)  # "1 cm away"
    assert est.estimate.d == pytest.approx(0.1)
    est = PlaneEstimator(PlaneEstimate(0.0, 0.0, 0.5), initial_std=(50.0, 50.0, 0.01), config=cfg)
    est.update(invariants_from_twist(V, W, 20.0, 0.0, 0.5), V, W, R=np.eye(4) * 1e-8)  # "87 deg of slant"
    assert est.estimate.slant_deg == pytest.approx(70.0)
    assert 0.1 <= est.estimate.d <= 2.0


def test_closed_form_log_matches_scipy_logm() -> None:
    from scipy.linalg import logm

    from daemon.control.estimator import log_2x2

    rng = np.random.default_rng(7)
    cases = [np.eye(2), np.diag([1.02, 1.02]), np.array([[1.0, 0.3], [0.0, 1.0]])]  # identity, double, nilpotent
    for theta in (0.01, 0.5, 2.5):
        cases.append(np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]]) * 1.1)
    cases += [np.eye(2) + 0.05 * rng.normal(size=(2, 2)) for _ in range(50)]
    for A in cases:
        np.testing.assert_allclose(log_2x2(A), np.real(logm(A)), atol=1e-10)
    with pytest.raises(ValueError):
        log_2x2(np.diag([-1.0, -2.0]))
