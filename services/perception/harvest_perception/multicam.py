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
from harvest_core.ratelog import RateLimitedLog

from .cameras import CameraIdError, CameraRef, CameraSlots, camera_of_key, claim_conflicts, parse_cameras
from .intake import FrameIntake
from .processor import FrameProcessor
from .segment import MASK_CODECS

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
                continue  # a claim of this process's own Zenoh session
            if who_host == host and who_pid.isdigit() and not _pid_alive(int(who_pid)):
                continue  # a process of this host that is gone (its token not yet expired)
            claimed.append((CameraRef(parts[1], parts[3]), f"{owner}/{parts[6]} on {who_host} pid {who_pid}"))
    why = claim_conflicts(refs, claimed)
    if why:
        raise ConfigError("camera_ids", why)
    return [
        session.liveliness().declare_token(f"{ref.claim_key}/{robot_id}/{service}/{host}/{pid}/{zid}") for ref in refs
    ]


class MultiCameraNode:
    """One perception service for every camera of ``cfg.camera_ids``: a slot per camera (the newest frame), served
    in turn, each camera's frames through a :class:`~harvest_perception.processor.FrameProcessor` of its own (its
    counters, its robot's masks key), the same frame processing as the one-camera node."""

    def __init__(self, node, cfg, segmenter) -> None:
        try:
            self.refs = parse_cameras(cfg.camera_ids, cfg.robot_id)
        except CameraIdError as exc:
            raise ConfigError("camera_ids", str(exc)) from exc
        self.node, self.cfg, self.segmenter = node, cfg, segmenter
        self.tokens = claim_cameras(node.session, self.refs, cfg.robot_id)
        expected = (cfg.expected_height, cfg.expected_width) if cfg.expected_width else None
        self.intake = FrameIntake(expected, cfg.max_frame_pixels, cfg.frame_budget_s)
        self.publishers: dict[str, TypedPublisher] = {}
        self.processors: dict[CameraRef, FrameProcessor] = {}
        self.warn = RateLimitedLog(logger=log, what="bad frame")
        self.slots: CameraSlots = CameraSlots(
            self.refs, cfg.max_cameras, on_superseded=lambda cam: self._counters(cam).on_dropped("superseded")
        )
        self.subs = [self._subscribe(ref.frames_key) for ref in self.refs]

    def _counters(self, cam: CameraRef):
        return self.node.counters_for(cam.frames_key)

    def _subscribe(self, key: str) -> TypedSubscriber:
        rgbd = stream("rgbd")
        return TypedSubscriber(
            self.node.session,
            key,
            rgbd.message,
            rgbd.delivery,
            self.node.counters_for(key),
            on_message=lambda item: self._on_frame(item, key),
            decoder=RgbdFrameView.parse,
        )

    def _publisher(self, robot: str) -> TypedPublisher:
        pub = self.publishers.get(robot)
        if pub is None:
            masks = stream("masks")
            key = masks.key(robot)
            pub = self.publishers[robot] = TypedPublisher(
                self.node.session,
                key,
                masks.message,
                masks.delivery,
                self.node.counters_for(key),
                realtime=masks.realtime,
                express=masks.express,
            )
        return pub

    def _processor(self, cam: CameraRef) -> FrameProcessor:
        proc = self.processors.get(cam)
        if proc is None:
            proc = self.processors[cam] = FrameProcessor(
                self.segmenter,
                self.intake,
                self._counters(cam),
                self._publisher(cam.robot).put,
                robot_id=cam.robot,
                camera_id=cam.camera,
                codec=MASK_CODECS[self.cfg.mask_codec],
                info={},  # per camera, the health shows the slots' summary instead
                warn=self.warn,
            )
        return proc

    def _on_frame(self, item, sub_key: str) -> None:
        cam = camera_of_key(item.key)
        if cam is None:  # a key the pattern matched but the key rules do not allow
            self.node.counters_for(sub_key).on_dropped("bad_camera_key")
            return
        if item.key != sub_key:  # a pattern's subscriber counted it under the pattern: count it per camera too
            self._counters(cam).on_received()
        if not self.slots.put(cam, (item.message, time.perf_counter())):
            self._counters(cam).on_dropped("too_many_cameras")

    def _show(self) -> None:
        self.node.info.update(self.slots.summary())
        fair = self.slots.fairness()
        self.node.info["cameras_fairness"] = "-" if fair is None else f"{fair:.2f}"

    def _serve(self, cam: CameraRef, frame, arrived: float) -> None:
        proc = self._processor(cam)
        published = proc.output_seq
        proc.process(frame)
        if proc.output_seq != published:
            self.slots.done(cam, (time.perf_counter() - arrived) * 1e3)

    def run(self) -> None:
        names = ", ".join(r.name for r in self.refs)
        self.node.info["cameras"] = names
        self.node.set_state(health_pb2.HEALTH_OK)
        log.info(
            "segmenting the cameras %s (newest frame each, in turn) with %s", names, self.segmenter.info.describe()
        )
        last_info = 0.0
        try:
            while not self.node.stopping:
                got = self.slots.take(timeout=0.1)
                if time.perf_counter() - last_info >= INFO_PERIOD_S:
                    last_info = time.perf_counter()
                    self._show()
                if got is not None:
                    cam, (frame, arrived), _ = got
                    self._serve(cam, frame, arrived)
        finally:
            self.close()

    def close(self) -> None:
        self.slots.close()
        for s in self.subs:
            s.close()
        for p in self.publishers.values():
            p.close()
        for t in self.tokens:
            t.undeclare()


def run_cameras(node, cfg, segmenter) -> None:
    """Serve every camera of ``cfg.camera_ids`` until the node stops."""
    MultiCameraNode(node, cfg, segmenter).run()
