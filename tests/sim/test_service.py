"""`harvest run sim` over a real Zenoh router: streams stamped in sim time, commands executed, queries answered."""

from __future__ import annotations

import threading

import numpy as np
import pytest

zenoh = pytest.importorskip("zenoh")

from tests.helpers import wait_until  # noqa: E402


@pytest.fixture
def sim_service(router_endpoint):
    from harvest_core.service import run_service
    from harvest_core.session import ZenohSettings
    from harvest_sim.service import SPEC, SimConfig

    cfg = SimConfig(
        zenoh=ZenohSettings(connect=[router_endpoint]),
        seed=2,
        time_scale=0.0,
        frame_rate_hz=5.0,
        joint_state_rate_hz=100.0,
        occlusion_levels=["low"],
    )
    stop = threading.Event()
    thread = threading.Thread(target=run_service, args=(SPEC, cfg, stop), daemon=True)
    thread.start()
    yield cfg
    stop.set()
    thread.join(timeout=20)
    assert not thread.is_alive()


@pytest.mark.slow
@pytest.mark.integration
def test_streams_commands_and_queries(sim_service, client_session):
    from harvest.v1 import camera_pb2, joint_pb2, sim_pb2
    from harvest_core.frames import decode_depth, decode_rgb
    from harvest_core.keys import SIM_GROUND_TRUTH, SIM_RESET, sim_key, stream
    from harvest_core.pubsub import encoding_for
    from harvest_core.robot import ARM_JOINTS
    from tests.helpers import query_health

    robot = sim_service.robot_id
    states, frames = [], []
    lock = threading.Lock()

    def on_js(sample):
        with lock:
            states.append(joint_pb2.JointState.FromString(sample.payload.to_bytes()))

    def on_frame(sample):
        with lock:
            frames.append(camera_pb2.RgbdFrame.FromString(sample.payload.to_bytes()))

    s1 = client_session.declare_subscriber(stream("joint_state").key(robot), on_js)
    s2 = client_session.declare_subscriber(stream("rgbd").key(robot, sim_service.camera_id), on_frame)
    wait_until(lambda: len(frames) >= 3 and len(states) >= 50, what="3 frames and 50 joint states")
    with lock:
        js = list(states)
        fr = list(frames)
    stamps = np.array([m.header.stamp_ns for m in js])
    assert np.all(np.diff(stamps) > 0)
    assert np.median(np.diff(stamps)) <= 10_000_000  # >= 100 Hz of sim time
    f = fr[-1]
    assert (f.width, f.height) == (640, 480)
    assert decode_rgb(f).shape == (480, 640, 3) and decode_depth(f).dtype == np.uint16
    assert abs(f.intrinsics.fx - 502.6) < 1.0

    # Ground truth at home, where the requested occlusion was applied.
    replies = list(
        client_session.get(
            sim_key(robot, SIM_GROUND_TRUTH),
            payload=sim_pb2.GroundTruthRequest(include_masks=True).SerializeToString(),
            timeout=20.0,
        )
    )
    gt = sim_pb2.GroundTruth.FromString(replies[0].ok.payload.to_bytes())
    assert len(gt.fruits) == 6 and all(fr.attached for fr in gt.fruits)
    # fruit 0 was requested at low occlusion in the home view: in view, and measured in the low class
    assert gt.fruits[0].occlusion_level == sim_pb2.OCCLUSION_LOW and 0.01 < gt.fruits[0].occlusion_ratio <= 0.20
    assert any(fr.amodal_mask.width > 0 for fr in gt.fruits)

    # A trajectory in sim time: move joint 1 by 0.2 rad in 0.5 s.
    q0 = np.array(js[-1].position_rad)
    traj = joint_pb2.JointTrajectory(names=list(ARM_JOINTS), trajectory_id=1)
    traj.points.add(time_from_start_s=0.5, position_rad=(q0 + [0.2, 0, 0, 0, 0, 0, 0]).tolist())
    traj.header.robot_id, traj.header.stamp_ns = robot, states[-1].header.stamp_ns  # for this robot, on its clock
    pub = client_session.declare_publisher(stream("joint_trajectory").key(robot))
    pub.put(b"\x08\xff\xff garbage")  # malformed: counted and dropped, the sim keeps running
    pub.put(traj.SerializeToString(), encoding=encoding_for(joint_pb2.JointTrajectory))
    wait_until(lambda: abs(states[-1].position_rad[0] - (q0[0] + 0.2)) < 2e-3, what="joint 1 at the target")
    health = query_health(client_session, robot, "sim", timeout=5.0)
    [traj_stats] = [st for st in health.streams if st.key == stream("joint_trajectory").key(robot)]
    assert (traj_stats.received, traj_stats.malformed) == (2, 1)  # the garbage counted, the trajectory run

    req = sim_pb2.SimResetRequest(seed=5, fruit_occlusion=[sim_pb2.OCCLUSION_HIGH], requested_by="test")
    replies = list(client_session.get(sim_key(robot, SIM_RESET), payload=req.SerializeToString(), timeout=30.0))
    reply = sim_pb2.SimResetReply.FromString(replies[0].ok.payload.to_bytes())
    assert reply.ok and reply.ground_truth.fruits[0].occlusion_level == sim_pb2.OCCLUSION_HIGH
    assert reply.ground_truth.fruits[0].occlusion_ratio > 0.5
    n = len(states)
    wait_until(lambda: len(states) > n + 10, what="10 more joint states")
    assert states[-1].header.stamp_ns > stamps[-1]  # stamps stay monotonic across the reset
    s1.undeclare()
    s2.undeclare()
