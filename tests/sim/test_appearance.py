"""Teaching and initialization on printed objects, against the world's ground truth.

Each view is rendered by the simulated world (the cover's photograph through its plane's exact
homography) and the true outline is the target's polygon projected with the world's own camera pose,
separately from anything the daemon computes.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
import pytest

from daemon.activities import template_from_image
from daemon.settings import controller_config
from daemon.vision.appearance import (FIND_SCALES, PATCH_INSIDE_PX, Appearance, Located, anchored, outline_blur,
                                     placed_by_print, print_inset)
from daemon.vision.profiles import ProfileCorrespondence
from drivers.edges import EdgeSearch, search_edges
from daemon.vision.silhouette import find_silhouette, fit_template, register_template, teach_fit
from daemon.vision.tracker import ProjectiveShapeSpace
from protocol.config import load
from protocol.contour import Contour, Samples, fit_control_points
from protocol.frames import inv_transform, project
from protocol.views import ViewSpec
from sim.scene import SCENES, SceneConfig, distort_point
from sim.world import World, WorldConfig

TEACH = ViewSpec.parse("d=0.77,slant=14.2,tilt=88.8,roll=0")
START = ViewSpec.parse("d=0.62,slant=16.8,tilt=65.1,roll=10.7")
TURNED = ViewSpec.parse("d=0.6,slant=15,tilt=200,roll=170")  # the book seen turned by about half a turn


@dataclass
class View:
    image: np.ndarray  # what the camera sees (uint8)
    taught: np.ndarray  # 16 frames averaged, as teaching does
    outline: np.ndarray  # the true outline (M, 2) px: the polygon projected with the true pose


def rendered(target: str, scene: SceneConfig, specs: list[ViewSpec], n_frames: int = 16, seed: int = 3,
             **camera: float) -> list[tuple[list[np.ndarray], np.ndarray]]:
    """For each of the views ``specs`` of ``target`` in ``scene``, ``n_frames`` frames (each with the
    world's own noise) and the true outline; ``camera``: the world's blur and noise."""
    out = []
    with World(WorldConfig(seed=seed, target=target, scene=scene, **camera)) as world:
        world.place_object_for([s.oTc() for s in specs])
        for q in world.placement_joints:
            world.reset_joints(q)
            cTo = inv_transform(world.camera_pose()) @ world.object_pose()
            outline = project(world.target_outline() @ cTo[:3, :3].T + cTo[:3, 3], world.intrinsics)
            out.append(([world.render().astype(float) for _ in range(n_frames)], outline))
    return out


def views(target: str, scene: SceneConfig, specs: list[ViewSpec], seed: int = 3, **camera: float) -> list[View]:
    """The views ``specs`` of ``target`` in ``scene``: one frame, 16 averaged, and the true outline."""
    return [View(np.rint(frames[0]).astype(np.uint8), np.mean(frames, axis=0), outline)
            for frames, outline in rendered(target, scene, specs, seed=seed, **camera)]


def true_contour(outline: np.ndarray, n: int = 20) -> Contour:
    dense = np.vstack([np.linspace(a, b, 24, endpoint=False) for a, b in zip(outline, np.roll(outline, -1, axis=0))])
    return fit_control_points(dense, n)


def iou(outline: np.ndarray, truth: np.ndarray, shape: tuple[int, int]) -> float:
    a, b = np.zeros(shape, np.uint8), np.zeros(shape, np.uint8)
    cv2.fillPoly(a, [np.round(outline * 16).astype(np.int32)], 1, shift=4)
    cv2.fillPoly(b, [np.round(truth * 16).astype(np.int32)], 1, shift=4)
    return float((a & b).sum() / (a | b).sum())


def distance_to_outline(points: np.ndarray, outline: np.ndarray) -> np.ndarray:
    """Each point's distance (px) to the closed polygon ``outline``."""
    a, b = outline, np.roll(outline, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("pkd,kd->pk", points[:, None, :] - a[None], ab) / np.sum(ab**2, axis=1), 0.0, 1.0)
    nearest = a[None] + t[..., None] * ab[None]
    return np.min(np.linalg.norm(points[:, None, :] - nearest, axis=2), axis=1)


@pytest.fixture(scope="module")
def printed_ell() -> list[View]:
    return views("ell", SceneConfig(cover_texture="astronaut"), [TEACH, START])


@pytest.fixture(scope="module")
def tracker():
    return controller_config(load(None)).tracker


def test_a_printed_cover_on_a_plain_table_is_taught_whole(printed_ell: list[View], tracker) -> None:
    """Otsu splits the photograph's darks from its lights; the table's own greys tell the whole
    cover. Measured 2026-12-17: the taught outline 0.2 px from the true one in the median, 1.3 px
    at the 90th percentile and 3.2 px at worst, on the stem's left side, where the photograph is
    as light as the table and a stripe of the print draws the fit in."""
    teach = printed_ell[0]
    shape = teach.image.shape
    assert iou(find_silhouette(teach.taught), teach.outline, shape) < 0.8  # the print fools a global threshold
    taught = template_from_image(teach.taught, 20, tracker)
    off = distance_to_outline(taught.contour.points(400), teach.outline)
    assert iou(taught.contour.points(400), teach.outline, shape) > 0.95
    assert np.median(off) < 0.3 and np.percentile(off, 90) < 1.5, np.percentile(off, [50, 90, 100])
    assert taught.appearance is not None and len(taught.appearance.points) >= 12


def test_a_print_the_tracker_aligns_is_taught_on_its_outline_not_on_its_own_edges(printed_ell: list[View],
                                                                                    tracker) -> None:
    """Started from the true outline with 40 control points (few enough corners rounded that the
    print's pull shows): the tracker's fixed point, which keeps edges within 3 px, is drawn onto
    the print's own edges near the outline; for a print the tracker aligns (``by_print``), the
    second fit at 1.5 px puts the template as near its true outline as a uniform cover's (0.12 px).
    Measured 2026-12-18: 0.25 px and 0.13 px in the mean, 0.61 and 0.30 at the 90th percentile."""
    teach = printed_ell[0]
    space = ProjectiveShapeSpace(true_contour(teach.outline, 40), tracker.n_samples)
    X, _ = fit_template(space, np.zeros(space.dim), teach.taught, edge=tracker.edge)
    fixed_point = distance_to_outline(space.contour(X).points(400), teach.outline)
    gradient, _ = teach_fit(space, teach.taught, tracker.edge, by_print=False)
    aligned, appearance = teach_fit(space, teach.taught, tracker.edge)
    on_outline = distance_to_outline(aligned.points(400), teach.outline)
    assert appearance is not None
    assert np.allclose(gradient.control_points, space.contour(X).control_points)
    assert fixed_point.mean() > 0.2 and on_outline.mean() < 0.15, (fixed_point.mean(), on_outline.mean())
    assert np.percentile(on_outline, 90) < 0.6 * np.percentile(fixed_point, 90)


def test_a_printed_cover_is_taught_through_a_camera_that_vignettes_and_blurs(tracker) -> None:
    """The `camera` preset's faults on a plain table (20 % vignetting, blur 1 px, noise 4, k1 =
    -0.12): the table darkens by 40 grey levels towards the corners, as much as the print's light
    parts differ from it, and a dark print's blur leaves a halo 3 px out. With the shading fitted
    out of the background band and the background looked for 3 to 5 px out, the cover is taught
    whole; with one fixed range of greys 3 px out it was refused ("the outline found crosses
    itself")."""
    scene = SceneConfig(cover_texture="astronaut", vignetting=0.2, distortion=(-0.12, 0.0))
    teach, = views("ell", scene, [TEACH], blur_sigma=1.0, noise_sigma=4.0)
    taught = template_from_image(teach.taught, 20, tracker)
    off = distance_to_outline(taught.contour.points(400), teach.outline)
    assert iou(taught.contour.points(400), teach.outline, teach.image.shape) > 0.93
    assert np.median(off) < 0.5, np.percentile(off, [50, 90, 100])


def test_the_print_finds_the_object_in_a_new_view_among_distractors(tracker) -> None:
    """Learnt at the teach view from the true outline, located in the start view with 8 distractors
    about: the template's control points land where the true homography between the two views'
    outlines takes them (measured 2026-12-17: 0.2 to 1.4 px, 0.6 in the median)."""
    teach, start = views("ell", SceneConfig(cover_texture="astronaut", clutter=8, seed=5), [TEACH, START])
    template = true_contour(teach.outline)
    appearance = Appearance.learn(teach.taught, template)
    assert appearance is not None
    located = appearance.locate(start.image)
    assert located is not None and located.inliers >= 10
    H_true, _ = cv2.findHomography(teach.outline, start.outline)
    truth = cv2.perspectiveTransform(template.control_points[None], H_true)[0]
    placed = register_template(template, start.image.astype(float), appearance=appearance, projective=True)
    off = np.linalg.norm(placed.control_points - truth, axis=1)
    assert np.median(off) < 1.0 and np.max(off) < 2.0, off


def test_the_aligned_print_puts_the_outline_within_a_fifth_of_a_pixel_on_gravel() -> None:
    """Taught on a plain table, found on gravel: the keypoints' homography (MAGSAC++) puts the true
    polygon's corners a pixel or so off; aligning the print itself (daemon.vision.alignment) brings
    them within a fifth of a pixel of where the rendered view has them. The truth is the polygon
    projected with the world's camera pose, computed apart from the images. Measured 2026-12-17:
    corners 0.90 px off at worst by the keypoints, 0.18 px aligned (from 2 px off, the same)."""
    teach, = views("ell", SceneConfig(cover_texture="astronaut"), [TEACH])
    start, = views("ell", SceneConfig(cover_texture="astronaut", table_texture="gravel"), [START])
    appearance = Appearance.learn(teach.taught, true_contour(teach.outline))
    assert appearance is not None and appearance.patch is not None
    located = appearance.locate(start.image)
    assert located is not None and located.correlation is not None and located.correlation >= 0.9

    def corners_off(H: np.ndarray) -> float:
        return float(np.max(np.linalg.norm(cv2.perspectiveTransform(teach.outline[None], H)[0] - start.outline, axis=1)))

    assert corners_off(located.H) < 0.2, corners_off(located.H)
    # started from a homography 2 px off each way, the alignment comes back to the same place
    nudged = np.array([[1.0, 0.0, 2.0], [0.0, 1.0, -2.0], [0.0, 0.0, 1.0]]) @ located.H
    again = appearance.align(nudged, start.image)
    assert again is not None and corners_off(again.H) < 0.2, corners_off(again.H)
    # and a print that is not there does not align: the same view with the cover blanked out
    blank = start.image.copy()
    cv2.fillPoly(blank, [np.round(start.outline).astype(np.int32)], 128)
    assert appearance.align(located.H, blank) is None


def test_the_print_is_found_across_a_large_change_of_view(monkeypatch) -> None:
    """Taught at slant 42 and seen at slant 45 from 83 degrees of tilt away, on gravel (the sweep's
    pair 3): SIFT on the teach image alone finds too few matches; with the tilted views simulated
    when learning (ASIFT) the print is found, and aligned, its corners are within a fifth of a pixel
    of the truth (0.07 px measured 2026-12-17, 1.5 px by the keypoints alone)."""
    goal, start_view = ViewSpec.parse("d=0.56,slant=42.3,tilt=76,roll=0"), ViewSpec.parse("d=0.57,slant=45,tilt=159.4,roll=-34.4")
    teach, = views("ell", SceneConfig(cover_texture="astronaut"), [goal])
    start, = views("ell", SceneConfig(cover_texture="astronaut", table_texture="gravel"), [start_view])
    template = true_contour(teach.outline)
    appearance = Appearance.learn(teach.taught, template)
    assert appearance is not None
    located = appearance.locate(start.image)
    assert located is not None and located.correlation is not None
    off = np.linalg.norm(cv2.perspectiveTransform(teach.outline[None], located.H)[0] - start.outline, axis=1)
    assert np.max(off) < 0.2, off
    monkeypatch.setattr("daemon.vision.appearance.SIMULATED_TILTS", ())
    alone = Appearance.learn(teach.taught, template)
    assert alone is not None and len(alone.points) < len(appearance.points) / 3
    assert alone.locate(start.image) is None


def test_a_print_seen_a_metre_away_is_found_in_the_view_enlarged() -> None:
    """Taught 0.82 m away at slant 49, seen 1.1 m away at slant 18 on gravel (the printed sweep's
    pair 28, its start taken further back): the print spans some 35 px, and the view as it is gives
    too few keypoints to find it; enlarged twice (FIND_SCALES, as init looks) it is found and
    aligned, its corners within a fifth of a pixel of where the rendered view has them (the polygon
    projected with the world's pose). Measured 2026-12-17: 41 inliers, 0.13 px; as it is, it is
    found from 0.97 m with 16 inliers, 45 enlarged."""
    goal, start_view = ViewSpec.parse("d=0.82,slant=48.7,tilt=226.1,roll=0"), ViewSpec.parse("d=1.1,slant=17.8,tilt=174.9,roll=-37.1")
    teach, = views("ell", SceneConfig(cover_texture="astronaut"), [goal])
    start, = views("ell", SceneConfig(cover_texture="astronaut", table_texture="gravel"), [start_view])
    appearance = Appearance.learn(teach.taught, true_contour(teach.outline))
    assert appearance is not None
    assert appearance.locate(start.image) is None
    located = appearance.locate(start.image, scales=FIND_SCALES)
    assert located is not None and located.correlation is not None and located.correlation >= 0.9
    off = np.linalg.norm(cv2.perspectiveTransform(teach.outline[None], located.H)[0] - start.outline, axis=1)
    assert np.max(off) < 0.2, off


def test_the_print_aligned_at_a_far_goal_places_the_outline_on_the_truth_and_jitters_little(monkeypatch) -> None:
    """The sweep's pair 22 goal (0.98 m away at a slant of 44 degrees, the L's arms 14 to 22 px
    across), the camera still, the world's sensor noise on each of 24 frames: the print aligned
    from where it was taught puts the L's corners within 0.02 px of the projected polygon on
    average, and they jitter by under 0.03 px (RMS over the frames; 0.028 measured 2026-12-17).
    With the print's pixels taken 3 px inside the outline instead of PATCH_INSIDE_PX's 2, a fifth
    of them fewer, they jitter more (0.034)."""
    goal = ViewSpec.parse("d=0.98,slant=43.6,tilt=20.6,roll=0")
    (frames, outline), = rendered("ell", SceneConfig(cover_texture="astronaut"), [goal], n_frames=40)
    taught = np.mean(frames[:16], axis=0)  # as teaching averages; the other 24 are the views

    def corners(margin: int) -> np.ndarray:
        monkeypatch.setattr("daemon.vision.appearance.PATCH_INSIDE_PX", margin)
        appearance = Appearance.learn(taught, true_contour(outline))
        assert appearance is not None
        placed = []
        for frame in frames[16:]:
            located = appearance.align(np.eye(3), np.rint(frame).astype(np.uint8))
            assert located is not None
            placed.append(cv2.perspectiveTransform(outline[None], located.H)[0])
        return np.array(placed)

    def jitter(P: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.sum((P - P.mean(axis=0)) ** 2, axis=2))))

    now = corners(PATCH_INSIDE_PX)
    assert np.max(np.linalg.norm(now.mean(axis=0) - outline, axis=1)) < 0.02
    assert jitter(now) < 0.03
    assert jitter(corners(3)) > jitter(now)


