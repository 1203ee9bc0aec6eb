"""Foxglove 3D views of harvest messages: the robot (link transforms, mesh-less model, URDF), the fruits
(estimated and true) and depth.

Pure functions of decoded messages, plus :class:`RobotView` which holds the link tree (Pinocchio, built at start).
- ``JointState`` -> ``foxglove.FrameTransforms``: every Panda link under its parent link (forward kinematics of
  the URDF), and the camera optical frame under ``panda_hand`` (the hand-eye transform);
- the robot drawn as a ``foxglove.SceneUpdate`` of primitives locked to the link frames, and the same drawing as
  a mesh-less URDF on a JSON channel (schema ``std_msgs/String``, ``{"data": urdf}``) for the URDF layer;
- ``PickingTargets`` -> ``foxglove.SceneUpdate``: per target the estimated fruit sphere (centre and radius), the
  picking point and the approach axis, coloured by occlusion level;
- ``GroundTruth`` (sim) -> ``foxglove.SceneUpdate``: the true fruits (ellipsoids) in one other colour;
- ``ViewDecision`` (a second look, ``experiment/views``) -> ``foxglove.SceneUpdate``: the expected fruit, every
  candidate camera as an arrow at the fruit coloured by its predicted exposure (grey: unreachable), the views
  taken with their occlusion, and the fused fruit;
- ``HarvesterProgress`` (``harvester/progress``) -> ``foxglove.SceneUpdate``: the harvester's fruit map, one sphere
  per fruit coloured by its status (picked, failed, pending, skipped), the current fruit ringed, and a text with
  the state, its reason and the counts;
- ``RgbdFrame`` -> ``foxglove.RawImage`` 16UC1 of the depth (millimetres, 0 = no data).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from harvest.v1 import arm_pb2, camera_pb2, harvester_pb2, joint_pb2, sim_pb2, targets_pb2, views_pb2
from harvest_core.frames import decode_depth
from harvest_core.joints import parse_joint_state
from harvest_core.occlusion import OcclusionLevel, occlusion_level
from harvest_core.robot import BASE_FRAME, HAND_FRAME, PAPER_RPY_RAD
from harvest_core.transforms import quat_xyzw_from_matrix, rpy_matrix, set_pose
from harvest_core.transforms import vec3 as _vec3

from .timestamps import timestamp

ROBOT_NAMESPACE = "robot"
TARGETS_NAMESPACE = "targets"
TRUTH_NAMESPACE = "truth"
VIEWS_NAMESPACE = "views"
HARVESTER_NAMESPACE = "harvester"
DEPTH_ENCODING = "16UC1"
PICKING_POINT_DIAMETER_M = 0.012
DEFAULT_FRUIT_RADIUS_M = 0.035  # drawn when the localiser gave no radius (fruit_radius_m = 0)
APPROACH_ARROW_M = 0.10
# Default approach axis: the paper's fixed TCP orientation, its z axis (the arm's default tcp_rpy_rad).
_PAPER_AXIS = rpy_matrix(*PAPER_RPY_RAD)[:, 2]
PAPER_APPROACH_AXIS: tuple[float, float, float] = (float(_PAPER_AXIS[0]), float(_PAPER_AXIS[1]), float(_PAPER_AXIS[2]))

ROBOT_COLOR = (0.85, 0.85, 0.88, 1.0)
CAMERA_COLOR = (0.1, 0.1, 0.1, 1.0)
TRUTH_COLOR = (0.2, 0.45, 1.0, 0.35)  # translucent blue: the simulator's fruits
LEVEL_COLORS = {  # estimated fruits by occlusion level: green (visible) to red (mostly hidden)
    OcclusionLevel.ZERO: (0.1, 0.8, 0.2),
    OcclusionLevel.LOW: (0.75, 0.85, 0.1),
    OcclusionLevel.MEDIUM: (1.0, 0.55, 0.0),
    OcclusionLevel.HIGH: (0.9, 0.1, 0.1),
}
UNKNOWN_LEVEL_COLOR = (0.6, 0.6, 0.6)
REFUSED_VIEW_COLOR = (0.5, 0.5, 0.5, 0.5)  # a candidate camera pose the arm cannot reach
EXPECTED_FRUIT_COLOR = (1.0, 1.0, 1.0, 0.25)
FUSED_FRUIT_COLOR = (1.0, 0.85, 0.1, 0.8)
VIEW_ARROW_M = 0.06
FRUIT_STATUS_COLORS = {  # the harvester's fruit map
    harvester_pb2.FRUIT_STATUS_PICKED: (0.1, 0.8, 0.2, 0.8),  # green: in the basket
    harvester_pb2.FRUIT_STATUS_FAILED: (0.9, 0.1, 0.1, 0.8),  # red: tried, not tried again
    harvester_pb2.FRUIT_STATUS_PENDING: (1.0, 0.85, 0.1, 0.7),  # yellow: seen, to be tried
    harvester_pb2.FRUIT_STATUS_SKIPPED: (0.6, 0.6, 0.6, 0.5),  # grey: left at the end of the run
}
CURRENT_FRUIT_COLOR = (0.2, 0.9, 1.0, 0.9)
FRUIT_ALPHA = 0.55


def rgba(c: tuple[float, ...], alpha: float | None = None) -> Color:
    return Color(r=c[0], g=c[1], b=c[2], a=alpha if alpha is not None else (c[3] if len(c) > 3 else 1.0))


def level_color(occlusion_estimate: float) -> tuple[float, float, float]:
    """Colour of an occlusion estimate (0..1; negative: unknown)."""
    if occlusion_estimate < 0:
        return UNKNOWN_LEVEL_COLOR
    return LEVEL_COLORS[occlusion_level(occlusion_estimate)]


def _set_position(pose, p) -> None:
    pose.position.x, pose.position.y, pose.position.z = float(p[0]), float(p[1]), float(p[2])
    pose.orientation.w = 1.0


def _x_to(direction: np.ndarray) -> np.ndarray:
    """A rotation whose x axis is ``direction``: Foxglove arrows point along their pose's +x."""
    x = np.asarray(direction, dtype=float)
    x = x / np.linalg.norm(x)
    helper = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    y = np.cross(helper, x)
    y /= np.linalg.norm(y)
    return np.column_stack([x, y, np.cross(x, y)])


