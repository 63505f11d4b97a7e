"""Bandwidth scenarios: the positioning task over the emulated VME lines, measured cycle by cycle.

``onboard`` mode runs :func:`sim.scenarios.run_position` (the daemon's service, commanded as
``contourctl`` would) with both ``vme`` backends and, for every positioning cycle, takes from the line models (ground truth, not the host's counters) the bytes
each way on each line, the span of virtual time from the first bit of the cycle's first transfer to
the last bit of its last (``link_s``), and the time those bytes need back to back at the baud
(``link_lower_bound_s``, the bound their bits impose); from the clock the cycle time; and from the
wall clock the host's compute time (wall time outside the clock's advances, which run the physics
and the boards). Every frame a receiver accepted is checked against the frames that were sent:
``corrupt_frames_accepted`` must stay 0 whatever the bit-error rate.

``raw`` mode transfers one raw frame over the grabber's line and reports its virtual time against
the time of its pixels alone: a positioning loop that needs whole frames cannot cycle faster.
"""

from __future__ import annotations

import asyncio
import statistics
import sys
import time
import urllib.parse
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from drivers.vme import VmeArm, VmeFrameGrabber
from protocol import messages as m
from protocol import vme
from protocol.config import DaemonConfig
from protocol.views import ViewSpec
from sim.backend import SimRig
from sim.scenarios import PositionScenario, StateHook, default_config, run_position
from sim.service_rig import ServiceRig
from sim.vme.link import LINES, LinkConfig, VirtualLine
from sim.vme.rig import VmeBoards, VmeSettings

DIRECTIONS = ("grabber_to_host", "host_to_grabber", "arm_to_host", "host_to_arm")


@dataclass(frozen=True, slots=True)
class BandwidthRun:
    """One bandwidth run: the line, the contour's sizes, the task; ``config`` is the daemon's, whose
    [vision] control points and samples this run's own replace (and whose tracker the paper's affine
    one does), and whose [task] duration a ``duration`` given here does."""

    mode: str = "onboard"
    baud: int = 38400
    control_points: int = 20
    samples: int = 40
    chunk_samples: int = 20
    bit_error_rate: float = 0.0
    latency: float = 0.0
    start: str = "d=0.58,slant=30,tilt=40,roll=12"
    goal: str = "d=0.5,slant=15,tilt=0,roll=0"
    duration: float | None = None
    seed: int = 0
    config: DaemonConfig = field(default_factory=default_config)

    def daemon_config(self) -> DaemonConfig:
        """The paper's system over its lines: its affine tracker (see docs/vme.md), this run's contour sizes."""
        vision = self.config.vision.model_copy(update={"control_points": self.control_points, "samples": self.samples,
                                                       "tracker": "affine"})
        task = self.config.task.model_copy(update={"duration": self.duration} if self.duration is not None else {})
        return self.config.model_copy(update={"vision": vision, "task": task})


def _line_of(driver: VmeFrameGrabber | VmeArm) -> VirtualLine:
    return LINES[urllib.parse.urlsplit(driver.line.port).netloc]


class _Meter:
    """The per-cycle measurements (see the module docstring), fed by the positioning cycle hook."""

    def __init__(self, rig: ServiceRig) -> None:
        grabber, arm = rig.service.grabber, rig.service.arm
        if not (isinstance(grabber, VmeFrameGrabber) and isinstance(arm, VmeArm)):
            raise TypeError("the bandwidth scenario needs both vme backends")
        self.clock = rig.clock
        self.host_grabber, self.host_arm = grabber.line, arm.line
        self.grabber_line, self.arm_line = _line_of(grabber), _line_of(arm)
        self.directions = {
            "grabber_to_host": self.grabber_line.up, "host_to_grabber": self.grabber_line.down,
            "arm_to_host": self.arm_line.up, "host_to_arm": self.arm_line.down,
        }
        self.corrupt_accepted = 0
        for driver, line in ((grabber, self.grabber_line), (arm, self.arm_line)):
            driver.line.tap = lambda frame, sent=line.up.sent: self._audit(frame, sent)
        self.advance_wall = 0.0
        advance = self.clock.advance_to  # time spent in the clock's advances: physics and boards

        def timed_advance(t: float) -> None:
            w = time.perf_counter()
            try:
                advance(t)
            finally:
                self.advance_wall += time.perf_counter() - w

        self.clock.advance_to = timed_advance  # type: ignore[method-assign]
        self.cycles: list[dict[str, Any]] = []
        self._mark: tuple[float, float, float, dict[str, int], dict[str, int]] | None = None

    def _audit(self, frame: bytes, sent: set[bytes]) -> None:
        if frame not in sent:
            self.corrupt_accepted += 1

    def _snapshot(self) -> tuple[float, float, float, dict[str, int], dict[str, int]]:
        return (self.clock.now(), time.perf_counter(), self.advance_wall,
                {k: d.bytes_sent for k, d in self.directions.items()},
                {k: len(d.transfers) for k, d in self.directions.items()})

    def hook(self, _: m.State) -> None:
        mark = self._snapshot()
        if self._mark is not None:
            t0, w0, a0, b0, n0 = self._mark
            t1, w1, a1, b1, n1 = mark
            spans = [span for k, d in self.directions.items() for span in d.transfers[n0[k]:n1[k]]]
            nbytes = {k: b1[k] - b0[k] for k in DIRECTIONS}
            bound = sum(nbytes[k] * self.directions[k].config.byte_time for k in DIRECTIONS)
            self.cycles.append({
                "cycle_s": t1 - t0,
                "link_s": (max(e for _, e in spans) - min(s for s, _ in spans)) if spans else 0.0,
                "link_lower_bound_s": bound,
                "compute_s": (w1 - w0) - (a1 - a0),
                "bytes": nbytes,
            })
        self._mark = mark


