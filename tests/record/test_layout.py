"""deploy/foxglove/harvest-layout.json opens what the recorder and `harvest foxglove` publish: every topic it names
is a channel the deriver produces (or a harvest stream) for the default robot and camera."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from harvest.v1 import harvester_pb2, sim_pb2, views_pb2
from harvest_core.joints import joint_state_msg
from harvest_core.keys import STREAMS
from harvest_core.robot import HOME_SEED_RAD
from harvest_record.foxglove import FoxgloveDeriver

from .conftest import make_frame, make_masks, make_targets

LAYOUT = Path(__file__).resolve().parents[2] / "deploy/foxglove/harvest-layout.json"


def _topics(config) -> set[str]:
    """Every string under a key that names a topic (topics/annotations keys, *Topic / topicPath values)."""
    out: set[str] = set()
    if isinstance(config, dict):
        for k, v in config.items():
            if k in ("topics", "annotations") and isinstance(v, dict):
                out |= set(v)
            elif (
                (k.endswith("Topic") or k in ("topic", "topicPath")) and isinstance(v, str) and v.startswith("harvest/")
            ):
                out.add(v)
            else:
                out |= _topics(v)
    return out


def test_layout_names_only_channels_we_publish():
    pytest.importorskip("pinocchio")
    layout = json.loads(LAYOUT.read_text())
    panels = set(layout["configById"])
    assert {"3D!harvest", "Image!camera", "Image!depth"} <= panels
    inputs = {
        "rgbd": make_frame(0, 1),
        "masks": make_masks(0, 1),
        "sim_masks": make_masks(0, 1),
        "targets": make_targets(0, 1),
        "joint_state": joint_state_msg(HOME_SEED_RAD, np.zeros(7), 1, 0, "panda0"),
        "sim_truth": sim_pb2.GroundTruth(),
        "views": views_pb2.ViewDecision(trial=1),
        "harvester_progress": harvester_pb2.HarvesterProgress(),
    }
    d = FoxgloveDeriver()
    published = {STREAMS[name].key("panda0", "wrist") for name in inputs}
    for name, msg in inputs.items():
        published |= {x.topic for x in d.derive(STREAMS[name].key("panda0", "wrist"), name, msg)}
    named = _topics(layout["configById"])
    assert len(named) >= 10
    assert named <= published, named - published
    assert {t for t in published if "/foxglove/" in t} <= named  # and it opens every Foxglove channel
