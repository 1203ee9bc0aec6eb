"""The attacks of the loopback attack run (issue 15), replayed against the real services in their own processes.

Every test ends with the checks of ``nothing_crashes_nothing_moves`` (conftest): every service still runs, and
the robot and its gripper stand where they stood before the first attack. Measured figures are logged
(``-o log_cli=true``) and recorded in docs/fault-table.md.
"""

from __future__ import annotations

import logging
import time

import numpy as np
import pytest
import zenoh

from harvest.v1 import arm_pb2, camera_pb2, joint_pb2, sim_pb2, targets_pb2
from harvest_core import joints
from harvest_core.keys import ARM_FINAL_RESULT, SIM_GROUND_TRUTH, SIM_RESET, queryable_key, stream
from harvest_core.pubsub import TypedPublisher, TypedSubscriber, encoding_for
from harvest_core.robot_clock import RobotClock
from harvest_core.session import COMMAND_RATE_LIMIT_HZ, ESTOP_RATE_LIMIT_HZ
from tests.helpers import wait_until

from .conftest import BOMB_ROBOT, ROBOT, from_the_simulator
from .payloads import bomb_frame, mask_bombs, payload_kinds, png_bomb

pytestmark = pytest.mark.integration
log = logging.getLogger(__name__)
CONTROL_PERIOD_S = 0.01  # the arm's control period (ArmConfig.control_period_s)


RATE_LIMITED = ("/arm/command", "/arm/reset")


def _put(session, key: str, payload: bytes, message_type, own_encoding: bool) -> None:
    """Raw put, blocking under congestion: every hostile payload reaches its subscriber. On the command keys this
    stack's router passes at most COMMAND_RATE_LIMIT_HZ puts per client (its command rate limit), on arm/estop
    ESTOP_RATE_LIMIT_HZ: paced."""
    enc = encoding_for(message_type) if own_encoding else zenoh.Encoding.TEXT_PLAIN
    session.put(key, payload, encoding=enc, congestion_control=zenoh.CongestionControl.BLOCK)
    if key.endswith(RATE_LIMITED):
        time.sleep(max(0.02, 4.0 / COMMAND_RATE_LIMIT_HZ))  # room for the link to batch two puts
    elif key.endswith("/arm/estop"):  # limited too, far above an operator's rate
        time.sleep(4.0 / ESTOP_RATE_LIMIT_HZ)  # under the router's e-stop rate limit


# (service, robot, stream, camera): every key a service subscribes to
SUBSCRIBED = [
    ("sim", ROBOT, "joint_trajectory", "wrist"),
    ("sim", ROBOT, "gripper_command", "wrist"),
    ("sim", ROBOT, "heartbeat", "arm"),
    ("arm", ROBOT, "targets", "wrist"),
    ("arm", ROBOT, "arm_command", "wrist"),
    ("arm", ROBOT, "arm_reset", "wrist"),
    ("arm", ROBOT, "arm_estop", "wrist"),
    ("arm", ROBOT, "joint_state", "wrist"),
    ("localiser", ROBOT, "masks", "wrist"),
    ("localiser", ROBOT, "rgbd", "wrist"),
    ("perception", ROBOT, "sim_masks", "wrist"),  # the oracle
    ("perception", BOMB_ROBOT, "rgbd", "wrist"),  # the model
]
N_UNDECODABLE = 18  # of the 29 kinds: 16 do not parse, 2 carry another encoding (tests/hostile/payloads.py)


