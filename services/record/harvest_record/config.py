"""Typed configs of the recorder and the replayer (validated in ``__post_init__``, errors name the field)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import numpy as np
import zenoh

from harvest_core.config import NON_NEGATIVE, POSITIVE, Check, OneOf, Range, ServiceConfig, check_fields
from harvest_core.errors import ConfigError
from harvest_core.keys import DEFAULT_CAMERA, STREAMS
from harvest_core.robot import HAND_EYE_QUATERNION_XYZW, HAND_EYE_TRANSLATION_M
from harvest_core.transforms import transform_from

from .constants import (
    COMPRESSIONS,
    DEFAULT_CHUNK_BYTES,
    DEFAULT_DERIVED_QUEUE,
    DEFAULT_FLUSH_INTERVAL_S,
    DEFAULT_JPEG_QUALITY,
    DEFAULT_KEYS,
    DEFAULT_QUEUE_BYTES,
)
from .errors import ReinferError

MIN_CHUNK_BYTES = 4 << 10
DEFAULT_PORT = 8765  # Foxglove's default WebSocket port
NON_EMPTY = Check(bool, "non-empty")
KEYS = Check(bool, "at least one key expression")


def _unit_norm(q: tuple[float, ...]) -> bool:
    return abs(math.sqrt(sum(v * v for v in q)) - 1.0) <= 1e-3


def _h(default, text: str):
    """A field with its flag's help (``harvest_core.config.add_config_arguments``); lists get a factory."""
    if isinstance(default, list):
        return field(default_factory=lambda: list(default), metadata={"help": text})
    return field(default=default, metadata={"help": text})


def resolve_key(key: str, robot: str) -> str:
    """A stream name (``rgbd``, ``masks``...) becomes its key for ``robot`` (any camera/service); a key
    expression is checked and kept."""
    if key in STREAMS:
        return STREAMS[key].key(robot, camera="*")
    try:
        return str(zenoh.KeyExpr(key))
    except Exception as exc:  # zenoh raises ZError naming the problem
        raise ConfigError(
            "keys", f"'{key}' is neither a stream name ({', '.join(STREAMS)}) nor a key expression: {exc}"
        ) from None


@dataclass
class FoxgloveViewConfig:
    """What the Foxglove channels show (recordings and ``harvest foxglove`` alike).

    The hand-eye transform places the camera optical frame in ``panda_hand``: give the robot's calibration
    (the localiser's ``[localiser.localisation.hand_eye]``); the default is the simulator's mount."""

    camera_id: Annotated[str, NON_EMPTY] = _h(
        DEFAULT_CAMERA, 'camera id; its frame is "<camera_id>_optical" until a frame names it'
    )
    hand_eye_translation_m: Annotated[
        tuple[float, float, float], Check(lambda t: len(t) == 3 and all(map(math.isfinite, t)), "3 finite numbers")
    ] = _h(HAND_EYE_TRANSLATION_M, "camera in panda_hand (m)")
    hand_eye_quaternion_xyzw: Annotated[
        tuple[float, float, float, float],
        Check(lambda q: len(q) == 4 and all(map(math.isfinite, q)) and _unit_norm(q), "a unit quaternion (x, y, z, w)"),
    ] = _h(HAND_EYE_QUATERNION_XYZW, "camera orientation in panda_hand (x, y, z, w)")
    robot: bool = _h(True, "link transforms and the arm drawing from joint states (Pinocchio)")
    depth: bool = _h(True, "depth as foxglove.RawImage 16UC1")
    jpeg_quality: Annotated[int, Range(ge=1, le=100)] = _h(
        DEFAULT_JPEG_QUALITY, "JPEG quality of the Foxglove images (1-100)"
    )

    def __post_init__(self) -> None:
        check_fields(self, "foxglove_view.")  # the table's path in every config that holds it

    @property
    def t_hand_camera(self) -> np.ndarray:
        return transform_from(self.hand_eye_translation_m, self.hand_eye_quaternion_xyzw)

    def deriver_options(self):
        from .foxglove import DeriverOptions

        return DeriverOptions(
            jpeg_quality=self.jpeg_quality, depth=self.depth, robot=self.robot, t_hand_camera=self.t_hand_camera,
            camera_frame=f"{self.camera_id}_optical",
        )  # fmt: skip


