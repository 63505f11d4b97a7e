"""The IBVS benchmark against ground truth computed here, apart from the toolbox.

The toolbox's camera must see the L's corners where the project's own pinhole
(:func:`protocol.frames.project`) puts them; a run held to a tight tolerance must end at the goal
pose of the ``ViewSpec``; and on the sweep's first two pairs, the pose each run reports must
reproject the corners onto the goal's within the holding tolerance. Skipped without the optional
extra ``ibvs``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks.ibvs import corners, intrinsics, main, run_pair, toolbox_camera
from protocol.frames import inv_transform, project
from protocol.views import ViewSpec
from sim.spec import pose_errors
from sim.sweep import sweep_pairs
from sim.targets import make_target

pytest.importorskip("machinevisiontoolbox", reason="the optional extra: pip install -e '.[ibvs]'")


def seen(oTc: np.ndarray) -> np.ndarray:
    """The L's corners (N, 2) px from ``oTc``, by the project's pinhole alone."""
    P_o = make_target("ell").outline
    cTo = inv_transform(oTc)
    return project(P_o @ cTo[:3, :3].T + cTo[:3, 3], intrinsics())


def test_the_toolbox_camera_sees_what_the_simulated_camera_sees() -> None:
    from spatialmath import SE3

    view = ViewSpec.parse("d=0.6,slant=35,tilt=120,roll=-20")
    p = toolbox_camera(intrinsics()).project_point(corners(), pose=SE3(view.oTc()))
    np.testing.assert_allclose(p.T, seen(view.oTc()), atol=1e-9)


def test_a_run_held_tightly_ends_at_the_goal_pose() -> None:
    start, goal = sweep_pairs()[1]
    row = run_pair(start, goal, tolerance_px=0.001)
    assert row["converged"], row.get("reason")
    e = pose_errors(np.array(row["oTc"]), goal.oTc())
    assert e["orientation_deg"] < 0.01 and e["position_mm"] < 0.05, e


def test_two_pairs_of_the_sweep(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--pairs", "2", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["summary"]["all"]["runs"] == 2
    for row, (start, goal) in zip(report["runs"], sweep_pairs()[:2]):
        assert row["arm_reaches"] and row["converged"] and not row["left_image"], row
        assert (row["start"], row["goal"]) == (str(start), str(goal))
        assert row["time_to_hold_s"] == pytest.approx(row["steps"] / 10.0)
        residual = seen(np.array(row["oTc"])) - seen(goal.oTc())
        assert np.sqrt(np.mean(np.sum(residual**2, axis=1))) < 0.1
        assert row["final_error"] == pytest.approx(pose_errors(np.array(row["oTc"]), goal.oTc()))