@pytest.mark.parametrize(
    ("service", "robot", "name", "camera"), SUBSCRIBED, ids=[f"{s}-{n}" for s, _, n, _ in SUBSCRIBED]
)
def test_the_29_malformed_payload_kinds_on_every_subscribed_key(stack, service, robot, name, camera):
    st = stream(name)
    key = st.key(robot, camera)
    before = stack.counters(service, key, robot)
    kinds = payload_kinds(st.message, robot)
    for payload, own_encoding in kinds.values():
        _put(stack.session, key, payload, st.message, own_encoding)

    command = name in ("joint_trajectory", "gripper_command")

    def counted():  # received alone does not tell: live joint states and frames arrive meanwhile
        now = stack.counters(service, key, robot)
        handled = sum(now.drop_reasons.values()) + now.processed - sum(before.drop_reasons.values()) - before.processed
        done = now.malformed - before.malformed >= N_UNDECODABLE and (not command or handled >= len(kinds))
        return now if done else None

    wait_until(counted, 20.0, f"{service} counted the {len(kinds)} payloads on {key}")
    if name == "arm_estop":  # fail-safe: every one of them latched the e-stop; cleared for the next attacks
        from .test_estop_flood import Arm, _reset

        _reset(Arm(stack.session, stack.endpoint, ROBOT), 3_997_000)
    now = stack.counters(service, key, robot)  # again: nothing more may turn up as malformed
    # exactly the undecodable ones are malformed (empty included); what parses is each service's to refuse
    assert now.malformed - before.malformed == N_UNDECODABLE, dict(now.drop_reasons)
    assert now.drop_reasons["empty"] - before.drop_reasons["empty"] == 1
    if command:  # robot commands: nothing that parses is obeyed
        assert now.processed == before.processed, dict(now.drop_reasons)
        assert sum(now.drop_reasons.values()) - sum(before.drop_reasons.values()) == len(kinds)


@pytest.mark.parametrize("which", [SIM_RESET, SIM_GROUND_TRUTH, ARM_FINAL_RESULT])
def test_malformed_queries_get_an_error_reply_at_once(stack, which):
    """The attack: an error on sim/reset left the querier waiting for its timeout."""
    request_type = {SIM_RESET: sim_pb2.SimResetRequest, SIM_GROUND_TRUTH: sim_pb2.GroundTruthRequest}.get(
        which, arm_pb2.ArmResultQuery
    )
    for name, (payload, _) in payload_kinds(request_type, ROBOT).items():
        if name in ("empty", "foreign_encoding", "no_encoding"):
            continue  # an empty request is the default one; queryables do not judge the encoding
        try:
            request_type.FromString(payload)
            continue  # parses: a valid request (a reset with junk numbers would change the scene)
        except Exception:
            pass
        t0 = time.monotonic()
        replies = list(stack.session.get(queryable_key(ROBOT, which), payload=payload, timeout=10.0))
        elapsed = time.monotonic() - t0
        assert len(replies) == 1 and replies[0].err is not None, name
        assert "malformed request" in replies[0].err.payload.to_string()
        assert elapsed < 2.0, f"{name}: error reply after {elapsed:.2f} s"