@pytest.mark.parametrize("blur, low, high", [(0.0, 0.35, 0.7), (1.0, 0.9, 1.25), (2.0, 1.6, 2.2)])
def test_the_outlines_blur_is_measured_from_the_teach_image(blur: float, low: float, high: float) -> None:
    """Against the blur the simulated camera applies (its Gaussian's sigma, besides the pixels' own
    area, about 0.5 px: a box of 1 px has a sigma of 0.29, and the renderer's supersampling adds
    to it), on the printed L and on the uniform one."""
    for cover in ("astronaut", None):
        (frames, outline), = rendered("ell", SceneConfig(cover_texture=cover), [TEACH], n_frames=4,
                                      blur_sigma=blur, noise_sigma=4.0)
        measured = outline_blur(np.mean(frames, axis=0), true_contour(outline, 40))
        assert measured is not None and low < measured < high, (cover, measured)


def test_a_blurred_print_is_aligned_from_further_inside_so_the_table_does_not_draw_it(monkeypatch) -> None:
    """The `camera` preset's lens (blur 1 px, noise 4, barrel distortion, vignetting) at the sweep's
    pair 22 goal (0.98 m away): taught on a plain sheet, seen from the same pose on gravel. From
    2 px inside the outline the blurred stones draw the print's homography off the identity (the
    outline placed 0.058 px off on average, 0.10 at worst, measured 2026-12-18); from the 3 px the
    measured blur asks for, 0.010 px."""
    goal = ViewSpec.parse("d=0.98,slant=43.6,tilt=20.6,roll=0")
    lens = dict(cover_texture="astronaut", distortion=(-0.12, 0.0), vignetting=0.2)
    (plain, outline), = rendered("ell", SceneConfig(**lens), [goal], n_frames=16, blur_sigma=1.0, noise_sigma=4.0)
    (gravel, _), = rendered("ell", SceneConfig(table_texture="gravel", **lens), [goal], n_frames=12,
                            blur_sigma=1.0, noise_sigma=4.0)
    taught = np.mean(plain, axis=0)
    assert print_inset(outline_blur(taught, true_contour(outline, 40))) == 3

    def bias(appearance: Appearance) -> float:
        placed = [cv2.perspectiveTransform(outline[None], appearance.align(np.eye(3), np.rint(f).astype(np.uint8)).H)[0]
                  for f in gravel]
        return float(np.mean(np.linalg.norm(np.mean(placed, axis=0) - outline, axis=1)))

    appearance = Appearance.learn(taught, true_contour(outline))
    monkeypatch.setattr("daemon.vision.appearance.BLUR_REACH", 0.0)  # PATCH_INSIDE_PX's 2 px whatever the blur
    two_px = Appearance.learn(taught, true_contour(outline))
    assert appearance is not None and two_px is not None
    assert bias(appearance) < 0.025 < 0.04 < bias(two_px)


