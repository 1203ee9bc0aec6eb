"""``harvest foxglove``: a live Foxglove WebSocket server (foxglove-sdk) that republishes the Zenoh streams with
the channels and encodings of a recording, so Foxglove connects to a running robot with the same layout.

- every harvest stream on its own key as a ``protobuf`` channel whose schema is the message's FileDescriptorSet
  (what the recorder writes), passed through byte for byte;
- the Foxglove channels ``<key>/foxglove/...`` from the recorder's own :class:`~.foxglove.FoxgloveDeriver`
  (images, depth, annotations, link transforms, the arm, fruit markers).

Threads: the Zenoh callback logs the raw bytes (the SDK queues them per client, dropping the oldest for a slow
one) and hands the streams with a Foxglove view to a small newest-wins queue per topic; one thread decodes and derives.
When the derive thread falls behind, the superseded messages are counted (``foxglove_behind``), as in the
recorder. The SDK is imported when the bridge starts (the ``live`` extra), never at import.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import zenoh
from google.protobuf.message import Message

from harvest.v1 import health_pb2
from harvest_core.channels import KeyedLatestChannel
from harvest_core.errors import ConfigError
from harvest_core.service import ServiceNode, ServiceSpec

from .config import DEFAULT_PORT, BridgeConfig, FoxgloveViewConfig  # noqa: F401 (BridgeConfig: its home)
from .constants import (
    CHANNEL_DERIVED_FROM,
    CHANNEL_STREAM,
    DROP_DERIVED_BEHIND,
    DROP_DERIVED_ERROR,
)
from .foxglove import FoxgloveDeriver
from .foxglove_scene import JsonMessage
from .recorder import Incoming
from .schemas import file_descriptor_set, message_type_for, stream_for_topic

log = logging.getLogger(__name__)

BRIDGE_READY_LINE = "foxglove bridge ready"  # logged once the server listens and the subscribers exist
_POLL_S = 0.1
_LOOP_S = 0.2


class ChannelSet:
    """foxglove-sdk channels by topic, created on first use with the recording's schema and encoding."""

    def __init__(self, foxglove: Any, context: Any) -> None:
        self._fg = foxglove
        self._ctx = context
        self._channels: dict[str, Any] = {}
        self._lock = threading.Lock()

    def _get(self, topic: str, schema_name: str, encoding: str, schema_encoding: str, data: bytes, meta: dict):
        with self._lock:
            ch = self._channels.get(topic)
            if ch is None:
                schema = self._fg.Schema(name=schema_name, encoding=schema_encoding, data=data)
                ch = self._fg.Channel(topic, schema=schema, message_encoding=encoding, context=self._ctx, metadata=meta)
                self._channels[topic] = ch
                log.info("channel %s (%s)", topic, schema_name)
            return ch

    def log_protobuf(self, topic: str, message_type: type[Message], payload: bytes, log_time_ns: int, meta: dict):
        ch = self._get(
            topic, message_type.DESCRIPTOR.full_name, "protobuf", "protobuf", file_descriptor_set(message_type), meta
        )
        ch.log(payload, log_time=log_time_ns)

    def log_json(self, topic: str, message: JsonMessage, log_time_ns: int, meta: dict):
        ch = self._get(topic, message.schema_name, "json", "jsonschema", message.schema_bytes(), meta)
        ch.log(message.encode(), log_time=log_time_ns)

    def __len__(self) -> int:
        with self._lock:
            return len(self._channels)


