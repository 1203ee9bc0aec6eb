"""The arm's command intake, without Zenoh: the freshness check of a command and the coalescing of e-stop
acknowledgements.

Freshness: an ArmCommand is refused when its ``header.stamp_ns`` (the sender's robot clock) is older than the
command TTL, stamped further ahead of the robot clock than the clock tolerance, or not stamped at all. ESTOP and
STOP are obeyed whatever their stamp: stopping is always safe (fail-safe), refusing a stale stop is not.

E-stop acknowledgements: every message on ``arm/estop`` latches the e-stop and is acknowledged, but a burst (a
flood, an operator hammering the button) must not turn into a burst of acknowledgements that queue behind each
other. :class:`EStopAcks` publishes the first message of a quiet period at once, on the caller's thread; the
messages that follow within ``period_s`` are acknowledged together by one result at the end of the period (or
as soon as ``max_ids`` of them wait), listing every command id it covers (``ArmResult.acknowledged_command_ids``,
newest last, ``command_id`` the newest).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from harvest.v1 import arm_pb2
from harvest_core.robot import BASE_FRAME
from harvest_core.robot_clock import estimate_ns

log = logging.getLogger(__name__)

# Obeyed whatever their stamp: they only stop the robot.
STAMP_EXEMPT = (arm_pb2.ARM_COMMAND_ESTOP, arm_pb2.ARM_COMMAND_STOP)


def command_staleness(
    cmd: arm_pb2.ArmCommand, now_ns: int, ttl_ns: int, future_tolerance_ns: int
) -> tuple[str, str] | None:
    """(counter reason, detail) when ``cmd`` must be refused for its stamp on the robot clock ``now_ns``; None
    when it is fresh or exempt (ESTOP, STOP)."""
    if cmd.type in STAMP_EXEMPT:
        return None
    stamp = int(cmd.header.stamp_ns)
    if stamp == 0:
        return "unstamped", "command has no header.stamp_ns (stamp it on the robot clock)"
    age_ns = int(now_ns) - stamp
    if -age_ns > future_tolerance_ns:
        return "future_stamp", (
            f"command stamped {-age_ns / 1e9:.3f} s ahead of the robot clock (tolerance {future_tolerance_ns / 1e9:g} s)"
        )
    if age_ns > ttl_ns:
        return "stale_command", f"command is {age_ns / 1e9:.3f} s old on the robot clock (TTL {ttl_ns / 1e9:g} s)"
    return None


def reset_before_estop(reset_stamp_ns: int, estop_robot_ns: int | None) -> str | None:
    """Why a RESET stamped ``reset_stamp_ns`` must not clear the e-stop, given the robot-clock time the newest
    e-stop message was taken in (None: none yet); None when it may. RESET and ESTOP come over different links, so
    a RESET may arrive after an ESTOP that was sent after it: a RESET clears only the e-stops taken in before it
    was stamped. A sender stamps from the robot's own clock, which it sees late (the joint states' transit), so an
    ESTOP sent after the RESET is always taken in after the RESET's stamp."""
    if estop_robot_ns is None or int(reset_stamp_ns) >= int(estop_robot_ns):
        return None
    return (
        f"an e-stop was taken in {(estop_robot_ns - reset_stamp_ns) / 1e9:.3f} s after this RESET was stamped: "
        "it may have been sent after it; send RESET again"
    )


def robot_now_ns(state, monotonic_s: float | None = None) -> int:
    """The robot clock now, from the newest robot ``state`` (its stamp, plus the time since it was received when
    the backend records that)."""
    received = getattr(state, "received_monotonic_s", None)
    if received is None:
        return int(state.stamp_ns)
    return estimate_ns(state.stamp_ns, received, time.monotonic() if monotonic_s is None else monotonic_s)