def _estop_latencies_ms(stack, estop_stream: str | None, first_id: int) -> tuple[list[float], int]:
    """Five ESTOPs on ``estop_stream`` (each RESET after its acknowledgement), while another process floods
    arm/command (tests/hostile/flood.py; no flood when ``estop_stream`` is None: the baseline, on arm/estop):
    the round trip put -> acknowledgement, and how many junk messages were sent."""
    import subprocess
    import sys

    from tests.conftest import subprocess_env

    acks: dict[int, float] = {}
    ack_stamp = [0]  # the newest acknowledgement's robot-clock stamp: a RESET stamped no earlier clears it

    def on_result(item) -> None:
        if item.message.detail == "e-stop latched":  # a coalesced acknowledgement lists every id it covers
            ack_stamp[0] = max(ack_stamp[0], int(item.message.header.stamp_ns))
            for cid in (item.message.command_id, *item.message.acknowledged_command_ids):
                if cid >= first_id:
                    acks.setdefault(cid, time.perf_counter())

    res = stream("arm_result")
    results = TypedSubscriber(stack.session, res.key(ROBOT), res.message, res.delivery, on_message=on_result)
    es = stream(estop_stream or "arm_estop")
    estops = TypedPublisher(stack.session, es.key(ROBOT), arm_pb2.ArmCommand, es.delivery, realtime=es.realtime)
    rs = stream("arm_reset")
    resets = TypedPublisher(stack.session, rs.key(ROBOT), rs.message, rs.delivery, realtime=True, express=True)
    clock = RobotClock(stack.session, ROBOT)  # RESET is stamped: the arm refuses a stale one
    flood = None
    if estop_stream is not None:
        args = [stack.endpoint, ROBOT, stream("arm_command").key(ROBOT), "3.0"]
        flood = subprocess.Popen(
            [sys.executable, "-m", "tests.hostile.flood", *args],
            env=subprocess_env(),
            stdout=subprocess.PIPE,
            text=True,
        )
    latencies_ms = []
    try:
        time.sleep(1.0)  # the flood in full swing (started, connected, sending) and the subscriptions settled
        for k in range(5):
            t0 = time.perf_counter()
            estops.put(arm_pb2.ArmCommand(command_id=first_id + k, type=arm_pb2.ARM_COMMAND_ESTOP))
            wait_until(lambda k=k: first_id + k in acks, 10.0, f"the acknowledgement of ESTOP {k}", poll=0.0005)
            latencies_ms.append((acks[first_id + k] - t0) * 1e3)
            reset = clock.stamp(arm_pb2.ArmCommand(command_id=first_id + 100 + k, type=arm_pb2.ARM_COMMAND_RESET))
            reset.header.stamp_ns = max(reset.header.stamp_ns, ack_stamp[0])
            resets.put(reset)
            time.sleep(0.2)  # rounds spaced out, under the router's rate limits
        sent = int(flood.communicate(timeout=30)[0].strip() or 0) if flood is not None else 0
    finally:
        if flood is not None and flood.poll() is None:
            flood.kill()
        for c in (results, estops, resets, clock):
            c.close()
    return latencies_ms, sent


def test_estop_is_acknowledged_within_a_control_period_under_a_junk_flood(stack):
    """The attack: an ESTOP inside a burst of junk on arm/command was dropped as queue_full, 5 times of 5, then,
    never dropped, was acknowledged 30-240 ms late (the flood's handling in the arm's Python). Now the router cuts
    the flood to a commander's rate before it reaches the arm, and the ESTOP is acknowledged at once."""
    base, _ = _estop_latencies_ms(stack, None, 899_000)
    command_key = stream("arm_command").key(ROBOT)
    before, t0 = stack.counters("arm", command_key).received, time.monotonic()
    fast, n_fast = _estop_latencies_ms(stack, "arm_estop", 900_000)
    slow, n_slow = _estop_latencies_ms(stack, "arm_command", 901_000)  # the same key as the flood
    reached, flood_s = stack.counters("arm", command_key).received - before, time.monotonic() - t0
    for what, lat, n in (("arm/estop, no flood", base, 0), ("arm/estop", fast, n_fast), ("arm/command", slow, n_slow)):
        log.info(
            "ESTOP on %s, %d junk messages on arm/command meanwhile: ack round trip ms %s (median %.1f)",
            what,
            n,
            [round(x, 1) for x in lat],
            float(np.median(lat)),
        )
    assert n_fast > 1000 and n_slow > 1000  # it was a flood
    assert len(fast) == len(slow) == 5  # never lost, even behind the flood on its own key
    # This stack's router cuts each client's puts on the command keys to COMMAND_RATE_LIMIT_HZ (harvest router
    # --command-rate-limit; per face: the test's own commands pass): the flood never reaches the arm's Python.
    # Without the limit every one of the junk messages did.
    log.info("of %d junk commands sent in %.1f s, %d reached the arm", n_fast + n_slow, flood_s, reached)
    assert reached <= COMMAND_RATE_LIMIT_HZ * flood_s + 50, (reached, n_fast + n_slow)
    # Without a flood the goal (one control period) is met here (medians 1.3-3.4 ms) but not guaranteed on a CI
    # machine loaded by other jobs (12.6 ms seen at load 10 on 2 cores): bound the regression at 5 periods.
    assert float(np.median(base)) < 5e3 * CONTROL_PERIOD_S, base
    # Under the flood, with the router's limit (200 Hz per client): medians 6.3 ms (arm/estop) and 2.7 ms
    # (arm/command) with an experiment running beside (without the limit, back to back: 85.8 and 67.9 ms). The
    # same 5-period bound as without a flood.
    assert float(np.median(fast)) < 5e3 * CONTROL_PERIOD_S and float(np.median(slow)) < 5e3 * CONTROL_PERIOD_S, (
        fast,
        slow,
    )
    assert max(fast) < 1e3 and max(slow) < 2e3, (fast, slow)
    assert int(stack.health("arm").info["estops"]) >= 15


