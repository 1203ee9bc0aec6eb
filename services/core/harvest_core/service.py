"""Service scaffolding: one place that wires a service's pure core to Zenoh.

A service module exposes a :class:`ServiceSpec`; ``harvest run <name>`` loads its config, opens a session and
calls ``spec.run(node, config)`` with a :class:`ServiceNode` that offers typed publishers/subscribers,
queryables, a liveliness token ``harvest/<robot>/alive/<name>`` (declared when the service first reports
OK: alive means ready), a health queryable
``harvest/<robot>/<name>/health`` (plus a periodic health stream) and a stop event set by SIGTERM/SIGINT.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

import zenoh
from google.protobuf.message import Message

from harvest.v1 import health_pb2

from . import __version__
from .config import ServiceConfig, config_summary, to_json
from .errors import DecodeError, QueryRefused
from .heartbeat import HeartbeatSender, HeartbeatWatchdog
from .keys import DEFAULT_CAMERA, Delivery, alive_key, config_key, health_key, health_stream_key, stream
from .pubsub import TypedPublisher, TypedSubscriber, decode, encoding_for
from .sdnotify import SystemdNotifier
from .session import open_session
from .stats import NEEDS_REASON, StreamCounters, default_reason

M = TypeVar("M", bound=Message)
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ServiceSpec:
    """What a service package exports for ``harvest run``."""

    name: str
    description: str
    config_type: type[ServiceConfig]
    run: Callable[[ServiceNode, Any], object]  # what it returns (a report) is not used by `harvest run`
    # `harvest run <name>` has a flag per config field (harvest_core.config.add_config_arguments); short names
    # for some: flag (without dashes) -> field path, e.g. {"strategy": "localisation.depth_strategy"}.
    flag_aliases: Mapping[str, str] = field(default_factory=dict)
    # Flags that are more than a field's value (one flag setting two fields): adds arguments, and maps parsed
    # args to "field=value" overrides.
    add_arguments: Callable[[argparse.ArgumentParser], None] | None = None
    overrides_from_args: Callable[[argparse.Namespace], list[str]] | None = None


class ServiceNode:
    """The Zenoh side of a running service, handed to ``ServiceSpec.run``."""

    def __init__(self, name: str, config: ServiceConfig, session: zenoh.Session, version: str = __version__) -> None:
        self.name = name
        self.version = version  # the service's own package version, reported in Health
        self.config = config
        self.robot = config.robot_id
        self.session = session
        self.stop_event = threading.Event()
        self.counters: dict[str, StreamCounters] = {}
        self._counters_lock = threading.Lock()  # streams may appear from Zenoh threads while health iterates
        self.info: dict[str, str] = {}
        self.systemd = SystemdNotifier()  # no-op unless started by systemd with Type=notify
        self._state: health_pb2.HealthState = health_pb2.HEALTH_STARTING
        self._detail = ""
        self._started = time.monotonic()
        self._closers: list[Callable[[], None]] = []
        self._health_seq = 0
        self._health_lock = threading.Lock()  # health replies come from concurrent queryable threads
        self._token: zenoh.LivelinessToken | None = None
        self._presence = False

    # ---- streams -------------------------------------------------------------------------------------
    def counters_for(self, key: str) -> StreamCounters:
        with self._counters_lock:
            if key not in self.counters:
                self.counters[key] = StreamCounters(key)
            return self.counters[key]

    def publisher(self, stream_name: str, camera: str = DEFAULT_CAMERA, realtime: bool | None = None) -> TypedPublisher:
        """``realtime`` overrides the stream's priority (e.g. e-stop acknowledgements among ordinary results)."""
        st = stream(stream_name)
        key = st.key(self.robot, camera)
        rt = st.realtime if realtime is None else realtime
        pub = TypedPublisher(
            self.session, key, st.message, st.delivery, self.counters_for(key), realtime=rt, express=st.express
        )
        self._closers.append(pub.close)
        return pub

    def subscriber(
        self,
        stream_name: str,
        camera: str = DEFAULT_CAMERA,
        capacity: int | None = None,
        on_message: Callable | None = None,
        key: str | None = None,
        decoder: Callable[[bytes], Any] | None = None,
    ) -> TypedSubscriber:
        st = stream(stream_name)
        key = key or st.key(self.robot, camera)
        sub = TypedSubscriber(
            self.session, key, st.message, st.delivery, self.counters_for(key), capacity, on_message, decoder
        )
        self._closers.append(sub.close)
        return sub

    def queryable(
        self,
        key: str,
        request_type: type[Message],
        reply_type: type[M],
        handler: Callable[[Any], M],
    ) -> None:
        """Answer queries on ``key``: the request is decoded from the query payload (empty = default). A handler
        raising :class:`QueryRefused` answers with its message as an error reply."""
        counters = self.counters_for(key)

        def on_query(query: zenoh.Query) -> None:
            counters.on_received()
            payload = query.payload.to_bytes() if query.payload is not None else b""
            try:
                request = decode(payload, request_type)
            except DecodeError as exc:
                counters.on_malformed()
                query.reply_err(f"malformed request: {exc}")
                return
            try:
                reply = handler(request)
            except QueryRefused as exc:
                counters.on_dropped(exc.reason)
                query.reply_err(str(exc))
                return
            except Exception as exc:
                counters.on_dropped("handler_error")
                log.exception("query handler for %s failed", key)
                query.reply_err(f"{type(exc).__name__}: {exc}")
                return
            query.reply(key, reply.SerializeToString(), encoding=encoding_for(reply_type))
            counters.on_processed()

        q = self.session.declare_queryable(key, on_query)
        self._closers.append(q.undeclare)

    # ---- heartbeats ----------------------------------------------------------------------------------
    def heartbeat(self, period_s: float) -> HeartbeatSender:
        """A sender of this service's heartbeats (``harvest/<robot>/heartbeat/<name>``); call ``beat()`` from
        the loop whose progress proves the service is in control, not from a thread of its own."""
        pub = self.publisher("heartbeat", camera=self.name)
        # the beats name this Zenoh session (its zid): the robot side's watchdog follows one sender (harvest_core.heartbeat)
        return HeartbeatSender(self.name, self.robot, period_s, pub.put, identity=str(self.session.info.zid()))

    def watch_commander(self, service: str, period_s: float) -> HeartbeatWatchdog:
        """A watchdog fed by ``service``'s heartbeats and tripped at once when its liveliness token goes."""
        watchdog = HeartbeatWatchdog(service, period_s)

        def on_beat(item) -> None:  # only a beat naming its sender, with an increasing counter, feeds it
            reason = watchdog.beat_message(item.message, self.robot)
            if reason is None:
                self.counters_for(item.key).on_processed()
            else:
                self.counters_for(item.key).on_dropped(reason)

        self.subscriber("heartbeat", camera=service, on_message=on_beat)

        def on_alive(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.DELETE:
                watchdog.lose(f"the liveliness token of {service} disappeared")

        sub = self.session.liveliness().declare_subscriber(alive_key(self.robot, service), on_alive)
        self._closers.append(sub.undeclare)
        return watchdog

    # ---- state ---------------------------------------------------------------------------------------
    def set_state(self, state: health_pb2.HealthState, reason: str = "") -> None:
        """Report the service's health; DEGRADED and ERROR need a ``reason`` (why, in words). The first OK or
        DEGRADED declares the liveliness token: a service is listed alive (``harvest status``, launch readiness)
        only once its subscriptions and queryables exist.

        A DEGRADED/ERROR without a reason is a bug in the service: it is logged, and the health carries what the
        counters say instead (:func:`harvest_core.stats.default_reason`), so `harvest status` always shows why."""
        reason = reason.strip()
        if state in NEEDS_REASON and not reason and (state, reason) != (self._state, self._detail):
            log.warning(
                "%s set %s without a reason; health reports the stream counters instead",
                self.name,
                health_pb2.HealthState.Name(state),
            )
        if (state, reason) != (self._state, self._detail) and self._token is not None:
            self.systemd.status(
                f"{self.name}: {health_pb2.HealthState.Name(state)}" + (f" ({reason})" if reason else "")
            )
        self._state, self._detail = state, reason
        if state in (health_pb2.HEALTH_OK, health_pb2.HEALTH_DEGRADED) and self._token is None and self._presence:
            token = self.session.liveliness().declare_token(alive_key(self.robot, self.name))
            self._token = token
            self._closers.append(token.undeclare)
            log.info("%s ready: liveliness %s", self.name, alive_key(self.robot, self.name))
            self.systemd.ready(f"{self.name}: {health_pb2.HealthState.Name(state)}")

    @property
    def stopping(self) -> bool:
        return self.stop_event.is_set()

    def stop(self) -> None:
        self.stop_event.set()

    def health(self) -> health_pb2.Health:
        msg = health_pb2.Health(
            service=self.name,
            version=self.version,
            state=self._state,
            uptime_s=time.monotonic() - self._started,
            pid=os.getpid(),
            hostname=socket.gethostname(),
            config_json=to_json(self.config),
        )
        msg.header.robot_id = self.robot
        msg.header.stamp_ns = time.time_ns()
        with self._health_lock:
            msg.header.seq = self._health_seq
            self._health_seq += 1
        with self._counters_lock:
            counters = list(self.counters.values())
        msg.streams.extend(c.to_proto() for c in counters)
        msg.info.update(self.info)
        # derived at each report, not when the state was set: the counters keep moving
        msg.detail = self._detail or (default_reason(msg.streams) if msg.state in NEEDS_REASON else "")
        return msg

    # ---- lifecycle -----------------------------------------------------------------------------------
    def _declare_presence(self) -> None:
        hk = health_key(self.robot, self.name)

        def on_health(query: zenoh.Query) -> None:
            query.reply(hk, self.health().SerializeToString(), encoding=encoding_for(health_pb2.Health))

        def on_config(query: zenoh.Query) -> None:
            query.reply(config_key(self.robot, self.name), to_json(self.config).encode())

        for k, cb in ((hk, on_health), (config_key(self.robot, self.name), on_config)):
            q = self.session.declare_queryable(k, cb)
            self._closers.append(q.undeclare)
        self._health_pub = TypedPublisher(
            self.session, health_stream_key(self.robot, self.name), health_pb2.Health, Delivery.LATEST
        )
        self._closers.append(self._health_pub.close)
        self._presence = True

    def _health_loop(self) -> None:
        linked: bool | None = None
        period_s = self.config.health_period_s
        if self.systemd.watchdog_s is not None:  # beat at least twice per WatchdogSec
            period_s = min(period_s, self.systemd.watchdog_s / 2)
        while not self.stop_event.wait(period_s):
            self.systemd.watchdog()
            if self.config.zenoh.mode == "client":
                linked = self._check_router_link(linked)
            try:
                self._health_pub.put(self.health())
            except Exception:  # health is best effort; never take the service down
                log.debug("health publish failed", exc_info=True)

    def _check_router_link(self, was: bool | None) -> bool:
        """Log when a client loses its router and when it has it back (Zenoh reconnects by itself)."""
        try:
            now = bool(list(self.session.info.routers_zid()))
        except Exception:
            log.debug("router link check failed", exc_info=True)
            return bool(was)
        if was is not None and now != was:
            if now:
                log.info("router link regained")
            else:
                log.warning("router link lost: nothing is sent or received until it returns")
            self.info["router_link_changes"] = str(int(self.info.get("router_link_changes", "0")) + 1)
        self.info["router_link"] = "up" if now else "down"
        return now

    def close(self) -> None:
        for closer in reversed(self._closers):
            try:
                closer()
            except Exception:
                log.debug("undeclare failed", exc_info=True)
        self._closers.clear()


def install_signal_handlers(stop_event: threading.Event) -> None:
    if threading.current_thread() is not threading.main_thread():
        return

    def handler(signum: int, _frame: object) -> None:
        log.info("received %s, stopping", signal.Signals(signum).name)
        stop_event.set()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


def service_version(spec: ServiceSpec) -> str:
    """``__version__`` of the package that defines the service (harvest_perception, ...), else core's."""
    package = sys.modules.get(spec.run.__module__.split(".")[0])
    return str(getattr(package, "__version__", __version__))


def run_service(
    spec: ServiceSpec,
    config: ServiceConfig,
    stop_event: threading.Event | None = None,
    session: zenoh.Session | None = None,
) -> None:
    """Run ``spec`` until it returns or a stop is requested. The config is logged once: a line at INFO (its
    digest and the fields set), the whole of it at DEBUG (``--log-level debug``; ``--print-config`` prints it)."""
    log.info("starting %s %s: %s", spec.name, service_version(spec), config_summary(config))
    log.debug("%s config:\n%s", spec.name, to_json(config))
    own_session = session is None
    session = session or open_session(config.zenoh, stop_event, wait_s=config.router_wait_s)
    node = ServiceNode(spec.name, config, session, version=service_version(spec))
    if stop_event is not None:
        node.stop_event = stop_event
    install_signal_handlers(node.stop_event)
    node._declare_presence()
    health_thread = threading.Thread(target=node._health_loop, name=f"{spec.name}-health", daemon=True)
    health_thread.start()
    try:
        spec.run(node, config)
    finally:
        node.systemd.stopping()
        node.set_state(health_pb2.HEALTH_STOPPING)
        node.stop_event.set()
        node.close()
        health_thread.join(timeout=2.0)
        node.systemd.close()
        if own_session:
            session.close()
        log.info("%s stopped", spec.name)
