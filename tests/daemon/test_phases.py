"""The phase table: what each command may do from where, and the reasons given when it may not."""

from __future__ import annotations

import re

import pytest

from daemon.phases import MOTION, WORKING, IllegalTransition, check
from protocol.messages import Phase as P


@pytest.mark.parametrize(("a", "b"), [
    (P.IDLE, P.TEACHING), (P.IDLE, P.POSITIONING), (P.INITIALIZING, P.CALIBRATING), (P.CALIBRATING, P.POSITIONING),
    (P.POSITIONING, P.HOLDING), (P.HOLDING, P.POSITIONING), (P.TRACKING, P.LOST), (P.IDLE, P.LOST),
    (P.POSITIONING, P.FAULT), (P.LOST, P.FAULT), (P.FAULT, P.ESTOP), (P.ESTOP, P.IDLE), (P.LOST, P.IDLE),
])
def test_legal_transitions(a: P, b: P) -> None:
    check(a, b)


@pytest.mark.parametrize(("a", "b", "why"), [
    (P.POSITIONING, P.TEACHING, "a task is running (positioning); stop it first"),
    (P.ESTOP, P.POSITIONING, "latched until reset"),
    (P.ESTOP, P.FAULT, "latched until reset"),
    (P.LOST, P.TRACKING, "reset first"),
    (P.FAULT, P.POSITIONING, "reset first"),
    (P.TEACHING, P.HOLDING, "stop it first"),
    (P.IDLE, P.HOLDING, "not a legal transition"),
    (P.FAULT, P.LOST, "reset first"),
])
def test_illegal_transitions_say_why(a: P, b: P, why: str) -> None:
    with pytest.raises(IllegalTransition, match=re.escape(why)):
        check(a, b)


def test_every_phase_can_reach_estop_and_every_working_phase_idle() -> None:
    for phase in P:
        check(phase, P.ESTOP)
    for phase in WORKING:
        check(phase, P.IDLE)
    assert MOTION <= WORKING and P.TEACHING not in MOTION
