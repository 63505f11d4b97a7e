"""Recording to MCAP, which Foxglove opens: state, events, and camera images with the contour drawn.

Topics (JSON messages, each channel with its JSON schema):

- ``/contour/state``: :class:`protocol.messages.State`, every cycle;
- ``/contour/event``: :class:`protocol.messages.Event`;
- ``/contour/camera``: ``foxglove.CompressedImage`` (PNG) with the tracked contour drawn in green,
  from the cycles that had a frame (a host-side edge search, teaching, initializing), at most one
  every ``image_interval`` s of the daemon's clock (images are most of a recording's size).

The control loop only enqueues (never waits: a full queue drops the message and counts it in
:attr:`Recorder.dropped`); a writer thread encodes images and writes, so a slow disk never
delays a cycle. Log and publish times are the wall clock (Unix time, ns) when the cycle handed the
message over, so Foxglove shows the day it was recorded; the daemon's own clock, simulated or
monotonic, stays in the messages (``timing.t``, ``t``).
"""

from __future__ import annotations

import base64
import json
import logging
import queue
import threading
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from mcap.writer import Writer
from numpy.typing import NDArray

from protocol.messages import Event, State

log = logging.getLogger(__name__)

IMAGE_SCHEMA = {
    "title": "foxglove.CompressedImage",
    "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string"},
    },
}

_STOP = object()


class Recorder:
    """An MCAP file being written by a background thread (``close()`` finishes it)."""

    def __init__(self, path: Path, image_interval: float | None = 0.5, queue_size: int = 512) -> None:
        """``image_interval`` (s): the least time between two recorded images; None records none."""
        self.path = Path(path)
        self.image_interval = image_interval
        self._last_image: float | None = None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file)
        self._writer.start(profile="", library="contourservo")
        self._channels: dict[str, int] = {}
        for topic, name, schema in (("/contour/state", "contourservo.State", State.model_json_schema()),
                                    ("/contour/event", "contourservo.Event", Event.model_json_schema()),
                                    ("/contour/camera", "foxglove.CompressedImage", IMAGE_SCHEMA)):
            schema_id = self._writer.register_schema(name, "jsonschema", json.dumps(schema).encode())
            self._channels[topic] = self._writer.register_channel(topic, "json", schema_id)
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=queue_size)
        self.dropped = 0
        self.written = 0
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()

    def state(self, t: float, state: State) -> None:
        self._put(("/contour/state", t, state.model_dump_json().encode()))

    def event(self, t: float, event: Event) -> None:
        self._put(("/contour/event", t, event.model_dump_json().encode()))

    def image(self, t: float, image: NDArray[np.uint8], contour: NDArray[np.float64] | None) -> None:
        if self.image_interval is None or (self._last_image is not None
                                           and t - self._last_image < self.image_interval - 1e-6):  # 0.7 - 0.6 < 0.1
            return
        self._last_image = t
        self._put(("/contour/camera", t, (image, contour)))

    def _put(self, item: tuple[str, float, Any]) -> None:
        try:
            self._queue.put_nowait((*item, time.time_ns()))
        except queue.Full:
            self.dropped += 1

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            topic, t, data, wall_ns = item
            try:
                if topic == "/contour/camera":
                    data = _image_message(wall_ns, *data)
                self._writer.add_message(self._channels[topic], log_time=wall_ns, data=data, publish_time=wall_ns)
                self.written += 1
            except Exception:  # a recording problem must never take the daemon down
                log.exception("recording: cannot write a %s message", topic)

    def close(self) -> None:
        """Write what is queued, finish the file (its summary and index), close it; idempotent."""
        if self._file.closed:
            return
        self._queue.put(_STOP)
        self._thread.join(timeout=10.0)
        self._writer.finish()
        self._file.close()
        log.info("recorded %d messages to %s (%d dropped)", self.written, self.path, self.dropped)


def _image_message(wall_ns: int, image: NDArray[np.uint8], contour: NDArray[np.float64] | None) -> bytes:
    canvas = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if contour is not None:
        pts = np.round(contour * 16).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(canvas, [pts], isClosed=True, color=(0, 255, 0), thickness=1, lineType=cv2.LINE_AA, shift=4)
    ok, png = cv2.imencode(".png", canvas)
    if not ok:
        raise ValueError("PNG encoding failed")
    sec, nsec = divmod(wall_ns, 1_000_000_000)
    return json.dumps({"timestamp": {"sec": sec, "nsec": nsec}, "frame_id": "camera",
                       "data": base64.b64encode(png.tobytes()).decode(), "format": "png"}).encode()
