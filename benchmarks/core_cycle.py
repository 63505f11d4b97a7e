"""Per-cycle host compute of the control loop, for N control points and K normals.

    python benchmarks/core_cycle.py [--cycles 400] [--json]

One cycle is what the host does every 100 ms: predict the tracker, search edges along the K normals
of a 256x256 image, the Kalman measurement update, the affine fit of the change since the last cycle
and the plane estimator's predict and update, the servo law, and resolved-rate control through the
arm's Jacobian. The image is an OpenCV drawing of
a blurred, noisy non-convex shape that moves a little every cycle, so the tracker does real work.
Figures are wall-clock times of this process (median and 99th percentile), not a timed test.
"""

from __future__ import annotations

import argparse
import json
import time

import cv2
import numpy as np

from daemon.control.estimator import PlaneEstimate, PlaneEstimator, interval_invariants
from daemon.control.kinematics import ArmKinematics, default_urdf_path
from daemon.control.planner import make_plan
from daemon.control.rmrc import ResolvedRateController
from daemon.control.servo import ServoLaw
from daemon.vision.affine import fit_affine
from daemon.vision.tracker import AffineTracker, TrackerConfig
from protocol.contour import fit_control_points
from protocol.frames import rot_x, transform

SIZE = 256
SHAPE = np.array([[-50, -40], [45, -40], [45, 5], [5, 5], [5, 40], [-50, 40]], dtype=float)  # an L, pixels
Q_WORK = np.array([0.0, 0.3, -0.9, 0.0, -0.8, 0.0])  # a comfortable xArm6 configuration (rad)


def frame(angle: float, shift: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    pts = SHAPE @ np.array([[c, -s], [s, c]]).T + SIZE / 2 + shift
    img = np.full((SIZE, SIZE), 200, np.uint8)
    cv2.fillPoly(img, [np.round(pts * 16).astype(np.int32)], 40, lineType=cv2.LINE_AA, shift=4)
    img = cv2.GaussianBlur(img, (0, 0), 1.0)
    return np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)


def bench(n_control: int, n_samples: int, cycles: int, kinematics: ArmKinematics) -> dict[str, float]:
    rng = np.random.default_rng(0)
    outline = SHAPE + SIZE / 2
    dense = np.concatenate([np.linspace(a, b, 40, endpoint=False) for a, b in zip(outline, np.roll(outline, -1, 0))])
    template = fit_control_points(dense, n_control)
    tracker = AffineTracker(template, TrackerConfig(n_samples=n_samples))
    tracker.reset(template)
    servo = ServoLaw()
    rates = ResolvedRateController(kinematics, transform(rot_x(0.0), [0.06, 0.0, 0.04]))
    plan = make_plan("paper", np.array([[1.05, 0.02], [-0.03, 0.97]]), 10.0)
    images = [frame(0.002 * k, np.array([0.3 * k % 5, 0.2 * k % 4]), rng) for k in range(50)]
    estimator = PlaneEstimator(PlaneEstimate(0.2, -0.1, 0.6))
    previous = tracker.contour
    V, W = np.array([0.01, 0.0, 0.01]), np.zeros(3)
    times = []
    for k in range(cycles):
        image = images[k % len(images)]
        t0 = time.perf_counter()
        result = tracker.step(image, 0.1)
        measured = interval_invariants(fit_affine(previous.control_points, result.contour.control_points).A, 0.1)
        estimator.predict(V, W, 0.1)
        estimator.update(measured, V, W, interval=0.1)
        t = (k % 100) * 0.1
        plane = estimator.estimate
        out = servo.command(result.contour, plan.contour(template, t), plan.M(t), (plane.p, plane.q, plane.d),
                            template.centroid())
        rates.joint_velocities(Q_WORK, out.V, out.W)
        times.append(time.perf_counter() - t0)
        previous, V, W = result.contour, out.V, out.W
    ms = 1000.0 * np.array(times[10:])
    return {"N": n_control, "K": n_samples, "median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cycles", type=int, default=400)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    kinematics = ArmKinematics(default_urdf_path())
    rows = [bench(n, k, args.cycles, kinematics) for n in (10, 20, 40) for k in (40, 80, 160)]
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(f"{'N':>4} {'K':>5} {'median ms':>10} {'p99 ms':>8}")
    for r in rows:
        print(f"{r['N']:>4} {r['K']:>5} {r['median_ms']:>10.3f} {r['p99_ms']:>8.3f}")


if __name__ == "__main__":
    main()
