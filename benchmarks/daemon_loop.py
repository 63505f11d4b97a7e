"""The real-time loop of ``contourd --sim``: period jitter, overruns, and zenoh command round trips.

    python benchmarks/daemon_loop.py [--duration 60] [--queries 300] [--json]

Starts ``contourd --sim`` (real-time pace) as its own process on a free loopback port, teaches the
view and starts the tracking task (so every cycle does the whole of the vision and control work:
edge search, tracker, estimator, servo, resolved-rate control, and publishes its state), then for
``--duration`` seconds records every published state. The figures:

- period: the daemon's own wall-clock time between the starts of successive cycles (from the
  ``timing`` of each state), and how late each cycle started after its deadline;
- compute: from a cycle's start to its arm command;
- overruns: cycles that ended after the next deadline, as the daemon counts them;
- arrival: the period as this subscriber sees it (zenoh's delivery added);
- round trip: ``status`` queries answered by the daemon (a zenoh ``get`` and its reply), sent
  while the loop runs.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from daemon.contourctl import request, session
from protocol import messages as m
from sim.loopback import NotifyListener, free_port

BIN = Path(sys.executable).parent


def _stats(values: list[float], scale: float = 1e3) -> dict[str, float]:
    a = np.asarray(values) * scale
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max()),
            "n": int(len(a))}


def run(duration: float, queries: int, rate: float = 10.0) -> dict:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as tmp:
        notify = NotifyListener(Path(tmp) / "notify")
        env = dict(os.environ, NOTIFY_SOCKET=str(notify.path), CONTOUR_SIM__SPEED="1", CONTOUR_RATE_HZ=str(rate))
        proc = subprocess.Popen([str(BIN / "contourd"), "--sim", "--robot-id", "bench", "--listen", endpoint,
                                 "--data-dir", tmp], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            try:
                notify.wait_for("READY=1", 90.0)
            finally:
                notify.close()
            with session([endpoint]) as s:
                request(s, "bench", "teach", {"name": "here"})
                _wait_phase(s, "idle", 30)
                request(s, "bench", "track")
                _wait_phase(s, "tracking", 60)
                states: list[tuple[float, dict]] = []
                lock = threading.Lock()

                def keep(sample: zenoh.Sample) -> None:
                    with lock:
                        states.append((time.monotonic(), json.loads(sample.payload.to_bytes())))

                sub = s.declare_subscriber(m.state_key("bench"), keep)
                rtt: list[float] = []
                start = time.monotonic()
                spacing = duration / max(1, queries)
                while time.monotonic() - start < duration:
                    if len(rtt) < queries:
                        t0 = time.perf_counter()
                        request(s, "bench", "status")
                        rtt.append(time.perf_counter() - t0)
                    time.sleep(max(0.0, start + spacing * len(rtt) - time.monotonic()))
                sub.undeclare()
        finally:
            proc.terminate()
            proc.wait(10)
    with lock:
        got = list(states)
    timing = [st["timing"] for _, st in got]
    arrivals = [b - a for (a, _), (b, _) in zip(got, got[1:])]
    phases = {st["phase"] for _, st in got}
    return {
        "duration_s": duration, "rate_hz": rate, "cycles": len(got), "phases": sorted(phases),
        "period_ms": _stats([t["period_s"] for t in timing[1:]]),
        "lateness_ms": _stats([t["lateness_s"] for t in timing]),
        "compute_ms": _stats([t["compute_s"] for t in timing]),
        "overruns": timing[-1]["overruns"] - timing[0]["overruns"] if timing else None,
        "missing_states": (timing[-1]["index"] - timing[0]["index"] + 1 - len(timing)) if timing else None,
        "arrival_ms": _stats(arrivals),
        "round_trip_ms": _stats(rtt),
    }


def _wait_phase(s: zenoh.Session, phase: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if request(s, "bench", "status").data["state"]["phase"] == phase:
            return
        time.sleep(0.2)
    raise RuntimeError(f"the daemon did not reach {phase} within {timeout} s")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=60.0, help="seconds of tracking to measure")
    parser.add_argument("--queries", type=int, default=300, help="status queries spread over the run")
    parser.add_argument("--rate", type=float, default=10.0, metavar="HZ", help="the loop's rate_hz")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    report = run(args.duration, args.queries, args.rate)
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"{report['cycles']} cycles in {report['duration_s']:.0f} s of {', '.join(report['phases'])} at "
          f"{report['rate_hz']:g} Hz; "
          f"overruns {report['overruns']}, states missing {report['missing_states']}")
    print(f"{'ms':<12}{'median':>9}{'p99':>9}{'max':>9}")
    for key in ("period_ms", "lateness_ms", "compute_ms", "arrival_ms", "round_trip_ms"):
        row = report[key]
        print(f"{key[:-3]:<12}{row['median']:>9.2f}{row['p99']:>9.2f}{row['max']:>9.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
