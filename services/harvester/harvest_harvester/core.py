"""The harvester's behaviour without Zenoh: control, the run (scan, look, pick, rescan, done) and progress.

:class:`Harvester` talks to the robot through an :class:`ArmPort` (the service's is Zenoh; the tests' a fake):
it sends the arm's ordinary commands (HOME, MOVE_JOINTS, HARVEST, STOP) and reads the newest localiser targets,
joint state and arm state. A run is one worker thread; control requests come from any thread.

A run visits the scan poses in order. At each pose it waits for targets from a frame captured after the arm
arrived (never older ones), merges them into the fruit map, and picks the pending fruit seen there, least
occluded first, re-observing after each pick; a view with no target (or no pending fruit) moves the scan on.
After the scan it rescans (``rescans`` times), then the run is done and fruit never picked are skipped. With
``views`` > 1 a fruit more occluded than ``max_occlusion`` is looked at from up to ``views - 1`` extra poses
and its estimate fused before the pick. With a :class:`~.nbv.planner.ViewPlanner` (the ``nbv`` extra) the poses
are next-best views: candidates around the fruit, ordered by the exposure the depth image of the view it was
seen in predicts, reachable by the arm's IK; the fruit's views are fused (``nbv.fusion``) and each decision goes
out as a ``ViewDecision`` (``on_decision``). Without a planner, or without that depth image, they are the fixed
``look_offsets`` of the pose it was seen from.

Safety: pause sends nothing new (the arm finishes the primitive in progress); stop halts the arm (STOP) and
sends it home; an e-stop of the arm (its state, or a result refused/failed with FAILURE_ESTOP) puts the
harvester in fault at once and it sends nothing until a new start, which is refused while the arm is e-stopped.
A target is sent only while fresh on the robot clock (its frame's stamp + the localiser's TTL).
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

from harvest.v1 import arm_pb2, harvester_pb2, targets_pb2, views_pb2
from harvest_core.robot import BASE_FRAME

from .config import HarvesterConfig, ScanPose
from .control import MODE_PROTO, Refusal, StartPlan, action_of, check_start
from .fruitmap import Fruit, FruitMap, Observation, Status
from .machine import RUNNING, WORKING, State, StateMachine, Transition
from .nbv.decision import decision_message
from .nbv.exposure import DepthView, predicted_exposure
from .nbv.fusion import FusedEstimate, ViewEstimate
from .nbv.planner import fuse_estimates

if TYPE_CHECKING:
    from .nbv.planner import ViewPlanner
    from .nbv.views import ViewCandidate

log = logging.getLogger(__name__)

FINAL = (arm_pb2.RESULT_SUCCEEDED, arm_pb2.RESULT_FAILED, arm_pb2.RESULT_REFUSED)
POLL_S = 0.05
PROGRESS_PICKS = 256  # attempts listed in a progress message, the newest (the counts cover all of them)
# Failures that say nothing about the fruit (the arm's state, not the target): the fruit stays pending, up to
# FruitMap.max_transient of them, on top of max_attempts.
TRANSIENT_FAILURES = frozenset({arm_pb2.FAILURE_NO_ROBOT_STATE, arm_pb2.FAILURE_BUSY, arm_pb2.FAILURE_STALE_TARGET})


class ArmPort(Protocol):
    def send(self, cmd: arm_pb2.ArmCommand) -> int:
        """Stamp (robot id, stamp_ns on the robot clock, command id) and send ``cmd``; its command id."""
        ...

    def final_result(self, command_id: int) -> arm_pb2.ArmResult | None:
        """The final result of ``command_id`` received so far (non-blocking), else None."""
        ...

    def query_final(self, command_id: int) -> arm_pb2.ArmResult | None:
        """Ask the arm for the final result of ``command_id`` (a result missed on the stream)."""
        ...

    def newest_targets(self) -> targets_pb2.PickingTargets | None: ...

    def joints(self) -> np.ndarray | None:
        """The newest measured arm joint positions (7), None without a joint state."""
        ...

    def robot_now_ns(self) -> int | None:
        """The robot clock: the newest joint state's stamp."""
        ...

    def arm_state(self) -> tuple[arm_pb2.ArmState, float] | None:
        """The newest ArmState and its age in seconds (local monotonic), None when none was received."""
        ...


class DepthPort(Protocol):
    """What the planned look needs besides :class:`ArmPort` (the service's port has it; a port without it looks
    with the fixed offsets)."""

    def watch_frames(self, on: bool) -> None:
        """Keep the newest frames' depth images (on) or drop them and stop receiving (off)."""
        ...

    def depth_view(self, msg: targets_pb2.PickingTargets) -> DepthView | None:
        """The depth image and camera pose of the frame ``msg``'s targets came from, None when not kept."""
        ...


class _Abort(Exception):
    def __init__(self, kind: str, reason: str) -> None:  # kind: stop | fault
        super().__init__(reason)
        self.kind = kind
        self.reason = reason


@dataclass
class PickRecord:
    fruit_id: int
    command_id: int
    succeeded: bool
    failure: int
    detail: str
    pick_s: float
    look_s: float
    timings: list = field(default_factory=list)


def observation_of(t: targets_pb2.PickingTarget, view: int, stamp_ns: int) -> Observation | None:
    c = t.centre_base_m if (t.fruit_radius_m > 0 and t.HasField("centre_base_m")) else t.point_base_m
    centre = np.array([c.x, c.y, c.z], dtype=float)
    if not np.all(np.isfinite(centre)):
        return None
    occ = float(t.occlusion_estimate) if 0.0 <= t.occlusion_estimate <= 1.0 else None
    radius = float(t.fruit_radius_m) if t.fruit_radius_m > 0 else 0.0
    return Observation(centre, radius, occ, float(t.quality), float(t.score), view, stamp_ns)


def estimates_of(fruit: Fruit) -> list[ViewEstimate]:
    """The fruit's observations as the views' estimates for ``nbv.fusion``."""
    return [ViewEstimate(o.view, o.centre_m, o.radius_m, o.occlusion, o.quality, o.score) for o in fruit.observations]