@dataclass
class RecordConfig(ServiceConfig):
    output: Annotated[str, Check(lambda o: not o or o.endswith(".mcap"), "a FILE.mcap path")] = _h(
        "", "FILE.mcap (with rotation: FILE_0000.mcap, FILE_0001.mcap, ...)"
    )
    keys: Annotated[list[str], KEYS] = _h(list(DEFAULT_KEYS), "stream names or key expressions to record")
    chunk_bytes: Annotated[int, Range(ge=MIN_CHUNK_BYTES)] = _h(
        DEFAULT_CHUNK_BYTES, "chunk size in bytes (--chunk-size takes MiB)"
    )
    compression: Annotated[str, OneOf(COMPRESSIONS)] = _h("zstd", f"chunk compression: {', '.join(COMPRESSIONS)}")
    flush_interval_s: Annotated[float, POSITIVE] = _h(DEFAULT_FLUSH_INTERVAL_S, "close a chunk at least this often (s)")
    split_bytes: Annotated[int, NON_NEGATIVE] = _h(
        0, "start a new file after this many bytes (0: never; --split-size takes MiB)"
    )
    split_duration_s: Annotated[float, NON_NEGATIVE] = _h(0.0, "start a new file after this many seconds (0: never)")
    foxglove: bool = _h(True, "also write the Foxglove channels (images, annotations, transforms, scene)")
    foxglove_view: FoxgloveViewConfig = field(default_factory=FoxgloveViewConfig)
    queue_bytes: int = _h(DEFAULT_QUEUE_BYTES, "bytes of messages that may wait for the writer before drops")
    deploy_config: list[str] = _h([], "deploy config files stored verbatim as metadata")
    overwrite: bool = _h(False, "overwrite the output if it exists")

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.output:
            raise ConfigError("output", "required (-o FILE.mcap)")
        if Path(self.output).exists() and not self.overwrite:
            raise ConfigError("output", f"{self.output} exists (use --force to overwrite)")
        self.keys = [resolve_key(k, self.robot_id) for k in self.keys]
        if self.split_bytes and self.split_bytes < self.chunk_bytes:
            raise ConfigError("split_bytes", f"must be >= chunk_bytes ({self.chunk_bytes})")
        if self.queue_bytes < self.chunk_bytes:
            raise ConfigError("queue_bytes", f"must be >= chunk_bytes ({self.chunk_bytes})")
        for i, p in enumerate(self.deploy_config):
            if not Path(p).is_file():
                raise ConfigError(f"deploy_config[{i}]", f"no such file: {p}")


@dataclass
class ReplayConfig(ServiceConfig):
    input: str = _h("", "the recording (FILE.mcap)")
    rate: Annotated[float, POSITIVE] = _h(1.0, "speed factor (2 = twice as fast)")
    fast: bool = _h(False, "ignore timing: publish as fast as the network takes it")
    loop: Annotated[int, NON_NEGATIVE] = _h(1, "times to play the file; 0 = until stopped")
    topics: list[str] = _h([], "key expressions to replay; empty = every harvest stream in the file")
    start_s: Annotated[float, NON_NEGATIVE] = _h(0.0, "skip this many seconds of the recording")
    allow_truncated: bool = _h(False, "play the complete chunks of a killed recording")
    wait_for_subscribers_s: Annotated[float, NON_NEGATIVE] = _h(
        0.0, "before playing, wait up to this long for a subscriber on every key"
    )
    # Streams that move a robot (arm commands, joint trajectories, gripper commands) are never replayed unless
    # this is set: a recording replayed beside a live arm must not make it move.
    actuation: bool = _h(False, "also replay arm commands, joint trajectories and gripper commands (they move a "
                                "live robot)")  # fmt: skip
    # Stamps are moved onto the current clock (replay.py, restamp.py) unless this is set: services running beside
    # the replay refuse stamps from the past (the arm: out_of_order; the localiser: no_joint_state).
    keep_stamps: bool = _h(False, "publish the recorded stamps (byte-equal payloads); running services may refuse "
                                  "them as old")  # fmt: skip
    # A key that a live service publishes (its health says so) is refused unless this is set: replayed and live
    # messages interleaved on one key make two timelines that no subscriber can follow.
    force_live: bool = _h(False, "replay even on keys that a live service already publishes")

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.input:
            raise ConfigError("input", "required (FILE.mcap)")
        if not Path(self.input).is_file():
            raise ConfigError("input", f"no such file: {self.input}")
        for i, k in enumerate(self.topics):  # zenoh's own parser says what is wrong with one
            try:
                zenoh.KeyExpr(k)
            except Exception as exc:
                raise ConfigError(f"topics[{i}]", f"'{k}' is not a key expression: {exc}") from None


