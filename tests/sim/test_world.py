"""The simulated world against independent ground truths.

- targets: areas and centroids from their triangulations, symmetry from rasterised outlines;
- flange pose: forward kinematics computed here from the URDF's joint origins and axes;
- images: the target outline projected with ``protocol.frames.project`` must land on the rendered
  silhouette's edges, found by ``drivers.edges.search_edges`` along the projected edges' normals;
- time and motors: joint motion under a velocity command over virtual time.
"""

from __future__ import annotations

import math
import time
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pybullet as p
import pybullet_data
import pytest
from numpy.testing import assert_allclose
from scipy.spatial.transform import Rotation

from drivers.edges import EdgeSearch, search_edges
from protocol.frames import inv_transform, project, rot_x, rot_y, rot_z, transform
from protocol.views import ViewSpec
from sim.spec import pose_errors
from sim.targets import TARGET_NAMES, make_target, polygon_area_centroid, prism_mesh, triangulate
from sim.world import LIFT, LIGHT_DIRECTION, UnreachableError, World, WorldConfig, rotation_angle


@pytest.fixture(scope="module")
def world() -> Iterator[World]:
    """A noise-free world, shared: each test sets the state it needs."""
    with World(WorldConfig(noise_sigma=0.0)) as w:
        yield w


# ----------------------------------------------------------------------------- targets
@pytest.mark.parametrize("name", TARGET_NAMES)
def test_target_outline_is_centred_flat_and_counter_clockwise(name: str) -> None:
    target = make_target(name)
    P = target.outline
    assert P.shape[1] == 3 and np.all(P[:, 2] == 0.0)
    tri = triangulate(P[:, :2])
    assert tri.shape == (len(P) - 2, 3)
    a, b, c = (P[tri[:, k], :2] for k in range(3))
    areas = 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
    assert np.all(areas > 0)  # every triangle CCW, so the outline is CCW about +z
    centroid = (areas[:, None] * (a + b + c) / 3).sum(axis=0) / areas.sum()
    assert_allclose(centroid, 0.0, atol=1e-12)
    assert areas.sum() == pytest.approx(polygon_area_centroid(P[:, :2])[0], rel=1e-12)


def test_book_is_the_papers_21_by_15_cm_book() -> None:
    P = make_target("book").outline
    assert_allclose(np.ptp(P[:, :2], axis=0), [0.21, 0.15], atol=1e-12)