def _median(values: list[float]) -> float | None:
    return statistics.median(values) if values else None


async def run_onboard(run: BandwidthRun) -> dict[str, Any]:
    """Positioning over both emulated lines with on-board edge search, measured per cycle."""
    link = LinkConfig(baud=run.baud, bit_error_rate=run.bit_error_rate, latency=run.latency)
    scenario = PositionScenario(
        start=ViewSpec.parse(run.start), goal=ViewSpec.parse(run.goal), frame_grabber="vme", arm="vme",
        seed=run.seed, config=run.daemon_config(),
        vme=VmeSettings(grabber_link=link, arm_link=link, chunk_samples=run.chunk_samples, seed=run.seed),
    )
    meters: list[_Meter] = []

    def watch(rig: ServiceRig) -> StateHook:
        meters.append(_Meter(rig))
        return meters[0].hook

    report = await run_position(scenario, watch=watch)
    meter = meters[0]
    cycles = meter.cycles
    corrupt = meter.corrupt_accepted + meter.grabber_line.corrupt_accepted + meter.arm_line.corrupt_accepted
    link_s = _median([c["link_s"] for c in cycles])
    bound = _median([c["link_lower_bound_s"] for c in cycles])
    host = (meter.host_grabber.stats, meter.host_arm.stats)
    boards = (meter.grabber_line.firmware, meter.arm_line.firmware)
    return {
        "mode": "onboard",
        "baud": run.baud,
        "control_points": run.control_points,
        "samples": run.samples,
        "bit_error_rate": run.bit_error_rate,
        "raw_frame_s": None,
        "cycles": len(cycles),
        "cycle_s_median": _median([c["cycle_s"] for c in cycles]),
        "cycle_s_max": max((c["cycle_s"] for c in cycles), default=None),
        "cycles_over_100ms": sum(c["cycle_s"] > 0.1 + 1e-9 for c in cycles),
        "link_s_per_cycle": link_s,
        "link_s_per_cycle_max": max((c["link_s"] for c in cycles), default=None),
        "link_lower_bound_s": bound,
        "link_over_bound": (link_s / bound - 1.0) if link_s and bound else None,
        "compute_s_median": _median([c["compute_s"] for c in cycles]),
        "bytes_per_cycle": {k: _median([c["bytes"][k] for c in cycles]) for k in DIRECTIONS},
        "bytes_per_cycle_expected": vme.cycle_bytes(run.control_points, run.samples, run.chunk_samples, 6),
        "corrupt_frames_accepted": corrupt,
        "frames_rejected": {"host": sum(s.rejected for s in host), "boards": sum(b.rx_rejected for b in boards)},
        "missed_measurements": host[0].missed,
        "retries": sum(s.retries for s in host),
        "converged": report["converged"],
        "reason": report["reason"],
        "virtual_s": report["virtual_s"],
        "wall_s": report["wall_s"],
        "final_error": report["final_error"],
        "phases": report["phases"],
        "events": report["events"],
        "overruns": report["overruns"],
        "missed_deadlines": report["missed_deadlines"],
    }


