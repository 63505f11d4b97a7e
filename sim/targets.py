"""Planar targets made by code: their outlines, meshes, and PyBullet bodies.

A target is a thin prism extruded from a simple polygon. Its frame ``o`` has the origin at the area
centroid of the outline, ``z`` along the normal of the top face (pointing up, out of the object) and
the top face at ``z = 0``; the prism occupies ``-thickness <= z <= 0``. The outline runs
counter-clockwise about ``+z``, in metres.

The shapes stand in for the paper's quasi-planar objects: ``book`` (the 21 x 15 cm book of its
Fig. 3), ``panel`` (a larger rectangle with rounded corners), ``lid`` (a box lid with chamfered
corners) and ``ell`` (an L, non-convex and without rotational symmetry, so its roll about the normal
is never ambiguous).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

THICKNESS = 0.004  # m; the world sinks the prism into the table so that only a sliver shows


@dataclass(frozen=True)
class Target:
    """A named planar target: ``outline`` ``(M, 3)`` in its own frame (metres, z = 0, CCW about +z)."""

    name: str
    outline: FloatArray
    thickness: float = THICKNESS

    @property
    def outline_2d(self) -> FloatArray:
        return self.outline[:, :2]


def polygon_area_centroid(poly: ArrayLike) -> tuple[float, FloatArray]:
    """Signed area (positive for CCW in x-right, y-up axes) and area centroid of a simple polygon."""
    P = np.asarray(poly, dtype=float)
    x, y = P[:, 0], P[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = 0.5 * float(np.sum(cross))
    if abs(area) < 1e-15:
        raise ValueError("degenerate polygon: zero area")
    cx = float(np.sum((x + xn) * cross)) / (6.0 * area)
    cy = float(np.sum((y + yn) * cross)) / (6.0 * area)
    return area, np.array([cx, cy])


def rounded_rectangle(width: float, height: float, radius: float, segments: int = 8) -> FloatArray:
    """CCW outline of a ``width`` x ``height`` rectangle centred at 0 with circular corners."""
    if not 0 < radius < 0.5 * min(width, height):
        raise ValueError("corner radius must be positive and less than half the shorter side")
    hx, hy = 0.5 * width - radius, 0.5 * height - radius
    pts = []
    for k, (sx, sy) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1))):
        a = np.linspace(0.0, 0.5 * np.pi, segments + 1) + 0.5 * np.pi * k
        pts.append(np.column_stack([sx * hx + radius * np.cos(a), sy * hy + radius * np.sin(a)]))
    return np.vstack(pts)


def chamfered_rectangle(width: float, height: float, chamfer: float) -> FloatArray:
    """CCW outline of a ``width`` x ``height`` rectangle centred at 0 with 45-degree cut corners."""
    if not 0 < chamfer < 0.5 * min(width, height):
        raise ValueError("chamfer must be positive and less than half the shorter side")
    hx, hy, c = 0.5 * width, 0.5 * height, chamfer
    return np.array(
        [[hx, -hy + c], [hx, hy - c], [hx - c, hy], [-hx + c, hy],
         [-hx, hy - c], [-hx, -hy + c], [-hx + c, -hy], [hx - c, -hy]]
    )


def ell(width: float, height: float, foot: float, stem: float) -> FloatArray:
    """CCW outline of an L: a ``width``-long foot of thickness ``foot`` and a ``height``-tall stem of
    thickness ``stem``, the stem on the left (-x) side."""
    if not (0 < stem < width and 0 < foot < height):
        raise ValueError("the L's bars must be thinner than its extent")
    return np.array([[0.0, 0.0], [width, 0.0], [width, foot], [stem, foot], [stem, height], [0.0, height]])


def _centred(name: str, poly: FloatArray) -> Target:
    area, c = polygon_area_centroid(poly)
    if area < 0:
        poly = poly[::-1]
    P = poly - c
    return Target(name=name, outline=np.column_stack([P, np.zeros(len(P))]))


def make_target(name: str) -> Target:
    """The target called ``name`` (one of :data:`TARGET_NAMES`)."""
    if name == "book":
        return _centred(name, np.array([[0.105, -0.075], [0.105, 0.075], [-0.105, 0.075], [-0.105, -0.075]]))
    if name == "panel":
        return _centred(name, rounded_rectangle(0.30, 0.20, 0.03))
    if name == "lid":
        return _centred(name, chamfered_rectangle(0.24, 0.18, 0.03))
    if name == "ell":
        return _centred(name, ell(0.22, 0.16, 0.06, 0.07))
    raise ValueError(f"unknown target {name!r}; choose one of {', '.join(TARGET_NAMES)}")


TARGET_NAMES = ("book", "panel", "lid", "ell")


def triangulate(poly: ArrayLike) -> NDArray[np.int64]:
    """Ear-clipping triangulation of a simple CCW polygon ``(M, 2)``: ``(M - 2, 3)`` vertex indices,
    each triangle CCW."""
    P = np.asarray(poly, dtype=float)
    idx = list(range(len(P)))
    tris: list[tuple[int, int, int]] = []

    def cross(o: FloatArray, a: FloatArray, b: FloatArray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    while len(idx) > 3:
        n = len(idx)
        for k in range(n):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % n]
            a, b, c = P[i0], P[i1], P[i2]
            if cross(a, b, c) <= 1e-15:
                continue  # reflex or flat corner: not an ear
            others = [P[j] for j in idx if j not in (i0, i1, i2)]
            if any(cross(a, b, q) >= 0 and cross(b, c, q) >= 0 and cross(c, a, q) >= 0 for q in others):
                continue
            tris.append((i0, i1, i2))
            idx.pop(k)
            break
        else:
            raise ValueError("polygon is not simple and counter-clockwise")
    tris.append((idx[0], idx[1], idx[2]))
    return np.array(tris, dtype=np.int64)


def prism_mesh(poly: ArrayLike, thickness: float) -> tuple[FloatArray, NDArray[np.int64], FloatArray]:
    """Flat-shaded closed prism over a CCW polygon: top face at z = 0, bottom at ``-thickness``.

    Returns ``(vertices (V, 3), indices (3T,), normals (V, 3))`` with outward CCW triangles; every
    face has its own vertices so that the normals are the faces' own.
    """
    P = np.asarray(poly, dtype=float)
    m = len(P)
    tri = triangulate(P)
    top = np.column_stack([P, np.zeros(m)])
    bottom = np.column_stack([P, np.full(m, -thickness)])
    verts = [top, bottom]
    normals = [np.tile([0.0, 0.0, 1.0], (m, 1)), np.tile([0.0, 0.0, -1.0], (m, 1))]
    faces = [tri, tri[:, ::-1] + m]
    base = 2 * m
    for k in range(m):
        a, b = P[k], P[(k + 1) % m]
        edge = b - a
        n = np.array([edge[1], -edge[0], 0.0]) / np.linalg.norm(edge)  # outward for a CCW loop
        quad = np.array([[*a, 0.0], [*a, -thickness], [*b, -thickness], [*b, 0.0]])
        verts.append(quad)
        normals.append(np.tile(n, (4, 1)))
        faces.append(np.array([[base, base + 1, base + 2], [base, base + 2, base + 3]]))
        base += 4
    return np.vstack(verts), np.vstack(faces).reshape(-1), np.vstack(normals)


def create_target_body(target: Target, client: int, rgba: tuple[float, float, float, float]) -> int:
    """A static PyBullet body for ``target`` whose base frame is the target frame ``o``.

    It collides as the whole prism but is drawn as its top face only: the world paints the table
    top instead of drawing it, so the prism's sunk walls would otherwise show below the table.
    """
    V, faces, _ = prism_mesh(target.outline_2d, target.thickness)
    P = np.asarray(target.outline_2d, dtype=float)
    top = np.column_stack([P, np.zeros(len(P))])
    vis = p.createVisualShape(
        p.GEOM_MESH,
        vertices=top.tolist(),
        indices=triangulate(P).reshape(-1).tolist(),
        normals=np.tile([0.0, 0.0, 1.0], (len(P), 1)).tolist(),
        rgbaColor=list(rgba),
        specularColor=[0.0, 0.0, 0.0],
        physicsClientId=client,
    )
    col = p.createCollisionShape(p.GEOM_MESH, vertices=V.tolist(), indices=faces.tolist(), physicsClientId=client)
    if vis < 0 or col < 0:
        raise RuntimeError(f"PyBullet refused the mesh of target {target.name!r}")
    return p.createMultiBody(
        baseMass=0.0, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis, physicsClientId=client
    )
