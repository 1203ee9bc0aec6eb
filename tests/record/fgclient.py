"""A minimal Foxglove WebSocket protocol client for tests (the ``websockets`` package): reads the server's
advertisements, subscribes to every advertised channel, and yields (topic, schema name, log time, payload)."""

from __future__ import annotations

import json
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass

from websockets.sync.client import ClientConnection, connect

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
_MESSAGE_DATA = 0x01  # binary opcode: u8 opcode, u32 subscription id, u64 log time (little-endian), payload


@dataclass(frozen=True)
class Advertised:
    id: int
    topic: str
    encoding: str
    schema_name: str


class FoxgloveClient:
    """``with FoxgloveClient(url) as c: for ch, log_time, payload in c.messages(timeout_s): ...``"""

    def __init__(self, url: str, topics: set[str] | None = None) -> None:
        """``topics``: subscribe to only these (None: every advertised channel). A client that takes in every raw
        frame falls behind on a loaded machine, and the server then drops its oldest messages."""
        self._topics = topics
        self._connection = connect(url, subprotocols=SUBPROTOCOLS, max_size=None, open_timeout=5)
        self.channels: dict[int, Advertised] = {}
        self._subscriptions: dict[int, int] = {}  # subscription id -> channel id

    def __enter__(self) -> FoxgloveClient:
        self.ws: ClientConnection = self._connection.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self._connection.__exit__(*exc)

    def _on_text(self, text: str) -> None:
        msg = json.loads(text)
        if msg.get("op") != "advertise":
            return
        new = []
        for c in msg["channels"]:
            ch = Advertised(c["id"], c["topic"], c["encoding"], c.get("schemaName", ""))
            if ch.id not in self.channels:
                self.channels[ch.id] = ch
                if self._topics is None or ch.topic in self._topics:
                    new.append(ch)
        subs = []
        for ch in new:
            sub_id = len(self._subscriptions) + 1
            self._subscriptions[sub_id] = ch.id
            subs.append({"id": sub_id, "channelId": ch.id})
        if subs:
            self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def unsubscribe(self, topic: str) -> None:
        """Stop a channel's messages (those already queued still arrive). A test that has what it needs from a
        high-rate channel unsubscribes, so that the server's per-client backlog, which drops the oldest message
        when full, is not filled by it while the test waits for a low-rate one."""
        ids = [sub for sub, ch in self._subscriptions.items() if self.channels[ch].topic == topic]
        if ids:
            self.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": ids}))

    def messages(self, timeout_s: float) -> Iterator[tuple[Advertised, int, bytes]]:
        """(channel, log time ns, payload) of every message until ``timeout_s`` has passed."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                frame = self.ws.recv(timeout=left)
            except TimeoutError:
                return
            if isinstance(frame, str):
                self._on_text(frame)
                continue
            if frame[0] != _MESSAGE_DATA:
                continue
            sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
            yield self.channels[self._subscriptions[sub_id]], log_time, frame[13:]
