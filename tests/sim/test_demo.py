"""``python -m sim demo`` with the live view and a recording: the file opens with the mcap reader and
holds the live view's channels, schema names and all, and the run it shows is the demo's."""

from __future__ import annotations

import asyncio
from pathlib import Path

import foxglove

from daemon.foxglove_view import ViewChannels
from protocol.views import ViewSpec
from sim.demo import run_demo
from sim.loopback import free_port
from tests.foxglove_messages import read


def test_the_recording_of_a_live_demo_has_the_live_view_s_channels(tmp_path: Path) -> None:
    recording, port, said = tmp_path / "demo.mcap", free_port(), []
    report = asyncio.run(run_demo(ViewSpec.parse("d=0.55,slant=25,tilt=30,roll=8"),
                                  ViewSpec.parse("d=0.5,slant=15,tilt=0,roll=0"), speed=0.0, say=said.append,
                                  live=f"127.0.0.1:{port}", record=recording))
    assert report["converged"] and any(f"ws://127.0.0.1:{port}" in line for line in said)
    topics = read(recording)
    assert {topic: messages[0][0] for topic, messages in topics.items()} == ViewChannels(foxglove.Context()).topics()
    states = [state for _, state in topics["/contour/state"]]
    assert [s["timing"]["index"] for s in states] == list(range(len(states)))  # not one cycle dropped
    assert len(states) >= report["cycles"] and states[report["cycles"] - 1]["phase"] == "holding"  # when it said so
    # the time to hold it prints is the recorded states' own, from the position request's first cycle
    phases = [s["phase"] for s in states]
    last_idle = max(i for i, phase in enumerate(phases[: phases.index("holding")]) if phase == "idle")
    recorded = states[phases.index("holding")]["timing"]["t"] - states[last_idle + 1]["timing"]["t"]
    assert abs(report["time_to_hold_s"] - recorded) <= 0.1 + 1e-9
