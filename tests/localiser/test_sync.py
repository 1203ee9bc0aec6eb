"""Bounded frame cache and joint-state history with nearest-stamp lookup."""

from __future__ import annotations

import numpy as np
import pytest

from harvest_localiser.sync import FrameCache, JointHistory, Lookup

MS = 1_000_000


def test_frame_cache_is_bounded_and_tells_late_from_lost() -> None:
    cache: FrameCache[str] = FrameCache(3)
    for seq in range(5):
        cache.put("wrist", seq, seq * 33 * MS, f"frame{seq}")
    assert len(cache) == 3
    assert cache.get("wrist", 4, 4 * 33 * MS) == (Lookup.FOUND, "frame4")
    assert cache.get("wrist", 1, 33 * MS) == (Lookup.MISSING, None)  # evicted: will never come
    assert cache.get("wrist", 5, 5 * 33 * MS) == (Lookup.WAIT, None)  # newer than anything: may still come
    assert cache.get("other", 4, 4 * 33 * MS) == (Lookup.WAIT, None)  # nothing from that camera yet


def test_a_flooding_camera_cannot_evict_another_cameras_frames() -> None:
    """The attack: tiny frames flooded on camera/evil/rgbd evicted the wrist frames: zero targets."""
    cache: FrameCache[str] = FrameCache(3, max_cameras=2)
    cache.put("wrist", 7, 7 * MS, "wrist7")
    for seq in range(10_000):
        cache.put("evil", seq, seq * MS, "junk")
    assert cache.get("wrist", 7, 7 * MS) == (Lookup.FOUND, "wrist7")
    assert len(cache) == 4
    assert cache.put("third", 0, 0, "x") is False  # beyond max_cameras: refused, nothing evicted
    assert cache.get("wrist", 7, 7 * MS) == (Lookup.FOUND, "wrist7")


def test_frame_cache_checks_the_stamp() -> None:
    cache: FrameCache[str] = FrameCache(4)
    cache.put("wrist", 0, 100 * MS, "old run")
    cache.put("wrist", 0, 900 * MS, "restarted camera")  # same seq again after a restart
    assert cache.get("wrist", 0, 100 * MS) == (Lookup.FOUND, "old run")  # each joins its own frame only
    assert cache.get("wrist", 0, 900 * MS) == (Lookup.FOUND, "restarted camera")
    assert cache.get("wrist", 0, 500 * MS) == (Lookup.MISSING, None)


def test_a_forged_frame_reusing_a_real_seq_does_not_replace_the_real_frame() -> None:
    """Keyed by seq alone, a frame with the real frame's seq and another stamp replaced it: the mask found none."""
    cache: FrameCache[str] = FrameCache(4)
    cache.put("wrist", 7, 700 * MS, "real")
    cache.put("wrist", 7, 701 * MS, "forged")
    assert cache.get("wrist", 7, 700 * MS) == (Lookup.FOUND, "real")


def test_a_flood_of_another_size_on_the_cameras_own_key_cannot_evict_the_frames_masks_refer_to() -> None:
    """The attack: 2 x 2 frames with new seqs at full rate on camera/wrist/rgbd pushed the real frames out."""
    cache: FrameCache[str] = FrameCache(3, other_capacity=2)
    real = (640, 480)
    cache.put("wrist", 1, 1 * MS, "real1", real)
    cache.expect("wrist", real)  # a mask message of this camera told its frames' size
    cache.put("wrist", 2, 2 * MS, "real2", real)
    for seq in range(100, 10_100):
        cache.put("wrist", seq, seq * MS, "junk", (2, 2))
    assert cache.get("wrist", 1, 1 * MS) == (Lookup.FOUND, "real1")
    assert cache.get("wrist", 2, 2 * MS) == (Lookup.FOUND, "real2")
    assert cache.get("wrist", 10_099, 10_099 * MS) == (Lookup.FOUND, "junk")  # kept apart, not refused
    assert len(cache) == 4  # 2 real + the 2 slots of the other sizes
    assert cache.get("wrist", 3, 3 * MS) == (Lookup.WAIT, None)  # the junk's stamps do not make "newest"


def test_frames_cached_before_the_size_was_known_move_aside_when_a_mask_tells_it() -> None:
    cache: FrameCache[str] = FrameCache(2, other_capacity=2)
    cache.put("wrist", 1, 1 * MS, "real", (640, 480))
    cache.put("wrist", 2, 2 * MS, "junk", (2, 2))
    cache.put("wrist", 3, 3 * MS, "junk", (2, 2))  # one pool before any mask: the real frame is evicted...
    assert cache.get("wrist", 1, 1 * MS)[0] is Lookup.MISSING
    cache.put("wrist", 4, 4 * MS, "real4", (640, 480))
    cache.expect("wrist", (640, 480))  # ...from now on the junk competes only with itself
    for seq in range(5, 50):
        cache.put("wrist", seq, seq * MS, "junk", (2, 2))
    assert cache.get("wrist", 4, 4 * MS) == (Lookup.FOUND, "real4")
    cache.expect("nobody", (2, 2))  # masks never open a camera
    assert cache.expected_size("nobody") is None and cache.expected_size("wrist") == (640, 480)


