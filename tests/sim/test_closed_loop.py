"""The paper's whole sequence end to end in the PyBullet world, judged by ground-truth poses."""

from __future__ import annotations

import asyncio
import numpy as np
import pytest

from protocol.config import load
from protocol.views import ViewSpec
from sim.scenarios import PositionScenario, TrackScenario, disturbance, run_position, run_track
from sim.spec import pose_errors


def test_positioning_converges_to_the_taught_view() -> None:
    scenario = PositionScenario(
        start=ViewSpec.parse("d=0.58,slant=30,tilt=40,roll=12"),
        goal=ViewSpec.parse("d=0.5,slant=15,tilt=0,roll=0"),
        config=load(None, log_level="error", task={"duration": 8.0, "settle_timeout": 32.0}),
        guess_error=0.4,
        hand_eye_error_deg=5.0,
        seed=3,
    )
    report = asyncio.run(run_position(scenario))
    err = report["final_error"]
    print("final error", err, "cycles", report["cycles"], "realtime x", round(report["realtime_factor"], 1))
    assert report["converged"], report["reason"]
    assert err["orientation_deg"] < 1.0
    assert err["distance_mm"] < 1.0
    assert abs(err["roll_deg"]) < 1.0
    # the start really was elsewhere: the loop did the work
    start_error = pose_errors(scenario.start.oTc(), scenario.goal.oTc())
    assert start_error["orientation_deg"] > 10.0 and start_error["distance_mm"] > 50.0


def test_a_plan_faster_than_the_camera_may_go_waits_for_it() -> None:
    """A plan of 1 s under a camera limit of 0.05 m/s: the servo's speed cap holds the camera back,
    and the plan's clock runs at the pace the command was allowed, so after 1 s the plan is far from
    its end and the camera is not left behind by it; the positioning still ends at the goal."""
    scenario = PositionScenario(
        start=ViewSpec.parse("d=0.58,slant=30,tilt=40,roll=12"),
        goal=ViewSpec.parse("d=0.5,slant=15,tilt=0,roll=0"),
        config=load(None, log_level="error", task={"duration": 1.0}, limits={"max_linear_speed": 0.05}),
        guess_error=0.4,
        hand_eye_error_deg=5.0,
        seed=3,
    )
    report = asyncio.run(run_position(scenario))
    trace = report["_trace"]
    positioning = [(t, s.progress) for t, s in zip(trace.t, trace.states) if s.phase == "positioning"]
    t0 = positioning[0][0]
    at_one_second = next(progress for t, progress in positioning if t - t0 >= 1.0)
    print("progress 1 s into the 1 s plan", at_one_second, "positioning", report["position_s"], report["final_error"])
    assert at_one_second < 0.7
    assert report["converged"], report["reason"]
    assert report["final_error"]["orientation_deg"] < 1.0 and report["final_error"]["distance_mm"] < 1.0


def test_the_papers_plan_backs_away_and_approaches_again() -> None:
    """The paper's case of a camera that must first back away and then approach: its plan for a roll
    by 90 degrees shrinks the contour midway by cos(45 deg). PyBullet's poses show the camera going
    out and back, the commanded Vz changing sign once, and the goal reached.

    On the way the xArm's wrist passes near alignment (the camera Jacobian's smallest singular value
    between 0.001 and 0.005): at the daemon's default ``singular_stop`` of 0.005 its safety gate
    holds the arm there and the task times out, so this run configures 0.001, as a user would for
    such a plan (README, "The paper's plan"). At the paper's T of 20 s: the duration chosen within
    the limits ("auto") judges the joints at the start only, and the path backing out to 1.4 times
    the distance took joint 1 to its limit."""
    scenario = PositionScenario(
        start=ViewSpec.parse("d=0.6,slant=30,tilt=0,roll=90"),
        goal=ViewSpec.parse("d=0.6,slant=30,tilt=0,roll=0"),
        target="ell",
        config=load(None, log_level="error", task={"plan": "paper", "duration": 20.0, "settle_timeout": 20.0},
                    limits={"singular_stop": 0.001}, vision={"tracker": "affine"}),  # the paper's plan and tracker
        guess_error=0.4,
        hand_eye_error_deg=5.0,
    )
    report = asyncio.run(run_position(scenario))
    trace = report["_trace"]
    distance = np.array(trace.distance_m)
    vz = np.array([s.twist[2] for s in trace.states])
    moving = np.sign(vz[np.abs(vz) > 0.005])  # away (-) and towards (+) faster than 5 mm/s
    print("largest distance", distance.max(), "Vz from", vz.min(), "to", vz.max(), "final", report["final_error"])
    assert report["converged"], report["reason"]
    d_view = scenario.goal.d  # the start's too; the positioning starts where the calibration's leg ends
    assert distance.max() > 1.3 * d_view and abs(distance[-1] - d_view) < 0.01
    assert moving[0] < 0 and moving[-1] > 0 and np.count_nonzero(np.diff(moving)) == 1
    assert report["final_error"]["orientation_deg"] < 1.0 and report["final_error"]["distance_mm"] < 1.0


def test_tracking_follows_a_moving_object() -> None:
    scenario = TrackScenario(view=ViewSpec.parse("d=0.5,slant=20,tilt=30"), duration=8.0, shift_m=0.04, turn_deg=10.0,
                             period_s=16.0)
    report = asyncio.run(run_track(scenario))
    print("worst", report["worst_error"], "final", report["final_error"])
    assert report["converged"], report["reason"]
    # Without control the camera would keep its world pose: the relative pose error would be the
    # object's own motion. The loop must cut that by more than half.
    moved = disturbance(scenario.duration, scenario.shift_m, scenario.turn_deg, scenario.period_s)
    oTc_hold = scenario.view.oTc()
    unfollowed = pose_errors(np.linalg.inv(moved) @ oTc_hold, oTc_hold)
    assert report["final_error"]["position_mm"] < 0.5 * unfollowed["position_mm"]
    assert report["final_error"]["roll_deg"] == pytest.approx(0.0, abs=0.5 * scenario.turn_deg)


@pytest.mark.parametrize("seed", [0, 1, 2, *(pytest.param(s, marks=pytest.mark.slow) for s in (3, 4, 5))])
def test_projective_tracker_reaches_a_goal_across_the_normal(seed: int) -> None:
    """Slant 25 at tilt 0 to slant 35 at tilt 180: the path crosses the normal, where (8) is singular
    and the affine contour cannot tell the goal from its mirror image (slant 35 at tilt 0).

    Seeds draw the image noise, the hand-eye error's axis and the plane guess's error. Measured over
    seeds 0 to 23 (README): 23 converge within 0.52 degree and 0.46 mm, seed 17 times out 0.12 degree
    off with its shape error at the 0.1 px tolerance. Seeds
    0 to 2, which failed before the crossing weight fell along the plan and the lock-on carried the
    view's perspective, run by default, 3 to 5 with ``-m slow``.
    """
    scenario = PositionScenario(
        start=ViewSpec.parse("d=0.6,slant=25,tilt=0"),
        goal=ViewSpec.parse("d=0.6,slant=35,tilt=180"),
        target="ell",
        config=load(None, log_level="error", vision={"tracker": "projective"}, task={"settle_timeout": 20.0}),
        guess_error=0.4,
        hand_eye_error_deg=5.0,
        seed=seed,
    )
    report = asyncio.run(run_position(scenario))
    err = report["final_error"]
    print(f"across the normal, seed {seed}:", err)
    assert report["converged"], report["reason"]
    assert err["orientation_deg"] < 1.0 and err["distance_mm"] < 2.0