def test_a_printed_object_not_found_by_its_print_is_not_taken_from_a_silhouette_on_gravel() -> None:
    """Its print blanked out, the object on gravel is no longer found by it, and the silhouettes a
    table of stones gives are refused with the reason, where one used to be calibrated and servoed
    into a runaway (the sweep's pair 0 held at a singularity 700 mm from the goal)."""
    teach, = views("ell", SceneConfig(cover_texture="astronaut"), [TEACH])
    start, = views("ell", SceneConfig(cover_texture="astronaut", table_texture="gravel"), [START])
    template = true_contour(teach.outline)
    appearance = Appearance.learn(teach.taught, template)
    blank = start.image.copy()
    cv2.fillPoly(blank, [np.round(start.outline).astype(np.int32)], 128)
    with pytest.raises(ValueError, match="print is not found in the view, and"):
        register_template(template, blank.astype(float), appearance=appearance, projective=True)


def test_a_uniform_cover_has_no_appearance_and_the_silhouette_is_used() -> None:
    teach, = views("ell", SceneConfig(), [TEACH])
    assert Appearance.learn(teach.taught, true_contour(teach.outline)) is None


def test_the_print_tells_a_symmetric_outlines_half_turns_apart() -> None:
    """The book's outline looks the same turned by half a turn: its silhouette alone numbers the
    control points by the smallest rotation, half a turn off here; its print numbers them right."""
    teach, turned = views("book", SceneConfig(cover_texture="astronaut"), [TEACH, TURNED])
    template = true_contour(teach.outline)
    appearance = Appearance.learn(teach.taught, template)
    assert appearance is not None
    located = appearance.locate(turned.image)
    assert located is not None
    # where each taught control point truly went: the true homography between the two outlines
    H_true, _ = cv2.findHomography(teach.outline, turned.outline)
    truth = cv2.perspectiveTransform(template.control_points[None], H_true)[0]
    by_print = register_template(template, turned.image.astype(float), appearance=appearance, projective=True)
    by_outline = register_template(template, turned.image.astype(float), projective=True)
    assert np.max(np.linalg.norm(by_print.control_points - truth, axis=1)) < 2.0
    assert np.max(np.linalg.norm(by_outline.control_points - truth, axis=1)) > 20.0  # 43 px: the far side


