"""``python -m drivers.conformance``: the conformance suite against backends found by registry name.

    python -m drivers.conformance --frame-grabber NAME --arm NAME [--option KEY=VALUE ...]
                                  [--clock monotonic|virtual] [--only CHECK ...]

Each backend is built as the daemon builds it, ``Cls.from_options(clock, options)``. ``--option
KEY=VALUE`` goes to both drivers, ``--option arm.KEY=VALUE`` or ``frame_grabber.KEY=VALUE`` to one;
VALUE is read as a TOML value (``port="/dev/pts/3"``, ``baud=115200``, ``node_ids=[1,2]``), and
as a plain string if it is not one (``port=/dev/pts/3``). The clock is the daemon's monotonic
clock, or with ``--clock virtual`` (the default when a backend is ``pybullet``, whose world steps on
it) lockstep virtual time.

Hooks: a backend's distribution may register a factory ``(Subject) -> Hooks`` in the entry-point
group ``contourservo.conformance`` under the backend's name (ours: ``pybullet``); checks whose hook
is missing are skipped, and the line says so.

Prints one line per check (PASS, FAIL or SKIP, with the reason), then a summary; the exit status is
1 if any check failed, 2 if the backends could not be built.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys
import tomllib
from collections.abc import Sequence
from importlib.metadata import entry_points
from typing import Any

from drivers.base import Driver
from drivers.clock import Clock, MonotonicClock, VirtualClock
from drivers.conformance.checks import CHECKS, WALL_MARGIN, Hooks, Outcome, Subject, iter_checks
from drivers.errors import DriverError
from drivers.registry import get_arm_class, get_frame_grabber_class

HOOK_GROUP = "contourservo.conformance"

VIRTUAL_TICK = 1.0 / 240.0
"""s per round of advance callbacks on the virtual clock: the simulated world's physics step, so
that per-tick watchdogs see time pass as the world does."""


def parse_option(text: str) -> tuple[str | None, str, Any]:
    """``[role.]KEY=VALUE`` as (role or None, key, value), the value read as TOML if it is TOML."""
    key, sep, raw = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"options are KEY=VALUE, got {text!r}")
    role, dot, name = key.rpartition(".")
    if dot and role not in ("frame_grabber", "arm"):
        raise argparse.ArgumentTypeError(f"an option's prefix is frame_grabber. or arm., got {key!r}")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return (role or None), name, value


def _options(parsed: Sequence[tuple[str | None, str, Any]], role: str) -> dict[str, Any]:
    return {key: value for r, key, value in parsed if r in (None, role)}


def _hooks(names: Sequence[str], subject: Subject) -> Hooks:
    """The hooks registered for the backends under test, merged (the first that provides one wins)."""
    found = Hooks()
    for ep in entry_points(group=HOOK_GROUP):
        if ep.name in names:
            more: Hooks = ep.load()(subject)
            found = Hooks(hide_object=found.hide_object or more.hide_object,
                          cut_link=found.cut_link or more.cut_link, absent={**more.absent, **found.absent})
    return found


def build(frame_grabber: str | None, arm: str | None, options: Sequence[tuple[str | None, str, Any]],
          clock: Clock) -> Subject:
    """The subject: both backends by name on ``clock``, with the hooks their distributions register."""
    subject = Subject(clock=clock)
    built: list[Driver] = []
    try:
        if frame_grabber is not None:
            subject.frame_grabber = get_frame_grabber_class(frame_grabber).from_options(
                clock, _options(options, "frame_grabber"))
            built.append(subject.frame_grabber)
        if arm is not None:
            subject.arm = get_arm_class(arm).from_options(clock, _options(options, "arm"))
            built.append(subject.arm)
        subject.hooks = _hooks([n for n in (frame_grabber, arm) if n is not None], subject)
    except BaseException:
        for driver in built:
            driver.close()
        raise
    return subject


async def _run(subject: Subject, only: set[str] | None) -> int:
    counts = dict.fromkeys(Outcome, 0)
    async for result in iter_checks(subject, only):
        counts[result.outcome] += 1
        print(result.line(), flush=True)
    print(f"{counts[Outcome.PASS]} passed, {counts[Outcome.FAIL]} failed, {counts[Outcome.SKIP]} skipped")
    return 1 if counts[Outcome.FAIL] else 0


async def _main(args: argparse.Namespace) -> int:
    names = (args.frame_grabber, args.arm)
    clock_kind = args.clock or ("virtual" if "pybullet" in names else "monotonic")
    clock: Clock = VirtualClock(tick=VIRTUAL_TICK) if clock_kind == "virtual" else MonotonicClock()
    try:
        subject = build(args.frame_grabber, args.arm, args.option, clock)
    except DriverError as err:
        print(f"cannot build the backends: {type(err).__name__}: {err}", file=sys.stderr)
        return 2
    try:
        return await _run(subject, set(args.only) if args.only else None)
    finally:
        for driver in (subject.arm, subject.frame_grabber):
            if driver is not None:
                try:
                    await asyncio.wait_for(driver.aclose(), driver.timeout + WALL_MARGIN)
                except (DriverError, TimeoutError):
                    driver.close()


def _quiet_libraries() -> None:
    """Warnings and worse on stderr, but python-can's socketcand client warns of every TCP segment
    that ends inside a frame, which is ordinary stream framing (the rest arrives with the next)."""
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("can.interfaces.socketcand.socketcand").setLevel(logging.ERROR)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m drivers.conformance", description=__doc__.split("\n\n")[0])
    parser.add_argument("--frame-grabber", metavar="NAME", help="frame-grabber backend (registry name)")
    parser.add_argument("--arm", metavar="NAME", help="arm backend (registry name)")
    parser.add_argument("--option", type=parse_option, action="append", default=[], metavar="[ROLE.]KEY=VALUE")
    parser.add_argument("--clock", choices=("monotonic", "virtual"), help="default: virtual for pybullet")
    parser.add_argument("--only", action="append", choices=[c.name for c in CHECKS], metavar="CHECK",
                        help="run only these checks (repeatable)")
    args = parser.parse_args(argv)
    if args.frame_grabber is None and args.arm is None:
        parser.error("name a --frame-grabber, an --arm, or both")
    _quiet_libraries()
    return asyncio.run(_main(args))


if __name__ == "__main__":
    sys.exit(main())
