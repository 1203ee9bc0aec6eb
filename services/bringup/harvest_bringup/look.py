"""A second look before the pick (next-best-view, docs/next-best-view.md): the Zenoh side of it.

When the first view's best target is missing, unsure or highly occluded (:class:`~.trial_config.NbvConfig`),
:class:`LookAgain` plans camera poses around the expected fruit (harvest_harvester.nbv: ``views``: candidates,
reachability by the arm's own IK, limits and workspace box), orders them by the exposure the first depth image
predicts (``exposure``), moves the arm there with ``ARM_COMMAND_MOVE_JOINTS`` (planned, limit-checked and monitored
by the arm like every motion), takes the localiser's targets from a frame captured after the arm arrived, and
fuses the fruit's estimates across the views (``fusion``). The result is the target the trial then sends
with ``ARM_COMMAND_HARVEST``, and one record per view. The decision and the views also go out as
``harvest.v1.ViewDecision`` on ``experiment/views`` (``decision``), when planned and when done, for recordings
and Foxglove; the robot side never reads them. The
decision itself is harvest_harvester.nbv.look's, the same as the harvester's looking state.
"""

from __future__ import annotations

import functools
import logging
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from harvest.v1 import arm_pb2, targets_pb2
from harvest_core.camera import PinholeCamera
from harvest_core.frames import RgbdFrameView, decode_depth
from harvest_core.keys import stream
from harvest_core.pubsub import TypedPublisher, TypedSubscriber
from harvest_core.robot import HOME_SEED_RAD, HOME_TCP_M, PAPER_RPY_RAD, T_HAND_CAMERA
from harvest_core.transforms import pose_matrix, rpy_matrix, transform_from
from harvest_harvester.nbv.decision import decision_message
from harvest_harvester.nbv.exposure import DepthView, predicted_exposure
from harvest_harvester.nbv.fusion import ViewEstimate, fuse
from harvest_harvester.nbv.look import (
    fused_pick_target,
    look_reason,
    match_target,
    plan_views,
    prior_centre,
    view_estimate,
)
from harvest_harvester.nbv.look import vec as _vec
from harvest_harvester.nbv.views import PandaReach, ViewCandidate

from .trial_config import NbvConfig

log = logging.getLogger(__name__)


class Session(Protocol):
    """What the look needs of the experiment's session (HarvestExperiment): the look never imports it."""

    robot: str
    session: Any

    def service_config(self, name: str) -> dict | None: ...
    def latest_targets(self, after_ns: int) -> targets_pb2.PickingTargets | None: ...
    def wait_targets_after(self, after_ns: int, timeout_s: float) -> targets_pb2.PickingTargets | None: ...
    def truth_masks(self, seq: int) -> Any: ...
    def go_home(self, trial: int, timeout_s: float) -> arm_pb2.ArmResult | None: ...
    def move_joints(self, q: np.ndarray, trial: int) -> int: ...
    def wait_result(self, command_id: int, timeout_s: float) -> arm_pb2.ArmResult | None: ...


def _r(x, nd: int = 4):
    return None if x is None else round(float(x), nd)


@dataclass
class LookOutcome:
    """What the look gave the trial: the target to pick (None: no view saw the fruit) and the record."""

    reason: str
    target: targets_pb2.PickingTarget | None = None
    targets: targets_pb2.PickingTargets | None = None  # the message the target came from (its frame)
    stamp_ns: int = 0  # the newest frame the fused target uses: its freshness on the robot clock
    source_view: int | None = None
    fused_views: list[int] = field(default_factory=list)
    spread_mm: float | None = None
    views: list[dict] = field(default_factory=list)
    camera_m: np.ndarray | None = None  # the source view's camera position (scoring the picking point)
    look_s: float = 0.0
    robot_stamp_ns: int = 0  # robot clock at the end of the last move
    refreshed: bool = False  # the target was re-observed from the first view (the fused one was stale)
    planned: bool = True  # False: no views could be planned (no depth image of the first view)