def test_appearance_round_trips_and_damage_is_reported(printed_ell: list[View]) -> None:
    teach = printed_ell[0]
    appearance = Appearance.learn(teach.taught, true_contour(teach.outline))
    assert appearance is not None
    again = Appearance.from_json(appearance.to_json())
    np.testing.assert_array_equal(again.points, appearance.points)
    np.testing.assert_array_equal(again.descriptors, np.rint(appearance.descriptors))
    record = appearance.to_json()
    with pytest.raises(ValueError, match="do not agree"):
        Appearance.from_json({**record, "points": record["points"][:-1]})
    with pytest.raises(ValueError, match="unreadable"):
        Appearance.from_json({"points": record["points"], "descriptors": "not base64!"})


def test_a_textured_table_or_a_box_the_outline_does_not_fill_is_refused(tracker) -> None:
    """On gravel at its own contrast no segmentation finds the whole cover: teaching refuses and
    says why, rather than teach a blob of the print."""
    teach, = views("ell", SceneConfig(cover_texture="astronaut", table_texture="gravel"), [TEACH])
    with pytest.raises(ValueError, match="edge|border|crosses|box|silhouette"):
        template_from_image(teach.taught, 20, tracker)
    plain, = views("ell", SceneConfig(), [TEACH])
    (x0, y0), (x1, y1) = plain.outline.min(axis=0), plain.outline.max(axis=0)
    taught = template_from_image(plain.taught, 20, tracker, box=(x0 - 3, y0 - 3, x1 + 3, y1 + 3))
    assert np.median(distance_to_outline(taught.contour.points(400), plain.outline)) < 0.3
    w = x1 - x0
    with pytest.raises(ValueError, match="does not fill the box"):
        template_from_image(plain.taught, 20, tracker, box=(x0 - w, y0 - 3, x1 + w, y1 + 3))