def test_the_rate_bound_admits_at_most_max_rate_per_camera_and_pool() -> None:
    now = [0.0]
    cache: FrameCache[str] = FrameCache(4, other_capacity=2, max_rate_hz=10.0, clock=lambda: now[0])
    cache.put("wrist", 0, 0, "real", (640, 480))
    cache.expect("wrist", (640, 480))
    admitted = 0
    for i in range(1000):  # 1 s of a 1 kHz flood of 2 x 2 frames
        now[0] = i / 1000
        admitted += cache.admit("wrist", (2, 2)) is None
    assert 10 <= admitted <= 10 + 2  # the rate, plus the burst of its pool
    assert [cache.admit("wrist", (640, 480)) for _ in range(4)] == [None] * 4  # the main pool's own tokens
    assert cache.admit("wrist", (640, 480)) == "rate_limited"
    now[0] += 0.15  # 1.5 frames' worth at 10 Hz
    assert cache.admit("wrist", (640, 480)) is None
    small = FrameCache[str](1, max_cameras=1)
    assert small.admit("a") is None and small.admit("b") == "too_many_cameras"


def test_joint_history_interpolates_between_bracketing_states() -> None:
    h = JointHistory(10)
    h.add(0, np.zeros(7))
    h.add(10 * MS, np.ones(7))
    status, s = h.at(4 * MS, window_ns=20 * MS)
    assert status is Lookup.FOUND and s.interpolated
    assert s.q == pytest.approx(np.full(7, 0.4))
    assert s.offset_ns == 4 * MS


def test_joint_history_waits_for_a_later_state_then_uses_the_nearest() -> None:
    h = JointHistory(10)
    h.add(0, np.zeros(7))
    assert h.at(5 * MS, window_ns=20 * MS)[0] is Lookup.WAIT
    status, s = h.at(5 * MS, window_ns=20 * MS, final=True)
    assert status is Lookup.FOUND and not s.interpolated and s.offset_ns == 5 * MS
    assert h.at(50 * MS, window_ns=20 * MS, final=True)[0] is Lookup.MISSING  # outside the window


def test_joint_history_rejects_a_stamp_outside_the_window_between_sparse_states() -> None:
    h = JointHistory(10)
    h.add(0, np.zeros(7))
    h.add(1000 * MS, np.ones(7))
    assert h.at(500 * MS, window_ns=20 * MS)[0] is Lookup.MISSING
    status, s = h.at(990 * MS, window_ns=20 * MS)
    assert status is Lookup.FOUND and s.q == pytest.approx(np.ones(7))


def test_joint_history_is_bounded_and_sorted() -> None:
    h = JointHistory(4)
    for t in (5, 1, 3, 2, 4, 6):
        h.add(t * MS, np.full(7, float(t)))
    assert len(h) == 4
    assert h.at(3 * MS, window_ns=1)[1].q[0] == 3.0
    assert h.at(1 * MS, window_ns=1, final=True)[0] is Lookup.MISSING  # the oldest were dropped


def test_joint_history_follows_a_clock_that_went_back_once_confirmed() -> None:
    """A replay looping without restamping: before, the new states were trimmed at once (no_joint_state)."""
    from harvest_localiser.sync import RESTART_CONFIRM_STATES

    h = JointHistory(4)
    for t in range(10_000, 10_040, 10):  # a full history on the old timeline
        h.add(t * MS, np.zeros(7))
    assert not h.add(5 * MS, np.full(7, 9.0))  # one stale state is ignored...
    assert not h.add(10_050 * MS, np.zeros(7))  # ...and the old timeline goes on
    assert h.at(5 * MS, window_ns=MS, final=True)[0] is Lookup.MISSING
    assert h.add(10 * MS, np.full(7, 10.0)) is False
    # a mask of the new timeline that comes before the restart is confirmed waits for it (was: no_joint_state)
    assert h.at(10 * MS, window_ns=MS)[0] is Lookup.WAIT
    assert h.at(10 * MS, window_ns=MS, final=True)[0] is Lookup.MISSING
    confirmed = [h.add(t * MS, np.full(7, float(t))) for t in range(20, 10 + 10 * RESTART_CONFIRM_STATES, 10)]
    assert confirmed == [False] * (RESTART_CONFIRM_STATES - 2) + [True] and h.restarts == 1
    status, s = h.at(25 * MS, window_ns=10 * MS)
    assert status is Lookup.FOUND and s.q[0] == pytest.approx(25.0)  # interpolated on the new timeline
    assert h.at(10_030 * MS, window_ns=MS, final=True)[0] is Lookup.MISSING  # the old one is gone


def test_frame_cache_follows_a_camera_clock_that_went_back() -> None:
    c: FrameCache[str] = FrameCache(4)
    c.put("wrist", 9, 50_000 * MS, "old")
    c.put("wrist", 0, 10 * MS, "new timeline")
    assert c.get("wrist", 1, 20 * MS)[0] is Lookup.WAIT  # a mask of the next frame may wait for it
