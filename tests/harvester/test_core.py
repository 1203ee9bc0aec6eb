"""The harvester's core against a fake arm and perception: runs, control, pause, stop, e-stop, outages."""

from __future__ import annotations

import numpy as np
import pytest

from harvest.v1 import arm_pb2, harvester_pb2
from harvest_harvester.config import HarvesterConfig
from harvest_harvester.core import Harvester
from harvest_harvester.machine import State
from tests.harvester.fake_arm import FakeArm, FakeFruit
from tests.helpers import wait_until

H = harvester_pb2


def start(mode=H.HARVEST_MODE_TREE, **kw) -> H.HarvesterControlRequest:
    return H.HarvesterControlRequest(action=H.HARVESTER_ACTION_START, mode=mode, requested_by="test", **kw)


def action(a) -> H.HarvesterControlRequest:
    return H.HarvesterControlRequest(action=a, requested_by="test")


def fast_cfg(**kw) -> HarvesterConfig:
    base = dict(robot_id="fake", empty_view_s=0.1, target_timeout_s=0.3, move_timeout_s=5.0, pick_timeout_s=10.0)
    base.update(kw)
    return HarvesterConfig(**base)


def tree() -> list[FakeFruit]:
    return [
        FakeFruit((0.6, 0.00, 0.5), yaw=0.0, occlusion=0.4),
        FakeFruit((0.6, 0.10, 0.6), yaw=0.0, occlusion=0.1),
        FakeFruit((0.6, 0.20, 0.5), yaw=0.3, occlusion=0.2),  # only from "left"
        FakeFruit((0.6, -0.2, 0.5), yaw=-0.3, occlusion=0.2, fail=arm_pb2.FAILURE_IK),  # "right", refused
    ]


def run_to(h: Harvester, state: State, timeout: float = 20.0) -> None:
    wait_until(lambda: h.state is state, timeout=timeout, what=f"state {state.value} (is {h.state.value})")


def test_tree_mode_scans_picks_least_occluded_first_rescans_and_is_done():
    arm = FakeArm(tree())
    progress = []
    h = Harvester(fast_cfg(scan=["home", "left", "right"]), arm, progress.append)
    reply = h.control(start())
    assert reply.accepted and reply.state == H.HARVESTER_STATE_SCANNING
    run_to(h, State.DONE)
    assert [f.picked for f in arm.fruits] == [True, True, True, False]
    picks = [p for p in h.picks]
    assert [p.succeeded for p in picks] == [True, True, True, False]
    # at home, the less occluded of the two first
    first = h.map.fruits[picks[0].fruit_id].centre_m
    assert np.allclose(first, (0.6, 0.10, 0.6))
    assert picks[-1].failure == arm_pb2.FAILURE_IK
    p = h.progress()
    assert (p.picked, p.failed, p.skipped, p.pending) == (3, 1, 0, 0)
    assert p.state == H.HARVESTER_STATE_DONE and "rescan" in p.reason
    assert p.fruits_per_minute > 0 and len(p.fruits) == 4 and p.scan_pass == 2
    failed = [f for f in p.fruits if f.status == H.FRUIT_STATUS_FAILED]
    assert [f.failure for f in failed] == [arm_pb2.FAILURE_IK]
    # the failed fruit is never tried again (the rescan saw it): one HARVEST per fruit
    assert arm.types().count("HARVEST") == 4
    states = {m.state for m in progress}
    assert {H.HARVESTER_STATE_SCANNING, H.HARVESTER_STATE_PICKING, H.HARVESTER_STATE_DONE} <= states
    assert all(m.reason for m in progress)


def test_every_command_is_stamped_at_send():
    arm = FakeArm(tree()[:1])
    h = Harvester(fast_cfg(), arm)
    h.control(start())
    run_to(h, State.DONE)
    harvest = [c for c in arm.sent if c.type == arm_pb2.ARM_COMMAND_HARVEST]
    assert harvest and all(c.target_stamp_ns and c.target_ttl_ns for c in harvest)


