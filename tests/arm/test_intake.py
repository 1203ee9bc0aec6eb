"""The arm's intake without Zenoh: command freshness, coalesced e-stop acknowledgements, target validation, the
second joint-state publisher, and the health an arm mode gives."""

from __future__ import annotations

import numpy as np
import pytest

from harvest.v1 import arm_pb2, health_pb2, targets_pb2
from harvest_arm.intake import EStopAcks, acknowledges, command_staleness, estop_ack
from harvest_arm.joint_stream import SecondPublisherDetector
from harvest_arm.targets import target_problem, targets_problem

S = 1_000_000_000
TTL, FUTURE = 1 * S, S // 5


def _cmd(kind, stamp_ns: int) -> arm_pb2.ArmCommand:
    cmd = arm_pb2.ArmCommand(command_id=1, type=kind)
    cmd.header.stamp_ns = stamp_ns
    return cmd


@pytest.mark.parametrize(
    ("stamp", "reason"),
    [(10 * S, None), (9 * S + 1, None), (9 * S - 1, "stale_command"), (10 * S + FUTURE + 1, "future_stamp"),
     (10 * S + FUTURE, None), (0, "unstamped")],
)  # fmt: skip
def test_a_command_older_than_the_ttl_or_stamped_ahead_or_unstamped_is_refused(stamp, reason):
    for kind in (arm_pb2.ARM_COMMAND_HARVEST, arm_pb2.ARM_COMMAND_HOME, arm_pb2.ARM_COMMAND_RESET):
        found = command_staleness(_cmd(kind, stamp), 10 * S, TTL, FUTURE)
        assert (found[0] if found else None) == reason
        if found:
            assert "robot clock" in found[1] or "stamp" in found[1]


@pytest.mark.parametrize("stamp", [0, 1, 10 * S, 1 << 62])
def test_estop_and_stop_are_obeyed_whatever_their_stamp(stamp):
    for kind in (arm_pb2.ARM_COMMAND_ESTOP, arm_pb2.ARM_COMMAND_STOP):
        assert command_staleness(_cmd(kind, stamp), 10 * S, TTL, FUTURE) is None


def test_stale_detail_says_how_old_and_the_ttl():
    reason, detail = command_staleness(_cmd(arm_pb2.ARM_COMMAND_HARVEST, 5 * S), 10 * S, TTL, FUTURE)
    assert reason == "stale_command" and "5.000 s old" in detail and "TTL 1 s" in detail


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_the_first_estop_of_a_quiet_period_is_acknowledged_at_once_and_a_burst_in_one():
    clock, sent = FakeClock(), []
    acks = EStopAcks(lambda ids, n: sent.append((list(ids), n)), period_s=0.002, clock=clock)
    acks.add(1)
    assert sent == [([1], 1)]  # at once, on the caller's thread
    for i in range(2, 50):
        acks.add(i)
    acks.add(None)  # an undecodable message: latched, counted, no id
    assert len(sent) == 1 and not acks.flush_due()  # the period is not over: the burst waits
    clock.t += 0.002
    assert acks.flush_due()
    assert sent[1] == (list(range(2, 50)), 49)  # one acknowledgement for the 49 messages of the burst
    assert acks.acks == 2 and acks.coalesced == 48
    clock.t += 1.0
    acks.add(77)  # quiet again: at once
    assert sent[-1] == ([77], 1)


def test_a_long_burst_is_acknowledged_every_max_ids_without_waiting_for_the_period():
    clock, sent = FakeClock(), []
    acks = EStopAcks(lambda ids, n: sent.append(list(ids)), period_s=0.002, max_ids=10, clock=clock)
    for i in range(31):
        acks.add(i)
    assert sent[0] == [0] and sent[1] == list(range(1, 11)) and sent[2] == list(range(11, 21))


def test_the_flusher_thread_sends_the_end_of_a_burst():
    import threading

    done = threading.Event()
    sent = []

    def publish(ids, n):
        sent.append(list(ids))
        if len(sent) == 2:
            done.set()

    acks = EStopAcks(publish, period_s=0.005).start()
    try:
        acks.add(1)
        acks.add(2)
        acks.add(3)
        assert done.wait(2.0)
        assert sent == [[1], [2, 3]]
    finally:
        acks.close()


def test_a_coalesced_acknowledgement_acknowledges_every_id_it_lists():
    r = estop_ack([5, 6, 7], "panda0", 123)
    assert r.command_id == 7 and r.detail == "e-stop latched" and r.kind == arm_pb2.RESULT_ACCEPTED
    assert all(acknowledges(r, i) for i in (5, 6, 7)) and not acknowledges(r, 8)
    assert estop_ack([], "panda0", 0).command_id == 0  # only undecodable messages in the burst


def _target(**kw) -> targets_pb2.PickingTarget:
    t = targets_pb2.PickingTarget(instance_id=3, score=0.9, occlusion_estimate=0.2, fruit_radius_m=0.04)
    t.point_base_m.x, t.point_base_m.y, t.point_base_m.z = 0.6, 0.0, 0.6
    for k, v in kw.items():
        setattr(t, k, v)
    return t


