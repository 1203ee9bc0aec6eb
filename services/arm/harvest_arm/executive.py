"""Command handling around the primitive, without Zenoh: one pick at a time, a bounded queue or explicit
refusal while busy, immediate STOP / ESTOP / RESET, target resolution (best fresh target) at execution time,
and every outcome reported as a ``harvest.v1.ArmResult``.

The service feeds it commands, targets and publishes what ``publish`` receives; tests drive it directly.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import Counter, OrderedDict
from collections.abc import Callable

import numpy as np

from harvest.v1 import arm_pb2, targets_pb2
from harvest_arm.errors import ArmError, BackendError, BadCommand, EStopped, NoTarget
from harvest_arm.intake import RateBound, command_staleness
from harvest_arm.primitive import HarvestPrimitive, PickReport, StepEvent
from harvest_arm.targets import Target, best_fresh_target, from_proto, target_problem, targets_problem
from harvest_core.ratelog import log_this_one
from harvest_core.robot import BASE_FRAME, N_JOINTS

log = logging.getLogger(__name__)

MOTION_COMMANDS = (arm_pb2.ARM_COMMAND_HARVEST, arm_pb2.ARM_COMMAND_HOME, arm_pb2.ARM_COMMAND_MOVE_JOINTS)
FINAL_KINDS = (arm_pb2.RESULT_SUCCEEDED, arm_pb2.RESULT_FAILED, arm_pb2.RESULT_REFUSED)
KEPT_FINAL_RESULTS = 256  # final results kept for clients that were away when they were published
_STOP = object()


class ArmExecutive:
    def __init__(
        self,
        primitive: HarvestPrimitive,
        publish: Callable[[arm_pb2.ArmResult], None],
        robot_id: str = "panda0",
        on_target_rejected: Callable[[str], None] | None = None,
        publish_urgent: Callable[[arm_pb2.ArmResult], None] | None = None,
    ) -> None:
        self.primitive = primitive
        self.publish_urgent = publish_urgent or publish  # e-stop / reset acknowledgements
        self.on_target_rejected = on_target_rejected
        self.rejected_targets: Counter[str] = Counter()
        self.cfg = primitive.cfg
        self.publish = publish
        self.robot_id = robot_id
        self._queue: queue.Queue = queue.Queue(maxsize=max(self.cfg.queue_size, 1))
        self._targets: targets_pb2.PickingTargets | None = None
        self._lock = threading.Lock()
        self._busy = threading.Event()
        self.current_command_id = 0
        self.last_failure = ""
        self._seq = 0
        self._worker: threading.Thread | None = None
        primitive.on_step = self._on_step
        self._current: arm_pb2.ArmCommand | None = None
        self._finals: OrderedDict[int, arm_pb2.ArmResult] = OrderedDict()  # command id -> its final result
        # refusals beyond this are kept (queryable: arm/result/final) but not published
        self.refusals = RateBound(self.cfg.refusals_per_s, max(1, int(self.cfg.refusals_per_s)))
        self.on_refusal_withheld: Callable[[int], None] | None = None

    # --- lifecycle ----------------------------------------------------------------------------------------
    def start(self) -> None:
        self._worker = threading.Thread(target=self._work, name="arm-executive", daemon=True)
        self._worker.start()

    def close(self, timeout_s: float = 5.0) -> None:
        self.primitive.request_stop()
        self._drain("service stopping")
        self._queue.put(_STOP)
        if self._worker is not None:
            self._worker.join(timeout_s)

    # --- inputs -------------------------------------------------------------------------------------------
    def on_targets(self, msg: targets_pb2.PickingTargets) -> bool:
        """Keep the latest target set that arrived, unless its stamp is ahead of the robot clock (False).

        Never "the largest stamp": one forged far-future set would otherwise shadow every real one after it.
        """
        try:
            now_ns = self.primitive.backend.read_state().stamp_ns
        except ArmError:
            now_ns = None  # no robot state yet: freshness is checked again when a pick resolves its target
        if (bad := targets_problem(msg, self.cfg.max_fruit_radius_m)) is not None:
            self._reject_targets(*bad)
            return False
        tol_ns = int(self.cfg.clock_tolerance_s * 1e9)
        if now_ns is not None and msg.header.stamp_ns - now_ns > tol_ns:
            self._reject_targets(
                "future_stamp",
                f"targets stamped {(msg.header.stamp_ns - now_ns) / 1e9:.3f} s ahead of the robot clock",
            )
            return False
        with self._lock:
            self._targets = msg
        return True

    def _reject_targets(self, reason: str, detail: str) -> None:
        self.rejected_targets[reason] += 1
        if log_this_one(self.rejected_targets[reason]):
            log.warning("ignored targets (%s, %d so far): %s", reason, self.rejected_targets[reason], detail)
        if self.on_target_rejected is not None:
            self.on_target_rejected(reason)

    @property
    def busy(self) -> bool:
        return self._busy.is_set()

    @property
    def queued(self) -> int:
        return self._queue.qsize()

    def refuse_if_stale(self, cmd: arm_pb2.ArmCommand) -> str | None:
        """Refuse ``cmd`` (RESULT_REFUSED, with the reason) when its stamp is too old, too far ahead of the robot
        clock, or missing: the counter reason, or None when it may be handled. ESTOP and STOP are exempt."""
        try:
            now_ns = self.primitive.backend.read_state().stamp_ns
        except ArmError as exc:
            now_ns = None
            why = ("no_robot_state", f"no robot clock to check the command's stamp against: {exc}")
        if now_ns is not None:
            found = command_staleness(
                cmd, now_ns, int(self.cfg.command_ttl_s * 1e9), int(self.cfg.clock_tolerance_s * 1e9)
            )
            if found is None:
                return None
            why = found
        elif cmd.type in (arm_pb2.ARM_COMMAND_ESTOP, arm_pb2.ARM_COMMAND_STOP):
            return None
        failure = arm_pb2.FAILURE_NO_ROBOT_STATE if why[0] == "no_robot_state" else BadCommand.failure
        self._refuse(cmd, failure, f"refused: {why[1]}")
        return why[0]

    def on_estop_latched(self) -> None:
        """The e-stop was just latched (from any source): queued commands are dropped, FAILURE_ESTOP."""
        self._drain("e-stop", arm_pb2.FAILURE_ESTOP)

    def on_command(self, cmd: arm_pb2.ArmCommand) -> None:
        t = cmd.type
        if t == arm_pb2.ARM_COMMAND_ESTOP:
            self.primitive.estop.trigger(f"ESTOP command {cmd.command_id}")
            self._send(self._result(cmd.command_id, arm_pb2.RESULT_ACCEPTED, detail="e-stop latched", send=False), True)
            self._drain("e-stop", arm_pb2.FAILURE_ESTOP)
        elif t == arm_pb2.ARM_COMMAND_STOP:
            self._drain("stopped", arm_pb2.FAILURE_ABORTED)
            if self.busy:
                self.primitive.request_stop()
            else:
                self._halt_idle()
            self._result(cmd.command_id, arm_pb2.RESULT_ACCEPTED, detail="stop")
        elif t == arm_pb2.ARM_COMMAND_RESET:
            self.primitive.estop.reset()
            self._send(self._result(cmd.command_id, arm_pb2.RESULT_ACCEPTED, detail="e-stop reset", send=False), True)
        elif t in MOTION_COMMANDS:
            self._submit(cmd)
        else:
            self._refuse(cmd, BadCommand.failure, f"unknown command type {t}")

    def _refuse(self, cmd: arm_pb2.ArmCommand, failure: arm_pb2.FailureReason, detail: str) -> None:
        self._result(cmd.command_id, arm_pb2.RESULT_REFUSED, failure=failure, detail=detail)

    def refuse(self, command_id: int, failure: arm_pb2.FailureReason, detail: str) -> None:
        """Report a command as refused without running it (e.g. discarded by an e-stop before it was handled)."""
        self._result(command_id, arm_pb2.RESULT_REFUSED, failure=failure, detail=detail)

    def _halt_idle(self) -> None:
        try:
            self.primitive.backend.stop()
        except ArmError as exc:
            log.warning("stop while idle failed: %s", exc)

    def _submit(self, cmd: arm_pb2.ArmCommand) -> None:
        if cmd.type == arm_pb2.ARM_COMMAND_MOVE_JOINTS and len(cmd.joint_position_rad) != N_JOINTS:
            self._refuse(
                cmd,
                BadCommand.failure,
                f"MOVE_JOINTS needs {N_JOINTS} joint positions, got {len(cmd.joint_position_rad)}",
            )
            return
        numbers = [*cmd.joint_position_rad, cmd.target_ttl_ns]
        if cmd.HasField("target"):
            p = cmd.target.point_base_m
            numbers += [p.x, p.y, p.z]
        if not all(np.isfinite(numbers)):  # a NaN must never reach the planner or ruckig
            self._refuse(cmd, BadCommand.failure, "non-finite number in the command")
            return
        if cmd.HasField("target") and (bad := target_problem(cmd.target, self.cfg.max_fruit_radius_m)) is not None:
            self._reject_targets(*bad)
            self._refuse(cmd, BadCommand.failure, f"refused: {bad[1]}")
            return
        if self.primitive.estop.active:
            self._refuse(cmd, arm_pb2.FAILURE_ESTOP, f"e-stop latched ({self.primitive.estop.reason}); send RESET")
            return
        busy = self.busy or self.queued > 0
        if busy and (self.cfg.busy_policy == "refuse" or self.cfg.queue_size == 0):
            self._refuse(cmd, arm_pb2.FAILURE_BUSY, f"busy with command {self.current_command_id}")
            return
        try:
            self._queue.put_nowait(cmd)
        except queue.Full:
            self._refuse(cmd, arm_pb2.FAILURE_BUSY, f"queue full ({self.cfg.queue_size})")
            return
        if busy:
            self._result(cmd.command_id, arm_pb2.RESULT_QUEUED, detail=f"{self.queued} in queue")

    def _drain(self, why: str, failure: arm_pb2.FailureReason = arm_pb2.FAILURE_ABORTED) -> None:
        while True:
            try:
                cmd = self._queue.get_nowait()
            except queue.Empty:
                return
            if cmd is not _STOP:
                self._result(
                    cmd.command_id, arm_pb2.RESULT_FAILED, failure=failure, detail=f"dropped from queue: {why}"
                )

    # --- worker -------------------------------------------------------------------------------------------
    def _work(self) -> None:
        while True:
            cmd = self._queue.get()
            if cmd is _STOP:
                return
            self._busy.set()
            self._current = cmd
            self.current_command_id = cmd.command_id
            try:
                self._execute(cmd)
            finally:
                self._current = None
                self._busy.clear()

    def resolve_target(self, cmd: arm_pb2.ArmCommand) -> Target:
        """The command's own target (checked for freshness) or the best fresh one received."""
        now_ns = self.primitive.current_state().stamp_ns
        default_ttl = int(self.cfg.default_ttl_s * 1e9)
        if cmd.HasField("target"):
            stamp = cmd.target_stamp_ns or cmd.header.stamp_ns
            ttl = min(cmd.target_ttl_ns or default_ttl, int(self.cfg.max_ttl_s * 1e9))
            t = from_proto(cmd.target, stamp, ttl, "command", self.primitive.approach_axis)
            t.check_fresh(now_ns, int(self.cfg.clock_tolerance_s * 1e9))
            return t
        deadline = time.monotonic() + self.cfg.target_wait_s
        while True:
            with self._lock:
                msg = self._targets
            try:
                return best_fresh_target(
                    msg,
                    now_ns,
                    self.primitive.workspace,
                    default_ttl,
                    self.primitive.kin.within_reach,
                    self.primitive.approach_axis,
                    future_tolerance_ns=int(self.cfg.clock_tolerance_s * 1e9),
                    max_ttl_ns=int(self.cfg.max_ttl_s * 1e9),
                )
            except NoTarget:
                # the command may have overtaken the targets it was sent for: wait for a newer message
                while time.monotonic() < deadline:
                    with self._lock:
                        if self._targets is not msg:
                            break
                    time.sleep(0.01)
                else:
                    raise
            now_ns = self.primitive.current_state().stamp_ns

    def _execute(self, cmd: arm_pb2.ArmCommand) -> None:
        self._result(cmd.command_id, arm_pb2.RESULT_ACCEPTED)
        report = PickReport()
        target_m = None
        try:
            if self.primitive.estop.active:
                raise EStopped(f"e-stop latched ({self.primitive.estop.reason})")
            self.primitive.start_state()  # a fresh state to start from (waits one deadman after a pause)
            if cmd.type == arm_pb2.ARM_COMMAND_HARVEST:
                target = self.resolve_target(cmd)
                target_m = target.position_m
                log.info(
                    "command %d: harvesting target %d at %s (%s, age %.3f s)",
                    cmd.command_id,
                    target.instance_id,
                    np.round(target_m, 3).tolist(),
                    target.source,
                    target.age_ns(self.primitive.current_state().stamp_ns) / 1e9,
                )
                self.primitive.pick(target_m, report)
            elif cmd.type == arm_pb2.ARM_COMMAND_HOME:
                self.primitive.go_home(report)
            else:
                q = np.array(cmd.joint_position_rad, dtype=float)
                if q.shape != (N_JOINTS,):  # refused in _submit; kept for direct callers of _execute
                    raise BadCommand(f"MOVE_JOINTS needs {N_JOINTS} joint positions, got {len(q)}")
                report = self.primitive.move_joints(q)
        except ArmError as exc:
            self.last_failure = str(exc)
            log.warning("command %d failed at %s: %s", cmd.command_id, self.primitive.step, exc)
            self._result(
                cmd.command_id,
                arm_pb2.RESULT_FAILED,
                step=self.primitive.step,
                failure=exc.failure,
                detail=str(exc),
                report=report,
                target_m=target_m,
            )
            return
        except Exception as exc:  # a bug must not leave the arm moving or the worker dead
            self.primitive.halt()
            log.exception("command %d crashed", cmd.command_id)
            self._result(
                cmd.command_id,
                arm_pb2.RESULT_FAILED,
                step=self.primitive.step,
                failure=BackendError.failure,
                detail=f"internal error: {exc}",
                report=report,
            )
            return
        finally:
            self.primitive.step = "idle"
        self._result(
            cmd.command_id,
            arm_pb2.RESULT_SUCCEEDED,
            report=report,
            target_m=target_m,
            detail=f"cycle {report.cycle_time_s:.2f} s, planning {report.planning_ms:.1f} ms",
        )

    def _on_step(self, ev: StepEvent) -> None:
        if ev.ok and self._current is not None:
            r = self._result(self._current.command_id, arm_pb2.RESULT_STEP_DONE, step=ev.step, send=False)
            r.timings.add(step=ev.step, duration_s=ev.record.duration_s, planning_ms=ev.record.planning_ms)
            self._send(r)

    # --- results ------------------------------------------------------------------------------------------
    def _result(
        self,
        command_id: int,
        kind: arm_pb2.ResultKind,
        step: str = "",
        failure: arm_pb2.FailureReason = arm_pb2.FAILURE_NONE,
        detail: str = "",
        report: PickReport | None = None,
        target_m=None,
        send: bool = True,
    ) -> arm_pb2.ArmResult:
        r = arm_pb2.ArmResult(command_id=command_id, kind=kind, step=step, failure=failure, detail=detail)
        r.header.robot_id = self.robot_id
        r.header.frame_id = BASE_FRAME
        try:
            r.header.stamp_ns = self.primitive.backend.read_state().stamp_ns
        except ArmError:
            r.header.stamp_ns = 0
        if report is not None:
            for s in report.steps:
                r.timings.add(step=s.step, duration_s=s.duration_s, planning_ms=s.planning_ms)
            if report.plan is not None:
                r.timings.add(step="plan", duration_s=0.0, planning_ms=report.plan.planning_ms)
        if target_m is not None:
            r.target_base_m.x, r.target_base_m.y, r.target_base_m.z = map(float, target_m)
        if send:
            self._send(r)
        return r

    def final_result(self, command_id: int = 0) -> arm_pb2.ArmResult | None:
        """The final result of ``command_id`` (0: the newest one), as published; None if unknown or forgotten."""
        with self._lock:
            if command_id == 0:
                return next(reversed(self._finals.values()), None)
            return self._finals.get(command_id)

    def send_urgent(self, r: arm_pb2.ArmResult) -> None:
        """Publish an acknowledgement built outside (a coalesced e-stop one) at real-time priority, in sequence."""
        self._send(r, urgent=True)

    def _send(self, r: arm_pb2.ArmResult, urgent: bool = False) -> None:
        with self._lock:
            r.header.seq = self._seq
            self._seq += 1
            if r.kind in FINAL_KINDS:  # kept even when the publish below fails (a router outage)
                self._finals.pop(r.command_id, None)
                self._finals[r.command_id] = r
                while len(self._finals) > KEPT_FINAL_RESULTS:
                    self._finals.popitem(last=False)
        if r.kind == arm_pb2.RESULT_REFUSED and not urgent and not self.refusals.allow():
            if self.on_refusal_withheld is not None:
                self.on_refusal_withheld(self.refusals.withheld)
            return
        try:
            (self.publish_urgent if urgent else self.publish)(r)
        except Exception:
            log.exception("publishing a result failed")
