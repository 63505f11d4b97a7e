"""The ``opencv`` frame grabber: a V4L2/USB camera or a video file through ``cv2.VideoCapture``.

A camera of this kind delivers whole images and searches no edges, so the daemon's ``search_edges``
runs the shared kernel on its frames (in :class:`~drivers.base.FrameGrabber`). Colour images are
converted to mono8 (``cv2.COLOR_BGR2GRAY``); nothing is resized: a source whose images are not the
declared size is refused at configure time, and a frame of another size later is a fault.

Options (``[frame_grabber.options]``): ``source``, a device index (``0``, or ``"0"``) or a file
path; ``width``, ``height`` (pixels), asked of a camera and checked against what it delivers, or
taken from the source when left out; ``loop`` (a file starts over at its end instead of failing);
``frame_rate`` (Hz) at which a file is played like a camera, by default the file's own rate (0: as
fast as frames are asked for); ``timeout`` (s) for any call.

Timing: ``VideoCapture.read`` blocks, so it runs in ``asyncio.to_thread``; a read that the timeout
cuts off still owns the capture until it returns, and a ``close()`` meanwhile leaves the release to
that thread (releasing a capture another thread reads from is not safe). A camera frame is stamped
with the driver's clock when ``grab()`` returns. A file has no exposure moments of its own: its
frames are exposed on the driver's clock every ``1 / frame_rate`` s, waiting on the clock for the
next one like a triggered camera, so timestamps strictly increase on a virtual clock too.
"""

from __future__ import annotations

import asyncio
import math
import threading
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from drivers.base import FrameGrabber, FrameGrabberCapabilities, PixelFormat
from drivers.clock import Clock
from drivers.errors import (
    DriverConfigError,
    DriverConnectionError,
    DriverError,
    DriverStateError,
    DriverTimeoutError,
)


class _Capture:
    """A ``cv2.VideoCapture`` that one thread at a time reads and that is released exactly once,
    by whoever lets go of it last (see the module docstring)."""

    def __init__(self, capture: cv2.VideoCapture) -> None:
        self._capture = capture
        self._lock = threading.Lock()
        self._reading = False
        self._released = False

    def read(self, clock: Clock, rewind: bool) -> tuple[NDArray[np.uint8] | None, float]:
        """One frame and the clock time at which ``grab()`` returned (None at the end of a file;
        a file with ``rewind`` starts over once)."""
        with self._lock:
            if self._released:
                raise DriverConnectionError("OpenCvFrameGrabber: the capture was released")
            if self._reading:  # a read the timeout gave up on still blocks in the capture
                raise DriverTimeoutError("OpenCvFrameGrabber: the previous read still blocks in the capture")
            self._reading = True
        try:
            ok = self._capture.grab()
            if not ok and rewind:
                self._capture.set(cv2.CAP_PROP_POS_FRAMES, 0)
                ok = self._capture.grab()
            t = clock.now()
            ok, image = self._capture.retrieve() if ok else (False, None)
            return (image if ok else None), t
        finally:
            with self._lock:
                self._reading = False
                if self._released:
                    self._capture.release()

    def get(self, prop: int) -> float:
        """A property of the capture (``cv2.CAP_PROP_*``), read while nobody reads frames."""
        with self._lock:
            return float(self._capture.get(prop))

    def release(self) -> None:
        """Release now, or leave it to the thread still reading."""
        with self._lock:
            if self._released:
                return
            self._released = True
            if not self._reading:
                self._capture.release()


