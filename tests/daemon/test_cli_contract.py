"""The command-line contract a new user meets: every verb described, usage errors (exit 2) found
before anything is sent, one-line errors that say what to do next, ``--json`` answers on stdout,
and Ctrl-C during ``--wait`` stopping the task it started (exit 130)."""

from __future__ import annotations

import argparse
import json
import queue
import signal
import subprocess
import time
from pathlib import Path

import pytest

from daemon.contourctl import VERBS, _follow_task
from protocol import messages as m
from protocol.messages import REQUESTS
from tests.daemonproc import BIN, contourctl, contourd, free_port


def one_line(text: str) -> str:
    lines = [line for line in text.splitlines() if line.strip() and not line.startswith("pybullet build time")]
    assert len(lines) == 1, text
    return lines[0]


def test_help_lists_every_verb_with_what_it_does() -> None:
    result = contourctl("--help")
    assert result.returncode == 0
    assert set(REQUESTS) | {"robots", "watch"} == set(VERBS)
    for verb, text in VERBS.items():
        assert any(line.split()[:1] == [verb] and text.split()[0] in line for line in result.stdout.splitlines()), verb
    assert "NAME" in contourctl("teach", "--help").stdout


@pytest.mark.parametrize("args, says", [
    (["move"], "give a configuration NAME or --joints"),
    (["move", "view1", "--joints", "0,0,0,0,0,0"], "not both"),
    (["move", "--joints", "a,b"], "--joints must be numbers"),
    (["--robot", "*", "status"], "no wildcards"),
    (["--robot", "**", "status"], "no wildcards"),
    (["--robot", "rob*", "status"], "no wildcards"),
    (["--connect", "127.0.0.1:17447", "status"], "write it as tcp/HOST:PORT"),
    (["--timeout", "-1", "status"], "positive number of seconds"),
    (["fly"], "invalid choice"),
    (["teach", "goal", "--box", "1,2,3"], "a box is X0,Y0,X1,Y1"),
    (["init", "--box", "50,50,10,90"], "needs X1 > X0"),
])
def test_usage_errors_exit_2_with_one_line_before_connecting(args: list[str], says: str) -> None:
    started = time.monotonic()
    result = contourctl("--connect", f"tcp/127.0.0.1:{free_port()}", *args, timeout=30) if "--connect" not in args \
        else contourctl(*args, timeout=30)
    assert result.returncode == 2, result.stderr
    line = one_line(result.stderr)
    assert line.startswith("contourctl: ") and says in line and line.endswith("(see contourctl --help)")
    assert time.monotonic() - started < 5.0  # nothing waited for a daemon


def test_an_unreachable_endpoint_is_one_line_with_no_source_path() -> None:
    result = contourctl("--connect", f"tcp/127.0.0.1:{free_port()}", "--timeout", "1", "status", timeout=30)
    assert result.returncode == 3
    line = one_line(result.stderr)
    assert ".rs:" not in line and "is contourd running there" in line