@dataclass(frozen=True)
class JsonMessage:
    """A JSON-encoded message with its JSON schema (for the channels no Foxglove protobuf schema covers)."""

    schema_name: str
    schema: dict[str, Any]
    data: dict[str, Any]

    def encode(self) -> bytes:
        return json.dumps(self.data).encode()

    def schema_bytes(self) -> bytes:
        return json.dumps(self.schema).encode()


ROBOT_DESCRIPTION_SCHEMA = "std_msgs/String"  # what the URDF layer reads a description from
_STRING_SCHEMA = {"type": "object", "properties": {"data": {"type": "string"}}, "required": ["data"]}


# ---- the robot -------------------------------------------------------------------------------------------------
class RobotView:
    """Link transforms and the drawing of the Panda for every joint state. Builds the link tree (Pinocchio) when
    constructed: at service start."""

    def __init__(self, t_hand_camera: np.ndarray, camera_frame: str, urdf_path: str | None = None) -> None:
        from harvest_core.robot_links import PandaLinkTree

        self.tree = PandaLinkTree(urdf_path)
        self.t_hand_camera = np.asarray(t_hand_camera, dtype=float)
        self.camera_frame = camera_frame
        self._shapes = self.tree.shapes()

    def transforms(self, js: joint_pb2.JointState) -> FrameTransforms:
        """The whole link tree at this joint state, plus ``panda_hand -> camera``."""
        arm = parse_joint_state(js)
        ts = timestamp(js.header.stamp_ns)
        out = FrameTransforms()
        for parent, child, t in self.tree.tree_transforms(arm.position_rad, arm.gripper_width_m):
            tf = out.transforms.add(timestamp=ts, parent_frame_id=parent, child_frame_id=child)
            _set_tf(tf, t)
        tf = out.transforms.add(timestamp=ts, parent_frame_id=HAND_FRAME, child_frame_id=self.camera_frame)
        _set_tf(tf, self.t_hand_camera)
        return out

    def model_scene(self, stamp_ns: int) -> SceneUpdate:
        """The mesh-less arm: one entity per link, locked to its frame (so it moves with the transforms)."""
        ts = timestamp(stamp_ns)
        out = SceneUpdate()
        entities: dict[str, Any] = {}
        for s in self._shapes:
            ent = entities.get(s.link)
            if ent is None:
                ent = entities[s.link] = out.entities.add(
                    timestamp=ts, frame_id=s.link, id=f"{ROBOT_NAMESPACE}/{s.link}", frame_locked=True
                )
            prim = {"cylinder": ent.cylinders, "sphere": ent.spheres, "box": ent.cubes}[s.kind].add()
            set_pose(prim.pose, s.pose)
            prim.size.x, prim.size.y, prim.size.z = s.size_m
            prim.color.CopyFrom(rgba(ROBOT_COLOR))
            if s.kind == "cylinder":
                prim.bottom_scale = prim.top_scale = 1.0
        cam = out.entities.add(
            timestamp=ts, frame_id=self.camera_frame, id=f"{ROBOT_NAMESPACE}/camera", frame_locked=True
        )
        box = cam.cubes.add()  # a small body behind the optical centre, looking along +z
        box.pose.position.z, box.pose.orientation.w = -0.015, 1.0
        box.size.x, box.size.y, box.size.z = 0.09, 0.025, 0.03
        box.color.CopyFrom(rgba(CAMERA_COLOR))
        return out

    def description(self) -> JsonMessage:
        return JsonMessage(ROBOT_DESCRIPTION_SCHEMA, _STRING_SCHEMA, {"data": self.tree.meshless_urdf()})


