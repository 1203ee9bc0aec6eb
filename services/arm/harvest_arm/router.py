"""Where every command to the arm goes, by the key it came on: the e-stop policy and the command intake.

Pure (no Zenoh): :class:`CommandRouter` is handed what the arm's intakes receive (``arm/estop`` samples in
batches, ``arm/command`` and ``arm/reset`` messages) and drives the executive, the e-stop latch and the e-stop
acknowledgements; the service (``service.py``) feeds it from its Zenoh sessions and threads, the tests from
plain objects. The rules (docs/arm.md, "E-stop"):

- Any message on ``arm/estop`` latches the e-stop, even one that does not decode (fail-safe); only ESTOPs'
  command ids are acknowledged. ESTOP on ``arm/command`` latches on arrival, ahead of any command.
- RESET is accepted only on ``arm/reset`` (its own permission). It drains what waits in the e-stop channel
  first, under the same lock as the e-stop, and clears only the e-stops taken in before its stamp
  (:class:`EStopTaken`): a RESET that overtakes an ESTOP sent after it (another link) clears nothing.
- Every other command waits in the router's queue (:attr:`CommandRouter.pending`, bounded: a flood beyond it is
  dropped as ``queue_full`` at the cost of a put, so the intake keeps its pace) with the e-stop epoch it arrived
  in, until the service's loop takes it (:meth:`CommandRouter.handle_next`). Every e-stop message starts a new
  epoch: a command that arrived in an earlier one is refused (``FAILURE_ESTOP``) when its turn comes, so nothing
  sent before an e-stop runs after its reset. Queued commands of the executive are drained at the latch.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, MutableMapping
from typing import Any

from harvest.v1 import arm_pb2
from harvest_arm.errors import ArmError
from harvest_arm.intake import EStopAcks, estop_ack, reset_before_estop, robot_now_ns
from harvest_core.channels import FifoChannel
from harvest_core.errors import DecodeError
from harvest_core.pubsub import RateLimitedLog, decode
from harvest_core.stats import StreamCounters

__all__ = ["ESTOP_BATCH", "CommandRouter", "EStopTaken"]

log = logging.getLogger(__name__)
ESTOP_BATCH = 4096  # handled at most under one hold of the safety lock
COMMAND_QUEUE = 1024  # commands taken in and not yet handled


class EStopTaken:
    """When the newest e-stop message (from any source) was taken in: monotonic, and on the robot clock when
    ``read_state()`` gives a state (a RESET stamped before it clears nothing: :func:`reset_before_estop`)."""

    def __init__(self, read_state: Callable[[], Any]) -> None:
        self.read_state = read_state
        self.monotonic_s: float | None = None
        self.robot_ns: int | None = None

    def mark(self) -> None:
        self.monotonic_s = time.monotonic()
        try:
            self.robot_ns = robot_now_ns(self.read_state())
        except ArmError:
            self.robot_ns = None

    def after(self, reset_stamp_ns: int) -> str | None:
        """Why a RESET stamped ``reset_stamp_ns`` must not clear the e-stop (one taken in after its stamp, or
        no robot clock to tell), or None."""
        if (taken_s := self.monotonic_s) is None:
            return None
        if (estop_robot_ns := self.robot_ns) is None:  # no robot state then: from the time since
            try:
                now_mono = time.monotonic()
                estop_robot_ns = robot_now_ns(self.read_state(), now_mono) - int((now_mono - taken_s) * 1e9)
            except ArmError as exc:
                return f"no robot clock to order this RESET after the e-stop: {exc}"
        return reset_before_estop(reset_stamp_ns, estop_robot_ns)


class CommandRouter:
    """``executive``: :class:`~harvest_arm.executive.ArmExecutive` (``on_command``, ``refuse``,
    ``refuse_if_stale``, ``send_urgent``); ``estop``: the :class:`~harvest_arm.safety.EStopLatch`; the three
    counters are those of ``arm/command``, ``arm/reset`` and ``arm/estop``; ``info``: health info (``estops``)."""

    def __init__(
        self,
        executive: Any,
        estop: Any,
        taken: EStopTaken,
        robot_id: str,
        commands: StreamCounters,
        resets: StreamCounters,
        estops: StreamCounters,
        ack_period_s: float,
        info: MutableMapping[str, str] | None = None,
    ) -> None:
        self.executive, self.estop, self.taken, self.robot_id = executive, estop, taken, robot_id
        self.commands, self.resets, self.estops = commands, resets, estops
        self.info: MutableMapping[str, str] = info if info is not None else {}
        self.epoch = 0  # e-stop messages so far, every source's: each starts a new epoch
        self.pending: FifoChannel = FifoChannel(COMMAND_QUEUE)  # (epoch on arrival, command)
        self.safety_lock = threading.Lock()
        self.acks = EStopAcks(self._ack, period_s=ack_period_s)
        # what waits in the e-stop channel, without blocking (the e-stop subscriber's try_recv; set by the service)
        self.pending_estop: Callable[[], Any | None] = lambda: None
        self._bad_estops = RateLimitedLog(every=10_000)

    def start(self) -> CommandRouter:
        self.acks.start()
        return self

    def close(self) -> None:
        self.acks.close()

    def _ack(self, ids: list[int], _messages: int) -> None:
        try:  # the robot clock now: a RESET stamped at or after it clears this e-stop (reset_before_estop)
            stamp = max(robot_now_ns(self.taken.read_state()), self.taken.robot_ns or 0)
        except ArmError:
            stamp = 0
        self.executive.send_urgent(estop_ack(ids, self.robot_id, stamp))

    # ---- e-stops ------------------------------------------------------------------------------------------------
    def _latched(self, messages: int) -> None:
        self.epoch += messages
        self.info["estops"] = str(self.epoch)

    def latch(self, command_id: int | None, reason: str) -> None:
        """One ESTOP taken in elsewhere than on arm/estop (ESTOP on arm/command)."""
        with self.safety_lock:
            self.taken.mark()
            self.estop.trigger(reason)  # logged, listeners run (the backend halts, queued commands dropped)
            self._latched(1)
        self.acks.add(command_id)

    def on_estops(self, samples: list) -> None:
        """A batch from arm/estop (``payload.to_bytes()``, ``encoding`` each; under ``safety_lock``): every
        message latches; ESTOPs' command ids are acknowledged, the rest are counted (fail-safe)."""
        counters = self.estops
        ids: list[int] = []
        reason = ""
        for sample in samples:
            counters.on_received()
            payload = sample.payload.to_bytes()
            cmd = None
            if not payload:
                counters.on_malformed("empty")
            else:
                try:
                    cmd = decode(payload, arm_pb2.ArmCommand, str(sample.encoding))
                except DecodeError:
                    counters.on_malformed()
            if cmd is not None and cmd.type == arm_pb2.ARM_COMMAND_ESTOP:
                ids.append(cmd.command_id)
                reason = reason or f"ESTOP command {cmd.command_id}"
            else:
                if cmd is not None:  # latched, but not acknowledged by id: only an ESTOP is
                    counters.on_dropped("not_estop")
                what = "an undecodable message" if cmd is None else f"a command of type {cmd.type}"
                self._bad_estops("%s on %s latched the e-stop (fail-safe)", what, counters.key)
                reason = reason or f"{what} on arm/estop (fail-safe)"
            counters.on_processed()
        self.taken.mark()
        self.estop.trigger(reason)  # logged, listeners run (the backend halts, queued commands dropped)
        self._latched(len(samples))
        self.acks.add_batch(ids, len(samples))

    def drain_estops(self) -> None:
        """What waits in the e-stop channel, handled now (under ``safety_lock``)."""
        batch: list = []
        while len(batch) < ESTOP_BATCH and (sample := self.pending_estop()) is not None:
            batch.append(sample)
        if batch:
            self.on_estops(batch)

    def serve_estops(self, recv: Callable[[], Any]) -> None:
        """The e-stop thread: ``recv()`` blocks for the next sample (raises when the intake closes), then the
        batch waiting behind it (``pending_estop``) is handled under one hold of the lock."""
        while True:
            try:
                first = recv()  # blocks in Zenoh, without the GIL
            except Exception:  # the subscriber was undeclared: the service stops
                return
            with self.safety_lock:
                self.on_estops([first])
                self.drain_estops()

    # ---- arm/reset ----------------------------------------------------------------------------------------------
    def on_reset(self, cmd: arm_pb2.ArmCommand) -> None:
        counters, ex = self.resets, self.executive
        if cmd.type != arm_pb2.ARM_COMMAND_RESET:
            counters.on_dropped("not_reset")
            ex.refuse(cmd.command_id, arm_pb2.FAILURE_BAD_COMMAND, "only RESET on this key")
            return
        if (stale := ex.refuse_if_stale(cmd)) is not None:
            counters.on_dropped(stale)
            return
        with self.safety_lock:
            self.drain_estops()  # what waits in the e-stop channel is taken in first
            if (why := self.taken.after(cmd.header.stamp_ns)) is not None:
                counters.on_dropped("estop_after_reset")
                ex.refuse(cmd.command_id, arm_pb2.FAILURE_ESTOP, f"refused: {why}")
                return
            ex.on_command(cmd)
        counters.on_processed()

    # ---- arm/command --------------------------------------------------------------------------------------------
    def on_command(self, cmd: arm_pb2.ArmCommand) -> None:
        counters, ex = self.commands, self.executive
        if cmd.type == arm_pb2.ARM_COMMAND_ESTOP:
            self.latch(cmd.command_id, f"ESTOP command {cmd.command_id} on arm/command")
            counters.on_processed()
            return
        if cmd.type == arm_pb2.ARM_COMMAND_RESET:
            counters.on_dropped("reset_not_permitted")
            ex.refuse(
                cmd.command_id,
                arm_pb2.FAILURE_BAD_COMMAND,
                f"RESET is accepted only on {self.resets.key} (its own permission)",
            )
            return
        if not self.pending.put((self.epoch, cmd)):
            counters.on_dropped("queue_full")

    def handle_next(self, timeout_s: float) -> bool:
        """Handle the next command that waits (up to ``timeout_s`` for one); False when none came."""
        got = self.pending.get(timeout=timeout_s)
        if got is None:
            return False
        arrived_in, cmd = got
        counters, ex = self.commands, self.executive
        if arrived_in != self.epoch:
            counters.on_dropped("estop_discarded")
            ex.refuse(cmd.command_id, arm_pb2.FAILURE_ESTOP, "discarded: arrived before an e-stop")
            return True
        if (stale := ex.refuse_if_stale(cmd)) is not None:
            counters.on_dropped(stale)
            return True
        try:
            ex.on_command(cmd)
        except Exception:  # one bad command must not end the service
            counters.on_dropped("handler_error")
            log.exception("command %d failed in its handler", cmd.command_id)
        else:
            counters.on_processed()
        return True
