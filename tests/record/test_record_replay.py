"""Record and replay across real processes on loopback: byte-equal round trip, timing, selection, SIGKILL,
full-rate recording, and clear errors for broken files."""

from __future__ import annotations

import json
import signal
import time

import pytest

from harvest.v1 import perception_pb2
from harvest_core.keys import STREAMS
from harvest_core.pubsub import TypedPublisher, encoding_for
from harvest_record import reader
from harvest_record.writer import RecordingWriter, WriterOptions
from tests.helpers import WAIT_S, wait_matching, wait_until

from .conftest import (
    Collector,
    make_frame,
    make_masks,
    make_targets,
    processed,
    spawn,
    start_recorder,
)

pytestmark = pytest.mark.integration

RGBD = STREAMS["rgbd"].key("panda0", "wrist")
MASKS = STREAMS["masks"].key("panda0")
TARGETS = STREAMS["targets"].key("panda0")
TIMING_TOLERANCE_S = 0.050  # replayed arrival vs recorded log-time offset, 95th percentile (loaded 2-core CI box)
TIMING_WORST_S = 0.250  # any single message (a scheduler hiccup on a loaded CI box reached 55 ms)


def _publisher(session, name, key):
    st = STREAMS[name]
    return TypedPublisher(session, key, st.message, st.delivery)


def _summary(proc) -> dict:
    return json.loads(proc.stdout().strip().splitlines()[-1])


