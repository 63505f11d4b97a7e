"""One loop: a scenario runs the daemon's own service, with the daemon's own configuration.

A scenario's figures are the product's only if it runs what ``contourd`` runs: the same settings
from the same file (or the same defaults without one), the same phases, the same safety gate.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from daemon.activities import PositionSettings
from daemon.commands import HANDLERS
from daemon.controller import ControllerConfig
from daemon.settings import controller_config, duration_limits, position_settings, quick_calibration_speed
from protocol.config import load
from protocol.messages import REQUESTS
from sim.__main__ import main as sim_main
from tests.daemonproc import contourd

SLOW_JOINTS = "[limits]\njoint_speed_fraction = 0.05\n"
"""Joints at 0.157 rad/s: a sixth of the 0.94 rad/s the README's example reaches at the defaults."""


def test_without_a_file_a_scenario_runs_contourds_defaults() -> None:
    config = load(None)
    assert controller_config(config) == ControllerConfig()
    assert position_settings(config) == PositionSettings(limits=duration_limits(config))
    assert position_settings(config).duration is None  # "auto": chosen within the limits
    assert position_settings(config, duration=8.0).duration == 8.0


def test_the_servo_gains_are_the_files_at_10_hz_and_twice_them_at_30(tmp_path: Path) -> None:
    path = tmp_path / "gains.toml"
    path.write_text("[servo]\ngain = 3\ncentroid_gain = 5\nperspective_gain = 1.5\n"
                    "settle_gain = 7\nsettle_perspective_gain = 2.5\nsettle_centroid_gain = 9\n")
    expected = {"servo_gain": 3.0, "centroid_gain": 5.0, "perspective_gain": 1.5, "settle_gain": 7.0,
                "settle_perspective_gain": 2.5, "settle_centroid_gain": 9.0}
    for rate, factor in ((10.0, 1.0), (30.0, 2.0), (5.0, 4.0 / 7.0)):
        servo = controller_config(load(path, rate_hz=rate)).servo
        assert {key: getattr(servo, key) for key in expected} == pytest.approx(
            {key: factor * value for key, value in expected.items()}, rel=1e-12), rate
    servo = controller_config(load(path)).servo  # 10 Hz: the file's numbers as written
    assert all(getattr(servo, key) == value for key, value in expected.items())


def test_the_calibration_leg_before_positioning_speeds_up_with_the_loop_within_the_gate(tmp_path: Path) -> None:
    """0.1 m/s at 10 Hz as the default says, twice it at 30 Hz like the gains, and never faster than
    the safety gate lets the camera go."""
    assert quick_calibration_speed(load(None)) == 0.1
    assert quick_calibration_speed(load(None, rate_hz=30.0)) == pytest.approx(0.2, rel=1e-12)
    path = tmp_path / "slow.toml"
    path.write_text("[limits]\nmax_linear_speed = 0.15\n")
    assert quick_calibration_speed(load(path, rate_hz=30.0)) == 0.15


def test_every_verb_has_the_handler_of_its_request_model() -> None:
    assert HANDLERS.keys() == REQUESTS.keys()


def test_a_config_file_with_slow_joints_holds_in_the_scenario_and_in_contourd(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "slow.toml"
    path.write_text(SLOW_JOINTS)
    status = sim_main(["position", "--start", "d=0.58,slant=30,tilt=40,roll=12", "--goal", "d=0.5,slant=15,tilt=0,roll=0",
                       "--guess-error", "0.4", "--hand-eye-error", "5", "--config", str(path), "--json"])
    report = json.loads(capsys.readouterr().out)
    print({k: report[k] for k in ("reason", "final_error", "max_joint_speed_rad_s", "events", "time_to_hold_s")})
    assert status == 0 and report["converged"], report["reason"]
    assert report["final_error"]["orientation_deg"] < 1.0 and report["final_error"]["distance_mm"] < 1.0
    settle = report["settle"]  # the window that ended the positioning, not the one before it
    offset = min(settle["systematic_px"], settle["held_px"] if settle["held_px"] is not None else float("inf"))
    assert settle["arrived"] and offset < settle["tolerance_px"] and settle["turning_deg"] < 0.25
    assert report["phases"] == ["idle", "teaching", "idle", "moving", "idle", "initializing", "calibrating",
                                "positioning", "holding"]
    limit = report["joint_speed_limit_rad_s"]
    assert limit == pytest.approx([0.05 * 3.14] * 6)
    assert all(peak <= bound * (1 + 1e-9) for peak, bound in zip(report["max_joint_speed_rad_s"], limit, strict=True))
    assert max(report["max_joint_speed_rad_s"]) == pytest.approx(limit[0], rel=1e-6)  # the limit did bind
    hits = [e for e in report["events"] if e["kind"] == "limit" and "joint_speed" in e["message"]]
    assert hits and {e["phase"] for e in hits} >= {"moving"}
    assert report["time_to_hold_s"] > report["position_s"] > 0

    with contourd(tmp_path, "--config", str(path), speed=0) as daemon:
        served = daemon.ctl_json("config", "get", "limits")
    assert served["data"]["value"] == report["config"]["limits"]
    assert report["config"]["limits"]["joint_speed_fraction"] == 0.05
