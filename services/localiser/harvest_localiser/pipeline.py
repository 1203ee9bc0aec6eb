"""The localiser without transport: frames and joint states in, mask messages joined and localised out.

:class:`LocaliserPipeline` is what ``service.py`` drives from Zenoh callbacks and what tests drive directly.
A mask message waits (wall clock, ``pending_timeout_s``) for its frame when that frame is newer than any
received, and for a joint state after its capture stamp so that the arm configuration can be interpolated;
otherwise it is resolved at once. Every message ends as published targets or as a counted reason.
"""

from __future__ import annotations

import logging
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from harvest.v1 import camera_pb2, joint_pb2, perception_pb2, targets_pb2
from harvest_core.camera import CameraModelError, PinholeCamera
from harvest_core.errors import DecodeError
from harvest_core.frames import AnyRgbdFrame, RgbdFrameView, decode_depth

from .clock import ClockMonitor
from .config import LocaliserConfig
from .errors import (
    BAD_FRAME,
    BAD_JOINT_STATE,
    NO_FRAME,
    NO_JOINT_STATE,
    OVER_BUDGET,
    PENDING_FULL,
    TOO_MANY_INSTANCES,
    WRONG_CAMERA,
    WRONG_SIZE,
    Rejected,
)
from .kinematics import HandKinematics, arm_positions
from .localise import OverBudget, Target, localise_masks, targets_msg
from .sync import FrameCache, JointHistory, Lookup

log = logging.getLogger(__name__)

__all__ = ["BAD_FRAME", "CachedFrame", "LocaliserPipeline", "Outcome"]


@dataclass
class CachedFrame:
    """What the localiser keeps of a frame: the depth payload (decoded on use) and the camera model."""

    msg: AnyRgbdFrame
    camera: PinholeCamera

    def depth_mm(self) -> np.ndarray:
        return decode_depth(self.msg)


@dataclass
class Outcome:
    """What became of one InstanceMasks message."""

    masks_seq: int
    message: targets_pb2.PickingTargets | None = None  # published targets (possibly empty)
    targets: list[Target] = field(default_factory=list)
    rejects: Counter[str] = field(default_factory=Counter)  # per instance, or the whole message with its count
    dropped: str | None = None  # reason the whole message yielded nothing
    joint_offset_ns: int = 0
    latency_s: float = 0.0


@dataclass
class _Pending:
    masks: perception_pb2.InstanceMasks
    received: float
    deadline: float


