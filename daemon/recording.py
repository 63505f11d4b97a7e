"""Recording to MCAP through the Foxglove SDK: the channels of the live view, in a file.

A recording has the topics and schemas of :mod:`daemon.foxglove_view` (a live session and a file
look the same in Foxglove), with camera images as PNG at most one every ``image_interval`` s of
the daemon's clock (images are most of a recording's size). Log times are the wall clock (Unix
time, ns) when the cycle handed the message over, so Foxglove shows the day it was recorded; the
daemon's own clock, simulated or monotonic, stays in the messages (``timing.t``, ``t``).

The control loop only enqueues (:class:`~daemon.view_sink.ViewSink`); a writer thread encodes and
writes, so a slow disk never delays a cycle. A recording keeps every state and event: when its
queue is full, the oldest queued cycle that still carries a frame sheds it (counted in
:attr:`Recorder.frames_shed`), and only a queue :data:`HARD_LIMIT` times as long drops the oldest
cycles (:attr:`Recorder.dropped`). A free-running simulation outpaced the writer on a loaded
machine and lost 29 states in a row before this.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path

import foxglove

from daemon.foxglove_view import ViewOptions
from daemon.service import CycleView
from daemon.view_sink import ViewSink

log = logging.getLogger(__name__)


HARD_LIMIT = 16
"""Times the queue's size that a recording's queue may grow to, frames shed, before it drops cycles."""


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
        self.frames_shed = 0
        """Frames left out of queued cycles to keep their states (see the module docstring)."""
        self.start()

    def _make_room(self) -> None:
        if len(self._items) >= HARD_LIMIT * self.capacity:
            super()._make_room()
            return
        for i, item in enumerate(self._items):  # the oldest queued cycle that still has a frame
            if isinstance(item, CycleView) and item.image is not None:
                self._items[i] = replace(item, image=None)
                self.frames_shed += 1
                return

    def _close_sink(self) -> None:
        self._writer.close()
        log.info("recorded %d cycles and events to %s (%d dropped, %d frames shed)", self.written, self.path,
                 self.dropped, self.frames_shed)
