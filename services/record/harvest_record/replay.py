"""Replay a recording on Zenoh as if it were live.

Each recorded topic that matches a harvest stream is republished on the same key with harvest_core's
``TypedPublisher`` for that stream (same encoding, congestion control and priority as the live publisher), with
the recorded payload bytes, at the recorded log-time spacing divided by ``rate``. Derived Foxglove channels and
keys that are no harvest stream are not replayed (they are reported). Unless ``keep_stamps`` is set, every stamp is
moved onto the current clock first (``restamp.py``), so that running services accept the replay, loop after loop.

Before anything is published, the whole file is read (``reader.validate``: every chunk decompressed and
CRC-checked, the summary against the file): a damaged recording publishes nothing, so a command recorded before
the damage never reaches a robot. Messages that move a robot (ArmCommand, JointTrajectory, GripperCommand; only
with ``actuation``) are stamped with the wall clock at the moment they are published, with or without
``keep_stamps``: a replayed command is a command given now, judged by the robot side's freshness check as such,
never a recorded command from the past (docs/record.md).
"""

from __future__ import annotations

import logging
import os
import statistics
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field

import zenoh
from google.protobuf.message import DecodeError as ProtobufDecodeError

from harvest_core.keys import Stream
from harvest_core.pubsub import TypedPublisher
from harvest_core.stats import StreamCounters

from . import reader
from .config import ReplayConfig
from .errors import TopicError
from .restamp import Restamper
from .schemas import stream_for_topic

log = logging.getLogger(__name__)

_MATCH_POLL_S = 0.02
# Streams whose messages make a robot move (or keep it moving: a replayed heartbeat would satisfy a robot's
# watchdog for a commander that is gone); replayed only with ReplayConfig.actuation.
ACTUATION_STREAMS = frozenset(
    {"arm_command", "arm_estop", "arm_reset", "joint_trajectory", "gripper_command", "heartbeat"}
)
# The message types of those streams that carry a command; their header stamp is the publish time (see above).
COMMAND_MESSAGES = frozenset({"harvest.v1.ArmCommand", "harvest.v1.JointTrajectory", "harvest.v1.GripperCommand"})
DROP_UNPARSEABLE = "unparseable"  # a recorded payload that is not its stream's message
LIVE_CHECK_TIMEOUT_S = 1.0  # for the services' liveliness and health replies
LATENESS_WINDOW = 100_000  # most recent messages kept for the lateness statistics


@dataclass
class ReplayPlan:
    streams: dict[str, Stream]  # topic -> stream it is replayed as
    skipped: dict[str, str]  # topic -> why it is not replayed
    input: str = ""  # the file this plan was made for, read whole and found sound


def plan(cfg: ReplayConfig) -> ReplayPlan:
    """Which topics of ``cfg.input`` are replayed, after reading the whole file (a damaged one raises
    CorruptRecordingError naming the file and byte); raises TopicError for a topic whose schema is wrong."""
    reader.validate(cfg.input, cfg.allow_truncated)
    selectors = [zenoh.KeyExpr(k) for k in cfg.topics]
    streams: dict[str, Stream] = {}
    skipped: dict[str, str] = {}
    for ch in reader.channels(cfg.input, cfg.allow_truncated):
        if selectors and not any(sel.intersects(zenoh.KeyExpr(ch.topic)) for sel in selectors):
            skipped[ch.topic] = "not selected"
            continue
        st = stream_for_topic(ch.topic)
        if st is None:
            skipped[ch.topic] = "derived channel" if "/foxglove/" in ch.topic else "no harvest stream"
            continue
        if st.name in ACTUATION_STREAMS and not cfg.actuation:
            skipped[ch.topic] = "moves the robot (replayed only with --actuation)"
            continue
        expected = st.message.DESCRIPTOR.full_name
        if ch.schema_name != expected:
            raise TopicError(
                f"{cfg.input}: topic {ch.topic} carries '{ch.schema_name or 'no schema'}', stream '{st.name}' "
                f"carries {expected}; it cannot be replayed as that stream"
            )
        streams[ch.topic] = st
    if not streams:
        raise TopicError(f"{cfg.input}: nothing to replay (topics: {skipped or 'none'})")
    return ReplayPlan(streams, skipped, cfg.input)