class EStopAcks:
    """Coalesces e-stop acknowledgements; ``publish(ids, messages)`` sends one (``ids``: the decodable ESTOPs'
    command ids in arrival order; ``messages``: how many e-stop messages it covers, undecodable ones included).

    Thread-safe: :meth:`add` is called from the e-stop subscriber's thread; a flusher thread of its own sends the
    acknowledgement that ends a burst."""

    def __init__(
        self,
        publish: Callable[[list[int], int], None],
        period_s: float = 0.002,
        max_ids: int = 256,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.publish = publish
        self.period_s = period_s
        self.max_ids = max_ids
        self._clock = clock
        self._cond = threading.Condition()
        self._ids: list[int] = []
        self._messages = 0
        self._next_s = float("-inf")  # no acknowledgement before this (the period after the last one)
        self._closed = False
        self.acks = 0  # acknowledgements published
        self.coalesced = 0  # messages acknowledged by an acknowledgement of another message
        self._thread: threading.Thread | None = None

    def start(self) -> EStopAcks:
        self._thread = threading.Thread(target=self._flusher, name="estop-acks", daemon=True)
        self._thread.start()
        return self

    def add(self, command_id: int | None) -> None:
        """One e-stop message, already latched; ``command_id`` None when it did not decode."""
        self.add_batch([] if command_id is None else [int(command_id)], 1)

    def add_batch(self, command_ids: list[int], messages: int) -> None:
        """``messages`` e-stop messages received together (already latched), of which ``command_ids`` decoded."""
        with self._cond:
            self._ids.extend(command_ids)
            self._messages += messages
            now = self._clock()
            if now < self._next_s and len(self._ids) < self.max_ids:
                self._cond.notify()  # the flusher sends it at the end of the period
                return
            batch = self._take(now)
        self._send(batch)

    def flush_due(self) -> bool:
        """Send what waits if its period is over (the flusher's step; tests call it with a fake clock)."""
        with self._cond:
            if not self._messages or self._clock() < self._next_s:
                return False
            batch = self._take(self._clock())
        self._send(batch)
        return True

    def _take(self, now: float) -> tuple[list[int], int]:
        batch = (self._ids, self._messages)
        self._ids, self._messages = [], 0
        self._next_s = now + self.period_s
        return batch

    def _send(self, batch: tuple[list[int], int]) -> None:
        ids, messages = batch
        self.acks += 1
        self.coalesced += messages - 1
        try:
            self.publish(ids, messages)
        except Exception:  # the latch holds whatever happens to its acknowledgement
            log.exception("publishing an e-stop acknowledgement failed")

    def _flusher(self) -> None:
        while True:
            with self._cond:
                while not self._messages and not self._closed:
                    self._cond.wait()
                if self._closed:
                    return
                wait_s = self._next_s - self._clock()
            if wait_s > 0:
                time.sleep(wait_s)  # the rest of the period: the burst's messages gather meanwhile
            self.flush_due()

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        self.flush_due()


def estop_ack(ids: list[int], robot_id: str, stamp_ns: int) -> arm_pb2.ArmResult:
    """The acknowledgement of a burst of e-stop messages whose decodable ones carried ``ids``."""
    r = arm_pb2.ArmResult(command_id=ids[-1] if ids else 0, kind=arm_pb2.RESULT_ACCEPTED, detail="e-stop latched")
    r.acknowledged_command_ids.extend(ids)
    r.header.robot_id, r.header.frame_id, r.header.stamp_ns = robot_id, BASE_FRAME, stamp_ns
    return r


def acknowledges(result: arm_pb2.ArmResult, command_id: int) -> bool:
    """Whether ``result`` acknowledges the ESTOP ``command_id`` (itself or within a coalesced burst)."""
    return result.detail == "e-stop latched" and (
        result.command_id == command_id or command_id in result.acknowledged_command_ids
    )


class RateBound:
    """At most ``rate_hz`` events per second with bursts of ``burst`` (a token bucket): the refusals the arm
    publishes. A flood of refused commands must not become a flood of results to every subscriber of
    arm/result (an e-stop acknowledgement would queue behind them at each receiver)."""

    def __init__(self, rate_hz: float, burst: int, clock: Callable[[], float] = time.monotonic) -> None:
        self.rate_hz, self.burst, self._clock = rate_hz, burst, clock
        self._tokens = float(burst)
        self._last = clock()
        self._lock = threading.Lock()
        self.withheld = 0

    def allow(self) -> bool:
        with self._lock:
            now = self._clock()
            self._tokens = min(self.burst, self._tokens + (now - self._last) * self.rate_hz)
            self._last = now
            if self._tokens >= 1.0:
                self._tokens -= 1.0
                return True
            self.withheld += 1
            return False