@pytest.mark.parametrize("table", [None, "gravel"])
def test_profiles_find_the_outline_where_the_nearest_gradient_is_the_print_or_the_table(table: str | None) -> None:
    """Profiles learnt on the true outline in one view; from samples 3 px off along the normals,
    inwards and outwards (the tracker's prediction after a jolt), each sample's edge is looked for
    both ways and compared with the true outline. Measured 2026-12-17, samples found within 0.5 px
    of it, inwards and outwards: by profile 85 and 85 % on a plain table, 62 and 62 % on gravel;
    by the nearest gradient 61 and 82 %, 35 and 51 %."""
    teach, = views("ell", SceneConfig(cover_texture="astronaut", table_texture=table), [TEACH])
    samples = true_contour(teach.outline, 40).sample(80)
    edge = EdgeSearch()
    profiles = ProfileCorrespondence(teach.image, samples, edge)
    by_profile, by_gradient = [], []
    for shift in (-3.0, 3.0):
        shifted = Samples(samples.points + shift * samples.normals, samples.normals)
        nearest = search_edges(teach.image, shifted.points, shifted.normals, edge)
        matched = profiles.search(teach.image, shifted, edge, nearest)
        for edges, into in ((matched, by_profile), (nearest, by_gradient)):
            at = shifted.points + np.nan_to_num(edges.offsets, nan=1e3)[:, None] * shifted.normals
            into.append(float(np.mean(edges.found & (distance_to_outline(at, teach.outline) < 0.5))))
    assert min(by_profile) > 0.55 and np.mean(by_profile) > np.mean(by_gradient) + 0.1, (by_profile, by_gradient)


