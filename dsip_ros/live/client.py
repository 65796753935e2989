"""A small client of the Foxglove WebSocket protocol: what a viewer does, for the bench and tests.

It connects with the protocol's subprotocol, reads the server's ``advertise`` (JSON text
messages), subscribes to every advertised channel and collects the binary ``message data``
frames: opcode 1, uint32 subscription id, uint64 log time (ns), then the encoded message, all
little-endian. Runs on a thread of its own (``start`` / ``stop``).
"""

from __future__ import annotations

import json
import struct
import threading
import time
from dataclasses import dataclass, field

from dsip_ros.live.server import SUBPROTOCOL

OP_MESSAGE_DATA = 0x01
_HEADER = struct.Struct("<BIQ")


class LiveClientError(RuntimeError):
    """The server could not be reached or spoke something else."""


@dataclass(frozen=True)
class ChannelInfo:
    id: int
    topic: str
    encoding: str
    schema_name: str
    schema: str                   # as advertised (base64 of a FileDescriptorSet for protobuf)
    schema_encoding: str


@dataclass
class Received:
    channels: dict[int, ChannelInfo] = field(default_factory=dict)     # by channel id
    counts: dict[str, int] = field(default_factory=dict)               # messages by topic
    last: dict[str, bytes] = field(default_factory=dict)               # newest payload by topic
    bytes_total: int = 0


class LiveClient:
    """Subscribes to every channel of the server at ``url`` and keeps what arrives."""

    def __init__(self, url: str, keep_last: bool = True, connect_timeout_s: float = 10.0) -> None:
        self.url = url
        self.connect_timeout_s = connect_timeout_s
        self.keep_last = keep_last
        self.received = Received()
        self.subprotocol: str | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._connected = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="live-client", daemon=True)
        self._subscriptions: dict[int, str] = {}

    def start(self, timeout_s: float = 10.0, wait: bool = True) -> LiveClient:
        """Connect on the client's thread; with ``wait``, return once connected (LiveClientError
        after ``timeout_s``), else at once (the thread keeps trying for ``connect_timeout_s``)."""
        self._thread.start()
        if wait and not self._connected.wait(timeout_s):
            self.stop()
            raise LiveClientError(f"no connection to {self.url} within {timeout_s} s: {self._error}")
        return self

    def _run(self) -> None:
        from websockets.exceptions import ConnectionClosed
        from websockets.sync.client import connect

        deadline = time.monotonic() + self.connect_timeout_s
        while not self._stop.is_set():
            try:
                with connect(self.url, subprotocols=[SUBPROTOCOL], open_timeout=5, max_size=None,
                             proxy=None) as ws:
                    self.subprotocol = ws.subprotocol
                    self._connected.set()
                    self._serve(ws)
                return
            except ConnectionClosed:
                return
            except OSError as exc:        # the server is not listening yet
                self._error = exc
                if time.monotonic() > deadline:
                    return
                time.sleep(0.1)
            except Exception as exc:      # a handshake the server refused
                self._error = exc
                return

    def _serve(self, ws) -> None:
        next_id = 0
        while not self._stop.is_set():
            try:
                msg = ws.recv(timeout=0.1)
            except TimeoutError:
                continue
            if isinstance(msg, str):
                body = json.loads(msg)
                if body.get("op") == "advertise":
                    subs = []
                    for ch in body.get("channels", []):
                        info = ChannelInfo(id=int(ch["id"]), topic=ch["topic"], encoding=ch["encoding"],
                                           schema_name=ch["schemaName"], schema=ch.get("schema", ""),
                                           schema_encoding=ch.get("schemaEncoding", ""))
                        with self._lock:
                            self.received.channels[info.id] = info
                        subs.append({"id": next_id, "channelId": info.id})
                        self._subscriptions[next_id] = info.topic
                        next_id += 1
                    if subs:
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                continue
            if len(msg) < _HEADER.size or msg[0] != OP_MESSAGE_DATA:
                continue
            _, sub_id, _log_ns = _HEADER.unpack_from(msg)
            topic = self._subscriptions.get(sub_id, f"?{sub_id}")
            with self._lock:
                r = self.received
                r.counts[topic] = r.counts.get(topic, 0) + 1
                r.bytes_total += len(msg)
                if self.keep_last:
                    r.last[topic] = bytes(msg[_HEADER.size:])

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    def count(self, topic: str) -> int:
        with self._lock:
            return self.received.counts.get(topic, 0)

    def wait_for(self, topic: str, n: int = 1, timeout_s: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.count(topic) >= n:
                return True
            time.sleep(0.02)
        return self.count(topic) >= n

    def topics(self) -> dict[str, ChannelInfo]:
        with self._lock:
            return {c.topic: c for c in self.received.channels.values()}

    def last(self, topic: str) -> bytes | None:
        with self._lock:
            return self.received.last.get(topic)

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)

    def __enter__(self) -> LiveClient:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