class Bridge:
    """Zenoh subscribers -> foxglove-sdk channels (raw) and the deriver (Foxglove views)."""

    def __init__(self, node: ServiceNode, cfg: BridgeConfig, channels: ChannelSet) -> None:
        self.node = node
        self.cfg = cfg
        self.channels = channels
        self.deriver = FoxgloveDeriver(cfg.foxglove_view.deriver_options())
        self._derived_in: KeyedLatestChannel[tuple[Incoming, type[Message], str]] = KeyedLatestChannel(
            cfg.derived_queue, lambda _r: node.counters_for("foxglove").on_dropped(DROP_DERIVED_BEHIND)
        )
        self._types: dict[str, tuple[type[Message] | None, str]] = {}
        self._subs: list[Any] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._derive_loop, name="foxglove-derive", daemon=True)

    def start(self) -> None:
        self._thread.start()
        for key in self.cfg.keys:
            self._subs.append(self.node.session.declare_subscriber(key, self._on_sample))

    def stop(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._subs.clear()
        self._stop.set()
        self._derived_in.close()
        self._thread.join(5.0)

    # ---- Zenoh thread -------------------------------------------------------------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        topic = str(sample.key_expr)
        counters = self.node.counters_for(topic)
        counters.on_received()
        info = self._types.get(topic)
        if info is None:
            st = stream_for_topic(topic)
            info = self._types[topic] = (message_type_for(topic, str(sample.encoding)), st.name if st else "")
        mtype, stream_name = info
        if mtype is None:
            counters.on_dropped("unknown_type")
            return
        item = Incoming(topic, sample.payload.to_bytes(), str(sample.encoding), time.time_ns())
        if self.cfg.raw:
            self.channels.log_protobuf(topic, mtype, item.payload, item.log_time_ns, {CHANNEL_STREAM: stream_name})
        counters.on_processed()
        if stream_name in FoxgloveDeriver.STREAMS:
            self._derived_in.put(topic, (item, mtype, stream_name))

    # ---- derive thread ------------------------------------------------------------------------------------------
    def _derive_loop(self) -> None:
        while not self._stop.is_set():
            got = self._derived_in.get(_POLL_S)
            if got is None:
                continue
            item, mtype, stream_name = got
            try:
                for d in self.deriver.derive(item.topic, stream_name, mtype.FromString(item.payload)):
                    meta = {CHANNEL_DERIVED_FROM: item.topic}
                    if isinstance(d.message, JsonMessage):
                        self.channels.log_json(d.topic, d.message, item.log_time_ns, meta)
                    else:
                        payload = d.message.SerializeToString()
                        self.channels.log_protobuf(d.topic, type(d.message), payload, item.log_time_ns, meta)
                    self.node.counters_for(d.topic).on_processed()
            except Exception as exc:  # a malformed message costs its Foxglove view, not the bridge
                self.node.counters_for("foxglove").on_dropped(DROP_DERIVED_ERROR)
                log.debug("no Foxglove view of %s: %s", item.topic, exc)


def check_host(cfg: BridgeConfig) -> None:
    """A WebSocket in clear off loopback shows the robot's streams to the whole network: only with --insecure
    (``zenoh.insecure``), the same rule as a Zenoh listen endpoint (harvest_core.session)."""
    from harvest_core.session import loopback_host

    if not cfg.zenoh.insecure and not loopback_host(cfg.host):
        raise ConfigError(
            "host",
            f"refusing to serve ws://{cfg.host}:{cfg.port}: a plain WebSocket off loopback shows the robot's "
            "streams to anyone on the network; serve on 127.0.0.1 and tunnel (ssh -L), or pass --insecure on a "
            "trusted network",
        )


def run_bridge(node: ServiceNode, cfg: BridgeConfig) -> None:
    check_host(cfg)
    try:
        import foxglove
    except ImportError as exc:
        hint = f"foxglove-sdk is not installed: pip install 'harvest-record[live]' ({exc})"
        raise ConfigError("foxglove", hint) from None
    from .ws_front import SUBPROTOCOLS, WebSocketFront

    context = foxglove.Context()  # our own: nothing else in the process logs to this server
    # The SDK's server on loopback, behind our front on cfg.host:cfg.port: the front takes both subprotocol names
    # Foxglove clients use (the SDK takes only foxglove.sdk.v1) and refuses others with a reason (ws_front.py).
    server = foxglove.start_server(
        name=f"harvest {cfg.robot_id}", host="127.0.0.1", port=0, context=context,
        message_backlog_size=cfg.message_backlog,
    )  # fmt: skip
    refused = node.counters_for("foxglove/clients")
    try:
        front = WebSocketFront(cfg.host, cfg.port, server.port, refused.on_dropped).start()
    except OSError as exc:
        server.stop()
        raise ConfigError("port", f"cannot listen on {cfg.host}:{cfg.port}: {exc.strerror or exc}") from None
    bridge = Bridge(node, cfg, ChannelSet(foxglove, context))
    try:
        bridge.start()
        node.info["url"] = f"ws://{cfg.host}:{front.port}"
        node.set_state(health_pb2.HEALTH_OK)
        log.info("%s: ws://%s:%d <- %s", BRIDGE_READY_LINE, cfg.host, front.port, ", ".join(cfg.keys))
        log.info("clients may ask for the subprotocol %s", " or ".join(SUBPROTOCOLS))
        while not node.stop_event.wait(_LOOP_S):
            node.info["channels"] = str(len(bridge.channels))
    finally:
        bridge.stop()
        front.stop()
        server.stop()


BRIDGE_SPEC = ServiceSpec("foxglove", "live Foxglove WebSocket bridge of the harvest streams", BridgeConfig, run_bridge)
