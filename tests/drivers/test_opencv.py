"""The ``opencv`` frame grabber on a video file the test writes: the images it delivers against the
ones written, its timestamps on the clock, the end of the file, and its refusals."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

from drivers.base import LifecycleState
from drivers.clock import MonotonicClock, VirtualClock
from drivers.errors import DriverConfigError, DriverConnectionError
from drivers.opencv import OpenCvFrameGrabber
from drivers.registry import get_frame_grabber_class
from tests.videos import FPS, HEIGHT, WIDTH, write_disc_video

FRAMES = 12
JPEG_ERROR = 3.0
"""Grey levels: mean absolute difference an MJPG round trip leaves on these frames (quality 95)."""


@pytest.fixture(scope="module")
def video(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[np.ndarray]]:
    path = tmp_path_factory.mktemp("video") / "disc.avi"
    return path, write_disc_video(path, FRAMES)


def run(coro):
    return asyncio.run(coro)


def test_frames_are_the_written_images_in_mono8_exposed_at_the_files_rate(video) -> None:
    path, originals = video

    async def main() -> None:
        clock = VirtualClock(start=10.0)
        async with OpenCvFrameGrabber(clock=clock, source=str(path)) as grabber:
            await grabber.configure()
            caps = grabber.capabilities
            assert (caps.width, caps.height, caps.full_frames, caps.onboard_edge_search) == (WIDTH, HEIGHT, True, False)
            frames = [await grabber.read_frame() for _ in range(FRAMES)]
        for k, frame in enumerate(frames):
            assert frame.image.dtype == np.uint8 and frame.image.shape == (HEIGHT, WIDTH)
            assert np.mean(np.abs(frame.image.astype(float) - originals[k])) < JPEG_ERROR
            assert frame.seq == k
        stamps = np.array([f.timestamp for f in frames])
        np.testing.assert_allclose(stamps, 10.0 + np.arange(FRAMES) / FPS, atol=1e-9)

    run(main())


def test_the_end_of_a_file_is_a_fault_unless_it_loops_and_configure_starts_over(video) -> None:
    path, originals = video

    async def main() -> None:
        clock = MonotonicClock()  # frame_rate 0: frames as fast as asked, stamped when grabbed
        async with OpenCvFrameGrabber(clock=clock, source=str(path), frame_rate=0) as grabber:
            await grabber.configure()
            for _ in range(FRAMES):
                await grabber.read_frame()
            with pytest.raises(DriverConnectionError, match="end of the file"):
                await grabber.read_frame()
            assert grabber.state is LifecycleState.ERROR
            await grabber.configure()
            first = await grabber.read_frame()
            assert np.mean(np.abs(first.image.astype(float) - originals[0])) < JPEG_ERROR
        async with OpenCvFrameGrabber(clock=clock, source=str(path), loop=True) as looping:
            await looping.configure()
            images = [(await looping.read_frame()).image for _ in range(FRAMES + 2)]
        assert np.mean(np.abs(images[FRAMES + 1].astype(float) - originals[1])) < JPEG_ERROR

    run(main())


def test_a_missing_file_and_a_wrong_size_are_refused_at_configure(video, tmp_path: Path) -> None:
    path, _ = video

    async def main() -> None:
        clock = VirtualClock()
        with (OpenCvFrameGrabber(clock=clock, source=str(tmp_path / "none.avi")) as missing,
              pytest.raises(DriverConnectionError, match="no video file")):
            await missing.configure()
        with (OpenCvFrameGrabber(clock=clock, source=str(path), width=640, height=480) as wrong,
              pytest.raises(DriverConfigError, match="delivers 160x120")):
            await wrong.configure()

    run(main())
    with pytest.raises(DriverConfigError, match="both width and height"):
        OpenCvFrameGrabber(clock=VirtualClock(), source=0, width=640)


def test_registered_as_opencv_and_built_from_plain_options(video) -> None:
    path, _ = video
    cls = get_frame_grabber_class("opencv")
    assert cls is OpenCvFrameGrabber
    with cls.from_options(VirtualClock(), {"source": str(path), "loop": True, "frame_rate": 10.0}) as grabber:
        assert grabber.source == str(path) and grabber.loop
    with OpenCvFrameGrabber.from_options(VirtualClock(), {"source": "2"}) as camera:
        assert camera.source == 2  # a device index given as a string
