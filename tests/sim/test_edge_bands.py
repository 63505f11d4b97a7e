"""Edge bands: their geometry, and that an image made with one is the image of the whole target."""

from __future__ import annotations

import numpy as np
import pytest

from protocol.frames import inv_transform, rot_z, transform
from protocol.views import ViewSpec
from sim.edge_bands import BAND_WIDTHS, inset, ring_mesh
from sim.targets import TARGET_NAMES, make_target, polygon_area_centroid
from sim.world import World, WorldConfig


def _signed_areas(V: np.ndarray, T: np.ndarray) -> np.ndarray:
    a, b = V[T[:, 1]] - V[T[:, 0]], V[T[:, 2]] - V[T[:, 0]]
    return 0.5 * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])


@pytest.mark.parametrize("name", TARGET_NAMES)
@pytest.mark.parametrize("width", BAND_WIDTHS)
def test_a_band_is_the_outline_minus_its_inset_in_ccw_pieces(name: str, width: float) -> None:
    outline = make_target(name).outline_2d
    inner = inset(outline, width)
    sides = np.roll(outline, -1, axis=0) - outline
    normals = np.column_stack([-sides[:, 1], sides[:, 0]]) / np.linalg.norm(sides, axis=1, keepdims=True)
    # every inner side runs at ``width`` inside its outer side, at both ends
    for k in range(len(outline)):
        for end in (inner[k], inner[(k + 1) % len(inner)]):
            assert (end - outline[k]) @ normals[k] == pytest.approx(width, abs=1e-12)
    V, T = ring_mesh(outline, inner, 0.01)
    areas = _signed_areas(V, T)
    assert np.all(areas > 0)
    assert areas.sum() == pytest.approx(polygon_area_centroid(outline)[0] - polygon_area_centroid(inner)[0], rel=1e-9)
    # small pieces: no triangle's bounding box longer than a piece of a side plus the band's width
    # (TinyRenderer tests every pixel of those boxes)
    corners = V[T]
    box = corners.max(axis=1) - corners.min(axis=1)
    assert box.max() <= 0.01 + width + 1e-9


@pytest.mark.parametrize("view", ["d=0.4,slant=37,tilt=280,roll=-22", "d=0.45,slant=0,roll=33", "d=0.7,slant=60,tilt=90"])
def test_an_image_made_with_a_band_is_the_image_of_the_whole_target(view: str) -> None:
    with World(WorldConfig(target="ell", noise_sigma=0.0)) as w:
        w.place_object_for([ViewSpec.parse(view).oTc()])
        cTo = inv_transform(w.camera_pose()) @ w.object_pose()
        assert w._band_for_view(cTo) is not None  # the band path is the one under test
        banded = w.render().astype(int)
        whole = w.render(rasterize_table=True).astype(int)
        assert np.abs(banded - whole).max() <= 1
        w.set_object_pose(w.object_pose() @ transform(rot_z(0.3), [0.01, -0.02, 0.0]))  # the bands move with it
        moved = w.render().astype(int)
        assert np.abs(moved - w.render(rasterize_table=True).astype(int)).max() <= 1
        assert np.abs(moved - banded).max() > 100
