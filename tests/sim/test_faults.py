"""Rows of ``python -m sim faults``: the quick ones in the default suite, all of them with ``-m slow``."""

from __future__ import annotations

import asyncio
import inspect

import pytest

from sim.faults import ROWS


def _run(name: str):
    made = ROWS[name]()
    return asyncio.run(made) if inspect.iscoroutine(made) else made


QUICK = ["occlusion mid-motion", "camera freeze", "drive fault"]


@pytest.mark.parametrize("name", QUICK)
def test_a_stop_fault_is_detected_the_arm_stopped_and_nothing_lost(name: str) -> None:
    row = _run(name)
    print(row)
    assert row.detected and row.arm_stopped and row.recovered and not row.lost, row
    assert row.safe, row


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in ROWS if n not in QUICK])
def test_every_other_fault_is_handled_safely(name: str) -> None:
    row = _run(name)
    print(row)
    assert row.safe, row