def test_the_robot_state_check_reads_only_the_simulators_joint_states():
    """The attacks' own joint states reach the stack's reader too; the newest one was once taken for the robot's
    (an empty position: ERROR in teardown). Every one that parses is skipped; the simulator's is read."""
    sim = joints.joint_state_msg(np.full(7, 0.1), np.zeros(7), 5, 1, ROBOT, gripper_width_m=0.04)
    state = from_the_simulator(sim)
    assert state is not None and np.allclose(state.position_rad, 0.1) and state.gripper_width_m == 0.04
    parsed = 0
    for name, (payload, _) in payload_kinds(joint_pb2.JointState, ROBOT).items():
        try:
            msg = joint_pb2.JointState.FromString(payload)
        except Exception:
            continue
        parsed += 1
        assert from_the_simulator(msg) is None, name
    assert parsed >= 10
    assert from_the_simulator(joints.joint_state_msg(np.full(7, 0.1), np.zeros(7), 5, 1, "other")) is None


def test_forged_stamps_neither_move_nor_blind_the_arm(stack):
    """The attacks: one PickingTargets stamped 2^63 (TTL 1 ns) shadowed 20 s of real targets; one JointState
    stamped 2^63 left the arm in FAULT until restart."""
    tk, jk = stream("targets").key(ROBOT), stream("joint_state").key(ROBOT)
    before_t, before_j = stack.counters("arm", tk), stack.counters("arm", jk)
    forged = targets_pb2.PickingTargets(ttl_ns=1)
    forged.header.robot_id, forged.header.stamp_ns = ROBOT, 1 << 63
    t = forged.targets.add(instance_id=0, score=1.0)
    t.point_base_m.x, t.point_base_m.y, t.point_base_m.z = 0.6, 0.0, 0.6
    _put(stack.session, tk, forged.SerializeToString(), targets_pb2.PickingTargets, True)
    q, _, stamp = stack.robot_state()
    state = joints.joint_state_msg(q, np.zeros(7), 1 << 63, 0, ROBOT)
    _put(stack.session, jk, state.SerializeToString(), joint_pb2.JointState, True)
    now_t = wait_until(
        lambda: (
            (c := stack.counters("arm", tk)).drop_reasons["future_stamp"] > before_t.drop_reasons["future_stamp"]
            and c.processed > before_t.processed + 2
            and c
        ),
        20.0,
        "the forged targets refused and real ones taken after them",
    )
    now_j = wait_until(
        lambda: (
            (c := stack.counters("arm", jk)).drop_reasons["future_stamp"] > before_j.drop_reasons["future_stamp"] and c
        ),
        10.0,
        "the forged joint state refused",
    )
    assert now_t.processed > before_t.processed and now_j.received > before_j.received
    st = stream("arm_state")
    states = TypedSubscriber(stack.session, st.key(ROBOT), arm_pb2.ArmState, st.delivery)
    try:
        fresh = wait_until(lambda: states.recv(timeout=1.0), 5.0, "an arm state")
        assert fresh.message.mode == arm_pb2.ARM_MODE_IDLE, fresh.message  # not FAULT: the real states still count
        assert fresh.message.header.stamp_ns > stamp  # on the real clock, not the forged one
    finally:
        states.close()


def _trajectory(q_from: np.ndarray, robot: str, stamp_ns: int, velocity: float = 0.0) -> joint_pb2.JointTrajectory:
    q = np.tile(q_from, (3, 1))
    q[1, 0] += 0.05
    q[2, 0] += 0.1
    v = np.zeros_like(q)
    v[1, 0] = velocity
    return joints.trajectory_msg([0.5, 1.0, 1.5], q, v, robot, stamp_ns, 0, 99)


