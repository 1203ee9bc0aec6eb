"""Foxglove-native messages derived from harvest messages, so a recording (or `harvest foxglove`, live) opens
meaningfully in Foxglove. :class:`FoxgloveDeriver` is the one conversion both use.

Pure functions of decoded messages (no Zenoh, no files):
- ``RgbdFrame`` -> ``foxglove.CompressedImage`` (the JPEG/PNG as sent, or rgb8 encoded to JPEG),
  ``foxglove.CameraCalibration`` from the intrinsics and the depth as ``foxglove.RawImage`` 16UC1;
- ``InstanceMasks`` (perception, or the simulator's ``sim/masks``) -> ``foxglove.ImageAnnotations``: each amodal
  mask's outline (OpenCV contours) with a translucent fill, and a label;
- ``PickingTargets`` -> ``foxglove.ImageAnnotations`` (picking pixels), ``foxglove.FrameTransforms`` (each target
  in the base frame; the camera from ``camera_pose_base`` while no joint states give it) and a
  ``foxglove.SceneUpdate`` of fruit spheres, picking points and approach axes (:mod:`.foxglove_scene`);
- ``JointState`` -> ``foxglove.FrameTransforms`` of the whole link tree and the camera (forward kinematics and
  the hand-eye transform), with the arm drawing and its URDF once a second;
- ``GroundTruth`` (``sim/truth``) -> ``foxglove.SceneUpdate`` of the true fruits;
- ``ViewDecision`` (``experiment/views``, a second look before the pick) -> ``foxglove.SceneUpdate`` of the
  candidate and taken views and the fused fruit;
- ``HarvesterProgress`` (``harvester/progress``) -> ``foxglove.SceneUpdate`` of the harvester's fruit map (picked,
  failed, pending, skipped) with its state and counts.

Everything carries the source message's stamp, so Foxglove pairs annotations with their image and interpolates
the transforms at the image's capture time.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import cv2
import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from google.protobuf.message import Message

from harvest.v1 import camera_pb2, perception_pb2, targets_pb2
from harvest_core.frames import decode_rgb
from harvest_core.masks import decode_crop
from harvest_core.robot import T_HAND_CAMERA, RobotModelError
from harvest_core.transforms import quat_xyzw_from_matrix

from .constants import (
    DEFAULT_JPEG_QUALITY,
    FOXGLOVE_ANNOTATIONS,
    FOXGLOVE_CALIBRATION,
    FOXGLOVE_DEPTH,
    FOXGLOVE_IMAGE,
    FOXGLOVE_ROBOT,
    FOXGLOVE_ROBOT_DESCRIPTION,
    FOXGLOVE_SCENE,
    FOXGLOVE_TF,
)
from .foxglove_scene import (
    PAPER_APPROACH_AXIS,
    JsonMessage,
    RobotView,
    depth_image,
    harvester_scene,
    targets_scene,
    truth_scene,
    views_scene,
)
from .timestamps import timestamp

log = logging.getLogger(__name__)

DEFAULT_CAMERA_FRAME = "wrist_optical"  # the default camera's (harvest_core.frames: "<camera_id>_optical")
DEFAULT_BASE_FRAME = "base"
TARGET_FRAME_PREFIX = "target_"
PICKING_POINT_DIAMETER_PX = 10.0
OUTLINE_THICKNESS_PX = 2.0
LABEL_FONT_PX = 12.0
MASK_FILL_ALPHA = 0.35  # translucent: the fruit stays visible under its mask
KABSCH_MIN_POINTS = 3
KABSCH_MAX_RESIDUAL_M = 1e-3  # a camera pose that does not explain the targets to 1 mm is not published

# Tableau-10: distinguishable outline colours per instance id.
_PALETTE = [
    (0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16), (0.58, 0.4, 0.74),
    (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5), (0.74, 0.74, 0.13), (0.09, 0.75, 0.81),
]  # fmt: skip
_WHITE = Color(r=1.0, g=1.0, b=1.0, a=1.0)
_SHADOW = Color(r=0.0, g=0.0, b=0.0, a=0.6)


def color_for(instance_id: int, alpha: float = 1.0) -> Color:
    r, g, b = _PALETTE[instance_id % len(_PALETTE)]
    return Color(r=r, g=g, b=b, a=alpha)


# ---- camera ------------------------------------------------------------------------------------------------
def compressed_image(frame: camera_pb2.RgbdFrame, jpeg_quality: int = DEFAULT_JPEG_QUALITY) -> CompressedImage:
    """The frame's RGB as a Foxglove image: JPEG/PNG payloads pass through, raw rgb8 is JPEG-encoded."""
    out = CompressedImage(timestamp=timestamp(frame.header.stamp_ns), frame_id=frame.header.frame_id)
    if frame.rgb_encoding == camera_pb2.RGB_ENCODING_JPEG:
        out.format, out.data = "jpeg", frame.rgb
    elif frame.rgb_encoding == camera_pb2.RGB_ENCODING_PNG:
        out.format, out.data = "png", frame.rgb
    else:
        bgr = cv2.cvtColor(decode_rgb(frame), cv2.COLOR_RGB2BGR)
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
        if not ok:
            raise ValueError("JPEG encoding failed")
        out.format, out.data = "jpeg", buf.tobytes()
    return out


