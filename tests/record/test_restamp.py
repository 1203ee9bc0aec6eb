"""Restamping a replay onto the current clock: one offset per pass, relative meanings kept, loops monotonic."""

from __future__ import annotations

from harvest.v1 import arm_pb2, camera_pb2, perception_pb2, targets_pb2
from harvest_record.restamp import LOOP_GAP_NS, Restamper, shift_stamps

from .conftest import make_frame, make_masks, make_targets

S = 1_000_000_000


def test_every_stamp_moves_and_relative_fields_stay() -> None:
    cmd = arm_pb2.ArmCommand(command_id=3, target_stamp_ns=5 * S, target_ttl_ns=2 * S)
    cmd.header.stamp_ns = 6 * S
    shift_stamps(cmd, 10 * S)
    assert (cmd.header.stamp_ns, cmd.target_stamp_ns, cmd.target_ttl_ns) == (16 * S, 15 * S, 2 * S)
    none = arm_pb2.ArmCommand(command_id=4)  # target_stamp_ns 0 means "no target stamp": kept
    none.header.stamp_ns = 0  # a header at robot time 0 (sim start) is a stamp: moved
    shift_stamps(none, 10 * S)
    assert none.target_stamp_ns == 0 and none.header.stamp_ns == 10 * S
    tg = make_targets(1, 5 * S)
    shift_stamps(tg, -2 * S)
    assert (tg.header.stamp_ns, tg.ttl_ns) == (3 * S, 2 * S)  # TTL is relative to the stamp
    shift_stamps(tg, -10 * S)
    assert tg.header.stamp_ns == 0  # clamped, never wraps


def test_one_offset_per_pass_maps_the_first_stamp_to_now_and_keeps_frame_and_mask_equal() -> None:
    r = Restamper(clock_ns=lambda: 1_700_000_000 * S)
    r.start_pass()
    frame = camera_pb2.RgbdFrame.FromString(r.apply(camera_pb2.RgbdFrame, make_frame(0, 5 * S).SerializeToString()))
    masks = perception_pb2.InstanceMasks.FromString(
        r.apply(perception_pb2.InstanceMasks, make_masks(0, 5 * S).SerializeToString())
    )
    later = targets_pb2.PickingTargets.FromString(
        r.apply(targets_pb2.PickingTargets, make_targets(0, 5 * S + 40_000_000).SerializeToString())
    )
    assert frame.header.stamp_ns == masks.header.stamp_ns == 1_700_000_000 * S  # the join key still matches
    assert later.header.stamp_ns - frame.header.stamp_ns == 40_000_000  # spacing kept
    assert masks.instances[0].amodal_mask == make_masks(0, 5 * S).instances[0].amodal_mask  # payload untouched
    assert r.offsets_ns == [1_700_000_000 * S - 5 * S]


def test_a_loop_never_goes_back_even_when_the_recording_outran_the_wall_clock() -> None:
    """An unpaced sim recorded 10 s of robot time; the wall clock moves 1 s per pass."""
    wall = [1_000 * S]
    r = Restamper(clock_ns=lambda: wall[0])
    passes = []
    for _ in range(3):
        r.start_pass()
        out = []
        for i in range(11):  # stamps 2..12 s; the first message is not the oldest
            stamp = 3 * S if i == 0 else (2 + i) * S
            msg = make_masks(i, stamp)
            out.append(perception_pb2.InstanceMasks.FromString(r.apply(type(msg), msg.SerializeToString())))
        passes.append([m.header.stamp_ns for m in out])
        wall[0] += S
    for before, after in zip(passes, passes[1:], strict=False):
        assert min(after) >= max(before) + LOOP_GAP_NS
    assert passes[0][0] == 1_000 * S  # the first pass starts now
    assert [b - a for a, b in zip(passes[1], passes[1][1:], strict=False)] == [
        b - a for a, b in zip(passes[0], passes[0][1:], strict=False)
    ]