def test_mode_one_and_max_picks():
    arm = FakeArm(tree())
    h = Harvester(fast_cfg(), arm)
    assert h.control(start(H.HARVEST_MODE_ONE)).accepted
    run_to(h, State.DONE)
    assert len(h.picks) == 1 and "mode one" in h.machine.reason
    assert h.progress().skipped == 1  # the other fruit in view
    arm2 = FakeArm(tree())
    h2 = Harvester(fast_cfg(scan=["home", "left"]), arm2)
    assert h2.control(start(max_picks=2)).accepted
    run_to(h2, State.DONE)
    assert len(h2.picks) == 2 and "max_picks 2" in h2.machine.reason


def test_empty_tree_moves_on_rescans_once_then_done():
    arm = FakeArm([])
    h = Harvester(fast_cfg(scan=["home", "left"]), arm)
    h.control(start())
    run_to(h, State.DONE)
    # home, left (offset from home), then the rescan: home, left; nothing picked
    assert arm.types() == ["HOME", "MOVE_JOINTS", "HOME", "MOVE_JOINTS"]
    assert "found nothing more" in h.machine.reason


@pytest.mark.parametrize(
    "req, code",
    [
        (H.HarvesterControlRequest(action=99), H.CONTROL_REFUSAL_UNKNOWN_ACTION),
        (H.HarvesterControlRequest(), H.CONTROL_REFUSAL_UNKNOWN_ACTION),
        (start(mode=0), H.CONTROL_REFUSAL_UNKNOWN_MODE),
        (start(mode=7), H.CONTROL_REFUSAL_UNKNOWN_MODE),
        (start(max_picks=-1), H.CONTROL_REFUSAL_BAD_COUNT),
        (start(views=-3), H.CONTROL_REFUSAL_BAD_COUNT),
        (start(views=99), H.CONTROL_REFUSAL_BAD_COUNT),
        (start(scan_poses=["home", "nowhere"]), H.CONTROL_REFUSAL_UNKNOWN_POSE),
        (action(H.HARVESTER_ACTION_PAUSE), H.CONTROL_REFUSAL_NOT_RUNNING),
        (action(H.HARVESTER_ACTION_RESUME), H.CONTROL_REFUSAL_NOT_PAUSED),
        (action(H.HARVESTER_ACTION_STOP), H.CONTROL_REFUSAL_NOT_RUNNING),
    ],
)
def test_bad_requests_are_refused_with_a_code_and_a_reason(req, code):
    arm = FakeArm(tree())
    h = Harvester(fast_cfg(), arm)
    reply = h.control(req)
    assert not reply.accepted and reply.refusal == code and reply.reason
    assert h.state is State.IDLE and arm.sent == []


def test_start_refused_while_running_and_without_an_arm():
    arm = FakeArm(tree())
    arm.hold.clear()
    h = Harvester(fast_cfg(), arm)
    assert h.control(start()).accepted
    again = h.control(start())
    assert not again.accepted and again.refusal == H.CONTROL_REFUSAL_ALREADY_RUNNING
    arm.hold.set()
    run_to(h, State.DONE)

    class NoArm(FakeArm):
        def arm_state(self):
            return None

    h2 = Harvester(fast_cfg(), NoArm(tree()))
    r = h2.control(start())
    assert not r.accepted and r.refusal == H.CONTROL_REFUSAL_ARM_UNAVAILABLE