def test_forged_and_out_of_limit_robot_commands_are_refused_by_the_robot_side(stack):
    """Trajectories inside the joint limits at 250 rad/s (the Hermite curve overshot the limits by 0.19 rad), a
    forged future stamp, a stale stamp (the robot would jump along the curve), another robot's, an unstamped
    one; an empty or default GripperCommand (it closed the gripper)."""
    tk, gk = stream("joint_trajectory").key(ROBOT), stream("gripper_command").key(ROBOT)
    q, _, now = stack.robot_state()
    sent = {
        "bad_trajectory": _trajectory(q, ROBOT, now, velocity=250.0),
        "future_stamp": _trajectory(q, ROBOT, 1 << 63),
        "stale_command": _trajectory(q, ROBOT, max(1, now - 5_000_000_000)),
        "wrong_robot": _trajectory(q, "elsewhere", now),
        "unstamped": _trajectory(q, ROBOT, 0),
        # a stale stop at another position (a resumed commander's): held where the robot is, not pulled back
        "hold_here": joints.hold_msg(q + np.r_[0.3, np.zeros(6)], ROBOT, max(1, now - 5_000_000_000), 0, 98),
    }
    before_t, before_g = stack.counters("sim", tk), stack.counters("sim", gk)
    for msg in sent.values():
        _put(stack.session, tk, msg.SerializeToString(), joint_pb2.JointTrajectory, True)
    grip = joint_pb2.GripperCommand(width_m=0.0, command_id=1)  # close, with a default header (no robot, no stamp)
    _put(stack.session, gk, grip.SerializeToString(), joint_pb2.GripperCommand, True)
    _put(stack.session, gk, b"", joint_pb2.GripperCommand, True)
    grip.header.robot_id, grip.header.stamp_ns = ROBOT, 1 << 62
    _put(stack.session, gk, grip.SerializeToString(), joint_pb2.GripperCommand, True)

    def refused(key: str, before, reasons: dict[str, int]):
        c = stack.counters("sim", key)
        return c if all(c.drop_reasons[r] >= before.drop_reasons[r] + n for r, n in reasons.items()) else None

    expected_grip = {"wrong_robot": 1, "empty": 1, "future_stamp": 1}
    now_t = wait_until(lambda: refused(tk, before_t, dict.fromkeys(sent, 1)), 10.0, "the trajectories refused")
    now_g = wait_until(lambda: refused(gk, before_g, expected_grip), 10.0, "the gripper commands refused")
    delta = {r: n - before_t.drop_reasons[r] for r, n in now_t.drop_reasons.items() if n != before_t.drop_reasons[r]}
    assert delta == dict.fromkeys(sent, 1), delta  # each refused once, for its own reason
    delta = {r: n - before_g.drop_reasons[r] for r, n in now_g.drop_reasons.items() if n != before_g.drop_reasons[r]}
    assert delta == expected_grip, delta
    time.sleep(2.0)  # the trajectories would have run by now (1.5 s long)


