"""The live view: a Foxglove WebSocket server (``contourd --live``), through the Foxglove SDK.

It serves the channels of :mod:`daemon.foxglove_view` on the address of ``[live]``, and the arm's
meshes as assets: the URDF on ``/robot_description`` names them ``package://...``, and Foxglove
fetches them from here, from the URDF's own directory tree and nowhere else. The server has no
authentication: it listens on loopback unless the configuration says another address.

Sending is off the loop's thread (:class:`~daemon.view_sink.ViewSink`), and the SDK keeps a bounded
backlog per client, dropping its oldest messages: a slow or absent viewer loses frames, never cycles.
"""

from __future__ import annotations

import logging

import foxglove

from daemon.foxglove_view import ViewOptions
from daemon.view_sink import ViewSink
from protocol.config import Live, is_loopback, live_address

log = logging.getLogger(__name__)

BACKLOG = 256
"""Messages the SDK keeps for one client that does not read (about 2 s of a cycle's messages at 10 Hz)."""


class LiveServer(ViewSink):
    """The server and the thread that feeds it (``close()`` stops both)."""

    def __init__(self, config: Live, options: ViewOptions, name: str = "contourd") -> None:
        super().__init__("live-view", config.queue, options)
        host, port = live_address(config.address)
        self.urdf_dir = options.arm.urdf.parent.resolve() if options.arm is not None else None
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port, context=self.context,
                                                 asset_handler=self.asset, message_backlog_size=BACKLOG)
        except RuntimeError as err:  # the SDK's FoxgloveError: the port is taken, the address not ours
            raise OSError(f"live view: cannot listen on {config.address}: "
                          f"{str(err).removeprefix('FoxgloveError: ')}") from None
        self.port = self._server.port
        note = "loopback only" if is_loopback(host) else "NOT loopback, and no authentication"
        log.info("live view for Foxglove on ws://%s:%d (%s)", host, self.port, note,
                 extra={"fields": {"event": "live"}})
        self.start()

    def asset(self, uri: str) -> bytes | None:
        """A mesh the URDF names, ``package://PKG/path`` (``PKG`` a directory beside the URDF, as
        pybullet_data lays out the xArm) or a path relative to the URDF, if it lies in the URDF's
        directory tree."""
        if self.urdf_dir is None:
            return None
        path = (self.urdf_dir / uri.removeprefix("package://")).resolve()
        return path.read_bytes() if path.is_relative_to(self.urdf_dir) and path.is_file() else None

    def _close_sink(self) -> None:
        self._server.stop()
        log.info("live view stopped (%d cycles and events sent, %d dropped)", self.written, self.dropped)
