"""A client of Foxglove's WebSocket protocol (subprotocol ``foxglove.websocket.v1``), written
on ``websockets`` from the protocol's specification, for the tests of ``cdmp view``.

It offers both names of the protocol, as the Foxglove app does: ``foxglove.websocket.v1`` (the
specification's) and ``foxglove.sdk.v1``, the same protocol under the name the ``foxglove-sdk``
server (0.30) and ``foxglove_bridge`` 3.x accept, and nothing else: offered only the old name,
they refuse the handshake (HTTP 400, "Missing expected sec-websocket-protocol header").

It does what the Foxglove app does with a server: reads ``serverInfo`` and the ``advertise``
messages, sends ``subscribe`` for the topics it wants, decodes binary Message Data frames
(opcode 0x01: uint32 subscription id, uint64 log time [ns], payload; little-endian) and asks for
assets (``fetchAsset``, answered by opcode 0x04). :meth:`FoxgloveClient.decode` reads a message
by its channel's advertised encoding: JSON as JSON, protobuf with the ``FileDescriptorSet`` the
channel advertised (tests/_lib/protobuf_wire.py, a decoder of the wire format written here).
"""

from __future__ import annotations

import base64
import json
import struct
import time
from typing import Any, NamedTuple

from protobuf_wire import ProtoSchema
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

SUBPROTOCOLS = ("foxglove.websocket.v1", "foxglove.sdk.v1")
_MESSAGE_DATA = 0x01
_FETCH_ASSET_RESPONSE = 0x04


class Received(NamedTuple):
    topic: str
    log_time_ns: int
    payload: bytes

    def json(self) -> Any:
        return json.loads(self.payload)


class FoxgloveClient:
    """One connection to a Foxglove WebSocket server (a context manager)."""

    def __init__(self, url: str, *, open_timeout: float = 10.0) -> None:
        # no keepalive pings of our own: a test thread busy judging must not end the link
        self._connect = connect(url, subprotocols=list(SUBPROTOCOLS), open_timeout=open_timeout,
                                proxy=None, max_size=None, ping_interval=None)
        self.ws = self._connect.__enter__()
        self.server_info: dict | None = None
        self.channels: dict[int, dict] = {}  # channel id -> advertised channel
        self._subs: dict[int, str] = {}  # subscription id -> topic
        self._next_sub = 1
        self._assets: dict[int, tuple[int, str, bytes]] = {}
        self.statuses: list[dict] = []
        self.received: list[Received] = []
        self._schemas: dict[str, ProtoSchema] = {}  # protobuf topic -> its advertised schema
        self._decoded: dict[int, tuple[Received, Any]] = {}  # id -> (message, decoded)

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._connect.__exit__(None, None, None)

    @property
    def subprotocol(self) -> str | None:
        return self.ws.subprotocol

    def topics(self) -> dict[str, dict]:
        return {c["topic"]: c for c in self.channels.values()}

    def _handle(self, frame: str | bytes) -> Received | None:
        if isinstance(frame, str):
            msg = json.loads(frame)
            op = msg.get("op")
            if op == "serverInfo":
                self.server_info = msg
            elif op == "advertise":
                for c in msg["channels"]:
                    self.channels[c["id"]] = c
            elif op == "unadvertise":
                for cid in msg["channelIds"]:
                    self.channels.pop(cid, None)
            elif op == "status":
                self.statuses.append(msg)
            return None
        opcode = frame[0]
        if opcode == _MESSAGE_DATA:
            sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
            rec = Received(self._subs.get(sub_id, "?"), log_time, bytes(frame[13:]))
            self.received.append(rec)
            return rec
        if opcode == _FETCH_ASSET_RESPONSE:
            request_id, status, n = struct.unpack_from("<IBI", frame, 1)
            error = bytes(frame[10:10 + n]).decode()
            self._assets[request_id] = (status, error, bytes(frame[10 + n:]))
        return None

    def decode(self, message: Received) -> Any:
        """A received message as a dict, by its channel's advertised ``encoding``: ``json``,
        or ``protobuf`` (field names as in the schema: a Foxglove time is
        ``{seconds, nanos}``).

        Raises:
            ValueError: another encoding, or bytes that are not the advertised message.
        """
        known = self._decoded.get(id(message))
        if known is not None and known[0] is message:
            return known[1]
        channel = self.topics()[message.topic]
        if channel["encoding"] == "json":
            return json.loads(message.payload)
        if channel["encoding"] != "protobuf" or channel.get("schemaEncoding") != "protobuf":
            raise ValueError(f"{message.topic}: cannot decode {channel['encoding']!r}")
        schema = self._schemas.get(message.topic)
        if schema is None:
            schema = self._schemas[message.topic] = ProtoSchema(
                base64.b64decode(channel["schema"]))
        body = schema.decode(message.payload, channel["schemaName"])
        self._decoded[id(message)] = (message, body)
        return body

    def pump(self, timeout: float) -> Received | None:
        """Handle the next frame (waiting at most ``timeout`` [s]); the message, if data."""
        try:
            frame = self.ws.recv(timeout=timeout)
        except TimeoutError:
            return None
        return self._handle(frame)

    def wait_topics(self, topics, timeout: float = 20.0) -> dict[str, dict]:
        """Pump until every topic in ``topics`` is advertised; the advertised channels."""
        deadline = time.monotonic() + timeout
        while not set(topics) <= set(self.topics()):
            if time.monotonic() > deadline:
                raise TimeoutError(f"not advertised within {timeout} s: "
                                   f"{sorted(set(topics) - set(self.topics()))}; "
                                   f"have {sorted(self.topics())}")
            self.pump(0.2)
        return {t: self.topics()[t] for t in topics}

    def subscribe(self, *topics: str) -> None:
        channels = self.wait_topics(topics)
        subs = []
        for topic in topics:
            sid = self._next_sub
            self._next_sub += 1
            self._subs[sid] = topic
            subs.append({"id": sid, "channelId": channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def collect(self, until, timeout: float) -> list[Received]:
        """Pump until ``until(self.received)`` is true; the messages received."""
        deadline = time.monotonic() + timeout
        while not until(self.received):
            if time.monotonic() > deadline:
                counts = {}
                for r in self.received:
                    counts[r.topic] = counts.get(r.topic, 0) + 1
                raise TimeoutError(f"condition not met within {timeout} s; received {counts}")
            try:
                self.pump(0.2)
            except ConnectionClosed as e:
                raise AssertionError(f"the server closed the connection: {e}") from None
        return self.received

    def fetch_asset(self, uri: str, timeout: float = 10.0) -> tuple[int, str, bytes]:
        """``(status, error, data)`` of a fetchAsset request (status 0: found)."""
        request_id = len(self._assets) + 100
        self.ws.send(json.dumps({"op": "fetchAsset", "uri": uri, "requestId": request_id}))
        deadline = time.monotonic() + timeout
        while request_id not in self._assets:
            if time.monotonic() > deadline:
                raise TimeoutError(f"no answer to fetchAsset {uri!r} within {timeout} s")
            self.pump(0.2)
        return self._assets[request_id]
