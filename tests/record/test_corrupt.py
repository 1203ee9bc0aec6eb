"""A damaged recording is one clear error from every reader, and a replay of it publishes nothing; a replayed
command is stamped with the time it is published (issue 31, attack 5).

Before: 64 bytes flipped inside a zstd chunk raised an uncaught ``ZstdError`` (a traceback), and a replay with
``--actuation --force-live`` had already published the ArmCommand recorded before the damage, with its recorded
stamp.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from harvest.v1 import arm_pb2, joint_pb2, perception_pb2
from harvest_core.keys import STREAMS
from harvest_core.session import ZenohSettings, open_session
from harvest_record import reader
from harvest_record.config import ReplayConfig
from harvest_record.errors import CorruptRecordingError, RecordingFormatError
from harvest_record.inspect import decode_all, recover
from harvest_record.replay import Replayer, plan
from harvest_record.writer import RecordingWriter, WriterOptions

from .conftest import make_frame, make_masks

ROBOT = "panda0"
COMMAND = STREAMS["arm_command"].key(ROBOT)
TRAJECTORY = STREAMS["joint_trajectory"].key(ROBOT)
GRIPPER = STREAMS["gripper_command"].key(ROBOT)
RGBD = STREAMS["rgbd"].key(ROBOT, "wrist")
MASKS = STREAMS["masks"].key(ROBOT)
T0_NS = 5_000_000_000  # the recording's clock: 5 s (a simulator's), long past on the wall clock
FLIP = 64


def _harvest_command(stamp_ns: int) -> arm_pb2.ArmCommand:
    cmd = arm_pb2.ArmCommand(command_id=1, type=arm_pb2.ARM_COMMAND_HARVEST)
    cmd.header.stamp_ns, cmd.header.robot_id = stamp_ns, ROBOT
    return cmd


def recording_with_a_command(path: Path, frames: int = 40) -> Path:
    """A HARVEST command first, then frames in small zstd chunks (the damage lands after the command)."""
    with RecordingWriter(path, WriterOptions(chunk_bytes=32 * 1024)) as w:
        cmd = _harvest_command(T0_NS)
        w.write(COMMAND, cmd.SerializeToString(), T0_NS, T0_NS, arm_pb2.ArmCommand)
        for i in range(frames):
            t = T0_NS + (i + 1) * 33_000_000
            f = make_frame(i, t, w=96, h=72)
            w.write(RGBD, f.SerializeToString(), t, t, type(f))
    return path


def flipped(src: Path, dst: Path, at: int, n: int = FLIP) -> Path:
    b = bytearray(src.read_bytes())
    for k in range(n):
        b[at + k] ^= 0xFF
    dst.write_bytes(bytes(b))
    return dst


def _readers(path: Path, tmp: Path):
    """Every way harvest_record reads a recording."""
    out = tmp / "recovered.mcap"
    return {
        "validate": lambda: reader.validate(path),
        "check": lambda: reader.check(path),
        "scan": lambda: reader.scan(path),
        "iter_messages": lambda: list(reader.iter_messages(path)),
        "channels": lambda: reader.channels(path),
        "time_range": lambda: reader.time_range(path),
        "decode_all": lambda: decode_all(path),
        "recover": lambda: recover(path, out, overwrite=True),
        "replay plan": lambda: plan(ReplayConfig(input=str(path), actuation=True, force_live=True)),
    }


def test_flipped_bytes_anywhere_are_a_clear_error_from_every_reader(tmp_path):
    """64 bytes flipped at offsets across the whole file: each reader either reads it or raises a
    RecordingFormatError that names the file; no other exception (before: ZstdError)."""
    good = recording_with_a_command(tmp_path / "good.mcap")
    size = good.stat().st_size
    seen_decompression = 0
    for at in range(8, size - FLIP, size // 60):
        bad = flipped(good, tmp_path / "bad.mcap", at)
        for name, read in _readers(bad, tmp_path).items():
            try:
                read()
            except RecordingFormatError as exc:
                assert str(bad) in str(exc), (name, at, exc)
                assert "\n" not in str(exc), (name, at, exc)
                seen_decompression += "decompression" in str(exc)
            except Exception as exc:  # noqa: BLE001 - the point of the test
                pytest.fail(f"{name} on 64 bytes flipped at byte {at}: {type(exc).__name__}: {exc}")
        # a file that validates is a file every reader reads whole
        try:
            reader.validate(bad)
        except RecordingFormatError:
            continue
        assert len(list(reader.iter_messages(bad))) == reader.scan(bad).messages
    assert seen_decompression, "no flip landed inside a compressed frame: the ZstdError case was not exercised"


def _mid_chunk_flip(good: Path, tmp: Path) -> Path:
    """The attack's file: 64 bytes flipped in the middle of the file, inside a chunk after the command's."""
    return flipped(good, tmp / "flipped.mcap", good.stat().st_size // 2)


class _Sink:
    """An in-process Zenoh peer that records what the replayer publishes on ``harvest/**``."""

    def __init__(self) -> None:
        self.session = open_session(ZenohSettings(mode="peer", connect=[], listen=[]))
        self.got: list[tuple[str, bytes, int]] = []
        self._lock = threading.Lock()
        self._sub = self.session.declare_subscriber("harvest/**", self._on)

    def _on(self, sample) -> None:
        with self._lock:
            self.got.append((str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()))

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


@pytest.fixture
def sink():
    s = _Sink()
    yield s
    s.close()


def test_a_damaged_recording_replayed_with_actuation_publishes_nothing(tmp_path, sink):
    bad = _mid_chunk_flip(recording_with_a_command(tmp_path / "good.mcap"), tmp_path)
    cfg = ReplayConfig(input=str(bad), actuation=True, force_live=True, fast=True)
    with pytest.raises(CorruptRecordingError, match="chunk") as err:
        Replayer(sink.session, cfg).run()
    assert str(bad) in str(err.value)
    assert sink.got == []  # refused before a publisher was declared: nothing can still be in flight


@pytest.mark.parametrize("keep_stamps", [False, True])
def test_replayed_commands_carry_the_time_they_are_published(tmp_path, sink, keep_stamps):
    """A HARVEST, a trajectory and a gripper command recorded at t = 5 s come out stamped now (with or without
    --keep-stamps); the frames keep the pass offset (or their recorded stamps)."""
    path = tmp_path / "commands.mcap"
    traj = joint_pb2.JointTrajectory()
    traj.header.stamp_ns = T0_NS + 2_000_000
    grip = joint_pb2.GripperCommand(width_m=0.0)  # recorded without a header: it gets one
    with RecordingWriter(path, WriterOptions()) as w:
        w.write(MASKS, make_masks(0, T0_NS).SerializeToString(), T0_NS, T0_NS, perception_pb2.InstanceMasks)
        w.write(COMMAND, _harvest_command(T0_NS + 1_000_000).SerializeToString(), T0_NS + 1_000_000, T0_NS,
                arm_pb2.ArmCommand)  # fmt: skip
        w.write(TRAJECTORY, traj.SerializeToString(), T0_NS + 2_000_000, T0_NS, joint_pb2.JointTrajectory)
        w.write(GRIPPER, grip.SerializeToString(), T0_NS + 3_000_000, T0_NS, joint_pb2.GripperCommand)
    before = time.time_ns()
    rep = Replayer(sink.session, ReplayConfig(input=str(path), actuation=True, keep_stamps=keep_stamps)).run()
    assert sum(rep.published.values()) == 4
    from tests.helpers import wait_until

    wait_until(lambda: len(sink.got) == 4, what="the four replayed messages")
    by_key = {k: (d, t) for k, d, t in sink.got}
    for key, typ in ((COMMAND, arm_pb2.ArmCommand), (TRAJECTORY, joint_pb2.JointTrajectory),
                     (GRIPPER, joint_pb2.GripperCommand)):  # fmt: skip
        data, received = by_key[key]
        stamp = typ.FromString(data).header.stamp_ns
        assert before <= stamp <= received, (key, stamp - before)
    masks = perception_pb2.InstanceMasks.FromString(by_key[MASKS][0])
    if keep_stamps:
        assert masks.header.stamp_ns == T0_NS
    else:
        assert before - 1_000_000_000 < masks.header.stamp_ns <= by_key[MASKS][1]


@pytest.mark.integration
def test_real_replay_of_a_flipped_recording_with_actuation_moves_nothing(router, procs, tmp_path):
    """`harvest replay --actuation --force-live` on the attack's file: exit 2, one line naming the file and the
    damaged chunk, no traceback, and a subscriber on arm/command sees nothing. The intact file, replayed the same
    way, does reach the subscriber (the subscriber works), stamped now."""
    from tests.helpers import WAIT_S, wait_until

    from .conftest import Collector, spawn

    good = recording_with_a_command(tmp_path / "good.mcap")
    bad = _mid_chunk_flip(good, tmp_path)
    commands = Collector(router.session, COMMAND)
    try:
        p = spawn(["replay", str(bad), "--actuation", "--force-live", "--fast", "-e", router.endpoint],
                  tmp_path, "replay-bad")  # fmt: skip
        procs.append(p)
        assert p.wait(WAIT_S) == 2
        err = p.stderr()
        assert "Traceback" not in err and "ZstdError" not in err
        lines = [ln for ln in err.splitlines() if str(bad) in ln]
        assert len(lines) == 1 and "chunk" in lines[0], err
        for cmd in (["mcap-info", str(bad)], ["mcap-info", "--decode", str(bad)],
                    ["mcap-recover", str(bad), "-o", str(tmp_path / "rec.mcap")]):  # fmt: skip
            q = spawn(cmd, tmp_path, cmd[0])
            procs.append(q)
            assert q.wait(WAIT_S) in (1, 2), cmd
            assert "Traceback" not in q.stderr() and str(bad) in q.stderr(), (cmd, q.stderr())
        model = tmp_path / "model.onnx"
        model.write_bytes(b"not read: the recording is refused first")
        q = spawn(["reinfer", str(bad), "--model", str(model), "-o", str(tmp_path / "re.mcap")], tmp_path, "reinfer")
        procs.append(q)
        assert q.wait(WAIT_S) in (1, 2)
        assert "Traceback" not in q.stderr() and str(bad) in q.stderr(), q.stderr()
        assert not (tmp_path / "re.mcap").exists()
        assert len(commands) == 0

        before = time.time_ns()
        ok = spawn(["replay", str(good), "--actuation", "--force-live", "--fast", "-e", router.endpoint,
                    "--wait-for-subscribers", "10"], tmp_path, "replay-good")  # fmt: skip
        procs.append(ok)
        assert ok.wait(WAIT_S) == 0, ok.stderr()
        wait_until(lambda: len(commands) == 1, what="the intact file's command")
        stamp = arm_pb2.ArmCommand.FromString(commands.items[0][1]).header.stamp_ns
        assert stamp >= before
    finally:
        commands.close()


@pytest.mark.parametrize(("host", "insecure", "ok"), [("127.0.0.1", False, True), ("localhost", False, True),
                         ("0.0.0.0", False, False), ("192.168.1.20", False, False), ("0.0.0.0", True, True)])  # fmt: skip
def test_the_foxglove_bridge_serves_off_loopback_only_with_insecure(host, insecure, ok):
    """The same rule as a Zenoh listen endpoint (tests/core/test_secure_listen.py) for the plain WebSocket."""
    from harvest_core.errors import ConfigError
    from harvest_record.bridge import check_host
    from harvest_record.config import BridgeConfig

    cfg = BridgeConfig(host=host, zenoh=ZenohSettings(insecure=insecure))
    if ok:
        check_host(cfg)
    else:
        with pytest.raises(ConfigError, match="--insecure"):
            check_host(cfg)


def test_a_recorded_command_that_does_not_parse_is_skipped_not_a_traceback(tmp_path, sink):
    """Intact file, damaged payload: the CRC is the writer's, the bytes are not an ArmCommand."""
    path = tmp_path / "junk-command.mcap"
    with RecordingWriter(path, WriterOptions()) as w:
        w.write(MASKS, make_masks(0, T0_NS).SerializeToString(), T0_NS, T0_NS, perception_pb2.InstanceMasks)
        w.write(COMMAND, b"\xff\xff\xff\xff", T0_NS + 1, T0_NS, arm_pb2.ArmCommand)
    rep = Replayer(sink.session, ReplayConfig(input=str(path), actuation=True, fast=True)).run()
    assert rep.published == {MASKS: 1} and rep.unparseable == {COMMAND: 1}
