"""`harvest foxglove` on a running stack: a WebSocket client on loopback subscribes and receives a camera image, a
mask annotation and the link transforms, with the recording's channel names and encodings."""

from __future__ import annotations

import socket
import sys

import pytest

from harvest_core.keys import STREAMS
from tests.conftest import HARVEST, spawn
from tests.helpers import WAIT_S, free_port, query_health, wait_alive, wait_until

pytest.importorskip("foxglove")
pytest.importorskip("websockets")
pytest.importorskip("pinocchio")

pytestmark = [pytest.mark.integration]

ROBOT = "fx"


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


@pytest.fixture
def stack(router_endpoint, client_session):
    common = ["--connect", router_endpoint, "--robot", ROBOT]
    sim = ("run", "sim", "--seed", "3", "--set", "n_fruits=1", "--frame-rate", "5", "--gt-masks")
    port = free_port()
    procs = [spawn(HARVEST, *sim, *common)]
    try:
        # python -m: the command exists even where the `harvest` entry points predate it
        procs.append(spawn(sys.executable, "-m", "harvest_record", "foxglove", "--port", str(port), *common))
        wait_until(lambda: _listening(port), what="the bridge's WebSocket port", proc=procs[1])
        wait_alive(client_session, ROBOT, "sim", proc=procs[0])
        yield port, client_session
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=15)
            except Exception:
                p.kill()


def test_client_receives_image_mask_annotation_and_transforms(stack):
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations

    from harvest.v1 import joint_pb2

    from .fgclient import FoxgloveClient

    rgbd = STREAMS["rgbd"].key(ROBOT, "wrist")
    truth_masks = STREAMS["sim_masks"].key(ROBOT)
    js = STREAMS["joint_state"].key(ROBOT)
    truth = STREAMS["sim_truth"].key(ROBOT)
    want = {f"{rgbd}/foxglove/image", f"{truth_masks}/foxglove/annotations", f"{js}/foxglove/tf", js}
    want |= {f"{truth}/foxglove/scene", f"{js}/foxglove/robot"}
    got: dict[str, tuple[str, str, bytes]] = {}
    port, session = stack
    with FoxgloveClient(f"ws://127.0.0.1:{port}", topics=want) as client:
        for ch, _log_time, payload in client.messages(WAIT_S):
            if ch.topic in want and ch.topic not in got:
                got[ch.topic] = (ch.encoding, ch.schema_name, payload)
                # the joint state and its transforms come 40x as often as an image: once seen, they must not fill
                # the server's backlog for this client (CI once saw 69 images derived and none received)
                client.unsubscribe(ch.topic)
            if set(got) == want:
                break
    if set(got) != want:  # once seen in CI (the image): say what the bridge received, derived and dropped
        health = query_health(session, ROBOT, "foxglove", timeout=5.0)
        counters = (
            [] if health is None else [(s.key, s.received, s.processed, dict(s.drop_reasons)) for s in health.streams]
        )
        pytest.fail(f"missing {want - set(got)}; the bridge's (key, received, processed, drops): {counters}")
    enc, schema, data = got[f"{rgbd}/foxglove/image"]
    assert (enc, schema) == ("protobuf", "foxglove.CompressedImage")
    img = CompressedImage.FromString(data)
    assert img.format == "jpeg" and img.data[:2] == b"\xff\xd8" and img.frame_id == "wrist_optical"
    enc, schema, data = got[f"{truth_masks}/foxglove/annotations"]
    assert schema == "foxglove.ImageAnnotations"
    ann = ImageAnnotations.FromString(data)
    assert ann.points and len(ann.points[0].points) >= 3 and 0 < ann.points[0].fill_color.a < 1
    enc, schema, data = got[f"{js}/foxglove/tf"]
    assert schema == "foxglove.FrameTransforms"
    children = {t.child_frame_id for t in FrameTransforms.FromString(data).transforms}
    assert {"panda_link1", "panda_hand", "panda_leftfinger", "wrist_optical"} <= children
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    fruits = SceneUpdate.FromString(got[f"{truth}/foxglove/scene"][2]).entities
    assert [e.id for e in fruits] == ["truth/0"] and fruits[0].spheres[0].size.x > 0.02  # the sim's one fruit
    arm = SceneUpdate.FromString(got[f"{js}/foxglove/robot"][2]).entities
    assert all(e.frame_locked for e in arm) and {"panda_link0", "panda_hand"} <= {e.frame_id for e in arm}
    enc, schema, data = got[js]  # the harvest message itself, as recorded
    assert (enc, schema) == ("protobuf", "harvest.v1.JointState")
    assert len(joint_pb2.JointState.FromString(data).position_rad) >= 7
