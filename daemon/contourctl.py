"""``contourctl``: the command-line client of ``contourd`` over zenoh (not built yet: it needs the daemon)."""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import version


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="contourctl", description="Command a contourd daemon over zenoh.")
    parser.add_argument("--version", action="version", version=f"contourctl {version('contourservo')}")
    parser.parse_args(argv)
    print("contourctl: the zenoh interface of contourd is not built yet", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
