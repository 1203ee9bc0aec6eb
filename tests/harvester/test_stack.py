"""The harvester among real processes (router, sim, oracle perception, localiser, arm, harvester): a small tree
harvested to done, and each safety case of docs/harvester.md: pause mid-pick, stop, the arm's e-stop, the
harvester killed mid-pick, a perception outage, bad control requests."""

from __future__ import annotations

import os
import signal
import time

import pytest

from harvest.v1 import arm_pb2, harvester_pb2, health_pb2
from tests.harvester.conftest import ROBOT
from tests.helpers import query_health, wait_until

pytestmark = [pytest.mark.integration, pytest.mark.slow]
H = harvester_pb2
QUIET_S = 3.0  # a bounded look for a command that must not come


def ran_to_its_end(r: arm_pb2.ArmResult) -> bool:
    """A pick that ended by itself: picked, or failed for its own reason (a deadman on a loaded machine), never
    halted from outside (FAILURE_ABORTED) nor e-stopped."""
    return r.kind == arm_pb2.RESULT_SUCCEEDED or (
        r.kind == arm_pb2.RESULT_FAILED and r.failure not in (arm_pb2.FAILURE_ABORTED, arm_pb2.FAILURE_ESTOP)
    )


def sent_types(cmds) -> list[str]:
    return [arm_pb2.ArmCommandType.Name(c.type).removeprefix("ARM_COMMAND_") for c in cmds]


def test_bad_control_requests_are_refused_never_a_crash(stack):
    cases = [
        (dict(action=99), H.CONTROL_REFUSAL_UNKNOWN_ACTION),
        (dict(action=H.HARVESTER_ACTION_START, mode=42), H.CONTROL_REFUSAL_UNKNOWN_MODE),
        (dict(action=H.HARVESTER_ACTION_START, mode=H.HARVEST_MODE_TREE, max_picks=-1), H.CONTROL_REFUSAL_BAD_COUNT),
        (dict(action=H.HARVESTER_ACTION_START, mode=H.HARVEST_MODE_ONE, views=-2), H.CONTROL_REFUSAL_BAD_COUNT),
        (
            dict(action=H.HARVESTER_ACTION_START, mode=H.HARVEST_MODE_TREE, scan_poses=["home", "x" * 5000]),
            H.CONTROL_REFUSAL_UNKNOWN_POSE,
        ),
        (dict(action=H.HARVESTER_ACTION_RESUME), H.CONTROL_REFUSAL_NOT_PAUSED),
        (dict(action=H.HARVESTER_ACTION_PAUSE), H.CONTROL_REFUSAL_NOT_RUNNING),
        (dict(action=H.HARVESTER_ACTION_STOP), H.CONTROL_REFUSAL_NOT_RUNNING),
    ]
    t0 = time.monotonic()
    for fields, code in cases:
        r = stack.control(**fields)
        assert isinstance(r, H.HarvesterControlReply), r
        assert not r.accepted and r.refusal == code and r.reason, (fields, r)
        assert r.state == H.HARVESTER_STATE_IDLE
    for junk in (b"\xff\xfe\x00garbage", b"\x08" * 3, os.urandom(64)):
        r = stack.control_raw(junk)
        assert isinstance(r, str) or not r.accepted, r  # an error reply or a refusal, never an accepted start
    assert stack.commands_after(t0) == []
    h = query_health(stack.session, ROBOT, "harvester", timeout=5.0)
    assert h is not None and h.state == health_pb2.HEALTH_OK


def test_start_tree_on_a_small_tree_picks_its_fruit_and_reports_done(stack):
    gt = stack.reset_scene(seed=3)
    reply = stack.start(H.HARVEST_MODE_TREE)
    done = stack.wait_state(H.HARVESTER_STATE_DONE, timeout=400.0, run_id=reply.run_id)
    after = stack.ground_truth()
    in_basket = sum(1 for f in after.fruits if f.in_basket)
    assert done.picked >= 2, (done.reason, [(p.fruit_id, p.failure, p.detail) for p in done.picks])
    assert in_basket == done.picked, f"harvester says {done.picked} picked, the basket holds {in_basket}"
    assert len(done.picks) == done.picked + sum(1 for p in done.picks if not p.succeeded)
    assert done.fruits_per_minute > 0 and done.elapsed_s > 0
    assert all(p.pick_s > 0 and p.command_id for p in done.picks)
    assert {f.status for f in done.fruits} <= {H.FRUIT_STATUS_PICKED, H.FRUIT_STATUS_FAILED, H.FRUIT_STATUS_SKIPPED}
    assert done.scan_pass == 2 and "rescan" in done.reason
    assert len(gt.fruits) == 3