def test_round_trip_byte_equal_in_order_with_timing(router, procs, tmp_path):
    out = tmp_path / "session.mcap"
    rec = start_recorder(procs, router, tmp_path, out, "rgbd", "masks", "targets", "--json")
    for key in (RGBD, MASKS, TARGETS):
        wait_matching(router.session, key)
    pubs = {RGBD: _publisher(router.session, "rgbd", RGBD), MASKS: _publisher(router.session, "masks", MASKS),
            TARGETS: _publisher(router.session, "targets", TARGETS)}  # fmt: skip
    sent: list[tuple[str, bytes]] = []
    gaps = [0.02, 0.035, 0.05, 0.025, 0.08]  # irregular spacing, so timing is actually tested
    for i in range(30):
        stamp = 1_000_000_000 + i * 33_000_000
        for key, msg in (
            (RGBD, make_frame(i, stamp)),
            (MASKS, make_masks(i, stamp)),
            (TARGETS, make_targets(i, stamp)),
        ):
            if key == TARGETS and i % 3:
                continue
            data = msg.SerializeToString()
            pubs[key].put_bytes(data)
            sent.append((key, data))
            time.sleep(0.004)  # messages of one frame arrive apart, as from separate services
        time.sleep(gaps[i % len(gaps)])  # gaps between frames, as from a live stack
    wait_until(lambda: processed(router.session, MASKS) == 30, what="the recorder to write every mask message")
    assert rec.terminate() == 0, rec.stderr()
    summary = _summary(rec)
    assert summary["topics"][RGBD]["written"] == 30 and summary["topics"][MASKS]["written"] == 30
    assert summary["topics"][TARGETS]["written"] == 10
    assert summary["messages_dropped"] == 0

    recorded = [m for m in reader.iter_messages(out) if m.topic in pubs]
    for key in pubs:  # per-key order (see below for why not across keys)
        assert [m.data for m in recorded if m.topic == key] == [d for k, d in sent if k == key]
    assert len(recorded) == len(sent)
    by_payload = {(m.topic, m.data): m for m in recorded}
    # Foxglove channels exist and are in sync with their sources
    info = reader.scan(out)
    topics = {c.topic: c for c in info.channels.values()}
    assert topics[RGBD + "/foxglove/image"].messages == 30
    assert topics[MASKS + "/foxglove/annotations"].messages == 30
    assert topics[TARGETS + "/foxglove/tf"].messages == 10
    assert topics[RGBD].schema_name == "harvest.v1.RgbdFrame"
    assert "version.harvest-record" in info.metadata["harvest.recording"]

    collector = Collector(router.session, "harvest/panda0/**")
    try:
        rep = spawn(["replay", str(out), "-e", router.endpoint, "--wait-for-subscribers", "20", "--json", "--keep-stamps",
                     "-t", "harvest/*/camera/**", "-t", "harvest/*/perception/masks", "-t", "harvest/*/localiser/*"],
                    tmp_path, "replay")  # fmt: skip
        procs.append(rep)
        assert rep.wait(WAIT_S * 2) == 0, rep.stderr()
        wait_until(lambda: len([i for i in collector.items if i[0] in pubs]) >= len(sent), what="replayed messages")
    finally:
        collector.close()
    got = [i for i in collector.items if i[0] in pubs]
    # byte-equal and in order on every key (Zenoh orders per key; across keys of different priority, messages
    # published closer together than the timing tolerance may swap, live as in replay)
    for key in pubs:
        assert [d for k, d, _ in got if k == key] == [d for k, d in sent if k == key]
    assert len(got) == len(sent)  # nothing else on these keys
    assert collector.encodings >= {str(encoding_for(STREAMS["rgbd"].message))}
    # timing: arrival offsets follow the recorded log-time offsets, once the constant transport latency is removed
    lag = [rx - by_payload[(k, d)].log_time_ns / 1e9 for k, d, rx in got]
    base = sorted(lag)[len(lag) // 2]
    errors = sorted(abs(v - base) for v in lag)
    p95, worst = errors[int(0.95 * (len(errors) - 1))], errors[-1]
    assert p95 < TIMING_TOLERANCE_S, f"95th-percentile timing error {p95 * 1e3:.1f} ms"
    assert worst < TIMING_WORST_S, f"worst timing error {worst * 1e3:.1f} ms"
    rep_summary = _summary(rep)
    assert rep_summary["messages"] == len(sent)
    assert any("foxglove" in t for t in rep_summary["skipped"])  # derived channels are never replayed


def _synthetic_recording(path, n=20, dt_ns=50_000_000):
    sent = []
    with RecordingWriter(path, WriterOptions()) as w:
        for i in range(n):
            t = 5_000_000_000 + i * dt_ns
            for key, msg in ((RGBD, make_frame(i, t)), (MASKS, make_masks(i, t))):
                data = msg.SerializeToString()
                w.write(key, data, t, t, type(msg))
                sent.append((key, data, t))
    return sent


def test_replay_selection_start_offset_rate_and_loop(router, procs, tmp_path):
    path = tmp_path / "synthetic.mcap"
    sent = _synthetic_recording(path)
    collector = Collector(router.session, "harvest/**")
    try:
        rep = spawn(["replay", str(path), "-e", router.endpoint, "--wait-for-subscribers", "20", "--json", "--keep-stamps",
                     "-t", "harvest/*/perception/masks", "--start", "0.5", "--rate", "4", "--loop", "2"],
                    tmp_path, "replay")  # fmt: skip
        procs.append(rep)
        assert rep.wait(WAIT_S * 2) == 0, rep.stderr()
    finally:
        collector.close()
    expected = [d for k, d, t in sent if k == MASKS and t >= 5_000_000_000 + 500_000_000]
    assert len(expected) == 10
    got = [(k, d, t) for k, d, t in collector.items if k.startswith("harvest/panda0/")]
    assert [d for _, d, _ in got] == expected * 2
    assert {k for k, _, _ in got} == {MASKS}
    # rate 4: each pass spans 0.45 s of log time -> ~0.11 s
    first_pass = [t for _, _, t in got[:10]]
    assert first_pass[-1] - first_pass[0] == pytest.approx(0.45 / 4, abs=TIMING_TOLERANCE_S)
    assert _summary(rep)["loops"] == 2


def test_recorder_killed_with_sigkill_leaves_complete_chunks_readable(router, procs, tmp_path):
    out = tmp_path / "killed.mcap"
    chunk = 64 << 10
    rec = start_recorder(procs, router, tmp_path, out, "masks", "--chunk-size", str(chunk / (1 << 20)),
                         "--flush-interval", "600", "--no-foxglove")  # fmt: skip
    wait_matching(router.session, MASKS)
    pub = _publisher(router.session, "masks", MASKS)
    sent = [make_masks(i, 1_000 + i, w=320, h=240, n=6).SerializeToString() for i in range(300)]
    for data in sent:
        pub.put_bytes(data)
    wait_until(lambda: processed(router.session, MASKS) == len(sent), what="the recorder to take every message")
    rec.popen.send_signal(signal.SIGKILL)
    rec.popen.wait(WAIT_S)

    with pytest.raises(Exception, match="truncated"):
        reader.check(out)
    got = [m.data for m in reader.iter_messages(out, allow_truncated=True)]
    # every message read is byte-equal to a sent one, in order, and at most one chunk's worth is missing
    assert got == sent[: len(got)]
    per_chunk = chunk // min(len(d) for d in sent) + 1
    assert len(got) >= len(sent) - per_chunk, (len(got), len(sent))
    # the tools agree: mcap-info says truncated (exit 3), replay refuses, then plays it when allowed
    info = spawn(["mcap-info", str(out), "--json", "--decode"], tmp_path, "info")
    assert info.wait(WAIT_S) == 3
    d = json.loads(info.stdout())
    assert d["complete"] is False and d["messages"] == len(got) and d["decoded"]["failed"] == 0
    refused = spawn(["replay", str(out), "-e", router.endpoint], tmp_path, "replay-refused")
    assert refused.wait(WAIT_S) == 2
    assert "truncated" in refused.stderr() and "--allow-truncated" in refused.stderr()
    fixed = tmp_path / "fixed.mcap"
    rc = spawn(["mcap-recover", str(out), "-o", str(fixed)], tmp_path, "recover").wait(WAIT_S)
    assert rc == 0
    assert [m.data for m in reader.iter_messages(fixed)] == got


def test_full_rate_recording_loses_nothing_it_reports_written(router, procs, tmp_path):
    out = tmp_path / "full.mcap"
    rec = start_recorder(procs, router, tmp_path, out, "rgbd", "masks", "--json")
    wait_matching(router.session, RGBD)
    wait_matching(router.session, MASKS)
    frames = [make_frame(i, 10_000 + i, w=640, h=480).SerializeToString() for i in range(60)]
    masks = [make_masks(i, 10_000 + i, w=640, h=480, n=8).SerializeToString() for i in range(60)]
    pf, pm = _publisher(router.session, "rgbd", RGBD), _publisher(router.session, "masks", MASKS)
    period = 1 / 30
    t0 = time.monotonic()
    for i, (f, m) in enumerate(zip(frames, masks, strict=True)):
        pf.put_bytes(f)
        pm.put_bytes(m)
        delay = t0 + (i + 1) * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)  # pacing the publisher at 30 Hz, not synchronisation
    wait_until(lambda: processed(router.session, MASKS) == len(masks), what="every mask message written")
    assert rec.terminate() == 0, rec.stderr()
    s = _summary(rec)
    in_file = {}
    for m in reader.iter_messages(out):
        in_file.setdefault(m.topic, []).append(m.data)
    for key, payloads in ((RGBD, frames), (MASKS, masks)):
        t = s["topics"][key]
        assert len(in_file[key]) == t["written"]  # what it says it wrote is in the file ...
        assert t["received"] == t["written"] + sum(t["dropped"].values())  # ... and every loss is reported
        got = in_file[key]
        it = iter(payloads)
        assert all(any(g == p for p in it) for g in got)  # byte-equal, in publication order
    assert s["topics"][MASKS]["written"] == len(masks)  # a reliable stream loses nothing at 30 Hz


