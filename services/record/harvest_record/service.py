"""``record`` and ``replay`` as harvest services: liveliness ``harvest/<robot>/alive/record|replay``, health with
per-topic counters, clean stop on SIGTERM/SIGINT (the recorder then writes everything received and closes the
file)."""

from __future__ import annotations

import getpass
import json
import logging
import platform
import socket
import time
from importlib.metadata import PackageNotFoundError, distributions, version
from pathlib import Path

from harvest.v1 import health_pb2
from harvest_core.config import to_json
from harvest_core.service import ServiceNode, ServiceSpec

from .config import RecordConfig, ReplayConfig
from .constants import METADATA_DEPLOY, METADATA_RECORDING, READY_LINE
from .errors import RecordError
from .recorder import RawQueue, Recorder, RecordReport
from .replay import Replayer, ReplayPlan, ReplayReport
from .writer import RecordingWriter, WriterOptions

log = logging.getLogger(__name__)

_LOOP_S = 0.2
METADATA_SUMMARY = METADATA_RECORDING + ".summary"


def _version(dist: str) -> str:
    try:
        return version(dist)
    except PackageNotFoundError:
        return "not installed"


def software_versions() -> dict[str, str]:
    """Versions of every harvest-* distribution and of the libraries that shape the bytes on the wire."""
    out = {
        f"version.{d.metadata['Name']}": d.version
        for d in distributions()
        if (d.metadata["Name"] or "").startswith("harvest-")
    }
    for dist in ("eclipse-zenoh", "protobuf", "mcap", "mcap-protobuf-support", "foxglove-schemas-protobuf"):
        out[f"version.{dist}"] = _version(dist)
    out["version.python"] = platform.python_version()
    return dict(sorted(out.items()))


def recording_metadata(cfg: RecordConfig) -> dict[str, dict[str, str]]:
    meta = {
        METADATA_RECORDING: {
            "start_time_ns": str(time.time_ns()),
            "hostname": socket.gethostname(),
            "user": getpass.getuser(),
            "platform": platform.platform(),
            "robot_id": cfg.robot_id,
            "keys": json.dumps(cfg.keys),
            "recorder_config": to_json(cfg),
            **software_versions(),
        }
    }
    if cfg.deploy_config:
        meta[METADATA_DEPLOY] = {Path(p).name: Path(p).read_text() for p in cfg.deploy_config}
    return meta


def run_record(node: ServiceNode, cfg: RecordConfig) -> RecordReport:
    options = WriterOptions(
        chunk_bytes=cfg.chunk_bytes,
        compression=cfg.compression,
        flush_interval_s=cfg.flush_interval_s,
        split_bytes=cfg.split_bytes,
        split_duration_s=cfg.split_duration_s,
    )
    with RecordingWriter(cfg.output, options, recording_metadata(cfg)) as writer:
        rec = Recorder(
            node.session, cfg.keys, writer, foxglove=cfg.foxglove, deriver_options=cfg.foxglove_view.deriver_options(),
            queue=RawQueue(cfg.queue_bytes), counters_for=node.counters_for,
        )  # fmt: skip
        rec.start()
        node.info["output"] = cfg.output
        node.set_state(health_pb2.HEALTH_OK)
        log.info("%s: %s -> %s", READY_LINE, ", ".join(cfg.keys), writer.path)
        try:
            while not node.stop_event.wait(_LOOP_S):
                if not rec.alive:
                    node.set_state(health_pb2.HEALTH_ERROR, f"recording failed: {rec.error}")
                    break
                node.info["file"] = str(writer.path)
                node.info["messages_written"] = str(writer.messages_written)
        finally:
            rec.stop()
            report = rec.report(dict(node.counters))
            if rec.error is None:
                writer.add_metadata(METADATA_SUMMARY, {
                    "messages_written": str(report.total_written),
                    "messages_dropped": str(report.total_dropped),
                    "views_skipped": str(sum(report.views_skipped.values())),
                    "dropped_by_topic": json.dumps(report.dropped),
                    "end_time_ns": str(time.time_ns()),
                })  # fmt: skip
    if rec.error is not None:  # disk full, permissions: a clear error, the file holds what was written before
        raise RecordError(
            f"recording to {report.files[-1] if report.files else cfg.output} failed: {rec.error}"
        ) from rec.error
    skipped = sum(report.views_skipped.values())
    log.info(
        "wrote %d messages (%d lost%s) to %s",
        report.total_written,
        report.total_dropped,
        f"; {skipped} derived Foxglove views skipped, no recorded data lost" if skipped else "",
        ", ".join(report.files),
    )
    return report


def run_replay(node: ServiceNode, cfg: ReplayConfig, progress=None, checked: ReplayPlan | None = None) -> ReplayReport:
    replayer = Replayer(node.session, cfg, node.stop_event, node.counters_for, progress, checked=checked)
    node.info["input"] = cfg.input
    node.set_state(health_pb2.HEALTH_OK)
    log.info("replaying %s: %s", cfg.input, ", ".join(sorted(replayer.plan.streams)))
    report = replayer.run()
    log.info("replayed %d messages in %.2f s", sum(report.published.values()), report.duration_s)
    return report


RECORD_SPEC = ServiceSpec("record", "record harvest streams to MCAP", RecordConfig, run_record)
REPLAY_SPEC = ServiceSpec("replay", "replay an MCAP recording on Zenoh", ReplayConfig, run_replay)