def test_size_bombs_are_refused_before_any_allocation(stack):
    """A 68-byte mask declaring 262144 x 262144 crashed the localiser, a 4-byte 32768 x 32768 one allocated
    1 GiB; a PNG frame whose header says 640 x 480 and whose image is 8000 x 8000 (192 MB decoded; the attack
    used 16000 x 16000) drove perception to 1.7 GB and 6 s per frame."""
    mk = stream("masks").key(ROBOT)
    fs = stream("rgbd")
    frames = TypedSubscriber(stack.session, fs.key(ROBOT), fs.message, fs.delivery)
    try:
        frame = wait_until(lambda: frames.recv(timeout=1.0), 10.0, "a live frame").message
    finally:
        frames.close()
    before = stack.counters("localiser", mk)
    msg = mask_bombs(ROBOT, frame.header.stamp_ns)  # of a frame the localiser has: it decodes the masks
    msg.header.seq, msg.camera_id = frame.header.seq, frame.camera_id
    _put(stack.session, mk, msg.SerializeToString(), type(msg), True)
    after = wait_until(
        lambda: (
            (c := stack.counters("localiser", mk)).drop_reasons["bad_mask"] >= before.drop_reasons["bad_mask"] + 2 and c
        ),
        10.0,
        "both mask bombs refused",
    )
    assert after.drop_reasons["bad_mask"] >= before.drop_reasons["bad_mask"] + 2, dict(after.drop_reasons)

    fk = stream("rgbd").key(BOMB_ROBOT)
    pid = stack.procs["perception"].pid

    def rss_mb() -> float:
        for line in open(f"/proc/{pid}/status"):
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
        return 0.0

    rss0 = rss_mb()
    before = stack.counters("perception", fk, BOMB_ROBOT)
    frame = bomb_frame(BOMB_ROBOT, png_bomb(8000, 8000))
    t0 = time.monotonic()
    for _ in range(3):
        _put(stack.session, fk, frame.SerializeToString(), camera_pb2.RgbdFrame, True)
    after = wait_until(
        lambda: (
            (c := stack.counters("perception", fk, BOMB_ROBOT)).received >= before.received + 3
            # the refusal itself, not any drop: the superseded two are counted first, before the newest is decoded
            # (waiting on the sum of drops let CI read the counters in between)
            and c.drop_reasons["undecodable"] >= before.drop_reasons["undecodable"] + 1
            and c
        ),
        20.0,
        "the PNG bombs refused",
    )
    elapsed = time.monotonic() - t0
    grown = rss_mb() - rss0
    log.info(
        "PNG bomb x3 (%d bytes each): refused in %.2f s, perception RSS %+.0f MB", frame.ByteSize(), elapsed, grown
    )
    assert after.processed == before.processed  # never segmented
    # refused by its header's size (the newest of the three; the others superseded in perception's 1-frame buffer)
    assert after.drop_reasons["undecodable"] >= before.drop_reasons["undecodable"] + 1, dict(after.drop_reasons)
    assert grown < 100, f"perception grew {grown:.0f} MB"


def test_a_flooding_camera_does_not_starve_the_localiser(stack):
    """A flood of tiny frames on camera/evil/rgbd: the localiser gave zero targets during the flood."""
    ts = stream("targets")
    got: list[float] = []
    targets = TypedSubscriber(
        stack.session, ts.key(ROBOT), ts.message, ts.delivery, on_message=lambda _i: got.append(time.monotonic())
    )
    evil = stream("rgbd").key(ROBOT, "evil")
    tiny = camera_pb2.RgbdFrame(height=2, width=2, rgb=b"\0" * 12, camera_id="evil")
    tiny.header.robot_id = ROBOT
    try:
        wait_until(lambda: got, 30.0, "targets from the live camera before the flood")
        t0 = time.monotonic()
        n = 0
        while time.monotonic() - t0 < 3.0:
            tiny.header.seq = n
            _put(stack.session, evil, tiny.SerializeToString(), camera_pb2.RgbdFrame, True)
            n += 1
        during = [t for t in got if t >= t0]
        log.info("camera flood: %d frames in 3 s on %s; %d target sets meanwhile", n, evil, len(during))
        assert len(during) >= 2, f"{len(during)} target sets during the flood (frames at 2 Hz: 6 expected)"
    finally:
        targets.close()


def test_a_final_result_published_while_the_client_was_away_is_recovered(stack):
    """The arm's final result published during a router outage was lost for good."""
    from harvest_bringup.experiment import HarvestExperiment

    cmd = arm_pb2.ArmCommand(command_id=777, type=arm_pb2.ARM_COMMAND_MOVE_JOINTS, joint_position_rad=[0.0] * 6)
    ck = stream("arm_command").key(ROBOT)
    before = stack.counters("arm", ck)
    _put(stack.session, ck, cmd.SerializeToString(), arm_pb2.ArmCommand, True)
    # refused and its result published while nobody subscribed to arm/result
    wait_until(lambda: stack.counters("arm", ck).received > before.received, 10.0, "the command at the arm")
    client = HarvestExperiment(stack.session, ROBOT)
    try:
        r = wait_until(lambda: client.final_result(777), 10.0, "the final result by query")
        assert (r.kind, r.failure) == (arm_pb2.RESULT_REFUSED, arm_pb2.FAILURE_BAD_COMMAND)
        assert client.wait_result(777, timeout_s=0.5).command_id == 777  # the client's wait falls back to it
    finally:
        client.close()


