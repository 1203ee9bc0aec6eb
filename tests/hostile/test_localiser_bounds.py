"""Bounded work per mask message and per camera in the localiser (issue 31, attacks 3 and 4), against the real
services in their own processes (conftest's ``stack``): the sim at 2 Hz with ground-truth masks, the oracle
perception, the localiser. Every test ends with conftest's ``nothing_crashes_nothing_moves``. Measured figures
are logged (``-o log_cli=true``) and recorded in docs/fault-table.md."""

from __future__ import annotations

import logging
import subprocess
import sys
import time
from dataclasses import dataclass, field

import numpy as np
import pytest
import zenoh

from harvest.v1 import camera_pb2, perception_pb2
from harvest_core.keys import stream
from harvest_core.masks import encode_mask
from harvest_core.pubsub import TypedSubscriber, encoding_for
from tests.conftest import subprocess_env
from tests.helpers import wait_until

from .conftest import BOMB_ROBOT, ROBOT
from .frame_flood import tiny_frame

pytestmark = pytest.mark.integration
log = logging.getLogger(__name__)

MASKS = stream("masks")
RGBD = stream("rgbd")
TARGETS = stream("targets")


def _put(session, key: str, msg) -> None:
    session.put(
        key, msg.SerializeToString(), encoding=encoding_for(type(msg)), congestion_control=zenoh.CongestionControl.BLOCK
    )


def _live_frame(stack, robot: str = ROBOT) -> camera_pb2.RgbdFrame:
    frames = TypedSubscriber(stack.session, RGBD.key(robot), RGBD.message, RGBD.delivery)
    try:
        return wait_until(lambda: frames.recv(timeout=1.0), 15.0, "a live frame").message
    finally:
        frames.close()


@dataclass
class Arrivals:
    """Monotonic arrival times of the localiser's target sets and of the oracle's mask messages, by frame seq."""

    targets: dict[int, float] = field(default_factory=dict)
    masks: dict[int, float] = field(default_factory=dict)

    def between(self, which: str, t0: float, t1: float) -> int:
        return sum(t0 <= t < t1 for t in list(getattr(self, which).values()))

    def delivered(self, t0: float, t1: float, within_s: float) -> int:
        """Mask messages that arrived in [t0, t1) and whose target set followed within ``within_s``."""
        masks, targets = dict(self.masks), dict(self.targets)
        return sum(t0 <= t < t1 and targets.get(seq, float("inf")) - t <= within_s for seq, t in masks.items())


def _listen(stack) -> tuple[Arrivals, list]:
    got = Arrivals()

    def on_targets(item) -> None:
        got.targets.setdefault(item.message.header.seq, time.monotonic())

    def on_masks(item) -> None:
        if item.message.model_id == "oracle":
            got.masks.setdefault(item.message.header.seq, time.monotonic())

    subs = [
        TypedSubscriber(stack.session, TARGETS.key(ROBOT), TARGETS.message, TARGETS.delivery, on_message=on_targets),
        TypedSubscriber(stack.session, MASKS.key(ROBOT), MASKS.message, MASKS.delivery, on_message=on_masks),
    ]
    return got, subs


def _instance_bomb(frame: camera_pb2.RgbdFrame, n: int) -> perception_pb2.InstanceMasks:
    """The attack's message: a real frame's seq and stamp, ``n`` valid 20 x 20 masks inside the frame."""
    msg = perception_pb2.InstanceMasks(
        camera_id=frame.camera_id, image_width=frame.width, image_height=frame.height, model_id="evil"
    )
    msg.header.robot_id, msg.header.seq, msg.header.stamp_ns = ROBOT, frame.header.seq, frame.header.stamp_ns
    mask = np.ones((20, 20), bool)
    one = perception_pb2.InstanceMask(score=0.9)
    one.amodal_mask.CopyFrom(encode_mask(mask, perception_pb2.MASK_CODEC_RLE))
    one.amodal_mask.x, one.amodal_mask.y = frame.width // 2 - 10, frame.height // 2 - 10
    one.box.x_min, one.box.y_min = one.amodal_mask.x, one.amodal_mask.y
    one.box.x_max, one.box.y_max = one.amodal_mask.x + 20, one.amodal_mask.y + 20
    msg.instances.extend([one] * n)
    return msg


