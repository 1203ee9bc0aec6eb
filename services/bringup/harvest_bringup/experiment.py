"""The harvesting experiment of the paper (Section IV, Table III) against the simulator, over Zenoh only.

Before the first trial :meth:`HarvestExperiment.check_stack` checks the stack it is given: a simulator must
answer (resets and ground truth need it), it must present one fruit per trial (``n_fruits = 1``), the running
perception must be in the requested mode (``model`` or ``oracle``), the oracle needs the simulator's
ground-truth masks, and the harvester (``harvest run harvester``) must answer. A mismatch is refused with the fix,
instead of trials that fail for the wrong reason.

Each trial resets the simulated tree with one target fruit at a requested occlusion level (a scene whose fruit
is out of view or outside the class is re-drawn with another seed, at most ``scene_attempts`` times), starts the
harvester in mode one with up to ``views`` views of the fruit (docs/harvester.md: it waits for fresh targets, looks
again when the fruit is occluded, unsure or missing, picks it with ``ARM_COMMAND_HARVEST``), waits until the
harvester reports the run's end and asks the simulator whether the fruit ended in the basket. H = N_picked /
N_total per occlusion level (paper eq. 11). The trial is scored from what the harvester sent (:mod:`.driver`):
the HARVEST command's target and the frame it came from (mask IoU against the simulator's masks of that frame,
picking-point and centre errors), the arm's result of it (step timings, failure) and the harvester's
``ViewDecision`` of the look (the views). Every trial becomes a :class:`~harvest_bringup.records.TrialRecord`
(the TCP's offset from the fruit when the fingers closed, the fixture force, one failure class), appended to
``trials.jsonl`` as it ends so an interrupted run resumes.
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

from harvest.v1 import arm_pb2, harvester_pb2, sim_pb2, targets_pb2, views_pb2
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

from .driver import HarvesterClient, HarvesterUnavailable
from .records import DETECTION_IOU, LEVEL_ORDER, TrialRecord, classify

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
        self.views = 1  # views per fruit the harvester may take (1: the paper's single view)
        self.harvester: HarvesterClient | None = None  # opened by check_stack / the first trial

    def _client(self) -> HarvesterClient:
        if self.harvester is None:
            self.harvester = HarvesterClient(self.session, self.robot)
        return self.harvester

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

    def wait_result(self, command_id: int, timeout_s: float, on_step=None) -> arm_pb2.ArmResult | None:
        return self._wait_result(command_id, timeout_s, on_step)

    def close(self) -> None:
        for s in (self._command, self._clock, self._results, self._targets, self._masks_sub, self._truth_sub):
            s.close()
        if self.harvester is not None:
            self.harvester.close()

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
        status = self._client().control(
            harvester_pb2.HarvesterControlRequest(action=harvester_pb2.HARVESTER_ACTION_STATUS), timeout_s=5.0
        )
        if status is None:
            raise StackMismatch(
                "no harvester answered its control queryable: the trials are picked by the harvester, start it "
                "with `harvest run harvester` (the demo and sim-stack manifests do)"
            )
        if status.state not in (harvester_pb2.HARVESTER_STATE_IDLE, harvester_pb2.HARVESTER_STATE_DONE):
            raise StackMismatch(
                f"the harvester is {harvester_pb2.HarvesterState.Name(status.state)} (run {status.run_id}): "
                "stop it first (`harvest harvester stop`)"
            )
        harvester = self.service_config("harvester") or {}
        return {"sim": sim, "perception": per, "harvester": harvester}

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
        client = self._client()
        client.begin()
        try:  # one fruit, from the home view and up to `views` views of it
            reply = client.start(harvester_pb2.HARVEST_MODE_ONE, self.views, 1, ("home",), stop=self._stop)
        except HarvesterUnavailable as exc:
            raise ExperimentError(str(exc)) from exc
        closing: dict = {}
        budget_s = target_timeout_s + pick_timeout_s + 60.0 * self.views  # the views' moves and perception
        end = None
        deadline = time.monotonic() + budget_s
        while time.monotonic() < deadline and not self._stop.is_set():
            if rec.first_target_s is None:
                t = self.latest_targets(gt.header.stamp_ns)
                if t is not None and t.targets:
                    rec.first_target_s = time.monotonic() - t_reset
            self._on_steps(client, closing)
            end = client.ended(reply.run_id)
            if end is not None:
                break
            time.sleep(0.02)
        if end is None:  # over budget, or the run is being stopped (Ctrl-C): the harvester's run ends too
            if not self._stop.is_set():
                log.warning(
                    "trial %d: the harvester's run %d did not end in %.0f s: stopped", trial, reply.run_id, budget_s
                )
            try:
                client.stop_run()
            except Exception as exc:  # the stack may be going away with the stop
                log.warning("stopping the harvester's run %d: %s", reply.run_id, exc)
            if self._stop.is_set():
                raise ExperimentError(f"trial {trial} stopped")
        t_end = time.monotonic()
        self._record_look(rec, client.decisions)
        harvests = list(client.harvests)
        if not harvests:
            rec.outcome = "timeout" if end is None else "no_target"
            rec.detail = (
                f"the harvester's run did not end in {budget_s:g} s"
                if end is None
                else f"no HARVEST sent in {rec.views_taken} view{'s' if rec.views_taken != 1 else ''} ({end.reason})"
            )
            self._score_masks(rec, None, None, fruit.fruit_id, gt.header.stamp_ns)
            return self._finish(rec, t0)
        t_command, cmd = harvests[-1]
        got = client.finals.get(cmd.command_id)
        t_result = got[0] if got is not None else t_end
        result = got[1] if got is not None else self.final_result(cmd.command_id)
        self._on_steps(client, closing)
        rec.motion_s = t_result - t_command
        after = self.ground_truth()
        done = {f.fruit_id: f for f in after.fruits}
        end_f = done.get(fruit.fruit_id)
        rec.picked = bool(end_f is not None and end_f.in_basket)
        if end_f is not None:
            rec.fixture_peak_force_n = end_f.fixture_peak_force_n
            rec.fixture_released = not end_f.attached
            rec.released_at_s = end_f.released_at_s if end_f.released_at_s >= 0 else None
        if "tcp" in closing:
            off = closing["tcp"] - closing["centre"]
            rec.aim_offset_mm = [round(1000 * float(v), 2) for v in off]
            rec.aim_lateral_mm = 1000 * float(np.linalg.norm(off - APPROACH_AXIS * off.dot(APPROACH_AXIS)))
        # the target the harvester sent, scored in the frame it came from
        msg = self._targets_at(cmd.target_stamp_ns)
        tg = cmd.target
        cam = _vec(msg.camera_pose_base.position) if msg is not None and msg.HasField("camera_pose_base") else None
        if cam is None:
            cam = _vec(gt.camera_pose_base.position)
        rec.picking_point_error_mm = 1000 * _surface_error(cam, _vec(tg.point_base_m), c, r_fruit)
        if tg.fruit_radius_m > 0 and tg.HasField("centre_base_m"):
            rec.centre_error_mm = 1000 * float(np.linalg.norm(_vec(tg.centre_base_m) - c))
        self._score_masks(
            rec, msg.header.seq if msg is not None else None, tg.instance_id, fruit.fruit_id, gt.header.stamp_ns
        )
        if result is None:
            rec.outcome, rec.detail = "timeout", f"no final arm result in {budget_s:g} s"
            return self._finish(rec, t0, t_result)
        rec.outcome = "picked" if rec.picked else "arm_failed"
        rec.arm_failure = arm_pb2.FailureReason.Name(result.failure) if result.failure else ""
        rec.detail = result.detail
        rec.step_s = {t.step: round(t.duration_s, 3) for t in result.timings if t.step != "plan"}
        rec.cycle_s = sum(rec.step_s.values())
        if result.HasField("target_base_m"):
            aim = _vec(result.target_base_m)
            rec.aim_error_mm = 1000 * float(np.linalg.norm(aim - (c - r_fruit * APPROACH_AXIS)))
        return self._finish(rec, t0, t_result)

    def _on_steps(self, client: HarvesterClient, closing: dict) -> None:
        """The pick's steps so far: when the approach is done the fingers close next: where is the TCP relative to
        the fruit? (the simulator's ground truth, queried from this thread, never from a subscriber's)."""
        while True:
            try:
                _cid, step = client.steps.get_nowait()
            except Exception:
                return
            if step != "approach" or "tcp" in closing:
                continue
            try:
                g = self.ground_truth()
            except ExperimentError as exc:
                log.warning("ground truth at the grasp: %s", exc)
                continue
            closing["tcp"] = _vec(g.tcp_pose_base.position)
            closing["centre"] = _vec(g.fruits[0].pose_base.position)

    def _targets_at(self, stamp_ns: int) -> targets_pb2.PickingTargets | None:
        """The localiser's targets message of the frame stamped ``stamp_ns`` (the HARVEST command's target)."""
        with self._targets_lock:
            return next((m for m in reversed(self._targets_hist) if m.header.stamp_ns == stamp_ns), None)

    def _truth_occlusion(self, camera_m: list[float] | None) -> float | None:
        """The simulator's occlusion ratio of the fruit in a view's frame: the newest localised frame taken from
        the view's camera position (within 5 mm), its ground-truth masks. Evaluation only, never used to decide."""
        if camera_m is None:
            return None
        cam = np.asarray(camera_m, dtype=float)
        with self._targets_lock:
            hist = list(self._targets_hist)
        for m in reversed(hist):
            if m.HasField("camera_pose_base") and np.linalg.norm(_vec(m.camera_pose_base.position) - cam) < 5e-3:
                truth = self._truth.get(m.header.seq)
                if truth is not None and len(truth.instances) == 1:
                    return round(float(truth.instances[0].occlusion_ratio), 4)
        return None

    def _record_look(self, rec: TrialRecord, decisions: list[views_pb2.ViewDecision]) -> None:
        """The trial's views from the harvester's ViewDecision (the last one done): one record per view."""
        done = [d for d in decisions if d.phase == views_pb2.VIEW_PHASE_DONE]
        if not done:
            return
        d = done[-1]
        chosen = [cand for cand in d.candidates if cand.chosen]
        views = []
        for v in d.views:
            r: dict = {"view": int(v.view), "outcome": v.outcome}
            if v.view == 0:
                r.update(yaw_deg=0.0, pitch_deg=0.0)
            elif v.view - 1 < len(chosen):
                r.update(yaw_deg=round(chosen[v.view - 1].yaw_deg, 2), pitch_deg=round(chosen[v.view - 1].pitch_deg, 2))
            if v.HasField("camera_pose_base"):
                r["camera_base_m"] = [round(x, 4) for x in _vec(v.camera_pose_base.position)]
            if v.predicted_exposure >= 0:
                r["predicted_exposure"] = round(float(v.predicted_exposure), 3)
            if v.move_s > 0:
                r["move_s"] = round(v.move_s, 3)
            if v.outcome == "seen":
                r["score"] = round(float(v.score), 3)
                r["occlusion_estimate"] = round(float(v.occlusion_estimate), 3) if v.occlusion_estimate >= 0 else None
                if v.radius_m > 0:
                    r["centre_base_m"] = [round(x, 4) for x in _vec(v.centre_base_m)]
                    r["radius_m"] = round(v.radius_m, 4)
            r["true_occlusion"] = (
                round(float(v.true_occlusion), 4)
                if v.true_occlusion >= 0
                else self._truth_occlusion(r.get("camera_base_m"))
            )
            if v.detail:
                r["detail"] = v.detail
            views.append(r)
        rec.look_reason = d.reason
        rec.views = views
        rec.views_taken = sum(v.get("outcome") in ("seen", "no_target") for v in views)
        rec.target_view = d.source_view if d.source_view >= 0 else None
        rec.fused_views = list(d.fused_views) or None
        rec.fusion_spread_mm = round(d.fusion_spread_mm, 2) if d.fused else None
        rec.look_s = d.look_s
        rec.target_refreshed = d.target_refreshed
        if d.views:
            r0 = views[0]
            r0["expected_centre_base_m"] = [round(x, 4) for x in _vec(d.expected_centre_base_m)]
            r0["candidates"] = len(d.candidates)
            r0["unreachable"] = sum(bool(cand.refused) for cand in d.candidates)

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
