"""A second, independent MCAP implementation reads our recordings: @mcap/core (TypeScript) + protobufjs.

Needs Node >= 18 and ``npm ci --prefix tools/mcap-js`` (node_modules is not committed).
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
from pathlib import Path

import pytest

from harvest_core.keys import STREAMS, Delivery
from harvest_core.pubsub import TypedPublisher
from harvest_record import reader
from tests.helpers import WAIT_S, wait_matching, wait_until

from .conftest import (
    make_frame,
    make_masks,
    make_targets,
    processed,
    start_recorder,
)

TOOL = Path(__file__).resolve().parents[2] / "tools/mcap-js"
NODE = shutil.which("node")

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(NODE is None, reason="node is not installed"),
    pytest.mark.skipif(
        not (TOOL / "node_modules/@mcap/core").is_dir(), reason="run `npm ci --prefix tools/mcap-js` first"
    ),
]


def js_validate(path: Path, *flags: str) -> tuple[int, dict]:
    p = subprocess.run([NODE, str(TOOL / "validate.mjs"), str(path), *flags], capture_output=True, text=True,
                       timeout=WAIT_S * 4)  # fmt: skip
    return p.returncode, json.loads(p.stdout)


def digest(payloads: list[bytes]) -> str:
    hashes = sorted(hashlib.sha256(p).hexdigest() for p in payloads)
    return hashlib.sha256("\n".join(hashes).encode()).hexdigest()


def test_recorder_output_reads_identically_in_typescript(router, procs, tmp_path):
    out = tmp_path / "js.mcap"
    rec = start_recorder(procs, router, tmp_path, out, "rgbd", "masks", "targets", "--chunk-size", "0.25")
    keys = {name: STREAMS[name].key("panda0", "wrist") for name in ("rgbd", "masks", "targets")}
    for key in keys.values():
        wait_matching(router.session, key)
    pubs = {n: TypedPublisher(router.session, k, STREAMS[n].message, STREAMS[n].delivery) for n, k in keys.items()}
    for i in range(40):
        pubs["rgbd"].put(make_frame(i, 1_000 + i, w=160, h=120, codec="jpeg" if i % 2 else "rgb8"))
        pubs["masks"].put(make_masks(i, 1_000 + i, w=160, h=120))
        pubs["targets"].put(make_targets(i, 1_000 + i))
    wait_until(lambda: processed(router.session, keys["targets"]) == 40, what="all targets written")
    assert rec.terminate() == 0, rec.stderr()

    rc, js = js_validate(out)
    assert rc == 0, js
    assert js["complete"] and js["decode_failures"] == 0
    py: dict[str, list] = {}
    for m in reader.iter_messages(out):
        py.setdefault(m.topic, []).append(m)
    assert set(js["channels"]) == set(py)
    assert js["messages"] == js["decoded"] == sum(len(v) for v in py.values())
    for topic, msgs in py.items():
        ch = js["channels"][topic]
        assert ch["messages"] == len(msgs)
        assert ch["schema"] == msgs[0].schema_name
        assert ch["digest"] == digest([m.data for m in msgs]), topic
    for name, key in keys.items():
        # protobufjs decoded the embedded schema: the seqs our reader decodes from the same file
        ours = [STREAMS[name].message.FromString(m.data).header.seq for m in py[key]]
        assert js["channels"][key]["seqs"] == ours, key
        if STREAMS[name].delivery is not Delivery.LATEST:  # frames are best effort: one may drop under a burst
            assert ours == list(range(40)), key  # (a CI run lost frame 1 of 40 that way)
    assert {"harvest.recording", "harvest.recording.summary"} <= set(js["metadata"])
    assert any(t.endswith("/foxglove/image") for t in js["channels"])

    # a cut file: the TypeScript stream reader and ours read the same complete records
    data = out.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 3 // 5])
    rc, js_cut = js_validate(cut, "--stream")
    assert rc == 0 and not js_cut["complete"]
    ours = [m for m in reader.iter_messages(cut, allow_truncated=True)]
    assert js_cut["messages"] == len(ours) > 0
    rc, js_indexed = js_validate(cut)
    assert rc == 1 and "error" in js_indexed  # the indexed reader refuses a file without footer


def test_foxglove_channels_decode_with_the_foxglove_schema_package(tmp_path):
    """Every Foxglove channel a recording gets (images, depth, filled masks, link tree, arm, fruits, truth, URDF)
    decodes with @foxglove/schemas' own definitions, not the schema we embedded."""
    if not (TOOL / "node_modules/@foxglove/schemas").is_dir():
        pytest.skip("run `npm ci --prefix tools/mcap-js` first (@foxglove/schemas)")
    pytest.importorskip("pinocchio")
    import numpy as np

    from harvest.v1 import sim_pb2
    from harvest_core.joints import joint_state_msg
    from harvest_core.robot import HOME_SEED_RAD
    from harvest_record.foxglove import FoxgloveDeriver
    from harvest_record.writer import RecordingWriter

    gt = sim_pb2.GroundTruth()
    gt.header.stamp_ns, gt.header.frame_id = 1_000, "panda_link0"
    fruit = gt.fruits.add(fruit_id=4)
    fruit.pose_base.position.x, fruit.pose_base.orientation.w = 0.6, 1.0
    fruit.radii_m.x = fruit.radii_m.y = fruit.radii_m.z = 0.035
    targets = make_targets(0, 1_000, n=2)
    targets.camera_pose_base.orientation.w = 1.0
    inputs = [
        ("harvest/p/arm/joint_state", "joint_state", joint_state_msg(HOME_SEED_RAD, np.zeros(7), 1_000, 0, "p")),
        ("harvest/p/camera/wrist/rgbd", "rgbd", make_frame(0, 1_000, w=160, h=120)),
        ("harvest/p/perception/masks", "masks", make_masks(0, 1_000, w=160, h=120)),
        ("harvest/p/localiser/targets", "targets", targets),
        ("harvest/p/sim/truth", "sim_truth", gt),
    ]
    out = tmp_path / "fox.mcap"
    deriver = FoxgloveDeriver()
    with RecordingWriter(out) as w:
        for topic, stream, msg in inputs:
            for d in deriver.derive(topic, stream, msg):
                w.write_derived(d.topic, d.message, 1_000)
    p = subprocess.run([NODE, str(TOOL / "foxglove.mjs"), str(out)], capture_output=True, text=True, timeout=WAIT_S)
    assert p.returncode == 0, p.stdout + p.stderr
    js = json.loads(p.stdout)
    ch = js["channels"]
    assert all(c["decoded"] == c["messages"] == 1 for c in ch.values()), ch
    tf = ch["harvest/p/arm/joint_state/foxglove/tf"]
    assert {"panda_link1", "panda_link7", "panda_hand", "panda_leftfinger", "wrist_optical"} <= set(tf["children"])
    robot = ch["harvest/p/arm/joint_state/foxglove/robot"]
    assert robot["frame_locked"] == len(robot["entity_ids"]) and robot["cylinders"] >= 5
    assert ch["harvest/p/arm/joint_state/foxglove/robot_description"]["schema"] == "std_msgs/String"
    scene = ch["harvest/p/localiser/targets/foxglove/scene"]
    assert scene["entity_ids"] == ["targets/0", "targets/1"] and scene["spheres"] == 4 and scene["arrows"] == 2
    assert ch["harvest/p/sim/truth/foxglove/scene"]["entity_ids"] == ["truth/4"]
    depth = ch["harvest/p/camera/wrist/rgbd/foxglove/depth"]
    assert depth["encodings"] == ["16UC1"] and depth["size"] == [160, 120, 320] and depth["data_ok"]
    assert 0 < ch["harvest/p/perception/masks/foxglove/annotations"]["fill_alpha"] < 1
    assert ch["harvest/p/camera/wrist/rgbd/foxglove/image"]["formats"] == ["jpeg"]
