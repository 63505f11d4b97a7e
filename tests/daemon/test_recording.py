"""MCAP recordings: what the recorder writes reads back with the mcap library, schemas and all."""

from __future__ import annotations

import base64
import json
import time
from pathlib import Path

import cv2
import numpy as np
from mcap.reader import make_reader

from daemon.recording import Recorder
from protocol.messages import Event, Phase, State, Timing


def read(path: Path) -> dict[str, list[tuple[str, dict]]]:
    topics: dict[str, list[tuple[str, dict]]] = {}
    with open(path, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            topics.setdefault(channel.topic, []).append((schema.name, json.loads(message.data)))
    return topics


def test_state_events_and_images_read_back(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    recorder = Recorder(path, image_interval=0.0)
    image = np.zeros((64, 80), dtype=np.uint8)
    image[20:40, 30:50] = 200
    for i in range(5):
        timing = Timing(index=i, t=0.1 * i, period_s=0.1, compute_s=0.01, lateness_s=0.0, overruns=0)
        recorder.state(0.1 * i, State(robot_id="r", phase=Phase.IDLE, timing=timing, joint_positions=[0.0],
                                      joint_velocities=[0.0], commanded_velocities=[0.0]))
    recorder.event(0.2, Event(robot_id="r", t=0.2, kind="info", phase=Phase.IDLE, message="hello"))
    square = np.array([[30.0, 20.0], [50.0, 20.0], [50.0, 40.0], [30.0, 40.0]])
    recorder.image(0.3, image, square)
    recorder.close()
    recorder.close()  # idempotent
    topics = read(path)
    assert [m["timing"]["index"] for _, m in topics["/contour/state"]] == list(range(5))
    assert topics["/contour/event"][0][1]["message"] == "hello"
    (schema, picture), = topics["/contour/camera"]
    assert schema == "foxglove.CompressedImage" and picture["format"] == "png"
    decoded = cv2.imdecode(np.frombuffer(base64.b64decode(picture["data"]), np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == (64, 80, 3)
    assert decoded[20, 40, 1] > decoded[20, 40, 0]  # the contour drawn in green on the square's edge
    assert recorder.dropped == 0 and recorder.written == 7


def test_log_times_are_the_wall_clock_and_images_are_thinned_to_their_interval(tmp_path: Path) -> None:
    """Foxglove places messages by log time: the wall clock of the recording, not the daemon's
    clock from zero (which showed 1970); the daemon's own time stays in the messages."""
    path = tmp_path / "run.mcap"
    recorder = Recorder(path, image_interval=0.5)
    before = time.time_ns()
    image = np.zeros((32, 32), dtype=np.uint8)
    for i in range(20):  # 2 s of cycles at 10 Hz, each with a frame
        t = 0.1 * i
        timing = Timing(index=i, t=t, period_s=0.1, compute_s=0.01, lateness_s=0.0, overruns=0)
        recorder.state(t, State(robot_id="r", phase=Phase.IDLE, timing=timing, joint_positions=[0.0],
                                joint_velocities=[0.0], commanded_velocities=[0.0]))
        recorder.image(t, image, None)
    recorder.close()
    after = time.time_ns()
    with open(path, "rb") as fh:
        messages = [(channel.topic, message) for _, channel, message in make_reader(fh).iter_messages()]
    assert all(before <= message.log_time <= after for _, message in messages)
    assert [json.loads(m.data)["timing"]["t"] for topic, m in messages if topic == "/contour/state"] == \
        [0.1 * i for i in range(20)]
    assert sum(topic == "/contour/camera" for topic, _ in messages) == 4  # at 0, 0.5, 1.0, 1.5 s
