"""``harvest run sim``: the harvesting scene on Zenoh.

Publishes ``JointState`` (>= 100 Hz of sim time) and ``RgbdFrame`` (configurable rate), executes
``JointTrajectory`` and ``GripperCommand``, answers ``sim/ground_truth`` and ``sim/reset``. All stamps are
sim time (plus an offset that keeps them monotonic across resets). Real-time pacing by default;
``time_scale`` runs faster (or slower) than real time, 0 as fast as possible. The scene is single-threaded:
queries from Zenoh threads are handed to the sim loop and answered between physics steps.

Frames render off the physics thread (:mod:`harvest_sim.frame_worker`): at a frame's capture time the loop
copies the state and hands it to the render thread, so ``arm/joint_state`` keeps its rate while a frame
renders. Paced, a capture that finds the renderer busy is retried on the next step (the frame is late, the
joint stream is not); unpaced (``time_scale`` 0) the loop waits for the renderer, so the number of frames per
sim second stays as configured. With ``gt_masks`` every frame's ground-truth amodal and visible masks go out
on ``harvest/<robot>/sim/masks`` (InstanceMasks, ``instance_id`` = fruit id, score 1.0) with the frame's stamp
and seq. With ``truth_stream`` (default) each captured frame's ground truth without masks (fruit poses and
radii, camera and TCP poses) goes out on ``harvest/<robot>/sim/truth`` with the frame's stamp and seq.
"""

from __future__ import annotations

import gc
import logging
import queue
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass, field

import numpy as np

from harvest_core.config import ServiceConfig
from harvest_core.errors import ConfigError, QueryRefused
from harvest_core.occlusion import LEVEL_NAMES
from harvest_core.robot import A_MAX, J_MAX, Q_MAX, Q_MIN, V_MAX
from harvest_core.service import ServiceNode, ServiceSpec

log = logging.getLogger(__name__)


