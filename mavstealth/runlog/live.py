"""A live view: the run log's channels served over the Foxglove WebSocket protocol while the vehicles fly.

:class:`LiveServer` wraps foxglove-sdk's WebSocket server (``foxglove.start_server``; the
protocol is the SDK's, not written here), on 127.0.0.1 by default. Each topic is advertised
with the schema the run log registers for it (``jsonschema``, JSON messages: the official
Foxglove files verbatim for ``foxglove.*``), so Foxglove's Map, 3D, Plot and Log panels draw
the live flight exactly as they draw the file afterwards. :meth:`publish` takes the run log's
:class:`~mavstealth.runlog.messages.LogMessage` s (``/flown/*`` of
:class:`~mavstealth.runlog.flown_track.FlownTrackStream`, or any other run log topic).

Connect Foxglove (desktop or app) with "Open connection" -> "Foxglove WebSocket" ->
``ws://127.0.0.1:8765``.
"""

from __future__ import annotations

import threading
from typing import Iterable

from mavstealth.model.errors import MavstealthError
from mavstealth.runlog import schemas as rs
from mavstealth.runlog.messages import LogMessage, dumps

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765


def parse_live_address(text: str | None) -> tuple[str, int]:
    """``HOST:PORT``, ``:PORT`` or ``PORT`` (``None`` or empty: 127.0.0.1:8765); a bad one names the rule."""
    if not text:
        return DEFAULT_HOST, DEFAULT_PORT
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = "", text
    host = host.strip("[]") or DEFAULT_HOST
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not 0 <= number <= 65535 or not host:
        raise MavstealthError(f"--live {text[:80]!r}: must be HOST:PORT, :PORT or PORT with a port in [0, 65535] "
                              f"(default {DEFAULT_HOST}:{DEFAULT_PORT}; 0 picks a free port)")
    return host, number


class LiveServer:
    """A Foxglove WebSocket server of run log topics (use as a context manager, or :meth:`close`).

    Parameters
    ----------
    host, port : str, int
        Where to listen (port 0: a free port, see :attr:`port`).
    name : str
        The server name the client shows.
    """

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, *, name: str = "mavstealth"):
        import foxglove

        self._foxglove = foxglove
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port, context=self._context)
        except Exception as exc:  # the SDK raises its own error for a port in use
            raise MavstealthError(f"--live {host}:{port}: cannot serve: {exc}") from None
        self.host = host
        self._channels: dict[str, object] = {}
        self._lock = threading.Lock()
        self.published = 0

    @property
    def port(self) -> int:
        return int(self._server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _channel(self, topic: str):
        ch = self._channels.get(topic)
        if ch is None:
            name = rs.schema_for_topic(topic)
            schema = self._foxglove.Schema(name=name, encoding="jsonschema", data=rs.schema_bytes(name))
            ch = self._foxglove.Channel(topic, schema=schema, message_encoding="json", context=self._context)
            self._channels[topic] = ch
        return ch

    def advertise(self, topics: Iterable[str]) -> None:
        """Create the channels of ``topics`` now, before clients connect: a channel created while a
        client was connecting has been seen missing at that client (foxglove-sdk 0.30.3)."""
        with self._lock:
            for topic in topics:
                self._channel(topic)

    def publish(self, messages: Iterable[LogMessage]) -> None:
        """Send run log messages to every subscribed client (thread-safe; never blocks on a client)."""
        with self._lock:
            for m in messages:
                data = m.data if isinstance(m.data, bytes) else dumps(m.data)
                self._channel(m.topic).log(data, log_time=int(m.log_time_ns))
                self.published += 1

    def close(self) -> None:
        self._server.stop()

    def __enter__(self) -> "LiveServer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["DEFAULT_HOST", "DEFAULT_PORT", "LiveServer", "parse_live_address"]
