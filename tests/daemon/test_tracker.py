"""The affine Kalman contour tracker on synthetic sequences with an exactly known moving boundary."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest
from numpy.testing import assert_allclose

from daemon.controller import ControllerConfig
from daemon.vision import AffineTracker, TrackerConfig, TrackResult, fit_affine
from daemon.vision.tracker import N_SHAPE, state_of
from drivers.edges import Edges, search_edges
from protocol.contour import Contour, fit_control_points
from tests.synthetic import DARK, LIGHT, apply_affine, arrow_polygon, blob_polygon, motion, render, segment_distance

FRAMES = 100
DT = 0.1  # 10 Hz, the paper's cycle
K = 64


@dataclass
class Frame:
    result: TrackResult
    truth: Contour  # the template carried by the true affine map: homologous to the tracked contour
    boundary: np.ndarray  # the true outline drawn in the image (M, 2)


def template_of(shape: np.ndarray, n_control: int) -> Contour:
    """The template: a spline fitted to the true outline of frame 0."""
    A0, t0 = motion(0, FRAMES)
    return fit_control_points(apply_affine(shape, A0, t0), n_control)


def truth_at(template: Contour, frame: int) -> Contour:
    """The template mapped by the true motion from frame 0 to ``frame``."""
    A0, t0 = motion(0, FRAMES)
    A, t = motion(frame, FRAMES)
    A_rel = A @ np.linalg.inv(A0)
    return Contour(apply_affine(template.control_points, A_rel, t - A_rel @ t0))


def run(
    shape: np.ndarray,
    n_control: int,
    config: TrackerConfig,
    frames: range,
    *,
    occluder: np.ndarray | None = None,
    occluded: range = range(0),
    blank: range = range(0),
    seed: int = 0,
) -> list[Frame]:
    """Track ``shape`` moving by :func:`motion`, starting on the template at frame 0.

    ``occluder`` (object coordinates) is painted in the background grey over the object during
    ``occluded`` frames; during ``blank`` frames the object is gone.
    """
    rng = np.random.default_rng(seed)
    template = template_of(shape, n_control)
    tracker = AffineTracker(template, config)
    out = []
    for k in frames:
        A, t = motion(k, FRAMES)
        boundary = apply_affine(shape, A, t)
        layers = [] if k in blank else [(boundary, DARK)]
        if occluder is not None and k in occluded:
            layers.append((apply_affine(occluder, A, t), LIGHT))
        image = render(layers, rng=rng)
        out.append(Frame(tracker.step(image, DT), truth_at(template, k), boundary))
    return out


def rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


def contour_error(frame: Frame) -> np.ndarray:
    """Distance (px) between tracked and true samples of the same parameter."""
    return np.linalg.norm(frame.result.contour.points(K) - frame.truth.points(K), axis=1)


@pytest.mark.parametrize(
    ("name", "shape", "n_control"), [("arrow polygon", arrow_polygon(), 20), ("smooth blob", blob_polygon(), 20)]
)
def test_tracks_affine_motion_with_sub_pixel_error(name: str, shape: np.ndarray, n_control: int) -> None:
    """100 frames at 10 Hz: translation up to 4 px/frame, rotation to 35 degrees, scales 0.85 to 1.15,
    shear +-0.15, blur 1 px, noise 3 grey levels.

    Measured (seed 0): contour rms 0.120 px (arrow) and 0.063 px (blob) over all frames, worst frame
    0.54 and 0.29 px (the first, before the velocity is known). Distance of the tracked curve to the
    drawn outline: 0.50 px (arrow: a 20-point spline rounds its corners, 0.52 px on the template
    itself) and 0.094 px (blob).
    """
    frames = run(shape, n_control, TrackerConfig(n_samples=K), range(1, FRAMES + 1))
    per_frame = np.array([rms(contour_error(f)) for f in frames])
    boundary = np.array([rms(segment_distance(f.result.contour.points(K), f.boundary)) for f in frames])
    print(
        f"{name}: contour rms {rms(per_frame):.3f} px, worst frame {per_frame.max():.3f} px, "
        f"distance to outline {rms(boundary):.3f} px"
    )
    assert rms(per_frame) < 0.5
    assert per_frame.max() < 1.0
    assert all(f.result.quality > 0.9 and not f.result.lost for f in frames)
    if name == "smooth blob":
        assert rms(boundary) < 0.5


def test_lost_after_the_object_disappears() -> None:
    config = TrackerConfig(n_samples=K, lost_frames=3, lost_quality=0.3)
    frames = run(blob_polygon(), 16, config, range(1, 31), blank=range(20, 31))
    before = frames[:19]
    gone = frames[19:]
    assert all(not f.result.lost and f.result.quality > 0.9 for f in before)
    assert all(f.result.quality < 0.1 for f in gone)
    assert [f.result.lost for f in gone[:4]] == [False, False, True, True]
    assert all(f.result.lost for f in gone[2:])


HALF = np.array([[0.0, -80.0], [80.0, -80.0], [80.0, 80.0], [0.0, 80.0]])
"""Occluder over the object's right half (object coordinates), painted in the background grey."""


