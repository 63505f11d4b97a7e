"""The daemon's phases and the transitions between them.

::

    idle --init--> initializing --> idle (contour locked)      idle --teach--> teaching --> idle
    idle --calibrate--> calibrating --> idle                   idle --move--> moving --> idle
    idle --track--> [calibrating] tracking                     idle --position--> [initializing]
    idle --position--> positioning --> holding                   [calibrating] positioning --> holding
    holding: the goal reached and held; any command idle takes is taken there too
    any working phase --stop--> idle
    tracking, positioning, holding, calibrating, idle (locked) --contour lost--> lost
    any phase but estop --driver error--> fault
    any phase --estop--> estop
    lost, fault --reset--> idle (fault: only once the drivers reconfigure)    estop --reset--> idle

A refused transition raises :class:`IllegalTransition` with the reason, and nothing changes: the
daemon turns it into an error reply. The table is the single source of which command is legal when.
"""

from __future__ import annotations

from daemon.errors import Refused
from protocol.messages import Phase

WORKING = frozenset({Phase.INITIALIZING, Phase.TEACHING, Phase.CALIBRATING, Phase.MOVING, Phase.TRACKING,
                     Phase.POSITIONING, Phase.HOLDING})
"""Phases in which a task runs; ``stop`` ends any of them."""

MOTION = frozenset({Phase.CALIBRATING, Phase.MOVING, Phase.TRACKING, Phase.POSITIONING, Phase.HOLDING})
"""Phases in which the arm may move."""

_TRANSITIONS: dict[Phase, frozenset[Phase]] = {
    Phase.IDLE: frozenset({Phase.INITIALIZING, Phase.TEACHING, Phase.CALIBRATING, Phase.MOVING, Phase.TRACKING,
                           Phase.POSITIONING}),
    Phase.INITIALIZING: frozenset({Phase.IDLE, Phase.CALIBRATING, Phase.POSITIONING, Phase.TRACKING}),
    Phase.TEACHING: frozenset({Phase.IDLE}),
    Phase.CALIBRATING: frozenset({Phase.IDLE, Phase.POSITIONING, Phase.TRACKING}),
    Phase.MOVING: frozenset({Phase.IDLE}),
    Phase.TRACKING: frozenset({Phase.IDLE}),
    Phase.POSITIONING: frozenset({Phase.IDLE, Phase.HOLDING}),
    Phase.HOLDING: frozenset({Phase.IDLE, Phase.INITIALIZING, Phase.TEACHING, Phase.CALIBRATING, Phase.MOVING,
                              Phase.TRACKING, Phase.POSITIONING}),
    Phase.LOST: frozenset({Phase.IDLE}),
    Phase.FAULT: frozenset({Phase.IDLE}),
    Phase.ESTOP: frozenset({Phase.IDLE}),
}
_ALWAYS = {Phase.LOST: frozenset(WORKING | {Phase.IDLE}), Phase.FAULT: frozenset(set(Phase) - {Phase.ESTOP}),
           Phase.ESTOP: frozenset(Phase)}
"""Transitions allowed from many phases: loss of the contour, a fault, the emergency stop."""


class IllegalTransition(Refused):
    """A transition the table does not allow; the message says from where, to where, and why not."""


def check(current: Phase, target: Phase) -> None:
    """Raise :class:`IllegalTransition` unless ``current -> target`` is allowed."""
    if target in _TRANSITIONS[current] or current in _ALWAYS.get(target, frozenset()):
        return
    if current is Phase.ESTOP:
        why = "the emergency stop is latched until reset"
    elif current in (Phase.LOST, Phase.FAULT):
        why = f"the daemon is in {current.value}; reset first"
    elif current in WORKING:
        why = f"a task is running ({current.value}); stop it first"
    else:
        why = "not a legal transition"
    raise IllegalTransition(f"cannot go from {current.value} to {target.value}: {why}")