def stamp_now(message_type, data: bytes, now_ns: int) -> bytes:
    """``data`` with its header stamp set to ``now_ns`` (a command replayed is a command given now)."""
    msg = message_type.FromString(data)
    msg.header.stamp_ns = now_ns  # a command recorded without a header gets one
    return msg.SerializeToString()


@dataclass
class ReplayReport:
    published: Counter[str] = field(default_factory=Counter)
    unparseable: Counter[str] = field(default_factory=Counter)  # recorded payloads that did not parse: not replayed
    loops: int = 0
    duration_s: float = 0.0
    lateness_ms: deque[float] = field(default_factory=lambda: deque(maxlen=LATENESS_WINDOW))  # publish - due
    skipped: dict[str, str] = field(default_factory=dict)
    unmatched: list[str] = field(default_factory=list)  # topics nobody subscribed to within the wait
    restamp_offsets_ns: list[int] = field(default_factory=list)  # added to every stamp, one per pass

    def to_dict(self) -> dict:
        late = sorted(self.lateness_ms)
        return {
            "published": dict(self.published),
            "unparseable": dict(self.unparseable),
            "messages": sum(self.published.values()),
            "loops": self.loops,
            "duration_s": round(self.duration_s, 3),
            "lateness_ms": {
                "median": round(statistics.median(late), 3) if late else 0.0,
                "p99": round(late[min(len(late) - 1, int(0.99 * len(late)))], 3) if late else 0.0,
                "max": round(late[-1], 3) if late else 0.0,
            },
            "skipped": self.skipped,
            "unmatched": self.unmatched,
            "restamp_offsets_s": [round(o / 1e9, 6) for o in self.restamp_offsets_ns],
        }


def _matching(publisher: zenoh.Publisher) -> bool:
    status = publisher.matching_status  # a MatchingStatus at run time (the stubs say bool)
    return bool(getattr(status, "matching", status))


def wait_for_subscribers(
    session: zenoh.Session, topics: list[str], timeout_s: float, stop: threading.Event
) -> list[str]:
    """Wait until every topic has a matching subscriber (or the timeout); returns the unmatched topics."""
    probes = {t: session.declare_publisher(t) for t in topics}
    deadline = time.monotonic() + timeout_s
    try:
        while not stop.is_set():
            missing = [t for t, p in probes.items() if not _matching(p)]
            if not missing or time.monotonic() >= deadline:
                return missing
            stop.wait(_MATCH_POLL_S)
        return [t for t, p in probes.items() if not _matching(p)]
    finally:
        for p in probes.values():
            p.undeclare()


