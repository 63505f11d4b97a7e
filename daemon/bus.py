"""The daemon's zenoh interface: state and event publishers, command queryables, a liveliness token.

zenoh 1.10 has no asyncio API and runs callbacks on its own threads, where they must neither block
nor call zenoh. The queryable's callback therefore only hands the query to the event loop
(``call_soon_threadsafe``); the loop validates and answers it between control cycles, replying from
its own thread. A query must be answered exactly once and then dropped (``Query.drop``), which
finalizes it for the asker; every path below does both.

Publishers use ``CongestionControl.DROP``: a slow or stalled subscriber loses samples instead of
stalling the control cycle. State and event samples are ``express`` (sent at once, not batched):
a batched event was overtaken by the express state of the same cycle, and a client saw
``holding`` before the event that says why.
"""

from __future__ import annotations

import asyncio
import json
import logging
from collections.abc import Awaitable, Callable
from pathlib import Path

import zenoh

from protocol import messages as m
from protocol.config import Zenoh as ZenohSettings

log = logging.getLogger(__name__)

Handler = Callable[[str, bytes], "m.Reply | Awaitable[m.Reply]"]


def session_config(settings: ZenohSettings) -> zenoh.Config:
    """A zenoh configuration. With ``config_file`` (JSON5), the file unchanged plus only the fields
    the daemon's configuration sets explicitly (``--listen`` on the command line, say); without, our
    defaults: peer mode, listening on loopback only, no multicast scouting."""
    if settings.config_file is not None:
        config = zenoh.Config.from_json5(Path(settings.config_file).read_text())
        explicit = settings.model_fields_set
    else:
        config, explicit = zenoh.Config(), {"mode", "multicast_scouting", "listen", "connect"}
    values = {"mode": ("mode", settings.mode),
              "multicast_scouting": ("scouting/multicast/enabled", settings.multicast_scouting),
              "listen": ("listen/endpoints", settings.listen),
              "connect": ("connect/endpoints", settings.connect)}
    for field, (key, value) in values.items():
        if field in explicit:
            config.insert_json5(key, json.dumps(value))
    return config


class Bus:
    """The zenoh side of one daemon, open from construction until :meth:`close`."""

    def __init__(self, settings: ZenohSettings, robot_id: str, loop: asyncio.AbstractEventLoop,
                 handler: Handler) -> None:
        self.robot_id = robot_id
        self._loop = loop
        self._handler = handler
        self.session = zenoh.open(session_config(settings))
        try:
            self._state = self.session.declare_publisher(
                m.state_key(robot_id), congestion_control=zenoh.CongestionControl.DROP, express=True)
            self._event = self.session.declare_publisher(  # express too: else a cycle's state overtakes its event
                m.event_key(robot_id), congestion_control=zenoh.CongestionControl.DROP, express=True)
            self._queryable = self.session.declare_queryable(m.command_key(robot_id, "*"), self._on_query)
            self._token = self.session.liveliness().declare_token(m.liveliness_key(robot_id))
        except BaseException:
            self.session.close()
            raise
        self._pending: set[asyncio.Task[None]] = set()
        self.replies = 0

    def _on_query(self, query: zenoh.Query) -> None:
        """zenoh's thread: hand over and return at once."""
        try:
            self._loop.call_soon_threadsafe(self._answer, query)
        except RuntimeError:  # the loop is closed: we are shutting down
            query.drop()

    def _answer(self, query: zenoh.Query) -> None:
        """The loop's thread, between cycles."""
        verb = str(query.key_expr).rsplit("/", 1)[-1]
        payload = query.payload.to_bytes() if query.payload is not None else b""
        reply = self._handler(verb, payload)
        if isinstance(reply, m.Reply):
            self._send(query, reply)
            return
        task = self._loop.create_task(self._later(query, reply))
        self._pending.add(task)
        task.add_done_callback(self._pending.discard)

    async def _later(self, query: zenoh.Query, reply: Awaitable[m.Reply]) -> None:
        try:
            answer = await reply
        except Exception as err:
            answer = m.Reply(ok=False, error=f"internal error: {err}")
        self._send(query, answer)

    def _send(self, query: zenoh.Query, reply: m.Reply) -> None:
        try:
            body = reply.model_dump_json().encode()
            if reply.ok:
                query.reply(query.key_expr, body)
            else:
                query.reply_err(body)
            self.replies += 1
        except zenoh.ZError as err:
            log.warning("cannot reply to %s: %s", query.key_expr, err)
        finally:
            query.drop()

    def publish_state(self, state: m.State) -> None:
        self._state.put(state.model_dump_json().encode())

    def publish_event(self, event: m.Event) -> None:
        self._event.put(event.model_dump_json().encode())

    def close(self) -> None:
        """Undeclare everything (entities with callbacks live until undeclared) and close the session."""
        for task in self._pending:
            task.cancel()
        for entity in (self._token, self._queryable, self._event, self._state):
            try:
                entity.undeclare()
            except zenoh.ZError as err:
                log.debug("undeclare: %s", err)
        self.session.close()
