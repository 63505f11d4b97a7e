"""The printed, cluttered world: each plane's image checked against a camera computed separately.

The reference casts rays: for each pixel an 8 x 8 grid of rays through the pinhole, each intersected
with the plane in the world frame and the texture sampled where it lands (bilinear), averaged. The
scene module instead composes each plane's homography and warps the texture 2 x 2 times finer; the
two agree to within what the coarser sampling of a photograph leaves.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from protocol.frames import Intrinsics, inv_transform, project, rot_x, transform
from sim.coverage import polygon_coverage
from sim.scene import Lens, Plane, SceneConfig, SceneError, cover_plane, distort_point, draw_plane, load_texture
from sim.world import World, WorldConfig

INTR = Intrinsics.from_fov(96, 80, 45.0)


def ray_cast(plane: Plane, wTc: np.ndarray, intr: Intrinsics, n: int = 8) -> np.ndarray:
    """The plane's mean texture over each pixel, from n x n rays per pixel (no outline: the whole frame)."""
    offsets = (np.arange(n) + 0.5) / n - 0.5
    v, u = np.mgrid[0:intr.height, 0:intr.width]
    du, dv = np.meshgrid(offsets, offsets)
    uu = (u[..., None, None] + du).ravel()
    vv = (v[..., None, None] + dv).ravel()
    d_c = np.stack([(uu - intr.cx) / intr.f, (vv - intr.cy) / intr.f, np.ones_like(uu)])
    d_w = wTc[:3, :3] @ d_c
    o_w = wTc[:3, 3]
    pTw = inv_transform(plane.wTp)
    o_p = pTw[:3, :3] @ o_w + pTw[:3, 3]
    d_p = pTw[:3, :3] @ d_w
    s = -o_p[2] / d_p[2]
    x, y = o_p[0] + s * d_p[0], o_p[1] + s * d_p[1]
    h, w = plane.texture.shape
    m = plane.metres_per_px
    col = x / m + (w - 1) / 2.0
    row = -y / m + (h - 1) / 2.0
    values = map_coordinates(plane.texture, [row, col], order=1, mode="reflect")  # as cv2.BORDER_REFLECT
    return values.reshape(intr.height, intr.width, n * n).mean(axis=2)


def camera_above(slant_deg: float, d: float = 0.5) -> np.ndarray:
    """A camera ``d`` m from the world origin, looking at it with its axis ``slant_deg`` off the z axis."""
    R = np.diag([1.0, -1.0, -1.0]) @ rot_x(np.radians(slant_deg))
    return transform(R, -R[:, 2] * d)


@pytest.mark.parametrize("slant", [0.0, 35.0])
def test_a_smooth_texture_matches_rays_cast_through_every_pixel(slant: float) -> None:
    rows, cols = np.mgrid[0:400, 0:600].astype(np.float32)
    texture = (128 + 60 * np.sin(cols / 9.0) * np.cos(rows / 13.0) + 0.2 * cols).astype(np.float32)
    plane = Plane(transform(np.eye(3), [0.01, -0.02, 0.0]), None, texture, 1.2 / 600)
    wTc = camera_above(slant)
    drawn = np.zeros((INTR.height, INTR.width), np.float32)
    draw_plane(drawn, plane, inv_transform(wTc), INTR)
    reference = ray_cast(plane, wTc, INTR)
    error = np.abs(drawn - reference)
    print(f"slant {slant}: mean {error.mean():.3f}, worst {error.max():.3f} grey levels")
    assert error.mean() < 0.1 and error.max() < 0.5  # measured 0.03 to 0.05 and 0.13 to 0.23


def test_a_photograph_matches_rays_cast_through_every_pixel() -> None:
    texture = load_texture("gravel")
    plane = Plane(transform(np.eye(3), [0.0, 0.0, 0.0]), None, texture, 1.2 / max(texture.shape))
    wTc = camera_above(30.0)
    drawn = np.zeros((INTR.height, INTR.width), np.float32)
    draw_plane(drawn, plane, inv_transform(wTc), INTR)
    error = np.abs(drawn - ray_cast(plane, wTc, INTR))
    contrast = float(np.ptp(texture))
    print(f"photograph: mean {error.mean():.2f}, worst {error.max():.2f} of {contrast:.0f} grey levels")
    # 2 x 2 samples against 64 on the gravel's stones: measured 0.98 mean, 18.7 worst of 237
    assert error.mean() < 0.01 * contrast and error.max() < 0.1 * contrast


def test_an_outline_covers_each_pixel_by_its_share_of_area() -> None:
    """A uniform print of grey 200 on black: the image's sum is 200 times the projected polygon's area."""
    outline = np.array([[-0.05, -0.04], [0.06, -0.03], [0.04, 0.05], [-0.03, 0.06]])
    plane = Plane(transform(np.eye(3), [0.0, 0.0, 0.0]), outline, grey=200.0)
    wTc = camera_above(25.0)
    drawn = np.zeros((INTR.height, INTR.width), np.float32)
    draw_plane(drawn, plane, inv_transform(wTc), INTR)
    cTw = inv_transform(wTc)
    xy = project((cTw[:3, :3] @ np.column_stack([outline, np.zeros(4)]).T).T + cTw[:3, 3], INTR)
    x, y = xy[:, 0], xy[:, 1]
    area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    assert drawn.sum() == pytest.approx(200.0 * area, rel=1e-4)
    assert polygon_coverage(xy, INTR.width, INTR.height).sum() == pytest.approx(area, rel=1e-6)


