"""``contourd``: the contourservo daemon.

What runs today is the backend registry (``contourd --list-backends``). The asyncio service, its
zenoh interface and systemd operation are the next piece of work; until then the closed loop runs
from ``python -m sim position`` on the same controller and task code.
"""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import version

from drivers.registry import available


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="contourd", description="The contourservo control daemon.")
    parser.add_argument("--version", action="version", version=f"contourd {version('contourservo')}")
    parser.add_argument("--list-backends", action="store_true", help="print the registered backends and their roles")
    args = parser.parse_args(argv)
    if args.list_backends:
        for name, roles in sorted(available().items()):
            print(f"{name}: {', '.join(roles)}")
        return 0
    print("contourd: the service loop is not built yet; run 'python -m sim position' for the simulated task",
          file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