def _raster(poly: np.ndarray, angle: float) -> np.ndarray:
    """Mask of the outline turned by ``angle`` about its centroid, 1 mm pixels."""
    c, s = math.cos(angle), math.sin(angle)
    pts = poly @ np.array([[c, s], [-s, c]])
    img = np.zeros((400, 400), np.uint8)
    cv2.fillPoly(img, [np.round(pts * 1000 * 16 + 200 * 16).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=4)
    return img.astype(bool)


@pytest.mark.parametrize("name", TARGET_NAMES)
def test_only_the_ell_has_no_rotational_symmetry(name: str) -> None:
    poly = make_target(name).outline[:, :2]
    base = _raster(poly, 0.0)
    ious = []
    for deg in range(30, 331, 5):  # turns well away from the identity
        turned = _raster(poly, math.radians(deg))
        ious.append((base & turned).sum() / (base | turned).sum())
    if name == "ell":
        assert max(ious) < 0.7
    else:
        assert ious[(180 - 30) // 5] > 0.98  # a half turn maps it onto itself


@pytest.mark.parametrize("name", TARGET_NAMES)
def test_prism_mesh_is_closed_with_outward_faces(name: str) -> None:
    target = make_target(name)
    V, faces, N = prism_mesh(target.outline_2d, target.thickness)
    tri = V[faces.reshape(-1, 3)]
    # divergence theorem: with outward faces the signed volume is area x thickness
    volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
    area, _ = polygon_area_centroid(target.outline_2d)
    assert volume == pytest.approx(area * target.thickness, rel=1e-9)
    # the given normals agree with the triangles' winding
    face_normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(np.einsum("ij,ij->i", face_normals, N[faces.reshape(-1, 3)[:, 0]]) > 0)


# -------------------------------------------------------------------------- lifecycle
def test_world_builds_fast_uses_its_own_client_and_closes_idempotently() -> None:
    t0 = time.perf_counter()
    w = World(WorldConfig(target="ell"))
    build_s = time.perf_counter() - t0
    print(f"\nWorld build: {1000 * build_s:.0f} ms")
    assert build_s < 1.0
    with World() as other:
        assert other.client != w.client
        assert p.isConnected(physicsClientId=other.client)
        assert len(other.joint_indices) == 6
    assert not p.isConnected(physicsClientId=other.client)
    other.close()  # idempotent
    assert p.isConnected(physicsClientId=w.client)
    w.close()
    w.close()
    assert not p.isConnected(physicsClientId=w.client)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"target": "mug"}, "unknown target"),
        ({"fov_y_deg": 0.0}, "fov_y_deg"),
        ({"image_width": 1}, "at least 2 x 2"),
        ({"noise_sigma": -1.0}, "noise_sigma"),
        ({"light_gain": 0.0}, "light_gain"),
        ({"supersample": 0}, "supersample"),
        ({"camera": "fisheye"}, "unknown camera"),
        ({"fTc": np.diag([1.0, 1.0, -1.0, 1.0])}, "rigid"),
    ],
)
def test_config_rejects_bad_values(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        WorldConfig(**kwargs)


def test_config_is_hashable_and_default_hand_eye_transform_is_not_trivial() -> None:
    cfg = WorldConfig()
    assert hash(cfg) == hash(WorldConfig())
    fTc = np.asarray(cfg.fTc)
    assert np.linalg.norm(fTc[:2, 3]) >= 0.05 and fTc[2, 3] > 0.0  # off the flange axis, in front
    assert math.degrees(math.acos(fTc[2, 2])) < 5.0  # looks along the flange z axis, within a few degrees


# ------------------------------------------------------------------------- kinematics
def _urdf_flange_pose(q: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """``wTf`` by chaining the URDF's joint origins and axes (base at the world origin)."""
    root = ET.parse(Path(pybullet_data.getDataPath()) / "xarm" / "xarm6_robot.urdf").getroot()
    joints = {j.find("child").get("link"): j for j in root.findall("joint")}
    chain = []
    link = "link6"
    while link in joints:
        chain.append(joints[link])
        link = joints[link].find("parent").get("link")
    T = np.eye(4)
    qi = iter(q)
    for joint in reversed(chain):
        origin = joint.find("origin")
        xyz = np.array([float(v) for v in origin.get("xyz").split()]) * scale
        r, pch, y = (float(v) for v in origin.get("rpy").split())
        T = T @ transform(rot_z(y) @ rot_y(pch) @ rot_x(r), xyz)
        if joint.get("type") == "revolute":
            axis = np.array([float(v) for v in joint.find("axis").get("xyz").split()])
            assert_allclose(axis, [0, 0, 1])
            T = T @ transform(rot_z(next(qi)), [0, 0, 0])
    return T


@pytest.mark.parametrize("scale", [1.0, 1.4])
def test_flange_and_camera_poses_follow_the_urdf_chain(scale: float) -> None:
    rng = np.random.default_rng(3)
    with World(WorldConfig(arm_scale=scale)) as w:
        lower, upper, vmax = w.joint_limits()
        assert np.all(lower < upper) and np.all(vmax > 0)
        for _ in range(5):
            q = rng.uniform(np.maximum(lower, -3), np.minimum(upper, 3))
            w.reset_joints(q)
            assert_allclose(w.joint_positions(), q, atol=1e-12)
            assert_allclose(w.joint_velocities(), 0.0, atol=1e-12)
            wTf = _urdf_flange_pose(q, scale)
            assert_allclose(w.flange_pose(), wTf, atol=2e-6)
            assert_allclose(w.camera_pose(), wTf @ np.asarray(w.config.fTc), atol=2e-6)


def test_solve_ik_reaches_camera_poses_and_leaves_the_arm_alone(world: World) -> None:
    rng = np.random.default_rng(11)
    lower, upper, _ = world.joint_limits()
    world.reset_joints(world.home_joints())
    for _ in range(6):
        q_true = rng.uniform(np.maximum(lower, -3), np.minimum(upper, 3))
        wTc = _urdf_flange_pose(q_true) @ world.fTc
        q_before = world.joint_positions()
        q = world.solve_ik(wTc)
        assert_allclose(world.joint_positions(), q_before, atol=1e-12)
        assert np.all((q >= lower) & (q <= upper))
        wTc_ik = _urdf_flange_pose(q) @ world.fTc
        assert np.linalg.norm(wTc_ik[:3, 3] - wTc[:3, 3]) < 1e-3
        assert math.degrees(rotation_angle(wTc_ik[:3, :3].T @ wTc[:3, :3])) < 0.1
    q = world.move_camera_to(wTc)
    assert_allclose(world.joint_positions(), q, atol=1e-12)
    assert np.linalg.norm(world.camera_pose()[:3, 3] - wTc[:3, 3]) < 1e-3


def test_solve_ik_refuses_poses_out_of_reach(world: World) -> None:
    with pytest.raises(UnreachableError):
        world.solve_ik(transform(np.eye(3), [2.5, 0.0, 0.3]))


# ------------------------------------------------------------------- time and motors
def test_step_is_lockstep_in_whole_substeps_and_motors_track_velocity(world: World) -> None:
    world.reset_joints(world.home_joints())
    q0 = world.joint_positions()
    t0 = world.time
    world.command_joint_velocities([0.24, 0.0, 0.0, 0.0, 0.0, 0.0])
    world.step(1.0 / 480.0)  # half a substep at 240 Hz: no physics yet
    assert_allclose(world.joint_positions(), q0, atol=1e-12)
    world.step(1.0 / 480.0)  # the second half completes one substep: 0.24 rad/s x 1/240 s
    assert world.joint_positions()[0] - q0[0] == pytest.approx(0.001, rel=1e-3)

    qdot = np.array([0.1, -0.05, 0.08, 0.2, -0.1, 0.3])
    world.command_joint_velocities(qdot)
    q1 = world.joint_positions()
    for _ in range(10):
        world.step(0.1)  # 24 substeps each, whatever the rounding of 0.1 * 240
    assert world.time - t0 == pytest.approx(1.0 + 2.0 / 480.0, abs=1e-12)
    assert_allclose(world.joint_velocities(), qdot, atol=2e-3)
    assert_allclose(world.joint_positions() - q1, qdot * 1.0, atol=2e-3)

    world.reset_joints(world.home_joints())  # a teleport also stops the motors
    world.step(0.5)
    assert_allclose(world.joint_positions(), world.home_joints(), atol=1e-4)


def test_commands_are_clipped_to_rated_speed_and_checked(world: World) -> None:
    world.reset_joints(world.home_joints())
    _, _, vmax = world.joint_limits()
    world.command_joint_velocities([100.0, 0, 0, 0, 0, 0])
    world.step(0.1)
    assert world.joint_velocities()[0] == pytest.approx(vmax[0], rel=0.02)
    with pytest.raises(ValueError, match="6 finite"):
        world.command_joint_velocities([0.0, np.nan, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="6 finite"):
        world.reset_joints([0.0] * 5)
    with pytest.raises(ValueError, match="dt"):
        world.step(-0.1)
    world.reset_joints(world.home_joints())


# --------------------------------------------------------------------------- images
def _silhouette_offsets(image: np.ndarray, corners_px: np.ndarray) -> list[np.ndarray]:
    """Edge offsets (px) of the rendered silhouette from each projected polygon side, searched
    along the side's outward normal at points 1.5 px apart (ends and short sides left out)."""
    x, y = corners_px[:, 0], corners_px[:, 1]
    clockwise = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0  # image axes, y down
    sides = []
    for a, b in zip(corners_px, np.roll(corners_px, -1, axis=0), strict=True):
        length = np.linalg.norm(b - a)
        if length < 10.0:
            continue
        t = np.arange(4.0, length - 4.0, 1.5)[:, None] / length
        d = (b - a) / length
        n = np.array([d[1], -d[0]]) if clockwise else np.array([-d[1], d[0]])
        edges = search_edges(image, a + t * (b - a), np.tile(n, (len(t), 1)), EdgeSearch(search_range=3))
        assert edges.found.all()
        sides.append(edges.offsets)
    return sides


def _projected_outline(w: World) -> np.ndarray:
    cTo = inv_transform(w.camera_pose()) @ w.object_pose()
    P = (cTo[:3, :3] @ w.target_outline().T).T + cTo[:3, 3]
    return project(P, w.intrinsics)


VIEWS = ["d=0.5,slant=0,tilt=0,roll=17", "d=0.6,slant=45,tilt=30,roll=-10", "d=0.45,slant=50,tilt=-60,roll=5"]


@pytest.mark.parametrize("name", ["book", "ell", "lid"])
@pytest.mark.parametrize("view", VIEWS)
def test_rendered_silhouette_lies_on_the_projected_outline(name: str, view: str) -> None:
    """TinyRenderer's own pixels, one sample each: its projection is the pinhole's."""
    with World(WorldConfig(target=name, noise_sigma=0.0, camera="rendered", supersample=1)) as w:
        w.place_object_for([ViewSpec.parse(view).oTc()])
        sides = _silhouette_offsets(w.render(), _projected_outline(w))
    offsets = np.concatenate(sides)
    # Unsmoothed rendering quantises each edge sample to the pixel grid (+-0.5 px); the means over
    # each side and over the whole outline show any systematic shift or scale error.
    print(f"\n{name} {view}: mean {offsets.mean():+.3f} px, worst side {max(abs(s.mean()) for s in sides):.3f} px, "
          f"max {np.abs(offsets).max():.3f} px over {offsets.size} samples")
    assert abs(offsets.mean()) < 0.1
    assert max(abs(s.mean()) for s in sides) < 0.25
    assert np.abs(offsets).max() < 0.75


def _found_corners(camera: str, supersample: int) -> tuple[np.ndarray, np.ndarray]:
    """The book's corners found in an image (where lines fitted to each side's edge points meet),
    and its projected corners."""
    with World(WorldConfig(target="book", noise_sigma=0.0, camera=camera, supersample=supersample)) as w:
        w.place_object_for([ViewSpec.parse("d=0.5,slant=40,tilt=25,roll=12").oTc()])
        image = w.render()
        corners = _projected_outline(w)
    x, y = corners[:, 0], corners[:, 1]
    clockwise = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0
    lines = []  # (point, direction) of a line fitted through each side's edge points
    for a, b, offsets in zip(corners, np.roll(corners, -1, axis=0), _silhouette_offsets(image, corners), strict=True):
        length = np.linalg.norm(b - a)
        d = (b - a) / length
        n = np.array([d[1], -d[0]]) if clockwise else np.array([-d[1], d[0]])
        t = np.arange(4.0, length - 4.0, 1.5)[:, None] / length
        pts = a + t * (b - a) + offsets[:, None] * n
        centre = pts.mean(axis=0)
        lines.append((centre, np.linalg.svd(pts - centre)[2][0]))
    found = []  # corner k is where side k-1 meets side k
    for k, (p1, d1) in enumerate(lines):
        p0, d0 = lines[k - 1]
        s = np.linalg.solve(np.column_stack([d0, -d1]), p1 - p0)
        found.append(p0 + s[0] * d0)
    return np.array(found), corners


def test_supersampled_corners_match_the_projected_corners_to_a_tenth_of_a_pixel() -> None:
    found, corners = _found_corners("rendered", 3)
    error = np.linalg.norm(found - corners, axis=1)
    print(f"\ncorner error, rendered 3 x 3: max {error.max():.3f} px")
    assert error.max() < 0.1


def test_the_area_cameras_corners_are_those_of_tinyrenderer_at_8_x_8_samples() -> None:
    """The corners found in the area camera's image and in TinyRenderer's at 8 x 8 samples a pixel
    are the same to a fiftieth of a pixel; both are as far from the projected corners as the edge
    search lets them be (its offsets along one side of this view average -0.035 px, whichever image)."""
    area, corners = _found_corners("area", 1)
    rendered, _ = _found_corners("rendered", 8)
    apart = np.linalg.norm(area - rendered, axis=1)
    error = np.linalg.norm(area - corners, axis=1)
    print(f"\narea camera against rendered 8 x 8: corners {apart.max():.3f} px apart; "
          f"{error.max():.3f} px from the projection")
    assert apart.max() < 0.02
    assert error.max() < 0.11


def test_same_seed_gives_the_same_images_and_another_seed_other_noise() -> None:
    oTc = ViewSpec.parse("d=0.6,slant=30,tilt=10").oTc()
    images = []
    for seed in (5, 5, 6):
        with World(WorldConfig(seed=seed, noise_sigma=3.0)) as w:
            w.place_object_for([oTc])
            images.append([w.render(), w.render()])
    assert np.array_equal(images[0][0], images[1][0]) and np.array_equal(images[0][1], images[1][1])
    assert not np.array_equal(images[0][0], images[0][1])  # fresh noise in every frame
    assert not np.array_equal(images[0][0], images[2][0])


def test_noise_blur_and_light_gain_change_the_image_as_configured() -> None:
    oTc = ViewSpec.parse("d=0.5,slant=0").oTc()
    frames = {}
    for key, cfg in {
        "clean": WorldConfig(noise_sigma=0.0),
        "noisy": WorldConfig(noise_sigma=4.0, seed=2),
        "blurred": WorldConfig(noise_sigma=0.0, blur_sigma=2.0),
        "dim": WorldConfig(noise_sigma=0.0, light_gain=0.5),
        "inverted": WorldConfig(noise_sigma=0.0, dark_target=False),
    }.items():
        with World(cfg) as w:
            w.place_object_for([oTc])
            frames[key] = w.render().astype(float)
    clean = frames["clean"]
    assert clean.min() < 50 and clean.max() > 180  # a dark target on a light table
    residual = frames["noisy"] - clean
    assert abs(residual.mean()) < 0.5  # zero-mean noise, up to the rounding of the clean image
    assert residual.std() == pytest.approx(4.0, rel=0.05)
    assert_allclose(frames["dim"], np.rint(0.5 * clean), atol=1.0)
    # blur keeps the brightness but spreads each step edge: the steepest slope of a unit step
    # blurred by a Gaussian of sigma s is 1 / (s sqrt(2 pi))
    blurred = frames["blurred"]
    assert blurred.mean() == pytest.approx(clean.mean(), rel=0.01)
    step = clean.max() - clean.min()
    slope = np.abs(np.diff(blurred, axis=1)).max()
    assert slope == pytest.approx(step / (2.0 * math.sqrt(2 * math.pi)), rel=0.1)
    inverted = frames["inverted"]
    assert inverted[128, 128] > 180 and inverted[5, 5] < 80  # a light target on a dark table


def test_render_speed(world: World) -> None:
    world.place_object_for([ViewSpec.parse("d=0.6,slant=30").oTc()])
    world.render()
    n = 20
    t0 = time.perf_counter()
    for _ in range(n):
        image = world.render()
    ms = 1000 * (time.perf_counter() - t0) / n
    print(f"\nrender: {ms:.1f} ms per {image.shape[1]}x{image.shape[0]} frame (ER_TINY_RENDERER)")
    assert image.dtype == np.uint8 and image.shape == (256, 256)
    assert ms < 250


# ------------------------------------------------------------------------- placement
REACHABLE = [
    ["d=0.4,slant=0"],
    ["d=1.0,slant=50,tilt=-30", "d=1.0,slant=50,tilt=30"],
    ["d=0.4,slant=50,tilt=-30", "d=0.4,slant=50,tilt=30"],
    ["d=1.0,slant=50,tilt=-30", "d=0.5,slant=10,tilt=30,roll=20"],
    ["d=0.7,slant=40,tilt=-25,roll=10", "d=0.5,slant=20,tilt=25,roll=-10"],
]


@pytest.mark.parametrize("specs", REACHABLE, ids=lambda s: "->".join(s))
def test_place_object_for_makes_every_view_reachable_above_the_table(world: World, specs: list[str]) -> None:
    oTcs = [ViewSpec.parse(s).oTc() for s in specs]
    wTo = world.place_object_for(oTcs)
    assert_allclose(world.object_pose(), wTo, atol=1e-6)
    assert_allclose(wTo[:3, 2], [0, 0, 1], atol=1e-9)  # lying flat
    assert world.table_height() == pytest.approx(wTo[2, 3] - LIFT, abs=1e-6)
    assert len(world.placement_joints) == len(oTcs)
    # the arm is left at the first view; every view is reached by its joints and by a fresh IK
    assert_allclose(world.joint_positions(), world.placement_joints[0], atol=1e-12)
    for q, oTc in zip(world.placement_joints, oTcs, strict=True):
        world.reset_joints(q)
        e = pose_errors(inv_transform(wTo) @ _urdf_flange_pose(q) @ world.fTc, oTc)
        assert e["position_mm"] < 1.0 and e["orientation_deg"] < 0.1 and abs(e["roll_deg"]) < 0.1
        margins = world.margins(q)
        assert margins["clearance"] > 0.02 and margins["joint_limit"] > math.radians(3)
        world.move_camera_to(wTo @ oTc)
        e = pose_errors(inv_transform(world.object_pose()) @ world.camera_pose(), oTc)
        assert e["position_mm"] < 1.0 and e["orientation_deg"] < 0.1


def test_placement_works_for_a_scaled_arm() -> None:
    oTcs = [ViewSpec.parse(s).oTc() for s in ("d=1.0,slant=50,tilt=-30", "d=1.0,slant=50,tilt=30")]
    with World(WorldConfig(arm_scale=1.3, noise_sigma=0.0)) as w:
        wTo = w.place_object_for(oTcs)
        for q, oTc in zip(w.placement_joints, oTcs, strict=True):
            e = pose_errors(inv_transform(wTo) @ _urdf_flange_pose(q, 1.3) @ w.fTc, oTc)
            assert e["position_mm"] < 1.0 and e["orientation_deg"] < 0.1


def test_placement_rejects_views_from_below_the_table(world: World) -> None:
    with pytest.raises(UnreachableError, match="below the target plane"):
        world.place_object_for([transform(np.eye(3), [0.0, 0.0, -0.3])])
    with pytest.raises(ValueError, match="at least one"):
        world.place_object_for([])


def test_failed_placement_leaves_the_scene_as_it_was(world: World) -> None:
    wTo = world.place_object_for([ViewSpec.parse("d=0.5,slant=10").oTc()])
    table = world.table_height()
    q = world.joint_positions()
    with pytest.raises(UnreachableError, match="no placement"):
        # two views 2.3 m apart: no placement puts both within the arm's reach
        world.place_object_for([ViewSpec.parse(f"d=1.5,slant=50,tilt={t}").oTc() for t in (0, 180)])
    assert_allclose(world.object_pose(), wTo, atol=1e-6)
    assert world.table_height() == pytest.approx(table, abs=1e-9)
    assert_allclose(world.joint_positions(), q, atol=1e-12)


@pytest.mark.parametrize("supersample", [1, 2, 3, 4])
@pytest.mark.parametrize("view", VIEWS)
def test_painted_table_is_the_rasterized_table(view: str, supersample: int) -> None:
    """The rendered camera: the target's window on the painted table gives the image the renderer
    draws of the whole frame with the table in it, supersampled or not."""
    with World(WorldConfig(target="ell", noise_sigma=0.0, camera="rendered", supersample=supersample)) as w:
        w.place_object_for([ViewSpec.parse(view).oTc()])
        painted = w.render().astype(int)
        drawn = w.render(rasterize_table=True).astype(int)
    assert np.abs(painted - drawn).max() <= 1
    assert (painted < 100).mean() > 0.02  # the target is in view, dark on the light table


def _area_and_rendered(view: str, supersample: int = 8, shift: float = 0.0) -> tuple[np.ndarray, np.ndarray, float]:
    """The area camera's image of the L, TinyRenderer's of the whole frame at ``supersample`` point
    samples a pixel side, and the contrast between table and face; ``shift`` (m) moves the L along
    the image's x."""
    with World(WorldConfig(target="ell", noise_sigma=0.0, supersample=supersample)) as w:
        w.place_object_for([ViewSpec.parse(view).oTc()])
        right = w.camera_pose()[:3, 0] * [1.0, 1.0, 0.0]  # the image's x, kept on the table
        w.set_object_pose(transform(np.eye(3), shift * right / np.linalg.norm(right)) @ w.object_pose())
        area = w.render().astype(float)
        drawn = w.render(rasterize_table=True).astype(float)
        return area, drawn, w._table_grey - w._face()


@pytest.mark.parametrize("view", [*VIEWS, "d=1.0,slant=20,tilt=0"])
def test_the_area_camera_is_what_tinyrenderer_converges_to(view: str) -> None:
    """TinyRenderer's full frame, table and target drawn, comes closer to the area camera's image as
    its samples get finer: an edge pixel's s x s point samples give its covered share in steps of
    1 / s (of an edge along their grid), so at 8 x 8 it is within 1/16 of the contrast, about 1/32
    on average; away from the outline both are the renderer's greys."""
    errors = []
    for s in (2, 8):
        area, drawn, contrast = _area_and_rendered(view, s)
        diff = np.abs(area - drawn)
        edge = (area > area.min() + 1) & (area < area.max() - 1)  # partly covered pixels
        errors.append(diff[edge].mean())
        print(f"\n{view}, {s} x {s}: max {diff.max():.0f}, mean over {edge.sum()} edge pixels "
              f"{diff[edge].mean():.2f} grey levels (contrast {contrast:.0f})")
        assert (area < area.max() - 1).mean() > 0.01  # the target is in view
        assert diff[~edge].max() <= 1
    assert errors[1] < errors[0] / 2
    assert diff.max() <= contrast / 16 + 2
    assert errors[1] <= contrast / 32 + 1


def test_a_target_cut_by_the_image_border_is_covered_as_the_whole_frame_renders_it() -> None:
    area, drawn, contrast = _area_and_rendered("d=0.5,slant=30,tilt=20", shift=0.22)
    dark = area < 100
    assert dark[:, -1].any() and 0.005 < dark.mean() < 0.5  # cut by the right border, still in view
    assert np.abs(area - drawn).max() <= contrast / 16 + 2


def test_a_target_cut_by_the_image_border_renders_as_the_whole_frame_does() -> None:
    with World(WorldConfig(target="ell", noise_sigma=0.0, camera="rendered", supersample=2)) as w:
        w.place_object_for([ViewSpec.parse("d=0.5,slant=30,tilt=20").oTc()])
        right = w.camera_pose()[:3, 0] * [1.0, 1.0, 0.0]  # the image's x, kept on the table
        w.set_object_pose(transform(np.eye(3), 0.22 * right / np.linalg.norm(right)) @ w.object_pose())
        painted = w.render().astype(int)
        drawn = w.render(rasterize_table=True).astype(int)
    dark = painted < 100
    assert dark[:, -1].any() and 0.005 < dark.mean() < 0.5  # cut by the right border, still in view
    assert np.abs(painted - drawn).max() <= 1


def test_the_face_grey_follows_the_target_as_it_turns_away_from_the_light() -> None:
    """The face's grey is the renderer's, measured again after the target moves: tipped 40 degrees
    away from the light (and lifted off the table, towards the camera, so that nothing cuts it) it
    is darker, and the area camera paints the grey the renderer draws."""
    with World(WorldConfig(target="ell", noise_sigma=0.0, dark_target=False)) as w:
        w.place_object_for([ViewSpec.parse("d=0.5,slant=20").oTc()])
        flat = w._face()
        wTo = w.object_pose()
        light = np.asarray(LIGHT_DIRECTION) / np.linalg.norm(LIGHT_DIRECTION)
        axis = np.cross(wTo[:3, 2], light)
        away = Rotation.from_rotvec(-np.radians(40.0) * axis / np.linalg.norm(axis)).as_matrix()
        towards_camera = w.camera_pose()[:3, 3] - wTo[:3, 3]
        w.set_object_pose(transform(away @ wTo[:3, :3], wTo[:3, 3] + 0.25 * towards_camera))
        tipped = w._face()
        area = w.render().astype(float)
        drawn = w.render(rasterize_table=True).astype(float)
    assert tipped < flat - 20
    face = np.abs(area - tipped) < 1
    assert face.mean() > 0.02 and np.abs(area - drawn)[face].max() <= 1


def test_a_moving_camera_blurs_its_frame_over_the_exposure_and_a_still_one_does_not() -> None:
    """Ground truth: noiseless sharp frames of the same world at the joints the exposure starts and
    ends at (``q -+ qdot e / 2``). A straight edge sweeping a pixel covers it more and more, so the
    blurred frame lies between the two, pixel by pixel (corners aside), and differs from the sharp
    frame at its timestamp along the moving edges; at rest the frame is the sharp one."""
    view = ViewSpec.parse("d=0.5,slant=20,tilt=30").oTc()
    exposure = 0.02
    with World(WorldConfig(target="ell", noise_sigma=0.0, exposure=exposure)) as blurred, \
            World(WorldConfig(target="ell", noise_sigma=0.0, exposure=0.0)) as sharp:
        blurred.place_object_for([view])
        sharp.set_object_pose(blurred.object_pose())
        sharp.set_table_height(blurred.table_height())
        q = blurred.placement_joints[0]
        blurred.reset_joints(q)
        sharp.reset_joints(q)
        assert np.array_equal(blurred.render(), sharp.render())  # still: no blur
        qdot = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.5])  # the camera turns about the flange axis
        blurred.command_joint_velocities(qdot)
        blurred.step(1.0 / 240.0)
        q = blurred.joint_positions()
        qdot = blurred.joint_velocities()
        frame = blurred.render().astype(float)
        ends = []
        for s in (-0.5 * exposure, 0.5 * exposure):
            sharp.reset_joints(q + s * qdot)
            ends.append(sharp.render().astype(float))
        sharp.reset_joints(q)
        now = sharp.render().astype(float)
    low, high = np.minimum(*ends) - 1.0, np.maximum(*ends) + 1.0
    between = (frame >= low) & (frame <= high)
    moving = np.abs(ends[1] - ends[0]) > 8.0
    assert moving.sum() > 100  # the edges moved over a few pixels
    assert between[moving].mean() > 0.98
    assert np.abs(frame - now)[moving].mean() > 4.0  # smeared, not the sharp frame at its timestamp