def fused_target(
    t: targets_pb2.PickingTarget, fruit: Fruit, fused: FusedEstimate | None = None
) -> targets_pb2.PickingTarget:
    """``t`` (the fresh observation) moved to the fruit's fused estimate: the arm aims at the fused centre (the
    map's weighted mean, or ``fused``: the views that agree, after a planned look)."""
    out = targets_pb2.PickingTarget()
    out.CopyFrom(t)
    if len(fruit.observations) < 2 or not (t.fruit_radius_m > 0 and t.HasField("centre_base_m")):
        return out
    c = fruit.centre_m if fused is None else np.asarray(fused.centre_m, dtype=float)
    delta = c - np.array([t.centre_base_m.x, t.centre_base_m.y, t.centre_base_m.z])
    out.centre_base_m.x, out.centre_base_m.y, out.centre_base_m.z = (float(v) for v in c)
    out.point_base_m.x += float(delta[0])
    out.point_base_m.y += float(delta[1])
    out.point_base_m.z += float(delta[2])
    radius = fruit.radius_m if fused is None else fused.radius_m
    if radius > 0:
        out.fruit_radius_m = radius
    return out


def _r(x, nd: int = 4):
    return None if x is None else round(float(x), nd)


def _target_fields(t: targets_pb2.PickingTarget | None) -> dict:
    """A view's record (the ViewDecision's view entry) of the target it saw of the fruit."""
    if t is None:
        return {}
    occ = t.occlusion_estimate
    d: dict = {"score": _r(t.score, 3), "occlusion_estimate": _r(occ, 3) if 0.0 <= occ <= 1.0 else None}
    if t.fruit_radius_m > 0 and t.HasField("centre_base_m"):
        d["radius_m"] = _r(t.fruit_radius_m)
        d["centre_base_m"] = [_r(v) for v in (t.centre_base_m.x, t.centre_base_m.y, t.centre_base_m.z)]
    return d