@dataclass
class SimConfig(ServiceConfig):
    seed: int = 0
    camera_id: str = "wrist"
    frame_rate_hz: float = 10.0
    joint_state_rate_hz: float = 100.0
    time_scale: float = 1.0  # 1 real time, 2 twice as fast, 0 as fast as possible
    rgb_codec: str = "rgb8"  # rgb8 | jpeg | png
    n_fruits: int = 6
    fruit_box: str = "home_view"  # where fruit hang: home_view (all in the home view) | wide (the scan is needed)
    occlusion_levels: list[str] = field(default_factory=list)  # per fruit: zero | low | medium | high
    shadows: bool = False
    depth_noise: bool = True
    query_timeout_s: float = 10.0
    # Publish the ground-truth amodal + visible masks of every frame on harvest/<robot>/sim/masks (what the
    # oracle perception republishes, and what `harvest experiment` scores masks against).
    gt_masks: bool = False
    # Publish the ground truth without masks (fruit poses and radii, camera and TCP poses) with every frame on
    # harvest/<robot>/sim/truth: what recordings and `harvest foxglove` draw beside the estimated fruits.
    truth_stream: bool = True
    # The render thread runs this many nice steps below the physics thread. 0 (same priority) by default: when
    # a deprioritised render thread is descheduled while it holds the GIL the physics thread waits for it
    # (priority inversion); measured: largest joint-state gap 35 ms at 0 vs 46 ms at 10, same load.
    render_nice: int = 0
    # Render in a child process (the default): the physics thread then shares its GIL with no render code
    # (harvest_sim.frame_worker). False renders in a thread of this process.
    render_subprocess: bool = True
    # Robot-side watchdog: the service that commands this robot, and how long it may go without a heartbeat
    # (or lose its liveliness token) before the robot is held where it is. Armed by the first beat, so the
    # simulator alone (datasets, tests that send trajectories themselves) is not affected.
    commander_service: str = "arm"
    commander_watchdog_s: float = 0.5
    # Commands (trajectories, gripper) stamped more than max_command_delay_s (sim time) before now are refused:
    # played, a late trajectory would jump the robot along its curve. The arm stamps them with its newest
    # state, at most its deadman (0.25 s) old, plus delivery; twice that leaves room for a loaded machine.
    # Stamped more than clock_tolerance_s ahead of the sim's clock: refused as forged or mis-synchronised.
    max_command_delay_s: float = 0.5
    clock_tolerance_s: float = 0.2

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.1 <= self.frame_rate_hz <= 120:
            raise ConfigError("frame_rate_hz", f"must be in [0.1, 120], got {self.frame_rate_hz}")
        if not 100 <= self.joint_state_rate_hz <= 1000:
            raise ConfigError("joint_state_rate_hz", f"must be in [100, 1000], got {self.joint_state_rate_hz}")
        if self.time_scale < 0:
            raise ConfigError("time_scale", f"must be >= 0, got {self.time_scale}")
        if self.rgb_codec not in ("rgb8", "jpeg", "png"):
            raise ConfigError("rgb_codec", f"must be rgb8, jpeg or png, got {self.rgb_codec!r}")
        if not 1 <= self.n_fruits <= 50:
            raise ConfigError("n_fruits", f"must be in [1, 50], got {self.n_fruits}")
        if self.fruit_box not in ("home_view", "wide"):
            raise ConfigError("fruit_box", f"must be home_view or wide, got {self.fruit_box!r}")
        bad = [lv for lv in self.occlusion_levels if lv.lower() not in LEVEL_NAMES]
        if bad:
            raise ConfigError("occlusion_levels", f"unknown levels {bad}; use {', '.join(LEVEL_NAMES)}")
        if self.query_timeout_s <= 0:
            raise ConfigError("query_timeout_s", "must be > 0")
        if not 0.02 <= self.commander_watchdog_s <= 10.0:
            raise ConfigError("commander_watchdog_s", f"must be in [0.02, 10] s, got {self.commander_watchdog_s}")
        for name in ("max_command_delay_s", "clock_tolerance_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(name, f"must be > 0, got {getattr(self, name)}")
        if not self.commander_service:
            raise ConfigError("commander_service", "must name a service")


class Pacer:
    """Holds sim time to wall time / time_scale (wall clock used for pacing only, never in physics)."""

    def __init__(self, time_scale: float) -> None:
        self.time_scale = time_scale
        self.last_delay_s = 0.0  # what the last wait asked for (a pause report tells oversleeping from pacing)
        self.restart(0.0)

    def restart(self, sim_time_s: float) -> None:
        self._wall0 = time.monotonic()
        self._sim0 = sim_time_s

    def wait(self, sim_time_s: float, stop: threading.Event) -> None:
        if self.time_scale <= 0:
            return
        due = self._wall0 + (sim_time_s - self._sim0) / self.time_scale
        delay = due - time.monotonic()
        self.last_delay_s = max(0.0, delay)
        if delay > 0:
            stop.wait(delay)
        elif delay < -0.5:  # far behind (rendering is slower than real time): do not try to catch up
            self.restart(sim_time_s)

    def real_time_factor(self, sim_time_s: float) -> float:
        wall = time.monotonic() - self._wall0
        return (sim_time_s - self._sim0) / wall if wall > 0 else 0.0


class SimRuntime:
    """The scene plus stream bookkeeping; every method runs on the sim thread."""

    def __init__(self, cfg: SimConfig) -> None:
        self.cfg = cfg
        self.scene = None
        self.time_offset_ns = 0
        self.frame_seq = 0
        self.js_seq = 0
        self.reset(cfg.seed, [lv for lv in cfg.occlusion_levels])

    def reset(self, seed: int, levels: list) -> dict[int, float]:
        from harvest_sim.depth import DepthNoiseConfig
        from harvest_sim.occlusion import OcclusionLevel
        from harvest_sim.scene import FRUIT_BOXES, HarvestScene
        from harvest_sim.tree import TreeConfig

        if self.scene is not None:
            self.time_offset_ns += self.scene.time_ns + int(self.scene.timestep_s * 1e9)
            self.scene.close()
        n = max(self.cfg.n_fruits, len(levels))
        self.scene = HarvestScene.from_seed(
            seed,
            tree=TreeConfig(n_fruits=n, fruit_box=FRUIT_BOXES[self.cfg.fruit_box]),
            shadows=self.cfg.shadows,
            depth_noise=DepthNoiseConfig(enabled=self.cfg.depth_noise),
        )
        requested = {i: OcclusionLevel.parse(lv) for i, lv in enumerate(levels) if lv not in (0, None, "")}
        ratios = self.scene.apply_occlusion(requested) if requested else {}
        log.info(
            "scene reset: seed %d, %d fruits, occlusion %s",
            seed,
            self.scene.n_fruits,
            {i: round(r, 3) for i, r in ratios.items()},
        )
        return ratios

    def stamp_ns(self) -> int:
        return self.time_offset_ns + self.scene.time_ns


def run(node: ServiceNode, cfg: SimConfig) -> None:
    from harvest.v1 import health_pb2, sim_pb2
    from harvest_core.frames import rgbd_payload
    from harvest_core.keys import SIM_GROUND_TRUTH, SIM_RESET, sim_key
    from harvest_sim.frame_worker import Capture, FrameWorker, RenderedFrame
    from harvest_sim.loop_timing import LoopTiming
    from harvest_sim.messages import (
        CommandError,
        ground_truth_msg,
        joint_state_msg,
        trajectory_from_msg,
        truth_masks_msg,
    )
    from harvest_sim.trajectory import command_problem

    rt = SimRuntime(cfg)
    js_pub = node.publisher("joint_state")
    rgbd_pub = node.publisher("rgbd", camera=cfg.camera_id)
    truth_pub = node.publisher("sim_masks") if cfg.gt_masks else None
    gt_pub = node.publisher("sim_truth") if cfg.truth_stream else None

    def publish_frame(fr: RenderedFrame) -> None:
        cap = fr.capture
        rgbd_pub.put_bytes(  # the RgbdFrame's bytes, pixels copied once (no protobuf copies)
            rgbd_payload(
                fr.rgb,
                fr.depth_mm,
                cap.intrinsics.to_msg(),
                cap.stamp_ns,
                cap.seq,
                cfg.robot_id,
                cfg.camera_id,
                rgb_codec=cfg.rgb_codec,
            )
        )
        if truth_pub is not None and fr.views is not None:
            truth_pub.put(truth_masks_msg(fr.views, cap, cfg.robot_id, cfg.camera_id))

    worker = FrameWorker(publish_frame, nice=cfg.render_nice, subprocess=cfg.render_subprocess)
    scene_id = 0

    def capture(with_data: bool) -> Capture:
        sc = rt.scene
        cap = Capture(
            scene_id=scene_id,
            model=sc.model,
            data=None,
            camera_name=sc.camera_name,
            camera_id=sc.camera_id,
            intrinsics=sc.intrinsics,
            shadows=sc.cfg.shadows,
            fruit_handles=sc.fruit_handles,
            noise_cfg=sc.cfg.depth_noise,
            noise_seed=(),
            stamp_ns=rt.stamp_ns(),
            seq=rt.frame_seq,
            with_truth=truth_pub is not None,
        )
        if with_data:
            cap.data, cap.noise_seed = sc.snapshot(), sc.next_noise_seed()
        return cap

    worker.prepare(capture(False))
    traj_sub = node.subscriber("joint_trajectory")
    grip_sub = node.subscriber("gripper_command")
    requests: queue.Queue[tuple[str, object, Future]] = queue.Queue()

    def submit(kind: str):
        def handler(req):
            fut: Future = Future()
            requests.put((kind, req, fut))
            return fut.result(timeout=cfg.query_timeout_s)

        return handler

    gt_key, reset_key = sim_key(cfg.robot_id, SIM_GROUND_TRUTH), sim_key(cfg.robot_id, SIM_RESET)
    node.queryable(gt_key, sim_pb2.GroundTruthRequest, sim_pb2.GroundTruth, submit("gt"))
    queue_reset = submit("reset")

    def on_reset(req):
        if not req.requested_by:  # an empty query reset the scene
            log.warning("sim/reset refused: the request names no requested_by (an empty reset is refused)")
            raise QueryRefused("reset refused: the request must name requested_by", reason="empty_request")
        return queue_reset(req)

    node.queryable(reset_key, sim_pb2.SimResetRequest, sim_pb2.SimResetReply, on_reset)

    def serve(kind: str, req) -> object:
        if kind == "gt":
            gt = rt.scene.ground_truth(include_masks=req.include_masks)
            gt.stamp_ns = rt.stamp_ns()
            return ground_truth_msg(gt, max(rt.frame_seq - 1, 0), cfg.robot_id, req.include_masks)
        if rt.scene.trajectory_running():  # a reset teleported the arm 2.1 rad between two joint states
            log.warning("sim/reset by %r refused: a trajectory is running", req.requested_by)
            raise QueryRefused(
                "reset refused: a trajectory is running (reset when the robot stands still)",
                reason="trajectory_running",
            )
        log.info("sim/reset requested by %r", req.requested_by)
        levels = [
            sim_pb2.OcclusionLevel.Name(v).removeprefix("OCCLUSION_").lower() if v else 0 for v in req.fruit_occlusion
        ]
        try:
            ratios = rt.reset(int(req.seed), levels)
        except Exception as exc:  # a bad request must not kill the sim; the old scene may be gone
            log.exception("reset failed")
            rt.reset(cfg.seed, [])
            return sim_pb2.SimResetReply(ok=False, detail=f"{type(exc).__name__}: {exc}")
        pacer.restart(rt.scene.time_s)
        gt = rt.scene.ground_truth(include_masks=True)  # ratios in the reply; masks only on request
        gt.stamp_ns = rt.stamp_ns()
        return sim_pb2.SimResetReply(
            ok=True, detail=f"ratios {ratios}", ground_truth=ground_truth_msg(gt, rt.frame_seq, cfg.robot_id, False)
        )

    dt = rt.scene.timestep_s
    steps_per_js = max(1, int(round(1.0 / (cfg.joint_state_rate_hz * dt))))
    frame_period_s = 1.0 / cfg.frame_rate_hz
    next_frame_s = 0.0
    pacer = Pacer(cfg.time_scale)
    node.info["physics_dt_s"] = f"{dt:g}"
    node.info["joint_state_rate_hz"] = f"{1.0 / (steps_per_js * dt):g}"
    freeze_heap()
    gc.callbacks.append(_log_slow_gc)
    node.set_state(health_pb2.HEALTH_OK)
    last_rtf_log = time.monotonic()
    last_js_wall, js_gap_max = time.monotonic(), 0.0
    # Commander watchdog: when the arm service stops beating (frozen, stalled) or its liveliness token
    # disappears (killed, the router gone), the robot stops where it is instead of finishing a trajectory
    # unsupervised, and refuses trajectories until the commander beats again.
    watchdog = node.watch_commander(cfg.commander_service, cfg.commander_watchdog_s)
    node.info["commander_watchdog_s"] = f"{cfg.commander_watchdog_s:g}"
    step_s = steps_per_js * dt  # commands are read once per loop: the robot side's control period
    node.info["command_period_ms"] = f"{1e3 * step_s:g}"
    first_step_max = [0.0]

    def take_trajectory(msg) -> None:
        """Check a JointTrajectory whole (its header, then the motion from where the robot is) and play it, or
        say why not (a counter reason and a log line); raises CommandError for a motion outside the limits."""
        stamp = msg.header.stamp_ns  # the sender's robot-clock start of the trajectory
        traj = trajectory_from_msg(msg)
        key = traj_sub.key
        refused = command_problem(
            msg.header.robot_id, stamp, cfg.robot_id, rt.stamp_ns(), cfg.clock_tolerance_s, cfg.max_command_delay_s
        )
        q_now = rt.scene.joint_state().position_rad
        hold = traj.duration_s <= 0
        if refused is not None and refused[0] != "wrong_robot" and hold:
            # A stop is never refused, but a stale one holds where the robot is: its position is where the robot
            # was (found by the frozen-commander test: a resumed arm's stale hold pulled the robot 0.4 rad back).
            rt.scene.set_joint_targets(q_now)
            node.counters_for(key).on_dropped("hold_here")
            log.warning("hold %d %s: holding where the robot is", msg.trajectory_id, refused[1])
            return
        if refused is not None:
            node.counters_for(key).on_dropped(refused[0])
            log.warning("trajectory %d refused: %s", msg.trajectory_id, refused[1])
            return
        start_s = (stamp - rt.time_offset_ns) / 1e9 if stamp >= rt.time_offset_ns else None
        now_s = rt.scene.time_s
        elapsed_s = now_s - start_s if start_s is not None and 0.0 <= start_s <= now_s else 0.0
        # The robot side enforces its own limits on the whole motion it plays: the step from where the robot is
        # to the reference on receipt (whatever the first point's time), then the interpolated curve.
        why = traj.limit_violation(Q_MIN, Q_MAX, V_MAX, A_MAX, q_now, j_max=J_MAX, step_s=step_s, elapsed_s=elapsed_s)
        if hold and why is not None:
            # A stop that is not where the robot is: held where the robot is. A moving robot's commander holds
            # its newest state, up to one delivery behind the robot; anything further is no stop of ours.
            age_s = max(0.0, (rt.stamp_ns() - stamp) / 1e9)
            behind = bool(np.all(np.abs(traj.positions[0] - q_now) <= V_MAX * (age_s + step_s)))
            rt.scene.set_joint_targets(q_now)
            node.counters_for(key).on_dropped("hold_here" if behind else "bad_trajectory")
            log.warning("hold %d refused (%s): holding where the robot is", msg.trajectory_id, why)
            return
        if why is not None and elapsed_s > 0:
            # Delivered late, the stamped start would step the robot along the curve: started on receipt
            # instead when that is within the limits (the first point where the robot is).
            if traj.limit_violation(Q_MIN, Q_MAX, V_MAX, A_MAX, q_now, j_max=J_MAX, step_s=step_s) is None:
                log.info(
                    "trajectory %d started on receipt, %.3f s after its stamp: %s", msg.trajectory_id, elapsed_s, why
                )
                node.info["trajectories_started_on_receipt"] = str(
                    int(node.info.get("trajectories_started_on_receipt", "0")) + 1
                )
                why, start_s, elapsed_s = None, None, 0.0
        if why is not None:
            raise CommandError(f"outside the Panda's limits: {why}")
        step = float(np.max(np.abs(traj.sample(elapsed_s, q_now)[0] - q_now)))
        if step > first_step_max[0]:
            first_step_max[0] = step
            node.info["trajectory_first_step_max_rad"] = f"{step:.4f}"
        rt.scene.set_trajectory(traj, start_s)
        node.counters_for(key).on_processed()

    timing, pace_asked_s = LoopTiming(), 0.0
    conflict_shown = False
    while not node.stopping:
        if (why := watchdog.check()) is not None:
            rt.scene.set_joint_targets(rt.scene.joint_state().position_rad)
            node.info["stops_on_lost_commander"] = str(watchdog.trips)
            node.info["last_stop_reason"] = why
            log.warning("commander lost (%s): holding the robot where it is", why)
        if watchdog.in_conflict != conflict_shown:  # two senders beat for the commander: shown in harvest status
            conflict_shown = not conflict_shown
            if conflict_shown:
                node.set_state(health_pb2.HEALTH_DEGRADED, f"commander heartbeat conflict: {watchdog.conflict_reason}")
            else:
                node.set_state(health_pb2.HEALTH_OK)
            node.info["commander_identity"] = watchdog.identity
            node.info["heartbeat_conflicts"] = str(watchdog.conflicts)
        while (item := traj_sub.recv(timeout=0.0)) is not None:
            if watchdog.tripped:  # sent before the loss, or by a commander that has not beaten since
                node.counters_for(traj_sub.key).on_dropped("commander_lost")
                continue
            try:
                take_trajectory(item.message)
            except (CommandError, ValueError) as exc:
                node.counters_for(traj_sub.key).on_dropped("bad_trajectory")
                log.warning("trajectory %d rejected: %s", item.message.trajectory_id, exc)
        timing.mark("commands")
        while (item := grip_sub.recv(timeout=0.0)) is not None:
            if watchdog.tripped:
                node.counters_for(grip_sub.key).on_dropped("commander_lost")
                continue
            g = item.message
            refused = command_problem(
                g.header.robot_id,
                g.header.stamp_ns,
                cfg.robot_id,
                rt.stamp_ns(),
                cfg.clock_tolerance_s,
                cfg.max_command_delay_s,
            )
            if refused is None and rt.scene.trajectory_running():
                # The commander's own grasp comes after its approach has ended; a close during the motion
                # knocked the fruit off the tree.
                refused = "during_trajectory", "a trajectory is running: the gripper moves only between motions"
            if refused is not None:
                node.counters_for(grip_sub.key).on_dropped(refused[0])
                log.warning("gripper command %d refused: %s", g.command_id, refused[1])
                continue
            try:
                rt.scene.set_gripper(g.width_m, g.speed_m_s, g.force_n)
                node.counters_for(grip_sub.key).on_processed()
            except ValueError as exc:
                node.counters_for(grip_sub.key).on_dropped("bad_gripper_command")
                log.warning("gripper command %d rejected: %s", g.command_id, exc)
        served = 0
        while True:
            try:
                kind, req, fut = requests.get_nowait()
            except queue.Empty:
                break
            served += kind == "reset" or bool(getattr(req, "include_masks", False))
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                reply = serve(kind, req)
                if kind == "reset":
                    next_frame_s = rt.scene.time_s
                    scene_id += 1
                    # inside the reset's pause, before its reply: a reply means the stream runs again (building
                    # the renderer after replying paused the joint stream 0.7 s under a commander already moving)
                    worker.prepare(capture(False))
                    freeze_heap()
                    pacer.restart(rt.scene.time_s)
                fut.set_result(reply)
            except Exception as exc:  # reported to the querier as an error reply
                fut.set_exception(exc)
        timing.mark("requests")
        rt.scene.step(steps_per_js)
        timing.mark("step")
        js_pub.put(joint_state_msg(_stamped(rt.scene.joint_state(), rt.stamp_ns()), rt.js_seq, cfg.robot_id))
        timing.mark("publish")
        rt.js_seq += 1
        now = time.monotonic()
        if served == 0:  # resets and mask queries are pauses by design; the stream is judged between them
            gap = now - last_js_wall
            js_gap_max = max(js_gap_max, gap)
            if gap > 0.1:
                log.warning(
                    "joint stream paused %.0f ms (wall) at sim t=%.3f s: %s; the pacer asked for %.0f ms",
                    1e3 * gap,
                    rt.scene.time_s,
                    timing.explain(),
                    1e3 * pace_asked_s,
                )
        last_js_wall = now
        timing.start()  # the next window runs from this publish to the next, as the gap does
        if rt.scene.time_s + 1e-9 >= next_frame_s:
            if cfg.time_scale <= 0:  # unpaced: keep the configured frames per sim second
                worker.wait_idle()
            cap = None if worker.busy else capture(True)
            if cap is not None and worker.submit(cap):
                if gt_pub is not None:  # no masks: fruit poses only, cheap enough for the physics thread
                    gt = rt.scene.ground_truth(include_masks=False)
                    gt.stamp_ns = cap.stamp_ns
                    truth = ground_truth_msg(gt, cap.seq, cfg.robot_id, False)
                    truth.header.seq = cap.seq
                    gt_pub.put(truth)
                rt.frame_seq += 1
                # the next capture is due one period after this one (late captures do not pile up)
                next_frame_s = max(next_frame_s + frame_period_s, rt.scene.time_s + 0.5 * frame_period_s)
        timing.mark("frame")
        pacer.wait(rt.scene.time_s, node.stop_event)
        pace_asked_s = pacer.last_delay_s
        timing.mark("pace")
        if time.monotonic() - last_rtf_log > 5.0:
            last_rtf_log = time.monotonic()
            node.info["real_time_factor"] = f"{pacer.real_time_factor(rt.scene.time_s):.2f}"
            node.info["sim_time_s"] = f"{rt.scene.time_s:.3f}"
            node.info["joint_state_gap_max_ms"] = f"{1e3 * js_gap_max:.1f}"
            node.info["frames_rendered"] = str(worker.frames)
            node.info["render_failures"] = str(worker.failures)
    gc.callbacks.remove(_log_slow_gc)
    gc.unfreeze()
    worker.close()
    rt.scene.close()


def freeze_heap() -> None:
    """Collect, then move every object alive now out of the collector's reach (``gc.freeze``): a full
    collection of the start-up heap (mujoco, numpy, zenoh: 60k+ objects) takes 15-75 ms here, 100+ ms on a
    loaded CPU, and it runs on whichever thread allocates, i.e. it pauses the joint stream."""
    gc.collect()
    gc.freeze()


_gc_started = [0.0]


def _log_slow_gc(phase: str, info: dict) -> None:
    if phase == "start":
        _gc_started[0] = time.perf_counter()
    elif info.get("generation") == 2:
        ms = (time.perf_counter() - _gc_started[0]) * 1e3
        if ms > 20:
            log.warning("full garbage collection took %.0f ms", ms)


def _stamped(sample, stamp_ns: int):
    sample.stamp_ns = stamp_ns
    return sample


def _add_arguments(parser) -> None:
    """The flag that is more than a field's value; every field also has its generated flag."""
    parser.add_argument(
        "--gt-masks", action="store_true", help="publish ground-truth masks per frame on sim/masks (oracle perception)"
    )


def _overrides(args) -> list[str]:
    return ["gt_masks=true"] if getattr(args, "gt_masks", False) else []


SPEC = ServiceSpec(
    "sim",
    "MuJoCo Panda + eye-in-hand RGB-D + citrus tree with controlled occlusion",
    SimConfig,
    run,
    add_arguments=_add_arguments,
    overrides_from_args=_overrides,
    flag_aliases={"frame-rate": "frame_rate_hz", "occlusion": "occlusion_levels"},
)
