"""``harvest run camera``: a RealSense (or a folder of PNGs) as the ``RgbdFrame`` stream the simulator publishes.

Publishes   harvest/<robot>/camera/<camera_id>/rgbd (RgbdFrame: colour, depth aligned to colour in uint16 mm,
            the colour intrinsics and distortion from the device, stamped at capture on the robot clock;
            LATEST delivery: congestion drops, newest wins).
Health      OK while frames flow; DEGRADED with the reason (device missing, no frames for frame_timeout_s,
            read error) while it reconnects by itself every reconnect_period_s. Info: device, firmware,
            settings, measured_fps, reconnects, stamp_source, discarded (older queued frames skipped).
"""

from __future__ import annotations

import argparse
import logging

from harvest.v1 import health_pb2
from harvest_core.frames import rgbd_payload
from harvest_core.service import ServiceNode, ServiceSpec

from .config import CameraConfig
from .errors import SourceExhausted
from .runner import CameraRunner, State
from .source import FrameSource

log = logging.getLogger(__name__)

_HEALTH = {
    State.STARTING: health_pb2.HEALTH_STARTING,
    State.OK: health_pb2.HEALTH_OK,
    State.DEGRADED: health_pb2.HEALTH_DEGRADED,
}


def make_source(cfg: CameraConfig) -> FrameSource:
    if cfg.backend == "folder":
        from .folder import FolderSource

        return FolderSource(cfg)
    from .realsense import RealSenseSource

    return RealSenseSource(cfg)


def run_with_source(node: ServiceNode, cfg: CameraConfig, source: FrameSource) -> None:
    """The service loop around any source (tests hand in a RealSense software device here)."""
    pub = node.publisher("rgbd", camera=cfg.camera_id)
    counters = node.counters_for(pub.key)
    runner = CameraRunner(source, cfg)
    node.info["backend"] = cfg.backend
    node.info["source"] = source.description
    seq = 0
    throttled = 0
    reported = None
    try:
        while not node.stopping:
            try:
                cap = runner.step(node.stop_event)
            except SourceExhausted as exc:
                log.info("%s", exc)
                break
            if (runner.state, runner.reason) != reported:
                reported = (runner.state, runner.reason)
                node.set_state(_HEALTH[runner.state], runner.reason)
                node.info["reconnects"] = str(runner.reconnects)
                for k, v in getattr(source, "settings", {}).items():
                    node.info[k] = v
            if cap is None:
                while throttled < runner.throttled:  # read but not published (publish_rate_hz)
                    counters.on_dropped("throttled")
                    throttled += 1
                continue
            payload = rgbd_payload(  # the RgbdFrame's bytes, pixels copied once (no protobuf copies)
                cap.rgb,
                cap.depth_mm,
                cap.intrinsics.to_msg(),
                cap.stamp_ns,
                seq,
                cfg.robot_id,
                cfg.camera_id,
                rgb_codec=cfg.rgb_codec,
                jpeg_quality=cfg.jpeg_quality,
            )
            pub.put_bytes(payload)
            seq += 1
            if seq % 10 == 1:
                node.info["measured_fps"] = f"{runner.measured_fps:.1f}"
                node.info.update(cap.info)
                node.info["discarded"] = str(getattr(source, "discarded", 0))
    finally:
        source.close()


def run(node: ServiceNode, cfg: CameraConfig) -> None:
    run_with_source(node, cfg, make_source(cfg))


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--folder", help="folder of rgb/*.png + depth/*.png + intrinsics.json (selects the folder backend)")


def _overrides(args: argparse.Namespace) -> list[str]:
    folder = getattr(args, "folder", None)
    return ["backend=folder", f"folder.path={folder}"] if folder else []


SPEC = ServiceSpec(
    "camera",
    "RGB-D camera (RealSense D415 or a folder of PNGs) as the rgbd stream",
    CameraConfig,
    run,
    flag_aliases={"serial": "realsense.serial", "camera": "camera_id", "preset": "realsense.preset"},
    add_arguments=_add_arguments,
    overrides_from_args=_overrides,
)
