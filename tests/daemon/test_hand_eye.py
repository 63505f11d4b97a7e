"""The mount's rotation from pure turns, against exact perspective projections of the L under known
mount errors (``protocol.frames.project``, not the fit's own homography)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from daemon.control.hand_eye import corrected_hand_eye, measure_mount, mount_rotation, turn_between_views
from protocol.frames import Intrinsics, inv_transform, project, transform
from protocol.views import ViewSpec
from sim.targets import make_target

INTR = Intrinsics.from_fov(256, 256, 45.0)
CORNERS = make_target("ell").outline
OUTLINE = np.vstack([np.linspace(a, b, 7, endpoint=False) for a, b in zip(CORNERS, np.roll(CORNERS, -1, axis=0))])
"""42 points around the L, as many as a tracked contour's control points."""


def seen(oTc: np.ndarray) -> np.ndarray:
    cTo = inv_transform(oTc)
    return project(OUTLINE @ cTo[:3, :3].T + cTo[:3, 3], INTR)


def turned(oTc: np.ndarray, rotvec_c: np.ndarray) -> np.ndarray:
    """The camera turned about its own centre by ``rotvec_c`` (its own frame)."""
    T = oTc.copy()
    T[:3, :3] = oTc[:3, :3] @ Rotation.from_rotvec(rotvec_c).as_matrix()
    return T


@pytest.mark.parametrize("seed", range(6))
def test_two_turns_tell_the_mount_rotation_and_the_focal_length(seed: int) -> None:
    rng = np.random.default_rng(seed)
    oTc = ViewSpec(d=rng.uniform(0.4, 1.0), slant=rng.uniform(10, 50), tilt=rng.uniform(0, 360),
                   roll=rng.uniform(-60, 60)).oTc()
    axis = rng.normal(size=3)
    R = Rotation.from_rotvec(np.radians(5.0) * axis / np.linalg.norm(axis)).as_matrix()  # true = R believed
    angle = np.radians(4.0)
    turns = []
    for k in (0, 1):
        e = np.eye(3)[k]
        for sign in (1.0, -1.0):
            turns.append((sign * angle * e, seen(oTc), seen(turned(oTc, sign * angle * (R @ e)))))
    got = measure_mount(turns, INTR.centre, f_guess=500.0)  # the servo's rough focal length, 60 percent off
    off = np.degrees(np.linalg.norm(Rotation.from_matrix(got.rotation @ R.T).as_rotvec()))
    assert off < 0.02 and got.spread_deg < 0.02
    assert got.angle_deg == pytest.approx(5.0, abs=0.02)
    assert got.focal_px == pytest.approx([INTR.f] * 4, abs=0.05)
    fRc_true = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    believed = transform(fRc_true @ R, [0.01, 0.02, 0.05])  # as the simulation's perturbed hand-eye
    fixed = corrected_hand_eye(believed, got.rotation)
    assert np.allclose(fixed[:3, :3], fRc_true, atol=1e-3) and np.allclose(fixed[:3, 3], believed[:3, 3])


def test_a_turn_seen_with_a_tenth_of_a_pixel_of_noise_tells_its_axis_within_half_a_degree() -> None:
    rng = np.random.default_rng(7)
    oTc = ViewSpec.parse("d=0.6,slant=30,tilt=40,roll=12").oTc()
    w = np.radians(4.0) * np.array([0.0, 1.0, 0.0])
    before = seen(oTc) + rng.normal(scale=0.1, size=(len(OUTLINE), 2))
    after = seen(turned(oTc, w)) + rng.normal(scale=0.1, size=(len(OUTLINE), 2))
    got, f = turn_between_views(before, after, INTR.centre, 500.0)
    assert np.degrees(np.arccos(got @ w / np.linalg.norm(got) / np.linalg.norm(w))) < 0.5
    assert f == pytest.approx(INTR.f, rel=0.05)


def test_turns_about_one_axis_only_are_refused() -> None:
    with pytest.raises(ValueError, match="two axes"):
        mount_rotation([[0.07, 0.0, 0.0], [-0.07, 0.0, 0.0]], [[0.07, 0.01, 0.0], [-0.07, -0.01, 0.0]])
    with pytest.raises(ValueError, match="N >= 4"):
        turn_between_views(np.zeros((3, 2)), np.zeros((3, 2)), INTR.centre, 500.0)
