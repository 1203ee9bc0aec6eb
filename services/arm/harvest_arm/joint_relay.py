"""Publish a backend's own robot state as ``arm/joint_state`` (backends that own the robot: Franka).

The sim backend receives joint states from the simulator; a real robot's backend reads them itself, at
1 kHz. :class:`JointStateRelay` samples the newest state every ``period_s`` (default 5 ms: 200 Hz, twice the
localiser's need) on its own thread, so the control loop never waits on Zenoh, and publishes each new one
(stamp = the backend's robot-clock stamp; seq from 0).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

from harvest.v1 import joint_pb2
from harvest_arm.backends.base import RobotState
from harvest_arm.errors import ArmError
from harvest_core.joints import joint_state_msg as encode_joint_state

log = logging.getLogger(__name__)


def joint_state_msg(st: RobotState, seq: int, robot_id: str) -> joint_pb2.JointState:
    return encode_joint_state(
        st.q, st.dq, st.stamp_ns, seq, robot_id, gripper_width_m=st.gripper_width_m, gripper_grasped=st.gripper_grasped
    )


class JointStateRelay:
    def __init__(
        self,
        read_state: Callable[[], RobotState],
        publish: Callable[[joint_pb2.JointState], None],
        robot_id: str,
        period_s: float = 0.005,
    ) -> None:
        self._read = read_state
        self._publish = publish
        self.robot_id = robot_id
        self.period_s = period_s
        self.published = 0
        self._last_stamp = -1
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="joint-state-relay", daemon=True)

    def start(self) -> JointStateRelay:
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                st = self._read()
            except ArmError:  # no (fresh) state: nothing to publish; the arm state says why
                continue
            if st.stamp_ns <= self._last_stamp:
                continue
            self._last_stamp = st.stamp_ns
            try:
                self._publish(joint_state_msg(st, self.published, self.robot_id))
                self.published += 1
            except Exception:  # publishing is best effort (LATEST stream); never kill the relay
                log.debug("joint state publish failed", exc_info=True)

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)
