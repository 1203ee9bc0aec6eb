"""Whole-tree harvest: the next fruit is the least occluded untried one; the summary never prints nan."""

from __future__ import annotations

import argparse

import numpy as np
from harvest_bringup.tree import TreeResult, choose, summary_markdown

from harvest.v1 import targets_pb2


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
    rs = [TreeResult(0, "oracle", 6, 6, 5, 6, ["FAILURE_GRIPPER"], 80.0, 100.0), TreeResult(1, "oracle", 6, 0, 0, 0)]
    md = summary_markdown(rs)
    assert "| 0 | oracle | 6 | 6 | 5 | 0.83 | 6 | gripper | 80.0 | 100.0 | 3.8 | 3.0 |" in md
    assert "nan" not in md.lower()


def test_run_tree_is_a_harvest_command():
    from harvest_bringup.cli import register_run_tree

    p = argparse.ArgumentParser()
    register_run_tree(p.add_subparsers(dest="command"))
    args = p.parse_args(["run-tree", "--perception", "oracle", "--trees", "2"])
    assert (args.perception, args.trees, args.fruits) == ("oracle", 2, 6)
