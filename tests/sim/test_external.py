"""``robot = "external"``: the simulator's arm mirrors another robot's arm/joint_state (harvest_sim.external),
with plain arrays, on a scene, and as the service over Zenoh."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from harvest_core.errors import ConfigError
from harvest_core.robot import FR3_LIMITS, HOME_SEED_RAD, PANDA_LIMITS
from harvest_sim.external import ExternalMirror, JointStateFollower
from tests.helpers import wait_until

Q = np.array([0.1, -0.7, 0.05, -2.2, 0.0, 1.6, 0.8])


def _follower(stale_s: float = 0.25) -> JointStateFollower:
    return JointStateFollower("panda0", FR3_LIMITS.q_min, FR3_LIMITS.q_max, stale_s)


def test_the_follower_takes_valid_states_in_order() -> None:
    f = _follower()
    assert f.offer("panda0", 100, Q, 0.08, 1.0) is None
    assert f.latest.stamp_ns == 100 and np.array_equal(f.latest.q, Q)
    assert f.offer("panda0", 100, Q + 0.1, 0.08, 1.1)[0] == "out_of_order"  # a duplicate
    assert f.offer("panda0", 90, Q + 0.1, 0.08, 1.1)[0] == "out_of_order"  # older
    assert f.offer("panda0", 200, Q + 0.01, 0.04, 1.2) is None
    assert f.latest.stamp_ns == 200 and f.latest.gripper_width_m == 0.04 and f.accepted == 2


@pytest.mark.parametrize(
    ("robot", "q", "width", "stamp", "reason"),
    [
        ("panda1", Q, 0.08, 5, "wrong_robot"),
        ("panda0", Q[:6], 0.08, 5, "bad_joint_state"),
        ("panda0", np.r_[Q[:6], np.nan], 0.08, 5, "bad_joint_state"),
        ("panda0", Q, float("inf"), 5, "bad_joint_state"),
        ("panda0", Q, -0.01, 5, "bad_joint_state"),
        ("panda0", np.r_[3.0, Q[1:]], 0.08, 5, "outside_limits"),  # the FR3's joint 1 ends at 2.7437
        ("panda0", Q, 0.08, 0, "unstamped"),
    ],
)
def test_the_follower_refuses_what_no_robot_reports(robot, q, width, stamp, reason) -> None:
    f = _follower()
    f.offer("panda0", 1, Q, 0.08, 0.0)
    got = f.offer(robot, stamp, q, width, 0.1)
    assert got is not None and got[0] == reason and got[1]
    assert f.latest.stamp_ns == 1 and np.array_equal(f.latest.q, Q)  # the previous state stays


def test_the_model_ranges_bound_the_followed_states() -> None:
    q6 = np.r_[Q[:5], 4.2, Q[6]]  # an FR3 reaches 4.5169 rad on joint 6, a Panda 3.7525
    assert _follower().offer("panda0", 1, q6, 0.08, 0.0) is None
    panda = JointStateFollower("panda0", PANDA_LIMITS.q_min, PANDA_LIMITS.q_max)
    assert panda.offer("panda0", 1, q6, 0.08, 0.0)[0] == "outside_limits"


def test_staleness_stops_rendering_and_says_why() -> None:
    m = ExternalMirror("panda0", FR3_LIMITS.q_min, FR3_LIMITS.q_max, 0.25)
    assert not m.may_render(0.0)
    assert m.problem_changed(0.0) == (True, "external robot: no joint state from 'panda0' yet (arm/joint_state)")
    assert m.problem_changed(0.0)[0] is False  # reported once
    m.follower.offer("panda0", 10, Q, 0.08, 1.0)
    assert m.may_render(1.1)
    m.rendered()
    assert not m.may_render(1.1)  # this state is in a frame already: the next frame needs a newer one
    assert m.problem_changed(1.1) == (True, None)
    m.follower.offer("panda0", 20, Q, 0.08, 1.2)
    assert m.may_render(1.3)
    assert not m.may_render(1.5)  # 0.3 s without a state: stale, held, not rendered
    changed, why = m.problem_changed(1.5)
    assert changed and "0.30 s old" in why
    assert m.follower.stale_spells == 1 and m.follower.latest.stamp_ns == 20


def test_config_fields_are_validated() -> None:
    from harvest_sim.service import SimConfig

    assert SimConfig(robot="external").robot == "external"
    with pytest.raises(ConfigError, match="robot"):
        SimConfig(robot="franka")
    with pytest.raises(ConfigError, match="robot_model"):
        SimConfig(robot="external", robot_model="ur5")
    with pytest.raises(ConfigError, match="robot_model"):  # the simulator's own arm control is the Panda's
        SimConfig(robot="sim", robot_model="fr3")
    with pytest.raises(ConfigError, match="external_stale_s"):
        SimConfig(robot="external", external_stale_s=0.0)


@pytest.mark.slow
def test_place_robot_puts_the_scene_arm_at_the_followed_state() -> None:
    from harvest_sim.external import ExternalPose, place_robot
    from harvest_sim.scene import HarvestScene

    with HarvestScene.from_seed(3) as scene:
        q = np.array(HOME_SEED_RAD) + np.r_[0.3, 0.1, -0.2, 0.2, 0.1, -0.3, 0.2]
        tcp_before = scene.tcp_pose_base()
        place_robot(scene, ExternalPose(1, q, 0.05, 0.0))
        np.testing.assert_allclose(scene.joint_positions(), q, atol=1e-12)
        assert abs(scene.gripper_width_m() - 0.05) < 1e-9
        assert np.linalg.norm(scene.tcp_pose_base()[:3, 3] - tcp_before[:3, 3]) > 0.05  # the camera moved too
        scene.step(10)  # the servos point at the same place: physics does not pull the arm away
        assert float(np.max(np.abs(scene.joint_positions() - q))) < 0.01
        place_robot(scene, ExternalPose(2, q, 0.05, 0.0))
        np.testing.assert_allclose(scene.joint_positions(), q, atol=1e-12)


@pytest.fixture
def external_sim(router_endpoint):
    from harvest_core.service import run_service
    from harvest_core.session import ZenohSettings
    from harvest_sim.service import SPEC, SimConfig

    cfg = SimConfig(
        zenoh=ZenohSettings(connect=[router_endpoint]),
        seed=2,
        frame_rate_hz=5.0,
        robot="external",
        robot_model="fr3",
        n_fruits=1,
        render_subprocess=False,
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
def test_the_simulator_mirrors_arm_joint_state(external_sim, client_session) -> None:
    from harvest.v1 import camera_pb2, joint_pb2, sim_pb2
    from harvest_core.joints import hold_msg, joint_state_msg
    from harvest_core.keys import SIM_GROUND_TRUTH, sim_key, stream
    from harvest_core.pubsub import TypedPublisher
    from tests.helpers import query_health

    robot = external_sim.robot_id
    frames, own_states = [], []
    s1 = client_session.declare_subscriber(
        stream("rgbd").key(robot, "wrist"),
        lambda s: frames.append(camera_pb2.RgbdFrame.FromString(s.payload.to_bytes())),
    )
    js = stream("joint_state")
    pub = TypedPublisher(client_session, js.key(robot), joint_pb2.JointState, js.delivery)
    s2 = client_session.declare_subscriber(js.key(robot), lambda s: own_states.append(s))
    wait_until(lambda: query_health(client_session, robot, "sim") is not None, 60.0, "the simulator is up")
    wait_until(
        lambda: "no joint state" in query_health(client_session, robot, "sim").detail,
        30.0,
        "DEGRADED, nothing followed",
    )
    time.sleep(1.0)  # nothing to follow yet: no frames (a frame would claim a pose at a time)
    assert not frames

    stamps: list[int] = []
    q = np.array(HOME_SEED_RAD) + np.r_[0.2, 0.0, 0.0, 0.3, 0.0, -0.2, 0.0]
    stop = threading.Event()

    def robot_side() -> None:  # the franka backend's relay: 200 Hz on the robot's clock
        seq = 0
        while not stop.is_set():
            t = time.time_ns()
            stamps.append(t)
            pub.put(joint_state_msg(q, np.zeros(7), t, seq, robot, gripper_width_m=0.06))
            seq += 1
            time.sleep(0.005)

    th = threading.Thread(target=robot_side, daemon=True)
    th.start()
    try:
        wait_until(lambda: len(frames) >= 3, 60.0, "3 frames of the followed robot")
        f = frames[-1]
        assert f.header.stamp_ns in set(stamps)  # stamped with the followed state's robot-clock stamp
        gt = list(
            client_session.get(
                sim_key(robot, SIM_GROUND_TRUTH),
                payload=sim_pb2.GroundTruthRequest(include_masks=False).SerializeToString(),
                timeout=20.0,
            )
        )
        truth = sim_pb2.GroundTruth.FromString(gt[0].ok.payload.to_bytes())
        assert truth.header.stamp_ns in set(stamps)
        # its own commands are refused, with the reason counted
        tr = stream("joint_trajectory")
        tpub = TypedPublisher(client_session, tr.key(robot), tr.message, tr.delivery)
        hold = hold_msg(q, robot, time.time_ns(), 1, 1)
        wait_until(
            lambda: (tpub.put(hold), _dropped(client_session, robot, "external_robot"))[1], 20.0, "trajectory refused"
        )
        wait_until(lambda: query_health(client_session, robot, "sim").detail == "", 10.0, "health OK while followed")
    finally:
        stop.set()
        th.join()
    # the simulator published none of its own joint states: every one on the key is the robot side's
    assert len(own_states) <= len(stamps)
    wait_until(lambda: "old" in query_health(client_session, robot, "sim").detail, 10.0, "stale reported")
    n = len(frames)
    time.sleep(1.0)
    assert len(frames) <= n + 1  # stale: no new frames
    s1.undeclare()
    s2.undeclare()


def _dropped(session, robot: str, reason: str) -> bool:
    from tests.helpers import query_health

    h = query_health(session, robot, "sim")
    return h is not None and any(reason in str(s) for s in h.streams)


@pytest.mark.slow
def test_the_scene_draws_franky_sims_fr3_with_the_panda_kinematics() -> None:
    """robot_model = "fr3": franky-sim's installed FR3 (not copied here) under the scene's names; its TCP is the
    arm's FR3 kinematics (the Panda's) to machine precision, its joint ranges the FR3's."""
    pytest.importorskip("franky_sim", reason="the sim's [fr3] extra")
    import mujoco

    from harvest_arm.kinematics import PandaKinematics
    from harvest_arm.limits import JointLimits
    from harvest_core.robot import ARM_JOINTS
    from harvest_sim.external import ExternalPose, place_robot
    from harvest_sim.fr3 import fr3_urdf_path
    from harvest_sim.scene import HarvestScene

    assert "franky_sim" in str(fr3_urdf_path())
    kin = PandaKinematics(JointLimits.for_model("fr3"))
    with HarvestScene.from_seed(0, robot_model="fr3") as scene:
        m = scene.model
        ranges = [m.jnt_range[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in ARM_JOINTS]
        # the FR3's (its joint 6 reaches 4.5 rad, a Panda's 3.75); franky-sim's URDF gives the wider ranges of
        # Franka's description package (joint 1 +-2.9007), the arm plans within the datasheet's (+-2.7437)
        assert ranges[5][1] > 4.5 and np.all(np.array([r[1] for r in ranges]) >= FR3_LIMITS.q_max - 1e-6)
        for dq in (np.zeros(7), np.r_[0.3, 0.2, -0.1, 0.3, 0.2, -0.2, 0.4]):
            q = scene.home_q + dq
            place_robot(scene, ExternalPose(1, q, 0.08, 0.0))
            np.testing.assert_allclose(scene.tcp_pose_base(), np.asarray(kin.fk(q)), atol=1e-9)
        rgb, depth, _ = scene.render_rgbd()
        assert rgb.shape == (480, 640, 3) and rgb.std() > 5  # the wrist camera renders the scene
