"""The real-time loop of ``contourd --sim``: period jitter, overruns, and zenoh command round trips.

    python benchmarks/daemon_loop.py [--duration 60] [--queries 300] [--live] [--json]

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

``--live`` runs it three times, each ``--duration`` long: without the live view, with
``contourd --live`` and a viewer subscribed to every channel that reads all it gets, and with one
that subscribes and then stops reading (its socket fills; the server's backlog for it overflows).
The loop's figures should not move; the rows also say what the reading viewer received and what
the daemon's live queue dropped. The viewer speaks the Foxglove WebSocket protocol
(``tests/foxglove_client.py``: install the ``test`` extra).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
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


VIEWERS = ("reading", "stalled")
"""The live view's viewers ``--live`` measures the loop with."""


def run(duration: float, queries: int, viewer: str | None = None, rate: float = 10.0) -> dict:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    live_port = free_port()
    received: dict[str, int] = {}
    with tempfile.TemporaryDirectory() as tmp:
        notify = NotifyListener(Path(tmp) / "notify")
        env = dict(os.environ, NOTIFY_SOCKET=str(notify.path), CONTOUR_SIM__SPEED="1", CONTOUR_RATE_HZ=str(rate))
        live = ["--live", f"127.0.0.1:{live_port}"] if viewer else []
        with open(Path(tmp) / "contourd.log", "w") as log:  # the child has its own copy of the descriptor
            proc = subprocess.Popen([str(BIN / "contourd"), "--sim", "--robot-id", "bench", "--listen", endpoint,
                                     "--data-dir", tmp, *live], env=env, stdout=subprocess.DEVNULL, stderr=log)
        watching = contextlib.ExitStack()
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
                if viewer:
                    watching.enter_context(_watch(live_port, viewer, received))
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
            watching.close()
            proc.terminate()
            proc.wait(10)
        dropped = re.search(r"live view stopped \(\d+ cycles and events sent, (\d+) dropped\)",
                            (Path(tmp) / "contourd.log").read_text())
    with lock:
        got = list(states)
    timing = [st["timing"] for _, st in got]
    arrivals = [b - a for (a, _), (b, _) in zip(got, got[1:])]
    phases = {st["phase"] for _, st in got}
    return {
        "viewer": viewer or "none", "duration_s": duration, "rate_hz": rate, "cycles": len(got),
        "phases": sorted(phases),
        "period_ms": _stats([t["period_s"] for t in timing[1:]]),
        "lateness_ms": _stats([t["lateness_s"] for t in timing]),
        "compute_ms": _stats([t["compute_s"] for t in timing]),
        "overruns": timing[-1]["overruns"] - timing[0]["overruns"] if timing else None,
        "missing_states": (timing[-1]["index"] - timing[0]["index"] + 1 - len(timing)) if timing else None,
        "arrival_ms": _stats(arrivals),
        "round_trip_ms": _stats(rtt),
        "viewer_received": received,
        "live_queue_dropped": int(dropped.group(1)) if dropped else None,
    }


@contextlib.contextmanager
def _watch(port: int, how: str, received: dict[str, int]) -> Iterator[None]:
    """A viewer subscribed to every channel of the live view: one that reads all it gets (counting
    messages per topic in ``received``), or one that stops reading once subscribed, and at the end
    reads what is still waiting for it (what the server did not drop)."""
    from websockets.exceptions import ConnectionClosed

    from tests.foxglove_client import viewer  # the test extra: websockets, protobuf

    with viewer(port, stalls=how == "stalled") as view:
        view.subscribe(sorted(view.wait_for_channels({"/contour/state"})))
        stop = threading.Event()

        def read(until: threading.Event, caught_up_ns: int | None = None) -> None:
            """Count what comes until ``until`` is set, or until a message logged after ``caught_up_ns``."""
            while not until.is_set():
                try:
                    got = view.receive(0.5)
                except ConnectionClosed as closed:  # the server let go of a viewer too slow for it
                    received["disconnected"] = 1
                    print(f"the live view closed the viewer's connection: {closed}", file=sys.stderr)
                    return
                if got is not None:
                    received[got.topic] = received.get(got.topic, 0) + 1
                    if caught_up_ns is not None and got.log_time >= caught_up_ns:
                        return

        reader = threading.Thread(target=read, args=(stop,), daemon=True)
        if how == "reading":
            reader.start()
        try:
            yield
        finally:
            if how == "stalled":
                timer = threading.Timer(30.0, stop.set)
                timer.start()
                read(stop, time.time_ns())
                timer.cancel()
            stop.set()
            if reader.is_alive():
                reader.join(5)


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
    parser.add_argument("--live", action="store_true", help="also with the live view and a reading, then a "
                        "stalled viewer")
    parser.add_argument("--rate", type=float, default=10.0, metavar="HZ", help="the loop's rate_hz")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    reports = [run(args.duration, args.queries, viewer, args.rate)
               for viewer in ((None, *VIEWERS) if args.live else (None,))]
    if args.json:
        print(json.dumps(reports if args.live else reports[0]))
        return 0
    for report in reports:
        print(f"viewer {report['viewer']}: {report['cycles']} cycles in {report['duration_s']:.0f} s of "
              f"{', '.join(report['phases'])} at {report['rate_hz']:g} Hz; overruns {report['overruns']}, "
              f"states missing {report['missing_states']}")
        if report["viewer"] != "none":
            got = report["viewer_received"]
            print(f"  the viewer received {got.get('/contour/state', 0)} states and {got.get('/contour/camera', 0)} "
                  f"images ({sum(got.values())} messages{', once it read again' * (report['viewer'] == 'stalled')}); "
                  f"the daemon's live queue dropped {report['live_queue_dropped']}")
        print(f"  {'ms':<12}{'median':>9}{'p99':>9}{'max':>9}")
        for key in ("period_ms", "lateness_ms", "compute_ms", "arrival_ms", "round_trip_ms"):
            row = report[key]
            print(f"  {key[:-3]:<12}{row['median']:>9.2f}{row['p99']:>9.2f}{row['max']:>9.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