def _set_tf(tf, t: np.ndarray) -> None:
    tf.translation.x, tf.translation.y, tf.translation.z = (float(v) for v in t[:3, 3])
    tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w = quat_xyzw_from_matrix(t[:3, :3])


# ---- fruits ----------------------------------------------------------------------------------------------------
def targets_scene(
    targets: targets_pb2.PickingTargets, approach_axis_base: tuple[float, float, float] = PAPER_APPROACH_AXIS
) -> SceneUpdate:
    """Per target: the estimated fruit (sphere at the centre, the estimated radius), the picking point and the
    approach axis ending at it; colour = occlusion level. Replaces the previous targets; each lives its TTL."""
    ts = timestamp(targets.header.stamp_ns)
    base = targets.header.frame_id or BASE_FRAME
    out = SceneUpdate()
    out.deletions.add(timestamp=ts, type=SceneEntityDeletion.ALL)
    axis = np.asarray(approach_axis_base, dtype=float)
    axis = axis / np.linalg.norm(axis)
    for rank, t in enumerate(targets.targets):
        ent = out.entities.add(timestamp=ts, frame_id=base, id=f"{TARGETS_NAMESPACE}/{t.instance_id}")
        ent.lifetime.FromNanoseconds(int(targets.ttl_ns))
        ent.metadata.add(key="occlusion_estimate", value=f"{t.occlusion_estimate:.3f}")
        ent.metadata.add(key="rank", value=str(rank))
        color = level_color(t.occlusion_estimate)
        point = np.array([t.point_base_m.x, t.point_base_m.y, t.point_base_m.z])
        if t.fruit_radius_m > 0:
            centre, radius = np.array([t.centre_base_m.x, t.centre_base_m.y, t.centre_base_m.z]), t.fruit_radius_m
        else:  # no size estimate: a nominal fruit behind the picking point
            radius = DEFAULT_FRUIT_RADIUS_M
            centre = point + axis * radius
        fruit = ent.spheres.add(color=rgba(color, FRUIT_ALPHA))
        _set_position(fruit.pose, centre)
        fruit.size.x = fruit.size.y = fruit.size.z = 2.0 * float(radius)
        pick = ent.spheres.add(color=rgba(color, 1.0))
        _set_position(pick.pose, point)
        pick.size.x = pick.size.y = pick.size.z = PICKING_POINT_DIAMETER_M
        arrow = ent.arrows.add(
            shaft_length=0.8 * APPROACH_ARROW_M, shaft_diameter=0.006, head_length=0.2 * APPROACH_ARROW_M,
            head_diameter=0.015, color=rgba(color, 1.0),
        )  # fmt: skip
        start = np.eye(4)
        start[:3, :3], start[:3, 3] = _x_to(axis), point - axis * APPROACH_ARROW_M
        set_pose(arrow.pose, start)
        label = ent.texts.add(
            billboard=True, font_size=14.0, scale_invariant=True, color=rgba((1.0, 1.0, 1.0, 1.0)),
            text=f"#{t.instance_id} occ {t.occlusion_estimate:.2f} q {t.quality:.2f}",
        )  # fmt: skip
        _set_position(label.pose, centre + np.array([0.0, 0.0, radius + 0.02]))
    return out