def test_a_200000_instance_message_is_refused_whole_at_once_and_the_targets_flow_on(stack):
    """The attack: one InstanceMasks of 200 000 valid 20 x 20 masks with a real frame's seq and stamp blocked the
    localiser's loop for about 8 minutes (0 targets, 27 real mask messages dropped queue_full)."""
    mk = MASKS.key(ROBOT)
    got, subs = _listen(stack)
    try:
        wait_until(lambda: got.targets, 30.0, "targets before the attack")
        frame = _live_frame(stack)
        bomb = _instance_bomb(frame, 200_000)
        before = stack.counters("localiser", mk)
        t0 = time.monotonic()
        _put(stack.session, mk, bomb)
        after = wait_until(
            lambda: (
                (c := stack.counters("localiser", mk)).drop_reasons["too_many_instances"]
                >= before.drop_reasons["too_many_instances"] + 1
                and c
            ),
            30.0,
            "the 200 000-instance message refused",
        )
        refused_s = time.monotonic() - t0
        t1 = time.monotonic()
        wait_until(lambda: got.between("targets", t1, float("inf")) >= 4, 30.0, "targets after the attack")
        flowing_s = time.monotonic() - t1
    finally:
        for s in subs:
            s.close()
    log.info(
        "InstanceMasks of 200 000 instances (%.1f MB): refused (too_many_instances) within %.2f s of the put "
        "(health polling included); 4 target sets %.1f s after",
        bomb.ByteSize() / 1e6,
        refused_s,
        flowing_s,
    )
    assert after.drop_reasons["too_many_instances"] == before.drop_reasons["too_many_instances"] + 1  # once
    for reason in ("bad_mask", "no_depth", "empty_mask", "over_budget"):  # no instance of it was looked at
        assert after.drop_reasons[reason] - before.drop_reasons[reason] < 1000, (reason, dict(after.drop_reasons))
    assert after.drop_reasons["queue_full"] == before.drop_reasons["queue_full"]
    assert refused_s < 10.0  # before: about 8 minutes of work
    assert flowing_s < 10.0  # 4 sets at 2 Hz: 2 s unloaded


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far."""
    import os

    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


TTL_S = 2.0  # the targets' time to live (LocaliserConfig.ttl_s): a set later than this is of no use to the arm
LATE_S = 6.0  # how long after a window its last sets may still come to count as delivered at all


@dataclass
class Window:
    targets: int  # target sets that arrived in the window
    masks: int  # the oracle's mask messages that arrived in it
    in_ttl: int  # of those, the ones whose target set followed within the TTL
    delivered: int  # ... and within LATE_S


def _window(got: Arrivals, seconds: float) -> Window:
    t0 = time.monotonic()
    time.sleep(seconds)  # a measurement window, not a synchronisation: the arrivals are counted by their times
    t1 = time.monotonic()
    n_masks = got.between("masks", t0, t1)
    wait_until(lambda: time.monotonic() > t1 + LATE_S, LATE_S + 5.0, "the last sets of the window", poll=0.1)
    return Window(got.between("targets", t0, t1), n_masks, got.delivered(t0, t1, TTL_S), got.delivered(t0, t1, LATE_S))


def test_a_flood_of_2x2_frames_on_the_localisers_own_camera_key_leaves_the_targets_flowing(stack):
    """The attack: 2 x 2 RgbdFrames with new seqs at full rate on camera/wrist/rgbd pushed the real frames out of
    the localiser's per-camera cache: 0 target sets in 10 s, against 30 in the baseline. The baseline and the flood
    are measured here in one run, 10 s each (the sim's frames come at 2 Hz: about 20 sets a window)."""
    from harvest_localiser.config import LocaliserConfig

    key, masks_key = RGBD.key(ROBOT), MASKS.key(ROBOT)
    window_s = 15.0  # 30 frames at 2 Hz: the baseline counted 30 sets
    flood_s = window_s + TTL_S + 6.0  # on from before the window opens until its last sets' TTL has run
    got, subs = _listen(stack)
    try:
        wait_until(lambda: len(got.targets) >= 2, 30.0, "targets before the flood")
        pid = stack.procs["localiser"].pid
        c0, w0 = _cpu_s(pid), time.monotonic()
        base = _window(got, window_s)
        cpu_base = (_cpu_s(pid) - c0) / (time.monotonic() - w0)
        frame = _live_frame(stack)
        before, masks_before = stack.counters("localiser", key), stack.counters("localiser", masks_key)
        args = [stack.endpoint, ROBOT, key, frame.camera_id, str(frame.header.stamp_ns), str(flood_s)]
        t_flood = time.monotonic()
        flood = subprocess.Popen(
            [sys.executable, "-m", "tests.hostile.frame_flood", *args],
            env=subprocess_env(),
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            wait_until(  # the flood is on: the localiser receives its frames
                lambda: stack.counters("localiser", key).received >= before.received + 200, 20.0, "the flood arriving"
            )
            c0, w0 = _cpu_s(pid), time.monotonic()
            during = _window(got, window_s)
            cpu_flood = (_cpu_s(pid) - c0) / (time.monotonic() - w0)
            after, masks_after = stack.counters("localiser", key), stack.counters("localiser", masks_key)
            latency = stack.health("localiser").info.get("frame_to_target_ms", "?")
            sent = int(flood.communicate(timeout=60)[0].strip() or 0)
            flood_s = time.monotonic() - t_flood
        finally:
            if flood.poll() is None:
                flood.kill()
        _quiet(stack, key)
    finally:
        for sub in subs:
            sub.close()

    def delta(now, then) -> dict[str, int]:
        return {r: n - then.drop_reasons[r] for r, n in now.drop_reasons.items() if n != then.drop_reasons[r]}

    frame_drops, mask_drops = delta(after, before), delta(masks_after, masks_before)
    received = after.received - before.received
    log.info(
        "2x2 flood on %s: %d frames sent in %.1f s, %d received by the localiser meanwhile, drops %s. Target sets "
        "in %.0f s, baseline / flood: %d / %d arrived (ratio %.2f), %d / %d mask messages, %d / %d of them with "
        "their set within the %.0f s TTL (ratio %.2f), %d / %d at all. Mask drops in the flood %s; frame to target ms %s; "
        "localiser CPU %.0f %% / %.0f %%, load average %s",
        key,
        sent,
        flood_s,
        received,
        frame_drops,
        window_s,
        base.targets,
        during.targets,
        during.targets / max(base.targets, 1),
        base.masks,
        during.masks,
        base.in_ttl,
        during.in_ttl,
        TTL_S,
        during.in_ttl / max(base.in_ttl, 1),
        base.delivered,
        during.delivered,
        mask_drops,
        latency,
        cpu_base * 100,
        cpu_flood * 100,
        open("/proc/loadavg").read().split()[0],
    )
    assert sent > 5000  # it was a flood
    assert base.targets >= window_s  # 2 Hz: 30, fewer on a loaded machine
    assert not mask_drops, mask_drops  # no mask message of the flood's time lost its frame (no_frame) or its turn
    # the goal of the issue: target sets flow at >= 0.8x the baseline (one set of slack for the window's edges)
    assert during.targets >= 0.8 * base.targets - 1, (during, base)
    assert during.delivered >= during.masks - 1, during  # every mask message of the flood ended as targets
    # the flood was refused before any copy, but for the rate bound's share of it
    admitted_at_most = LocaliserConfig().max_frame_rate_hz * flood_s + 2 * window_s * 2 + 50
    assert frame_drops.get("rate_limited", 0) >= received - admitted_at_most, (frame_drops, received)


def _quiet(stack, key: str) -> None:
    """Until the localiser has taken the last of a flood: at most the live camera's frames (2 Hz) arrive on ``key``
    (a backlog drained after the flood's end would still spend the rate bound of the other sizes)."""
    last = [stack.counters("localiser", key).received, time.monotonic()]

    def settled() -> bool:
        if time.monotonic() - last[1] < 1.0:
            return False
        n = stack.counters("localiser", key).received
        quiet = n - last[0] <= 5
        last[:] = [n, time.monotonic()]
        return quiet

    wait_until(settled, 60.0, f"no more frames of a flood on {key}", poll=0.2)


def _wrong_size_frames(robot: str) -> list[camera_pb2.RgbdFrame]:
    """8 x 8 frames whose intrinsics give another size: 32 x 32, 16 x 8, and half a size (0 x 16)."""
    out = []
    for k, (w, h) in enumerate(((32, 32), (16, 8), (0, 16))):
        f = tiny_frame(robot, "wrist", 2_000_000 + k, 1, size=8)
        f.intrinsics.width, f.intrinsics.height = w, h
        out.append(f)
    return out


def test_frames_of_the_wrong_size_are_counted_by_the_localiser_and_the_perception(stack):
    """Frames whose size disagrees with their intrinsics: dropped before the cache (localiser) and before inference
    (perception), counted. Perception compared a size only when its intrinsics gave both sides of it."""
    lk, pk = RGBD.key(ROBOT), RGBD.key(BOMB_ROBOT)
    _quiet(stack, lk)  # the frames below are of another size than the masks': they pass that pool's rate bound
    before_l = stack.counters("localiser", lk)
    for f in _wrong_size_frames(ROBOT):
        _put(stack.session, lk, f)
    cl = wait_until(
        lambda: (
            (c := stack.counters("localiser", lk)).drop_reasons["wrong_size"] + c.drop_reasons["bad_frame"]
            >= before_l.drop_reasons["wrong_size"] + before_l.drop_reasons["bad_frame"] + 3
            and c
        ),
        20.0,
        "the localiser's refusals",
    )
    before_p = stack.counters("perception", pk, BOMB_ROBOT)
    for k, f in enumerate(_wrong_size_frames(BOMB_ROBOT)):  # one at a time: perception keeps the newest frame only
        _put(stack.session, pk, f)
        wait_until(
            lambda k=k: (
                stack.counters("perception", pk, BOMB_ROBOT).drop_reasons["wrong_size"]
                >= before_p.drop_reasons["wrong_size"] + k + 1
            ),
            20.0,
            f"perception's refusal of wrong-size frame {k}",
        )
    cp = stack.counters("perception", pk, BOMB_ROBOT)
    wrong_l = cl.drop_reasons["wrong_size"] - before_l.drop_reasons["wrong_size"]
    bad_l = cl.drop_reasons["bad_frame"] - before_l.drop_reasons["bad_frame"]
    wrong_p = cp.drop_reasons["wrong_size"] - before_p.drop_reasons["wrong_size"]
    log.info(
        "3 frames whose size disagrees with their intrinsics: localiser wrong_size +%d, bad_frame +%d (no camera "
        "model from a half size); perception wrong_size +%d",
        wrong_l,
        bad_l,
        wrong_p,
    )
    assert wrong_l == 2 and bad_l == 1 and wrong_p == 3
    assert cp.processed == before_p.processed  # never segmented
