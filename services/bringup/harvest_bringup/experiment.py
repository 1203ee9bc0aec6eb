"""The harvesting experiment of the paper (Section IV, Table III) against the simulator, over Zenoh only.

Before the first trial :meth:`HarvestExperiment.check_stack` checks the stack it is given: a simulator must
answer (resets and ground truth need it), it must present one fruit per trial (``n_fruits = 1``), the running
perception must be in the requested mode (``model`` or ``oracle``) and the oracle needs the simulator's
ground-truth masks. A mismatch is refused with the fix, instead of trials that fail for the wrong reason.

Each trial resets the simulated tree with one target fruit at a requested occlusion level (a scene whose fruit
is out of view or outside the class is re-drawn with another seed, at most ``scene_attempts`` times), waits for
the localiser's first fresh targets, asks the arm to harvest the best one (``ARM_COMMAND_HARVEST`` without a
target: the arm chooses among fresh targets itself), waits for the final result and asks the simulator whether
the fruit ended in the basket. H = N_picked / N_total per occlusion level (paper eq. 11). Every trial becomes a
:class:`~harvest_bringup.records.TrialRecord` (mask IoU in the target's frame, picking-point / centre / aim
errors, the TCP's offset from the fruit when the fingers closed, the fixture force, step timings, one failure
class), appended to ``trials.jsonl`` as it ends so an interrupted run resumes.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable

import numpy as np
import zenoh

from harvest.v1 import arm_pb2, sim_pb2, targets_pb2
from harvest_core.errors import HarvestError
from harvest_core.keys import (
    ARM_FINAL_RESULT,
    SIM_GROUND_TRUTH,
    SIM_RESET,
    config_key,
    queryable_key,
    sim_key,
    stream,
)
from harvest_core.masks import decode_mask, iou_matrix
from harvest_core.occlusion import OcclusionLevel, level_bounds
from harvest_core.pubsub import TypedPublisher, TypedSubscriber, decode, encoding_for
from harvest_core.robot_clock import RobotClock
from harvest_core.transforms import vec3 as _vec
from harvest_harvester.nbv.look import look_reason

from .look import LookAgain, LookOutcome
from .records import DETECTION_IOU, LEVEL_ORDER, TrialRecord, classify
from .trial_config import NbvConfig

log = logging.getLogger(__name__)

LEVELS = {lv.label: int(lv) for lv in OcclusionLevel}  # name -> harvest.v1 OcclusionLevel
# (exclusive low, inclusive high) occlusion ratio of each class
LEVEL_BOUNDS = {lv.label: level_bounds(lv) for lv in OcclusionLevel}
PERCEPTION_MODES = ("model", "oracle")
RESET_WAIT_S = 5.0  # a reset refused because a trajectory runs is retried this long
FINAL = {arm_pb2.RESULT_SUCCEEDED, arm_pb2.RESULT_FAILED, arm_pb2.RESULT_REFUSED}
APPROACH_AXIS = np.array([1.0, 0.0, 0.0])  # the paper orientation {-pi, -pi/2, 0}: approach along base +x
# How long a failed trial waits for a stop signal that may be on its way (the signal and the failure it caused
# race: a Ctrl-C stops the stack's processes as it reaches this one) before it counts as an error.
STOP_GRACE_S = 1.0


class ExperimentError(HarvestError):
    """The stack did not answer as the experiment needs (simulator query failed, ...)."""


class StackMismatch(ExperimentError):
    """The running stack is not the one the experiment was asked to measure; the message says how to fix it."""


def trial_seed(base: int, index_in_level: int, k: int) -> int:
    """Seed of trial ``k`` (the ``index_in_level``-th of its level): the same base seed, the same scenes."""
    return base + 1000 * index_in_level + k


class _BySeq:
    """The newest ``n`` messages of a stream by header seq (frames' masks and ground truth)."""

    def __init__(self, n: int = 64) -> None:
        self._n = n
        self._items: OrderedDict[int, object] = OrderedDict()
        self._lock = threading.Lock()
        self.latest = None

    def put(self, item) -> None:
        msg = item.message
        with self._lock:
            self._items[msg.header.seq] = msg
            self._items.move_to_end(msg.header.seq)
            while len(self._items) > self._n:
                self._items.popitem(last=False)
            self.latest = msg

    def get(self, seq: int):
        with self._lock:
            return self._items.get(seq)

    def newest_after(self, stamp_ns: int):
        with self._lock:
            m = self.latest
        return m if m is not None and m.header.stamp_ns > stamp_ns else None


class HarvestExperiment:
    """Drives trials through the public streams and queryables; knows nothing of the services' insides."""

    def __init__(
        self, session: zenoh.Session, robot: str, perception: str = "model", query_timeout_s: float = 30.0
    ) -> None:
        if perception not in PERCEPTION_MODES:
            raise ValueError(f"perception must be one of {PERCEPTION_MODES}, got {perception!r}")
        self.session = session
        self.robot = robot
        self.perception = perception
        self.query_timeout_s = query_timeout_s
        self.scene_attempts = 3
        cmd = stream("arm_command")
        self._command = TypedPublisher(session, cmd.key(robot), cmd.message, cmd.delivery)
        self._clock = RobotClock(session, robot)  # commands are stamped: the arm refuses stale ones
        res = stream("arm_result")
        self._results = TypedSubscriber(session, res.key(robot), res.message, res.delivery, capacity=1024)
        self._targets_lock = threading.Lock()
        self._targets_hist: list[targets_pb2.PickingTargets] = []
        tg = stream("targets")
        self._targets = TypedSubscriber(session, tg.key(robot), tg.message, tg.delivery, on_message=self._on_targets)
        self._masks, self._truth = _BySeq(400), _BySeq(400)
        ms, gt = stream("masks"), stream("sim_masks")
        self._masks_sub = TypedSubscriber(session, ms.key(robot), ms.message, ms.delivery, on_message=self._masks.put)
        self._truth_sub = TypedSubscriber(session, gt.key(robot), gt.message, gt.delivery, on_message=self._truth.put)
        self._command_id = int(time.time()) % 1_000_000 * 1000  # unique across resumed runs on one arm
        self._stop = threading.Event()  # set by run()'s caller on Ctrl-C: waits end, the trial is abandoned
        self.look: LookAgain | None = None  # set by enable_views(): a second look before the pick

    def enable_views(self, views: int, cfg: NbvConfig) -> None:
        """Up to ``views`` views per fruit (docs/next-best-view.md); 1 keeps the paper's single view."""
        if self.look is not None:
            self.look.close()
            self.look = None
        if views > 1:
            self.look = LookAgain(self, cfg, views)

    def _on_targets(self, item) -> None:
        with self._targets_lock:
            self._targets_hist.append(item.message)
            del self._targets_hist[:-400]

    def latest_targets(self, after_stamp_ns: int = 0) -> targets_pb2.PickingTargets | None:
        """The newest PickingTargets whose frame is newer than ``after_stamp_ns`` (possibly with no targets)."""
        with self._targets_lock:
            t = self._targets_hist[-1] if self._targets_hist else None
        return t if t is not None and t.header.stamp_ns > after_stamp_ns else None

    def harvest(
        self,
        target: targets_pb2.PickingTarget | None,
        targets: targets_pb2.PickingTargets | None,
        seq: int,
        stamp_ns: int = 0,
    ) -> int:
        """Send ARM_COMMAND_HARVEST (with ``target`` from ``targets``, or none: the arm chooses); its command id.
        ``stamp_ns``: the target's robot-clock stamp when it is not its message's (a fusion of several views)."""
        self._command_id += 1
        cmd = arm_pb2.ArmCommand(command_id=self._command_id, type=arm_pb2.ARM_COMMAND_HARVEST)
        cmd.header.robot_id = self.robot
        cmd.header.seq = seq
        if target is not None and targets is not None:
            cmd.target.CopyFrom(target)
            cmd.target_stamp_ns = stamp_ns or targets.header.stamp_ns
            cmd.target_ttl_ns = targets.ttl_ns
        self._command.put(self._clock.stamp(cmd))
        return self._command_id

    def move_joints(self, q, seq: int) -> int:
        """Send ARM_COMMAND_MOVE_JOINTS (the arm plans and checks the move like any other); its command id."""
        self._command_id += 1
        cmd = arm_pb2.ArmCommand(command_id=self._command_id, type=arm_pb2.ARM_COMMAND_MOVE_JOINTS)
        cmd.header.robot_id, cmd.header.seq = self.robot, seq
        cmd.joint_position_rad.extend(float(v) for v in q)
        self._command.put(self._clock.stamp(cmd))
        return self._command_id

    def go_home(self, seq: int, timeout_s: float) -> arm_pb2.ArmResult | None:
        self._command_id += 1
        cmd = arm_pb2.ArmCommand(command_id=self._command_id, type=arm_pb2.ARM_COMMAND_HOME)
        cmd.header.robot_id, cmd.header.seq = self.robot, seq
        self._command.put(self._clock.stamp(cmd))
        return self._wait_result(self._command_id, timeout_s)

    def wait_targets_after(self, stamp_ns: int, timeout_s: float) -> targets_pb2.PickingTargets | None:
        """The first targets with a target from a frame newer than ``stamp_ns``; else the newest such message
        without one (the view saw nothing), or None when no frame newer than ``stamp_ns`` was localised."""
        found = self._wait_targets(stamp_ns, timeout_s)
        return found if found is not None else self.latest_targets(stamp_ns)

    def truth_masks(self, seq: int):
        """The simulator's ground-truth masks of frame ``seq`` (``--gt-masks``), or None."""
        return self._truth.get(seq)

    def wait_result(self, command_id: int, timeout_s: float, on_step=None) -> arm_pb2.ArmResult | None:
        return self._wait_result(command_id, timeout_s, on_step)

    def close(self) -> None:
        for s in (self._command, self._clock, self._results, self._targets, self._masks_sub, self._truth_sub):
            s.close()
        if self.look is not None:
            self.look.close()

    # ---- queries ---------------------------------------------------------------------------------------
    def _query(self, which: str, request, reply_type):
        replies = self.session.get(
            sim_key(self.robot, which),
            payload=request.SerializeToString(),
            encoding=encoding_for(type(request)),
            timeout=self.query_timeout_s,
        )
        for reply in replies:
            if reply.ok is not None:
                return decode(reply.ok.payload.to_bytes(), reply_type)
            raise ExperimentError(f"{which}: {reply.err.payload.to_string() if reply.err is not None else 'no reply'}")
        raise ExperimentError(f"no reply from {sim_key(self.robot, which)} within {self.query_timeout_s} s")

    def service_config(self, service: str, timeout_s: float = 5.0) -> dict | None:
        for reply in self.session.get(config_key(self.robot, service), timeout=timeout_s):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_string())
        return None

    def check_stack(self, model: str | None = None, depth_strategy: str | None = None) -> dict:
        """Refuse a stack that cannot give meaningful trials (see the module docstring); returns what it found."""
        sim = self.service_config("sim")
        if sim is None:
            raise StackMismatch(
                f"no simulator answered {config_key(self.robot, 'sim')}: the experiment resets the scene and reads "
                "its ground truth, so it runs in simulation only (start the stack with `harvest demo` or "
                "`harvest launch deploy/launch/sim-stack.toml`)"
            )
        if sim.get("n_fruits") != 1:
            raise StackMismatch(
                f"the simulator presents {sim.get('n_fruits')} fruits per scene; the experiment needs one target "
                "fruit per trial (paper Section IV): start the sim with `--set n_fruits=1`"
            )
        per = self.service_config("perception")
        if per is None:
            raise StackMismatch(f"no perception service answered {config_key(self.robot, 'perception')}")
        mode = per.get("mode", "model")
        if mode != self.perception:
            raise StackMismatch(
                f"asked for --perception {self.perception} but the running perception is in mode '{mode}': "
                f"restart it with `harvest run perception{' --oracle' if self.perception == 'oracle' else ''}`"
            )
        if self.perception == "oracle" and not sim.get("gt_masks", False):
            raise StackMismatch(
                "oracle perception needs the simulator's ground-truth masks: start the sim with --gt-masks"
            )
        if model and self.perception == "model" and not str(per.get("model", "")).endswith(model.split("/")[-1]):
            raise StackMismatch(f"asked for --model {model} but the running perception uses {per.get('model')!r}")
        if depth_strategy:
            loc = self.service_config("localiser") or {}
            running = loc.get("localisation", {}).get("depth_strategy")
            if running != depth_strategy:
                raise StackMismatch(
                    f"asked for --depth-strategy {depth_strategy} but the running localiser uses {running!r}: "
                    f"restart it with `harvest run localiser --strategy {depth_strategy}`"
                )
        if not sim.get("gt_masks", False):
            log.warning("the simulator does not publish ground-truth masks (--gt-masks): mask IoU is not scored")
        return {"sim": sim, "perception": per}

    def reset(self, seed: int, level: str | None, n_fruits: int = 1) -> sim_pb2.GroundTruth:
        """Reset with fruit 0 at ``level`` (None: uncontrolled) and at least ``n_fruits`` fruits."""
        req = sim_pb2.SimResetRequest(seed=seed, requested_by="experiment")  # the sim refuses an empty reset
        req.fruit_occlusion.append(LEVELS[level] if level else sim_pb2.OCCLUSION_UNSPECIFIED)
        req.fruit_occlusion.extend([sim_pb2.OCCLUSION_UNSPECIFIED] * (n_fruits - 1))
        deadline = time.monotonic() + RESET_WAIT_S
        while True:  # the sim refuses a reset while a trajectory runs (the arm's last motion may be ending)
            try:
                reply = self._query(SIM_RESET, req, sim_pb2.SimResetReply)
                break
            except ExperimentError as exc:
                if "trajectory is running" not in str(exc) or time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        if not reply.ok:
            raise ExperimentError(f"sim reset refused: {reply.detail}")
        return reply.ground_truth

    def ground_truth(self) -> sim_pb2.GroundTruth:
        return self._query(SIM_GROUND_TRUTH, sim_pb2.GroundTruthRequest(), sim_pb2.GroundTruth)

    def scene(self, seed: int, level: str) -> tuple[sim_pb2.GroundTruth, int]:
        """Reset to a scene with exactly one fruit, in view, inside the requested class (re-drawn if not)."""
        lo, hi = LEVEL_BOUNDS[level]
        problems = []
        for attempt in range(self.scene_attempts):
            gt = self.reset(seed + 7919 * attempt, level)
            if len(gt.fruits) != 1:
                raise StackMismatch(
                    f"the simulator reset to {len(gt.fruits)} fruits; the experiment needs exactly one per trial "
                    "(start the sim with --set n_fruits=1)"
                )
            ratio = gt.fruits[0].occlusion_ratio
            if ratio >= 0 and lo < ratio <= hi:
                return gt, attempt + 1
            problems.append("not in view" if ratio < 0 else f"{100 * ratio:.0f} %")
            log.warning("seed %d: %s occlusion requested, scene has %s: re-drawn", seed, level, problems[-1])
        raise ExperimentError(f"no {level} scene for seed {seed} in {self.scene_attempts} draws: {problems}")

    # ---- waits -------------------------------------------------------------------------------------------
    def _wait_targets(self, after_stamp_ns: int, timeout_s: float) -> targets_pb2.PickingTargets | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not self._stop.is_set():
            with self._targets_lock:
                t = self._targets_hist[-1] if self._targets_hist else None
            if t is not None and t.header.stamp_ns > after_stamp_ns and len(t.targets) > 0:
                return t
            time.sleep(0.02)
        return None

    def _wait_first_targets(
        self, after_stamp_ns: int, timeout_s: float, missing_wait_s: float
    ) -> targets_pb2.PickingTargets | None:
        """With views to spare: a target, or the newest empty targets once ``missing_wait_s`` passed since the
        first targets message after ``after_stamp_ns`` (the localiser runs, it just finds nothing)."""
        deadline = time.monotonic() + timeout_s
        first_seen: float | None = None
        while time.monotonic() < deadline and not self._stop.is_set():
            t = self.latest_targets(after_stamp_ns)
            if t is not None:
                if len(t.targets) > 0:
                    return t
                first_seen = first_seen or time.monotonic()
                if time.monotonic() - first_seen >= missing_wait_s:
                    return t
            time.sleep(0.02)
        return None

    def _wait_result(
        self, command_id: int, timeout_s: float, on_step: Callable[[str], None] | None = None
    ) -> arm_pb2.ArmResult | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not self._stop.is_set():
            item = self._results.recv(timeout=0.2)
            if item is None or item.message.command_id != command_id:
                continue
            r = item.message
            if r.kind == arm_pb2.RESULT_STEP_DONE:
                log.debug("  step %-12s done", r.step)
                if on_step is not None:
                    on_step(r.step)
            if r.kind in FINAL:
                return r
        return self.final_result(command_id)

    def final_result(self, command_id: int) -> arm_pb2.ArmResult | None:
        """The arm's final result of ``command_id`` from its queryable: for a result published while this client
        was away (a router outage drops what it missed); None if the arm has none."""
        request = arm_pb2.ArmResultQuery(command_id=command_id)
        replies = self.session.get(
            queryable_key(self.robot, ARM_FINAL_RESULT),
            payload=request.SerializeToString(),
            encoding=encoding_for(arm_pb2.ArmResultQuery),
            timeout=min(self.query_timeout_s, 5.0),
        )
        for reply in replies:
            if reply.ok is not None:
                r = decode(reply.ok.payload.to_bytes(), arm_pb2.ArmResult)
                log.warning("command %d: final result missed on the stream, recovered by query", command_id)
                return r
        return None

    # ---- scoring -----------------------------------------------------------------------------------------
    def _chosen_target(self, aim: np.ndarray, after_stamp_ns: int):
        """The target (and its message) whose aim point is the arm's: the arm resolved it itself."""
        with self._targets_lock:
            hist = [m for m in self._targets_hist if m.header.stamp_ns > after_stamp_ns]
        best, best_d = None, math.inf
        for m in hist:
            for t in m.targets:
                d = float(np.linalg.norm(_aim_of(t) - aim))
                if d < best_d:
                    best, best_d = (m, t), d
        return best

    def _score_masks(self, rec: TrialRecord, seq: int | None, instance_id: int | None, fruit_id: int, after_ns: int):
        masks = self._masks.get(seq) if seq is not None else self._masks.newest_after(after_ns)
        if masks is None:
            return
        rec.model_id = masks.model_id
        rec.n_instances = len(masks.instances)
        truth = self._truth.get(masks.header.seq)
        if truth is None:
            return
        gt = next((i for i in truth.instances if i.instance_id == fruit_id), None)
        if gt is None:
            return
        h, w = masks.image_height, masks.image_width
        gt_mask = decode_mask(gt.amodal_mask, h, w)
        ious = {
            i.instance_id: float(iou_matrix([decode_mask(i.amodal_mask, h, w)], [gt_mask])[0, 0])
            for i in masks.instances
        }
        if instance_id is not None and instance_id in ious:
            rec.mask_iou = ious[instance_id]
            rec.detected = rec.mask_iou >= DETECTION_IOU
        else:
            rec.mask_iou = max(ious.values(), default=0.0)
            rec.detected = rec.mask_iou >= DETECTION_IOU

    # ---- one trial -----------------------------------------------------------------------------------------
    def run_trial(
        self, trial: int, seed: int, level: str, target_timeout_s: float, pick_timeout_s: float
    ) -> TrialRecord:
        t0 = time.monotonic()
        gt, attempts = self.scene(seed, level)
        fruit = gt.fruits[0]
        c = _vec(fruit.pose_base.position)
        r_fruit = (fruit.radii_m.x + fruit.radii_m.y + fruit.radii_m.z) / 3.0
        cam = _vec(gt.camera_pose_base.position)
        t_reset = time.monotonic()
        rec = TrialRecord(
            trial=trial,
            seed=seed,
            level=level,
            occlusion_ratio=fruit.occlusion_ratio,
            perception=self.perception,
            model_id="",
            outcome="",
            failure_class=None,
            arm_failure="",
            detail="",
            reset_s=t_reset - t0,
            scene_attempts=attempts,
        )
        look = None
        if self.look is None:
            targets = self._wait_targets(gt.header.stamp_ns, target_timeout_s)
        else:
            self.look.watch_frames()
            targets = self._wait_first_targets(gt.header.stamp_ns, target_timeout_s, self.look.cfg.missing_wait_s)
        t_target = time.monotonic()
        rec.first_target_s = t_target - t_reset
        if targets is not None and self.look is not None:
            reason = look_reason(targets.targets[0] if targets.targets else None, self.look.cfg)
            if reason is not None:
                look = self.look.run(targets, reason, trial)
                self._record_look(rec, look)
                if not look.planned:  # no views to take: the trial goes on as with one view
                    look = None
                    if not targets.targets:
                        targets = None
                elif look.target is None:
                    rec.outcome, rec.detail = "no_target", f"no target of the fruit in {rec.views_taken} views"
                    self._score_masks(rec, targets.header.seq, None, fruit.fruit_id, gt.header.stamp_ns)
                    if self.go_home(trial, self.look.cfg.move_timeout_s) is None:
                        log.warning("trial %d: no result of the HOME after the views", trial)
                    return self._finish(rec, t0)
            elif not targets.targets:
                targets = None
        if self.look is not None:
            self.look.stop_frames()
        if targets is None:
            rec.outcome, rec.detail = "no_target", f"no fresh target within {target_timeout_s:g} s"
            self._score_masks(rec, None, None, fruit.fruit_id, gt.header.stamp_ns)
            return self._finish(rec, t0)
        closing: dict = {}

        def on_step(step: str) -> None:
            if step == "approach":  # the fingers close next: where is the TCP relative to the fruit?
                try:
                    g = self.ground_truth()
                except ExperimentError as exc:
                    log.warning("ground truth at the grasp: %s", exc)
                    return
                closing["tcp"] = _vec(g.tcp_pose_base.position)
                closing["centre"] = _vec(g.fruits[0].pose_base.position)

        t_command = time.monotonic()
        if look is not None and self.look is not None:
            target, stamp_ns = self.look.freshest(look)
            command_id = self.harvest(target, look.targets, trial, stamp_ns)
        else:
            command_id = self.harvest(None, None, trial)
        result = self._wait_result(command_id, pick_timeout_s, on_step)
        t_result = time.monotonic()
        rec.motion_s = t_result - t_command
        after = self.ground_truth()
        done = {f.fruit_id: f for f in after.fruits}
        end = done.get(fruit.fruit_id)
        rec.picked = bool(end is not None and end.in_basket)
        if end is not None:
            rec.fixture_peak_force_n = end.fixture_peak_force_n
            rec.fixture_released = not end.attached
            rec.released_at_s = end.released_at_s if end.released_at_s >= 0 else None
        if "tcp" in closing:
            off = closing["tcp"] - closing["centre"]
            rec.aim_offset_mm = [round(1000 * float(v), 2) for v in off]
            rec.aim_lateral_mm = 1000 * float(np.linalg.norm(off - APPROACH_AXIS * off.dot(APPROACH_AXIS)))
        if result is None:
            rec.outcome, rec.detail = "timeout", f"no final arm result in {pick_timeout_s:g} s"
            self._score_masks(rec, targets.header.seq, None, fruit.fruit_id, gt.header.stamp_ns)
            return self._finish(rec, t0, t_result)
        rec.outcome = "picked" if rec.picked else "arm_failed"
        rec.arm_failure = arm_pb2.FailureReason.Name(result.failure) if result.failure else ""
        rec.detail = result.detail
        rec.step_s = {t.step: round(t.duration_s, 3) for t in result.timings if t.step != "plan"}
        rec.cycle_s = sum(rec.step_s.values())
        chosen = None
        if result.HasField("target_base_m"):
            aim = _vec(result.target_base_m)
            rec.aim_error_mm = 1000 * float(np.linalg.norm(aim - (c - r_fruit * APPROACH_AXIS)))
            chosen = self._chosen_target(aim, gt.header.stamp_ns)
        if look is not None and look.target is not None and look.targets is not None:
            chosen = (look.targets, look.target)  # the fused target, scored in its source view's frame
            if look.camera_m is not None:
                cam = look.camera_m
        if chosen is not None:
            msg, tg = chosen
            p = _vec(tg.point_base_m)
            rec.picking_point_error_mm = 1000 * _surface_error(cam, p, c, r_fruit)
            if tg.fruit_radius_m > 0 and tg.HasField("centre_base_m"):
                rec.centre_error_mm = 1000 * float(np.linalg.norm(_vec(tg.centre_base_m) - c))
            self._score_masks(rec, msg.header.seq, tg.instance_id, fruit.fruit_id, gt.header.stamp_ns)
        else:
            self._score_masks(rec, targets.header.seq, None, fruit.fruit_id, gt.header.stamp_ns)
        return self._finish(rec, t0, t_result)

    @staticmethod
    def _record_look(rec: TrialRecord, look: LookOutcome) -> None:
        rec.look_reason = look.reason
        rec.views = look.views
        rec.views_taken = sum(v.get("outcome") in ("seen", "no_target") for v in look.views)
        rec.target_view = look.source_view
        rec.fused_views = look.fused_views or None
        rec.fusion_spread_mm = look.spread_mm
        rec.look_s = look.look_s
        rec.target_refreshed = look.refreshed

    @staticmethod
    def _finish(rec: TrialRecord, t0: float, t_result: float | None = None) -> TrialRecord:
        now = time.monotonic()
        rec.wall_s = now - t0
        if t_result is not None:
            rec.settle_s = now - t_result
        rec.failure_class = classify(rec)
        return rec

    def run(
        self,
        levels: Iterable[str],
        trials_per_level: int,
        seed: int,
        target_timeout_s: float = 60.0,
        pick_timeout_s: float = 180.0,
        done: Iterable[TrialRecord] = (),
        on_record: Callable[[TrialRecord], None] | None = None,
        stop: threading.Event | None = None,
    ) -> list[TrialRecord]:
        """All trials; those in ``done`` (same trial index and seed) are kept, not run again. When ``stop`` is
        set (Ctrl-C, SIGTERM) the trial in progress is abandoned unrecorded and the trials so far are returned:
        the same command resumes there."""
        finished = {(r.trial, r.seed): r for r in done}
        records = []
        self._stop = stop or threading.Event()
        for level in levels:
            for i in range(trials_per_level):
                # a level's trials are numbered (and seeded) by its place among all four levels, so `--levels
                # high` runs the very scenes of the high-occlusion part of a full run (paired comparisons)
                k = LEVEL_ORDER.index(level) * trials_per_level + i
                s = trial_seed(seed, i, k)
                if (k, s) in finished:
                    records.append(finished[(k, s)])
                    continue
                if self._stop.is_set():
                    log.info("stopped before trial %d: rerun the same command to resume from there", k)
                    return records
                log.info("trial %d (%s occlusion, seed %d): started", k, level, s)
                try:
                    rec = self.run_trial(k, s, level, target_timeout_s, pick_timeout_s)
                except ExperimentError:
                    # a stack going away under a stop (a process that got the terminal's Ctrl-C too) fails the
                    # trial's queries: that is the interrupt, not an error of the stack
                    if self._stop.wait(STOP_GRACE_S):
                        log.info("stopped during trial %d: not recorded (rerun the same command to resume)", k)
                        return records
                    raise
                if self._stop.is_set():
                    log.info("stopped during trial %d: not recorded (rerun the same command to resume)", k)
                    return records
                log.info(
                    "trial %d (%s, occlusion %.0f%%): %s %s %s %s",
                    k,
                    level,
                    100 * (rec.occlusion_ratio or 0.0),
                    rec.outcome,
                    rec.failure_class or "",
                    rec.arm_failure,
                    rec.detail,
                )
                if on_record is not None:
                    on_record(rec)
                records.append(rec)
        return records


def _aim_of(t: targets_pb2.PickingTarget) -> np.ndarray:
    """The arm's aim point for a target (harvest_arm.targets: centre - r * axis when a centre is known)."""
    if t.fruit_radius_m > 0 and t.HasField("centre_base_m"):
        return _vec(t.centre_base_m) - t.fruit_radius_m * APPROACH_AXIS
    return _vec(t.point_base_m)


def _surface_error(cam: np.ndarray, p: np.ndarray, c: np.ndarray, r: float) -> float:
    """Distance from the picking point ``p`` to the true fruit's front surface on the camera ray through ``p``
    (the depth error at the picking pixel); where that ray misses the fruit, the distance to its surface."""
    d = p - cam
    n = float(np.linalg.norm(d))
    if n == 0:
        return float(abs(np.linalg.norm(p - c) - r))
    d /= n
    oc = cam - c
    b = float(d.dot(oc))
    disc = b * b - (float(oc.dot(oc)) - r * r)
    if disc < 0:
        return float(abs(np.linalg.norm(p - c) - r))
    hit = cam + (-b - math.sqrt(disc)) * d
    return float(np.linalg.norm(p - hit))
