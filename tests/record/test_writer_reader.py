"""RecordingWriter and the reader: byte-exact round trip, rotation, truncation and corruption handling."""

from __future__ import annotations

import struct

import pytest
from mcap.reader import NonSeekingReader, make_reader
from mcap_protobuf.decoder import DecoderFactory

from harvest.v1 import camera_pb2, health_pb2
from harvest_record import reader
from harvest_record.errors import (
    CorruptRecordingError,
    NotMcapError,
    RecordError,
    RecordingFormatError,
    TruncatedRecordingError,
)
from harvest_record.inspect import decode_all, recover
from harvest_record.writer import RecordingWriter, WriterOptions

from .conftest import make_frame

KEY = "harvest/panda0/camera/wrist/rgbd"
HEALTH = "harvest/panda0/health/sim"


def _frames(n: int, w: int = 64, h: int = 48) -> list[bytes]:
    return [make_frame(i, 1_000_000 + i, w, h).SerializeToString() for i in range(n)]


def _write(path, payloads, options=None, t0=10_000_000_000, dt=10_000_000):
    with RecordingWriter(path, options, {"harvest.recording": {"k": "v"}}) as w:
        for i, p in enumerate(payloads):
            w.write(KEY, p, t0 + i * dt, 1_000_000 + i, camera_pb2.RgbdFrame, {"harvest.stream": "rgbd"})
    return w