class LocaliserPipeline:
    """``clock``: the monotonic clock of the rate bound and the per-message budget (tests pass their own)."""

    def __init__(
        self,
        cfg: LocaliserConfig,
        kinematics: HandKinematics | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.cfg = cfg
        self.kinematics = kinematics or HandKinematics(cfg.urdf_path or None, cfg.hand_frame)
        self.t_hand_camera = cfg.localisation.hand_eye.t_hand_camera
        self._clock = clock
        self.frames: FrameCache[CachedFrame] = FrameCache(
            cfg.frame_cache_size,
            other_capacity=cfg.other_size_cache_size,
            max_rate_hz=cfg.max_frame_rate_hz,
            clock=clock,
        )
        self.joints = JointHistory(cfg.joint_history_size)
        self._pending: deque[_Pending] = deque()
        self._output_seq = 0
        self._window_ns = int(cfg.joint_window_s * 1e9)
        self.clock = ClockMonitor()  # frame stamps against the robot clock (joint states) at arrival

    # ---- inputs (Zenoh callback threads) -------------------------------------------------------------
    def add_frame(self, frame: AnyRgbdFrame) -> None:
        """Cache a frame's depth and intrinsics, or raise :class:`Rejected` with the reason it is not cached.

        Every check comes before the copy: the camera id, the configured camera size, the rate bound of frames of
        another size than the masks', the intrinsics and the size against them, the rate bound of the masks'
        size. A :class:`RgbdFrameView` (the service's subscriber) keeps a copy of its depth only, not the
        payload."""
        camera_id = self._camera_id(frame.camera_id)
        if self.cfg.camera_id != "*" and camera_id != self.cfg.camera_id:
            raise Rejected(WRONG_CAMERA, f"a frame of camera '{camera_id}' on the key of '{self.cfg.camera_id}'")
        size = (int(frame.width), int(frame.height))
        expected = self.cfg.expected_size
        if expected is not None and size != expected:
            raise Rejected(WRONG_SIZE, f"frame {size[0]}x{size[1]}, the camera's is {expected[0]}x{expected[1]}")
        # A frame of another size than the masks refer to is rate-bounded first, the cheapest refusal: a flood of
        # them costs little. A frame of the masks' size is validated first, so that invalid ones cannot spend the
        # tokens of the frames the masks come for.
        other, refused = self.frames.admit_other_size(camera_id, size)
        if refused is not None:
            raise Rejected(refused, f"frame of camera '{camera_id}' ({size[0]}x{size[1]}) not cached")
        try:
            cam = PinholeCamera.from_msg(frame.intrinsics)
        except CameraModelError as exc:
            raise Rejected(BAD_FRAME, str(exc)) from None
        if (cam.width, cam.height) != size:
            raise Rejected(WRONG_SIZE, f"intrinsics {cam.width}x{cam.height} != frame {size[0]}x{size[1]}")
        if not other:
            self._admit(camera_id, size)
        light: AnyRgbdFrame
        if isinstance(frame, RgbdFrameView):
            light = frame.without_rgb()  # only the depth is needed; do not hold frames' colour in memory
        else:
            light = camera_pb2.RgbdFrame()
            light.CopyFrom(frame)
            light.ClearField("rgb")
        self.frames.put(camera_id, frame.header.seq, frame.header.stamp_ns, CachedFrame(light, cam), size)
        self.clock.on_frame(frame.header.stamp_ns)

    def _camera_id(self, camera_id: str) -> str:
        """A frame's or a mask message's camera id; an empty one is the subscribed camera's."""
        return camera_id or (self.cfg.camera_id if self.cfg.camera_id != "*" else "")

    def _admit(self, camera_id: str, size: tuple[int, int]) -> None:
        refused = self.frames.admit(camera_id, size)
        if refused is not None:
            raise Rejected(refused, f"frame of camera '{camera_id}' ({size[0]}x{size[1]}) not cached")

    def add_joint_state(self, js: joint_pb2.JointState) -> None:
        if self.joints.add(js.header.stamp_ns, arm_positions(js)):
            # A replay played again or looping, or a restarted simulator: the old timeline is gone.
            log.warning("robot clock went back (joint state stamp %d): joint history restarted", js.header.stamp_ns)
            self.clock.reset()
        self.clock.on_joint_state(js.header.stamp_ns)

    # ---- mask messages -------------------------------------------------------------------------------
    def submit(self, masks: perception_pb2.InstanceMasks, now: float | None = None) -> list[Outcome]:
        now = self._clock() if now is None else now
        n = len(masks.instances)  # a count: nothing of the instances is read (or decoded) to refuse them
        if n > self.cfg.max_instances:
            log.debug("masks seq %d: %d instances > max_instances %d", masks.header.seq, n, self.cfg.max_instances)
            return [Outcome(masks.header.seq, rejects=Counter({TOO_MANY_INSTANCES: 1}), dropped=TOO_MANY_INSTANCES)]
        out: list[Outcome] = []
        while len(self._pending) >= self.cfg.max_pending:
            out.append(self._drop(self._pending.popleft(), PENDING_FULL, "", per_message=True))
        if masks.image_width and masks.image_height:
            # the size of the frames this camera's masks refer to: other sizes are cached apart (sync.FrameCache)
            self.frames.expect(self._camera_id(masks.camera_id), (int(masks.image_width), int(masks.image_height)))
        self._pending.append(_Pending(masks, now, now + self.cfg.pending_timeout_s))
        return out + self.poll(now)

    def poll(self, now: float | None = None) -> list[Outcome]:
        """Resolve every pending message that can be resolved now (in arrival order)."""
        now = self._clock() if now is None else now
        out: list[Outcome] = []
        keep: deque[_Pending] = deque()
        while self._pending:
            p = self._pending.popleft()
            outcome = self._try(p, now)
            if outcome is None:
                keep.append(p)
            else:
                out.append(outcome)
        self._pending = keep
        return out

    @property
    def pending(self) -> int:
        return len(self._pending)

    def _drop(self, p: _Pending, reason: str, detail: str = "", per_message: bool = False) -> Outcome:
        n = 1 if per_message else max(len(p.masks.instances), 1)
        log.debug("masks seq %d: %s %s", p.masks.header.seq, reason, detail)
        return Outcome(p.masks.header.seq, rejects=Counter({reason: n}), dropped=reason)

    def _try(self, p: _Pending, now: float) -> Outcome | None:
        final = now >= p.deadline
        hdr = p.masks.header
        status, frame = self.frames.get(self._camera_id(p.masks.camera_id), hdr.seq, hdr.stamp_ns)
        if status is Lookup.WAIT and not final:
            return None
        if frame is None:
            return self._drop(p, NO_FRAME, f"camera '{p.masks.camera_id}' seq {hdr.seq} stamp {hdr.stamp_ns}")
        jstatus, joint = self.joints.at(hdr.stamp_ns, self._window_ns, final=final)
        if jstatus is Lookup.WAIT:
            return None
        if joint is None:
            return self._drop(p, NO_JOINT_STATE, f"none within {self.cfg.joint_window_s} s of {hdr.stamp_ns}")
        # the budget counts from here: the work of this message, not its wait for the frame
        deadline = self._clock() + self.cfg.message_budget_s
        try:
            depth = frame.depth_mm()
        except DecodeError as exc:
            return self._drop(p, BAD_FRAME, str(exc))
        try:
            t_base_camera = self.kinematics.t_base_hand(joint.q) @ self.t_hand_camera
        except Rejected as exc:
            return self._drop(p, BAD_JOINT_STATE, exc.detail)
        try:
            targets, rejects = localise_masks(
                p.masks,
                depth,
                frame.camera,
                t_base_camera,
                self.cfg.localisation,
                self.cfg.max_targets,
                deadline=deadline,
                clock=self._clock,
            )
        except OverBudget as exc:
            log.debug("masks seq %d abandoned: %s", hdr.seq, exc)
            return self._drop(p, OVER_BUDGET, str(exc), per_message=True)
        msg = targets_msg(
            targets, hdr.stamp_ns, hdr.seq, self.cfg.robot_id, self.cfg.ttl_s, self._output_seq, t_base_camera
        )
        self._output_seq += 1
        return Outcome(hdr.seq, msg, targets, rejects, None, joint.offset_ns, now - p.received)
