"""What shape error a pose error makes at each of the sweep's goals, alone and hidden by the others.

    python benchmarks/observability.py [--pairs-seed 2024] [--json]

The daemon holds a goal once the shape error beyond its jitter (the RMS distance between the
tracked contour's and the template's homologous control points) is under its tolerance
(:func:`daemon.activities.settle_tolerance`): ``[task] tolerance_px``, or, where less, what a
distance error of ``tolerance_mm`` makes alone, the outline scaling about its centroid. This
measures how much that tolerance promises. For each goal of :func:`sim.sweep.sweep_pairs` it
projects points along the L's outline (10 a side, :func:`sim.targets.make_target`) through the
simulated camera (:class:`sim.world.WorldConfig`'s intrinsics, exactly; the daemon knows them only
roughly), differentiates their pixels with respect to the camera's six pose parameters (its frame;
central differences), and prints the RMS image change of:

- ``mm alone``: the camera 1 mm further from the object's origin, nothing else;
- ``mm hidden``: the same, with the other five parameters set to make the change least (the part of
  the image change no other pose error can undo: least squares);
- ``deg hidden``: 1 degree of the camera's rotation, in the direction whose change the three
  translations undo best.

A pose whose shape error is under the ``hidden`` figure may be that far off: near a frontal goal a
turn about the object with the matching shift of the camera changes the outline only by its
perspective, a tenth of a pixel a degree.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from protocol.frames import inv_transform, project
from sim.sweep import SWEEP_SEED, TARGET, sweep_pairs
from sim.targets import make_target
from sim.world import WorldConfig

FloatArray = NDArray[np.float64]

POINTS_PER_SIDE = 10
STEP = 1e-6
"""The pose parameters' step (m, rad) of the central differences."""

INTRINSICS = WorldConfig().intrinsics


@dataclass(frozen=True)
class Sensitivity:
    """RMS image change (px) at one goal: see the module docstring."""

    goal: str
    mm_alone: float
    mm_hidden: float
    deg_hidden: float


def outline_points() -> FloatArray:
    """Points along the target's outline (M, 4): homogeneous, the target's frame, z = 0."""
    outline = make_target(TARGET).outline_2d
    ends = np.roll(outline, -1, axis=0)
    xy = np.vstack([a + (b - a) * k / POINTS_PER_SIDE for a, b in zip(outline, ends) for k in range(POINTS_PER_SIDE)])
    return np.column_stack([xy, np.zeros(len(xy)), np.ones(len(xy))])


def image_jacobian(oTc: FloatArray, points: FloatArray) -> FloatArray:
    """d(pixels)/d(pose) (2M, 6) at the camera pose ``oTc``: the camera moved by (t, rotation
    vector) in its own frame."""
    def pixels(delta: FloatArray) -> FloatArray:
        moved = np.eye(4)
        moved[:3, :3] = Rotation.from_rotvec(delta[3:]).as_matrix()
        moved[:3, 3] = delta[:3]
        return project((points @ inv_transform(oTc @ moved).T)[:, :3], INTRINSICS).ravel()

    return np.column_stack([(pixels(STEP * e) - pixels(-STEP * e)) / (2 * STEP) for e in np.eye(6)])


def _unexplained(J: FloatArray, others: FloatArray) -> FloatArray:
    """The columns of ``J`` less their least-squares fit by the columns of ``others``."""
    return J - others @ np.linalg.lstsq(others, J, rcond=None)[0]


def sensitivity(oTc: FloatArray, points: FloatArray) -> tuple[float, float, float]:
    """(mm alone, mm hidden, deg hidden) at ``oTc``: the module docstring."""
    J = image_jacobian(oTc, points)
    n = len(points)
    away = -inv_transform(oTc)[:3, 3]
    away /= np.linalg.norm(away)  # the camera's way from the object's origin, in its own frame
    basis = np.linalg.svd(away[None])[2]  # away, then two directions across it
    if basis[0] @ away < 0:
        basis[0] = -basis[0]
    Jt = J[:, :3] @ basis.T  # along away, and across
    distance = Jt[:, 0] * 1e-3
    mm_alone = float(np.linalg.norm(distance) / np.sqrt(n))
    mm_hidden = float(np.linalg.norm(_unexplained(distance[:, None], np.column_stack([Jt[:, 1:], J[:, 3:]])))
                      / np.sqrt(n))
    turns = _unexplained(J[:, 3:], J[:, :3]) * np.radians(1.0)
    deg_hidden = float(np.sqrt(np.linalg.eigvalsh(turns.T @ turns)[0] / n))
    return mm_alone, mm_hidden, deg_hidden


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs-seed", type=int, default=SWEEP_SEED,
                        help="the sweep's set of pairs (default %(default)s)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    points = outline_points()
    rows = [Sensitivity(str(goal), *sensitivity(goal.oTc(), points)) for _, goal in sweep_pairs(seed=args.pairs_seed)]
    if args.json:
        json.dump([asdict(r) for r in rows], sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    print(f"{'#':>3} {'goal':<38} {'mm alone':>9} {'mm hidden':>10} {'deg hidden':>11}   (px of shape error)")
    for i, r in enumerate(rows):
        print(f"{i:>3} {r.goal:<38} {r.mm_alone:>9.3f} {r.mm_hidden:>10.3f} {r.deg_hidden:>11.3f}")
    ratio = [r.mm_hidden / r.mm_alone for r in rows]
    print(f"\nmm hidden / alone: median {statistics.median(ratio):.2f}, least {min(ratio):.2f}; "
          f"deg hidden: median {statistics.median(r.deg_hidden for r in rows):.3f} px, "
          f"least {min(r.deg_hidden for r in rows):.3f} px; "
          f"{sum(r.deg_hidden < 0.1 for r in rows)} of {len(rows)} goals under 0.1 px a degree")
    return 0


if __name__ == "__main__":
    sys.exit(main())
