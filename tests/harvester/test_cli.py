"""`harvest harvester ...`: the requests the CLI sends."""

from __future__ import annotations

import argparse

from harvest.v1 import harvester_pb2 as H
from harvest_harvester.cli import _request, register_harvester


def parse(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    register_harvester(p.add_subparsers(dest="command"))
    return p.parse_args(["harvester", *argv])


def test_start_carries_mode_counts_scan_and_who():
    req = _request(
        parse("start", "continuous", "--max-picks", "4", "--views", "3", "--scan", "home, left", "--robot", "r1")
    )
    assert req.action == H.HARVESTER_ACTION_START and req.mode == H.HARVEST_MODE_CONTINUOUS
    assert (req.max_picks, req.views, list(req.scan_poses)) == (4, 3, ["home", "left"])
    assert req.requested_by == "operator" and req.header.robot_id == "r1" and req.header.stamp_ns > 0


def test_an_unknown_mode_goes_out_unspecified_for_the_harvester_to_refuse():
    assert _request(parse("start", "orchard")).mode == H.HARVEST_MODE_UNSPECIFIED


def test_each_action():
    for name, action in (
        ("pause", H.HARVESTER_ACTION_PAUSE),
        ("resume", H.HARVESTER_ACTION_RESUME),
        ("stop", H.HARVESTER_ACTION_STOP),
        ("status", H.HARVESTER_ACTION_STATUS),
    ):
        assert _request(parse(name)).action == action
