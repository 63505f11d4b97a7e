"""Structured logs: one line per record, ``key=value`` pairs, journald-friendly.

No timestamps (journald and most collectors add their own), a syslog priority prefix ``<N>`` when
stderr is connected to the journal (``$JOURNAL_STREAM``), so ``journalctl -p warning`` filters
properly, and fields a script can grep: ``level``, ``logger``, ``msg`` and any ``extra`` the caller
passes as ``fields``.
"""

from __future__ import annotations

import logging
import os
import sys
from typing import Any

_PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3, logging.CRITICAL: 2}


def _quote(value: object) -> str:
    text = str(value)
    if text and all(c.isalnum() or c in "._-/:+" for c in text):
        return text
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


class LogfmtFormatter(logging.Formatter):
    def __init__(self, journal: bool) -> None:
        super().__init__()
        self.journal = journal

    def format(self, record: logging.LogRecord) -> str:
        fields = {"level": record.levelname.lower(), "logger": record.name, "msg": record.getMessage()}
        fields.update(getattr(record, "fields", {}))
        if record.exc_info:
            fields["exc"] = self.formatException(record.exc_info)
        line = " ".join(f"{k}={_quote(v)}" for k, v in fields.items())
        return f"<{_PRIORITY.get(record.levelno, 6)}>{line}" if self.journal else line


def _not_a_split_frame(record: logging.LogRecord) -> bool:
    """python-can's socketcand client warns each time a frame is split across two TCP reads, which
    is how a stream behaves; it then waits for the rest. Its other warnings (bad data) stay."""
    return not record.getMessage().startswith("Got incomplete message")


CHATTY = ("canopen",)
"""Libraries that narrate every step at INFO (canopen: each PDO mapping entry, ~250 lines per
configure of six drives): kept to WARNING unless the daemon logs at debug."""


def set_level(level: str) -> None:
    """The daemon's log level, ``CHATTY`` libraries included (at start and on SIGHUP)."""
    logging.getLogger().setLevel(level.upper())
    for name in CHATTY:
        logging.getLogger(name).setLevel(logging.NOTSET if level == "debug" else logging.WARNING)


class _Stderr(logging.StreamHandler):  # type: ignore[type-arg]
    """A handler that writes to whatever ``sys.stderr`` is when a record comes, not the stream it
    was made with: a caller that swaps stderr (a test's capture, then closed) keeps its logs."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property  # type: ignore[override]
    def stream(self) -> Any:
        return sys.stderr

    @stream.setter
    def stream(self, value: Any) -> None:
        pass


def setup(level: str) -> None:
    """Route every logger to stderr in this format at ``level``."""
    handler = _Stderr()
    handler.setFormatter(LogfmtFormatter(journal=bool(os.environ.get("JOURNAL_STREAM"))))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    set_level(level)
    socketcand = logging.getLogger("can.interfaces.socketcand.socketcand")
    if _not_a_split_frame not in socketcand.filters:
        socketcand.addFilter(_not_a_split_frame)
