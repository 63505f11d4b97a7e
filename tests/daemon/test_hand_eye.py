"""The mount's rotation from pure turns, against exact perspective projections of the L under known
mount errors (``protocol.frames.project``, not the fit's own homography)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from daemon.control.hand_eye import corrected_hand_eye, measure_mount, mount_rotation, turns_between_views
from protocol.frames import Intrinsics, inv_transform, project, transform
from protocol.views import ViewSpec
from sim.targets import make_target
from sim.world import rotation_angle

INTR = Intrinsics.from_fov(256, 256, 45.0)
CORNERS = make_target("ell").outline
OUTLINE = np.vstack([np.linspace(a, b, 7, endpoint=False) for a, b in zip(CORNERS, np.roll(CORNERS, -1, axis=0))])
"""42 points around the L, as many as a tracked contour's control points."""


def seen(oTc: np.ndarray, k1: float = 0.0) -> np.ndarray:
    """The outline projected exactly, through a radial lens ``x_d = x_u (1 + k1 r^2)`` if ``k1``."""
    cTo = inv_transform(oTc)
    px = project(OUTLINE @ cTo[:3, :3].T + cTo[:3, 3], INTR)
    x = (px - INTR.centre) / INTR.f
    return INTR.centre + INTR.f * x * (1.0 + k1 * np.sum(x * x, axis=1, keepdims=True))


def turned(oTc: np.ndarray, rotvec_c: np.ndarray) -> np.ndarray:
    """The camera turned about its own centre by ``rotvec_c`` (its own frame)."""
    T = oTc.copy()
    T[:3, :3] = oTc[:3, :3] @ Rotation.from_rotvec(rotvec_c).as_matrix()
    return T


@pytest.mark.parametrize(("seed", "k1"), [(s, 0.0) for s in range(4)] + [(s, -0.12) for s in range(4, 7)])
def test_two_turns_tell_the_mount_rotation_the_focal_length_and_the_lens(seed: int, k1: float) -> None:
    """Without distortion, exactly; through the ``camera`` scene's barrel lens (``k1 = -0.12``),
    which the check is not told of, within what its prior on ``k1`` (0 +- 0.1) costs on exact points:
    a few hundredths of a degree, under a percent of focal length (the lens not fitted: 0.8 degrees)."""
    exact = k1 == 0.0
    rng = np.random.default_rng(seed)
    oTc = ViewSpec(d=rng.uniform(0.4, 1.0), slant=rng.uniform(10, 50), tilt=rng.uniform(0, 360),
                   roll=rng.uniform(-60, 60)).oTc()
    axis = rng.normal(size=3)
    R = Rotation.from_rotvec(np.radians(5.0) * axis / np.linalg.norm(axis)).as_matrix()  # true = R believed
    angle = np.radians(8.0)
    turns = []
    for k in (0, 1):
        e = np.eye(3)[k]
        for sign in (1.0, -1.0):
            turns.append((sign * angle * e, seen(oTc, k1), seen(turned(oTc, sign * angle * (R @ e)), k1)))
    got = measure_mount(turns, INTR.centre, f_guess=500.0)  # the servo's rough focal length, 60 percent off
    off = np.degrees(rotation_angle(got.rotation @ R.T))
    assert off < (0.02 if exact else 0.05) and got.spread_deg < (0.02 if exact else 0.05)
    assert got.angle_deg == pytest.approx(5.0, abs=0.02 if exact else 0.05)
    assert got.focal_px == pytest.approx(INTR.f, abs=0.05 if exact else 0.01 * INTR.f)
    assert got.k1 == pytest.approx(k1, abs=1e-3 if exact else 0.01)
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
    got = turns_between_views([(before, after)], INTR.centre, 500.0).rotvecs[0]
    assert np.degrees(np.arccos(got @ w / np.linalg.norm(got) / np.linalg.norm(w))) < 0.5


def test_turns_about_one_axis_only_are_refused() -> None:
    with pytest.raises(ValueError, match="two axes"):
        mount_rotation([[0.07, 0.0, 0.0], [-0.07, 0.0, 0.0]], [[0.07, 0.01, 0.0], [-0.07, -0.01, 0.0]])
    with pytest.raises(ValueError, match="N >= 5"):
        turns_between_views([(np.zeros((4, 2)), np.zeros((4, 2)))], INTR.centre, 500.0)