def truth_scene(gt: sim_pb2.GroundTruth) -> SceneUpdate:
    """The simulator's fruits as ellipsoids (their semi-axes) in the truth colour, replacing the previous ones."""
    ts = timestamp(gt.header.stamp_ns)
    base = gt.header.frame_id or BASE_FRAME
    out = SceneUpdate()
    out.deletions.add(timestamp=ts, type=SceneEntityDeletion.ALL)
    for f in gt.fruits:
        ent = out.entities.add(timestamp=ts, frame_id=base, id=f"{TRUTH_NAMESPACE}/{f.fruit_id}")
        ent.metadata.add(key="attached", value=str(f.attached).lower())
        ent.metadata.add(key="in_basket", value=str(f.in_basket).lower())
        s = ent.spheres.add(color=rgba(TRUTH_COLOR))
        s.pose.position.x, s.pose.position.y, s.pose.position.z = (
            f.pose_base.position.x, f.pose_base.position.y, f.pose_base.position.z,
        )  # fmt: skip
        o = f.pose_base.orientation
        s.pose.orientation.x, s.pose.orientation.y, s.pose.orientation.z, s.pose.orientation.w = o.x, o.y, o.z, o.w
        s.size.x, s.size.y, s.size.z = 2 * f.radii_m.x, 2 * f.radii_m.y, 2 * f.radii_m.z
    return out


def exposure_color(exposure: float, alpha: float = 1.0) -> Color:
    """Red (the fruit hidden from there) to green (in full view); grey when not scored (negative)."""
    if exposure < 0:
        return rgba(UNKNOWN_LEVEL_COLOR, alpha)
    e = min(max(float(exposure), 0.0), 1.0)
    return Color(r=1.0 - e, g=0.25 + 0.65 * e, b=0.1, a=alpha)


def _arrow_at(ent, start: np.ndarray, end: np.ndarray, color: Color, diameter: float) -> None:
    d = end - start
    n = float(np.linalg.norm(d))
    if n < 1e-6:
        return
    length = min(VIEW_ARROW_M, n)
    arrow = ent.arrows.add(
        shaft_length=0.7 * length, shaft_diameter=diameter, head_length=0.3 * length, head_diameter=2.5 * diameter,
        color=color,
    )  # fmt: skip
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = _x_to(d), start
    set_pose(arrow.pose, pose)


