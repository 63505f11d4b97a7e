"""Edge bands: the target's top face drawn as a ring along its outline, for cheap supersampling.

TinyRenderer tests every pixel of every triangle's bounding box, so its cost grows with the target's
area, and a supersampled image only needs the fine samples near the silhouette: inside, the
flat-shaded top face is one uniform grey. A band is
the ring between the outline and the outline inset by a width ``w`` in the target's plane. Rendered
alone, its fine samples are those of the whole face wherever the band is drawn; the samples it
leaves clear are either the table (outside the outline) or the face (inside the inset outline), and
the ring's midline tells which for every pixel of a band at least a few pixels wide in the image
(:meth:`sim.world.World.render`). Bands of a few widths are built once and hidden; the world shows
the narrowest one wide enough for the current view.

The band's sides are cut into pieces, whose vertices lie on the outline only to rounding, so a
fine sample lying on the outline itself can fall the other way: over a whole positioning run, 2 of
363 frames differed from the whole face's render, each in one pixel by one sample's share. The
face's renders of the tests agree exactly.
"""

from __future__ import annotations

import numpy as np
import pybullet as p
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

BAND_WIDTHS = (0.004, 0.008, 0.016)
"""Widths (m) of the bands built for a target, narrowest first; wider ones would meet across the L's
6 cm foot."""


def inset(poly: ArrayLike, w: float) -> FloatArray:
    """The CCW polygon ``poly`` (M, 2) moved inwards by ``w`` along every edge (mitred corners)."""
    P = np.asarray(poly, dtype=float)
    d_next = np.roll(P, -1, axis=0) - P
    d_next /= np.linalg.norm(d_next, axis=1, keepdims=True)
    n_next = np.column_stack([-d_next[:, 1], d_next[:, 0]])  # inward normal of the edge leaving each vertex
    n_prev = np.roll(n_next, 1, axis=0)  # and of the edge arriving at it
    return P + w * (n_prev + n_next) / (1.0 + np.sum(n_prev * n_next, axis=1, keepdims=True))


def ring_mesh(outer: FloatArray, inner: FloatArray, segment: float) -> tuple[FloatArray, NDArray[np.int64]]:
    """Vertices (V, 2) and CCW triangles (T, 3) of the ring between the loops ``outer`` and ``inner``
    (corresponding vertices), each side cut into pieces at most ``segment`` long: TinyRenderer tests
    every pixel of a triangle's bounding box, and a long thin triangle along a slanted side would
    make that box most of the target."""
    vertices, triangles = [], []
    for k in range(len(outer)):
        a, b = outer[k], outer[(k + 1) % len(outer)]
        ia, ib = inner[k], inner[(k + 1) % len(inner)]
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / segment)))
        t = np.linspace(0.0, 1.0, n + 1)[:, None]
        base = sum(len(v) for v in vertices)
        vertices.append(np.vstack([a + t * (b - a), ia + t * (ib - ia)]))
        o = base + np.arange(n)  # outer vertices of each piece, then inner ones n + 1 further on
        triangles.append(np.column_stack([o, o + 1, o + n + 2]))
        triangles.append(np.column_stack([o, o + n + 2, o + n + 1]))
    return np.vstack(vertices), np.vstack(triangles)


BAND_SEGMENT = 0.01
"""Longest piece (m) of a band's side (:func:`ring_mesh`)."""


class EdgeBands:
    """Hidden ring bodies along ``outline`` (M, 2, CCW, m, in the target frame), one per width."""

    def __init__(self, outline: ArrayLike, client: int, rgba: tuple[float, float, float, float],
                 widths: tuple[float, ...] = BAND_WIDTHS) -> None:
        self.client = client
        self.rgba = list(rgba)
        self.outline = np.asarray(outline, dtype=float)
        self.inner = [inset(self.outline, w) for w in widths]
        self.midline = [inset(self.outline, w / 2.0) for w in widths]
        self.bodies = [self._body(inner) for inner in self.inner]
        self._shown: int | None = None

    def _body(self, inner: FloatArray) -> int:
        V, T = ring_mesh(self.outline, inner, BAND_SEGMENT)
        vertices = np.column_stack([V, np.zeros(len(V))])
        vis = p.createVisualShape(
            p.GEOM_MESH, vertices=vertices.tolist(), indices=T.reshape(-1).tolist(),
            normals=np.tile([0.0, 0.0, 1.0], (len(V), 1)).tolist(), rgbaColor=self.rgba[:3] + [0.0],
            specularColor=[0.0, 0.0, 0.0], physicsClientId=self.client,
        )
        if vis < 0:
            raise RuntimeError("PyBullet refused an edge band's mesh")
        return p.createMultiBody(baseMass=0.0, baseVisualShapeIndex=vis, physicsClientId=self.client)

    def place(self, position: list[float], quaternion: list[float]) -> None:
        """Move every band with the target."""
        for body in self.bodies:
            p.resetBasePositionAndOrientation(body, position, quaternion, physicsClientId=self.client)

    def show(self, index: int | None) -> None:
        """Show band ``index`` (None: none), hiding the others."""
        if index == self._shown:
            return
        for k in (self._shown, index):
            if k is not None:
                alpha = 1.0 if k == index else 0.0
                p.changeVisualShape(self.bodies[k], -1, rgbaColor=self.rgba[:3] + [alpha],
                                    physicsClientId=self.client)
        self._shown = index
