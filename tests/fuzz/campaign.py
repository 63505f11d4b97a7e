"""A long fuzzing campaign over every wire decoder (the targets of :mod:`tests.fuzz.targets`).

    python -m tests.fuzz.campaign [--examples 5000] [--targets serial,command,service,config,can] [--json]

Runs each target for ``--examples`` inputs (CAN: a tenth, as each example is a dozen frames through
a live CANopen stack) and prints the inputs tried, the time taken and the outcome per target. A
failure prints hypothesis's minimal failing input and exits 1.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.fuzz import targets


def _run(strategy: st.SearchStrategy[Any], body: Callable[[Any], None], examples: int) -> dict[str, Any]:
    tried = 0

    @settings(max_examples=examples, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(strategy)
    def target(value: Any) -> None:
        nonlocal tried
        tried += 1
        body(value)

    start = time.perf_counter()
    try:
        target()
        outcome = "pass"
    except Exception as err:  # hypothesis re-raises the minimal failing example's error
        outcome = f"FAIL: {type(err).__name__}: {err}"
    return {"inputs": tried, "seconds": time.perf_counter() - start, "outcome": outcome}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--examples", type=int, default=5000)
    parser.add_argument("--targets", default="serial,command,service,config,can")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    logging.getLogger("contourd").setLevel(logging.ERROR)  # every refusal is logged; thousands of them here
    chosen = args.targets.split(",")
    report: dict[str, dict[str, Any]] = {}
    if "serial" in chosen:
        report["serial"] = _run(targets.serial_input, targets.serial, args.examples)
    if "command" in chosen:
        report["command"] = _run(targets.command_input, targets.command_parse, args.examples)
    if "config" in chosen:
        report["config"] = _run(targets.config_input, targets.config, args.examples)
    if "service" in chosen:
        with tempfile.TemporaryDirectory() as tmp, targets.live_service(Path(tmp)) as service:
            report["service"] = _run(targets.command_input, lambda item: targets.command_handle(service, item),
                                     args.examples)
    if "can" in chosen:
        with targets.live_can_arm() as rig:
            report["can"] = _run(targets.can_input, lambda frames: targets.can_round(rig, frames),
                                 max(10, args.examples // 10))
    if args.json:
        print(json.dumps(report))
    else:
        print(f"{'target':<10}{'inputs':>9}{'seconds':>9}  outcome")
        for name, row in report.items():
            print(f"{name:<10}{row['inputs']:>9}{row['seconds']:>9.1f}  {row['outcome']}")
    return 0 if all(row["outcome"] == "pass" for row in report.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
