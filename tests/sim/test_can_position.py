"""Positioning with the arm behind emulated CiA 402 drives, with 5 % of the CAN frames lost: the same
accuracy bounds as the direct PyBullet arm (tests/sim/test_closed_loop.py), judged by ground truth."""

from __future__ import annotations

import asyncio

from protocol.config import load
from protocol.views import ViewSpec
from sim.scenarios import PositionScenario, run_position


def test_positioning_through_the_can_bus_converges_with_lost_frames() -> None:
    scenario = PositionScenario(
        start=ViewSpec.parse("d=0.58,slant=30,tilt=40,roll=12"),
        goal=ViewSpec.parse("d=0.5,slant=15,tilt=0,roll=0"),
        config=load(None, log_level="error", task={"duration": 8.0, "settle_timeout": 32.0}),
        arm="can",
        can_drop_rate=0.05,
        guess_error=0.4,
        hand_eye_error_deg=5.0,
        seed=3,
    )
    report = asyncio.run(run_position(scenario))
    err, bus = report["final_error"], report["can_bus"]
    print("final error", err, "bus", bus)
    assert report["converged"], report["reason"]
    assert err["orientation_deg"] < 1.0
    assert err["distance_mm"] < 1.0
    assert abs(err["roll_deg"]) < 1.0
    # the frames really were lost: about 5 % of all that crossed the bus
    total = bus["total_frames_per_s"] * bus["seconds"]
    assert 0.04 < bus["dropped_frames"] / total < 0.06
    assert bus["frames_per_s"]["sync"] > 99.0