def test_pause_mid_pick_lets_the_pick_finish_then_resume_continues(stack):
    stack.reset_scene(seed=3)
    t0 = time.monotonic()
    reply = stack.start(H.HARVEST_MODE_TREE, max_picks=2)
    pick = stack.wait_arm_moving_for_harvest(t0)
    paused = stack.control(H.HARVESTER_ACTION_PAUSE)
    assert paused.accepted and paused.state == H.HARVESTER_STATE_PAUSED
    final = wait_until(lambda: stack.final_of(pick.command_id), 120.0, "the pick in progress to end")
    assert ran_to_its_end(final), final  # finished, not halted by the pause
    t_final = time.monotonic()
    time.sleep(QUIET_S)  # a bounded look for a command that must not come
    assert stack.commands_after(t_final) == [], sent_types(stack.commands_after(t_final))
    assert stack.latest().state == H.HARVESTER_STATE_PAUSED
    assert stack.control(H.HARVESTER_ACTION_RESUME).accepted
    done = stack.wait_state(H.HARVESTER_STATE_DONE, timeout=300.0, run_id=reply.run_id)
    assert len(done.picks) == 2 and "max_picks 2" in done.reason


def test_stop_halts_the_pick_and_the_arm_goes_home(stack):
    stack.reset_scene(seed=3)
    t0 = time.monotonic()
    stack.start(H.HARVEST_MODE_TREE)
    pick = stack.wait_arm_moving_for_harvest(t0)
    t_stop = time.monotonic()
    assert stack.control(H.HARVESTER_ACTION_STOP).accepted
    idle = stack.wait_state(H.HARVESTER_STATE_IDLE, timeout=120.0)
    after = sent_types(stack.commands_after(t_stop))
    assert after[:2] == ["STOP", "HOME"], after
    assert "home" in idle.reason, idle.reason
    final = stack.final_of(pick.command_id)
    assert final is not None and final.kind != arm_pb2.RESULT_SUCCEEDED  # halted, not finished
    [home] = [c for c in stack.commands_after(t_stop) if c.type == arm_pb2.ARM_COMMAND_HOME]
    r = wait_until(lambda: stack.final_of(home.command_id), 60.0, "the arm home")
    assert r.kind == arm_pb2.RESULT_SUCCEEDED, r.detail


def test_an_arm_estop_faults_the_harvester_which_sends_nothing_until_reset_and_a_new_start(stack):
    stack.reset_scene(seed=3)
    t0 = time.monotonic()
    stack.start(H.HARVEST_MODE_TREE)
    stack.wait_arm_moving_for_harvest(t0)
    t_estop = time.monotonic()
    stack.estop()
    fault = stack.wait_state(H.HARVESTER_STATE_FAULT, timeout=30.0)
    assert "e-stopped" in fault.reason
    time.sleep(QUIET_S)  # a bounded look for a command that must not come
    assert stack.commands_after(t_estop) == [], sent_types(stack.commands_after(t_estop))
    refused = stack.control(H.HARVESTER_ACTION_START, mode=H.HARVEST_MODE_TREE)
    assert not refused.accepted and refused.refusal == H.CONTROL_REFUSAL_ARM_ESTOPPED, refused
    stack.reset_estop()
    wait_until(
        lambda: (r := stack.control(H.HARVESTER_ACTION_STATUS)) and r.state == H.HARVESTER_STATE_FAULT,
        10.0,
        "status",
    )
    time.sleep(1.0)  # the reset reaches the arm; the harvester stays in fault by itself
    assert stack.commands_after(t_estop) == []
    assert stack.latest().state == H.HARVESTER_STATE_FAULT
    again = wait_until(
        lambda: (r := stack.control(H.HARVESTER_ACTION_START, mode=H.HARVEST_MODE_ONE)).accepted and r,
        20.0,
        "a start accepted once the arm is reset",
        poll=0.5,
    )
    assert again.state == H.HARVESTER_STATE_SCANNING
    stack.control(H.HARVESTER_ACTION_STOP)
    stack.wait_state(H.HARVESTER_STATE_IDLE, timeout=120.0)


