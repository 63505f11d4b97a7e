"""MCAP recordings: what the recorder writes reads back with the mcap library, schemas and all."""

from __future__ import annotations

import base64
import time
from pathlib import Path

import cv2
import numpy as np
from mcap.reader import make_reader

from daemon.control.kinematics import default_urdf_path
from daemon.foxglove_view import ArmModel, ViewOptions
from daemon.recording import Recorder
from daemon.service import CycleView
from protocol.contour import Contour
from protocol.messages import Event, Phase, Plane, State, Timing
from tests.foxglove_messages import read, stamp_ns

SQUARE = Contour([[30.0, 20.0], [40.0, 19.0], [50.0, 20.0], [50.0, 40.0], [40.0, 41.0], [30.0, 40.0]])


def state(i: int, t: float, **fields: object) -> State:
    timing = Timing(index=i, t=t, period_s=0.1, compute_s=0.01, lateness_s=0.0, overruns=0)
    return State(robot_id="r", phase=Phase.IDLE, timing=timing, joint_positions=[0.0] * 6,
                 joint_velocities=[0.0] * 6, commanded_velocities=[0.0] * 6, **fields)


def test_state_events_images_annotations_and_transforms_read_back(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    options = ViewOptions(arm=ArmModel(default_urdf_path(), 1.0, "link6", np.eye(4)), focal_px=100.0)
    recorder = Recorder(path, image_interval=0.0, options=options)
    image = np.zeros((64, 80), dtype=np.uint8)
    image[20:40, 30:50] = 200
    stamps = []
    for i in range(5):
        stamps.append(time.time_ns())
        recorder.cycle(CycleView(stamps[-1], state(i, 0.1 * i, plane=Plane(p=0.1, q=0.0, d=0.5),
                                                   control_points=[tuple(p) for p in SQUARE.control_points.tolist()]),
                                 image if i == 3 else None, SQUARE, None, SQUARE))
    recorder.event(Event(robot_id="r", t=0.2, kind="info", phase=Phase.IDLE, message="hello"))
    recorder.close()
    recorder.close()  # idempotent
    topics = read(path)
    assert [m["timing"]["index"] for _, m in topics["/contour/state"]] == list(range(5))
    assert topics["/contour/event"][0][1]["message"] == "hello"
    (schema, picture), = topics["/contour/camera"]
    assert schema == "foxglove.CompressedImage" and picture["format"] == "png"
    assert stamp_ns(picture["timestamp"]) == stamps[3]
    decoded = cv2.imdecode(np.frombuffer(base64.b64decode(picture["data"]), np.uint8), cv2.IMREAD_GRAYSCALE)
    np.testing.assert_array_equal(decoded, image)  # PNG: the frame as it was
    (_, marks), = topics["/contour/camera/annotations"]
    points = {p["type"]: p for p in marks["points"]}
    assert [[q.get("x", 0.0), q.get("y", 0.0)] for q in points["POINTS"]["points"]] == SQUARE.control_points.tolist()
    (_, transforms), *_ = topics["/tf"]
    chain = [(t["parent_frame_id"], t["child_frame_id"]) for t in transforms["transforms"]]
    assert chain[0] == ("world", "link_base") and ("link6", "camera") in chain and ("camera", "object_plane") in chain
    assert topics["/robot_description"][0][1]["data"].startswith("<?xml")
    assert recorder.dropped == 0 and recorder.written == 6


def test_log_times_are_the_wall_clock_and_images_are_thinned_to_their_interval(tmp_path: Path) -> None:
    """Foxglove places messages by log time: the wall clock of the recording, not the daemon's
    clock from zero (which showed 1970); the daemon's own time stays in the messages."""
    path = tmp_path / "run.mcap"
    recorder = Recorder(path, image_interval=0.5)
    before = time.time_ns()
    image = np.zeros((32, 32), dtype=np.uint8)
    for i in range(20):  # 2 s of cycles at 10 Hz, each with a frame
        recorder.cycle(CycleView(time.time_ns(), state(i, 0.1 * i), image))
    recorder.close()
    after = time.time_ns()
    with open(path, "rb") as fh:
        messages = [(channel.topic, message) for _, channel, message in make_reader(fh).iter_messages()]
    assert all(before <= message.log_time <= after for _, message in messages)
    assert [t["timing"]["t"] for _, t in read(path)["/contour/state"]] == [0.1 * i for i in range(20)]
    assert sum(topic == "/contour/camera" for topic, _ in messages) == 4  # at 0, 0.5, 1.0, 1.5 s


def test_a_writer_that_falls_behind_sheds_frames_and_keeps_every_state(tmp_path: Path) -> None:
    """The writer held back (its lock taken) while 40 cycles with frames arrive in a queue of 8: the
    oldest queued frames are shed, no state is lost; only past 16 times the queue are cycles dropped."""
    path = tmp_path / "run.mcap"
    recorder = Recorder(path, image_interval=0.0, queue_size=8)
    image = np.full((64, 80), 90, dtype=np.uint8)
    with recorder._ready:  # the writer thread waits for this lock: it takes nothing meanwhile
        for i in range(40):
            recorder.cycle(CycleView(time.time_ns(), state(i, 0.1 * i), image, None, None, None))
        held = len(recorder._items)
    recorder.close()
    topics = read(path)
    assert [m["timing"]["index"] for _, m in topics["/contour/state"]] == list(range(40))
    assert held == 40 and recorder.dropped == 0 and recorder.frames_shed == 32
    assert len(topics["/contour/camera"]) == 8  # the newest frames, written

    recorder = Recorder(tmp_path / "long.mcap", image_interval=0.0, queue_size=2)
    with recorder._ready:
        for i in range(40):
            recorder.cycle(CycleView(time.time_ns(), state(i, 0.1 * i), None, None, None, None))
    recorder.close()
    assert recorder.dropped == 40 - 16 * 2