def test_adapted_profiles_stay_on_a_still_outline() -> None:
    """Searched and adapted 100 times on frames of a still view (fresh noise each), the profiles'
    edges stay where they were: adapting at the edges found, not at the contour, does not drift."""
    with World(WorldConfig(seed=4, target="ell", scene=SceneConfig(cover_texture="astronaut"))) as world:
        world.place_object_for([TEACH.oTc()])
        world.reset_joints(world.placement_joints[0])
        first = world.render()
        cTo = inv_transform(world.camera_pose()) @ world.object_pose()
        outline = project(world.target_outline() @ cTo[:3, :3].T + cTo[:3, 3], world.intrinsics)
        samples = true_contour(outline, 40).sample(80)
        edge = EdgeSearch()
        profiles = ProfileCorrespondence(first, samples, edge)
        start = profiles.search(first, samples, edge, search_edges(first, samples.points, samples.normals, edge))
        for _ in range(100):
            image = world.render()
            found = profiles.search(image, samples, edge, search_edges(image, samples.points, samples.normals, edge))
            profiles.adapt(image, samples, found)
    both = start.found & found.found
    assert np.mean(both) > 0.8
    assert np.median(np.abs(found.offsets[both] - start.offsets[both])) < 0.1


def test_the_print_anchors_the_edges_on_a_table_of_stones() -> None:
    """The contour predicted 2 px off the true outline on gravel: the nearest gradient along each
    normal is as often a stone as the outline; anchored by the homography found from the print,
    the samples land on the outline. A homography that would move the contour further than the
    search reaches leaves the edges as they were. Measured 2026-12-17, samples within 0.5 px of
    the outline: 54 % by the nearest gradient, 95 % anchored by the aligned print (0.05 px in the
    median; the rest at the corners, which the 40-point spline rounds)."""
    teach, start = views("ell", SceneConfig(cover_texture="astronaut", table_texture="gravel"), [TEACH, START])
    template = true_contour(teach.outline, 40)
    appearance = Appearance.learn(teach.taught, template)
    assert appearance is not None
    H_true, _ = cv2.findHomography(teach.outline, start.outline)
    truth = Contour(cv2.perspectiveTransform(template.control_points[None], H_true)[0]).sample(80)
    predicted = Samples(truth.points + 2.0 * truth.normals, truth.normals)
    edge = EdgeSearch()
    nearest = search_edges(start.image, predicted.points, predicted.normals, edge)
    located = appearance.locate(start.image)
    assert located is not None

    def on_outline(edges) -> float:
        at = predicted.points + np.nan_to_num(edges.offsets, nan=1e3)[:, None] * predicted.normals
        return float(np.mean(edges.found & (distance_to_outline(at, start.outline) < 0.5)))

    held = anchored(located, template, predicted, nearest, edge.search_range)
    assert on_outline(held) > 0.9 and on_outline(held) > on_outline(nearest) + 0.3, (on_outline(held), on_outline(nearest))
    far = Located(np.array([[1.0, 0.0, 40.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) @ located.H, located.inliers,
                  located.matches)
    assert anchored(far, template, predicted, nearest, edge.search_range) is nearest
    # Aligned, the print places every sample without a search: what anchoring any edges gives.
    placed = placed_by_print(located, template, predicted, edge.search_range)
    assert placed is not None and np.array_equal(placed.offsets, held.offsets) and placed.found.all()
    far_aligned = Located(far.H, far.inliers, far.matches, located.correlation)
    assert placed_by_print(far_aligned, template, predicted, edge.search_range) is None
    keypoints_only = Located(located.H, located.inliers, located.matches)
    assert placed_by_print(keypoints_only, template, predicted, edge.search_range) is None


def test_a_print_taught_small_and_seen_near_is_found_in_the_view_reduced() -> None:
    """Taught 0.97 m away at slant 45 through the `camera` preset (the print some 40 px across,
    foreshortened), seen 0.44 m away at slant 16 on gravel (the sweep's pair 20): as it is or
    enlarged, 5 to 9 matches agree; reduced by half (FIND_SCALES) 10 to 15 do, and the print
    aligns where the rendered view has it (the polygon projected with the world's pose, through
    the preset's lens)."""
    goal = ViewSpec.parse("d=0.97,slant=44.9,tilt=279,roll=0")
    start_view = ViewSpec.parse("d=0.44,slant=16.2,tilt=48.3,roll=-33.6")
    preset = SCENES["camera"]
    scene = preset.scenario_options(20)["scene"]
    camera = {"blur_sigma": preset.blur_sigma, "noise_sigma": preset.noise_sigma}
    teach, = views("ell", replace(scene, table_texture=None), [goal], **camera)
    start, = views("ell", scene, [start_view], seed=10, **camera)  # 14 agree (10 to 14 over seeds 0 to 11)
    with World(WorldConfig(seed=0, target="ell")) as world:
        intrinsics = world.intrinsics

    def lens(points: np.ndarray) -> np.ndarray:
        return distort_point(points, *scene.distortion, intrinsics)

    appearance = Appearance.learn(teach.taught, true_contour(teach.outline))
    assert appearance is not None
    assert appearance.locate(start.image, scales=(1, 2)) is None
    located = appearance.locate(start.image, scales=FIND_SCALES)
    assert located is not None and located.correlation is not None and located.inliers >= 10
    mapped = cv2.perspectiveTransform(lens(teach.outline)[None], located.H)[0]
    off = np.linalg.norm(mapped - lens(start.outline), axis=1)
    assert np.max(off) < 2.5, off