def views_scene(msg: views_pb2.ViewDecision) -> SceneUpdate:
    """A second look in 3D, one entity per trial (``views/<trial>``, replaced by the trial's next message): the
    expected fruit (white), each candidate camera as a short arrow towards it coloured by predicted exposure
    (thin, grey when the arm cannot reach it; thick when chosen), each view taken as a line of sight to the
    fruit it saw with its occlusion, and the fused fruit (yellow) with the view it came from."""
    ts = timestamp(msg.header.stamp_ns)
    base = msg.header.frame_id or BASE_FRAME
    out = SceneUpdate()
    ent = out.entities.add(timestamp=ts, frame_id=base, id=f"{VIEWS_NAMESPACE}/{msg.trial}")
    ent.metadata.add(key="phase", value=views_pb2.ViewPhase.Name(msg.phase))
    ent.metadata.add(key="reason", value=msg.reason)
    centre, radius = _vec3(msg.expected_centre_base_m), float(msg.expected_radius_m) or DEFAULT_FRUIT_RADIUS_M
    fruit = ent.spheres.add(color=rgba(EXPECTED_FRUIT_COLOR))
    _set_position(fruit.pose, centre)
    fruit.size.x = fruit.size.y = fruit.size.z = 2.0 * radius
    for c in msg.candidates:
        cam = _vec3(c.camera_pose_base.position)
        if c.refused:
            color, diameter = rgba(REFUSED_VIEW_COLOR), 0.003
        else:
            color, diameter = exposure_color(c.predicted_exposure), 0.008 if c.chosen else 0.004
        _arrow_at(ent, cam, centre, color, diameter)
    for v in msg.views:
        if not v.HasField("camera_pose_base"):
            continue
        cam = _vec3(v.camera_pose_base.position)
        seen = v.HasField("centre_base_m") and v.radius_m > 0
        end = _vec3(v.centre_base_m) if seen else centre
        line = ent.lines.add(type=LinePrimitive.LINE_STRIP, thickness=2.0 if seen else 1.0, scale_invariant=True)
        line.pose.orientation.w = 1.0
        line.color.CopyFrom(level_color_rgba(v.occlusion_estimate, 0.9) if seen else rgba(REFUSED_VIEW_COLOR))
        for p in (cam, end):
            line.points.add(x=float(p[0]), y=float(p[1]), z=float(p[2]))
        occ = f"occ {v.occlusion_estimate:.2f}" if v.occlusion_estimate >= 0 else v.outcome
        truth = f" (sim {v.true_occlusion:.2f})" if v.true_occlusion >= 0 else ""
        label = ent.texts.add(
            billboard=True, font_size=12.0, scale_invariant=True, color=rgba((1.0, 1.0, 1.0, 1.0)),
            text=f"view {v.view}: {occ}{truth}",
        )  # fmt: skip
        _set_position(label.pose, cam + np.array([0.0, 0.0, 0.02]))
    if msg.fused:
        fused = ent.spheres.add(color=rgba(FUSED_FRUIT_COLOR))
        _set_position(fused.pose, _vec3(msg.fused_centre_base_m))
        fused.size.x = fused.size.y = fused.size.z = 2.0 * float(msg.fused_radius_m or radius)
    phase = "planned" if msg.phase == views_pb2.VIEW_PHASE_PLANNED else "done"
    if msg.phase == views_pb2.VIEW_PHASE_PLANNED:
        summary = f"{sum(c.chosen for c in msg.candidates)} of {len(msg.candidates)} views chosen"
    elif msg.fused:
        summary = f"target from view {msg.source_view}, fused {list(msg.fused_views)}"
    else:
        summary = "no view saw the fruit"
    title = ent.texts.add(
        billboard=True, font_size=14.0, scale_invariant=True, color=rgba((1.0, 1.0, 0.6, 1.0)),
        text=f"trial {msg.trial} look ({msg.reason}, {phase}): {summary}",
    )  # fmt: skip
    _set_position(title.pose, centre + np.array([0.0, 0.0, radius + 0.05]))
    return out


def level_color_rgba(occlusion_estimate: float, alpha: float = 1.0) -> Color:
    return rgba(level_color(occlusion_estimate), alpha)


# ---- depth -----------------------------------------------------------------------------------------------------
def depth_image(frame: camera_pb2.RgbdFrame) -> RawImage:
    """The depth as Foxglove ``16UC1`` (little-endian uint16 millimetres, 0 = no data)."""
    depth = decode_depth(frame)
    h, w = depth.shape
    return RawImage(
        timestamp=timestamp(frame.header.stamp_ns),
        frame_id=frame.header.frame_id,
        width=w,
        height=h,
        encoding=DEPTH_ENCODING,
        step=2 * w,
        data=depth.astype("<u2", copy=False).tobytes(),
    )