async def run_raw(run: BandwidthRun) -> dict[str, Any]:
    """One raw frame over the grabber's line: its virtual time, bytes, and the pixels' share."""
    link = LinkConfig(baud=run.baud, bit_error_rate=run.bit_error_rate, latency=run.latency)
    with SimRig() as sim:
        async with VmeBoards(sim, VmeSettings(grabber_link=link, arm_link=link, seed=run.seed)) as boards:
            await boards.grabber.configure()
            line = _line_of(boards.grabber)
            t0, up0, down0 = sim.clock.now(), line.up.bytes_sent, line.down.bytes_sent
            frame = await boards.grabber.read_frame()
            raw_s = sim.clock.now() - t0
            up, down = line.up.bytes_sent - up0, line.down.bytes_sent - down0
            # another exposure of the same still scene: only the sensor noise (2 grey levels) differs
            diff = float(abs(frame.image.astype(float) - sim.world.render()).mean())
    nbytes = up + down
    h, w = frame.image.shape
    payload_s = h * w * link.byte_time
    return {
        "mode": "raw",
        "baud": run.baud,
        "bit_error_rate": run.bit_error_rate,
        "raw_frame_s": raw_s,
        "raw_payload_s": payload_s,
        "framing_overhead": raw_s / payload_s - 1.0,
        "raw_frame_bytes": nbytes,
        "image": [h, w],
        "mean_abs_difference_from_scene": diff,
        "cycle_s_median": raw_s,
        "cycle_s_max": raw_s,
        "link_s_per_cycle": raw_s,
        "link_lower_bound_s": nbytes * link.byte_time,
        "bytes_per_cycle": {"grabber_to_host": up, "host_to_grabber": down,
                            "arm_to_host": 0, "host_to_arm": 0},
        "corrupt_frames_accepted": line.corrupt_accepted,
        "final_error": None,
        "converged": True,
        "note": "no positioning: a loop that needs whole frames cannot cycle faster than one frame",
    }


def run(run: BandwidthRun) -> dict[str, Any]:
    """The run in its mode (``raw`` or ``onboard``)."""
    return asyncio.run(run_raw(run) if run.mode == "raw" else run_onboard(run))


SWEEP_BAUDS = (9600, 19200, 38400, 115200, 1000000)
SWEEP_SAMPLES = (20, 40, 80, 160)


def sweep(base: BandwidthRun, plot: Path | None, as_json: bool) -> list[dict[str, Any]]:
    """Onboard runs over :data:`SWEEP_BAUDS` x :data:`SWEEP_SAMPLES`, a table, and a plot."""
    from tqdm import tqdm

    pairs = [(b, k) for b in SWEEP_BAUDS for k in SWEEP_SAMPLES]
    rows = []
    keys = ("cycle_s_median", "cycle_s_max", "link_s_per_cycle", "link_lower_bound_s", "final_error", "reason")
    for baud, k in tqdm(pairs, desc="bandwidth sweep", unit="run", file=sys.stderr):
        r = run(replace(base, baud=baud, samples=k))
        rows.append({"baud": baud, "samples": k, "converged": r["converged"]} | {key: r[key] for key in keys})
    if not as_json:
        print(f"{'baud':>8} {'K':>4} {'cycle med':>10} {'cycle max':>10} {'link':>8} {'bound':>8} "
              f"{'orient deg':>10} {'dist mm':>8} result")
        for r in rows:
            if r["cycle_s_median"] is None:  # lost before positioning began (calibration)
                print(f"{r['baud']:>8} {r['samples']:>4} {'':>60} {r['reason']}")
                continue
            e = r["final_error"]
            print(f"{r['baud']:>8} {r['samples']:>4} {r['cycle_s_median']:>10.4f} {r['cycle_s_max']:>10.4f} "
                  f"{r['link_s_per_cycle']:>8.4f} {r['link_lower_bound_s']:>8.4f} {e['orientation_deg']:>10.2f} "
                  f"{e['distance_mm']:>8.2f} {r['reason']}")
    if plot is not None:
        _plot_sweep(rows, plot)
    return rows


def _plot_sweep(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_t, ax_e) = plt.subplots(1, 2, figsize=(10, 4))
    for k in SWEEP_SAMPLES:
        mine = [r for r in rows if r["samples"] == k and r["cycle_s_max"] is not None]
        bauds = [r["baud"] for r in mine]
        ax_t.plot(bauds, [1e3 * r["cycle_s_max"] for r in mine], "o-", label=f"K = {k}")
        ax_e.plot(bauds, [r["final_error"]["orientation_deg"] for r in mine], "o-", label=f"K = {k}")
    ax_t.axhline(100.0, color="grey", ls="--", lw=1)
    for ax, label in ((ax_t, "longest cycle (ms)"), (ax_e, "final orientation error (deg)")):
        ax.set_xscale("log")
        ax.set_xlabel("baud")
        ax.set_ylabel(label)
        ax.legend()
    ax_t.set_yscale("log")
    ax_e.set_yscale("log")
    fig.suptitle("Positioning over the emulated VME lines (N = 20 control points)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
