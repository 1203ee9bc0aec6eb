"""Whole-tree harvest: the next fruit is the least occluded untried one; the summary never prints nan."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from harvest.v1 import targets_pb2
from harvest_bringup.tree import TreeResult, choose, summary_markdown
from harvest_core.errors import ConfigError


def targets(*specs) -> targets_pb2.PickingTargets:
    msg = targets_pb2.PickingTargets()
    for k, (x, occ, quality) in enumerate(specs):
        t = msg.targets.add(instance_id=k, occlusion_estimate=occ, quality=quality, fruit_radius_m=0.03)
        t.centre_base_m.x, t.centre_base_m.y, t.centre_base_m.z = x, 0.0, 0.6
        t.point_base_m.x = x - 0.03
    return msg


def test_choose_least_occluded_then_quality_and_skips_failed_aims():
    msg = targets((0.60, 0.5, 0.9), (0.65, 0.1, 0.5), (0.70, 0.1, 0.8), (0.75, -1.0, 1.0))
    assert choose(msg, [], 0.03).instance_id == 2
    failed = [np.array([0.67, 0.0, 0.6])]  # the aim point (centre - r x) of instance 2
    assert choose(msg, failed, 0.03).instance_id == 1
    assert choose(targets(), [], 0.03) is None


def test_tree_summary():
    rs = [
        TreeResult(0, "oracle", 6, 6, 5, 6, ["FAILURE_GRIPPER"], sim_s=80.0, wall_s=100.0),
        TreeResult(1, "oracle", 6, 0, 0, 0),
    ]
    md = summary_markdown(rs)
    assert "| 0 | oracle | 6 | 6 | - | - | 5 | 0.83 | 0.83 | 6 | gripper | 80.0 | 100.0 | 3.8 | 3.0 |" in md
    assert "nan" not in md.lower()


def test_run_tree_is_a_harvest_command():
    from harvest_bringup.cli import register_run_tree

    p = argparse.ArgumentParser()
    register_run_tree(p.add_subparsers(dest="command"))
    args = p.parse_args(["run-tree", "--perception", "oracle", "--trees", "2", "--target-timeout", "5"])
    from harvest_bringup.cli import _config
    from harvest_bringup.trial_config import TreeConfig

    cfg = _config(TreeConfig, "run-tree", args)
    assert (cfg.perception, cfg.trees, cfg.fruits, cfg.target_timeout_s) == ("oracle", 2, 6, 5.0)


class _FakeStack:
    """The HarvestExperiment surface TreeHarvest uses: a tree of fruits at x; the arm picks all but one."""

    perception = "oracle"

    def __init__(self, xs, miss_x):
        self.left = list(xs)
        self.miss_x = miss_x
        self.now_ns = 1_000
        self.in_basket = 0
        self.commands = []

    def reset(self, seed, level, n_fruits):
        from harvest.v1 import sim_pb2

        gt = sim_pb2.GroundTruth()
        gt.header.stamp_ns = self.now_ns
        for i in range(n_fruits):
            gt.fruits.add(fruit_id=i, occlusion_ratio=0.1)
        return gt

    def latest_targets(self, after_ns=0):
        self.now_ns += 100
        msg = targets(*[(x, 0.1, 0.5) for x in self.left])
        msg.header.stamp_ns = self.now_ns
        return msg

    def harvest(self, target, targets_msg, seq):
        self.commands.append(target.centre_base_m.x)
        return seq

    def wait_result(self, cid, timeout_s, on_step=None):
        from harvest.v1 import arm_pb2

        x = self.commands[-1]
        r = arm_pb2.ArmResult(command_id=cid)
        self.now_ns += 10_000_000_000
        r.header.stamp_ns = self.now_ns
        if abs(x - self.miss_x) < 1e-9:
            r.kind, r.failure = arm_pb2.RESULT_FAILED, arm_pb2.FAILURE_GRIPPER
        else:
            r.kind = arm_pb2.RESULT_SUCCEEDED
            self.left.remove(x)
            self.in_basket += 1
        return r

    def ground_truth(self):
        from harvest.v1 import sim_pb2

        gt = sim_pb2.GroundTruth()
        gt.header.stamp_ns = self.now_ns
        for i in range(4):
            gt.fruits.add(fruit_id=i, in_basket=i < self.in_basket)
        return gt


def test_tree_run_picks_every_fruit_once_and_never_retries_a_failed_one():
    from harvest_bringup.tree import TreeHarvest

    stack = _FakeStack([0.60, 0.65, 0.70, 0.75], miss_x=0.65)
    res = TreeHarvest(stack).run(seed=1, n_fruits=4, target_timeout_s=1.0)
    assert (res.n_fruits, res.n_in_view, res.n_picked, res.attempts) == (4, 4, 3, 4)
    assert res.failures == ["FAILURE_GRIPPER"] and stack.commands.count(0.65) == 1
    assert res.share_picked == 0.75 and abs(res.sim_s - 40.0) < 1e-3


class _FakeHarvester:
    """The harvester's control and progress as HarvesterTree sees them: refuses the first start (the arm's
    deadman tripped by the reset), then runs the tree: 3 picked, one FAILURE_GRIPPER."""

    def __init__(self, stack):
        self.stack = stack
        self.requests = []
        self.progress = None

    def control(self, req, timeout_s=10.0):
        from harvest.v1 import arm_pb2
        from harvest.v1 import harvester_pb2 as H

        self.requests.append(req)
        if len(self.requests) == 1:
            return H.HarvesterControlReply(accepted=False, refusal=H.CONTROL_REFUSAL_ARM_FAULT, reason="deadman")
        p = H.HarvesterProgress(run_id=7, state=H.HARVESTER_STATE_DONE, reason="the scan found nothing more")
        for ok in (True, False, True, True):
            p.picks.add(succeeded=ok, failure=0 if ok else arm_pb2.FAILURE_GRIPPER)
        self.stack.in_basket, self.stack.now_ns = 3, self.stack.now_ns + 40_000_000_000
        self.progress = p
        return H.HarvesterControlReply(accepted=True, run_id=7, state=H.HARVESTER_STATE_SCANNING)

    def newest(self):
        return self.progress

    def pick_end_ns(self):
        return self.stack.now_ns


def test_run_tree_through_the_harvester_resets_starts_a_tree_run_waits_for_done_and_scores():
    from harvest.v1 import harvester_pb2 as H
    from harvest_bringup.tree import HarvesterTree

    stack = _FakeStack([0.60, 0.65, 0.70, 0.75], miss_x=0.65)
    harvester = _FakeHarvester(stack)
    res = HarvesterTree(stack, harvester, views=3).run(seed=1, n_fruits=4, run_timeout_s=5.0)
    start = harvester.requests[-1]
    assert len(harvester.requests) == 2  # the refusal of a passing arm fault is retried
    assert (start.action, start.mode, start.views) == (H.HARVESTER_ACTION_START, H.HARVEST_MODE_TREE, 3)
    assert stack.commands == []  # bringup sent no HARVEST itself
    assert (res.n_fruits, res.n_in_view, res.n_picked, res.attempts) == (4, 4, 3, 4)
    assert res.failures == ["FAILURE_GRIPPER"] and abs(res.sim_s - 40.0) < 1e-3


def test_run_tree_through_the_harvester_says_why_it_could_not_start():
    from harvest.v1 import harvester_pb2 as H
    from harvest_bringup.experiment import ExperimentError
    from harvest_bringup.tree import HarvesterTree

    class Refuses:
        def control(self, req, timeout_s=10.0):
            return H.HarvesterControlReply(accepted=False, refusal=H.CONTROL_REFUSAL_ARM_ESTOPPED, reason="e-stopped")

        def newest(self):
            return None

        def pick_end_ns(self):
            return 0

    with pytest.raises(ExperimentError, match="e-stopped"):
        HarvesterTree(_FakeStack([0.6], miss_x=9.0), Refuses()).run(seed=1, n_fruits=1)


def test_run_tree_driver_flags_are_checked():
    from harvest_bringup.trial_config import TreeConfig

    assert TreeConfig(perception="oracle").driver == "harvester"
    with pytest.raises(ConfigError, match="driver"):
        TreeConfig(perception="oracle", driver="robot")
    with pytest.raises(ConfigError, match="views"):
        TreeConfig(perception="oracle", driver="direct", views=3)
