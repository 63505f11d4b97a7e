"""PNG plots of a scenario report: the paper's Figs. 4 and 5, errors and distance over time, and images.

Matplotlib runs on its Agg backend (no display); every figure is closed after it is written.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from protocol.contour import Contour  # noqa: E402

_INVARIANTS = ("div", "curl", "def1", "def2")


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _overlay(image: np.ndarray, contours: list[tuple[Contour, tuple[int, int, int]]]) -> np.ndarray:
    """The grey image in colour, scaled x3, with each contour drawn as a closed polyline."""
    scale = 3
    big = cv2.resize(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR), None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    for contour, colour in contours:
        pts = np.round((contour.points(200) + 0.5) * scale - 0.5).astype(np.int32)
        cv2.polylines(big, [pts], isClosed=True, color=colour, thickness=1, lineType=cv2.LINE_AA)
        for q in contour.control_points:
            cv2.circle(big, tuple(np.round((q + 0.5) * scale - 0.5).astype(int)), 3, colour, -1)
    return big


def _nan4(values: tuple[float, ...] | None) -> tuple[float, ...]:
    return values if values is not None else (np.nan,) * 4


def write_plots(report: dict, directory: Path) -> list[Path]:
    """Write the plots of a report from :mod:`sim.scenarios` into ``directory``; returns the paths.

    The invariants and speeds are what the daemon published in its state, cycle by cycle."""
    directory.mkdir(parents=True, exist_ok=True)
    trace = report["_trace"]
    t = np.array(trace.t)
    paths: list[Path] = []
    if t.size:
        planned = np.array([_nan4(s.invariants_planned) for s in trace.states])
        measured = np.array([_nan4(s.invariants_measured) for s in trace.states])
        fig, axes = plt.subplots(2, 2, figsize=(9, 6), sharex=True)
        for k, ax in enumerate(axes.flat):
            ax.plot(t, measured[:, k], color="0.6", lw=0.8, label="measured")
            ax.plot(t, planned[:, k], color="C0", lw=1.6, label="planned")
            ax.set_title(_INVARIANTS[k])
            ax.set_ylabel("1/s")
            ax.grid(alpha=0.3)
        axes[0, 0].legend()
        for ax in axes[1]:
            ax.set_xlabel("time (s)")
        fig.suptitle("Differential invariants (paper Fig. 4)")
        paths.append(_save(fig, directory / "invariants.png"))

        V = np.array([s.twist[:3] if s.twist else (np.nan,) * 3 for s in trace.states])
        W = np.array([s.twist[3:] if s.twist else (np.nan,) * 3 for s in trace.states])
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
        for k, name in enumerate("xyz"):
            a1.plot(t, 1000.0 * V[:, k], label=f"V{name}")
            a2.plot(t, np.degrees(W[:, k]), label=f"W{name}")
        a1.set(title="translational speeds", xlabel="time (s)", ylabel="mm/s")
        a2.set(title="rotational speeds", xlabel="time (s)", ylabel="deg/s")
        for ax in (a1, a2):
            ax.grid(alpha=0.3)
            ax.legend()
        fig.suptitle("Commanded camera speeds (paper Fig. 5)")
        paths.append(_save(fig, directory / "speeds.png"))

        fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
        for key, label in (("orientation_deg", "orientation"), ("roll_deg", "roll")):
            a1.semilogy(t, np.maximum(1e-4, np.abs([e[key] for e in trace.errors])), label=label)
        for key, label in (("distance_mm", "distance"), ("position_mm", "position")):
            a2.semilogy(t, np.maximum(1e-3, np.abs([e[key] for e in trace.errors])), label=label)
        a1.set(title="angle errors (ground truth)", xlabel="time (s)", ylabel="deg")
        a2.set(title="position errors (ground truth)", xlabel="time (s)", ylabel="mm")
        for ax in (a1, a2):
            ax.grid(alpha=0.3, which="both")
            ax.legend()
        paths.append(_save(fig, directory / "errors.png"))

        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot(t, 1000.0 * np.array(trace.distance_m))
        ax.set(title="camera-to-object distance (ground truth)", xlabel="time (s)", ylabel="mm")
        ax.grid(alpha=0.3)
        paths.append(_save(fig, directory / "distance.png"))

    green, red = (60, 200, 60), (60, 60, 230)  # BGR: template, tracked contour
    for name, image, contour in (("first", trace.first_image, trace.first_contour),
                                 ("last", trace.last_image, trace.last_contour)):
        if image is None:
            continue
        layers = [(trace.template, green)] + ([(contour, red)] if contour is not None else [])
        path = directory / f"image_{name}.png"
        cv2.imwrite(str(path), _overlay(image, layers))
        paths.append(path)
    return paths