def test_round_trip_is_byte_exact_and_self_describing(tmp_path):
    path = tmp_path / "a.mcap"
    payloads = _frames(30)
    w = _write(path, payloads)
    assert w.messages_written == 30
    got = list(reader.iter_messages(path))
    assert [m.data for m in got] == payloads
    assert [m.publish_time_ns for m in got] == [1_000_000 + i for i in range(30)]
    assert {m.schema_name for m in got} == {"harvest.v1.RgbdFrame"}
    # mcap's own reader + protobuf decoder, from the embedded FileDescriptorSet alone
    with open(path, "rb") as f:
        decoded = [d for _, _, _, d in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
    assert [d.header.seq for d in decoded] == list(range(30))
    info = reader.scan(path)
    assert info.complete and info.profile == "harvest" and info.messages == 30
    assert info.metadata["harvest.recording"] == {"k": "v"}


def test_close_is_idempotent_and_write_after_close_fails(tmp_path):
    w = RecordingWriter(tmp_path / "a.mcap")
    w.write(HEALTH, health_pb2.Health(service="x").SerializeToString(), 1, None, health_pb2.Health)
    w.close()
    w.close()
    with pytest.raises(RecordError):
        w.write(HEALTH, b"", 2)
    assert reader.scan(tmp_path / "a.mcap").complete


def test_options_and_paths_are_validated(tmp_path):
    with pytest.raises(RecordError, match="chunk_bytes"):
        WriterOptions(chunk_bytes=10)
    with pytest.raises(RecordError, match="compression"):
        WriterOptions(compression="gzip")
    with pytest.raises(RecordError, match=".mcap"):
        RecordingWriter(tmp_path / "a.bag")


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_chunks_are_bounded_and_compressed(tmp_path, compression):
    path = tmp_path / "a.mcap"
    payloads = _frames(40)  # ~15 kB each
    _write(path, payloads, WriterOptions(chunk_bytes=64 << 10, compression=compression))
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert len(summary.chunk_indexes) >= 8
    assert {c.compression for c in summary.chunk_indexes} == {"" if compression == "none" else compression}
    assert max(c.uncompressed_size for c in summary.chunk_indexes) < 64 << 10 + 20_000
    assert [m.data for m in reader.iter_messages(path)] == payloads


def test_rotation_by_size_gives_complete_files_that_together_hold_everything(tmp_path):
    payloads = _frames(60)
    w = _write(tmp_path / "rot.mcap", payloads, WriterOptions(chunk_bytes=32 << 10, split_bytes=200 << 10))
    paths = [f.path for f in w.files]
    assert len(paths) >= 3
    assert [p.name for p in paths[:2]] == ["rot_0000.mcap", "rot_0001.mcap"]
    got = []
    for i, p in enumerate(paths):
        info = reader.scan(p)
        assert info.complete
        assert info.metadata["harvest.recording"]["file_index"] == str(i)
        assert p.stat().st_size < (200 << 10) + (64 << 10)
        got += [m.data for m in reader.iter_messages(p)]
    assert got == payloads


def test_rotation_by_duration(tmp_path):
    payloads = _frames(50)  # 10 ms apart -> 0.49 s of log time
    w = _write(tmp_path / "d.mcap", payloads, WriterOptions(split_duration_s=0.1))
    assert len(w.files) == 5
    assert [sum(f.messages.values()) for f in w.files] == [10] * 5


def test_flush_interval_closes_a_chunk_on_a_slow_stream(tmp_path):
    now = [0.0]
    w = RecordingWriter(tmp_path / "s.mcap", WriterOptions(flush_interval_s=1.0), clock=lambda: now[0])
    w.write(HEALTH, health_pb2.Health(service="a").SerializeToString(), 1, None, health_pb2.Health)
    w.maybe_flush()
    size_before = (tmp_path / "s.mcap").stat().st_size
    now[0] = 1.5
    w.maybe_flush()  # the process could now be killed: the message is in a complete chunk on disk
    truncated = (tmp_path / "s.mcap").read_bytes()
    assert len(truncated) > size_before
    (tmp_path / "cut.mcap").write_bytes(truncated)
    assert [m.data for m in reader.iter_messages(tmp_path / "cut.mcap", allow_truncated=True)] == [
        health_pb2.Health(service="a").SerializeToString()
    ]
    w.close()


def test_truncated_file_reads_up_to_the_last_complete_chunk(tmp_path):
    path = tmp_path / "a.mcap"
    payloads = _frames(40)
    _write(path, payloads, WriterOptions(chunk_bytes=32 << 10))
    data = path.read_bytes()
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    for cut_at in (chunks[3].chunk_start_offset + 100, len(data) - 30, chunks[0].chunk_start_offset - 3):
        cut = tmp_path / f"cut{cut_at}.mcap"
        cut.write_bytes(data[:cut_at])
        with pytest.raises(TruncatedRecordingError, match="truncated.*--allow-truncated"):
            list(reader.iter_messages(cut))
        got = [m.data for m in reader.iter_messages(cut, allow_truncated=True)]
        complete_chunks = [c for c in chunks if c.chunk_start_offset + c.chunk_length <= cut_at]
        # messages are 10 ms apart and chunks hold consecutive ones: count those up to the last complete chunk
        last_end = max((c.message_end_time for c in complete_chunks), default=-1)
        expected = sum(1 for i in range(len(payloads)) if 10_000_000_000 + i * 10_000_000 <= last_end)
        assert got == payloads[: len(got)]
        assert len(got) == expected
        info = reader.scan(cut)
        assert not info.complete and info.messages == len(got)
        # mcap's own non-seeking reader agrees on the complete part
        with open(cut, "rb") as f:
            theirs = []
            try:
                for _, _, m in NonSeekingReader(f).iter_messages(log_time_order=False):
                    theirs.append(m.data)
            except Exception:  # noqa: BLE001 - it raises at the cut; what it yielded before counts
                pass
        assert theirs[: len(got)] == got


def test_recover_writes_a_complete_file(tmp_path):
    path = tmp_path / "a.mcap"
    payloads = _frames(40)
    _write(path, payloads, WriterOptions(chunk_bytes=32 << 10))
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    n = recover(cut, tmp_path / "fixed.mcap")
    assert n > 0
    fixed = list(reader.iter_messages(tmp_path / "fixed.mcap"))
    assert [m.data for m in fixed] == payloads[:n]
    assert reader.scan(tmp_path / "fixed.mcap").metadata["harvest.recording"] == {"k": "v"}
    assert decode_all(tmp_path / "fixed.mcap")["messages"] == n
    with pytest.raises(RecordError, match="exists"):
        recover(cut, tmp_path / "fixed.mcap")


def test_corrupt_and_foreign_files_get_clear_errors(tmp_path):
    path = tmp_path / "a.mcap"
    _write(path, _frames(20), WriterOptions(chunk_bytes=32 << 10))
    data = bytearray(path.read_bytes())
    with open(path, "rb") as f:
        first = make_reader(f).get_summary().chunk_indexes[0]
    # flip bytes inside the first chunk's compressed data: its CRC (or zstd) must catch it
    mid = first.chunk_start_offset + first.chunk_length // 2
    data[mid : mid + 16] = bytes(b ^ 0xFF for b in data[mid : mid + 16])
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(CorruptRecordingError, match=r"bad\.mcap"):
        list(reader.iter_messages(bad))
    with pytest.raises(CorruptRecordingError, match="chunk"):
        reader.scan(bad)
    # a record length pointing far beyond the file
    data2 = bytearray(path.read_bytes())
    struct.pack_into("<Q", data2, first.chunk_start_offset + 1, 1 << 40)
    (tmp_path / "len.mcap").write_bytes(bytes(data2))
    with pytest.raises(RecordingFormatError):
        reader.scan(tmp_path / "len.mcap")
    (tmp_path / "text.mcap").write_text("hello, I am not an MCAP file at all\n")
    with pytest.raises(NotMcapError, match="not an MCAP"):
        list(reader.iter_messages(tmp_path / "text.mcap"))
    (tmp_path / "empty.mcap").write_bytes(b"")
    with pytest.raises(NotMcapError):
        reader.check(tmp_path / "empty.mcap")
    with pytest.raises(RecordingFormatError, match="no such file"):
        reader.check(tmp_path / "missing.mcap")
