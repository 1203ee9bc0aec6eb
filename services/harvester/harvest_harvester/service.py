"""``harvest run harvester``: the Zenoh node around :class:`~harvest_harvester.core.Harvester`.

Subscribes  harvest/<robot>/localiser/targets (PickingTargets, the newest kept), arm/joint_state (JointState,
            the newest: the robot clock and where the arm stands), arm/state (ArmState: an e-stop faults a run at
            once), arm/result (ArmResult: the final results of the commands this process sent),
            camera/<nbv.camera_id>/rgbd (RgbdFrame: depth only, kept by seq; only during a run that may look, with
            the next-best-view planner).
Publishes   harvest/<robot>/arm/command (ArmCommand HOME, MOVE_JOINTS, HARVEST, STOP; each stamped with the
            robot id and the robot clock at send), harvest/<robot>/harvester/progress (HarvesterProgress, on every
            transition and every progress_period_s), harvest/<robot>/experiment/views (ViewDecision: each planned
            look, when planned and when done).
Answers     harvest/<robot>/harvester/control (HarvesterControlRequest -> HarvesterControlReply).
Never       a sim/* key: it runs the same against the simulated and the franka backend.
Counts      per stream on the health queryable; joint states: bad_joint_state, wrong_robot; results of other
            clients' commands: not_ours.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Callable

import numpy as np

from harvest.v1 import arm_pb2, harvester_pb2, health_pb2, targets_pb2
from harvest_core.camera import PinholeCamera
from harvest_core.frames import RgbdFrameView, decode_depth
from harvest_core.joints import JointMessageError, parse_joint_state
from harvest_core.keys import ARM_FINAL_RESULT, HARVESTER_CONTROL, config_key, queryable_key, stream
from harvest_core.pubsub import TypedSubscriber, decode, encoding_for
from harvest_core.robot_clock import estimate_ns
from harvest_core.service import ServiceNode, ServiceSpec
from harvest_core.transforms import pose_matrix

from .config import HarvesterConfig
from .core import FINAL, Harvester
from .machine import State
from .nbv import reach_available
from .nbv.exposure import DepthView
from .nbv.planner import ViewPlanner

log = logging.getLogger(__name__)
KEPT_RESULTS = 256
KEPT_FRAMES = 30  # depth images kept by seq: the targets of a frame come a few frames after it
# Command ids apart from the experiment's (seconds-based, < 1e9) and `harvest estop`'s (1e9..2e9): the
# milliseconds of the wall clock at start, shifted, so that a restarted harvester never reuses an id.
ID_BASE = 1 << 52


def robot_clock_estimate(stamp_ns: int, arrived_mono_s: float, now_mono_s: float) -> int:
    """The robot clock at ``now_mono_s`` from a joint state stamped ``stamp_ns`` that arrived at ``arrived_mono_s``."""
    return estimate_ns(stamp_ns, arrived_mono_s, now_mono_s)


class ZenohArmPort:
    """:class:`~harvest_harvester.core.ArmPort` over the contract streams of one robot."""

    def __init__(self, node: ServiceNode, camera_id: str = "wrist") -> None:
        self.node = node
        self._frames_key = stream("rgbd").key(node.robot, camera_id)
        self._frames: OrderedDict[int, RgbdFrameView] = OrderedDict()
        self._frames_sub: TypedSubscriber | None = None
        self.robot = node.robot
        self._lock = threading.Lock()
        self._next_id = ID_BASE + (time.time_ns() // 1_000_000 % (1 << 40)) * 16
        self._seq = 0
        self._mine: set[int] = set()
        self._finals: OrderedDict[int, arm_pb2.ArmResult] = OrderedDict()
        self._targets: targets_pb2.PickingTargets | None = None
        self._joints: tuple[np.ndarray, int, float] | None = None  # position, stamp (robot clock), arrival
        self._arm_state: tuple[arm_pb2.ArmState, float] | None = None
        self.on_arm_state: Callable[[arm_pb2.ArmState], None] | None = None
        self._commands = node.publisher("arm_command")
        result_key = stream("arm_result").key(self.robot)
        self._result_counters = node.counters_for(result_key)
        node.subscriber("arm_result", on_message=self._on_result)
        node.subscriber("targets", on_message=self._on_targets)
        js_key = stream("joint_state").key(self.robot)
        self._js_counters = node.counters_for(js_key)
        node.subscriber("joint_state", on_message=self._on_joint_state)
        self._state_counters = node.counters_for(stream("arm_state").key(self.robot))
        node.subscriber("arm_state", on_message=self._on_arm_state)

    # ---- intake (Zenoh threads) -------------------------------------------------------------------------------
    def _on_result(self, item) -> None:
        r: arm_pb2.ArmResult = item.message
        with self._lock:
            if r.command_id not in self._mine:
                self._result_counters.on_dropped("not_ours")
                return
            if r.kind in FINAL:
                self._finals[r.command_id] = r
                while len(self._finals) > KEPT_RESULTS:
                    self._finals.popitem(last=False)
        self._result_counters.on_processed()

    def _on_targets(self, item) -> None:
        with self._lock:
            self._targets = item.message
        self.node.counters_for(item.key).on_processed()

    def _on_joint_state(self, item) -> None:
        msg = item.message
        if msg.header.robot_id and msg.header.robot_id != self.robot:
            self._js_counters.on_dropped("wrong_robot")
            return
        try:
            js = parse_joint_state(msg)
        except JointMessageError:
            self._js_counters.on_dropped("bad_joint_state")
            return
        with self._lock:
            self._joints = (js.position_rad, js.stamp_ns, time.monotonic())
        self._js_counters.on_processed()

    def _on_arm_state(self, item) -> None:
        with self._lock:
            self._arm_state = (item.message, time.monotonic())
        self._state_counters.on_processed()
        if self.on_arm_state is not None:
            self.on_arm_state(item.message)

    def _on_frame(self, item) -> None:
        m = item.message.without_rgb()  # the look reads the depth only
        with self._lock:
            self._frames[m.header.seq] = m
            while len(self._frames) > KEPT_FRAMES:
                self._frames.popitem(last=False)

    # ---- DepthPort --------------------------------------------------------------------------------------------
    def watch_frames(self, on: bool) -> None:
        """Frames only while a run may look: one more subscriber of the 1.5 MB frames costs the router and the
        machine CPU that the robot side needs (docs/experiment.md)."""
        if on and self._frames_sub is None:
            rg = stream("rgbd")
            self._frames_sub = TypedSubscriber(
                self.node.session,
                self._frames_key,
                rg.message,
                rg.delivery,
                on_message=self._on_frame,
                decoder=RgbdFrameView.parse,
            )
        elif not on and self._frames_sub is not None:
            self._frames_sub.close()
            self._frames_sub = None
            with self._lock:
                self._frames.clear()

    def depth_view(self, msg: targets_pb2.PickingTargets) -> DepthView | None:
        with self._lock:
            frame = self._frames.get(msg.header.seq)
        if frame is None or not msg.HasField("camera_pose_base"):
            return None
        try:
            cam = PinholeCamera.from_msg(frame.intrinsics)
            return DepthView.from_mm(decode_depth(frame), cam, pose_matrix(msg.camera_pose_base))
        except Exception:  # a malformed frame: no planned look from it
            log.warning("frame %d: no usable depth image", msg.header.seq, exc_info=True)
            return None

    # ---- ArmPort ----------------------------------------------------------------------------------------------
    def send(self, cmd: arm_pb2.ArmCommand) -> int:
        with self._lock:
            self._next_id += 1
            self._seq += 1
            cmd.command_id = self._next_id
            self._mine.add(cmd.command_id)
            if len(self._mine) > 4 * KEPT_RESULTS:
                self._mine = set(sorted(self._mine)[-2 * KEPT_RESULTS :])
        cmd.header.robot_id = self.robot
        cmd.header.seq = self._seq
        # on the robot clock: the arm refuses an unstamped, stale or future command (the simulator's clock is not
        # the wall clock); 0 without a joint state (refused as unstamped: no robot to command)
        cmd.header.stamp_ns = self.robot_clock_ns()
        self._commands.put(cmd)
        log.info("sent %s (command %d)", arm_pb2.ArmCommandType.Name(cmd.type), cmd.command_id)
        return cmd.command_id

    def robot_clock_ns(self) -> int:
        """The robot clock now: the newest joint state's stamp plus the time since it arrived (RobotClock's
        estimate, harvest_core.robot_clock)."""
        with self._lock:
            if self._joints is None:
                return 0
            _, stamp, arrived = self._joints
        return robot_clock_estimate(stamp, arrived, time.monotonic())

    def final_result(self, command_id: int) -> arm_pb2.ArmResult | None:
        with self._lock:
            return self._finals.get(command_id)

    def query_final(self, command_id: int) -> arm_pb2.ArmResult | None:
        req = arm_pb2.ArmResultQuery(command_id=command_id)
        try:
            replies = self.node.session.get(
                queryable_key(self.robot, ARM_FINAL_RESULT),
                payload=req.SerializeToString(),
                encoding=encoding_for(arm_pb2.ArmResultQuery),
                timeout=2.0,
            )
            for reply in replies:
                if reply.ok is not None:
                    r = decode(reply.ok.payload.to_bytes(), arm_pb2.ArmResult)
                    if r.command_id == command_id and r.kind in FINAL:
                        log.warning("command %d: final result missed on the stream, recovered by query", command_id)
                        return r
        except Exception:  # a failed query is the same as no answer
            log.debug("final result query failed", exc_info=True)
        return None

    def newest_targets(self) -> targets_pb2.PickingTargets | None:
        with self._lock:
            return self._targets

    def joints(self) -> np.ndarray | None:
        with self._lock:
            return None if self._joints is None else self._joints[0].copy()

    def robot_now_ns(self) -> int | None:
        with self._lock:
            return None if self._joints is None else self._joints[1]

    def workspace(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The arm's workspace box (its config query), cached once answered; None while the arm does not answer."""
        if getattr(self, "_workspace", None) is None:
            arm = _service_config(self.node, "arm")
            if arm and arm.get("workspace_min_m") and arm.get("workspace_max_m"):
                self._workspace = (
                    np.asarray(arm["workspace_min_m"], dtype=float),
                    np.asarray(arm["workspace_max_m"], dtype=float),
                )
        return getattr(self, "_workspace", None)

    def arm_state(self) -> tuple[arm_pb2.ArmState, float] | None:
        with self._lock:
            if self._arm_state is None:
                return None
            return self._arm_state[0], time.monotonic() - self._arm_state[1]