def visible(frame: Frame, k: int) -> np.ndarray:
    """Mask of the true samples at least 5 px left of the occluder's cut, in object coordinates."""
    A, t = motion(k, FRAMES)
    return np.linalg.solve(A, (frame.truth.points(K) - t).T)[0] < -5.0


@pytest.mark.parametrize("gated", [True, False])
def test_occluded_half_is_gated_out_and_tracking_continues(gated: bool) -> None:
    """Frames 30 to 49 hide the blob's right half. Where the hidden outline was, the search finds the
    occluder's straight cut instead; the gate rejects those edges, the visible half carries the fit.

    Measured (seed 2), gated: quality 0.52, 18 edges rejected; the visible part stays within 0.43 px
    rms, the hidden half follows the prediction (worst frame 1.54 px rms, worst point 2.8 px); 0.066
    px rms after. Without the gate the contour collapses onto the cut (worst point 69 px).
    """
    config = TrackerConfig(n_samples=K, gate_sigmas=3.0 if gated else 1e6)
    frames = run(blob_polygon(), 20, config, range(1, 71), occluder=HALF, occluded=range(30, 50), seed=2)
    during = frames[29:49]
    after = frames[54:]
    worst_point = max(contour_error(f).max() for f in during)
    worst_frame = max(rms(contour_error(f)) for f in during)
    seen = max(rms(contour_error(f)[visible(f, k)]) for k, f in enumerate(during, start=30))
    err_after = rms(np.array([rms(contour_error(f)) for f in after]))
    print(
        f"occlusion, gated={gated}: visible part {seen:.3f} px rms, worst frame {worst_frame:.2f} px rms, "
        f"worst point {worst_point:.2f} px; {err_after:.3f} px rms after; "
        f"quality {min(f.result.quality for f in during):.2f}..{max(f.result.quality for f in during):.2f}, "
        f"rejected {sum(f.result.n_found - f.result.n_accepted for f in during)}"
    )
    if not gated:
        assert worst_point > 10.0
        return
    assert all(0.35 < f.result.quality < 0.65 and not f.result.lost for f in during)
    assert sum(f.result.n_found - f.result.n_accepted for f in during) > 0
    assert seen < 0.6
    assert worst_frame < 2.5
    assert err_after < 0.5