class Replayer:
    """Plays ``cfg.input`` on ``session`` until done or ``stop`` is set."""

    def __init__(
        self,
        session: zenoh.Session,
        cfg: ReplayConfig,
        stop: threading.Event | None = None,
        counters_for: Callable[[str], StreamCounters] | None = None,
        progress: Callable[[int], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        checked: ReplayPlan | None = None,
        wall_clock_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.session = session
        self.cfg = cfg
        self.stop = stop or threading.Event()
        # a plan made (and the file read whole) just before, e.g. by the CLI before it joined the network
        self.plan = checked if checked is not None and checked.input == cfg.input else plan(cfg)
        self._wall_clock_ns = wall_clock_ns
        self._counters_for = counters_for or (lambda k: StreamCounters(k))
        self._progress = progress
        self._clock = clock
        self._publishers: dict[str, TypedPublisher] = {}
        self._restamper = None if cfg.keep_stamps else Restamper()

    def _publisher(self, topic: str) -> TypedPublisher:
        pub = self._publishers.get(topic)
        if pub is None:
            st = self.plan.streams[topic]
            pub = TypedPublisher(self.session, topic, st.message, st.delivery, self._counters_for(topic))
            self._publishers[topic] = pub
        return pub

    def check_no_live_publisher(self) -> None:
        """Raise TopicError when a live service publishes a key this replay would publish: two timelines
        interleaved on one key (a live simulator's joint states and replayed ones) confuse every subscriber."""
        from harvest_core.commands import live_publishers

        live = live_publishers(self.session, LIVE_CHECK_TIMEOUT_S, exclude_pid=os.getpid())
        busy = {t: live[t] for t in sorted(self.plan.streams) if t in live}
        if busy:
            held = "; ".join(f"{t} by {', '.join(who)}" for t, who in busy.items())
            raise TopicError(
                f"live publishers already hold keys this replay would publish ({held}): stop them, leave the keys "
                "out with -t, or pass --force-live"
            )

    def run(self) -> ReplayReport:
        rep = ReplayReport(skipped=dict(self.plan.skipped))
        if self.cfg.force_live:
            log.warning("--force-live: replaying beside any live publisher of the same keys")
        else:
            self.check_no_live_publisher()
        for topic in self.plan.streams:  # declared up front so the network sees them before the first sample
            self._publisher(topic)
        if self.cfg.wait_for_subscribers_s > 0:
            rep.unmatched = wait_for_subscribers(
                self.session, sorted(self.plan.streams), self.cfg.wait_for_subscribers_s, self.stop
            )
            if rep.unmatched:
                log.warning(
                    "no subscriber after %.1f s on: %s", self.cfg.wait_for_subscribers_s, ", ".join(rep.unmatched)
                )
        span = reader.time_range(self.cfg.input, self.cfg.allow_truncated)
        if span is None:
            return rep
        start_ns = span[0] + int(self.cfg.start_s * 1e9)
        t_begin = self._clock()
        try:
            while not self.stop.is_set() and (self.cfg.loop == 0 or rep.loops < self.cfg.loop):
                if self._restamper is not None:
                    self._restamper.start_pass()
                self._play_once(start_ns, rep)
                if not self.stop.is_set():
                    rep.loops += 1
        finally:
            rep.duration_s = self._clock() - t_begin
            if self._restamper is not None:
                rep.restamp_offsets_ns = list(self._restamper.offsets_ns)
            for pub in self._publishers.values():
                pub.close()
            self._publishers.clear()
        return rep

    def _play_once(self, start_ns: int, rep: ReplayReport) -> None:
        first_log: int | None = None
        t0 = 0.0
        rate = self.cfg.rate
        for msg in reader.iter_messages(
            self.cfg.input, topics=self.plan.streams.keys(), start_ns=start_ns, allow_truncated=self.cfg.allow_truncated
        ):
            if self.stop.is_set():
                return
            now = self._clock()
            if first_log is None:
                first_log, t0 = msg.log_time_ns, now
            if not self.cfg.fast:
                due = t0 + (msg.log_time_ns - first_log) / 1e9 / rate
                if due > now and self.stop.wait(due - now):
                    return
                rep.lateness_ms.append((self._clock() - due) * 1e3)
            data = msg.data
            message_type = self.plan.streams[msg.topic].message
            try:
                if self._restamper is not None:
                    data = self._restamper.apply(message_type, data)
                if message_type.DESCRIPTOR.full_name in COMMAND_MESSAGES:
                    data = stamp_now(message_type, data, self._wall_clock_ns())
            except ProtobufDecodeError as exc:  # a recorded payload that does not parse: never published
                self._counters_for(msg.topic).on_dropped(DROP_UNPARSEABLE)
                rep.unparseable[msg.topic] += 1
                log.warning("%s: a message on %s does not parse as %s (%s): not replayed", self.cfg.input,
                            msg.topic, message_type.DESCRIPTOR.full_name, exc)  # fmt: skip
                continue
            self._publisher(msg.topic).put_bytes(data)
            rep.published[msg.topic] += 1
            if self._progress is not None:
                self._progress(1)
