"""ViewSpec text and geometry, and pose errors, against hand-made poses and projections."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from protocol.frames import Intrinsics, inv_transform, project, rot_x, rot_y, rot_z, transform
from protocol.views import ViewSpec
from sim.spec import pose_errors

INTR = Intrinsics.from_fov(256, 256, 45.0)


def image_of(oTc: np.ndarray, points_o: np.ndarray) -> np.ndarray:
    cTo = inv_transform(oTc)
    return project((cTo[:3, :3] @ np.asarray(points_o, dtype=float).T).T + cTo[:3, 3], INTR)


# ----------------------------------------------------------------------------- text
def test_parse_reads_all_fields_and_round_trips() -> None:
    spec = ViewSpec.parse(" d=0.7, slant=30 ,tilt=45,roll=-10")
    assert spec == ViewSpec(0.7, 30.0, 45.0, -10.0)
    assert ViewSpec.parse(str(spec)) == spec


def test_parse_defaults_tilt_and_roll_to_zero() -> None:
    assert ViewSpec.parse("slant=12.5,d=1") == ViewSpec(d=1.0, slant=12.5, tilt=0.0, roll=0.0)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "expected key=value"),
        ("d0.5,slant=1", "expected key=value"),
        ("d=0.7", "missing slant"),
        ("d=abc,slant=1", "not a number"),
        ("d=0.5,slant=10,yaw=3", "unknown key 'yaw'"),
        ("d=0.5,d=0.6,slant=1", "given twice"),
        ("d=0,slant=10", "d must be > 0"),
        ("d=-1,slant=10", "d must be > 0"),
        ("d=0.5,slant=90", "slant must be within"),
        ("d=0.5,slant=-1", "slant must be within"),
        ("d=nan,slant=10", "must be finite"),
        ("d=0.5,slant=10,roll=inf", "must be finite"),
    ],
)
def test_parse_rejects_bad_text_clearly(text: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ViewSpec.parse(text)


# ------------------------------------------------------------------------- geometry
@pytest.mark.parametrize(
    ("d", "slant", "tilt", "roll"), [(0.7, 30, 45, 10), (0.4, 50, -120, -35), (1.0, 5, 200, 0), (0.55, 0, 0, 0)]
)
def test_camera_sits_on_the_sphere_and_looks_at_the_origin(d: float, slant: float, tilt: float, roll: float) -> None:
    oTc = ViewSpec(d, slant, tilt, roll).oTc()
    R = oTc[:3, :3]
    assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    s, t = math.radians(slant), math.radians(tilt)
    expected_position = d * np.array([math.sin(s) * math.cos(t), math.sin(s) * math.sin(t), math.cos(s)])
    assert_allclose(oTc[:3, 3], expected_position, atol=1e-12)
    # the target origin is imaged on the principal point, and the line of sight is slanted by `slant`
    assert_allclose(image_of(oTc, [[0.0, 0.0, 0.0]])[0], INTR.centre, atol=1e-9)
    assert math.degrees(math.acos(-R[2, 2])) == pytest.approx(slant, abs=1e-9)


def test_fronto_parallel_view_and_tilt_has_no_effect_at_zero_slant() -> None:
    expected = transform(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.8])
    for tilt in (0.0, 37.0, -150.0):
        assert_allclose(ViewSpec(0.8, 0.0, tilt, 0.0).oTc(), expected, atol=1e-12)
    # and the pose is continuous as the slant goes to zero, whatever the tilt
    for tilt in (0.0, 90.0, 233.0):
        assert_allclose(ViewSpec(0.8, 1e-7, tilt, 0.0).oTc(), expected, atol=1e-8)


@pytest.mark.parametrize("tilt", [0.0, 70.0, -100.0])
@pytest.mark.parametrize("roll", [0.0, 20.0, -65.0])
def test_roll_turns_the_image_of_the_target_x_axis_by_minus_roll(tilt: float, roll: float) -> None:
    # Seen fronto-parallel, the target's x axis runs along image +x at roll 0; rolling the camera
    # by +roll about its optical axis turns the image the other way (image x right, y down).
    uv = image_of(ViewSpec(0.6, 0.0, tilt, roll).oTc(), [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])
    dx, dy = uv[1] - uv[0]
    assert math.degrees(math.atan2(dy, dx)) == pytest.approx(-roll, abs=1e-9)


@pytest.mark.parametrize(("slant", "tilt"), [(30.0, 0.0), (45.0, 60.0), (20.0, -135.0)])
def test_roll_zero_keeps_the_slant_axis_where_the_fronto_parallel_view_had_it(slant: float, tilt: float) -> None:
    # The slant turns the camera about the in-plane axis a = (-sin t, cos t, 0), which therefore
    # appears where it did fronto-parallel: along image direction (-sin t, -cos t).
    t = math.radians(tilt)
    a = np.array([-math.sin(t), math.cos(t), 0.0])
    uv = image_of(ViewSpec(0.7, slant, tilt, 0.0).oTc(), [[0.0, 0.0, 0.0], 1e-3 * a])
    direction = (uv[1] - uv[0]) / np.linalg.norm(uv[1] - uv[0])
    assert_allclose(direction, [-math.sin(t), -math.cos(t)], atol=1e-6)


# ----------------------------------------------------------------------- pose errors
GOAL = ViewSpec(0.6, 35.0, 20.0, 5.0).oTc()


def test_identical_poses_have_no_error() -> None:
    errors = pose_errors(GOAL, GOAL)
    assert_allclose(list(errors.values()), 0.0, atol=1e-9)


def test_turning_about_the_camera_centre_is_orientation_error_only() -> None:
    achieved = GOAL @ transform(rot_x(math.radians(3.0)), [0, 0, 0])
    e = pose_errors(achieved, GOAL)
    assert e["orientation_deg"] == pytest.approx(3.0, abs=1e-9)
    assert e["roll_deg"] == pytest.approx(0.0, abs=1e-9)
    assert e["distance_mm"] == pytest.approx(0.0, abs=1e-9)
    assert e["position_mm"] == pytest.approx(0.0, abs=1e-9)


def test_roll_is_signed_and_separate_from_the_axis_error() -> None:
    e = pose_errors(GOAL @ transform(rot_z(math.radians(7.0)), [0, 0, 0]), GOAL)
    assert e["orientation_deg"] == pytest.approx(0.0, abs=1e-9)
    assert e["roll_deg"] == pytest.approx(7.0, abs=1e-9)
    e = pose_errors(GOAL @ transform(rot_z(math.radians(-4.0)), [0, 0, 0]), GOAL)
    assert e["roll_deg"] == pytest.approx(-4.0, abs=1e-9)
    # an axis error of 3 degrees (about x or about y) followed by a 7-degree roll
    for tip in (rot_x(math.radians(3.0)), rot_y(math.radians(-3.0))):
        for achieved_R in (tip @ rot_z(math.radians(7.0)), rot_z(math.radians(7.0)) @ tip):
            e = pose_errors(GOAL @ transform(achieved_R, [0, 0, 0]), GOAL)
            assert e["orientation_deg"] == pytest.approx(3.0, abs=1e-9)
            assert e["roll_deg"] == pytest.approx(7.0, abs=1e-9)


def test_roll_error_matches_the_difference_of_spec_rolls() -> None:
    e = pose_errors(ViewSpec(0.6, 35.0, 20.0, 17.0).oTc(), ViewSpec(0.6, 35.0, 20.0, 5.0).oTc())
    assert e["roll_deg"] == pytest.approx(12.0, abs=1e-9)
    assert e["orientation_deg"] == pytest.approx(0.0, abs=1e-9)


def test_moving_along_the_line_of_sight_changes_distance_and_position() -> None:
    achieved = GOAL @ transform(np.eye(3), [0.0, 0.0, -0.02])  # 20 mm back, away from the target
    e = pose_errors(achieved, GOAL)
    assert e["distance_mm"] == pytest.approx(20.0, abs=1e-9)
    assert e["position_mm"] == pytest.approx(20.0, abs=1e-9)
    assert e["orientation_deg"] == pytest.approx(0.0, abs=1e-9)


def test_moving_round_the_normal_keeps_distance_and_costs_a_chord() -> None:
    theta, d, s = math.radians(10.0), 0.6, math.radians(35.0)
    achieved = transform(rot_z(theta), [0, 0, 0]) @ GOAL  # the whole view turned about the target normal
    e = pose_errors(achieved, GOAL)
    assert e["distance_mm"] == pytest.approx(0.0, abs=1e-9)
    assert e["position_mm"] == pytest.approx(1000 * 2 * d * math.sin(s) * math.sin(theta / 2), rel=1e-9)
    u, v = -GOAL[:3, 3] / d, -achieved[:3, 3] / d  # both cameras look at the origin
    assert e["orientation_deg"] == pytest.approx(math.degrees(2 * math.asin(np.linalg.norm(u - v) / 2)), abs=1e-9)


def test_opposite_optical_axes_are_180_degrees_apart() -> None:
    achieved = GOAL @ transform(rot_x(math.pi), [0, 0, 0])
    e = pose_errors(achieved, GOAL)
    assert e["orientation_deg"] == pytest.approx(180.0, abs=1e-9)
    assert e["roll_deg"] == pytest.approx(0.0, abs=1e-6)
