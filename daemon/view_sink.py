"""A sink of the view (a recording, the live server): the loop hands it cycles, a thread of its own logs them.

The control loop only appends to a bounded queue: it never encodes, never writes, never waits for a
disk or a viewer. When the queue is full the oldest item is dropped and counted (:attr:`ViewSink.dropped`),
so what a slow consumer sees is the newest; a cycle is never delayed. The thread turns each item into
Foxglove messages (:class:`~daemon.foxglove_view.ViewPainter`) on the sink's own context.
"""

from __future__ import annotations

import abc
import logging
import threading
import time
from collections import deque

import foxglove

from daemon.foxglove_view import ViewChannels, ViewOptions, ViewPainter
from daemon.service import CycleView
from protocol import messages as m

log = logging.getLogger(__name__)

_Item = CycleView | tuple[int, m.Event]


class ViewSink(abc.ABC):
    """The queue and the thread; a subclass opens its Foxglove sink on :attr:`context` before
    :meth:`start`, and closes it in :meth:`_close_sink`."""

    def __init__(self, name: str, capacity: int, options: ViewOptions) -> None:
        self.context = foxglove.Context()
        self.channels = ViewChannels(self.context)
        self.capacity = capacity
        self.painter = ViewPainter(self.channels, options)
        self.dropped = 0
        """Items the queue dropped because the thread had not taken them yet."""
        self.written = 0
        self._items: deque[_Item] = deque()
        self._ready = threading.Condition()
        self._closing = False
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def cycle(self, view: CycleView) -> None:
        """For the loop: hand over a cycle (never blocks)."""
        self._put(view)

    def event(self, event: m.Event) -> None:
        """For the loop: hand over an event (never blocks)."""
        self._put((time.time_ns(), event))

    def _put(self, item: _Item) -> None:
        with self._ready:
            if self._closing:
                return
            if len(self._items) >= self.capacity:
                self._make_room()
            self._items.append(item)
            self._ready.notify()

    def _make_room(self) -> None:
        """The queue is full (the lock is held): drop the oldest item, for a viewer wants the newest."""
        self._items.popleft()
        self.dropped += 1

    def _run(self) -> None:
        while True:
            with self._ready:
                while not self._items and not self._closing:
                    self._ready.wait()
                if not self._items:
                    return
                item = self._items.popleft()
            try:
                if isinstance(item, CycleView):
                    self.painter.cycle(item)
                else:
                    self.painter.event(*item)
                self.written += 1
            except Exception:  # a viewer's problem must never take the daemon down
                log.exception("%s: cannot log a %s", self._thread.name, type(item).__name__)

    def close(self) -> None:
        """Log what is queued, then close the sink; idempotent."""
        if self._closed:
            return
        self._closed = True
        with self._ready:
            self._closing = True
            self._ready.notify()
        if self._thread.is_alive():
            self._thread.join(timeout=10.0)
        self._close_sink()

    @abc.abstractmethod
    def _close_sink(self) -> None:
        """Finish and close the Foxglove sink (the thread has stopped)."""