def test_configuration_mistakes_are_one_line_exit_78_with_the_nearest_key(tmp_path: Path) -> None:
    result = subprocess.run([str(BIN / "contourd"), "--listen", "127.0.0.1:17448"], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 78 and "is no zenoh endpoint" in one_line(result.stderr)
    typo = tmp_path / "contourd.toml"
    typo.write_text("[task]\ndurration = 5\n")
    result = subprocess.run([str(BIN / "contourd"), "--config", str(typo)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 78 and "did you mean 'duration'?" in one_line(result.stderr)


def test_a_second_daemon_on_a_busy_port_says_to_give_it_its_own_listen(tmp_path: Path) -> None:
    with contourd(tmp_path, speed=1) as first:
        result = subprocess.run([str(BIN / "contourd"), "--sim", "--listen", first.endpoint, "--data-dir",
                                 str(tmp_path / "second")], capture_output=True, text=True, timeout=90)
    assert result.returncode == 1
    line = one_line(result.stderr.splitlines()[-1])
    assert "Address already in use" in line and "--listen" in line and ".rs:" not in line


def test_json_prints_refusals_on_stdout_and_watch_writes_plain_lines_into_a_pipe(tmp_path: Path) -> None:
    with contourd(tmp_path, speed=1) as daemon:
        refused = daemon.ctl("--json", "calibrate")
        assert refused.returncode == 1
        reply = json.loads(refused.stdout)
        assert reply["ok"] is False and "no contour is tracked" in reply["error"]
        assert "calibrate refused" in one_line(refused.stderr)
        watched = daemon.ctl("watch", "--count", "3")
        assert watched.returncode == 0 and "\x1b" not in watched.stdout
        states = [line for line in watched.stdout.splitlines() if line.startswith("state ")]
        assert len(states) == 3 and all("phase idle" in s and "ms compute" in s for s in states)
        status = daemon.ctl("status")
        assert "no contour tracked" in status.stdout and "cycle" in status.stdout


def test_ctrl_c_during_wait_stops_the_task_it_started(tmp_path: Path) -> None:
    with contourd(tmp_path, speed=1) as daemon:
        assert daemon.ctl("teach", "goal", "--wait").returncode == 0
        # Ctrl-C as a terminal delivers it: a test run started in the background (nohup ... &)
        # passes SIGINT on ignored, and Python then never raises KeyboardInterrupt in the child
        waiting = subprocess.Popen([str(BIN / "contourctl"), "--connect", daemon.endpoint, "--robot", daemon.robot,
                                    "move", "view1", "--wait"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                   text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        try:
            # the move has started once the client prints the "[moving]" transition or a state in it:
            # state and event travel on two keys, and a state published before the request was taken
            # may come first (its "phase idle" summary line then)
            seen = [waiting.stderr.readline()]
            while not (seen[-1].startswith("[moving]") or "phase moving" in seen[-1]):
                assert len(seen) < 20 and seen[-1], seen
                seen.append(waiting.stderr.readline())
            waiting.send_signal(signal.SIGINT)
            out, err = waiting.communicate(timeout=30)
        finally:
            if waiting.poll() is None:  # a failed assertion above must not leave the client running
                waiting.kill()
                waiting.communicate()
        assert waiting.returncode == 130, err
        assert "interrupted: move stopped" in err.splitlines()[-1] and "Traceback" not in err
        time.sleep(0.5)
        state = daemon.ctl_json("status")["data"]["state"]
        assert state["phase"] == "idle"
        assert max(abs(v) for v in state["joint_velocities"]) < 0.01  # the arm holds still


def test_wait_outlasts_a_busy_daemon_and_says_when_one_is_gone(tmp_path: Path) -> None:
    """A daemon that publishes nothing for longer than ``--timeout`` but holds its liveliness token
    is busy (one raw frame over a 38400-baud line takes 17 s), not silent; one that is killed is."""
    budget = {"CONTOUR_LIMITS__IO_BUDGET": "5.0"}  # the pause below must not be a cycle over its budget
    with contourd(tmp_path, speed=1, env=budget) as daemon:
        assert daemon.ctl("teach", "goal", "--wait").returncode == 0

        def wait_for_move() -> subprocess.Popen[str]:
            waiting = subprocess.Popen([str(BIN / "contourctl"), "--connect", daemon.endpoint, "--robot", daemon.robot,
                                        "--timeout", "0.5", "move", "view1", "--wait"], stdout=subprocess.PIPE,
                                       stderr=subprocess.PIPE, text=True)
            deadline = time.monotonic() + 30
            while daemon.ctl_json("status")["data"]["state"]["phase"] != "moving":
                assert time.monotonic() < deadline, "the move never started"
                time.sleep(0.1)
            return waiting

        waiting = wait_for_move()
        daemon.proc.send_signal(signal.SIGSTOP)  # four times --timeout without a state
        time.sleep(2.0)
        daemon.proc.send_signal(signal.SIGCONT)
        out, err = waiting.communicate(timeout=60)
        assert waiting.returncode == 0 and "went silent" not in err, err
        assert daemon.ctl("move", "view0", "--wait").returncode == 0
        waiting = wait_for_move()
        daemon.proc.kill()
        out, err = waiting.communicate(timeout=30)
        assert waiting.returncode == 3, err
        assert "went silent" in one_line(err.splitlines()[-1]) and "Traceback" not in err


def test_wait_says_how_the_task_ended_when_the_state_comes_before_the_event(capsys: pytest.CaptureFixture[str]) -> None:
    """State and events travel on two zenoh keys: the state that says "holding" can arrive before
    the transition that says "reached: shape error ...". --wait still prints that line."""
    inbox: queue.Queue[bytes] = queue.Queue()
    state = {"phase": "positioning", "timing": {"index": 1, "compute_s": 0.01, "overruns": 0}}
    for sample in (state, {**state, "phase": "holding"},
                   {"kind": "transition", "phase": "holding", "message": "template 'goal' reached: shape error 0.05 px"}):
        inbox.put(json.dumps(sample).encode())
    args = argparse.Namespace(timeout=2.0, json=False, robot="r1")
    assert _follow_task(args, inbox, m.Reply(ok=True), ("holding",), 10.0, lambda: True) == 0
    assert "[holding] template 'goal' reached: shape error 0.05 px" in capsys.readouterr().err


def test_wait_says_what_a_step_found_without_taking_it_for_the_end(capsys: pytest.CaptureFixture[str]) -> None:
    """An info event (the mount a hand-eye check measured, with the line to keep it) is printed as it
    comes; the task still ends on the transition, not on the info's phase."""
    inbox: queue.Queue[bytes] = queue.Queue()
    state = {"phase": "calibrating", "timing": {"index": 1, "compute_s": 0.01, "overruns": 0}}
    found = "the camera mount was 4.80 deg off about (0.1, 0.9, 0.4); to keep it, [model] hand_eye = [[...]]"
    for sample in (state, {"kind": "info", "phase": "idle", "message": found},
                   {"kind": "transition", "phase": "idle", "message": "hand-eye rotation measured: 4.80 deg off"}):
        inbox.put(json.dumps(sample).encode())
    args = argparse.Namespace(timeout=2.0, json=False, robot="r1")
    assert _follow_task(args, inbox, m.Reply(ok=True), ("idle",), 10.0, lambda: True) == 0
    out, err = capsys.readouterr()
    assert f"[idle] {found}" in err and out.strip() == "hand-eye rotation measured: 4.80 deg off"


def sim(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(BIN / "python"), "-m", "sim", *args], capture_output=True, text=True, timeout=300)


def test_a_scenario_the_arm_cannot_reach_is_one_line_exit_1() -> None:
    result = sim("position", "--start", "d=0.58,slant=30", "--goal", "d=2.0,slant=15")
    assert result.returncode == 1 and result.stdout == ""
    line = one_line(result.stderr)
    assert "the arm cannot reach" in line and "d=2" in line and "Traceback" not in result.stderr


def test_a_plot_directory_that_cannot_be_made_is_a_usage_error() -> None:
    result = sim("position", "--start", "d=0.58,slant=30", "--goal", "d=0.5,slant=15", "--plot", "/dev/null/x")
    assert result.returncode == 2 and "cannot write plots into /dev/null/x" in one_line(result.stderr)


def test_a_scenario_whose_teaching_fails_reports_it_in_its_json() -> None:
    result = sim("position", "--start", "d=0.58,slant=30", "--goal", "d=0.05,slant=15", "--json")
    assert result.returncode == 1 and "Traceback" not in result.stderr
    report = json.loads(result.stdout)
    assert report["converged"] is False and report["reason"].startswith("teaching failed: no silhouette")
    assert report["phases"] == ["idle", "teaching", "idle"]