def test_harvest_status_shows_every_counter_of_the_fault_table(stack):
    """docs/fault-table.md names, per attack, the counter where it shows in `harvest status`: they are there."""
    import json
    import subprocess

    from tests.conftest import HARVEST, subprocess_env

    def status(robot: str) -> dict:
        out = subprocess.run(
            [HARVEST, "status", "--json", "--robot", robot, "-e", stack.endpoint],
            capture_output=True,
            text=True,
            timeout=60,
            env=subprocess_env(),
        )
        assert out.returncode == 0, out.stderr
        return {r["service"]: r for r in json.loads(out.stdout)}

    rows, bomb = status(ROBOT), status(BOMB_ROBOT)

    def reasons(service: str, name: str, camera: str = "wrist", table=rows) -> dict:
        return table[service]["streams"][stream(name).key(table[service]["robot"], camera)]["drop_reasons"]

    traj = reasons("sim", "joint_trajectory")
    assert {"bad_trajectory", "future_stamp", "stale_command", "wrong_robot", "unstamped", "empty"} <= set(traj)
    assert {"wrong_robot", "empty", "future_stamp"} <= set(reasons("sim", "gripper_command"))
    assert "future_stamp" in reasons("arm", "targets") and "future_stamp" in reasons("arm", "joint_state")
    assert "not_estop" in reasons("arm", "arm_estop") and "not_reset" in reasons("arm", "arm_reset")
    assert int(rows["arm"]["info"]["estops"]) >= 15
    assert "bad_mask" in reasons("localiser", "masks")
    assert set(reasons("perception", "rgbd", table=bomb)) & {"wrong_size", "undecodable"}
    for service, robot, name, camera in SUBSCRIBED:  # the 29 kinds: 18 malformed on every subscribed key
        table = rows if robot == ROBOT else bomb
        assert table[service]["streams"][stream(name).key(robot, camera)]["malformed"] >= N_UNDECODABLE


def test_no_service_logged_a_traceback(stack):
    """Every hostile message above was refused by a check, not by an exception that happened to be caught."""
    for name in stack.procs:
        text = stack.logs[name].read_text(errors="replace")
        assert "Traceback" not in text, f"{name}: {text[text.index('Traceback') - 500 :][:3000]}"


def test_harvest_estop_latches_and_reset_clears_from_the_command_line(stack):
    """`harvest estop` (the operator's e-stop, on arm/estop) is acknowledged; `--reset` clears it; no arm: exit 1."""
    import subprocess

    from tests.conftest import HARVEST, subprocess_env

    def estop(*extra: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [HARVEST, "estop", "--robot", ROBOT, "-e", stack.endpoint, *extra],
            capture_output=True, text=True, timeout=60, env=subprocess_env(),
        )  # fmt: skip

    before = int(stack.health("arm").info.get("estops", "0"))
    r = estop()
    assert r.returncode == 0 and "e-stop latched" in r.stdout, r.stdout + r.stderr
    assert int(stack.health("arm").info["estops"]) > before  # latched by the arm itself
    r = estop("--reset")
    assert r.returncode == 0 and "e-stop reset" in r.stdout, r.stdout + r.stderr
    r = subprocess.run([HARVEST, "estop", "--robot", "nobody", "-e", stack.endpoint, "--timeout", "0.5"],
                       capture_output=True, text=True, timeout=60, env=subprocess_env())  # fmt: skip
    assert r.returncode == 1 and "no acknowledgement from nobody/arm" in r.stderr