@pytest.mark.parametrize(
    ("field", "value", "reason"),
    [("fruit_radius_m", -1.0, "bad_radius"), ("fruit_radius_m", 0.3, "bad_radius"),
     ("fruit_radius_m", float("nan"), "bad_radius"), ("occlusion_estimate", 1.5, "bad_occlusion"),
     ("occlusion_estimate", -0.5, "bad_occlusion"), ("score", 2.0, "bad_score"), ("score", -0.1, "bad_score"),
     ("score", float("inf"), "bad_score")],
)  # fmt: skip
def test_a_target_out_of_range_is_refused_with_a_reason(field, value, reason):
    found = target_problem(_target(**{field: value}), max_radius_m=0.15)
    assert found is not None and found[0] == reason and "target 3" in found[1]
    msg = targets_pb2.PickingTargets()
    msg.targets.append(_target())
    assert targets_problem(msg, 0.15) is None
    msg.targets.append(_target(**{field: value}))
    assert targets_problem(msg, 0.15)[0] == reason  # one impossible target: the set is not trusted


def test_the_contracts_unknown_values_are_accepted():
    assert target_problem(_target(fruit_radius_m=0.0, occlusion_estimate=-1.0, score=0.0), 0.15) is None


V = np.full(7, 2.0)


def test_one_robots_stream_is_consistent_and_an_offset_copy_is_not():
    q = np.zeros(7)
    assert SecondPublisherDetector.jump_problem(q, 0, q + 0.015, 10_000_000, V) is None  # 1.5 rad/s for 10 ms
    forged = q.copy()
    forged[0] += 0.3
    why = SecondPublisherDetector.jump_problem(q, 0, forged, 2_000_000, V)
    assert why is not None and "joint 1 moved 0.300 rad in 2.0 ms" in why


def test_the_fault_trips_on_repeated_inconsistency_holds_then_clears():
    d = SecondPublisherDetector(V, window_s=1.0, trip_events=3, hold_s=2.0)
    d.event(0.0, "a teleport (a simulator reset)")
    assert d.fault(0.1) is None  # one event: not a second publisher
    d.event(5.0, "x")
    d.event(5.01, "y")
    assert d.fault(5.02) is None
    d.event(5.02, "joint 1 moved 0.300 rad")
    assert "a second publisher on arm/joint_state" in (d.fault(5.03) or "")
    d.event(6.0, "still")
    assert d.fault(7.9) is not None  # held 2 s after the last event
    assert d.fault(8.1) is None and d.trips == 1


def test_health_is_ok_only_while_idle_or_busy():
    from harvest_arm.service import health_of

    for mode in (arm_pb2.ARM_MODE_IDLE, arm_pb2.ARM_MODE_BUSY):
        assert health_of(arm_pb2.ArmState(mode=mode))[0] == health_pb2.HEALTH_OK
    state, reason = health_of(arm_pb2.ArmState(mode=arm_pb2.ARM_MODE_ESTOPPED, detail="ESTOP command 4"))
    assert state == health_pb2.HEALTH_DEGRADED and "ESTOPPED" in reason and "ESTOP command 4" in reason
    state, reason = health_of(arm_pb2.ArmState(mode=arm_pb2.ARM_MODE_FAULT, detail="a second publisher"))
    assert state == health_pb2.HEALTH_DEGRADED and reason.startswith("FAULT: a second publisher")


def test_status_is_not_ok_for_an_arm_whose_mode_is_not_idle_or_busy():
    from harvest_core.commands import format_status, status_rows

    h = health_pb2.Health(service="arm", state=health_pb2.HEALTH_OK)  # an arm that still said OK
    h.info["mode"] = "ESTOPPED"
    [row] = status_rows([("r", "arm", h)])
    assert row["state"] == "DEGRADED" and row["mode"] == "ESTOPPED" and "ESTOPPED" in row["reason"]
    assert "mode ESTOPPED" in format_status([row])
    h.info["mode"] = "IDLE"
    assert status_rows([("r", "arm", h)])[0]["state"] == "OK"


def test_a_reset_clears_only_the_estops_taken_in_before_its_stamp():
    from harvest_arm.intake import reset_before_estop, robot_now_ns

    assert reset_before_estop(1_000, None) is None  # no e-stop yet
    assert reset_before_estop(1_000, 1_000) is None
    assert reset_before_estop(2_000, 1_000) is None
    why = reset_before_estop(1_000, 501_000)
    assert why is not None and "0.001 s after this RESET was stamped" in why

    class State:
        stamp_ns, received_monotonic_s = 5_000_000_000, 10.0

    assert robot_now_ns(State(), monotonic_s=10.25) == 5_250_000_000  # the stamp plus the time since it came
    assert robot_now_ns(State(), monotonic_s=9.0) == 5_000_000_000  # never before the stamp

    class Bare:
        stamp_ns = 7

    assert robot_now_ns(Bare()) == 7
