"""Oracle perception: the simulator's ground-truth masks republished on the masks stream, simulation only."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest

from harvest.v1 import perception_pb2
from harvest_core.keys import alive_key, config_key, stream
from harvest_core.masks import encode_mask
from tests.helpers import wait_alive, wait_until

zenoh = pytest.importorskip("zenoh")


def truth_message(seq: int) -> perception_pb2.InstanceMasks:
    m = perception_pb2.InstanceMasks(camera_id="wrist", image_width=64, image_height=48, model_id="sim-ground-truth")
    m.header.seq, m.header.stamp_ns, m.header.robot_id = seq, 1000 + seq, "orc"
    mask = np.zeros((48, 64), bool)
    mask[10:30, 20:40] = True
    inst = m.instances.add(instance_id=3, score=1.0, class_name="citrus", occlusion_ratio=0.4)
    inst.amodal_mask.CopyFrom(encode_mask(mask))
    inst.visible_mask.CopyFrom(encode_mask(mask[:, :] & (np.arange(64) < 30)))
    return m


class FakeSim:
    """Just what the oracle looks for: the sim's liveliness token and its config queryable."""

    def __init__(self, session, robot: str, gt_masks: bool) -> None:
        self.token = session.liveliness().declare_token(alive_key(robot, "sim"))
        cfg = json.dumps({"gt_masks": gt_masks, "n_fruits": 1}).encode()
        self.q = session.declare_queryable(config_key(robot, "sim"), lambda q: q.reply(config_key(robot, "sim"), cfg))

    def close(self) -> None:
        self.q.undeclare()
        self.token.undeclare()


def test_relay_keeps_frame_and_masks_and_sets_score_one():
    from harvest_perception.oracle import ORACLE_MODEL_ID, relay

    truth = truth_message(7)
    truth.instances[0].score = 0.3
    out = relay(truth, output_seq=5)
    assert out.model_id == ORACLE_MODEL_ID and out.output_seq == 5
    assert (out.header.seq, out.header.stamp_ns) == (7, 1007)
    assert out.instances[0].score == 1.0 and out.instances[0].instance_id == 3
    assert out.instances[0].amodal_mask == truth.instances[0].amodal_mask
    assert out.instances[0].visible_mask == truth.instances[0].visible_mask


def test_oracle_refuses_without_a_simulator(client_session):
    from harvest_perception.oracle import OracleUnavailable, check_simulator

    with pytest.raises(OracleUnavailable, match="no simulator is alive.*only in simulation"):
        check_simulator(client_session, "orc", timeout_s=1.0)


def test_oracle_refuses_a_simulator_without_ground_truth_masks(client_session):
    from harvest_perception.oracle import OracleUnavailable, check_simulator

    sim = FakeSim(client_session, "orc", gt_masks=False)
    try:
        with pytest.raises(OracleUnavailable, match="--gt-masks"):
            check_simulator(client_session, "orc", timeout_s=3.0)
    finally:
        sim.close()


def test_perception_service_in_oracle_mode_republishes_ground_truth(router_endpoint, client_session):
    from harvest_core.pubsub import TypedPublisher, TypedSubscriber
    from harvest_core.service import run_service
    from harvest_core.session import ZenohSettings
    from harvest_perception.config import PerceptionConfig
    from harvest_perception.service import SPEC

    sim = FakeSim(client_session, "orc", gt_masks=True)
    cfg = PerceptionConfig(zenoh=ZenohSettings(connect=[router_endpoint]), robot_id="orc", mode="oracle")
    stop = threading.Event()
    th = threading.Thread(target=run_service, args=(SPEC, cfg, stop), daemon=True)
    th.start()
    ms, gt = stream("masks"), stream("sim_masks")
    got = TypedSubscriber(client_session, ms.key("orc"), ms.message, ms.delivery)
    pub = TypedPublisher(client_session, gt.key("orc"), gt.message, gt.delivery)
    try:
        wait_alive(client_session, "orc", "perception", 20.0)
        wait_until(pub.matching, 20.0, "perception subscribed to the truth masks")
        for seq in range(3):
            pub.put(truth_message(seq))
        seen = [got.recv(timeout=10.0) for _ in range(3)]
        assert all(s is not None for s in seen)
        msgs = [s.message for s in seen]
        assert [m.header.seq for m in msgs] == [0, 1, 2]
        assert all(m.model_id == "oracle" and m.instances[0].score == 1.0 for m in msgs)
    finally:
        stop.set()
        th.join(timeout=10)
        got.close()
        pub.close()
        sim.close()
    assert not th.is_alive()


def test_perception_mode_is_validated():
    from harvest_core.errors import ConfigError
    from harvest_perception.config import PerceptionConfig

    with pytest.raises(ConfigError, match="mode"):
        PerceptionConfig(mode="perfect")