def camera_calibration(frame: camera_pb2.RgbdFrame) -> CameraCalibration:
    intr = frame.intrinsics
    fx, fy, cx, cy = intr.fx, intr.fy, intr.cx, intr.cy
    cal = CameraCalibration(
        timestamp=timestamp(frame.header.stamp_ns),
        frame_id=frame.header.frame_id,
        width=intr.width or frame.width,
        height=intr.height or frame.height,
        distortion_model="plumb_bob" if intr.distortion else "",
    )
    cal.D.extend(intr.distortion)
    cal.K.extend([fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0])
    cal.R.extend([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
    cal.P.extend([fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0])
    return cal


# ---- masks ---------------------------------------------------------------------------------------------------
def mask_outlines(mask_crop: np.ndarray, x0: int, y0: int) -> list[np.ndarray]:
    """Outer contours of a boolean crop, as Nx2 float arrays of full-frame pixel coordinates."""
    if mask_crop.size == 0 or not mask_crop.any():
        return []
    contours, _ = cv2.findContours(mask_crop.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return [c.reshape(-1, 2).astype(np.float64) + (x0, y0) for c in contours if len(c) >= 1]


def mask_annotations(masks: perception_pb2.InstanceMasks) -> ImageAnnotations:
    """Amodal masks as translucent filled outlines (line loops) and ``#id score`` labels of every instance."""
    ts = timestamp(masks.header.stamp_ns)
    ann = ImageAnnotations()
    for inst in masks.instances:
        m = inst.amodal_mask
        try:
            crop = decode_crop(m)
        except Exception as exc:  # one bad mask costs its outline, not the frame's annotations
            log.debug("instance %d: undecodable amodal mask: %s", inst.instance_id, exc)
            continue
        for contour in mask_outlines(crop, m.x, m.y):
            pa = ann.points.add(
                timestamp=ts,
                type=PointsAnnotation.LINE_LOOP if len(contour) > 2 else PointsAnnotation.POINTS,
                outline_color=color_for(inst.instance_id),
                fill_color=color_for(inst.instance_id, MASK_FILL_ALPHA),
                thickness=OUTLINE_THICKNESS_PX,
            )
            for u, v in contour:
                pa.points.add(x=float(u), y=float(v))
        label = ann.texts.add(
            timestamp=ts, text=f"#{inst.instance_id} {inst.score:.2f}", font_size=LABEL_FONT_PX,
            text_color=_WHITE, background_color=_SHADOW,
        )  # fmt: skip
        label.position.x, label.position.y = float(inst.box.x_min), max(float(inst.box.y_min) - LABEL_FONT_PX, 0.0)
    return ann


# ---- targets -------------------------------------------------------------------------------------------------
def picking_annotations(targets: targets_pb2.PickingTargets) -> ImageAnnotations:
    """A circle at every picking pixel (best target first, drawn thicker) and its quality."""
    ts = timestamp(targets.header.stamp_ns)
    ann = ImageAnnotations()
    for rank, t in enumerate(targets.targets):
        c = ann.circles.add(
            timestamp=ts, diameter=PICKING_POINT_DIAMETER_PX, thickness=3.0 if rank == 0 else 1.5,
            outline_color=color_for(t.instance_id), fill_color=color_for(t.instance_id, 0.4),
        )  # fmt: skip
        c.position.x, c.position.y = t.picking_pixel.u, t.picking_pixel.v
        txt = ann.texts.add(
            timestamp=ts, text=f"#{t.instance_id} q={t.quality:.2f} {t.depth_m:.3f} m", font_size=LABEL_FONT_PX,
            text_color=_WHITE, background_color=_SHADOW,
        )  # fmt: skip
        txt.position.x, txt.position.y = t.picking_pixel.u + PICKING_POINT_DIAMETER_PX, t.picking_pixel.v
    return ann


def rigid_transform(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Kabsch: (R, t, max residual) with dst ~ R @ src + t, for Nx3 point sets (N >= 3)."""
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    h = (src - cs).T @ (dst - cd)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    t = cd - r @ cs
    residual = float(np.max(np.linalg.norm((src @ r.T + t) - dst, axis=1)))
    return r, t, residual


def target_transforms(targets: targets_pb2.PickingTargets, camera_frame: str = DEFAULT_CAMERA_FRAME) -> FrameTransforms:
    """Each target as a frame under the base frame; the camera under the base frame from the message's
    ``camera_pose_base`` (recordings before 0.2.0: when >= 3 targets fix it).

    The localiser gives every target in both frames (point_base = t_base_camera @ point_camera), so three
    non-collinear targets determine t_base_camera; it is published only if it explains them to 1 mm.
    """
    ts = timestamp(targets.header.stamp_ns)
    base = targets.header.frame_id or DEFAULT_BASE_FRAME
    out = FrameTransforms()
    for t in targets.targets:
        tf = out.transforms.add(
            timestamp=ts, parent_frame_id=base, child_frame_id=f"{TARGET_FRAME_PREFIX}{t.instance_id}"
        )
        tf.translation.x, tf.translation.y, tf.translation.z = t.point_base_m.x, t.point_base_m.y, t.point_base_m.z
        tf.rotation.w = 1.0
    if targets.HasField("camera_pose_base"):  # since 0.2.0 the localiser says where the camera was
        pose = targets.camera_pose_base
        tf = out.transforms.add(timestamp=ts, parent_frame_id=base, child_frame_id=camera_frame)
        tf.translation.x, tf.translation.y, tf.translation.z = pose.position.x, pose.position.y, pose.position.z
        o = pose.orientation
        tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w = o.x, o.y, o.z, o.w
    elif len(targets.targets) >= KABSCH_MIN_POINTS:  # older recordings: fit it from >= 3 targets
        cam = np.array([[t.point_camera_m.x, t.point_camera_m.y, t.point_camera_m.z] for t in targets.targets])
        bas = np.array([[t.point_base_m.x, t.point_base_m.y, t.point_base_m.z] for t in targets.targets])
        if np.linalg.matrix_rank(cam - cam.mean(axis=0), tol=1e-6) >= 2:
            r, p, residual = rigid_transform(cam, bas)
            if residual <= KABSCH_MAX_RESIDUAL_M:
                tf = out.transforms.add(timestamp=ts, parent_frame_id=base, child_frame_id=camera_frame)
                tf.translation.x, tf.translation.y, tf.translation.z = (float(v) for v in p)
                q = quat_xyzw_from_matrix(r)
                tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w = q
    return out


# ---- dispatcher ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Derived:
    topic: str
    message: Message | JsonMessage
    publish_time_ns: int


@dataclass(frozen=True)
class DeriverOptions:
    """What to derive. ``robot`` needs Pinocchio and the Panda URDF (the ``kinematics`` extra); without them the
    link transforms and the arm drawing are skipped with one warning."""

    jpeg_quality: int = DEFAULT_JPEG_QUALITY
    depth: bool = True
    robot: bool = True
    t_hand_camera: np.ndarray = field(default_factory=lambda: T_HAND_CAMERA.copy())
    camera_frame: str = DEFAULT_CAMERA_FRAME
    approach_axis_base: tuple[float, float, float] = PAPER_APPROACH_AXIS
    static_period_ns: int = 1_000_000_000  # the arm drawing and URDF again this often: a late viewer gets them


class FoxgloveDeriver:
    """Turns a decoded harvest message into the Foxglove messages derived from it. One instance per recording or
    live bridge: it remembers the camera frame, whether link transforms are flowing, and when the static robot
    messages went out."""

    STREAMS = ("rgbd", "masks", "sim_masks", "targets", "joint_state", "sim_truth", "views", "harvester_progress")

    def __init__(self, options: DeriverOptions | int | None = None) -> None:
        if isinstance(options, int):  # the jpeg quality alone (older callers)
            options = DeriverOptions(jpeg_quality=options)
        self.options = options or DeriverOptions()
        self.jpeg_quality = self.options.jpeg_quality
        self.camera_frame = self.options.camera_frame
        self.robot: RobotView | None = None
        if self.options.robot:
            try:
                self.robot = RobotView(self.options.t_hand_camera, self.camera_frame)
            except (ImportError, RobotModelError) as exc:  # installed without Pinocchio / the Panda URDF
                log.warning("no link transforms or arm drawing (%s): pip install 'harvest-record[kinematics]'", exc)
        self._joint_tf = False
        self._last_static_ns: int | None = None

    def derive(self, topic: str, stream_name: str, message: Message) -> list[Derived]:
        stamp = message.header.stamp_ns
        if stream_name == "rgbd":
            if message.header.frame_id:
                self.camera_frame = message.header.frame_id
                if self.robot is not None:
                    self.robot.camera_frame = self.camera_frame
            out = [
                Derived(f"{topic}/{FOXGLOVE_IMAGE}", compressed_image(message, self.jpeg_quality), stamp),
                Derived(f"{topic}/{FOXGLOVE_CALIBRATION}", camera_calibration(message), stamp),
            ]
            if self.options.depth and message.depth:
                out.append(Derived(f"{topic}/{FOXGLOVE_DEPTH}", depth_image(message), stamp))
            return out
        if stream_name in ("masks", "sim_masks"):  # the model's masks, or the simulator's true ones
            return [Derived(f"{topic}/{FOXGLOVE_ANNOTATIONS}", mask_annotations(message), stamp)]
        if stream_name == "targets":
            tf = target_transforms(message, self.camera_frame)
            if self._joint_tf:  # the camera frame belongs to the link tree (one parent per frame)
                keep = [t for t in tf.transforms if t.child_frame_id != self.camera_frame]
                del tf.transforms[:]
                tf.transforms.extend(keep)
            return [
                Derived(f"{topic}/{FOXGLOVE_ANNOTATIONS}", picking_annotations(message), stamp),
                Derived(f"{topic}/{FOXGLOVE_TF}", tf, stamp),
                Derived(f"{topic}/{FOXGLOVE_SCENE}", targets_scene(message, self.options.approach_axis_base), stamp),
            ]
        if stream_name == "joint_state" and self.robot is not None:
            out = [Derived(f"{topic}/{FOXGLOVE_TF}", self.robot.transforms(message), stamp)]
            self._joint_tf = True
            last = self._last_static_ns
            if last is None or not 0 <= stamp - last < self.options.static_period_ns:
                self._last_static_ns = stamp
                out.append(Derived(f"{topic}/{FOXGLOVE_ROBOT}", self.robot.model_scene(stamp), stamp))
                out.append(Derived(f"{topic}/{FOXGLOVE_ROBOT_DESCRIPTION}", self.robot.description(), stamp))
            return out
        if stream_name == "sim_truth":
            return [Derived(f"{topic}/{FOXGLOVE_SCENE}", truth_scene(message), stamp)]
        if stream_name == "views":
            return [Derived(f"{topic}/{FOXGLOVE_SCENE}", views_scene(message), stamp)]
        if stream_name == "harvester_progress":
            return [Derived(f"{topic}/{FOXGLOVE_SCENE}", harvester_scene(message), stamp)]
        return []