def test_pause_mid_pick_lets_the_pick_finish_sends_nothing_then_resume_continues():
    arm = FakeArm(tree()[:2])
    arm.hold.clear()  # the first pick waits: the harvester pauses mid-pick
    h = Harvester(fast_cfg(), arm)
    h.control(start())
    run_to(h, State.PICKING)
    assert h.control(action(H.HARVESTER_ACTION_PAUSE)).accepted
    assert h.state is State.PAUSED and "finishes" in h.machine.reason
    n = len(arm.sent)
    arm.hold.set()
    wait_until(lambda: len(h.picks) == 1, what="the pick in progress finished")
    assert h.picks[0].succeeded
    wait_until(lambda: not arm.busy.is_set(), what="arm idle")
    import time

    time.sleep(0.3)  # paused: nothing new may go out (a bounded look for a command that must not come)
    assert len(arm.sent) == n, arm.types()
    assert h.control(action(H.HARVESTER_ACTION_RESUME)).accepted
    run_to(h, State.DONE)
    assert all(f.picked for f in arm.fruits)


def test_stop_halts_the_arm_and_sends_it_home_then_idle():
    arm = FakeArm(tree())
    arm.hold.clear()
    h = Harvester(fast_cfg(), arm)
    h.control(start())
    run_to(h, State.PICKING)
    assert h.control(action(H.HARVESTER_ACTION_STOP)).accepted
    run_to(h, State.IDLE)
    types = arm.types()
    assert types[-2:] == ["STOP", "HOME"] or (types[-3] == "STOP" and types[-1] == "HOME"), types
    assert "home" in h.machine.reason
    assert h.control(start()).accepted  # a new start after a stop
    run_to(h, State.DONE)


def test_estop_faults_at_once_sends_nothing_refuses_start_until_reset():
    arm = FakeArm(tree())
    arm.hold.clear()
    h = Harvester(fast_cfg(), arm)
    h.control(start())
    run_to(h, State.PICKING)
    n = len(arm.sent)
    arm.mode = arm_pb2.ARM_MODE_ESTOPPED
    h.on_arm_state(arm_pb2.ArmState(mode=arm_pb2.ARM_MODE_ESTOPPED, detail="ESTOP command 7"))
    assert h.state is State.FAULT and "e-stopped" in h.machine.reason
    arm.hold.set()
    wait_until(lambda: not h._worker.is_alive(), what="the run ended")
    assert len(arm.sent) == n, arm.types()[n:]
    r = h.control(start())
    assert not r.accepted and r.refusal == H.CONTROL_REFUSAL_ARM_ESTOPPED
    assert h.control(action(H.HARVESTER_ACTION_RESUME)).refusal == H.CONTROL_REFUSAL_NOT_PAUSED
    arm.mode = arm_pb2.ARM_MODE_IDLE  # reset
    assert h.state is State.FAULT  # never leaves fault by itself
    assert h.control(start()).accepted
    run_to(h, State.DONE)


def test_estop_seen_in_a_result_faults_too():
    arm = FakeArm(tree())
    arm.mode = arm_pb2.ARM_MODE_ESTOPPED

    class LateState(FakeArm):
        pass

    h = Harvester(fast_cfg(), arm)
    arm.mode = arm_pb2.ARM_MODE_IDLE
    h.control(start())
    arm.mode = arm_pb2.ARM_MODE_ESTOPPED  # the arm refuses the first move with FAILURE_ESTOP
    run_to(h, State.FAULT)
    assert len(arm.sent) == 1


def test_perception_outage_waits_with_a_reason_and_picks_nothing():
    arm = FakeArm(tree())
    arm.perception_up = False
    progress = []
    h = Harvester(fast_cfg(), arm, progress.append)
    h.control(start())
    wait_until(lambda: "not publishing" in h.machine.reason, what="the outage reason")
    assert h.state is State.SCANNING and "targets" in h.progress().waiting_for
    assert "HARVEST" not in arm.types()
    arm.perception_up = True
    run_to(h, State.DONE)
    assert sum(f.picked for f in arm.fruits) == 2