class Harvester:
    def __init__(
        self,
        cfg: HarvesterConfig,
        port: ArmPort,
        on_progress: Callable[[harvester_pb2.HarvesterProgress], None] | None = None,
        planner: Callable[[], ViewPlanner | None] | None = None,
        on_decision: Callable[[views_pb2.ViewDecision], None] | None = None,
    ) -> None:
        """``planner``: builds the next-best-view planner at the first run that looks (None: fixed offsets; it
        returning None or raising: fixed offsets, said in the log). ``on_decision``: each ViewDecision."""
        self.cfg = cfg
        self.port = port
        self.on_progress = on_progress
        self.on_decision = on_decision
        self._planner_factory = planner
        self._planner: ViewPlanner | None = None
        self._planner_tried = False
        self._looks = 0  # ViewDecisions of this process: their trial number
        self._looked: set[int] = set()  # fruit ids of this run fused after a planned look
        self.machine = StateMachine(on_transition=self._on_transition)
        self._lock = threading.RLock()
        self._wake = threading.Event()
        self._worker: threading.Thread | None = None
        self._paused = False
        self._resume_to = State.SCANNING
        self._resume_reason = ""
        self._abort: _Abort | None = None
        self.plan: StartPlan | None = None
        self.run_id = 0
        self._next_run_id = int(time.time()) % 1_000_000 * 1000
        self.map = FruitMap(cfg.merge_radius_m, cfg.max_attempts)
        self.picks: list[PickRecord] = []
        self.current: Fruit | None = None
        self.scan_pose = ""
        self.scan_pass = 0
        self.waiting_for = ""
        self._started_mono = 0.0
        self._ended_mono: float | None = None
        self._home_q: np.ndarray | None = None
        self._views: dict[str, int] = {}  # camera pose label -> view id: a fruit's views are distinct poses
        self._warned_ahead = False
        self._workspace: tuple[np.ndarray, np.ndarray] | None = None  # the arm's box, asked at each run's start
        self._seq = 0
        self.sent: deque[int] = deque(maxlen=1024)  # command ids sent in this process, the newest

    # ---- control (any thread) -----------------------------------------------------------------------------
    @property
    def state(self) -> State:
        return self.machine.state

    def control(self, req: harvester_pb2.HarvesterControlRequest) -> harvester_pb2.HarvesterControlReply:
        """Apply one control request; a typed reply either way (never raises on a request)."""
        action = action_of(req)
        if isinstance(action, Refusal):
            return self._reply(action)
        who = f" by {req.requested_by[:64]}" if req.requested_by else ""
        with self._lock:
            if action == "status":
                return self._reply(None)
            if action == "start":
                return self._reply(self._start(req, who))
            if action == "pause":
                return self._reply(self._pause(who))
            if action == "resume":
                return self._reply(self._resume(who))
            return self._reply(self._stop(who))

    def _reply(self, refusal: Refusal | None) -> harvester_pb2.HarvesterControlReply:
        r = harvester_pb2.HarvesterControlReply(accepted=refusal is None, state=self.state.proto, run_id=self.run_id)
        r.header.stamp_ns = time.time_ns()
        r.header.robot_id = self.cfg.robot_id
        if refusal is not None:
            r.refusal, r.reason = refusal.code, refusal.reason
            log.info("control refused (%s): %s", refusal.name, refusal.reason)
        return r

    def _arm_refusal(self) -> Refusal | None:
        got = self.port.arm_state()
        if got is None or got[1] > self.cfg.arm_state_timeout_s:
            age = "never" if got is None else f"none for {got[1]:.1f} s"
            return Refusal(
                harvester_pb2.CONTROL_REFUSAL_ARM_UNAVAILABLE, f"no arm state received ({age}): is the arm running?"
            )
        st = got[0]
        if st.mode == arm_pb2.ARM_MODE_ESTOPPED:
            return Refusal(
                harvester_pb2.CONTROL_REFUSAL_ARM_ESTOPPED,
                f"the arm is e-stopped ({st.detail or 'latched'}): reset it (harvest estop --reset) first",
            )
        if st.mode == arm_pb2.ARM_MODE_FAULT:
            return Refusal(harvester_pb2.CONTROL_REFUSAL_ARM_FAULT, f"the arm is in fault: {st.detail}")
        return None

    def _start(self, req: harvester_pb2.HarvesterControlRequest, who: str) -> Refusal | None:
        if self.state in RUNNING or (self._worker is not None and self._worker.is_alive()):
            return Refusal(
                harvester_pb2.CONTROL_REFUSAL_ALREADY_RUNNING,
                f"run {self.run_id} is {self.state.value}: stop it first",
            )
        plan = check_start(req, self.cfg)
        if isinstance(plan, Refusal):
            return plan
        refused = self._arm_refusal()
        if refused is not None:
            return refused
        self.plan = plan
        self.run_id = self._next_run_id = self._next_run_id + 1
        self.map = FruitMap(self.cfg.merge_radius_m, self.cfg.max_attempts)
        self.picks, self.current, self.scan_pass, self.scan_pose, self.waiting_for = [], None, 0, "", ""
        self._abort, self._paused, self._views, self._looked = None, False, {}, set()
        self._started_mono, self._ended_mono = time.monotonic(), None
        limit = f", at most {plan.max_picks} picks" if plan.max_picks else ""
        self.machine.go(
            State.SCANNING,
            f"started{who}: mode {plan.mode}, scan {', '.join(plan.scan)}, views {plan.views}{limit}",
        )
        self._worker = threading.Thread(target=self._run, args=(plan,), name=f"harvest-run-{self.run_id}", daemon=True)
        self._worker.start()
        return None

    def _pause(self, who: str) -> Refusal | None:
        if self.state is State.PAUSED:
            return None  # idempotent
        if self.state not in WORKING:
            return Refusal(harvester_pb2.CONTROL_REFUSAL_NOT_RUNNING, f"nothing to pause: {self.state.value}")
        self._paused = True
        self._resume_to, self._resume_reason = self.state, self.machine.reason
        busy = " (the arm finishes the primitive in progress)" if self.state is not State.SCANNING else ""
        self.machine.go(State.PAUSED, f"paused{who}{busy}")
        return None

    def _resume(self, who: str) -> Refusal | None:
        if self.state is not State.PAUSED:
            return Refusal(harvester_pb2.CONTROL_REFUSAL_NOT_PAUSED, f"not paused: {self.state.value}")
        self._paused = False
        self.machine.go(self._resume_to, f"resumed{who}: {self._resume_reason}")
        self._wake.set()
        return None

    def _stop(self, who: str) -> Refusal | None:
        if self.state not in RUNNING:
            return Refusal(harvester_pb2.CONTROL_REFUSAL_NOT_RUNNING, f"nothing to stop: {self.state.value}")
        if self._abort is None:
            self._abort = _Abort("stop", f"stopped{who}")
            self._paused = False
            self.port.send(arm_pb2.ArmCommand(type=arm_pb2.ARM_COMMAND_STOP))  # halt the primitive now
            self.machine.go(self.state, f"stopping{who}: the arm halts and goes home")
            self._wake.set()
        return None

    def shutdown(self, reason: str) -> None:
        """The service is going: the run sends nothing more (the arm finishes what it has); no home, no stop."""
        with self._lock:
            if self._abort is None:
                self._abort = _Abort("fault", reason)
            self._wake.set()
        if self._worker is not None:
            self._worker.join(timeout=2.0)

    def on_arm_state(self, st: arm_pb2.ArmState) -> None:
        """Every arm state (the service calls it): an e-stop faults a run at once."""
        if st.mode == arm_pb2.ARM_MODE_ESTOPPED:
            self._fault(f"the arm is e-stopped ({st.detail or 'latched'})")

    def _fault(self, reason: str) -> None:
        with self._lock:
            if self.state not in RUNNING:
                return
            if self._abort is None or self._abort.kind != "fault":
                self._abort = _Abort("fault", reason)
            self._paused = False
            self._ended_mono = time.monotonic()
            self.current = None
            self.machine.go(State.FAULT, f"{reason}: nothing is sent until a new start")
            self._wake.set()

    # ---- the run (worker thread) ---------------------------------------------------------------------------
    def _enter(self, state: State, reason: str) -> None:
        with self._lock:
            self._checkpoint_locked()
            if self._paused:
                self._resume_to, self._resume_reason = state, reason
                return
            self.machine.go(state, reason)

    def _checkpoint_locked(self) -> None:
        if self._abort is not None:
            raise self._abort

    def _checkpoint(self) -> None:
        """Before anything is sent: abort on stop / fault, wait while paused."""
        while True:
            with self._lock:
                self._checkpoint_locked()
                if not self._paused:
                    return
            self._wake.wait(POLL_S)
            self._wake.clear()

    def _sleep(self, s: float) -> None:
        self._wake.wait(s)
        self._wake.clear()
        with self._lock:
            self._checkpoint_locked()

    def _send(self, cmd: arm_pb2.ArmCommand) -> int:
        while True:
            self._checkpoint()
            with self._lock:  # a pause, stop or fault since the check must win: checked again under the lock
                self._checkpoint_locked()
                if self._paused:
                    continue  # paused in between: wait for the resume (the arm checks a target's age again)
                cid = self.port.send(cmd)
                break
        self.sent.append(cid)
        return cid

    def _wait_final(self, cid: int, timeout_s: float, what: str, allow_stop: bool = False) -> arm_pb2.ArmResult:
        """The final result of ``cid``; paused runs keep waiting (the arm finishes); stop / fault end the wait
        (``allow_stop``: a stop does not, for the home move that a stop sends)."""
        deadline = time.monotonic() + timeout_s
        queried = False
        while True:
            r = self.port.final_result(cid)
            if r is not None:
                break
            with self._lock:
                if self._abort is not None and (self._abort.kind == "fault" or not allow_stop):
                    raise self._abort
            now = time.monotonic()
            if now > deadline:
                r = None if queried else self.port.query_final(cid)
                if r is not None:
                    break
                raise _Abort("fault", f"no final result from the arm for {what} (command {cid}) in {timeout_s:g} s")
            if now > deadline - timeout_s / 2 and not queried:
                queried = True
                r = self.port.query_final(cid)
                if r is not None:
                    break
            self._wake.wait(POLL_S)
            self._wake.clear()
        if r.failure == arm_pb2.FAILURE_ESTOP:
            raise _Abort("fault", f"the arm is e-stopped ({r.detail or 'FAILURE_ESTOP'})")
        return r

    def _run(self, plan: StartPlan) -> None:
        watching = False
        try:
            self._workspace = None
            ws = getattr(self.port, "workspace", None)
            if ws is not None:
                try:
                    self._workspace = ws()
                except Exception:  # no box known: every fruit is the arm's to refuse
                    log.debug("the arm's workspace box is unknown", exc_info=True)
            planner = self._get_planner() if plan.views > 1 else None
            watch = getattr(self.port, "watch_frames", None)
            if planner is not None and watch is not None:
                watch(True)  # the depth images of the views the fruit are seen in: only while a run may look
                watching = True
            self._harvest(plan)
            with self._lock:
                self._ended_mono = time.monotonic()
                self.current = None
                self._paused = False
                self.machine.go(State.DONE, self._done_reason)
        except _Abort as exc:
            if exc.kind == "fault":
                self._fault(exc.reason)
            else:
                self._go_home_after_stop(exc.reason)
        except Exception as exc:  # a bug must not leave the harvester "running" with nobody at the wheel
            log.exception("harvest run %d crashed", self.run_id)
            self._fault(f"internal error: {type(exc).__name__}: {exc}")
        finally:
            if watching:
                try:
                    self.port.watch_frames(False)  # type: ignore[attr-defined]
                except Exception:
                    log.debug("closing the frames subscriber failed", exc_info=True)
            self._publish()

    def _get_planner(self) -> ViewPlanner | None:
        if not self._planner_tried and self._planner_factory is not None and self.cfg.nbv.planner:
            self._planner_tried = True
            try:
                self._planner = self._planner_factory()
            except Exception as exc:  # no IK (the nbv extra missing) or no model: looks take the fixed offsets
                log.warning("next-best-view planner unavailable (%s): looks take the fixed look_offsets", exc)
            if self._planner is not None:
                log.info("looks are planned (next-best-view): candidates around the fruit, reachable by the arm's IK")
        return self._planner if self.cfg.nbv.planner else None

    def _go_home_after_stop(self, reason: str) -> None:
        self.current = None
        try:
            cid = self.port.send(arm_pb2.ArmCommand(type=arm_pb2.ARM_COMMAND_HOME))
            self.sent.append(cid)
            r = self._wait_final(cid, self.cfg.move_timeout_s, "home after stop", allow_stop=True)
            home = "the arm is home" if r.kind == arm_pb2.RESULT_SUCCEEDED else f"home failed: {r.detail}"
        except _Abort as exc:
            if exc.kind == "fault":
                self._fault(exc.reason)
                return
            home = exc.reason
        with self._lock:
            self._ended_mono = time.monotonic()
            self.map.skip_pending("the run was stopped")
            if self.state in RUNNING:
                self.machine.go(State.IDLE, f"{reason}; {home}")

    _done_reason = "done"

    def _attempts(self) -> int:
        return len(self.picks)

    def _limit_reached(self, plan: StartPlan) -> str | None:
        if plan.mode == "one" and self.picks:
            return "one fruit tried (mode one)"
        if plan.max_picks and self._attempts() >= plan.max_picks:
            return f"max_picks {plan.max_picks} reached"
        return None

    def _harvest(self, plan: StartPlan) -> None:
        passes = 1 + self.cfg.rescans
        cycle = 0
        while True:
            cycle += 1
            picks_before = self._attempts()
            for p in range(1, passes + 1):
                self.scan_pass = p
                for name in plan.scan:
                    stop = self._limit_reached(plan)
                    if stop:
                        self._finish(stop)
                        return
                    pose = self.cfg.pose(name)
                    assert pose is not None  # checked with the request
                    self._visit(pose, plan, p)
            stop = self._limit_reached(plan)
            if stop:
                self._finish(stop)
                return
            if plan.mode != "continuous":
                what = "the scan and its rescan" if passes > 1 else "the scan"
                self._finish(f"{what} found nothing more to pick")
                return
            if self._attempts() == picks_before:  # a cycle that found nothing: rest before the next
                self._enter(
                    self.state, f"continuous: cycle {cycle} found nothing; next in {self.cfg.continuous_rest_s:g} s"
                )
                self._sleep(self.cfg.continuous_rest_s)
                self._checkpoint()

    def _finish(self, why: str) -> None:
        with self._lock:
            n = self.map.skip_pending(f"not picked: {why}")
        self._done_reason = (
            f"{why}: {self.map.count(Status.PICKED)} picked, {self.map.count(Status.FAILED)} failed, "
            f"{self.map.count(Status.SKIPPED)} skipped" + (f" ({n} left pending)" if n else "")
        )

    def _pose_q(self, pose: ScanPose) -> np.ndarray | None:
        if pose.joints_rad:
            return np.asarray(pose.joints_rad, dtype=float)
        if pose.home_offset_rad:
            if self._home_q is None:
                return None
            return self._home_q + np.asarray(pose.home_offset_rad, dtype=float)
        return self._home_q

    def _move(self, pose: ScanPose, q: np.ndarray | None = None) -> arm_pb2.ArmResult | None:
        """Move the camera to ``pose`` (or to ``q``); the arm's final result, None when the move failed."""
        if q is None and pose.home_offset_rad and self._home_q is None:
            if self._move_home() is None:
                return None
        if q is None and not pose.is_home:
            q = self._pose_q(pose)
        if q is None:
            return self._move_home()
        self.waiting_for = f"the arm to reach {pose.name}"
        cmd = arm_pb2.ArmCommand(type=arm_pb2.ARM_COMMAND_MOVE_JOINTS)
        cmd.joint_position_rad.extend(float(v) for v in q)
        r = self._motion(cmd, f"the move to {pose.name}")
        self.waiting_for = ""
        if r.kind != arm_pb2.RESULT_SUCCEEDED:
            log.warning("move to %s: %s %s", pose.name, arm_pb2.FailureReason.Name(r.failure), r.detail)
            return None
        return r

    def _motion(self, cmd: arm_pb2.ArmCommand, what: str, tries: int = 2) -> arm_pb2.ArmResult:
        """Send a camera move and wait for its final result; a failure of the arm's state (the deadman of a
        loaded machine, busy) is tried again once, as a new command."""
        for attempt in range(tries):
            sent = arm_pb2.ArmCommand()
            sent.CopyFrom(cmd)
            r = self._wait_final(self._send(sent), self.cfg.move_timeout_s, what)
            if r.kind == arm_pb2.RESULT_SUCCEEDED or r.failure not in TRANSIENT_FAILURES or attempt == tries - 1:
                return r
            log.info("%s: %s, trying again", what, arm_pb2.FailureReason.Name(r.failure))
        raise AssertionError("unreachable")

    def _move_home(self) -> arm_pb2.ArmResult | None:
        self.waiting_for = "the arm to reach home"
        r = self._motion(arm_pb2.ArmCommand(type=arm_pb2.ARM_COMMAND_HOME), "the move home")
        self.waiting_for = ""
        if r.kind != arm_pb2.RESULT_SUCCEEDED:
            log.warning("home: %s %s", arm_pb2.FailureReason.Name(r.failure), r.detail)
            return None
        q = self.port.joints()
        if q is not None:
            self._home_q = np.asarray(q, dtype=float)
        return r

    def _wait_targets(self, after_ns: int, where: str) -> targets_pb2.PickingTargets:
        """The first targets with a target from a frame after ``after_ns``; the newest empty one once targets
        have come for ``empty_view_s`` without any (an empty view). While none come at all the run waits, saying
        why (a perception or localiser outage): it never uses older targets."""
        t0 = time.monotonic()
        first_empty: float | None = None
        outage = False
        self.waiting_for = f"targets from a frame after the arm reached {where}"
        while True:
            self._checkpoint()
            msg = self.port.newest_targets()
            now = time.monotonic()
            if msg is not None and self._ahead(msg):
                msg = None  # stamped ahead of the robot clock: forged or a wrong clock, never picked from
            if msg is not None and msg.header.stamp_ns > after_ns:
                if outage:
                    self._enter(self.state, f"targets again at {where}")
                if msg.targets:
                    self.waiting_for = ""
                    return msg
                first_empty = first_empty if first_empty is not None else now
                if now - first_empty >= self.cfg.empty_view_s:
                    self.waiting_for = ""
                    return msg
            elif not outage and now - t0 > self.cfg.target_timeout_s:
                outage = True
                reason = (
                    f"waiting at {where}: no targets from a frame after the move for {now - t0:.0f} s "
                    "(perception or the localiser is not publishing); nothing is picked meanwhile"
                )
                log.warning("%s", reason)
                self._enter(State.SCANNING, reason)
                self._publish()
            self._wake.wait(POLL_S)
            self._wake.clear()

    def _observe(self, msg: targets_pb2.PickingTargets, where: str) -> dict[int, targets_pb2.PickingTarget]:
        """Merge the targets seen from pose ``where`` into the map: fruit id -> the view's target of it (the
        best one). Views of a fruit count distinct poses: looking again from the same pose is no new view."""
        view = self._views.setdefault(where, len(self._views) + 1)
        seen: dict[int, targets_pb2.PickingTarget] = {}
        with self._lock:  # progress() reads the map from other threads
            for t in msg.targets[: self.cfg.max_targets_per_view]:  # the localiser sends 16 at most
                obs = observation_of(t, view, msg.header.stamp_ns)
                if obs is None:
                    continue
                f = self.map.add(obs)
                seen.setdefault(f.fruit_id, t)
        return seen

    def _ahead(self, msg: targets_pb2.PickingTargets) -> bool:
        now = self.port.robot_now_ns()
        if now is None or msg.header.stamp_ns <= now + int(self.cfg.clock_tolerance_s * 1e9):
            return False
        if not self._warned_ahead:
            self._warned_ahead = True
            log.warning("targets stamped %.3f s ahead of the robot clock: ignored", (msg.header.stamp_ns - now) / 1e9)
        return True

    def _fresh(self, msg: targets_pb2.PickingTargets) -> bool:
        now = self.port.robot_now_ns()
        if now is None:
            return False
        ttl = msg.ttl_ns or int(2e9)
        return now <= msg.header.stamp_ns + ttl

    def _look_for_missing(self, seen: dict, plan: StartPlan) -> bool:
        """Nothing to pick in view (no target, or only false ones outside the box) before any pick at the pose:
        the fruit may hide behind the leaves (after a pick an empty view means the pose is done)."""
        nothing = all(self.map.fruits[i].status is Status.SKIPPED for i in seen)
        return nothing and plan.views > 1 and self.cfg.nbv.look_missing

    def _take_view(self, k: int, cand, records: list) -> tuple[dict, targets_pb2.PickingTargets | None]:
        """Move the camera to the ``k``-th planned view ``cand`` and wait for its targets; the view's record is
        appended to ``records`` (None targets: the arm did not get there)."""
        rec: dict = {"view": k, "predicted_exposure": _r(cand.exposure, 3)}
        records.append((rec, cand.t_base_camera))
        name = f"view-{k}"
        t_move = time.monotonic()
        r = self._move(ScanPose(name), cand.q)
        rec["move_s"] = _r(time.monotonic() - t_move, 3)
        if r is None:
            rec["outcome"], rec["detail"] = "move_failed", "the arm did not get there"
            return rec, None
        return rec, self._wait_targets(r.header.stamp_ns, name)

    def _back_at_pose(self, pose: ScanPose, pose_q, result, plan: StartPlan) -> int | None:
        """After a pick from a look for a missing fruit: the stamp from which the pose's next targets count, back
        at the pose; None when the visit ends (the run's limit reached, or the pose not reached again)."""
        if self._limit_reached(plan):
            return None
        if pose.is_home:
            return int(result.header.stamp_ns)
        back = self._move(pose, pose_q)
        return None if back is None else int(back.header.stamp_ns)

    def _visit(self, pose: ScanPose, plan: StartPlan, scan_pass: int) -> None:
        self.scan_pose = pose.name
        label = "rescan" if scan_pass > 1 else "scan"
        self._enter(State.SCANNING, f"{label} pass {scan_pass}: moving to {pose.name}")
        arrived = self._move(pose)
        if arrived is None:
            self._enter(State.SCANNING, f"{label}: {pose.name} not reached, moving on")
            return
        pose_q = self.port.joints()
        after_ns = arrived.header.stamp_ns
        deferred: set[int] = set()
        missing_looked = picked_here = False
        while True:
            if self._limit_reached(plan):
                return
            self._enter(State.SCANNING, f"{label} pass {scan_pass}: looking for fruit at {pose.name}")
            msg = self._wait_targets(after_ns, pose.name)
            seen = self._observe(msg, pose.name)
            todo = [f for f in self.map.pending([self.map.fruits[i] for i in seen]) if f.fruit_id not in deferred]
            todo = self._inside_workspace(todo)
            if not todo and not picked_here and not missing_looked and self._look_for_missing(seen, plan):
                missing_looked = True  # once per visit: an empty pose is no reason to look again and again
                result = self._look_missing(pose, msg, plan.views)
                if result is not None:  # a fruit seen from one of the views, picked from there
                    resumed_ns = self._back_at_pose(pose, pose_q, result, plan)
                    if resumed_ns is None:
                        return
                    after_ns = resumed_ns
                    continue
            if not todo:
                why = "empty view" if not msg.targets else "no pending fruit in view"
                self._enter(State.SCANNING, f"{label}: {why} at {pose.name}, moving on")
                return
            fruit = todo[0]
            self.current = fruit
            look_s = 0.0
            reason = self._look_reason(fruit, seen[fruit.fruit_id])
            if plan.views > 1 and fruit.views < plan.views and reason is not None:
                t_look = time.monotonic()
                if not self._look_planned(fruit, pose, msg, seen[fruit.fruit_id], plan.views, reason):
                    self._look(fruit, pose, pose_q, plan.views)
                look_s = time.monotonic() - t_look
                back = self._move(pose, pose_q if not pose.is_home else None)
                if back is None:
                    self._enter(State.SCANNING, f"{label}: {pose.name} not reached after the look, moving on")
                    return
                after_ns = back.header.stamp_ns
                msg = self._wait_targets(after_ns, pose.name)
                seen = self._observe(msg, pose.name)
                if fruit.fruit_id not in seen:
                    deferred.add(fruit.fruit_id)  # not seen again from here: later, from another pose
                    continue
            if not self._fresh(msg):
                after_ns = msg.header.stamp_ns  # stale by now (a pause, a slow move): look again
                continue
            result = self._pick(fruit, seen[fruit.fruit_id], msg, look_s)
            self.current = None
            picked_here = True
            after_ns = result.header.stamp_ns
            if self._limit_reached(plan):
                return
            if not pose.is_home:  # the arm ends a pick at home: back to this pose to look again
                back = self._move(pose, pose_q)
                if back is None:
                    return
                after_ns = back.header.stamp_ns

    def _look(self, fruit: Fruit, pose: ScanPose, pose_q: np.ndarray | None, views: int) -> None:
        base = pose_q if pose_q is not None else self._home_q
        if base is None:
            return
        for off in self.cfg.look_offsets:
            if fruit.views >= views:
                return
            self._enter(State.LOOKING, f"fruit {fruit.fruit_id}: view {fruit.views + 1} of {views} ({off.name})")
            q = np.asarray(base, dtype=float) + np.asarray(off.home_offset_rad, dtype=float)
            r = self._move(off, q)
            if r is None:
                continue
            msg = self._wait_targets(r.header.stamp_ns, off.name)
            self._observe(msg, f"{pose.name}+{off.name}")

    def _inside_workspace(self, fruits: list[Fruit]) -> list[Fruit]:
        """``fruits`` whose aim point (centre - radius along the approach, +x) lies in the arm's workspace box; the
        others are skipped, never picked: the arm refuses them (a false detection behind the tree, seen through
        the leaves), and in mode one such an attempt would end the run before the real fruit."""
        box = getattr(self, "_workspace", None)
        if box is None:
            return fruits
        lo, hi = box
        keep = []
        for f in fruits:
            aim = f.centre_m - np.array([f.radius_m, 0.0, 0.0])
            if np.all(aim >= lo) and np.all(aim <= hi):
                keep.append(f)
                continue
            with self._lock:
                f.status = Status.SKIPPED
                f.detail = f"outside the arm's workspace box at {np.round(aim, 3).tolist()}: not picked"
            log.info("fruit %d: %s", f.fruit_id, f.detail)
        return keep

    def _look_reason(self, fruit: Fruit, target: targets_pb2.PickingTarget) -> str | None:
        """Why ``fruit`` (``target`` in the view) needs more views: occlusion unknown or above max_occlusion
        (fused over the map), or the view's target scoring low (nbv.min_score / min_quality); None: it does not."""
        occ = fruit.occlusion
        if occ is None:
            return "occlusion_unknown"
        if occ > self.cfg.max_occlusion:
            return "occluded"
        if target.score < self.cfg.nbv.min_score:
            return "low_score"
        if target.quality < self.cfg.nbv.min_quality:
            return "low_quality"
        return None

    def _clear(self, t: targets_pb2.PickingTarget) -> bool:
        """A view's target clear enough to stop looking: known occlusion within max_occlusion, score and quality
        above the thresholds."""
        occ = t.occlusion_estimate
        nb = self.cfg.nbv
        return 0.0 <= occ <= self.cfg.max_occlusion and t.score >= nb.min_score and t.quality >= nb.min_quality

    def _look_missing(self, pose: ScanPose, msg: targets_pb2.PickingTargets, views: int) -> arm_pb2.ArmResult | None:
        """No target at ``pose``: views around the canopy on the optical axis (``nbv.look.prior_centre`` of the
        depth image); the first fruit one of them sees is picked from there (the arm stands where it saw it,
        the target is fresh). The pick's final result, None when no view saw a fruit (or none was planned)."""
        from .nbv.look import match_target, prior_centre

        planner = self._planner if self.cfg.nbv.planner else None
        depth_of = getattr(self.port, "depth_view", None)
        dv = depth_of(msg) if planner is not None and depth_of is not None else None
        if planner is None or dv is None:
            return None
        nb = self.cfg.nbv
        centre = prior_centre(dv, nb.prior_radius_m)
        if not planner.inside(centre):
            return None
        self._enter(State.LOOKING, f"empty view at {pose.name}: planning views around the canopy (missing)")
        rec0: dict = {"view": 0, "outcome": "no_target"}
        rec0["predicted_exposure"] = _r(predicted_exposure(dv, centre, nb.prior_radius_m, dv.t_base_camera[:3, 3]), 3)
        cands, chosen = planner.plan(dv, centre, nb.prior_radius_m, views - 1)
        log.info(
            "empty view at %s: %d of %d candidate views around the prior chosen, predicted exposure %s",
            pose.name,
            len(chosen),
            len(cands),
            [round(c.exposure or 0.0, 2) for c in chosen],
        )
        self._looks += 1
        decision = functools.partial(
            decision_message,
            robot=self.cfg.robot_id,
            trial=self._looks,
            stamp_ns=msg.header.stamp_ns,
            reason="missing",
            expected_centre_m=centre,
            expected_radius_m=nb.prior_radius_m,
            prior=True,
            candidates=cands,
            chosen=chosen,
        )
        records: list[tuple[dict, np.ndarray | None]] = [(rec0, dv.t_base_camera)]
        t0 = time.monotonic()
        self._decide(decision(views=records))
        found: tuple[Fruit, targets_pb2.PickingTarget, targets_pb2.PickingTargets, int] | None = None
        for k, cand in enumerate(chosen, start=1):
            self._enter(
                State.LOOKING,
                f"missing at {pose.name}: view {k + 1} of {views} (turned {cand.yaw_deg:g} deg yaw, "
                f"{cand.pitch_deg:g} deg pitch; predicted exposure {cand.exposure or 0.0:.2f})",
            )
            name = f"view-{k}"
            rec, m = self._take_view(k, cand, records)
            if m is None:
                continue
            seen = self._observe(m, f"{pose.name}/missing/{name}")
            tg = match_target(m, centre, False, nb.match_radius_m)
            fruit = None
            if tg is not None:
                fruit = next((self.map.fruits[i] for i, t in seen.items() if t == tg), None)
            rec["outcome"] = "seen" if fruit is not None else "no_target"
            rec.update(_target_fields(tg if fruit is not None else None))
            if (
                fruit is not None
                and tg is not None
                and fruit.status is Status.PENDING
                and self._inside_workspace([fruit])
            ):
                found = (fruit, tg, m, k)
                if self._clear(tg):
                    break
        look_s = time.monotonic() - t0
        self._decide(
            decision(
                views=records,
                done=True,
                fused_centre_m=None if found is None else found[0].centre_m,
                fused_radius_m=0.0 if found is None else found[0].radius_m,
                source_view=None if found is None else found[3],
                fused_views=() if found is None else [found[3]],
                spread_mm=None if found is None else 0.0,
                look_s=look_s,
            )
        )
        if found is None:
            return None
        fruit, tg, m, k = found
        if records[-1][0].get("view") != k:  # the fruit's view is not where the arm stands: back there
            cand = chosen[k - 1]
            r = self._move(ScanPose(f"view-{k}"), cand.q)
            if r is None:
                return None
            m = self._wait_targets(r.header.stamp_ns, f"view-{k}")
            seen = self._observe(m, f"{pose.name}/missing/view-{k}")
            if fruit.fruit_id not in seen:
                return None
            tg = seen[fruit.fruit_id]
        if not self._fresh(m):
            return None
        self.current = fruit
        result = self._pick(fruit, tg, m, look_s)
        self.current = None
        return result

    def _look_planned(
        self,
        fruit: Fruit,
        pose: ScanPose,
        msg: targets_pb2.PickingTargets,
        target: targets_pb2.PickingTarget,
        views: int,
        reason: str = "",
    ) -> bool:
        """Next-best views of ``fruit`` (seen in ``msg`` from ``pose``); False when they cannot be planned (no
        planner, no depth image of ``msg``'s frame): the caller looks with the fixed offsets then."""
        planner = self._planner if self.cfg.nbv.planner else None
        depth_of = getattr(self.port, "depth_view", None)
        if planner is None or depth_of is None:
            return False
        dv = depth_of(msg)
        if dv is None:
            log.info(
                "fruit %d: no depth image of its frame (seq %d): fixed look offsets", fruit.fruit_id, msg.header.seq
            )
            return False
        nb = self.cfg.nbv
        centre = fruit.centre_m
        radius = fruit.radius_m or nb.prior_radius_m
        if not reason:
            occ = target.occlusion_estimate
            reason = "occluded" if 0.0 <= occ <= 1.0 else "occlusion_unknown"
        self._enter(State.LOOKING, f"fruit {fruit.fruit_id}: planning views ({reason})")
        cam0 = dv.t_base_camera[:3, 3]
        rec0: dict = {"view": 0, "outcome": "seen", **_target_fields(target)}
        rec0["predicted_exposure"] = _r(predicted_exposure(dv, centre, radius, cam0), 3)
        cands: list[ViewCandidate] = []
        chosen: list[ViewCandidate] = []
        if planner.inside(centre):
            t_plan = time.perf_counter()
            cands, chosen = planner.plan(dv, centre, radius, views - fruit.views)
            log.info(
                "fruit %d (%s): %d of %d candidate views chosen in %.0f ms, predicted exposure %s (first %.2f)",
                fruit.fruit_id,
                reason,
                len(chosen),
                len(cands),
                1000 * (time.perf_counter() - t_plan),
                [round(c.exposure or 0.0, 2) for c in chosen],
                rec0["predicted_exposure"] or 0.0,
            )
        else:
            rec0["detail"] = "the fruit is outside the arm's workspace box: no views planned"
        self._looks += 1
        decision = functools.partial(
            decision_message,
            robot=self.cfg.robot_id,
            trial=self._looks,
            stamp_ns=msg.header.stamp_ns,
            reason=reason,
            expected_centre_m=centre,
            expected_radius_m=radius,
            prior=False,
            candidates=cands,
            chosen=chosen,
        )
        records: list[tuple[dict, np.ndarray | None]] = [(rec0, dv.t_base_camera)]
        record_of = {self._views[pose.name]: 0} if pose.name in self._views else {}  # map view id -> record
        t0 = time.monotonic()
        self._decide(decision(views=records))
        for k, cand in enumerate(chosen, start=1):
            if fruit.views >= views:
                break
            self._enter(
                State.LOOKING,
                f"fruit {fruit.fruit_id}: view {fruit.views + 1} of {views} (turned {cand.yaw_deg:g} deg yaw, "
                f"{cand.pitch_deg:g} deg pitch; predicted exposure {cand.exposure or 0.0:.2f})",
            )
            name = f"view-{k}"
            rec, m = self._take_view(k, cand, records)
            if m is None:
                continue
            label = f"{pose.name}/fruit-{fruit.fruit_id}/{name}"
            seen = self._observe(m, label)
            record_of[self._views[label]] = k
            tg = seen.get(fruit.fruit_id)
            rec["outcome"] = "seen" if tg is not None else "no_target"
            rec.update(_target_fields(tg))
            if tg is not None and self._clear(tg):
                break  # clear enough from here
        with self._lock:
            fused = fuse_estimates(estimates_of(fruit), nb.agree_m)
            if fused is not None:
                self._looked.add(fruit.fruit_id)
        self._decide(
            decision(
                views=records,
                done=True,
                fused_centre_m=None if fused is None else fused.centre_m,
                fused_radius_m=0.0 if fused is None else fused.radius_m,
                source_view=None if fused is None else record_of.get(fused.source_view, -1),
                fused_views=() if fused is None else [record_of[v] for v in fused.views_used if v in record_of],
                spread_mm=None if fused is None else round(1000 * fused.spread_m, 2),
                look_s=time.monotonic() - t0,
            )
        )
        return True

    def _decide(self, msg: views_pb2.ViewDecision) -> None:
        if self.on_decision is None:
            return
        try:
            self.on_decision(msg)
        except Exception:  # the record for viewers must never cost the run
            log.exception("publishing view decision %d failed", msg.trial)

    def _pick(
        self, fruit: Fruit, target: targets_pb2.PickingTarget, msg: targets_pb2.PickingTargets, look_s: float
    ) -> arm_pb2.ArmResult:
        occ = fruit.occlusion
        occ_s = f"{occ:.2f}" if occ is not None else "unknown"
        self._enter(
            State.PICKING,
            f"picking fruit {fruit.fruit_id} at {np.round(fruit.centre_m, 3).tolist()} (occlusion {occ_s}, "
            f"{fruit.views} view{'s' if fruit.views != 1 else ''})",
        )
        self._checkpoint()
        cmd = arm_pb2.ArmCommand(type=arm_pb2.ARM_COMMAND_HARVEST)
        fused = None
        if fruit.fruit_id in self._looked:
            with self._lock:
                fused = fuse_estimates(estimates_of(fruit), self.cfg.nbv.agree_m)
        cmd.target.CopyFrom(fused_target(target, fruit, fused))
        cmd.target_stamp_ns = msg.header.stamp_ns
        cmd.target_ttl_ns = msg.ttl_ns
        t0 = time.monotonic()
        cid = self._send(cmd)
        r = self._wait_final(cid, self.cfg.pick_timeout_s, f"the pick of fruit {fruit.fruit_id}")
        ok = r.kind == arm_pb2.RESULT_SUCCEEDED
        transient = not ok and r.failure in TRANSIENT_FAILURES
        rec = PickRecord(fruit.fruit_id, cid, ok, int(r.failure), r.detail, time.monotonic() - t0, look_s)
        rec.timings = list(r.timings)
        with self._lock:
            self.picks.append(rec)
            self.map.record_attempt(fruit.fruit_id, ok, int(r.failure), r.detail, transient)
        if ok:
            log.info("fruit %d picked (%s)", fruit.fruit_id, r.detail)
        else:
            log.info("fruit %d: %s %s", fruit.fruit_id, arm_pb2.FailureReason.Name(r.failure), r.detail)
        self._publish()
        return r

    # ---- progress ------------------------------------------------------------------------------------------
    def _on_transition(self, _t: Transition) -> None:
        self._publish()

    def _publish(self) -> None:
        if self.on_progress is None:
            return
        try:
            self.on_progress(self.progress())
        except Exception:  # progress is a report; it never takes the run down
            log.debug("progress publish failed", exc_info=True)

    def progress(self) -> harvester_pb2.HarvesterProgress:
        with self._lock:
            msg = harvester_pb2.HarvesterProgress(state=self.state.proto, reason=self.machine.reason)
            msg.header.stamp_ns = time.time_ns()
            msg.header.robot_id = self.cfg.robot_id
            msg.header.frame_id = BASE_FRAME
            msg.header.seq = self._seq
            self._seq += 1
            msg.run_id = self.run_id
            if self.plan is not None:
                msg.mode = MODE_PROTO[self.plan.mode]
            if self.current is not None:
                _fill_fruit(msg.current, self.current)
            msg.picked = self.map.count(Status.PICKED)
            msg.failed = self.map.count(Status.FAILED)
            msg.skipped = self.map.count(Status.SKIPPED)
            msg.pending = self.map.count(Status.PENDING)
            for rec in self.picks[-PROGRESS_PICKS:]:  # a continuous run's message stays bounded
                p = msg.picks.add(
                    fruit_id=rec.fruit_id,
                    command_id=rec.command_id,
                    succeeded=rec.succeeded,
                    failure=rec.failure,
                    detail=rec.detail,
                    pick_s=rec.pick_s,
                    look_s=rec.look_s,
                )
                p.timings.extend(rec.timings)
            if self.run_id:
                end = self._ended_mono if self._ended_mono is not None else time.monotonic()
                msg.elapsed_s = max(end - self._started_mono, 0.0)
                if msg.elapsed_s > 0:
                    msg.fruits_per_minute = 60.0 * msg.picked / msg.elapsed_s
            for f in self.map.fruits.values():
                _fill_fruit(msg.fruits.add(), f)
            msg.scan_pose, msg.scan_pass, msg.waiting_for = self.scan_pose, self.scan_pass, self.waiting_for
            last = self.machine.last
            if last is not None:
                msg.last_transition.from_state = last.source.proto
                msg.last_transition.to_state = last.target.proto
                msg.last_transition.reason = last.reason
                msg.last_transition.stamp_ns = last.stamp_ns
            return msg


_FRUIT_STATUS = {
    Status.PENDING: harvester_pb2.FRUIT_STATUS_PENDING,
    Status.PICKED: harvester_pb2.FRUIT_STATUS_PICKED,
    Status.FAILED: harvester_pb2.FRUIT_STATUS_FAILED,
    Status.SKIPPED: harvester_pb2.FRUIT_STATUS_SKIPPED,
}


def _fill_fruit(out: harvester_pb2.FruitEntry, f: Fruit) -> None:
    c = f.centre_m
    out.fruit_id = f.fruit_id
    out.position_base_m.x, out.position_base_m.y, out.position_base_m.z = (float(v) for v in c)
    out.radius_m = f.radius_m
    occ = f.occlusion
    out.occlusion_estimate = -1.0 if occ is None else occ
    out.views = f.views
    out.status = _FRUIT_STATUS[f.status]
    out.attempts = f.attempts
    out.failure = f.failure  # type: ignore[assignment]  # a FailureReason value kept as int
    out.detail = f.detail
