"""Named constants of harvest recordings: profile, metadata names, derived-channel topics, defaults.

A recording is an MCAP file with profile ``harvest``: one channel per Zenoh key (topic = key, message encoding
``protobuf``, schema = the message's full ``FileDescriptorSet``), plus optional Foxglove-native channels
derived from them under ``<key>/foxglove/...``.
"""

from __future__ import annotations

PROFILE = "harvest"
LIBRARY = "harvest-record"

# Metadata records (MCAP Metadata: name -> {str: str}).
METADATA_RECORDING = "harvest.recording"  # software versions, host, keys, start time, file index
METADATA_DEPLOY = "harvest.deploy"  # deploy config files: file name -> text
METADATA_REINFER = "harvest.reinfer"  # model, source recording, agreement statistics

# Channel metadata keys.
CHANNEL_ZENOH_ENCODING = "zenoh.encoding"
CHANNEL_STREAM = "harvest.stream"
CHANNEL_DERIVED_FROM = "harvest.derived_from"  # Foxglove channels: the topic they were computed from

# Derived Foxglove channels: <source key>/<suffix>.
FOXGLOVE_IMAGE = "foxglove/image"  # foxglove.CompressedImage
FOXGLOVE_CALIBRATION = "foxglove/calibration"  # foxglove.CameraCalibration
FOXGLOVE_ANNOTATIONS = "foxglove/annotations"  # foxglove.ImageAnnotations (mask outlines, picking points)
FOXGLOVE_TF = "foxglove/tf"  # foxglove.FrameTransforms: the link tree (joint_state), the targets (targets)
FOXGLOVE_DEPTH = "foxglove/depth"  # foxglove.RawImage 16UC1 (rgbd)
FOXGLOVE_SCENE = "foxglove/scene"  # foxglove.SceneUpdate: estimated fruits (targets), true fruits (sim truth)
FOXGLOVE_ROBOT = "foxglove/robot"  # foxglove.SceneUpdate: the mesh-less arm, locked to the link frames
FOXGLOVE_ROBOT_DESCRIPTION = "foxglove/robot_description"  # JSON {"data": URDF} (schema std_msgs/String)

# Defaults.
DEFAULT_KEYS = ("harvest/**",)
DEFAULT_CHUNK_BYTES = 1 << 20  # 1 MiB: a SIGKILL loses at most this much plus one flush interval
DEFAULT_FLUSH_INTERVAL_S = 1.0  # a slow stream is made durable at least this often
DEFAULT_QUEUE_BYTES = 256 << 20  # raw messages buffered between receive and write
DEFAULT_QUEUE_MESSAGES = 100_000
DEFAULT_DERIVED_QUEUE = 8  # decoded-for-Foxglove messages waiting; newest kept, overflow counted
DEFAULT_JPEG_QUALITY = 85
COMPRESSIONS = ("zstd", "lz4", "none")

# Drop reasons reported by the recorder.
DROP_QUEUE_FULL = "queue_full"
DROP_DERIVED_BEHIND = "foxglove_behind"
DROP_DERIVED_ERROR = "foxglove_error"

READY_LINE = "recorder ready"  # logged once every subscription is declared (tests wait on it)
