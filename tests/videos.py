"""Video files for the ``opencv`` backend's tests, written with ``cv2.VideoWriter`` (MJPG in an
.avi, which OpenCV writes and reads without a GUI or codecs of the system)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

WIDTH, HEIGHT, FPS = 160, 120, 25.0
RADIUS = 25
BACKGROUND, DISC = 200, 40


def disc_frame(k: int) -> NDArray[np.uint8]:
    """Frame ``k``: a dark disc on a light ground, its centre one pixel further right per frame."""
    image = np.full((HEIGHT, WIDTH), BACKGROUND, np.uint8)
    cv2.circle(image, (60 + k % 40, HEIGHT // 2), RADIUS, DISC, thickness=-1, lineType=cv2.LINE_AA)
    return image


def write_disc_video(path: Path, frames: int = 50) -> list[NDArray[np.uint8]]:
    """Write ``frames`` frames of :func:`disc_frame` as colour MJPG at :data:`FPS`; returns the grey originals."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (WIDTH, HEIGHT))
    if not writer.isOpened():
        raise RuntimeError(f"cv2.VideoWriter cannot write {path}")
    originals = [disc_frame(k) for k in range(frames)]
    try:
        for image in originals:
            writer.write(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR))
    finally:
        writer.release()
    return originals