def _status_name(status: int) -> str:
    try:
        return harvester_pb2.FruitStatus.Name(status).removeprefix("FRUIT_STATUS_").lower()
    except ValueError:
        return f"status {status}"


def harvester_scene(msg: harvester_pb2.HarvesterProgress) -> SceneUpdate:
    """The harvester's fruit map in 3D, one entity (``harvester/map``) replaced by each progress message: each
    fruit a sphere at its base-frame position coloured by status (picked green, failed red, pending yellow,
    skipped grey) with a label (id, status, views, occlusion; a failure's reason), the current fruit ringed in
    cyan, and a title with the state, its reason and the counts."""
    ts = timestamp(msg.header.stamp_ns)
    base = msg.header.frame_id or BASE_FRAME
    out = SceneUpdate()
    ent = out.entities.add(timestamp=ts, frame_id=base, id=f"{HARVESTER_NAMESPACE}/map")
    state = harvester_pb2.HarvesterState.Name(msg.state).removeprefix("HARVESTER_STATE_").lower()
    ent.metadata.add(key="state", value=state)
    ent.metadata.add(key="reason", value=msg.reason)
    ent.metadata.add(key="run_id", value=str(msg.run_id))
    centres = []
    for f in msg.fruits:
        centre = _vec3(f.position_base_m)
        if not np.all(np.isfinite(centre)):
            continue
        centres.append(centre)
        radius = float(f.radius_m) if f.radius_m > 0 else DEFAULT_FRUIT_RADIUS_M
        sphere = ent.spheres.add(color=rgba(FRUIT_STATUS_COLORS.get(f.status, UNKNOWN_LEVEL_COLOR + (0.5,))))
        _set_position(sphere.pose, centre)
        sphere.size.x = sphere.size.y = sphere.size.z = 2.0 * radius
        text = f"#{f.fruit_id} {_status_name(f.status)}"
        if f.status == harvester_pb2.FRUIT_STATUS_FAILED and f.failure:
            text += f" ({arm_pb2.FailureReason.Name(f.failure).removeprefix('FAILURE_').lower()})"
        elif f.detail and f.status == harvester_pb2.FRUIT_STATUS_SKIPPED:
            text += f" ({f.detail})"
        occ = f", occ {f.occlusion_estimate:.2f}" if f.occlusion_estimate >= 0 else ""
        label = ent.texts.add(
            billboard=True, font_size=11.0, scale_invariant=True, color=rgba((1.0, 1.0, 1.0, 1.0)),
            text=f"{text}, {f.views} views{occ}",
        )  # fmt: skip
        _set_position(label.pose, centre + np.array([0.0, 0.0, radius + 0.015]))
    if msg.HasField("current") and msg.current.fruit_id:
        centre = _vec3(msg.current.position_base_m)
        if np.all(np.isfinite(centre)):
            radius = float(msg.current.radius_m) if msg.current.radius_m > 0 else DEFAULT_FRUIT_RADIUS_M
            ring = ent.spheres.add(color=rgba(CURRENT_FRUIT_COLOR, 0.25))
            _set_position(ring.pose, centre)
            ring.size.x = ring.size.y = ring.size.z = 2.0 * radius + 0.03
    counts = f"picked {msg.picked}, failed {msg.failed}, pending {msg.pending}, skipped {msg.skipped}"
    rate = f", {msg.fruits_per_minute:.2f} fruits/min" if msg.fruits_per_minute > 0 else ""
    where = np.mean(centres, axis=0) + np.array([0.0, 0.0, 0.15]) if centres else np.array([0.4, 0.0, 0.9])
    title = ent.texts.add(
        billboard=True, font_size=14.0, scale_invariant=True, color=rgba((1.0, 1.0, 0.6, 1.0)),
        text=f"harvester {state} ({msg.reason}): {counts}{rate}",
    )  # fmt: skip
    _set_position(title.pose, where)
    return out
