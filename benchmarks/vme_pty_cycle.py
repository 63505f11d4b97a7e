"""One 10 Hz cycle over the real-time path: the host drivers against ``python -m sim boards`` in
another process, over pty pairs, on the monotonic clock.

    python benchmarks/vme_pty_cycle.py [--baud 38400] [--samples 40] [--cycles 50]

Reads one raw frame (17.7 s at 38400 baud) to place a contour on the object, then runs ``--cycles``
cycles of joint state, edge search and a velocity command on absolute deadlines, and prints the
time the host waited on the lines per cycle against the bits of those exchanges at the baud.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import subprocess
import sys
import time

import numpy as np

from daemon.vision.silhouette import init_contour
from drivers.clock import MonotonicClock
from drivers.edges import EdgeSearch
from drivers.vme import VmeArm, VmeFrameGrabber
from protocol import vme


async def measure(ready: dict, samples: int, cycles: int) -> dict:
    clock, baud = MonotonicClock(), ready["baud"]
    async with VmeFrameGrabber(clock=clock, port=ready["frame_grabber"], baud=baud) as grabber, \
            VmeArm(clock=clock, port=ready["arm"], baud=baud) as arm:
        await grabber.configure()
        await arm.configure()
        await arm.activate()
        t = time.monotonic()
        frame = await grabber.read_frame()
        raw_s = time.monotonic() - t
        contour = init_contour(frame.image, 20)
        await grabber.search_edges(contour.sample(samples), EdgeSearch())  # configures the search
        busy, found = [], []
        deadline = clock.now()
        for _ in range(cycles):
            deadline += 0.1
            await clock.sleep_until(deadline)
            t = time.monotonic()
            await arm.read_state()
            report = await grabber.search_edges(contour.sample(samples), EdgeSearch())
            await arm.command_velocities(np.zeros(6))
            busy.append(time.monotonic() - t)
            found.append(int(report.edges.found.sum()))
        await arm.stop()
    sizes = vme.cycle_bytes(20, samples, 20, 6)
    awaited = sizes["grabber_to_host"] + sizes["host_to_grabber"] + sizes["arm_to_host"] + vme.frame_size(0)
    return {
        "baud": baud, "samples": samples, "raw_frame_s": raw_s,
        "busy_s_median": statistics.median(busy), "busy_s_max": max(busy),
        "awaited_bits_s": awaited * 10 / baud, "edges_found_median": statistics.median(found),
        "retries": grabber.line.stats.retries + arm.line.stats.retries, "missed": grabber.line.stats.missed,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baud", type=int, default=38400)
    parser.add_argument("--samples", type=int, default=40)
    parser.add_argument("--cycles", type=int, default=50)
    args = parser.parse_args()
    boards = subprocess.Popen([sys.executable, "-m", "sim", "boards", "--baud", str(args.baud)],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert boards.stdout is not None
        ready = json.loads(boards.stdout.readline())
        result = asyncio.run(measure(ready, args.samples, args.cycles))
    finally:
        boards.terminate()
        boards.wait(timeout=10)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
