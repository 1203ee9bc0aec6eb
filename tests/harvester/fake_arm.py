"""A fake arm and perception for the harvester's core: commands take ``delay_s`` of wall time on a thread of
their own; targets are the unpicked fruit visible from the base yaw (joint 1) the arm stands at, restamped
every 50 ms on the robot clock (wall time here)."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np

from harvest.v1 import arm_pb2, targets_pb2

HOME_Q = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 3.14, 0.785])


@dataclass
class FakeFruit:
    centre: tuple[float, float, float]
    yaw: float = 0.0  # visible while |q[0] - yaw| < 0.2
    occlusion: float = 0.1
    fail: int = 0  # FailureReason the arm reports on a pick of it (0: picked)
    picked: bool = False


@dataclass
class FakeArm:
    fruits: list[FakeFruit] = field(default_factory=list)
    delay_s: float = 0.02
    q: np.ndarray = field(default_factory=lambda: HOME_Q.copy())
    mode: int = arm_pb2.ARM_MODE_IDLE
    perception_up: bool = True
    ttl_ns: int = int(2e9)
    targets_lag_ns: int = 0  # frames this old (a slow pipeline); > ttl: every target stale; < 0: ahead
    extra_targets: int = 0  # junk targets added to each message (a flood)
    hold: threading.Event = field(default_factory=threading.Event)  # cleared: a pick waits for it (mid-pick)
    move_failures: list[int] = field(default_factory=list)  # FailureReasons the next moves fail with, in order

    def __post_init__(self) -> None:
        self.sent: list[arm_pb2.ArmCommand] = []
        self.finals: dict[int, arm_pb2.ArmResult] = {}
        self.lock = threading.Lock()
        self._id = 0
        self.hold.set()
        self.busy = threading.Event()

    # ---- ArmPort ---------------------------------------------------------------------------------------------
    def send(self, cmd: arm_pb2.ArmCommand) -> int:
        with self.lock:
            self._id += 1
            cmd.command_id = self._id
            cmd.header.robot_id = "fake"
            cmd.header.stamp_ns = time.time_ns()
            self.sent.append(cmd)
        if cmd.type == arm_pb2.ARM_COMMAND_STOP:
            self.hold.set()
            return cmd.command_id
        threading.Thread(target=self._execute, args=(cmd,), daemon=True).start()
        return cmd.command_id

    def _execute(self, cmd: arm_pb2.ArmCommand) -> None:
        self.busy.set()
        r = arm_pb2.ArmResult(command_id=cmd.command_id, kind=arm_pb2.RESULT_SUCCEEDED)
        if self.mode == arm_pb2.ARM_MODE_ESTOPPED:
            r.kind, r.failure = arm_pb2.RESULT_REFUSED, arm_pb2.FAILURE_ESTOP
        elif cmd.type == arm_pb2.ARM_COMMAND_HARVEST:
            self.hold.wait(30)
            time.sleep(self.delay_s)  # how long the simulated motion takes
            p = cmd.target.centre_base_m
            f = min(self.fruits, key=lambda f: np.linalg.norm(np.subtract(f.centre, (p.x, p.y, p.z))))
            if self.mode == arm_pb2.ARM_MODE_ESTOPPED:
                r.kind, r.failure = arm_pb2.RESULT_FAILED, arm_pb2.FAILURE_ESTOP
            elif f.fail:
                r.kind, r.failure, r.detail = arm_pb2.RESULT_FAILED, f.fail, "fake failure"
            else:
                f.picked = True
            self.q = HOME_Q.copy()
        elif cmd.type in (arm_pb2.ARM_COMMAND_HOME, arm_pb2.ARM_COMMAND_MOVE_JOINTS) and self.move_failures:
            time.sleep(self.delay_s)  # how long the simulated motion takes
            r.kind, r.failure = arm_pb2.RESULT_FAILED, self.move_failures.pop(0)
        elif cmd.type == arm_pb2.ARM_COMMAND_HOME:
            time.sleep(self.delay_s)  # how long the simulated motion takes
            self.q = HOME_Q.copy()
        elif cmd.type == arm_pb2.ARM_COMMAND_MOVE_JOINTS:
            time.sleep(self.delay_s)  # how long the simulated motion takes
            self.q = np.array(cmd.joint_position_rad)
        r.header.stamp_ns = time.time_ns()
        with self.lock:
            self.finals[cmd.command_id] = r
        self.busy.clear()

    def final_result(self, command_id: int):
        with self.lock:
            return self.finals.get(command_id)

    def query_final(self, command_id: int):
        return self.final_result(command_id)

    def newest_targets(self):
        if not self.perception_up:
            return None
        now = time.time_ns()
        stamp = now - now % int(50e6) - self.targets_lag_ns
        msg = targets_pb2.PickingTargets(ttl_ns=self.ttl_ns)
        msg.header.stamp_ns = stamp
        for f in self.fruits:
            if f.picked or abs(self.q[0] - f.yaw) >= 0.2:
                continue
            t = msg.targets.add(quality=0.9, score=0.9, occlusion_estimate=f.occlusion, fruit_radius_m=0.04)
            t.centre_base_m.x, t.centre_base_m.y, t.centre_base_m.z = f.centre
            t.point_base_m.x, t.point_base_m.y, t.point_base_m.z = f.centre[0] - 0.04, f.centre[1], f.centre[2]
        for i in range(self.extra_targets):
            t = msg.targets.add(quality=0.1, score=0.3, occlusion_estimate=0.9)
            t.point_base_m.x, t.point_base_m.y, t.point_base_m.z = 2.0 + 0.1 * i, 0.0, 0.0
        return msg

    def joints(self):
        return self.q.copy()

    def robot_now_ns(self):
        return time.time_ns()

    def arm_state(self):
        return arm_pb2.ArmState(mode=self.mode), 0.0

    # ---- helpers ---------------------------------------------------------------------------------------------
    def types(self) -> list[str]:
        with self.lock:
            return [arm_pb2.ArmCommandType.Name(c.type).removeprefix("ARM_COMMAND_") for c in self.sent]
