"""``harvest run localiser``: the Zenoh node around :class:`~harvest_localiser.pipeline.LocaliserPipeline`.

Subscribes  harvest/<robot>/perception/masks (InstanceMasks, FIFO), harvest/<robot>/camera/<cam>/rgbd
            (RgbdFrame, cached by (camera, seq)), harvest/<robot>/arm/joint_state (JointState, history).
Publishes   harvest/<robot>/localiser/targets (PickingTargets, one message per mask message whose frame
            and joint state were found; targets ordered by harvest priority).
Counts      per stream on the health queryable. Frames: bad_frame, wrong_size, wrong_camera, rate_limited,
            too_many_cameras. Mask messages, per instance: no_frame, no_joint_state, bad_joint_state, bad_mask,
            bad_score, bad_box, bad_occlusion, empty_mask, low_score, no_depth, out_of_workspace; per message:
            too_many_instances, over_budget, pending_full, queue_full, handler_error.
Info        clock_offset_ms: median of (frame stamp - robot clock at the frame's arrival, estimated from the
            newest joint state); about minus the capture latency when the clocks agree. clock_warning when
            frames are stamped ahead of the robot clock (> joint_window_s) or lag it by > 0.5 s.
            clock_restarts: times the joint-state stamps went back > 1 s and the joint history restarted on
            the new timeline (a replay played again or looping without restamping, a restarted simulator).
"""

from __future__ import annotations

import logging
from collections import deque

import numpy as np

from harvest.v1 import camera_pb2, health_pb2
from harvest_core.frames import AnyRgbdFrame, RgbdFrameView
from harvest_core.keys import stream
from harvest_core.pubsub import decode
from harvest_core.service import ServiceNode, ServiceSpec

from .config import LocaliserConfig
from .errors import Rejected

log = logging.getLogger(__name__)


def run(node: ServiceNode, cfg: LocaliserConfig) -> None:
    from .kinematics import HandKinematics
    from .pipeline import LocaliserPipeline

    pipeline = LocaliserPipeline(cfg, HandKinematics(cfg.urdf_path or None, cfg.hand_frame))  # URDF loads here
    node.info["depth_strategy"] = cfg.localisation.depth_strategy
    node.info["t_hand_camera"] = repr(cfg.localisation.hand_eye.t_hand_camera.round(6).tolist())
    node.info["bounds"] = (
        f"max_instances {cfg.max_instances}, message_budget_s {cfg.message_budget_s:g}, "
        f"max_frame_rate_hz {cfg.max_frame_rate_hz:g}, camera size "
        + (f"{cfg.expected_width}x{cfg.expected_height}" if cfg.expected_size else "from the masks")
    )

    def guarded(add, counters):
        def on_message(item) -> None:
            try:
                add(item.message)
                counters.on_processed()
            except Rejected as exc:
                counters.on_dropped(exc.reason)
                log.debug("%s: %s", counters.key, exc)

        return on_message

    rgbd_key = stream("rgbd").key(cfg.robot_id, cfg.camera_id)
    joint_key = stream("joint_state").key(cfg.robot_id)
    # Callback mode: every frame and joint state reaches the cache, none waits in a channel.
    frames = node.subscriber(
        "rgbd",
        key=rgbd_key,
        on_message=guarded(pipeline.add_frame, node.counters_for(rgbd_key)),
        decoder=parse_frame,
    )
    node.subscriber("joint_state", on_message=guarded(pipeline.add_joint_state, node.counters_for(joint_key)))
    masks = node.subscriber("masks", capacity=cfg.masks_queue_size)
    targets = node.publisher("targets")
    counters = masks.counters

    ages_ms: deque[float] = deque(maxlen=100)  # target age at publish, on the robot clock: frame -> target

    def publish(outcomes) -> None:
        for o in outcomes:
            for reason, n in o.rejects.items():
                for _ in range(n):
                    counters.on_dropped(reason)
            if o.message is not None:
                # health first, then the targets: whoever reacts to a target finds its age in the health
                node.info["last_latency_ms"] = f"{o.latency_s * 1e3:.1f}"
                node.info["last_joint_offset_ms"] = f"{o.joint_offset_ns / 1e6:.2f}"
                now_ns = pipeline.joints.newest_ns
                if now_ns is not None and o.message.header.stamp_ns:
                    ages_ms.append((now_ns - o.message.header.stamp_ns) / 1e6)
                    a = np.asarray(ages_ms)
                    # what the arm's target TTL (2 s) is measured against: the whole perception + localisation path
                    node.info["frame_to_target_ms"] = (
                        f"median {np.median(a):.0f}, p95 {np.percentile(a, 95):.0f}, max {a.max():.0f} (last {len(a)})"
                    )
                targets.put(o.message)
                counters.on_processed()

    clock_state = "unknown"
    node.set_state(health_pb2.HEALTH_OK)
    log.info("localiser ready: strategy %s, frames %s", cfg.localisation.depth_strategy, frames.key)
    while not node.stopping:
        item = masks.recv(timeout=0.02 if pipeline.pending else 0.1)
        try:
            if item is not None:
                publish(pipeline.submit(item.message))
            elif pipeline.pending:
                publish(pipeline.poll())
        except Exception:  # one message must never end the service: counted, logged, the loop goes on
            counters.on_dropped("handler_error")
            log.exception("handling a mask message failed")
        node.info["pending"] = str(pipeline.pending)
        node.info["clock_restarts"] = str(pipeline.joints.restarts)
        clock_state = _report_clock(node, pipeline.clock, cfg.joint_window_s, clock_state)


SMALL_FRAME_BYTES = 64 * 1024


def parse_frame(payload: bytes) -> AnyRgbdFrame:
    """A received frame: protobuf's parser for a small payload (C, ~1 us: a flood of tiny frames is cheap to
    refuse), a view for a real one (the pixels stay in the payload: no protobuf copies). :class:`DecodeError`
    on a malformed payload either way."""
    if len(payload) <= SMALL_FRAME_BYTES:
        return decode(bytes(payload), camera_pb2.RgbdFrame)
    return RgbdFrameView.parse(payload)


def _report_clock(node: ServiceNode, clock, tolerance_s: float, previous: str) -> str:
    """Publish the measured frame-vs-robot clock offset; log once per change when the clocks disagree."""
    offset = clock.offset_ns
    if offset is not None:
        node.info["clock_offset_ms"] = f"{offset / 1e6:.1f}"
    state, sentence = clock.verdict(tolerance_s)
    if sentence:
        node.info["clock_warning"] = sentence
    else:
        node.info.pop("clock_warning", None)
    if state != previous and sentence:
        log.warning("%s", sentence)
    return state


SPEC = ServiceSpec(
    "localiser",
    "picking points in the robot base frame from amodal masks, depth and joint state",
    LocaliserConfig,
    run,
    flag_aliases={"strategy": "localisation.depth_strategy", "camera": "camera_id"},
)
