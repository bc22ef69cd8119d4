"""Foxglove live view: the analyzer's streams served over Foxglove's WebSocket protocol, so a
Foxglove app already open (desktop or app.foxglove.dev) shows poses, grammar, annotations and the
``foxglove.Log`` lines as they happen (``pagstream analyze --foxglove 127.0.0.1:8765``).

The server is foxglove-sdk's (optional extra ``pagstream[foxglove]``; 0.30 speaks the subprotocol
``foxglove.sdk.v1``). Channels carry exactly what ``--record`` writes to MCAP: topic
``/pag/<robot>/<stream>``, JSON messages, and the same JSON schemas (Foxglove's published
``foxglove.PoseInFrame``/``foxglove.Log``, pagstream's ``pag.*``), so a layout made on a recording
works live and back. Inputs are forwarded as received (a message the analyzer refuses is still
shown as it arrived, as in ``--record``). MCAP files stay with pagstream's writer: the SDK's closes
chunks by size only, while ``recover`` relies on chunks closed twice a second.

The server binds 127.0.0.1 unless told otherwise. A robot's channels, one per pagstream stream, are
all opened (advertised to every client) when its first message arrives, so a client has subscribed
to its grammar, annotations and outcome before their first message; at most ``max_channels`` stay open: the least
recently used one is closed (unadvertised) to make room, so names from the network cannot grow it
without bound. Each client has the SDK's backlog (1024 messages; the oldest are dropped for a slow
client). Like the Rerun sink, a problem here is a warning, never a stop of the analyzer.
"""

from __future__ import annotations

import logging
import threading
from collections import OrderedDict
from typing import Any

from pagstream.errors import OutputError, UsageError

__all__ = ["FoxgloveSink", "parse_address", "DEFAULT_ADDRESS"]

log = logging.getLogger(__name__)

DEFAULT_ADDRESS = "127.0.0.1:8765"
"""Where ``--foxglove`` with no value serves: loopback, Foxglove's default port."""
MAX_CHANNELS = 4096
STOP_WAIT_S = 2.0
"""How long (s) ``close`` waits for the SDK's server to stop."""


def parse_address(spec: str) -> tuple[str, int]:
    """``HOST:PORT``, ``PORT`` or ``[IPv6]:PORT`` -> (host, port); the host defaults to 127.0.0.1
    and port 0 picks a free one. UsageError naming the accepted forms."""
    host, sep, port = spec.rpartition(":")
    host = host.strip("[]") if sep else "127.0.0.1"
    port = port if sep else spec
    if not host or not port.isdigit() or not 0 <= int(port) < 65536:
        raise UsageError(f"--foxglove expects [HOST:]PORT (e.g. {DEFAULT_ADDRESS}), not {spec!r}")
    return host, int(port)


class FoxgloveSink:
    """A Foxglove WebSocket server with one channel per pagstream key.

    Parameters
    ----------
    host, port : where to listen (port 0: a free one, see ``port``)
    max_channels : channels kept open at once (least recently used closed first)
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, *, max_channels: int = MAX_CHANNELS):
        try:
            import foxglove
        except ImportError:
            raise UsageError(
                "--foxglove needs the Foxglove SDK: pip install 'pagstream[foxglove]' (foxglove-sdk)"
            ) from None
        self._fg = foxglove
        self._context = foxglove.Context()  # our own: never the SDK's global context
        try:
            self.server = foxglove.start_server(name="pagstream", host=host, port=port, context=self._context)
        except RuntimeError as err:
            raise OutputError(f"--foxglove {host}:{port}: cannot serve there ({err})") from None
        self.host, self.port = host, self.server.port
        self.max_channels = max_channels
        self._channels: OrderedDict[str, Any] = OrderedDict()
        self._schemas: dict[str, Any] = {}
        self._robots: OrderedDict[str, None] = OrderedDict()  # robots whose channels were opened
        self.sent = 0
        self.warnings: dict[str, int] = {}

    @classmethod
    def serve(cls, spec: str) -> FoxgloveSink:
        """The ``--foxglove [HOST:]PORT`` server, announced on stderr with the URL to open."""
        from pagstream.progress import status

        host, port = parse_address(spec)
        sink = cls(host, port)
        public = host not in ("127.0.0.1", "localhost", "::1")
        status(
            f"Foxglove live view on {sink.url}{' (reachable from other machines)' if public else ''}: in Foxglove, "
            "Open connection -> Foxglove WebSocket",
            always=True,
        )
        return sink

    @property
    def url(self) -> str:
        """The WebSocket URL to open in Foxglove ("Open connection" -> "Foxglove WebSocket")."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def put(self, key: str, data: bytes, log_time: int) -> None:
        """One message of ``pag/<robot>/<stream>`` (JSON bytes, log time in ns) to the clients
        subscribed to its channel; never raises."""
        try:
            ch = self._channels.get(key)
            if ch is None:
                ch = self._open_robot(key)
            else:
                self._channels.move_to_end(key)
            ch.log(data, log_time=log_time)
            self.sent += 1
        except Exception as err:  # a viewer problem must never stop the analyzer
            n = self.warnings.get(type(err).__name__, 0)
            self.warnings[type(err).__name__] = n + 1
            if n == 0:
                log.warning("foxglove: %s not sent (%s: %s); further ones are counted", key, type(err).__name__, err)

    def _open_robot(self, key: str):
        """The channel of ``key`` and, for a robot not seen yet, its other streams' channels too."""
        from pagstream import records

        try:
            robot, _ = records.split_topic(key)
        except records.DecodeError:
            return self._open(key)
        if robot not in self._robots:
            self._robots[robot] = None
            if len(self._robots) > self.max_channels:
                self._robots.popitem(last=False)
            for stream in records.RECORDS:
                other = records.key(robot, stream)
                if other != key and other not in self._channels:
                    self._open(other)
        return self._open(key)

    def _open(self, key: str):
        from pagstream.recorders.mcap_io import schema_for, schema_text

        while len(self._channels) >= self.max_channels:
            _, old = self._channels.popitem(last=False)
            old.close()
        name = schema_for(key)
        schema = self._schemas.get(name)
        if schema is None:
            schema = self._schemas[name] = self._fg.Schema(name=name, encoding="jsonschema", data=schema_text(name))
        ch = self._fg.Channel("/" + key, schema=schema, message_encoding="json", context=self._context)
        self._channels[key] = ch
        return ch

    def withdraw(self, robot: str) -> None:
        """Unadvertise a robot's channels (the analyzer dropped it): clients see it leave; a robot
        that comes back is advertised again."""
        prefix = f"pag/{robot}/"
        for key in [k for k in self._channels if k.startswith(prefix)]:
            self._channels.pop(key).close()
        self._robots.pop(robot, None)

    def close(self, timeout: float = STOP_WAIT_S) -> None:
        """Unadvertise every channel and stop the server (clients see it close). The SDK's stop
        waits for every client's queue, for ever with a client that stopped reading: it is given
        ``timeout`` seconds in a thread of its own, then the analyzer ends without it."""
        for ch in self._channels.values():
            ch.close()
        self._channels.clear()
        stopper = threading.Thread(target=self.server.stop, name="pagstream-foxglove-stop", daemon=True)
        stopper.start()
        stopper.join(timeout)
        if stopper.is_alive():
            from pagstream.cli import abandon_thread

            abandon_thread("the Foxglove server's stop")
            log.warning(
                "Foxglove server: not stopped after %g s (a client stopped reading); ending without it", timeout
            )
