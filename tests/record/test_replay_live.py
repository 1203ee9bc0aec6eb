"""A recording replayed into a running localiser process: restamped, looped, and replayed again with its own
stamps (time going backwards) — targets come out of every pass; a key the localiser publishes is refused
(issue 14)."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from harvest.v1 import targets_pb2
from harvest_core import joints
from harvest_core.keys import STREAMS
from harvest_record.writer import RecordingWriter, WriterOptions
from tests.helpers import WAIT_S, query_health, wait_alive, wait_until
from tests.localiser.synthetic import sphere_scene
from tests.localiser.test_pipeline import HOME_Q, frame_msg, masks_msg

from .conftest import Collector, make_targets, spawn

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROBOT = "panda0"
MS = 1_000_000
T0_NS = 5_000 * MS  # the recording's robot clock (sim time) starts at 5 s
SPAN_MS = 1_500  # > the localiser's 1 s restart gap, so a pass played again really jumps back
FRAME_EVERY_MS = 250
MASK_LATENCY_MS = 30  # perception's delay: masks are logged after their frame


def _recording(path) -> int:
    """Joint states at 100 Hz, a frame every 250 ms and its masks 30 ms later, as `harvest record` writes them."""
    s = sphere_scene()
    keys = {name: STREAMS[name].key(ROBOT, "wrist") for name in ("rgbd", "masks", "joint_state")}
    msgs = []
    for i, t_ms in enumerate(range(0, SPAN_MS, 10)):
        stamp = T0_NS + t_ms * MS
        msgs.append((stamp, "joint_state", joints.joint_state_msg(HOME_Q, np.zeros(7), stamp, i, ROBOT)))
    frames = list(range(0, SPAN_MS - 100, FRAME_EVERY_MS))
    for seq, t_ms in enumerate(frames):
        stamp = T0_NS + t_ms * MS
        msgs.append((stamp, "rgbd", frame_msg(s.depth_mm, seq=seq, stamp_ns=stamp)))
        masks = masks_msg([s.amodal], seq=seq, stamp_ns=stamp)
        masks.header.robot_id = ROBOT
        msgs.append((stamp + MASK_LATENCY_MS * MS, "masks", masks))
    with RecordingWriter(path, WriterOptions()) as w:
        for log_ns, name, msg in sorted(msgs, key=lambda m: m[0]):
            w.write(keys[name], msg.SerializeToString(), log_ns, msg.header.stamp_ns, type(msg))
    return len(frames)


def _stamps(collector: Collector) -> list[int]:
    return [targets_pb2.PickingTargets.FromString(d).header.stamp_ns for _, d, _ in collector.items]


def _recorded(stamp_ns: int, offset_s: float) -> int:
    """The recorded stamp a restamped one came from (the report rounds offsets to the microsecond)."""
    return round((stamp_ns - round(offset_s * 1e9)) / MS) * MS


def test_replay_into_a_running_localiser_restamped_looped_and_with_recorded_stamps(router, procs, tmp_path):
    path = tmp_path / "session.mcap"
    n_masks = _recording(path)
    recorded = [T0_NS + t * MS for t in range(0, SPAN_MS - 100, FRAME_EVERY_MS)]
    # A history of 1 s of joint states (the default holds 20 s): full after one pass, as on a robot after 20 s
    loc = spawn(["run", "localiser", "-e", router.endpoint, "--robot", ROBOT, "--joint-history-size", "100"],
                tmp_path, "localiser")  # fmt: skip
    procs.append(loc)
    wait_alive(router.session, ROBOT, "localiser", timeout=60.0, proc=loc.popen)
    targets = Collector(router.session, STREAMS["targets"].key(ROBOT))

    def health():
        return query_health(router.session, ROBOT, "localiser")

    def stats(name: str):
        h = health()
        key = STREAMS[name].key(ROBOT, "wrist")
        return next(s for s in (h.streams if h else []) if s.key == key)

    def replay(*extra: str) -> dict:
        rep = spawn(["replay", str(path), "-e", router.endpoint, "--wait-for-subscribers", "20", "--json", *extra],
                    tmp_path, f"replay-{len(procs)}")  # fmt: skip
        procs.append(rep)
        assert rep.wait(WAIT_S * 2) == 0, rep.stderr()
        return json.loads(rep.stdout().strip().splitlines()[-1])

    def settled(n_sent: int) -> bool:
        """Every replayed mask message has ended as targets or a counted drop."""
        m = stats("masks")
        return m.received == n_sent and m.processed + m.dropped == n_sent and len(targets) == m.processed

    # 1. restamped (the default), two passes: both accepted, stamps on the current clock and never going back
    t_start = time.time_ns()
    report = replay("--loop", "2")
    wait_until(lambda: settled(2 * n_masks), what=f"every mask of both passes to settle: {health()}")
    offsets = report["restamp_offsets_s"]
    assert len(offsets) == 2 and report["loops"] == 2
    stamps = _stamps(targets)
    assert all(t_start <= s <= time.time_ns() for s in stamps)  # the recording's 5 s became "now"
    passes = [[s for s in stamps if _recorded(s, off) in recorded] for off in offsets]
    assert all(passes) and min(passes[1]) > max(passes[0])  # both passes accepted; the loop did not go back
    assert sum(map(len, passes)) == len(stamps)
    assert all(len(targets_pb2.PickingTargets.FromString(d).targets) == 1 for _, d, _ in targets.items)

    # 2. the recorded stamps, twice: the robot clock jumps back from now to 5 s, then 1.5 s at the loop boundary
    n_before = len(stamps)
    report = replay("--loop", "2", "--keep-stamps")
    assert report["restamp_offsets_s"] == []
    wait_until(lambda: settled(4 * n_masks), what=f"every mask of the recorded-stamp passes to settle: {health()}")
    again = _stamps(targets)[n_before:]
    assert set(again) <= set(recorded) and len(again) > n_masks  # the second pass too: time went back and on
    h = health()
    assert h is not None and h.info["clock_restarts"] == "2"
    # Frames are best-effort (congestion DROP, as live): a frame lost in transit costs its mask, nothing else does.
    masks, frames = stats("masks"), stats("rgbd")
    frames_lost = 4 * n_masks - frames.received
    assert dict(masks.drop_reasons) == ({"no_frame": frames_lost} if frames_lost else {})

    # 3. a key that a live service publishes (the localiser's targets) is refused unless forced
    theirs = tmp_path / "targets.mcap"
    with RecordingWriter(theirs, WriterOptions()) as w:
        for i in range(3):
            msg = make_targets(i, T0_NS + i * 100 * MS)
            w.write(STREAMS["targets"].key(ROBOT), msg.SerializeToString(), T0_NS + i * 100 * MS, None, type(msg))
    refused = spawn(["replay", str(theirs), "-e", router.endpoint], tmp_path, "replay-refused")
    procs.append(refused)
    assert refused.wait(WAIT_S) == 2
    assert "live publishers already hold" in refused.stderr() and "panda0/localiser" in refused.stderr()
    forced = spawn(["replay", str(theirs), "-e", router.endpoint, "--force-live"], tmp_path, "replay-forced")
    procs.append(forced)
    assert forced.wait(WAIT_S) == 0, forced.stderr()
    targets.close()
    assert loc.terminate() == 0, loc.stderr()
    assert "joint history restarted" in loc.stderr()