@pytest.mark.parametrize(
    ("content", "needle"),
    [(b"garbage bytes, not mcap\n" * 10, "not an MCAP file"), (None, "truncated")],
)
def test_replay_of_broken_files_fails_clearly(router, procs, tmp_path, content, needle):
    path = tmp_path / "broken.mcap"
    if content is None:
        good = tmp_path / "good.mcap"
        _synthetic_recording(good)
        content = good.read_bytes()[:-1000]
    path.write_bytes(content)
    p = spawn(["replay", str(path), "-e", router.endpoint], tmp_path, "replay")
    procs.append(p)
    assert p.wait(WAIT_S) == 2
    err = p.stderr()
    assert needle in err and str(path) in err
    assert "Traceback" not in err
    missing = spawn(["replay", str(tmp_path / "nope.mcap"), "-e", router.endpoint], tmp_path, "replay-missing")
    assert missing.wait(WAIT_S) == 2 and "no such file" in missing.stderr()


def test_replay_never_moves_a_robot_unless_asked(tmp_path):
    """A live arm executed a replayed HARVEST: actuation streams are skipped unless --actuation is given."""
    from harvest.v1 import arm_pb2, health_pb2, joint_pb2
    from harvest_record.config import ReplayConfig
    from harvest_record.replay import plan

    path = tmp_path / "with-commands.mcap"
    actuation = {
        "harvest/panda0/arm/command": arm_pb2.ArmCommand(command_id=1, type=arm_pb2.ARM_COMMAND_HARVEST),
        "harvest/panda0/arm/joint_trajectory": joint_pb2.JointTrajectory(),
        "harvest/panda0/arm/gripper_command": joint_pb2.GripperCommand(width_m=0.0),
        "harvest/panda0/arm/reset": arm_pb2.ArmCommand(command_id=2, type=arm_pb2.ARM_COMMAND_RESET),
        "harvest/panda0/arm/estop": arm_pb2.ArmCommand(command_id=3, type=arm_pb2.ARM_COMMAND_ESTOP),
        # a replayed heartbeat would keep a robot's watchdog satisfied for a commander that is gone
        "harvest/panda0/heartbeat/arm": health_pb2.Heartbeat(service="arm", period_s=0.05),
    }
    with RecordingWriter(path, WriterOptions()) as w:
        t = 5_000_000_000
        w.write(MASKS, make_masks(0, t).SerializeToString(), t, t, perception_pb2.InstanceMasks)
        for key, msg in actuation.items():
            w.write(key, msg.SerializeToString(), t, t, type(msg))
    safe = plan(ReplayConfig(input=str(path)))
    assert set(safe.streams) == {MASKS}
    for key in actuation:
        assert "--actuation" in safe.skipped[key]
    asked = plan(ReplayConfig(input=str(path), actuation=True))
    assert set(asked.streams) == {MASKS, *actuation}