def normal_hits(points: np.ndarray, normals: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Signed distance along each normal line to the nearest crossing of ``polygon`` (NaN if none)."""
    P0 = polygon
    d = np.roll(polygon, -1, axis=0) - P0
    out = np.full(len(points), np.nan)
    for k, (r, n) in enumerate(zip(points, normals)):
        # r + s n = P0 + u d  ->  [n, -d] (s, u)^T = P0 - r
        det = n[0] * -d[:, 1] - n[1] * -d[:, 0]
        ok = np.abs(det) > 1e-12
        rhs = P0 - r
        s = (rhs[:, 0] * -d[:, 1] - rhs[:, 1] * -d[:, 0]) / np.where(ok, det, 1.0)
        u = (n[0] * rhs[:, 1] - n[1] * rhs[:, 0]) / np.where(ok, det, 1.0)
        hit = ok & (u >= 0) & (u <= 1)
        if hit.any():
            out[k] = s[hit][np.argmin(np.abs(s[hit]))]
    return out


def test_update_from_board_edges_without_an_image() -> None:
    """Edge offsets computed geometrically (normal lines crossing the true curve), as a board would
    send them: updates at dt = 0 carry the contour onto a target 3 px and 4 degrees away."""
    template = fit_control_points(blob_polygon() + 128.0, 16)
    a = np.radians(4.0)
    A = 1.03 * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    target = template.transformed(A, (2.0, -2.2))
    outline = target.points(4000)
    tracker = AffineTracker(template, TrackerConfig(n_samples=K, reset_sigma=5.0))
    errors = []
    for _ in range(8):
        tracker.predict(0.0)
        s = tracker.samples()
        offsets = normal_hits(s.points, s.normals, outline)
        found = np.isfinite(offsets)
        result = tracker.update(Edges(offsets, np.where(found, 50.0, 0.0), found.astype(float), found))
        assert result.n_accepted == K
        errors.append(np.abs(tracker.contour.control_points - target.control_points).max())
    # From 4 px off, one update lands within 0.3 px (measured 0.28); later ones average the first,
    # linearised, measurement out as a Kalman filter does (0.036 px after 8).
    assert errors[0] < 0.35
    assert errors[-1] < 0.05
    A_est, t_est = tracker.affine
    assert_allclose(A_est, A, atol=1e-3)
    assert_allclose(t_est, (2.0, -2.2), atol=0.05)


def test_information_update_equals_textbook_kalman() -> None:
    """The 6x6 information-form update against the K x K innovation form
    ``K = P H^T (H P H^T + R)^-1`` with ``H`` (K x 12) the rows padded with zeros for the velocity."""
    template = fit_control_points(blob_polygon() + 128.0, 12)
    config = TrackerConfig(n_samples=32, gate_sigmas=1e6, measurement_sigma=0.8)
    tracker = AffineTracker(template, config)
    tracker.reset(template.transformed([[1.02, 0.05], [-0.03, 0.97]], (1.5, -0.5)))
    tracker.predict(0.1)
    x0, P0 = tracker.state, tracker.covariance
    rng = np.random.default_rng(4)
    s = tracker.samples()
    offsets = rng.normal(0, 1.5, 32)
    confidence = rng.uniform(0.2, 1.0, 32)
    found = np.ones(32, dtype=bool)
    found[[3, 17]] = False
    offsets[~found] = np.nan
    confidence[~found] = 0.0
    tracker.update(Edges(offsets, 40 * confidence, confidence, found))
    # Textbook form, built from finite differences of the sample points with respect to the state.
    h = 1e-6
    rows = np.zeros((32, 12))
    for i in range(6):
        dX = np.zeros(6)
        dX[i] = h
        plus = tracker.space.contour(x0[:6] + dX).points(32)
        minus = tracker.space.contour(x0[:6] - dX).points(32)
        rows[:, i] = np.sum((plus - minus) / (2 * h) * s.normals, axis=1)
    H = rows[found]
    R = np.diag(config.measurement_sigma**2 / confidence[found])
    gain = P0 @ H.T @ np.linalg.inv(H @ P0 @ H.T + R)
    assert_allclose(tracker.state, x0 + gain @ offsets[found], rtol=1e-7, atol=1e-9)
    assert_allclose(tracker.covariance, (np.eye(12) - gain @ H) @ P0, rtol=1e-6, atol=1e-12)


def test_gate_rejects_an_outlier() -> None:
    template = fit_control_points(blob_polygon() + 128.0, 16)
    tracker = AffineTracker(template, TrackerConfig(n_samples=K, reset_sigma=0.5))
    offsets = np.full(K, 0.2)
    offsets[10] = 9.0  # 9 px against a prediction good to about 1 px
    found = np.ones(K, dtype=bool)
    result = tracker.update(Edges(offsets, np.full(K, 40.0), np.ones(K), found))
    assert result.n_found == K
    assert result.n_accepted == K - 1
    assert result.innovation_rms == pytest.approx(0.2)


def test_reset_places_an_affine_image_and_refuses_other_shapes() -> None:
    template = fit_control_points(arrow_polygon() + 128.0, 16)
    tracker = AffineTracker(template)
    A = np.array([[0.9, 0.2], [-0.15, 1.1]])
    placed = template.transformed(A, (10.0, -4.0))
    tracker.reset(placed)
    assert_allclose(tracker.contour.control_points, placed.control_points, atol=1e-9)
    A_est, t_est = tracker.affine
    assert_allclose(A_est, A, atol=1e-12)
    assert_allclose(t_est, (10.0, -4.0), atol=1e-9)
    assert_allclose(tracker.state[6:], 0.0)
    assert_allclose(fit_affine(template.control_points, tracker.contour.control_points).A, A, atol=1e-12)
    with pytest.raises(ValueError):
        tracker.reset(fit_control_points(blob_polygon() + 128.0, 16))
    with pytest.raises(ValueError):
        tracker.reset(fit_control_points(arrow_polygon() + 128.0, 12))


def test_inertia_scales_process_noise() -> None:
    """Doubling the inertia quarters the covariance the prediction adds."""
    template = fit_control_points(blob_polygon() + 128.0, 16)
    added = []
    for inertia in (1.0, 2.0):
        tracker = AffineTracker(template, TrackerConfig(inertia=inertia, damping=0.0))
        before = tracker.covariance
        tracker.predict(0.1)
        F = np.block([[np.eye(6), 0.1 * np.eye(6)], [np.zeros((6, 6)), np.eye(6)]])
        added.append(tracker.covariance - F @ before @ F.T)
    assert_allclose(added[1], added[0] / 4.0, rtol=1e-9, atol=1e-15)
    assert np.all(np.diag(added[0]) > 0)


def test_projective_tracker_follows_perspective_that_the_affine_one_cannot() -> None:
    """A contour whose perspective grows over 40 frames, as a close, slanting planar object's does.

    Ground truth: the arrow's outline warped by a 3x3 homography with OpenCV and drawn; the error is
    the distance of the tracked samples to that drawn outline. Measured (seed 1): projective 0.55 px,
    affine 1.57 px rms over the last 10 frames (the arrow's 20-point spline alone is 0.52 px off).
    """
    import cv2

    shape = arrow_polygon() + 128.0
    template = fit_control_points(shape, 20)
    c0 = template.centroid()
    rho = float(np.sqrt(np.mean(np.sum((template.points(K) - c0) ** 2, axis=1))))
    rng = np.random.default_rng(1)

    def warped(k: int) -> np.ndarray:
        s = k / 40.0
        h = np.array([0.12, -0.08]) * s / rho
        H = np.array([[1.0, 0.0, 3.0 * s], [0.0, 1.0, -2.0 * s], [0.0, 0.0, 1.0]]) @ np.array(
            [[1.0, 0.0, c0[0]], [0.0, 1.0, c0[1]], [0.0, 0.0, 1.0]]
        ) @ np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [h[0], h[1], 1.0]]) @ np.array(
            [[1.0, 0.0, -c0[0]], [0.0, 1.0, -c0[1]], [0.0, 0.0, 1.0]]
        )
        return cv2.perspectiveTransform(shape[None].astype(np.float64), H)[0]

    frames = [(k, render([(warped(k), DARK)], rng=rng)) for k in range(1, 41)]
    errors = {}
    for projective in (True, False):
        tracker = AffineTracker(template, TrackerConfig(n_samples=K, projective=projective))
        distances = []
        for k, image in frames:
            result = tracker.step(image, DT)
            distances.append(rms(segment_distance(result.contour.points(K), warped(k))))
        errors[projective] = rms(np.array(distances[-10:]))
    print(f"projective {errors[True]:.3f} px, affine {errors[False]:.3f} px")
    assert errors[True] < 0.7
    assert errors[True] < 0.6 * errors[False]


def test_projective_reset_places_a_projective_image() -> None:
    """A projective tracker resets onto a contour with perspective: all eight terms recovered from the
    control points alone (the state drawn here, 0.15 and -0.1 of perspective, far beyond an affine fit)."""
    template = fit_control_points(arrow_polygon() + 128.0, 16)
    tracker = AffineTracker(template, TrackerConfig(projective=True))
    X = np.array([10.0, -4.0, -0.1, 0.2, -0.15, 0.1, 0.15, -0.1])
    placed = tracker.space.contour(X)
    assert fit_affine(template.control_points, placed.control_points).rms > 2.0
    tracker.reset(placed)
    assert_allclose(tracker.state[:8], X, atol=1e-9)
    assert_allclose(tracker.contour.control_points, placed.control_points, atol=1e-9)
    with pytest.raises(ValueError):
        tracker.reset(fit_control_points(blob_polygon() + 128.0, 16))



@pytest.mark.parametrize(("told", "inflate_at"), [(True, 2.0), (False, 0.0), (False, 2.0)])
def test_a_fast_motion_told_to_the_prediction_is_followed_at_the_accuracy_of_slow_motion(told: bool,
                                                                                         inflate_at: float) -> None:
    """10 px and 5 degrees a frame (the daemon's tracker: 80 samples, inertia 5, here affine). Told
    the motion (``known``: the state change a commanded camera motion makes), the tracker holds it
    as it holds a still contour; left to its constant-velocity model, its velocity lags and the gate
    rejects the true edges: without the covariance's inflation (``inflate_at`` 0) the contour is
    lost; with it, it is caught within a few frames and then followed within half a pixel. Ground
    truth: the arrow's outline moved by the known map, drawn with area sampling; the error is that
    of the tracked control points from the template's under the same map."""
    config = replace(ControllerConfig().tracker, projective=False, inflate_at=inflate_at)
    shape = arrow_polygon() + 128.0
    template = fit_control_points(shape, 20)
    c0 = template.centroid()
    step = 2.0 * np.arcsin(10.0 / (2.0 * 40.0))  # a circle of 40 px walked in chords of 10 px

    def pose(k: int) -> tuple[np.ndarray, np.ndarray]:
        a = np.radians(5.0) * k
        return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]), \
            40.0 * np.array([np.cos(k * step) - 1.0, np.sin(k * step)])

    tracker = AffineTracker(template, config)
    rng = np.random.default_rng(3)
    errors, lost_at = [], None
    for k in range(1, 41):
        A, t = pose(k)
        image = render([(apply_affine(shape - c0, A, c0 + t), DARK)], rng=rng)
        tracker.predict(0.1, state_of(A, t) - state_of(*pose(k - 1)) if told else None)
        s = tracker.samples()
        if tracker.update(search_edges(image, s.points, s.normals, config.edge)).lost:
            lost_at = k
            break
        truth = tracker.space.control_points(state_of(A, t))
        errors.append(float(np.sqrt(np.mean(np.sum((tracker.contour.control_points - truth) ** 2, axis=1)))))
    if told:
        assert lost_at is None
        assert max(errors) < 0.3, errors
    elif inflate_at == 0.0:
        assert lost_at is not None
    else:
        assert lost_at is None
        assert max(errors[-10:]) < 0.5, errors


def test_a_prediction_never_folds_a_projective_contour_over_its_horizon() -> None:
    """The perspective terms' velocity (here far beyond any view's, as an inflated covariance can
    let an update give it) carried over a long step would fold the contour; the prediction keeps
    it at most a factor of 2 across, as an update does, so the next cycle's samples exist."""
    tracker = AffineTracker(fit_control_points(arrow_polygon() + 128.0, 16), TrackerConfig(projective=True))
    tracker._x[tracker._n + N_SHAPE:] = [40.0, -25.0]  # the perspective terms' velocity, per second
    tracker.predict(1.0)
    h = tracker.perspective
    assert h is not None
    reach = float(np.max(np.abs(tracker.space.offsets @ h))) / tracker.space.rms_radius
    assert reach <= 0.5 + 1e-12
    assert np.all(np.isfinite(tracker.samples().points))
