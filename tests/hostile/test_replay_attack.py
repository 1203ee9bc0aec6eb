"""Attack 5 of issue 31 against the real stack: a recording of a HARVEST with 64 bytes flipped mid-file, played
with `harvest replay --actuation --force-live` beside the live arm. Before: the command reached the arm (the
replay failed only at the damaged chunk, after it), then an uncaught ZstdError. Now: the replay reads the whole
file first and publishes nothing; the arm receives no command, the robot does not move (conftest's
``nothing_crashes_nothing_moves``), and the error is one line.
"""

from __future__ import annotations

import logging
import subprocess
import time

import pytest

from harvest.v1 import arm_pb2
from harvest_core.keys import stream
from harvest_record.writer import RecordingWriter, WriterOptions
from tests.conftest import HARVEST, subprocess_env
from tests.record.conftest import make_frame
from tests.record.test_corrupt import flipped

from .conftest import ROBOT

pytestmark = pytest.mark.integration
log = logging.getLogger(__name__)


def _recording(path, now_ns: int):
    """A HARVEST for this robot, stamped as live, then frames: the damage lands in a chunk after the command."""
    cmd = arm_pb2.ArmCommand(command_id=4242, type=arm_pb2.ARM_COMMAND_HARVEST)
    cmd.header.stamp_ns, cmd.header.robot_id = now_ns, ROBOT
    with RecordingWriter(path, WriterOptions(chunk_bytes=32 * 1024)) as w:
        w.write(stream("arm_command").key(ROBOT), cmd.SerializeToString(), now_ns, now_ns, arm_pb2.ArmCommand)
        for i in range(40):
            t = now_ns + (i + 1) * 33_000_000
            f = make_frame(i, t, w=96, h=72, robot=ROBOT)
            w.write(stream("rgbd").key(ROBOT, "wrist"), f.SerializeToString(), t, t, type(f))
    return path


def test_a_damaged_recording_replayed_with_actuation_never_reaches_the_arm(stack, tmp_path):
    good = _recording(tmp_path / "harvest.mcap", time.time_ns())
    bad = flipped(good, tmp_path / "flipped.mcap", good.stat().st_size // 2)
    key = stream("arm_command").key(ROBOT)
    before = stack.counters("arm", key)
    r = subprocess.run(
        [HARVEST, "replay", str(bad), "--actuation", "--force-live", "--fast", "--connect", stack.endpoint],
        capture_output=True, text=True, timeout=120, env=subprocess_env(),
    )  # fmt: skip
    log.info("replay of %s: exit %d, %s", bad.name, r.returncode, r.stderr.strip().splitlines()[-1:])
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and str(bad) in r.stderr and "chunk" in r.stderr
    # the replay exited before it declared a publisher: nothing of it can still be on the way to the arm
    after = stack.counters("arm", key)
    assert after.received == before.received, (before, after)