def test_stale_targets_are_never_sent():
    arm = FakeArm(tree(), targets_lag_ns=int(3e9))  # every frame older than its TTL on the robot clock
    h = Harvester(fast_cfg(), arm)
    h.control(start())
    wait_until(lambda: len(arm.sent) >= 1 and h.state is State.SCANNING, what="at home")
    import time

    time.sleep(0.5)  # a bounded look for a HARVEST that must not come
    assert "HARVEST" not in arm.types()
    arm.targets_lag_ns = 0
    run_to(h, State.DONE)
    assert "HARVEST" in arm.types()


def test_views_look_at_an_occluded_fruit_and_fuse():
    fruits = [FakeFruit((0.6, 0.0, 0.5), yaw=0.0, occlusion=0.8)]
    arm = FakeArm(fruits)
    # the looks turn the base by 0.12: the fruit stays in view (|yaw| < 0.2)
    h = Harvester(fast_cfg(views=3), arm)
    h.control(start())
    run_to(h, State.DONE)
    assert arm.fruits[0].picked
    assert arm.types().count("MOVE_JOINTS") >= 2  # two looks (then home again)
    assert h.picks[0].look_s > 0
    assert h.progress().fruits[0].views >= 3


def test_max_picks_reached_at_the_last_pose_is_the_reason():
    arm = FakeArm(tree()[:2])
    h = Harvester(fast_cfg(rescans=0), arm)
    h.control(start(max_picks=1))
    run_to(h, State.DONE)
    assert "max_picks 1" in h.machine.reason and h.progress().skipped == 1


def test_continuous_scans_again_until_stopped():
    arm = FakeArm(tree()[:2])
    h = Harvester(fast_cfg(continuous_rest_s=0.1), arm)
    h.control(start(H.HARVEST_MODE_CONTINUOUS))
    wait_until(lambda: len(h.picks) == 2, what="both fruit picked")
    wait_until(lambda: "cycle" in h.machine.reason, what="a second cycle")
    arm.fruits.append(FakeFruit((0.6, 0.05, 0.4), occlusion=0.0))  # grown (or hung) meanwhile
    wait_until(lambda: len(h.picks) == 3, what="the new fruit picked")
    assert h.state in (State.SCANNING, State.PICKING)
    assert h.control(action(H.HARVESTER_ACTION_STOP)).accepted
    run_to(h, State.IDLE)


def test_views_count_distinct_poses_not_looks_again_from_the_same_pose():
    # three fruit at home: after two picks the third was seen three times from home, still one view, so it gets
    # its extra views before its pick
    fruits = [
        FakeFruit((0.6, 0.0, 0.5), occlusion=0.0),
        FakeFruit((0.6, 0.1, 0.5), occlusion=0.1),
        FakeFruit((0.6, -0.1, 0.5), occlusion=0.8),
    ]
    arm = FakeArm(fruits)
    h = Harvester(fast_cfg(views=3), arm)
    h.control(start())
    run_to(h, State.DONE)
    occluded = next(p for p in h.picks if np.allclose(h.map.fruits[p.fruit_id].centre_m, (0.6, -0.1, 0.5)))
    assert occluded.look_s > 0
    assert h.map.fruits[occluded.fruit_id].views == 3


def test_a_deadman_failure_is_tried_again_not_failed():
    arm = FakeArm([FakeFruit((0.6, 0.0, 0.5), fail=arm_pb2.FAILURE_NO_ROBOT_STATE)])
    h = Harvester(fast_cfg(), arm)
    h.control(start())
    run_to(h, State.DONE)
    assert arm.types().count("HARVEST") == 3  # 2 transient + the one that counts
    assert h.progress().failed == 1


def test_a_pause_just_before_a_send_waits_for_the_resume_not_a_fault():
    arm = FakeArm(tree()[:1])
    h = Harvester(fast_cfg(), arm)
    real = h._checkpoint
    state = {"done": False}

    def checkpoint_then_pause():
        real()
        if h.state is State.PICKING and not state["done"]:  # the pause lands between the check and the send
            state["done"] = True
            assert h.control(action(H.HARVESTER_ACTION_PAUSE)).accepted

    h._checkpoint = checkpoint_then_pause
    h.control(start())
    run_to(h, State.PAUSED)
    assert "HARVEST" not in arm.types()
    assert h.control(action(H.HARVESTER_ACTION_RESUME)).accepted
    run_to(h, State.DONE)
    assert arm.fruits[0].picked