class LookAgain:
    """Plans, takes and fuses extra views for one trial at a time over the experiment's session."""

    def __init__(self, exp: Session, cfg: NbvConfig, views: int) -> None:
        self.exp, self.cfg, self.max_views = exp, cfg, views
        arm = exp.service_config("arm") or {}
        loc = exp.service_config("localiser") or {}
        if not arm:
            log.warning("the arm did not answer its config query: the views use the default workspace box")
        hand_eye = loc.get("localisation", {}).get("hand_eye", {})
        # the localiser's hand-eye: the camera it localises with is the camera the views move
        self.t_hand_camera = (
            transform_from(hand_eye["translation_m"], hand_eye["quaternion_xyzw"])
            if hand_eye.get("translation_m") and hand_eye.get("quaternion_xyzw")
            else T_HAND_CAMERA
        )
        rot = rpy_matrix(*arm.get("tcp_rpy_rad", PAPER_RPY_RAD))
        reach = PandaReach(
            arm.get("workspace_min_m", (0.05, -0.75, 0.15)),
            arm.get("workspace_max_m", (0.90, 0.60, 1.00)),
            position_margin_rad=float(arm.get("position_margin_rad", 0.01)),
        )
        kin = reach.kin
        if arm.get("home_q_rad"):
            reach.seed_q = np.asarray(arm["home_q_rad"], dtype=float)
        else:  # as the arm solves its home (primitive._solve_home)
            home = kin.ik(arm.get("home_tcp_m", HOME_TCP_M), rot, arm.get("home_seed_rad", HOME_SEED_RAD), restarts=0)  # type: ignore[attr-defined]
            reach.seed_q = home.q
        self.reach = reach
        self._frames: dict[int, object] = {}
        self._frames_key = stream("rgbd").key(exp.robot, loc.get("camera_id", "wrist") or "wrist")
        self._frames_sub: TypedSubscriber | None = None
        vs = stream("views")
        self._decisions = TypedPublisher(exp.session, vs.key(exp.robot), vs.message, vs.delivery)

    def watch_frames(self) -> None:
        """Keep the newest frames from now on (the first view's depth image), until :meth:`stop_frames`.

        Only around the decision: one more subscriber of the 1.5 MB frames costs the router and the machine
        CPU that the robot side needs during the motion (docs/experiment.md, the joint stream)."""
        if self._frames_sub is None:
            rg = stream("rgbd")
            self._frames_sub = TypedSubscriber(
                self.exp.session,
                self._frames_key,
                rg.message,
                rg.delivery,
                on_message=self._on_frame,
                decoder=RgbdFrameView.parse,
            )

    def stop_frames(self) -> None:
        if self._frames_sub is not None:
            self._frames_sub.close()
            self._frames_sub = None

    def close(self) -> None:
        self.stop_frames()
        self._decisions.close()

    def _on_frame(self, item) -> None:
        m = item.message.without_rgb()  # the look reads the depth only
        self._frames[m.header.seq] = m
        for old in sorted(self._frames)[:-30]:
            del self._frames[old]

    # ---- pieces --------------------------------------------------------------------------------------------
    def depth_view(self, msg: targets_pb2.PickingTargets) -> DepthView | None:
        frame = self._frames.get(msg.header.seq)
        if frame is None or not msg.HasField("camera_pose_base"):
            return None
        cam = PinholeCamera.from_msg(frame.intrinsics)  # type: ignore[attr-defined]
        return DepthView.from_mm(decode_depth(frame), cam, pose_matrix(msg.camera_pose_base))  # type: ignore[arg-type]

    def _first_with_depth(self, first, timeout_s: float = 3.0):
        """``first`` and its depth image; when its frame did not reach us (the frames subscriber is declared
        at the trial's start), a later targets message of the same still view whose frame did."""
        dv = self.depth_view(first) if first is not None else None
        deadline = time.monotonic() + timeout_s
        while dv is None and first is not None and time.monotonic() < deadline:
            newer = self.exp.latest_targets(first.header.stamp_ns)
            if newer is not None and (newer.targets or not first.targets):
                dv = self.depth_view(newer)
                if dv is not None:
                    return newer, dv
            time.sleep(0.05)
        return first, dv

    def _prior_centre(self, dv: DepthView) -> np.ndarray:
        return prior_centre(dv, self.cfg.prior_radius_m)

    def _match(self, msg, centre: np.ndarray, exact: bool) -> targets_pb2.PickingTarget | None:
        return match_target(msg, centre, exact, self.cfg.match_radius_m)

    def _truth_occlusion(self, msg: targets_pb2.PickingTargets | None) -> float | None:
        """The simulator's occlusion ratio of the fruit in the view's frame (its ground-truth masks, when it
        publishes them): evaluation only, never used to decide."""
        truth = self.exp.truth_masks(msg.header.seq) if msg is not None else None
        if truth is None or len(truth.instances) != 1:
            return None
        return _r(truth.instances[0].occlusion_ratio)

    # ---- the look --------------------------------------------------------------------------------------------
    def run(self, first: targets_pb2.PickingTargets | None, reason: str, seq: int) -> LookOutcome:
        t0 = time.monotonic()
        out = LookOutcome(reason)
        self._robot_stamp_ns = 0
        self._at_home = True  # the first view is the home view
        cfg = self.cfg
        first, dv = self._first_with_depth(first)
        best = first.targets[0] if first is not None and first.targets else None
        self.stop_frames()
        self._frames.clear()
        est0 = view_estimate(0, best) if best is not None else None
        rec0: dict = {
            "view": 0,
            "outcome": "seen" if best is not None else "no_target",
            "yaw_deg": 0.0,
            "pitch_deg": 0.0,
        }
        if first is not None and first.HasField("camera_pose_base"):
            rec0["camera_base_m"] = [_r(v) for v in _vec(first.camera_pose_base.position)]
        out.views.append(rec0)
        if dv is None:
            rec0["detail"] = "no depth image or camera pose of the first view: no views planned"
            out.look_s = time.monotonic() - t0
            out.planned = False
            return out  # nothing gained: the trial picks as with one view
        if est0 is not None and not self.reach.inside(est0.centre_m):
            # a "fruit" the arm could never pick (behind the tree: a false detection) is no place to look at
            rec0["detail"] = "first target outside the workspace box: views around the prior instead"
            est0 = None
        # an unsure first target is a weak expectation: each view's best target is taken, not only one near it
        exact = est0 is not None and reason == "occluded"
        centre = est0.centre_m if est0 else self._prior_centre(dv)
        radius = est0.radius_m if est0 else cfg.prior_radius_m
        cam0 = dv.t_base_camera[:3, 3]
        rec0.update(self._view_fields(best, est0, predicted_exposure(dv, centre, radius, cam0)))
        rec0["true_occlusion"] = self._truth_occlusion(first)
        rec0["expected_centre_base_m"] = [_r(v) for v in centre]
        found = [(est0, best, first)] if est0 is not None else []
        rec0["fused"] = est0 is not None
        t_plan = time.perf_counter()
        cands, chosen = plan_views(dv, centre, radius, self.max_views - 1, cfg, self.reach, self.t_hand_camera)
        log.info(
            "looking again (%s): %d of %d candidate views chosen in %.0f ms, predicted exposure %s (first %.2f)",
            reason,
            len(chosen),
            len(cands),
            1000 * (time.perf_counter() - t_plan),
            [round(c.exposure or 0.0, 2) for c in chosen],
            rec0.get("predicted_exposure") or 0.0,
        )
        rec0["candidates"] = len(cands)
        rec0["unreachable"] = sum(bool(c.refused) for c in cands)
        poses: list = [dv.t_base_camera]
        decision = functools.partial(
            decision_message,
            robot=self.exp.robot,
            trial=seq,
            stamp_ns=first.header.stamp_ns if first is not None else 0,
            reason=reason,
            expected_centre_m=centre,
            expected_radius_m=radius,
            prior=est0 is None,
            candidates=cands,
            chosen=chosen,
        )
        self._publish(decision(views=[(rec0, dv.t_base_camera)]))
        for k, cand in enumerate(chosen, start=1):
            rec, est, tg, msg = self._take(k, cand, centre, exact, seq)
            out.views.append(rec)
            poses.append(cand.t_base_camera)
            if est is not None:
                found.append((est, tg, msg))
                if cfg.stop_when_clear and look_reason(tg, cfg) is None:
                    break
        out = self._finish(out, found)
        out.robot_stamp_ns = self._robot_stamp_ns
        if out.target is not None and self._stale(out):
            self._refresh(out, seq)
        out.look_s = time.monotonic() - t0
        fused = out.target is not None and out.target.HasField("centre_base_m")
        self._publish(
            decision(
                views=list(zip(out.views, poses, strict=True)),
                done=True,
                fused_centre_m=_vec(out.target.centre_base_m) if fused and out.target is not None else None,
                fused_radius_m=out.target.fruit_radius_m if out.target is not None else 0.0,
                source_view=out.source_view,
                fused_views=out.fused_views,
                spread_mm=out.spread_mm,
                refreshed=out.refreshed,
                look_s=out.look_s,
            )
        )
        return out

    def _publish(self, msg) -> None:
        try:
            self._decisions.put(msg)
        except Exception:  # the record for viewers must never cost the trial
            log.exception("publishing the view decision of trial %d failed", msg.trial)

    def freshest(self, out: LookOutcome) -> tuple[targets_pb2.PickingTarget, int]:
        """The target to send and its stamp: the fused one, re-stamped by the newest frame from where the arm
        stands now that shows the same fruit (perception lags: the view's first frame may be seconds old by
        the time the command leaves); else the fused one as it is."""
        assert out.target is not None
        fused = out.target
        newest = self.exp.latest_targets(max(out.stamp_ns, out.robot_stamp_ns))
        tg = self._match(newest, _vec(fused.centre_base_m), exact=True)
        if tg is None or newest is None:
            return fused, out.stamp_ns
        t = targets_pb2.PickingTarget()
        t.CopyFrom(tg)
        t.centre_base_m.CopyFrom(fused.centre_base_m)
        t.fruit_radius_m = fused.fruit_radius_m
        return t, int(newest.header.stamp_ns)

    def _stale(self, out: LookOutcome) -> bool:
        """Would the arm refuse the fused target as older than its TTL? (Only older views agreed on it.)"""
        assert out.targets is not None
        margin_ns = int(1e9)  # the HARVEST command's way to the arm and its start
        return out.stamp_ns + int(out.targets.ttl_ns) < out.robot_stamp_ns + margin_ns

    def _refresh(self, out: LookOutcome, seq: int) -> None:
        """Back to the first view and its fresh targets: the one that matches the fused centre is sent, with the
        fused centre and radius. The arm never gets a target older than its TTL; with none, no target."""
        assert out.target is not None
        centre = _vec(out.target.centre_base_m)
        home = self.exp.go_home(seq, self.cfg.move_timeout_s)
        msg = None
        if home is not None and home.kind == arm_pb2.RESULT_SUCCEEDED:
            msg = self.exp.wait_targets_after(home.header.stamp_ns, self.cfg.view_timeout_s)
        tg = self._match(msg, centre, exact=True)
        log.info("the fused target went stale (views %s): %s", out.fused_views, "re-observed" if tg else "lost")
        if tg is None or msg is None:
            out.target = out.targets = None
            return
        fused = out.target
        out.target = targets_pb2.PickingTarget()
        out.target.CopyFrom(tg)
        out.target.centre_base_m.CopyFrom(fused.centre_base_m)
        out.target.fruit_radius_m = fused.fruit_radius_m
        out.targets, out.stamp_ns, out.refreshed = msg, msg.header.stamp_ns, True
        if msg.HasField("camera_pose_base"):
            out.camera_m = _vec(msg.camera_pose_base.position)

    def _view_fields(self, tg, est: ViewEstimate | None, exposure: float | None) -> dict:
        d: dict = {"predicted_exposure": _r(exposure, 3)}
        if tg is not None:
            d.update(
                score=_r(tg.score, 3),
                quality=_r(tg.quality, 3),
                occlusion_estimate=_r(tg.occlusion_estimate, 3) if tg.occlusion_estimate >= 0 else None,
                instance_id=int(tg.instance_id),
            )
        if est is not None:
            d.update(centre_base_m=[_r(v) for v in est.centre_m], radius_m=_r(est.radius_m))
        return d

    def _take(self, k: int, cand: ViewCandidate, centre: np.ndarray, exact: bool, seq: int):
        q = cand.q
        assert q is not None, "a chosen view is a reachable one (it has joints)"
        rec: dict = {
            "view": k,
            "yaw_deg": cand.yaw_deg,
            "pitch_deg": cand.pitch_deg,
            "camera_base_m": [_r(v) for v in cand.camera_position_m],
            "predicted_exposure": _r(cand.exposure, 3),
        }
        t_move = time.monotonic()
        cid = self.exp.move_joints(q, seq)
        result = self.exp.wait_result(cid, self.cfg.move_timeout_s)
        if result is not None and result.failure == arm_pb2.FAILURE_OUT_OF_WORKSPACE and not self._at_home:
            # the view was planned from home (its IK is seeded there); the joint path from the previous view can
            # leave the workspace box where the one from home does not: the arm refused it, so go there via home
            log.info("view %d: refused from the previous view (%s); again from home", k, result.detail)
            home = self.exp.go_home(seq, self.cfg.move_timeout_s)
            if home is not None and home.kind == arm_pb2.RESULT_SUCCEEDED:
                self._at_home = True
                rec["via_home"] = True
                cid = self.exp.move_joints(q, seq)
                result = self.exp.wait_result(cid, self.cfg.move_timeout_s)
        rec["move_s"] = _r(time.monotonic() - t_move, 3)
        if result is not None:
            self._robot_stamp_ns = max(self._robot_stamp_ns, int(result.header.stamp_ns))
        if result is None or result.kind != arm_pb2.RESULT_SUCCEEDED:
            why = "no result" if result is None else f"{arm_pb2.FailureReason.Name(result.failure)} {result.detail}"
            rec["outcome"], rec["detail"] = "move_failed", why
            log.warning("view %d: the arm did not get there: %s", k, why)
            return rec, None, None, None
        self._at_home = False
        # a frame captured after the arm stood still there (the result's stamp is the robot clock)
        msg = self.exp.wait_targets_after(result.header.stamp_ns, self.cfg.view_timeout_s)
        rec["true_occlusion"] = self._truth_occlusion(msg)
        tg = self._match(msg, centre, exact)
        est = view_estimate(k, tg) if tg is not None else None
        rec["outcome"] = "seen" if est is not None else "no_target"
        if msg is not None:
            rec["n_targets"] = len(msg.targets)
        rec.update(self._view_fields(tg, est, cand.exposure))
        return rec, est, tg, msg

    def _finish(self, out: LookOutcome, found: list) -> LookOutcome:
        if not found:
            return out
        fused = fuse([f[0] for f in found], self.cfg.agree_m)
        by_view = {f[0].view: f for f in found}
        _, tg, msg = by_view[fused.source_view]
        out.target, out.targets = fused_pick_target(tg, fused), msg
        out.stamp_ns = max(by_view[v][2].header.stamp_ns for v in fused.views_used)
        out.source_view = fused.source_view
        out.fused_views = list(fused.views_used)
        out.spread_mm = round(1000 * fused.spread_m, 2)
        if msg.HasField("camera_pose_base"):
            out.camera_m = _vec(msg.camera_pose_base.position)
        return out