def test_a_cover_fills_the_face_and_keeps_the_photographs_aspect() -> None:
    texture = np.zeros((100, 200), np.float32)
    outline = np.array([[-0.1, -0.05], [0.1, -0.05], [0.1, 0.05], [-0.1, 0.05]]) + [0.3, 0.2]
    plane = cover_plane(texture, outline, np.eye(4))
    assert plane.metres_per_px == pytest.approx(0.001)
    np.testing.assert_allclose(plane.wTp[:2, 3], [0.3, 0.2])
    np.testing.assert_allclose(plane.outline.mean(axis=0), [0.0, 0.0], atol=1e-12)


def test_the_lens_moves_a_point_where_the_radial_model_says() -> None:
    """A bright spot at an ideal pixel ends, through the remap, where the forward model puts it."""
    intr = Intrinsics.from_fov(160, 160, 45.0)
    k1, k2 = -0.12, 0.03
    lens = Lens.build(k1, k2, intr)
    v, u = np.mgrid[0:intr.height, 0:intr.width].astype(np.float32)
    for ideal in ([130.0, 40.0], [20.0, 150.0], [80.0, 80.0]):
        spot = np.exp(-((u - ideal[0]) ** 2 + (v - ideal[1]) ** 2) / (2 * 1.5 ** 2)).astype(np.float32)
        seen = lens.apply(spot)
        centroid = np.array([(seen * u).sum(), (seen * v).sum()]) / seen.sum()
        expected = distort_point(np.array(ideal), k1, k2, intr)
        print(ideal, "->", centroid, "expected", expected)
        np.testing.assert_allclose(centroid, expected, atol=0.1)


def test_a_texture_that_cannot_be_read_is_refused_when_the_world_is_made(tmp_path) -> None:
    bad = tmp_path / "cover.png"
    bad.write_text("not an image")
    with pytest.raises(SceneError, match="cannot read"):
        World(WorldConfig(scene=SceneConfig(cover_texture=str(bad))))
    with pytest.raises(SceneError, match="no image file"):
        World(WorldConfig(scene=SceneConfig(table_texture="no-such-photo")))


def test_a_printed_cluttered_scene_is_deterministic_for_its_seed() -> None:
    def frame(seed: int) -> np.ndarray:
        scene = SceneConfig(table_texture="gravel", cover_texture="astronaut", clutter=6, seed=seed)
        with World(WorldConfig(seed=seed, target="ell", scene=scene, noise_sigma=0.0)) as world:
            world.place_object_for([camera_view()])
            world.reset_joints(world.placement_joints[0])
            return world.render()

    a, b, c = frame(3), frame(3), frame(4)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert a.std() > 30  # the photographs at their own contrast, not a uniform grey


def test_a_frame_at_rest_is_the_scene_drawn_afresh_and_a_moved_one_is_drawn_again() -> None:
    """The world keeps its last textured image for an arm at rest; that image must be what a world
    that never drew this scene draws from the same pose, and a joint's move must draw anew."""
    scene = SceneConfig(table_texture="gravel", cover_texture="astronaut", clutter=6, seed=3)

    def world() -> World:
        w = World(WorldConfig(seed=3, target="ell", scene=scene, noise_sigma=0.0))
        w.place_object_for([camera_view()])
        w.reset_joints(w.placement_joints[0])
        return w

    with world() as resting, world() as fresh:
        first = resting.render()
        resting.step(0.5)  # the physics runs, the arm stays where it is
        again = resting.render()
        assert np.array_equal(again, first) and np.array_equal(again, fresh.render())
        q = resting.joint_positions()
        q[5] += 0.01
        resting.reset_joints(q)
        fresh.reset_joints(q)
        moved = resting.render()
        assert not np.array_equal(moved, first) and np.array_equal(moved, fresh.render())


def camera_view() -> np.ndarray:
    from protocol.views import ViewSpec

    return ViewSpec.parse("d=0.5,slant=25,tilt=30").oTc()


def test_a_printed_scene_refuses_the_wrong_template_before_the_arm_moves() -> None:
    """The silhouette found on a photograph over gravel is not the object's: teaching says so, and
    the run ends there (phases idle, teaching, idle), never a traceback nor a move."""
    import asyncio

    from protocol.views import ViewSpec
    from sim.scenarios import PositionScenario, run_position
    from sim.scene import SCENES

    scenario = PositionScenario(start=ViewSpec.parse("d=0.58,slant=30,tilt=40,roll=12"),
                                goal=ViewSpec.parse("d=0.5,slant=15,tilt=0,roll=0"), target="ell",
                                scene=SCENES["printed"].scene)
    report = asyncio.run(run_position(scenario))
    assert not report["converged"] and report["reason"].startswith("teaching failed: no silhouette to teach: ")
    assert report["phases"] == ["idle", "teaching", "idle"]
    assert max(report["max_joint_speed_rad_s"]) == 0.0
