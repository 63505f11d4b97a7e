"""One cycle of a recording as the live view carries it, drawn to a PNG (the picture in docs/live.md).

    python -m tests.live_picture RECORDING.mcap OUT.png

Left: the camera image of the cycle of the positioning where the tracked contour is furthest from
the planned one, with that cycle's
``ImageAnnotations`` drawn from the message (line loops, points, the legend).
Right: the run's planned and measured invariants and its commanded twist, from the same file. It is
made with OpenCV and matplotlib from the decoded messages, not by Foxglove.
"""

from __future__ import annotations

import base64
import sys
from pathlib import Path
from typing import Any

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from daemon.foxglove_view import INVARIANTS, TWIST
from tests.foxglove_messages import read, stamp_ns

SCALE = 3
"""The image is drawn this many times its size, so the contours' lines stay thin beside it."""


def _bgr(color: dict[str, float]) -> tuple[int, int, int]:
    return tuple(int(255 * color.get(k, 0.0)) for k in ("b", "g", "r"))  # type: ignore[return-value]


def annotated(image: dict[str, Any], marks: dict[str, Any]) -> np.ndarray:
    """The image with its annotations, RGB, ``SCALE`` times its size."""
    grey = cv2.imdecode(np.frombuffer(base64.b64decode(image["data"]), np.uint8), cv2.IMREAD_GRAYSCALE)
    canvas = cv2.cvtColor(cv2.resize(grey, None, fx=SCALE, fy=SCALE, interpolation=cv2.INTER_LINEAR),
                          cv2.COLOR_GRAY2BGR)
    for p in marks.get("points", []):
        xy = np.array([[q.get("x", 0.0), q.get("y", 0.0)] for q in p["points"]]) * SCALE
        color = _bgr(p.get("outline_color", {}))
        if p["type"] == "LINE_LOOP":
            cv2.polylines(canvas, [np.round(xy * 16).astype(np.int32)], True, color, 2, cv2.LINE_AA, shift=4)
        else:
            for x, y in xy:
                cv2.circle(canvas, (round(x), round(y)), 4, color, -1, cv2.LINE_AA)
    for t in marks.get("texts", []):
        at = (round(t["position"].get("x", 0.0) * SCALE), round(t["position"].get("y", 0.0) * SCALE))
        cv2.putText(canvas, t["text"], at, cv2.FONT_HERSHEY_SIMPLEX, 0.9, _bgr(t.get("text_color", {})), 2,
                    cv2.LINE_AA)
    return cv2.cvtColor(canvas, cv2.COLOR_BGR2RGB)


def _apart(planned: dict[str, Any], tracked: dict[str, Any]) -> float:
    """RMS distance (px) between the planned and the tracked contour's samples."""
    a, b = (np.array([[q.get("x", 0.0), q.get("y", 0.0)] for q in c["points"]]) for c in (planned, tracked))
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


def draw(recording: Path, out: Path) -> None:
    topics = read(recording)
    marks = {stamp_ns(m["timestamp"]): m for _, m in topics["/contour/camera/annotations"]}
    planned = [(image, marks[stamp_ns(image["timestamp"])]) for _, image in topics["/contour/camera"]
               if len(marks[stamp_ns(image["timestamp"])].get("points", [])) == 4]  # goal, planned, tracked, dots
    if not planned:
        raise SystemExit(f"{recording}: no image with a planned contour (record a positioning)")
    image, mark = max(planned, key=lambda pair: _apart(*pair[1]["points"][1:3]))  # where the plan shows
    states = [s for _, s in topics["/contour/state"]]
    t0 = states[0]["timing"]["t"]
    fig = plt.figure(figsize=(13, 5.2), layout="constrained")
    grid = fig.add_gridspec(2, 2, width_ratios=(1.1, 1))
    left = fig.add_subplot(grid[:, 0])
    left.imshow(annotated(image, mark))
    left.set_axis_off()
    moving = [s for s in states if s["invariants_planned"] is not None]
    t = np.array([s["timing"]["t"] - t0 for s in moving])
    ax = fig.add_subplot(grid[0, 1])
    for i, name in enumerate(INVARIANTS):
        line, = ax.plot(t, [s["invariants_planned"][i] for s in moving], label=f"{name} planned")
        measured = [s["invariants_measured"][i] if s["invariants_measured"] else np.nan for s in moving]
        ax.plot(t, measured, ".", ms=2, color=line.get_color(), label=f"{name} measured")
    ax.set_ylabel("invariants (1/s)")
    ax.legend(ncols=4, fontsize=7)
    ax = fig.add_subplot(grid[1, 1], sharex=ax)
    for i, name in enumerate(TWIST):
        ax.plot(t, [s["twist"][i] for s in moving], label=name)
    ax.set_ylabel("commanded twist (m/s, rad/s)")
    ax.set_xlabel("daemon time (s)")
    ax.legend(ncols=6, fontsize=7)
    fig.savefig(out, dpi=90)


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__.split("\n\n")[1])
    draw(Path(sys.argv[1]), Path(sys.argv[2]))
