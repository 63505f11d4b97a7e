"""``contourd --sim`` as a subprocess on a free loopback port, driven only through ``contourctl`` and,
for payloads contourctl would never send, through the zenoh API; systemd's side of the notify
protocol is a socket the test listens on."""

from __future__ import annotations

import json
import re
import signal
import statistics
import subprocess
import threading
import time
from pathlib import Path

import zenoh

from protocol import messages as m
from tests.daemonproc import BIN, contourctl, contourd, free_port
from tests.foxglove_messages import read


def client(endpoint: str) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("client"))
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


class StateLog:
    """Every state and event of a robot, as received."""

    def __init__(self, session: zenoh.Session, robot: str) -> None:
        self.states: list[dict] = []
        self.events: list[dict] = []
        self._lock = threading.Lock()
        self._subs = [session.declare_subscriber(m.state_key(robot), self._state),
                      session.declare_subscriber(m.event_key(robot), self._event)]

    def _state(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.states.append(json.loads(sample.payload.to_bytes()))

    def _event(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.events.append(json.loads(sample.payload.to_bytes()))

    def wait(self, condition, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if condition(self):
                    return
            time.sleep(0.02)
        raise AssertionError(f"not within {timeout} s; last state phase "
                             f"{self.states[-1]['phase'] if self.states else None}")

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


def test_teach_move_away_and_position_with_wait_reaches_holding(tmp_path: Path) -> None:
    with contourd(tmp_path, speed=0) as daemon:
        assert daemon.ctl("teach", "goal", "--wait").returncode == 0
        assert daemon.ctl("templates").stdout.split() == ["goal"]
        moved = daemon.ctl("move", "view1", "--wait")
        assert moved.returncode == 0, moved.stderr
        # a plan of 30 s: contourctl prints progress once a wall second, and free-running, a plan of
        # 10 s with the short calibration ends within one
        result = daemon.ctl("--json", "position", "goal", "--duration", "30", "--wait")
        assert result.returncode == 0, result.stderr
        assert "progress" in result.stderr  # it said how it went on the way
        assert "[holding]" in result.stderr
        status = daemon.ctl_json("status")["data"]
        assert status["state"]["phase"] == "holding" and status["template"] == "goal"
        reached = re.search(r"\[holding\] .* reached: shape error ([0-9.]+) px", result.stderr)
        assert reached is not None and float(reached.group(1)) < 0.1, result.stderr  # the window mean it met
    # the template survives a restart
    with contourd(tmp_path, speed=0) as daemon:
        assert daemon.ctl("templates").stdout.split() == ["goal"]


def test_bad_requests_get_error_replies_while_the_cycle_rate_holds(tmp_path: Path) -> None:
    with contourd(tmp_path, speed=1) as daemon:
        session = client(daemon.endpoint)
        log = StateLog(session, daemon.robot)
        try:
            log.wait(lambda s: len(s.states) >= 20)
            first = len(log.states)
            bad = [("teach", b"{broken"), ("teach", b'{"name": 12}'), ("teach", b'{"name": "x", "extra": 1}'),
                   ("launch", b"{}"), ("position", b'{"goal": "d=9,slant=10"}'),
                   ("position", b'{"goal": "d=0.5,slant=89"}'), ("move", b'{"joints": ["a"]}'),
                   ("position", b"\xff\xfe"), ("config", b"[1, 2]")]
            for _ in range(5):
                for verb, payload in bad:
                    replies = list(session.get(m.command_key(daemon.robot, verb), payload=payload, timeout=5.0))
                    assert len(replies) == 1 and replies[0].err is not None, (verb, payload)
                    answer = m.Reply.model_validate_json(replies[0].err.payload.to_bytes())
                    assert not answer.ok and answer.error, (verb, answer)
            refused = daemon.ctl("position", "d=3,slant=10")
            assert refused.returncode == 1 and refused.stderr.count("\n") == 1
            assert "goal distance 3.0 m outside" in refused.stderr
            time.sleep(1.0)
            during = log.states[first:]
            periods = [s["timing"]["period_s"] for s in during]
            assert len(during) >= 10
            assert abs(statistics.median(periods) - 0.1) < 0.005, periods
            assert max(periods) < 0.2, periods  # no cycle skipped
            indices = [s["timing"]["index"] for s in during]
            assert indices == list(range(indices[0], indices[0] + len(indices)))  # none missing
            assert {s["phase"] for s in during} == {"idle"}
            assert sum(e["kind"] == "refused" for e in log.events) == 5 * len(bad) + 1
        finally:
            log.close()
            session.close()


def test_sigterm_during_motion_stops_the_arm_and_exits_within_a_second(tmp_path: Path) -> None:
    """Also records the run: the MCAP file is complete after the signal, every frame taught on in it
    when images are recorded at the loop's rate."""
    recording = tmp_path / "run.mcap"
    with contourd(tmp_path, "--record", str(recording), speed=1, watchdog_usec=400_000,
                  env={"CONTOUR_RECORD_IMAGE_HZ": "10"}) as daemon:
        session = client(daemon.endpoint)
        log = StateLog(session, daemon.robot)
        try:
            assert daemon.ctl("teach", "here", "--wait").returncode == 0
            assert daemon.ctl("move", "view1").returncode == 0
            log.wait(lambda s: s.states and s.states[-1]["phase"] == "moving"
                     and max(map(abs, s.states[-1]["commanded_velocities"])) > 0.05)
            ready = daemon.notify.wait_for("READY=1", 0.0)
            pings = daemon.notify.wait_for("WATCHDOG=1", 2.0)
            assert pings > ready
            took = daemon.terminate()
            assert took < 1.0 and daemon.proc.returncode == 0
            log.wait(lambda s: any("zero velocity sent to the arm" in e["message"] for e in s.events), 2.0)
            daemon.notify.wait_for("STOPPING=1", 1.0)
        finally:
            log.close()
            session.close()
    watchdog = [t for t, msg in daemon.notify.messages if "WATCHDOG=1" in msg.splitlines()]
    gaps = [b - a for a, b in zip(watchdog, watchdog[1:])]
    assert gaps and max(gaps) < 0.4  # half the watchdog period, from the loop itself
    assert any(msg.startswith("STATUS=") or "\nSTATUS=" in msg for _, msg in daemon.notify.messages)
    topics = read(recording)
    assert len(topics["/contour/state"]) > 10 and len(topics["/contour/camera"]) >= 16  # the frames taught on
    assert [e["phase"] for _, e in topics["/contour/event"] if e["kind"] == "transition"][:3] == \
        ["teaching", "idle", "moving"]


def test_sighup_applies_what_can_change_live_and_says_what_needs_a_restart(tmp_path: Path) -> None:
    path = tmp_path / "contourd.toml"
    path.write_text("[task]\nduration = 20\n")
    with contourd(tmp_path, "--config", str(path), speed=1) as daemon:
        session = client(daemon.endpoint)
        log = StateLog(session, daemon.robot)
        try:
            # the reload event is published once: the subscription must reach the daemon first (on a
            # loaded machine that took longer than the 5 s the event was then waited for)
            log.wait(lambda s: bool(s.states), 30.0)
            path.write_text("rate_hz = 20\n[task]\nduration = 12\n")
            daemon.proc.send_signal(signal.SIGHUP)
            log.wait(lambda s: any(e["kind"] == "reload" for e in s.events), 5.0)
            message = next(e["message"] for e in log.events if e["kind"] == "reload")
            assert "applied: task" in message and "need a restart, unchanged: rate_hz" in message
            assert daemon.ctl_json("config", "get", "task.duration")["data"]["value"] == 12.0
            assert daemon.ctl_json("config", "get", "rate_hz")["data"]["value"] == 10.0
            daemon.notify.wait_for("RELOADING=1", 2.0)
            path.write_text("[task]\nduration = -5\n")
            daemon.proc.send_signal(signal.SIGHUP)
            time.sleep(0.5)
            assert daemon.ctl_json("config", "get", "task.duration")["data"]["value"] == 12.0  # refused: unchanged
        finally:
            log.close()
            session.close()


def test_a_refused_configuration_names_the_field_and_the_daemon_does_not_start(tmp_path: Path) -> None:
    bad = tmp_path / "contourd.toml"
    bad.write_text('robot_id = "a/b"\n[task]\nduration = 0\n[zenoh]\nmode = "tower"\n')
    result = subprocess.run([str(BIN / "contourd"), "--config", str(bad)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 78
    for field, value in (("robot_id", "'a/b'"), ("task.duration", "0"), ("zenoh.mode", "'tower'")):
        assert any(line.count(field) and value in line for line in result.stderr.splitlines()), result.stderr


def test_contourctl_says_unreachable_when_nobody_answers() -> None:
    result = contourctl("--connect", f"tcp/127.0.0.1:{free_port()}", "--timeout", "1", "status", timeout=30)
    assert result.returncode == 3 and "contourctl:" in result.stderr


def test_a_fleet_behind_a_router_is_listed_and_commanded_by_id(tmp_path: Path) -> None:
    port = free_port()
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("router"))
    config.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    config.insert_json5("scouting/multicast/enabled", "false")
    router = zenoh.open(config)
    endpoint = f"tcp/127.0.0.1:{port}"
    try:
        with contourd(tmp_path, "--connect", endpoint, robot="left") as left, \
                contourd(tmp_path, "--connect", endpoint, robot="right") as right:
            deadline = time.monotonic() + 20
            while True:
                listed = contourctl("--connect", endpoint, "robots")
                if listed.stdout.split() == ["left", "right"] or time.monotonic() > deadline:
                    break
                time.sleep(0.5)
            assert listed.stdout.split() == ["left", "right"], listed.stdout + listed.stderr
            assert left.ctl("move", "view1", "--wait", connect=endpoint).returncode == 0
            left_status = left.ctl_json("status", connect=endpoint)
            right_status = right.ctl_json("status", connect=endpoint)
            assert left_status["data"]["state"]["robot_id"] == "left"
            assert right_status["data"]["state"]["robot_id"] == "right"
            moved = [abs(a - b) for a, b in zip(left_status["data"]["state"]["joint_positions"],
                                                right_status["data"]["state"]["joint_positions"])]
            assert max(moved) > 0.05  # only the robot commanded moved
    finally:
        router.close()