def test_harvester_killed_mid_pick_the_arm_finishes_nothing_more_is_sent_restart_is_idle(stack):
    stack.reset_scene(seed=3)
    t0 = time.monotonic()
    stack.start(H.HARVEST_MODE_TREE)
    pick = stack.wait_arm_moving_for_harvest(t0)
    stack.procs["harvester"].send_signal(signal.SIGKILL)
    stack.procs["harvester"].wait(timeout=10)
    t_kill = time.monotonic()
    final = wait_until(lambda: stack.final_of(pick.command_id), 120.0, "the pick in progress to end")
    assert ran_to_its_end(final), final  # the arm finished its primitive by itself
    time.sleep(QUIET_S)  # a bounded look for a command that must not come
    assert stack.commands_after(t_kill) == []
    n_progress = len(stack.progress)
    stack.spawn_harvester()
    p = wait_until(lambda: len(stack.progress) > n_progress and stack.latest(), 30.0, "progress of the restart")
    assert p.state == H.HARVESTER_STATE_IDLE and p.run_id == 0
    time.sleep(QUIET_S)  # a bounded look for a command that must not come
    assert stack.commands_after(t_kill) == [], "the restarted harvester resumed by itself"


def test_a_perception_outage_waits_with_a_reason_and_picks_nothing_stale(stack):
    stack.reset_scene(seed=3)
    oracle = stack.procs["oracle"]
    t0 = time.monotonic()
    os.kill(oracle.pid, signal.SIGSTOP)
    try:
        reply = stack.start(H.HARVEST_MODE_ONE)
        waiting = wait_until(
            lambda: (p := stack.latest()) and "not publishing" in p.reason and p,
            60.0,
            "the harvester waiting for targets",
            poll=0.1,
        )
        assert waiting.state == H.HARVESTER_STATE_SCANNING and "targets" in waiting.waiting_for
        assert "HARVEST" not in sent_types(stack.commands_after(t0))
    finally:
        os.kill(oracle.pid, signal.SIGCONT)
    done = stack.wait_state(H.HARVESTER_STATE_DONE, timeout=300.0, run_id=reply.run_id)
    assert len(done.picks) == 1
    harvest = [c for c in stack.commands_after(t0) if c.type == arm_pb2.ARM_COMMAND_HARVEST]
    assert len(harvest) == 1 and harvest[0].header.stamp_ns and harvest[0].header.robot_id == ROBOT


def test_views_three_looks_at_the_occluded_fruit_before_its_pick(stack):
    from harvest.v1 import sim_pb2, views_pb2
    from harvest_core.keys import stream
    from harvest_core.pubsub import TypedSubscriber

    vs = stream("views")
    decisions = TypedSubscriber(stack.session, vs.key(ROBOT), vs.message, vs.delivery, capacity=16)
    stack.reset_scene(seed=100, level=sim_pb2.OCCLUSION_HIGH)
    reply = stack.start(H.HARVEST_MODE_TREE, views=3)
    seen_looking = wait_until(
        lambda: (p := stack.latest()) and p.state == H.HARVESTER_STATE_LOOKING and p,
        300.0,
        "the harvester looking at an occluded fruit",
        poll=0.05,
    )
    looked_at = seen_looking.current.fruit_id
    done = stack.wait_state(H.HARVESTER_STATE_DONE, timeout=400.0, run_id=reply.run_id)
    [fruit] = [f for f in done.fruits if f.fruit_id == looked_at]
    assert fruit.views >= 2, fruit
    [pick] = [p for p in done.picks if p.fruit_id == looked_at]
    assert pick.look_s > 0
    in_basket = sum(1 for f in stack.ground_truth().fruits if f.in_basket)
    assert in_basket == done.picked
    # the next-best views were the harvester's (the nbv extra is installed here): planned, then done and fused
    got = [item.message for item in iter(lambda: decisions.recv(timeout=1.0), None)]
    decisions.close()
    assert [m.phase for m in got[:2]] == [views_pb2.VIEW_PHASE_PLANNED, views_pb2.VIEW_PHASE_DONE], got
    planned, finished = got[:2]
    assert planned.header.robot_id == ROBOT and len(planned.candidates) == 16
    assert any(c.chosen for c in planned.candidates)
    assert finished.fused and len(finished.views) >= 2 and finished.views[1].outcome == "seen"