class OpenCvFrameGrabber(FrameGrabber):
    """Full mono8 frames from a camera or a video file (see the module docstring for the options)."""

    def __init__(
        self,
        *,
        clock: Clock,
        source: int | str = 0,
        width: int | None = None,
        height: int | None = None,
        loop: bool = False,
        frame_rate: float | None = None,
        timeout: float = 1.0,
    ) -> None:
        super().__init__(clock=clock, timeout=timeout)
        if isinstance(source, str) and source.isdigit():
            source = int(source)
        if not isinstance(source, (int, str)) or isinstance(source, bool):
            raise DriverConfigError(f"source must be a device index or a file path, got {source!r}")
        if (width is None) != (height is None):
            raise DriverConfigError("give both width and height, or neither")
        if frame_rate is not None and not (math.isfinite(frame_rate) and frame_rate >= 0):
            raise DriverConfigError(f"frame_rate must be >= 0 Hz, got {frame_rate}")
        self.source = source
        self.loop = bool(loop)
        self._frame_rate = frame_rate
        self._size = None if width is None or height is None else (int(width), int(height))
        self._capabilities = None if self._size is None else self._declare(*self._size)
        self._capture: _Capture | None = None
        self._period = 0.0  # s between a file's exposures; 0 for a camera
        self._last_exposure: float | None = None

    @property
    def is_file(self) -> bool:
        return isinstance(self.source, str)

    @property
    def capabilities(self) -> FrameGrabberCapabilities:
        if self._capabilities is None:
            raise DriverStateError("OpenCvFrameGrabber: the image size is read from the source by configure()")
        return self._capabilities

    @staticmethod
    def _declare(width: int, height: int) -> FrameGrabberCapabilities:
        return FrameGrabberCapabilities(width=width, height=height, full_frames=True, onboard_edge_search=False,
                                        pixel_format=PixelFormat.MONO8)

    async def _on_configure(self) -> None:
        self._release()
        self._last_exposure = None
        capture = await asyncio.to_thread(self._open)
        self._capture = capture
        width = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH))
        height = int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if self._size is not None and (width, height) != self._size:
            raise DriverConfigError(f"OpenCvFrameGrabber: {self.source!r} delivers {width}x{height}, "
                                    f"configured {self._size[0]}x{self._size[1]}")
        self._capabilities = self._declare(width, height)
        if self.is_file:
            rate = self._frame_rate if self._frame_rate is not None else capture.get(cv2.CAP_PROP_FPS)
            self._period = 1.0 / rate if rate and math.isfinite(rate) and rate > 0 else 0.0

    def _open(self) -> _Capture:
        if self.is_file and not Path(str(self.source)).is_file():
            raise FileNotFoundError(f"no video file {self.source!r}")
        capture = cv2.VideoCapture(self.source)
        if not capture.isOpened():
            capture.release()
            raise DriverConnectionError(f"OpenCvFrameGrabber: cannot open {self.source!r}")
        if self._size is not None and not self.is_file:
            capture.set(cv2.CAP_PROP_FRAME_WIDTH, self._size[0])
            capture.set(cv2.CAP_PROP_FRAME_HEIGHT, self._size[1])
        return _Capture(capture)

    def _release(self) -> None:
        if self._capture is not None:
            self._capture.release()
            self._capture = None

    def _on_close(self) -> None:
        self._release()

    async def _read_frame(self) -> tuple[NDArray[np.uint8], float]:
        capture = self._capture
        if capture is None:
            raise DriverConnectionError("OpenCvFrameGrabber: not open")
        exposure: float | None = None
        if self._period > 0:
            exposure = self.clock.now()
            if self._last_exposure is not None:
                exposure = max(exposure, self._last_exposure + self._period)
            await self.clock.sleep_until(exposure)
        image, grabbed = await asyncio.to_thread(capture.read, self.clock, self.is_file and self.loop)
        if image is None:
            what = "the end of the file" if self.is_file else "no frame from the camera"
            raise DriverConnectionError(f"OpenCvFrameGrabber: {what} ({self.source!r})")
        t = grabbed if exposure is None else exposure
        self._last_exposure = t
        return _mono8(image), t


def _mono8(image: NDArray) -> NDArray[np.uint8]:
    """A capture's image as one grey byte per pixel."""
    if image.dtype != np.uint8:
        raise DriverError(f"OpenCvFrameGrabber: the source delivers {image.dtype} pixels, not 8-bit")
    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.ndim == 3 and image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
    if image.ndim == 3 and image.shape[2] == 1:
        return image[:, :, 0]
    raise DriverError(f"OpenCvFrameGrabber: cannot convert an image of shape {image.shape} to mono8")
