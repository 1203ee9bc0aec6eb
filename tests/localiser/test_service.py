"""`harvest run localiser` in-process over a real Zenoh router: frames + joint states + masks -> targets."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from harvest.v1 import health_pb2, targets_pb2
from harvest_core.keys import stream
from harvest_core.pubsub import TypedPublisher
from harvest_core.service import run_service
from harvest_core.session import ZenohSettings
from harvest_core.transforms import transform_points
from harvest_localiser.config import LocaliserConfig
from harvest_localiser.service import SPEC
from tests.helpers import query_health, wait_until

from .synthetic import sphere_scene
from .test_pipeline import HOME_Q, MS, STAMP, frame_msg, joint_msg, masks_msg, t_base_camera

pytestmark = pytest.mark.slow
ROBOT = "testbot"


def health(session, timeout: float = 2.0) -> health_pb2.Health | None:
    return query_health(session, ROBOT, "localiser", timeout)


@pytest.fixture
def localiser(router_endpoint):
    cfg = LocaliserConfig(robot_id=ROBOT, pending_timeout_s=0.1, zenoh=ZenohSettings(connect=[router_endpoint]))
    stop = threading.Event()
    thread = threading.Thread(target=run_service, args=(SPEC, cfg, stop), daemon=True)
    thread.start()
    yield cfg
    stop.set()
    thread.join(timeout=10)
    assert not thread.is_alive(), "the service did not stop on its stop event"


def test_service_publishes_targets_and_counts_missing_frames(localiser, client_session, kinematics) -> None:
    session = client_session
    wait_until(lambda: (h := health(session, 0.5)) is not None and h.state == health_pb2.HEALTH_OK)
    received: list[targets_pb2.PickingTargets] = []
    got = threading.Event()

    def on_target(sample) -> None:
        received.append(targets_pb2.PickingTargets.FromString(sample.payload.to_bytes()))
        got.set()

    sub = session.declare_subscriber(stream("targets").key(ROBOT), on_target)
    pubs = {
        name: TypedPublisher(session, stream(name).key(ROBOT), stream(name).message, stream(name).delivery)
        for name in ("rgbd", "joint_state", "masks")
    }
    s = sphere_scene(noise_mm=0.5)

    def processed(name: str) -> int:
        h = health(session, 0.5)
        key = stream(name).key(ROBOT, camera=localiser.camera_id)  # the configured camera: wrist/rgbd
        return sum(st.processed for st in (h.streams if h else []) if st.key == key)

    # Frames and joint states are best-effort (congestion DROP): publish until the service has cached them.
    for name, msgs in (
        ("joint_state", [joint_msg(HOME_Q, STAMP + dt * MS) for dt in (-10, 0, 10)]),
        ("rgbd", [frame_msg(s.depth_mm)]),
    ):

        def delivered(name=name, msgs=msgs) -> bool:
            for m in msgs:
                pubs[name].put(m)
            return processed(name) >= len(msgs)

        wait_until(delivered, poll=0.2, what="a delivered target")
    pubs["masks"].put(masks_msg([s.amodal]))
    assert got.wait(10.0), f"no targets within 10 s: {health(session)}"
    [msg] = received
    assert msg.header.stamp_ns == STAMP and len(msg.targets) == 1
    # the target's age when it was published, on the robot clock (newest joint state STAMP + 10 ms): what the
    # arm's TTL is measured against, in `harvest status`
    assert health(session).info["frame_to_target_ms"].startswith("median 10,"), health(session).info
    # The same target as the pipeline in-process: the sphere's centre and front surface in the base frame.
    [t] = msg.targets
    centre = np.asarray(s.centre, float)
    t_bc = t_base_camera(kinematics)
    expected_centre = transform_points(t_bc, centre)
    expected_front = transform_points(t_bc, centre - s.radius * centre / np.linalg.norm(centre))
    got_centre = np.array([t.centre_base_m.x, t.centre_base_m.y, t.centre_base_m.z])
    got_front = np.array([t.point_base_m.x, t.point_base_m.y, t.point_base_m.z])
    assert np.linalg.norm(got_centre - expected_centre) < 0.003
    assert np.linalg.norm(got_front - expected_front) < 0.003

    pubs["masks"].put(masks_msg([s.amodal, s.amodal], seq=3, stamp_ns=STAMP - 200 * MS))  # frame never seen
    masks_key = stream("masks").key(ROBOT)

    def no_frame_count() -> int:
        h = health(session, 0.5)
        stats = [st for st in (h.streams if h else []) if st.key == masks_key]
        return stats[0].drop_reasons.get("no_frame", 0) if stats else 0

    assert wait_until(lambda: no_frame_count() == 2)
    sub.undeclare()
    for p in pubs.values():
        p.close()
    assert len(received) == 1
    assert np.isfinite(msg.targets[0].quality)
