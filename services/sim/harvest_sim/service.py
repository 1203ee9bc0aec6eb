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
import threading
import time
from dataclasses import dataclass, field
from typing import Annotated, Any

from harvest.v1 import health_pb2
from harvest_core.config import NON_NEGATIVE, POSITIVE, Check, OneOf, Range, ServiceConfig
from harvest_core.errors import ConfigError
from harvest_core.occlusion import LEVEL_NAMES
from harvest_core.robot import ROBOT_MODELS
from harvest_core.service import ServiceNode, ServiceSpec

log = logging.getLogger(__name__)


@dataclass
class SimConfig(ServiceConfig):
    seed: int = 0
    camera_id: str = "wrist"
    frame_rate_hz: Annotated[float, Range(ge=0.1, le=120)] = 10.0
    joint_state_rate_hz: Annotated[float, Range(ge=100, le=1000)] = 100.0
    time_scale: Annotated[float, NON_NEGATIVE] = 1.0  # 1 real time, 2 twice as fast, 0 as fast as possible
    rgb_codec: Annotated[str, OneOf(("rgb8", "jpeg", "png"))] = "rgb8"
    n_fruits: Annotated[int, Range(ge=1, le=50)] = 6
    # where fruit hang: home_view (all in the home view) | wide (the scan is needed)
    fruit_box: Annotated[str, OneOf(("home_view", "wide"))] = "home_view"
    # per fruit: zero | low | medium | high
    occlusion_levels: Annotated[
        list[str], Check(lambda v: all(str(lv).lower() in LEVEL_NAMES for lv in v), f"levels of {LEVEL_NAMES}")
    ] = field(default_factory=list)
    shadows: bool = False
    depth_noise: bool = True
    query_timeout_s: Annotated[float, POSITIVE] = 10.0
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
    commander_service: Annotated[str, Check(bool, "a service name")] = "arm"
    commander_watchdog_s: Annotated[float, Range(ge=0.02, le=10)] = 0.5
    # Commands (trajectories, gripper) stamped more than max_command_delay_s (sim time) before now are refused:
    # played, a late trajectory would jump the robot along its curve. The arm stamps them with its newest
    # state, at most its deadman (0.25 s) old, plus delivery; twice that leaves room for a loaded machine.
    # Stamped more than clock_tolerance_s ahead of the sim's clock: refused as forged or mis-synchronised.
    max_command_delay_s: Annotated[float, POSITIVE] = 0.5
    clock_tolerance_s: Annotated[float, POSITIVE] = 0.2
    # "sim": this scene's physics drives the arm on the commands above. "external": the arm mirrors the joint
    # states another robot publishes on arm/joint_state (the franka backend on a libfranka-protocol robot:
    # franky-sim or an FR3) kinematically; this simulator then publishes no joint states, refuses its own arm and
    # gripper commands, and stamps its frames with the followed state's robot-clock stamp (harvest_sim.external).
    robot: Annotated[str, OneOf(("sim", "external"))] = "sim"
    # The arm drawn, and with robot = "external" the one whose joint ranges bound the followed states: "panda"
    # (example-robot-data's) | "fr3" (franky-sim's installed model, the [fr3] extra: harvest_sim.fr3; only with
    # robot = "external": the simulator's own arm control and limits are the Panda's).
    robot_model: Annotated[str, OneOf(tuple(ROBOT_MODELS))] = "panda"
    # a followed state older than this is stale: no frames until a fresh one
    external_stale_s: Annotated[float, Range(ge=0.01, le=10)] = 0.25

    def __post_init__(self) -> None:
        super().__post_init__()  # every field's declared range or choices
        if self.robot_model != "panda" and self.robot != "external":
            raise ConfigError("robot_model", "the simulator's own arm is the Panda: 'fr3' only with robot = 'external'")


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
        self.scene: Any = None  # a HarvestScene (imported on use: MuJoCo)
        self.time_offset_ns = 0
        self.frame_seq = 0
        self.js_seq = 0
        self.external: Any = None  # robot = "external": the JointStateFollower whose stamps are this scene's clock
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
            robot_model=self.cfg.robot_model,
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
        if self.external is not None and self.external.latest is not None:
            return int(self.external.latest.stamp_ns)  # the external robot's clock: the pose this scene shows
        return self.time_offset_ns + self.scene.time_ns


