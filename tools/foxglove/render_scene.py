"""Draw what Foxglove's 3D and image panels show for one instant of a recording, from the recorded Foxglove
messages only (we cannot run Foxglove here): the arm (the ``.../joint_state/foxglove/robot`` primitives placed by
the ``.../joint_state/foxglove/tf`` link tree), the camera frame and its view frustum, the estimated fruit spheres,
picking points and approach axes (``.../localiser/targets/foxglove/scene``), the simulator's true fruits
(``.../sim/truth/foxglove/scene``), and beside it the camera image with the mask and picking-point annotations.

    python tools/foxglove/render_scene.py RECORDING.mcap -o docs/foxglove_scene.png [--at-target N] [--views]

The instant is the N-th targets scene with at least one target (default: the first); with ``--views`` (a run with
``--views N``) it is the N-th finished second look (``.../experiment/views/foxglove/scene``, phase DONE), drawn
too: the candidate camera poses by predicted exposure, the views taken and the fused fruit. Every other channel is
taken at its latest message at or before the instant (Foxglove's own rule for a seek), transforms at the latest
link tree.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration  # noqa: E402
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage  # noqa: E402
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms  # noqa: E402
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations  # noqa: E402
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate  # noqa: E402

from harvest_core.transforms import transform_from  # noqa: E402
from harvest_record import reader  # noqa: E402

log = logging.getLogger("render_scene")
TYPES = {
    "foxglove.FrameTransforms": FrameTransforms,
    "foxglove.SceneUpdate": SceneUpdate,
    "foxglove.CompressedImage": CompressedImage,
    "foxglove.ImageAnnotations": ImageAnnotations,
    "foxglove.CameraCalibration": CameraCalibration,
}
FRUSTUM_M = 0.25  # drawn depth of the camera's view frustum
ROOT = "panda_link0"


def _pose(p) -> np.ndarray:
    o = p.orientation
    q = (o.x, o.y, o.z, o.w) if (o.x, o.y, o.z, o.w) != (0, 0, 0, 0) else (0, 0, 0, 1)
    return transform_from((p.position.x, p.position.y, p.position.z), q)


def load(path: Path) -> dict[str, list[tuple[int, object]]]:
    """Foxglove messages by topic, (log time, decoded) in log-time order."""
    out: dict[str, list[tuple[int, object]]] = {}
    for m in reader.iter_messages(path):
        t = TYPES.get(m.schema_name)
        if t is not None:
            out.setdefault(m.topic, []).append((m.log_time_ns, t.FromString(m.data)))
    for v in out.values():
        v.sort(key=lambda x: x[0])
    return out


def latest(msgs: list[tuple[int, object]] | None, t_ns: int):
    if not msgs:
        return None
    before = [m for lt, m in msgs if lt <= t_ns]
    return before[-1] if before else None


def topic_ending(channels: dict, suffix: str) -> str | None:
    return next((t for t in sorted(channels) if t.endswith(suffix)), None)


class Frames:
    """Poses in the root frame from one FrameTransforms tree (plus extra transforms, e.g. targets)."""

    def __init__(self, *trees: FrameTransforms) -> None:
        self.parent: dict[str, tuple[str, np.ndarray]] = {}
        for tree in trees:
            for tf in tree.transforms:
                r, p = tf.rotation, tf.translation
                self.parent[tf.child_frame_id] = (
                    tf.parent_frame_id,
                    transform_from((p.x, p.y, p.z), (r.x, r.y, r.z, r.w)),
                )

    def pose(self, frame: str) -> np.ndarray | None:
        out = np.eye(4)
        while frame != ROOT:
            if frame not in self.parent:
                return None
            frame, t = self.parent[frame]
            out = t @ out
        return out


def sphere(ax, centre, radius, color, alpha, wire=False) -> None:
    u, v = np.mgrid[0 : 2 * np.pi : 24j, 0 : np.pi : 12j]
    x = centre[0] + radius[0] * np.cos(u) * np.sin(v)
    y = centre[1] + radius[1] * np.sin(u) * np.sin(v)
    z = centre[2] + radius[2] * np.cos(v)
    if wire:
        ax.plot_wireframe(x, y, z, color=color, alpha=alpha, linewidth=0.6)
    else:
        ax.plot_surface(x, y, z, color=color, alpha=alpha, linewidth=0, shade=True)


def box_edges(ax, t: np.ndarray, size, color) -> None:
    sx, sy, sz = (s / 2 for s in size)
    corners = np.array([[x, y, z] for x in (-sx, sx) for y in (-sy, sy) for z in (-sz, sz)])
    c = corners @ t[:3, :3].T + t[:3, 3]
    for i in range(8):
        for j in range(i + 1, 8):
            if bin(i ^ j).count("1") == 1:
                ax.plot(*zip(c[i], c[j], strict=True), color=color, linewidth=1.2)


def draw_entity(ax, entity, frames: Frames, label: str | None = None) -> None:
    base = frames.pose(entity.frame_id) if entity.frame_id else np.eye(4)
    if base is None:
        log.warning("no transform to %s: entity %s not drawn", entity.frame_id, entity.id)
        return
    for c in entity.cylinders:  # a tube along the primitive's z
        t = base @ _pose(c.pose)
        a, b = t[:3, 3] - t[:3, 2] * c.size.z / 2, t[:3, 3] + t[:3, 2] * c.size.z / 2
        rgb = (c.color.r, c.color.g, c.color.b)
        ax.plot(*zip(a, b, strict=True), color="0.35", linewidth=9, solid_capstyle="round", alpha=0.9)
        ax.plot(*zip(a, b, strict=True), color=rgb, linewidth=6, solid_capstyle="round")
    for s in entity.spheres:
        t = base @ _pose(s.pose)
        rgb = (s.color.r, s.color.g, s.color.b)
        r = (s.size.x / 2, s.size.y / 2, s.size.z / 2)
        if max(r) < 0.01:  # picking points: a marker, a 1 cm sphere is invisible at this scale
            ax.scatter(*t[:3, 3], color=rgb, s=40, edgecolor="k", depthshade=False, zorder=10)
        else:
            truth = entity.id.startswith("truth/")  # a wireframe, so the estimate inside it stays visible
            sphere(ax, t[:3, 3], r, rgb, 0.9 if truth else min(s.color.a, 0.6), wire=truth)
    for c in entity.cubes:
        box_edges(
            ax,
            base @ _pose(c.pose),
            (c.size.x, c.size.y, c.size.z),
            (c.color.r * 0.6, c.color.g * 0.6, c.color.b * 0.6),
        )
    for a in entity.arrows:
        t = base @ _pose(a.pose)
        d = t[:3, 0] * (a.shaft_length + a.head_length)
        ax.quiver(*t[:3, 3], *d, color=(a.color.r, a.color.g, a.color.b), linewidth=2, arrow_length_ratio=0.25)
    for ln in entity.lines:
        t = base @ _pose(ln.pose)
        pts = np.array([[q.x, q.y, q.z] for q in ln.points]) @ t[:3, :3].T + t[:3, 3]
        ax.plot(*pts.T, color=(ln.color.r, ln.color.g, ln.color.b), linewidth=ln.thickness * 0.7, linestyle="--")
    for tx in entity.texts:
        t = base @ _pose(tx.pose)
        ax.text(*t[:3, 3], tx.text, fontsize=6.5, color="k")
    if label:
        ax.text(*(base[:3, 3] + [0, 0, 0.06]), label, fontsize=7)


def draw_camera(ax, frames: Frames, frame_id: str, cal: CameraCalibration | None) -> None:
    t = frames.pose(frame_id)
    if t is None:
        return
    for k, col in enumerate(("r", "g", "b")):  # the optical frame's axes (x right, y down, z forward)
        ax.quiver(*t[:3, 3], *(t[:3, k] * 0.08), color=col, linewidth=1.5)
    if cal is not None and cal.width:
        fx, fy, cx, cy = cal.K[0], cal.K[4], cal.K[2], cal.K[5]
        corners = [
            ((u - cx) / fx, (v - cy) / fy)
            for u, v in ((0, 0), (cal.width, 0), (cal.width, cal.height), (0, cal.height))
        ]
        pts = [t[:3, :3] @ np.array([x * FRUSTUM_M, y * FRUSTUM_M, FRUSTUM_M]) + t[:3, 3] for x, y in corners]
        for i, p in enumerate(pts):
            ax.plot(*zip(t[:3, 3], p, strict=True), color="0.2", linewidth=0.7)
            ax.plot(*zip(p, pts[(i + 1) % 4], strict=True), color="0.2", linewidth=0.7)
    ax.text(*(t[:3, 3] + [0, 0, 0.05]), frame_id, fontsize=7)


def draw_image(ax, img: CompressedImage | None, annotations: list[ImageAnnotations]) -> None:
    if img is None:
        ax.set_axis_off()
        return
    bgr = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR)
    ax.imshow(bgr[..., ::-1])
    for ann in annotations:
        for p in ann.points:
            xy = np.array([[q.x, q.y] for q in p.points])
            if len(xy) > 2:
                fc = (p.fill_color.r, p.fill_color.g, p.fill_color.b, p.fill_color.a)
                oc = (p.outline_color.r, p.outline_color.g, p.outline_color.b)
                ax.fill(xy[:, 0], xy[:, 1], facecolor=fc, edgecolor=oc, linewidth=p.thickness / 1.5)
        for c in ann.circles:
            ax.add_patch(plt.Circle((c.position.x, c.position.y), c.diameter / 2 + 2, fill=False, color="w", lw=2))
            ax.plot(c.position.x, c.position.y, "+", color="w", ms=10)
        for tx in ann.texts:
            ax.text(tx.position.x, tx.position.y, tx.text, fontsize=7, color="w", backgroundcolor=(0, 0, 0, 0.5))
    ax.set_title(f"camera image with mask and picking-point annotations ({img.frame_id})", fontsize=9)
    ax.set_axis_off()


def _phase(scene) -> str:
    return next((m.value for e in scene.entities for m in e.metadata if m.key == "phase"), "")


def render(path: Path, out: Path, at_target: int = 0, views: bool = False) -> None:
    ch = load(path)
    scene_t = topic_ending(ch, "localiser/targets/foxglove/scene")
    if scene_t is None:
        raise SystemExit(f"{path}: no targets scene channel")
    views_scene = None
    if views:
        views_t = topic_ending(ch, "experiment/views/foxglove/scene")
        done = [(lt, m) for lt, m in ch.get(views_t or "", []) if _phase(m) == "VIEW_PHASE_DONE"]
        if len(done) <= at_target:
            raise SystemExit(f"{path}: {len(done)} finished second looks, --at-target {at_target}")
        t_ns, views_scene = done[at_target]
        targets = latest([(lt, m) for lt, m in ch[scene_t] if m.entities], t_ns) or SceneUpdate()
    else:
        with_targets = [(lt, m) for lt, m in ch[scene_t] if m.entities]
        if len(with_targets) <= at_target:
            raise SystemExit(f"{path}: {len(with_targets)} targets scenes with targets, --at-target {at_target}")
        t_ns, targets = with_targets[at_target]
    tree = latest(ch.get(topic_ending(ch, "joint_state/foxglove/tf") or ""), t_ns)
    robot = latest(ch.get(topic_ending(ch, "joint_state/foxglove/robot") or ""), t_ns)
    truth = latest(ch.get(topic_ending(ch, "sim/truth/foxglove/scene") or ""), t_ns)
    if tree is None or robot is None:
        raise SystemExit(f"{path}: no link transforms / arm drawing before the target")
    frames = Frames(tree)
    cam_frame = next((e.frame_id for e in robot.entities if e.id.endswith("/camera")), "wrist_optical")
    img_topic = topic_ending(ch, "rgbd/foxglove/image")
    img = latest(ch.get(img_topic or ""), t_ns)
    cal = latest(ch.get(topic_ending(ch, "rgbd/foxglove/calibration") or ""), t_ns)
    anns = [latest(ch.get(t), t_ns) for t in sorted(ch) if t.endswith("/foxglove/annotations") and "/sim/" not in t]

    fig = plt.figure(figsize=(14, 6.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    for e in robot.entities:
        if not e.id.endswith("/camera"):
            draw_entity(ax, e, frames)
    draw_camera(ax, frames, cam_frame, cal)
    for e in targets.entities:
        draw_entity(ax, e, frames)
    if truth is not None:
        for e in truth.entities:
            draw_entity(ax, e, frames)
    if views_scene is not None:
        for e in views_scene.entities:
            draw_entity(ax, e, frames)
    fruit = next((sp for e in (views_scene.entities if views_scene else []) for sp in e.spheres), None)
    if fruit is not None:  # a second look: around the fruit, where the candidate cameras are
        c, half = np.array([fruit.pose.position.x, fruit.pose.position.y, fruit.pose.position.z]), 0.3
        ax.set_xlim(c[0] - 1.4 * half, c[0] + 0.6 * half)
        ax.set_ylim(c[1] - half, c[1] + half)
        ax.set_zlim(c[2] - half, c[2] + half)
    else:
        ax.set_xlim(-0.1, 0.9)
        ax.set_ylim(-0.5, 0.5)
        ax.set_zlim(0.0, 1.0)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=22, azim=-125)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(
        "3D: arm (FK link tree), camera frame + frustum, estimated fruit (occlusion colour),\n"
        "picking point + approach axis, simulator's true fruit (blue wireframe)"
        + (
            "\nsecond look: candidate cameras (arrows, red-green by predicted exposure, grey unreachable),\n"
            "views taken (dashed lines of sight), fused fruit (yellow)"
            if views_scene is not None
            else ""
        ),
        fontsize=9,
    )
    draw_image(fig.add_subplot(1, 2, 2), img, [a for a in anns if a is not None])
    t0 = min(v[0][0] for v in ch.values())
    fig.suptitle(
        f"{path.name}, {(t_ns - t0) / 1e9:.2f} s after the start: rendered from the recorded Foxglove messages",
        fontsize=10,
    )
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    log.info("wrote %s", out)


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("recording", type=Path)
    p.add_argument("-o", "--out", type=Path, default=Path("docs/foxglove_scene.png"))
    p.add_argument("--at-target", type=int, default=0, help="which targets scene with targets (0: the first)")
    p.add_argument("--views", action="store_true", help="the instant of a finished second look, drawn too")
    args = p.parse_args(argv)
    render(args.recording, args.out, args.at_target, args.views)
    return 0


if __name__ == "__main__":
    sys.exit(main())
