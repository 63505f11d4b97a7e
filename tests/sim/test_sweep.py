"""The sweep's fixed pairs stay within the promised range, and its summary counts what the README quotes."""

from __future__ import annotations

import pytest

import numpy as np

from sim.__main__ import build_parser, main
from sim.scenarios import camera_move_bound_s, joint_move_bound_s
from sim.sweep import GUESS_ERROR, HAND_EYE_ERROR_DEG, N_PAIRS, SWEEP_SEED, summarize, sweep_pairs


@pytest.mark.parametrize("seed", [SWEEP_SEED, 7])
def test_the_pairs_are_fixed_and_within_the_promised_range(seed: int) -> None:
    """The README's set, and another one (``--pairs-seed 7``) drawn within the same range."""
    pairs = sweep_pairs(seed=seed)
    assert len(pairs) == N_PAIRS and pairs == sweep_pairs(seed=seed)
    for start, goal in pairs:
        for view in (start, goal):
            assert 0.4 <= view.d <= 1.0 and 10.0 <= view.slant <= 50.0 and -60.0 <= view.roll <= 60.0
        assert goal.roll == 0.0
    changes = [abs((goal.tilt - start.tilt + 180.0) % 360.0 - 180.0) for start, goal in pairs]
    assert max(changes) > 150.0 and min(changes) < 30.0  # tilt changes from near 0 to near 180 degrees


def test_another_seed_draws_other_pairs() -> None:
    assert not set(map(str, sweep_pairs(seed=7))) & set(map(str, sweep_pairs()))


def _row(converged: bool, orientation: float, distance: float, speed: float | None) -> dict:
    return {"converged": converged, "position_s": 25.0, "realtime_factor": speed,
            "final_error": {"orientation_deg": orientation, "roll_deg": 0.1, "distance_mm": distance,
                            "position_mm": 1.0}}


def test_the_summary_counts_runs_within_the_target_and_the_slowest_of_all() -> None:
    rows = [_row(True, 0.5, 0.5, 14.0), _row(True, 0.5, 1.5, 12.0), _row(True, 1.5, 0.5, 13.0),
            _row(False, 9.0, 0.1, 7.0), {"converged": False, "reason": "TaskError: lost"}]
    summary = summarize(rows)
    assert (summary["runs"], summary["converged"], summary["within_1deg_1mm"]) == (5, 3, 1)
    assert summary["orientation_deg_worst"] == pytest.approx(1.5)
    assert summary["realtime_factor_median"] == pytest.approx(13.0)
    assert summary["realtime_factor_slowest"] == pytest.approx(7.0)  # a failed run is slow too


def test_a_pair_the_arm_cannot_reach_is_counted_apart() -> None:
    rows = [_row(True, 0.1, 0.1, 20.0), {"index": 1, "converged": False, "unreachable": True, "reason": "not run"}]
    summary = summarize(rows)
    assert summary["runs"] == 2 and summary["unreachable"] == 1 and summary["converged"] == 1
    assert summary["success_rate"] == 1.0


def test_the_summary_gives_median_and_worst_time_and_cycles_to_hold_and_their_bound() -> None:
    rows = [_row(True, 0.1, 0.1, 20.0) | {"time_to_hold_s": t, "cycles_to_hold": c, "joint_move_bound_s": b}
            for t, c, b in ((3.0, 30, 0.5), (9.0, 90, 1.0), (4.0, 40, 0.25))]
    summary = summarize(rows + [{"converged": False, "reason": "lost", "time_to_hold_s": None}])
    assert (summary["time_to_hold_s_median"], summary["time_to_hold_s_worst"]) == (4.0, 9.0)
    assert (summary["cycles_to_hold_median"], summary["cycles_to_hold_worst"]) == (40, 90)
    assert (summary["joint_move_bound_s_median"], summary["joint_move_bound_s_worst"]) == (0.5, 1.0)


def test_the_camera_bound_is_its_straight_line_at_the_gates_speed() -> None:
    assert camera_move_bound_s(np.array([0.0, 0.1, 0.5]), np.array([0.3, 0.5, 0.5]), 0.25) == pytest.approx(2.0)
    rows = [_row(True, 0.1, 0.1, 20.0) | {"camera_move_bound_s": b} for b in (1.0, 2.0, 3.5)]
    summary = summarize(rows)
    assert (summary["camera_move_bound_s_median"], summary["camera_move_bound_s_worst"]) == (2.0, 3.5)


def test_the_joint_bound_is_the_slowest_joints_travel_at_its_rated_speed() -> None:
    q0 = np.zeros(6)
    q1 = np.array([0.3, -1.2, 0.0, 0.5, 0.0, 2.0])
    rated = np.array([1.0, 2.0, 1.0, 0.25, 1.0, 4.0])
    assert joint_move_bound_s(q0, q1, rated) == 2.0  # joint 3: 0.5 rad at 0.25 rad/s; joint 1 needs 0.6 s


def test_the_sweep_believes_what_its_docstring_says_unless_told_otherwise() -> None:
    """The README's sweep spoils the calibrated plane by 40 percent and the hand-eye rotation by 5
    degrees; ``--guess-error`` and ``--hand-eye-error`` measure the loop with a user's own errors,
    and a single ``position`` believes nothing wrong unless told."""
    parser = build_parser()
    default = parser.parse_args(["sweep"])
    assert (default.guess_error, default.hand_eye_error) == (GUESS_ERROR, HAND_EYE_ERROR_DEG) == (0.4, 5.0)
    told = parser.parse_args(["sweep", "--guess-error", "0", "--hand-eye-error", "2"])
    assert (told.guess_error, told.hand_eye_error) == (0.0, 2.0)
    single = parser.parse_args(["position", "--start", "d=0.6,slant=20", "--goal", "d=0.5,slant=15"])
    assert (single.guess_error, single.hand_eye_error) == (0.0, 0.0)


def test_a_guess_error_of_one_or_more_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["sweep", "--guess-error", "1.5"])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and "--guess-error" in err and "within [0, 1)" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
