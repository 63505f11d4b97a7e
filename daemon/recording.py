"""Recording to MCAP through the Foxglove SDK: the channels of the live view, in a file.

A recording has the topics and schemas of :mod:`daemon.foxglove_view` (a live session and a file
look the same in Foxglove), with camera images as PNG at most one every ``image_interval`` s of
the daemon's clock (images are most of a recording's size). Log times are the wall clock (Unix
time, ns) when the cycle handed the message over, so Foxglove shows the day it was recorded; the
daemon's own clock, simulated or monotonic, stays in the messages (``timing.t``, ``t``).

The control loop only enqueues (:class:`~daemon.view_sink.ViewSink`: a full queue drops the oldest
message and counts it in :attr:`Recorder.dropped`); a writer thread encodes and writes, so a slow
disk never delays a cycle.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path

import foxglove

from daemon.foxglove_view import ViewOptions
from daemon.view_sink import ViewSink

log = logging.getLogger(__name__)


class Recorder(ViewSink):
    """An MCAP file being written by a background thread (``close()`` finishes it)."""

    def __init__(self, path: Path, image_interval: float | None = 0.5, queue_size: int = 512,
                 options: ViewOptions | None = None) -> None:
        """``image_interval`` (s): the least time between two recorded images; None records none.
        ``options``: the arm and camera to show (none by default: no 3D arm)."""
        super().__init__("mcap-writer", queue_size, replace(options or ViewOptions(), image_interval=image_interval,
                                                            image_format="png"))
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = foxglove.open_mcap(self.path, allow_overwrite=True, context=self.context)
        self.start()

    def _close_sink(self) -> None:
        self._writer.close()
        log.info("recorded %d cycles and events to %s (%d dropped)", self.written, self.path, self.dropped)
