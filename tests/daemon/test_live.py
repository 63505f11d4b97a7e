"""``contourd --sim --live`` as a process, watched as Foxglove watches it: over the Foxglove
WebSocket protocol on 127.0.0.1, the advertised channels, and one cycle's image, annotations,
transforms and state, which must agree with each other."""

from __future__ import annotations

import base64
import json
import math
import re
import socket
import subprocess
from collections import defaultdict
from pathlib import Path

import cv2
import foxglove
import numpy as np
import pytest

from daemon.control.kinematics import default_urdf_path
from daemon.foxglove_view import INVARIANTS, TWIST, ArmModel, ViewChannels, ViewOptions
from daemon.live import LiveServer
from protocol.config import Live
from tests.daemonproc import BIN, contourd, free_port
from tests.foxglove_client import Received, viewer
from tests.foxglove_messages import read, stamp_ns

VIEW = ViewChannels(foxglove.Context()).topics()
"""Topic -> schema name of every channel of the view, as the recording and the live server make them."""
SHOWN = ["/contour/camera", "/contour/camera/annotations", "/contour/camera/calibration", "/tf", "/contour/state"]
"""What the test subscribes to."""


def test_a_viewer_sees_one_cycle_the_same_in_image_annotations_transforms_and_state(tmp_path: Path) -> None:
    port = free_port()
    recording = tmp_path / "run.mcap"
    with contourd(tmp_path, "--live", f"127.0.0.1:{port}", "--record", str(recording)) as daemon:
        assert daemon.ctl("teach", "here", "--wait").returncode == 0  # locked on: every cycle has a frame
        with viewer(port) as view:
            channels = view.wait_for_channels(set(VIEW))
            assert {topic: c.schema_name for topic, c in channels.items()} == VIEW
            view.subscribe(SHOWN)
            by_time: dict[int, dict[str, Received]] = defaultdict(dict)
            complete: dict[str, Received] | None = None
            while complete is None:
                got = view.receive(10.0)
                assert got is not None, "no message from the live view within 10 s"
                by_time[got.log_time][got.topic] = got
                if set(SHOWN) <= by_time[got.log_time].keys():
                    complete = by_time[got.log_time]
    stamp = next(iter(complete.values())).log_time
    state = complete["/contour/state"].message
    image = complete["/contour/camera"].message
    marks = complete["/contour/camera/annotations"].message
    calibration = complete["/contour/camera/calibration"].message
    assert stamp_ns(image["timestamp"]) == stamp_ns(marks["timestamp"]) == stamp_ns(calibration["timestamp"]) == stamp
    picture = cv2.imdecode(np.frombuffer(base64.b64decode(image["data"]), np.uint8), cv2.IMREAD_GRAYSCALE)
    assert image["format"] == "jpeg" and picture.shape == (calibration["height"], calibration["width"])
    control_points = next(p for p in marks["points"] if p["type"] == "POINTS")["points"]
    np.testing.assert_allclose([[p.get("x", 0.0), p.get("y", 0.0)] for p in control_points],
                               state["control_points"], atol=1e-9)  # the cycle's own contour, to the last bit
    transforms = {t["child_frame_id"]: t for t in complete["/tf"].message["transforms"]}
    assert {t["parent_frame_id"] for t in transforms.values()} >= {"world", "link_base", "link6"}
    assert transforms["camera"]["parent_frame_id"] == "link6"
    rotation = transforms["link1"]["rotation"]  # joint 1 turns link1 about the base's z axis
    turned = 2.0 * math.atan2(rotation.get("z", 0.0), rotation.get("w", 0.0))
    assert turned == pytest.approx(state["joint_positions"][0], abs=1e-6)
    recorded = read(recording)
    assert {topic: recorded[topic][0][0] for topic in recorded} == {
        topic: channels[topic].schema_name for topic in recorded}  # the file holds the live view's channels
    assert set(recorded) >= set(SHOWN) | {"/contour/event", "/robot_description"}


def test_a_bad_live_address_is_a_configuration_error_and_a_taken_port_a_start_failure(tmp_path: Path) -> None:
    refused = subprocess.run([str(BIN / "contourd"), "--sim", "--live", "127.0.0.1"], capture_output=True, check=False,
                             text=True, timeout=60)
    assert refused.returncode == 78 and refused.stderr.count("\n") == 1 and "live.address" in refused.stderr
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        failed = subprocess.run([str(BIN / "contourd"), "--sim", "--live", f"127.0.0.1:{port}", "--listen",
                                 f"tcp/127.0.0.1:{free_port()}", "--data-dir", str(tmp_path)],
                                capture_output=True, check=False, text=True, timeout=60)
    assert failed.returncode == 1 and f"live view: cannot listen on 127.0.0.1:{port}" in failed.stderr


def test_the_foxglove_layout_in_deploy_shows_only_channels_the_view_has() -> None:
    """Every topic the layout's panels name is a channel of the view (a renamed topic shows nothing)."""
    layout = json.loads((Path(__file__).parents[2] / "deploy" / "contourservo.foxglove-layout.json").read_text())
    named = set()
    for panel in layout["configById"].values():
        image = panel.get("imageMode", {})
        named |= {image[k] for k in ("imageTopic", "calibrationTopic") if k in image} | set(image.get("annotations", {}))
        named |= set(panel.get("topics", {})) | {p["value"].split(".")[0] for p in panel.get("paths", [])}
        named |= {panel["topicPath"]} if "topicPath" in panel else set()
    assert named and named <= VIEW.keys(), named - VIEW.keys()
    paths = {p["value"] for panel in layout["configById"].values() for p in panel.get("paths", [])}
    assert {f"/contour/invariants.measured.{name}" for name in INVARIANTS} <= paths
    assert {f"/contour/twist.{name}" for name in TWIST} <= paths


def test_the_urdf_s_meshes_are_served_as_assets_and_nothing_outside_its_directory() -> None:
    """What the 3D panel fetches to draw the arm live: the meshes the URDF names, by the URDF's own URIs."""
    urdf = default_urdf_path()
    port = free_port()
    server = LiveServer(Live(enabled=True, address=f"127.0.0.1:{port}"),
                        ViewOptions(arm=ArmModel(urdf, 1.0, "link6", np.eye(4))))
    try:
        with viewer(port) as view:
            view.wait_for_channels({"/robot_description"})
            assert "assets" in view.capabilities
            mesh = re.search(r'filename="(package://[^"]+\.stl)"', urdf.read_text()).group(1)
            assert view.fetch_asset(mesh) == (urdf.parent / mesh.removeprefix("package://")).read_bytes()
            assert view.fetch_asset("package://../../../../../../etc/hostname") is None
    finally:
        server.close()