def _service_config(node: ServiceNode, service: str, timeout_s: float = 5.0) -> dict | None:
    try:
        for reply in node.session.get(config_key(node.robot, service), timeout=timeout_s):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_string())
    except Exception:  # no answer is the same as a failed query: the defaults
        log.debug("config query of %s failed", service, exc_info=True)
    return None


def planner_factory(node: ServiceNode, cfg: HarvesterConfig) -> Callable[[], ViewPlanner | None] | None:
    """The next-best-view planner of the looking state, built at the first run that looks (the arm answers its
    config then); None without the ``nbv`` extra (harvest-arm) or with ``nbv.planner`` off: fixed offsets."""
    if not cfg.nbv.planner:
        return None
    if not reach_available():
        log.info("no harvest-arm (the harvester's nbv extra): looks take the fixed look_offsets")
        return None

    def build() -> ViewPlanner:
        arm = _service_config(node, "arm")
        if arm is None:
            log.warning("the arm did not answer its config query: the views use the default workspace box")
        return ViewPlanner.from_configs(cfg.nbv, arm, _service_config(node, "localiser"))

    return build


def run(node: ServiceNode, cfg: HarvesterConfig) -> None:
    port = ZenohArmPort(node, cfg.nbv.camera_id)
    progress = node.publisher("harvester_progress")
    decisions = node.publisher("views")
    harvester = Harvester(cfg, port, progress.put, planner_factory(node, cfg), decisions.put)
    port.on_arm_state = harvester.on_arm_state
    node.queryable(
        queryable_key(node.robot, HARVESTER_CONTROL),
        harvester_pb2.HarvesterControlRequest,
        harvester_pb2.HarvesterControlReply,
        harvester.control,
    )
    node.info["scan"] = ", ".join(cfg.scan)
    node.info["poses"] = ", ".join(p.name for p in cfg.poses)
    node.set_state(health_pb2.HEALTH_OK)
    log.info("harvester ready: idle (it never starts by itself); control on %s", HARVESTER_CONTROL)
    try:
        while not node.stop_event.wait(cfg.progress_period_s):
            progress.put(harvester.progress())
            node.info["state"] = harvester.state.value
            node.info["reason"] = harvester.machine.reason[:200]
            if harvester.state is State.FAULT:
                node.set_state(health_pb2.HEALTH_DEGRADED, f"fault: {harvester.machine.reason}")
            else:
                node.set_state(health_pb2.HEALTH_OK)
    finally:
        harvester.shutdown("the harvester service is stopping")


SPEC = ServiceSpec(
    "harvester",
    "the harvesting task: scan, fruit map, extra views, picks, retries, done (docs/harvester.md)",
    HarvesterConfig,
    run,
)