@dataclass
class BridgeConfig(ServiceConfig):
    # loopback by default: anyone who reaches the port sees the robot's streams
    host: Annotated[str, NON_EMPTY] = _h(
        "127.0.0.1", "address to listen on (off loopback only with --insecure: it exposes the robot)"
    )
    port: Annotated[int, Range(ge=0, le=65535)] = _h(DEFAULT_PORT, "WebSocket port (0: any free port, logged)")
    keys: Annotated[list[str], KEYS] = _h(list(DEFAULT_KEYS), "stream names or key expressions to serve")
    raw: bool = _h(True, "also the harvest protobuf channels themselves (as in a recording)")
    foxglove_view: FoxgloveViewConfig = field(default_factory=FoxgloveViewConfig)
    derived_queue: Annotated[int, Range(ge=1)] = _h(
        DEFAULT_DERIVED_QUEUE, "messages waiting for the Foxglove derivation before drops"
    )
    message_backlog: Annotated[int, Range(ge=1)] = _h(
        1024, "per client; the SDK drops the oldest data message beyond it"
    )

    def __post_init__(self) -> None:
        super().__post_init__()  # every field's declared range or choices
        self.keys = [resolve_key(k, self.robot_id) for k in self.keys]


@dataclass
class ReinferOptions:
    output: str = field(metadata={"help": "OUT.mcap"})
    # as `run perception` and `segment` take it: a path or a packaged model id; '' is the packaged default
    model: str = field(default="", metadata={"help": "ONNX model for the Segmenter (path or packaged id)"})
    overwrite: bool = field(default=False, metadata={"help": "overwrite the output if it exists"})
    camera: str = field(default="", metadata={"help": "only frames of this camera id (empty: all)"})
    iou_threshold: float = field(default=0.5, metadata={"help": "IoU for a match to count"})
    foxglove: bool = field(default=True, metadata={"help": "write Foxglove outlines of the new masks"})
    allow_truncated: bool = field(default=False, metadata={"help": "read what a killed recorder left"})
    # SegmentOptions fields, "conf=0.3" (--set)
    overrides: list[str] = field(default_factory=list, metadata={"help": "Segmenter options FIELD=VALUE"})

    def __post_init__(self) -> None:
        try:  # the resolver of every command that takes a model (harvest_perception.config)
            from harvest_perception.config import model_not_found, resolve_model_path
        except ImportError as exc:
            raise ReinferError(
                f"reinfer needs harvest-perception (pip install 'harvest-record[reinfer]'): {exc}"
            ) from None
        path = resolve_model_path(self.model)
        if not path.is_file():
            raise ReinferError(f"--model: {model_not_found(self.model)}")
        self.model = str(path)
        if not self.output.endswith(".mcap"):
            raise ReinferError(f"--output: '{self.output}' must end in .mcap")
        if Path(self.output).exists() and not self.overwrite:
            raise ReinferError(f"--output: {self.output} exists (use --force to overwrite)")
        if not 0 < self.iou_threshold <= 1:
            raise ReinferError(f"--iou-threshold must be in (0, 1], got {self.iou_threshold}")
