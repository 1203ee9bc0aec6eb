"""header_stamp_ns reads the stamp from wire bytes exactly as protobuf decodes it; keys map to streams."""

from __future__ import annotations

import pytest
from google.protobuf.descriptor_pb2 import FileDescriptorSet

from harvest.v1 import camera_pb2, health_pb2, perception_pb2, targets_pb2
from harvest_core.keys import STREAMS
from harvest_record.schemas import file_descriptor_set, message_type_for, stream_for_topic
from harvest_record.wire import has_harvest_header, header_stamp_ns

from .conftest import make_frame


@pytest.mark.parametrize("stream", sorted(STREAMS))
def test_stamp_of_every_stream_type(stream):
    mtype = STREAMS[stream].message
    assert has_harvest_header(mtype)
    msg = mtype()
    msg.header.stamp_ns = 2**63 + 12345
    msg.header.seq = 7
    msg.header.frame_id = "x" * 300  # a multi-byte length varint inside the header
    assert header_stamp_ns(msg.SerializeToString()) == msg.header.stamp_ns


def test_stamp_of_a_big_frame_and_absent_or_malformed_stamps():
    frame = make_frame(3, 1_700_000_000_123_456_789, w=640, h=480)
    data = frame.SerializeToString()
    assert header_stamp_ns(data) == 1_700_000_000_123_456_789
    assert header_stamp_ns(camera_pb2.RgbdFrame(camera_id="c").SerializeToString()) is None
    assert header_stamp_ns(data[: len(data) // 2]) is None  # truncated: not trusted
    assert header_stamp_ns(b"\xff\xff\xff") is None
    assert header_stamp_ns(b"") is None


def test_last_header_occurrence_wins_like_protobuf():
    a = perception_pb2.InstanceMasks()
    a.header.stamp_ns = 5
    b = perception_pb2.InstanceMasks()
    b.header.stamp_ns = 9
    data = a.SerializeToString() + b.SerializeToString()
    assert header_stamp_ns(data) == perception_pb2.InstanceMasks.FromString(data).header.stamp_ns == 9


def test_topics_map_to_streams():
    assert stream_for_topic("harvest/panda0/camera/wrist/rgbd").name == "rgbd"
    assert stream_for_topic("harvest/r2/camera/left/rgbd").name == "rgbd"
    assert stream_for_topic("harvest/panda0/health/perception").name == "health"
    assert stream_for_topic("harvest/panda0/perception/masks").name == "masks"
    assert stream_for_topic("harvest/panda0/perception/masks/foxglove/annotations") is None
    assert stream_for_topic("harvest/panda0/camera/wrist/rgbd/foxglove/image") is None
    assert stream_for_topic("not a key//") is None
    assert message_type_for("harvest/panda0/localiser/targets", None) is targets_pb2.PickingTargets
    assert message_type_for("other/key", "application/protobuf;harvest.v1.Health") is health_pb2.Health
    assert message_type_for("other/key", "application/protobuf;no.such.Type") is None
    assert message_type_for("other/key", "text/plain") is None


def test_schema_is_a_complete_file_descriptor_set():
    fds = FileDescriptorSet.FromString(file_descriptor_set(perception_pb2.InstanceMasks))
    names = [f.name for f in fds.file]
    assert names[-1] == "harvest/v1/perception.proto"
    assert "harvest/v1/header.proto" in names  # dependencies first
    assert names.index("harvest/v1/header.proto") < names.index("harvest/v1/perception.proto")
