"""The daemon's refusal: a command it will not carry out now, for a reason the user can act on."""

from __future__ import annotations


class Refused(Exception):
    """A request refused with a reason the user can act on, e.g. a phase that does not allow it
    (``a task is running (positioning); stop it first``), a template that was never taught, a goal
    out of the configured range, a move to an unknown configuration. The error reply carries the
    message. Anything else a command handler raises is a bug: logged, and answered as an internal
    error, never dressed up as a refusal."""