class SimNode:
    """The Zenoh side of the simulator around its pure parts: the runtime (the scene; chosen in one place,
    :meth:`_runtime`), the :class:`~harvest_sim.command_gate.CommandGate`, the
    :class:`~harvest_sim.frame_scheduler.FrameScheduler` and the :class:`~harvest_sim.request_server.RequestServer`.
    Streams and queryables are declared in :meth:`_declare_outputs` and :meth:`_declare_inputs`; :meth:`run` is
    the sim loop (one thread: commands, requests, physics, joint state, frame, pacing)."""

    def __init__(self, node: ServiceNode, cfg: SimConfig) -> None:
        from harvest_sim.command_gate import CommandGate
        from harvest_sim.frame_scheduler import FrameScheduler
        from harvest_sim.frame_worker import FrameWorker
        from harvest_sim.request_server import RequestServer

        self.node, self.cfg = node, cfg
        self._conflict_shown = False  # a commander heartbeat conflict shown in the health
        self.rt = self._runtime()
        self.scene_id = 0
        self._declare_outputs()
        self.worker = FrameWorker(self._publish_frame, nice=cfg.render_nice, subprocess=cfg.render_subprocess)
        self.worker.prepare(self._capture(False))
        self.requests = RequestServer(self.rt, cfg.robot_id, cfg.seed, cfg.query_timeout_s, self._after_reset)
        self._declare_inputs()
        self.mirror: Any = None  # robot = "external": the arm follows another robot's arm/joint_state
        self.js_sub: Any = None
        if cfg.robot == "external":
            self._follow_external()
        dt = self.rt.scene.timestep_s
        self.steps_per_js = max(1, int(round(1.0 / (cfg.joint_state_rate_hz * dt))))
        step_s = self.steps_per_js * dt  # commands are read once per loop: the robot side's control period
        self.frames = FrameScheduler(cfg.frame_rate_hz, wait_for_renderer=cfg.time_scale <= 0)
        self.pacer = Pacer(cfg.time_scale)
        self.gate = CommandGate(
            self.rt, cfg.robot_id, cfg.clock_tolerance_s, cfg.max_command_delay_s, step_s, info=node.info
        )
        node.info["physics_dt_s"] = f"{dt:g}"
        node.info["joint_state_rate_hz"] = f"{1.0 / step_s:g}"
        node.info["command_period_ms"] = f"{1e3 * step_s:g}"

    def _runtime(self) -> SimRuntime:
        """The robot and scene the loop steps."""
        return SimRuntime(self.cfg)

    def _declare_outputs(self) -> None:
        node, cfg = self.node, self.cfg
        self.js_pub = node.publisher("joint_state")
        self.rgbd_pub = node.publisher("rgbd", camera=cfg.camera_id)
        self.truth_pub = node.publisher("sim_masks") if cfg.gt_masks else None
        self.gt_pub = node.publisher("sim_truth") if cfg.truth_stream else None

    def _declare_inputs(self) -> None:
        from harvest.v1 import sim_pb2
        from harvest_core.keys import SIM_GROUND_TRUTH, SIM_RESET, sim_key

        node, robot = self.node, self.cfg.robot_id
        self.traj_sub = node.subscriber("joint_trajectory")
        self.grip_sub = node.subscriber("gripper_command")
        node.queryable(
            sim_key(robot, SIM_GROUND_TRUTH),
            sim_pb2.GroundTruthRequest,
            sim_pb2.GroundTruth,
            self.requests.ground_truth,
        )
        node.queryable(sim_key(robot, SIM_RESET), sim_pb2.SimResetRequest, sim_pb2.SimResetReply, self.requests.reset)

    def _follow_external(self) -> None:
        from harvest_core.robot import robot_limits
        from harvest_sim.external import ExternalMirror

        cfg = self.cfg
        ext = robot_limits(cfg.robot_model)
        self.mirror = ExternalMirror(cfg.robot_id, ext.q_min, ext.q_max, cfg.external_stale_s)
        self.rt.external, self.js_sub = self.mirror.follower, self.node.subscriber("joint_state")
        self.node.info["robot"] = f"external ({cfg.robot_model}, arm/joint_state)"

    # ---- frames -------------------------------------------------------------------------------------------------
    def _publish_frame(self, fr) -> None:  # on the render thread
        from harvest_core.frames import rgbd_payload
        from harvest_sim.messages import truth_masks_msg

        cap, cfg = fr.capture, self.cfg
        self.rgbd_pub.put_bytes(  # the RgbdFrame's bytes, pixels copied once (no protobuf copies)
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
        if self.truth_pub is not None and fr.views is not None:
            self.truth_pub.put(truth_masks_msg(fr.views, cap, cfg.robot_id, cfg.camera_id))

    def _capture(self, with_data: bool):
        from harvest_sim.frame_worker import Capture

        rt = self.rt
        sc = rt.scene
        cap = Capture(
            scene_id=self.scene_id,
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
            with_truth=self.truth_pub is not None,
        )
        if with_data:
            cap.data, cap.noise_seed = sc.snapshot(), sc.next_noise_seed()
        return cap

    def _capture_frame(self) -> None:
        """Hand a frame to the renderer when one is due; its ground truth without masks goes out now."""
        from harvest_sim.messages import ground_truth_msg

        rt = self.rt
        if self.mirror is not None and not self.mirror.may_render(time.monotonic()):
            return  # the followed robot's state is stale: no frame shows a pose it may no longer hold
        cap = self.frames.offer(rt.scene.time_s, self.worker, lambda: self._capture(True))
        if cap is None:
            return
        if self.mirror is not None:
            self.mirror.rendered()
        if self.gt_pub is not None:  # no masks: fruit poses only, cheap enough for the physics thread
            gt = rt.scene.ground_truth(include_masks=False)
            gt.stamp_ns = cap.stamp_ns
            truth = ground_truth_msg(gt, cap.seq, self.cfg.robot_id, False)
            truth.header.seq = cap.seq
            self.gt_pub.put(truth)
        rt.frame_seq += 1

    def _after_reset(self) -> None:
        # inside the reset's pause, before its reply: a reply means the stream runs again (building the renderer
        # after replying paused the joint stream 0.7 s under a commander already moving)
        self.frames.restart(self.rt.scene.time_s)
        self.scene_id += 1
        self.worker.prepare(self._capture(False))
        freeze_heap()
        self.pacer.restart(self.rt.scene.time_s)

    # ---- commands -----------------------------------------------------------------------------------------------
    def _watch_commander(self) -> None:
        node, watchdog = self.node, self.watchdog
        if (why := watchdog.check()) is not None:
            self.rt.scene.set_joint_targets(self.rt.scene.joint_state().position_rad)
            node.info["stops_on_lost_commander"] = str(watchdog.trips)
            node.info["last_stop_reason"] = why
            log.warning("commander lost (%s): holding the robot where it is", why)
        if watchdog.in_conflict != self._conflict_shown:  # two senders beat for the commander: in harvest status
            self._conflict_shown = not self._conflict_shown
            if self._conflict_shown:
                node.set_state(health_pb2.HEALTH_DEGRADED, f"commander heartbeat conflict: {watchdog.conflict_reason}")
            else:
                node.set_state(health_pb2.HEALTH_OK)
            node.info["commander_identity"] = watchdog.identity
            node.info["heartbeat_conflicts"] = str(watchdog.conflicts)

    def _take(self, sub, take) -> None:
        """Every command waiting on ``sub``, through the gate (``take``: a CommandGate method)."""
        counters = self.node.counters_for(sub.key)
        while (item := sub.recv(timeout=0.0)) is not None:
            if self.mirror is not None:  # robot = "external": the arm is another robot's; none of ours is played
                counters.on_dropped("external_robot")
                msg = item.message
                what = "trajectory" if sub is self.traj_sub else "gripper command"
                number = msg.trajectory_id if sub is self.traj_sub else msg.command_id
                log.warning(
                    "%s %d refused: robot = external (the arm mirrors arm/joint_state; command that robot)",
                    what,
                    number,
                )
                continue
            take(item.message, counters, self.watchdog.tripped)

    # ---- the loop -----------------------------------------------------------------------------------------------
    def run(self) -> None:
        from harvest_sim.loop_timing import LoopTiming

        node, cfg = self.node, self.cfg
        freeze_heap()
        gc.callbacks.append(_log_slow_gc)
        node.set_state(health_pb2.HEALTH_OK)
        # Commander watchdog: when the arm service stops beating (frozen, stalled) or its liveliness token
        # disappears (killed, the router gone), the robot stops where it is instead of finishing a trajectory
        # unsupervised, and refuses trajectories until the commander beats again.
        self.watchdog = node.watch_commander(cfg.commander_service, cfg.commander_watchdog_s)
        node.info["commander_watchdog_s"] = f"{cfg.commander_watchdog_s:g}"
        self._timing, self._pace_asked_s = LoopTiming(), 0.0
        self._last_report = time.monotonic()
        self._last_js_wall, self._js_gap_max = time.monotonic(), 0.0
        while not node.stopping:
            self._cycle()
        gc.callbacks.remove(_log_slow_gc)
        gc.unfreeze()
        self.worker.close()
        self.rt.scene.close()

    def _cycle(self) -> None:
        """One loop: commands, requests, physics, joint state, frame, pacing (``timing`` names each window)."""
        rt, timing = self.rt, self._timing
        self._watch_commander()
        self._take(self.traj_sub, self.gate.trajectory)
        timing.mark("commands")
        self._take(self.grip_sub, self.gate.gripper)
        served = self.requests.serve_pending()
        timing.mark("requests")
        rt.scene.step(self.steps_per_js)
        timing.mark("step")
        self._publish_joint_state()
        timing.mark("publish")
        rt.js_seq += 1
        self._judge_gap(paused_by_design=served > 0)
        timing.start()  # the next window runs from this publish to the next, as the gap does
        self._capture_frame()
        timing.mark("frame")
        self.pacer.wait(rt.scene.time_s, self.node.stop_event)
        self._pace_asked_s = self.pacer.last_delay_s
        timing.mark("pace")
        self._report()

    def _publish_joint_state(self) -> None:
        from harvest_sim.messages import joint_state_msg

        rt = self.rt
        if self.mirror is not None:
            self._follow()
            return
        self.js_pub.put(joint_state_msg(_stamped(rt.scene.joint_state(), rt.stamp_ns()), rt.js_seq, self.cfg.robot_id))

    def _follow(self) -> None:
        """robot = "external": take the new joint states, place the arm at the newest, report a stale stream."""
        from harvest_core.joints import JointMessageError, parse_joint_state
        from harvest_sim.external import place_robot

        node, mirror, js_sub = self.node, self.mirror, self.js_sub
        while (item := js_sub.recv(timeout=0.0)) is not None:
            try:
                st = parse_joint_state(item.message)
            except JointMessageError as exc:
                node.counters_for(js_sub.key).on_dropped("bad_joint_state")
                log.warning("external joint state refused: %s", exc)
                continue
            why = mirror.follower.offer(
                item.message.header.robot_id, st.stamp_ns, st.position_rad, st.gripper_width_m, time.monotonic()
            )
            if why is not None:
                node.counters_for(js_sub.key).on_dropped(why[0])
                log.debug("external joint state refused: %s", why[1])
        if mirror.follower.latest is not None:
            place_robot(self.rt.scene, mirror.follower.latest)
        changed, problem = mirror.problem_changed(time.monotonic())
        if changed:
            node.set_state(health_pb2.HEALTH_DEGRADED if problem else health_pb2.HEALTH_OK, problem or "")
            if problem:
                log.warning("%s", problem)
            node.info["external_stale_spells"] = str(mirror.follower.stale_spells)

    def _judge_gap(self, paused_by_design: bool) -> None:
        """The wall time since the last joint state; resets and mask queries are pauses by design, so the
        stream is judged between them."""
        now = time.monotonic()
        if not paused_by_design:
            gap = now - self._last_js_wall
            self._js_gap_max = max(self._js_gap_max, gap)
            if gap > 0.1:
                log.warning(
                    "joint stream paused %.0f ms (wall) at sim t=%.3f s: %s; the pacer asked for %.0f ms",
                    1e3 * gap,
                    self.rt.scene.time_s,
                    self._timing.explain(),
                    1e3 * self._pace_asked_s,
                )
        self._last_js_wall = now

    def _report(self) -> None:
        if time.monotonic() - self._last_report <= 5.0:
            return
        self._last_report = time.monotonic()
        info, time_s = self.node.info, self.rt.scene.time_s
        info["real_time_factor"] = f"{self.pacer.real_time_factor(time_s):.2f}"
        info["sim_time_s"] = f"{time_s:.3f}"
        info["joint_state_gap_max_ms"] = f"{1e3 * self._js_gap_max:.1f}"
        info["frames_rendered"] = str(self.worker.frames)
        info["render_failures"] = str(self.worker.failures)


def run(node: ServiceNode, cfg: SimConfig) -> None:
    SimNode(node, cfg).run()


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
