"""Affine fit between contours and the differential invariants, against independent constructions."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from daemon.vision import fit_affine, invariants_of, matrix_of


def random_points(seed: int, n: int = 16) -> np.ndarray:
    return np.random.default_rng(seed).normal(128.0, 40.0, (n, 2))


@pytest.mark.parametrize("seed", range(4))
def test_fit_recovers_a_known_affine_exactly(seed: int) -> None:
    rng = np.random.default_rng(seed)
    src = random_points(seed)
    A = np.eye(2) + 0.5 * rng.standard_normal((2, 2))
    t = rng.normal(0, 30, 2)
    dst = src @ A.T + t
    fit = fit_affine(src, dst)
    assert_allclose(fit.A, A, atol=1e-12)
    assert_allclose(fit.dst_centroid, A @ fit.src_centroid + t, atol=1e-9)
    assert fit.rms < 1e-10


def test_fit_is_least_squares_under_noise() -> None:
    """Against the general 6-parameter linear least squares ``[x y 1] -> x'`` solved by numpy's lstsq:
    the free translation makes the centroids correspond, so the two must agree."""
    rng = np.random.default_rng(7)
    src = random_points(7, 40)
    A = np.array([[1.1, -0.3], [0.25, 0.9]])
    dst = src @ A.T + [5.0, -8.0] + rng.normal(0, 0.7, src.shape)
    fit = fit_affine(src, dst)
    design = np.column_stack([src, np.ones(len(src))])
    coef, *_ = np.linalg.lstsq(design, dst, rcond=None)
    assert_allclose(fit.A, coef[:2].T, atol=1e-10)
    resid = dst - (fit.dst_centroid + (src - fit.src_centroid) @ fit.A.T)
    assert fit.rms == pytest.approx(float(np.sqrt(np.mean(np.sum(resid**2, axis=1)))))
    # Optimality: any perturbation of A raises the squared error.
    base = np.sum(resid**2)
    for dA in 1e-3 * rng.standard_normal((10, 2, 2)):
        other = dst - (fit.dst_centroid + (src - fit.src_centroid) @ (fit.A + dA).T)
        assert np.sum(other**2) > base


def test_fit_rejects_bad_input() -> None:
    with pytest.raises(ValueError):
        fit_affine(np.zeros((5, 2)), np.zeros((6, 2)))
    with pytest.raises(ValueError):
        fit_affine(np.zeros((2, 2)), np.zeros((2, 2)))
    line = np.column_stack([np.arange(6.0), 2 * np.arange(6.0)])
    with pytest.raises(ValueError):
        fit_affine(line, line)


def field_invariants(M: np.ndarray) -> np.ndarray:
    """(div, curl, def1, def2) of the image velocity field ``v(x) = M x``, by central differences of
    the field itself (Koenderink's definitions: div = dvx/dx + dvy/dy, curl = dvy/dx - dvx/dy,
    def1 = dvx/dx - dvy/dy, def2 = dvx/dy + dvy/dx)."""
    h = 1e-3
    x0 = np.array([3.0, -2.0])

    def v(x: np.ndarray) -> np.ndarray:
        return M @ x

    dx = (v(x0 + [h, 0]) - v(x0 - [h, 0])) / (2 * h)
    dy = (v(x0 + [0, h]) - v(x0 - [0, h])) / (2 * h)
    return np.array([dx[0] + dy[1], dx[1] - dy[0], dx[0] - dy[1], dy[0] + dx[1]])


@pytest.mark.parametrize("seed", range(4))
def test_invariants_match_the_velocity_field_and_round_trip(seed: int) -> None:
    M = np.random.default_rng(seed).standard_normal((2, 2))
    assert_allclose(invariants_of(M), field_invariants(M), atol=1e-9)
    assert_allclose(matrix_of(invariants_of(M)), M, atol=1e-14)
    inv = np.random.default_rng(seed + 10).standard_normal(4)
    assert_allclose(invariants_of(matrix_of(inv)), inv, atol=1e-14)


def test_hand_computed_invariants() -> None:
    w = 0.1  # rigid rotation at w rad/s: v = (-w y, w x)
    assert_allclose(invariants_of([[0.0, -w], [w, 0.0]]), [0.0, 2 * w, 0.0, 0.0], atol=1e-15)
    s = 0.05  # isotropic expansion at s per second: v = s x
    assert_allclose(invariants_of([[s, 0.0], [0.0, s]]), [2 * s, 0.0, 0.0, 0.0], atol=1e-15)
    e = 0.02  # stretch along x, squeeze along y: area kept
    assert_allclose(invariants_of([[e, 0.0], [0.0, -e]]), [0.0, 0.0, 2 * e, 0.0], atol=1e-15)
    assert_allclose(invariants_of([[0.0, e], [e, 0.0]]), [0.0, 0.0, 0.0, 2 * e], atol=1e-15)
    # A finite rotation by 30 degrees, M = R - I (A.2): curl = 2 sin 30 = 1, div = 2 (cos 30 - 1).
    c, sn = np.cos(np.pi / 6), np.sin(np.pi / 6)
    assert_allclose(invariants_of(np.array([[c, -sn], [sn, c]]) - np.eye(2)), [2 * (c - 1), 1.0, 0.0, 0.0], atol=1e-15)


def test_small_affine_between_contours_gives_the_motion_matrix() -> None:
    """A.1 and A.2: points moved for dt by v = M (x - c) fit dA with (dA - I) / dt -> M."""
    src = random_points(3, 20)
    M = np.array([[0.03, -0.2], [0.15, -0.01]])
    dt = 1e-4
    c = src.mean(axis=0)
    dst = src + dt * (src - c) @ M.T
    fit = fit_affine(src, dst)
    assert_allclose((fit.A - np.eye(2)) / dt, M, atol=1e-9)
    assert_allclose(invariants_of((fit.A - np.eye(2)) / dt), field_invariants(M), atol=1e-8)
