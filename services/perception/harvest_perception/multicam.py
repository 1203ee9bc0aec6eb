"""The Zenoh side of one perception service serving many cameras (``camera_ids``; cameras.py is the pure part).

Subscribes each camera (or key expression) of ``camera_ids``, keeps each camera's newest frame in its own slot,
segments the cameras in turn and publishes each frame's masks on its own robot's key
(``harvest/<robot>/perception/masks``). Per camera: counters on its frame key (received, processed, dropped
``superseded`` / ``wrong_size`` / ...) and ``camera:<robot>/<camera>`` in health info (frames, masks, superseded,
latency p50 / p99, arrival to published masks), shown by ``harvest status``.

At start each camera is claimed with a liveliness token ``harvest/<robot>/camera/<camera>/claim/<robot_id>/
perception/<host>/<pid>/<session id>``; a camera (or pattern) another live perception service claims already is refused
with a message naming it (a token left by a process of this host that no longer runs is ignored).
"""

from __future__ import annotations

import logging
import os
import re
import socket
import time

from harvest.v1 import health_pb2
from harvest_core.errors import ConfigError
from harvest_core.frames import RgbdFrameView
from harvest_core.keys import stream
from harvest_core.pubsub import TypedPublisher, TypedSubscriber

from .cameras import CameraIdError, CameraRef, CameraSlots, camera_of_key, claim_conflicts, parse_cameras
from .intake import FrameIntake, Rejected, SeqTracker
from .segment import MASK_CODECS, to_message

log = logging.getLogger(__name__)
INFO_PERIOD_S = 0.5  # per-camera health info refreshed at most this often


def _chunk(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.\-]", "_", text) or "_"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def claim_cameras(session, refs: list[CameraRef], robot_id: str, service: str = "perception") -> list:
    """Claim ``refs`` (liveliness tokens), or ConfigError('camera_ids') when another service serves one."""
    host, pid, zid = _chunk(socket.gethostname()), os.getpid(), _chunk(str(session.info.zid()))
    claimed: list[tuple[CameraRef, str]] = []
    for ref in refs:
        for reply in session.liveliness().get(f"{ref.claim_key}/**", timeout=1.0):
            if reply.ok is None:
                continue
            parts = str(reply.ok.key_expr).split("/")
            if len(parts) != 10:
                continue
            owner, who_host, who_pid, who_zid = parts[5], parts[7], parts[8], parts[9]
            if who_zid == zid:
                continue  # this session's own
            if who_host == host and who_pid.isdigit() and not _pid_alive(int(who_pid)):
                continue  # a process of this host that is gone (its token not yet expired)
            claimed.append((CameraRef(parts[1], parts[3]), f"{owner}/{parts[6]} on {who_host} pid {who_pid}"))
    why = claim_conflicts(refs, claimed)
    if why:
        raise ConfigError("camera_ids", why)
    return [
        session.liveliness().declare_token(f"{ref.claim_key}/{robot_id}/{service}/{host}/{pid}/{zid}") for ref in refs
    ]


def run_cameras(node, cfg, segmenter) -> None:
    """Serve every camera of ``cfg.camera_ids`` until the node stops."""
    try:
        refs = parse_cameras(cfg.camera_ids, cfg.robot_id)
    except CameraIdError as exc:
        raise ConfigError("camera_ids", str(exc)) from exc
    tokens = claim_cameras(node.session, refs, cfg.robot_id)
    info = segmenter.info
    codec = MASK_CODECS[cfg.mask_codec]
    expected = (cfg.expected_height, cfg.expected_width) if cfg.expected_width else None
    intake = FrameIntake(expected, cfg.max_frame_pixels, cfg.frame_budget_s)
    masks_stream = stream("masks")
    publishers: dict[str, TypedPublisher] = {}
    seqs: dict[CameraRef, SeqTracker] = {}
    output_seq: dict[CameraRef, int] = {}

    def counters(cam: CameraRef):
        return node.counters_for(cam.frames_key)

    slots: CameraSlots = CameraSlots(
        refs, cfg.max_cameras, on_superseded=lambda cam: counters(cam).on_dropped("superseded")
    )

    def publisher(cam: CameraRef) -> TypedPublisher:
        pub = publishers.get(cam.robot)
        if pub is None:
            key = masks_stream.key(cam.robot)
            pub = publishers[cam.robot] = TypedPublisher(
                node.session,
                key,
                masks_stream.message,
                masks_stream.delivery,
                node.counters_for(key),
                realtime=masks_stream.realtime,
                express=masks_stream.express,
            )
        return pub

    def on_frame(item, sub_key: str) -> None:
        cam = camera_of_key(item.key)
        if cam is None:  # a key the pattern matched but the key rules do not allow
            node.counters_for(sub_key).on_dropped("bad_camera_key")
            return
        if item.key != sub_key:  # a pattern's subscriber counted it under the pattern: count it per camera too
            counters(cam).on_received()
        if not slots.put(cam, (item.message, time.perf_counter())):
            counters(cam).on_dropped("too_many_cameras")

    subs = []
    for ref in refs:
        subs.append(
            TypedSubscriber(
                node.session,
                ref.frames_key,
                stream("rgbd").message,
                stream("rgbd").delivery,
                node.counters_for(ref.frames_key),
                on_message=lambda item, k=ref.frames_key: on_frame(item, k),
                decoder=RgbdFrameView.parse,
            )
        )
    names = ", ".join(r.name for r in refs)
    node.info["cameras"] = names
    node.set_state(health_pb2.HEALTH_OK)
    log.info("segmenting the cameras %s (newest frame each, in turn) with %s", names, info.describe())
    last_info = 0.0
    try:
        while not node.stopping:
            got = slots.take(timeout=0.1)
            now = time.perf_counter()
            if now - last_info >= INFO_PERIOD_S:
                last_info = now
                node.info.update(slots.summary())
                fair = slots.fairness()
                node.info["cameras_fairness"] = "-" if fair is None else f"{fair:.2f}"
            if got is None:
                continue
            cam, (frame, arrived), _ = got
            c = counters(cam)
            seqs.setdefault(cam, SeqTracker()).update(frame.header.seq)
            try:
                rgb = intake.rgb(frame)
            except Exception:  # a decoder bug on one frame must not stop the others
                c.on_dropped("handler_error")
                log.exception("decoding frame seq %d of %s failed", frame.header.seq, cam.name)
                continue
            if isinstance(rgb, Rejected):
                c.on_dropped(rgb.reason)
                continue
            try:
                result = segmenter.run(rgb)
            except Exception:
                c.on_dropped("inference_error")
                log.exception("segmentation of frame seq %d of %s failed", frame.header.seq, cam.name)
                continue
            n = output_seq.get(cam, 0)
            msg = to_message(
                result.instances,
                result.image_hw,
                info.model_id,
                result.timings,
                codec,
                stamp_ns=frame.header.stamp_ns,
                seq=frame.header.seq,
                frame_id=frame.header.frame_id,
                robot_id=cam.robot,
                camera_id=cam.camera,
                output_seq=n,
            )
            publisher(cam).put(msg)
            output_seq[cam] = n + 1
            c.on_processed()
            slots.done(cam, (time.perf_counter() - arrived) * 1e3)
    finally:
        slots.close()
        for s in subs:
            s.close()
        for p in publishers.values():
            p.close()
        for t in tokens:
            t.undeclare()