def test_a_move_failed_by_the_deadman_is_tried_again_a_refused_pose_is_skipped():
    arm = FakeArm(tree()[:1], move_failures=[arm_pb2.FAILURE_NO_ROBOT_STATE])
    h = Harvester(fast_cfg(rescans=0), arm)
    h.control(start())
    run_to(h, State.DONE)
    assert arm.types()[:2] == ["HOME", "HOME"] and arm.fruits[0].picked
    arm2 = FakeArm(tree()[:1], move_failures=[arm_pb2.FAILURE_LIMITS])
    h2 = Harvester(fast_cfg(rescans=0), arm2)
    h2.control(start())
    run_to(h2, State.DONE)
    assert arm2.types() == ["HOME"] and not arm2.fruits[0].picked  # refused: not tried again, moved on


def test_targets_stamped_ahead_of_the_robot_clock_are_never_picked_from():
    arm = FakeArm(tree()[:1], targets_lag_ns=-int(10e9))  # 10 s in the future
    h = Harvester(fast_cfg(), arm)
    h.control(start())
    wait_until(lambda: "not publishing" in h.machine.reason, what="waiting: no usable targets")
    assert "HARVEST" not in arm.types()
    arm.targets_lag_ns = 0
    run_to(h, State.DONE)
    assert arm.fruits[0].picked


def test_a_flood_of_targets_in_one_message_merges_a_bounded_number():
    arm = FakeArm(tree()[:1], extra_targets=500)
    h = Harvester(fast_cfg(max_targets_per_view=8, rescans=0), arm)
    h.control(start(H.HARVEST_MODE_ONE))
    run_to(h, State.DONE)
    assert len(h.map) <= 8 and arm.fruits[0].picked


class BoxedArm(FakeArm):
    """The fake arm with the workspace box its config query gives (x up to 0.9 m)."""

    def workspace(self):
        return np.array([0.05, -0.75, 0.15]), np.array([0.9, 0.6, 1.0])


def test_a_fruit_outside_the_arms_workspace_box_is_skipped_not_picked():
    """A rerun of the experiment through the harvester (mode one, seed 14276) tried a false detection behind the
    tree (0.94 m out, least occluded) first: the arm refused it and the run was over before the real fruit."""
    arm = BoxedArm([FakeFruit((0.97, 0.0, 0.85), occlusion=0.0), FakeFruit((0.6, 0.05, 0.6), occlusion=0.4)])
    h = Harvester(fast_cfg(), arm)
    assert h.control(start(H.HARVEST_MODE_ONE)).accepted
    run_to(h, State.DONE)
    assert not arm.fruits[0].picked and arm.fruits[1].picked
    harvests = [c for c in arm.sent if c.type == arm_pb2.ARM_COMMAND_HARVEST]
    assert len(harvests) == 1 and harvests[0].target.centre_base_m.x == 0.6
    skipped = [f for f in h.progress().fruits if f.status == H.FRUIT_STATUS_SKIPPED]
    assert len(skipped) == 1 and "outside the arm's workspace box" in skipped[0].detail
    # an arm that does not say its box: the fruit is the arm's to refuse, as before
    arm2 = FakeArm([FakeFruit((0.97, 0.0, 0.85), occlusion=0.0), FakeFruit((0.6, 0.05, 0.6), occlusion=0.4)])
    h2 = Harvester(fast_cfg(), arm2)
    assert h2.control(start(H.HARVEST_MODE_ONE)).accepted
    run_to(h2, State.DONE)
    assert arm2.fruits[0].picked and not arm2.fruits[1].picked
