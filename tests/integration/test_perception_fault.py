"""Perception SIGKILLed mid-pick, with the whole stack as separate processes: the arm finishes the pick from the
target it took (or fails it safely), refuses the next pick as stale instead of acting on the last targets, and
masks flow again once perception is back (restarted here as a supervisor would; `harvest launch` does it with
restart = "always"). Then the localiser frozen (SIGSTOP): its token lapses with its lease, the arm refuses a pick
meanwhile, and after SIGCONT it resolves masks again by itself."""

from __future__ import annotations

import signal
import time

import pytest

from harvest.v1 import arm_pb2, sim_pb2
from harvest_core.keys import SIM_RESET, sim_key, stream
from harvest_core.pubsub import TypedPublisher, TypedSubscriber, encoding_for
from tests.conftest import HARVEST, spawn
from tests.helpers import robot_stamped, stop_processes, wait_alive, wait_matching, wait_until

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROBOT = "pkill"
FINAL = (arm_pb2.RESULT_SUCCEEDED, arm_pb2.RESULT_FAILED, arm_pb2.RESULT_REFUSED)


def _final(results, command_id: int, timeout_s: float, steps: list | None = None):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        item = results.recv(timeout=0.5)
        if item is None or item.message.command_id != command_id:
            continue
        if steps is not None:
            steps.append(item.message.step)
        if item.message.kind in FINAL:
            return item.message
    return None


def test_perception_killed_mid_pick(router_endpoint, client_session, tmp_path):
    common = ["--connect", router_endpoint, "--robot", ROBOT]
    logs = {n: open(tmp_path / f"{n}.log", "w") for n in ("sim", "perception", "perception2", "localiser", "arm")}
    to = {n: {"stdout": f, "stderr": f} for n, f in logs.items()}
    procs = {
        "sim": spawn(HARVEST, "run", "sim", "--seed", "100", "--occlusion", "zero", "--set", "n_fruits=1",
                     "--frame-rate", "5", *common, **to["sim"]),
    }  # fmt: skip
    try:
        wait_alive(client_session, ROBOT, "sim", timeout=90, proc=procs["sim"])
        for name in ("perception", "localiser", "arm"):
            procs[name] = spawn(HARVEST, "run", name, *common, **to[name])
            wait_alive(client_session, ROBOT, name, timeout=90, proc=procs[name])
        ts, cs, rs = stream("targets"), stream("arm_command"), stream("arm_result")
        targets = TypedSubscriber(client_session, ts.key(ROBOT), ts.message, ts.delivery)
        results = TypedSubscriber(client_session, rs.key(ROBOT), rs.message, rs.delivery)
        commands = TypedPublisher(client_session, cs.key(ROBOT), cs.message, cs.delivery)
        # a scene with its fruit in view, as the experiment makes one
        reset = sim_pb2.SimResetRequest(seed=100, fruit_occlusion=[sim_pb2.OCCLUSION_ZERO], requested_by="test")
        for reply in client_session.get(sim_key(ROBOT, SIM_RESET), payload=reset.SerializeToString(),
                                        encoding=encoding_for(sim_pb2.SimResetRequest), timeout=60):  # fmt: skip
            assert reply.ok is not None
        wait_until(lambda: (t := targets.recv(timeout=0.5)) is not None and len(t.message.targets) > 0,
                   timeout=60, what="targets from the live masks")  # fmt: skip
        wait_matching(client_session, cs.key(ROBOT))
        commands.put(
            robot_stamped(client_session, ROBOT, arm_pb2.ArmCommand(command_id=1, type=arm_pb2.ARM_COMMAND_HARVEST))
        )  # the arm chooses
        steps: list[str] = []
        deadline = time.monotonic() + 60
        while "pre_grasp" not in steps and time.monotonic() < deadline:  # on its way to the fruit
            item = results.recv(timeout=0.5)
            if item is not None and item.message.command_id == 1:
                steps.append(item.message.step)
                assert item.message.kind not in FINAL, item.message
        assert "pre_grasp" in steps, steps
        procs["perception"].send_signal(signal.SIGKILL)
        killed = time.monotonic()
        first = _final(results, 1, 180, steps)
        assert first is not None, steps
        # the pick in progress goes on from the target it took: finished, or failed with a reason, never hung
        assert first.kind in (arm_pb2.RESULT_SUCCEEDED, arm_pb2.RESULT_FAILED), first
        # with perception gone the last targets age past their TTL: a new pick is refused, not run on them
        while time.monotonic() - killed < 3.0:
            time.sleep(0.1)  # until the targets are older than their TTL
        commands.put(
            robot_stamped(client_session, ROBOT, arm_pb2.ArmCommand(command_id=2, type=arm_pb2.ARM_COMMAND_HARVEST))
        )
        second = _final(results, 2, 60)
        assert second is not None and second.kind in (arm_pb2.RESULT_FAILED, arm_pb2.RESULT_REFUSED), second
        assert second.failure in (arm_pb2.FAILURE_STALE_TARGET, arm_pb2.FAILURE_NO_TARGET), (
            arm_pb2.FailureReason.Name(second.failure),
            second.detail,
        )
        assert second.step in ("", "idle"), second  # refused before any motion
        # perception back (the supervisor's restart): its masks flow again (the fruit may be in the basket by now,
        # so the masks may hold no instance: what is tested is that the stream is back)
        ms = stream("masks")
        masks = TypedSubscriber(client_session, ms.key(ROBOT), ms.message, ms.delivery)
        restarted = time.monotonic()
        procs["perception2"] = spawn(HARVEST, "run", "perception", *common, **to["perception2"])
        wait_until(lambda: masks.recv(timeout=0.5) is not None, timeout=90,
                   what="masks again after perception came back", proc=procs["perception2"])  # fmt: skip
        masks_back_s = time.monotonic() - restarted
        # The localiser frozen (SIGSTOP): noticed when its Zenoh lease runs out, no pick on its last targets,
        # and it goes on by itself after SIGCONT
        from tests.helpers import is_alive, query_health

        procs["localiser"].send_signal(signal.SIGSTOP)
        stopped = time.monotonic()
        try:
            wait_until(lambda: not is_alive(client_session, ROBOT, "localiser"), timeout=30,
                       what="the frozen localiser's token to lapse", poll=0.25)  # fmt: skip
            lapsed_s = time.monotonic() - stopped
            commands.put(
                robot_stamped(client_session, ROBOT, arm_pb2.ArmCommand(command_id=3, type=arm_pb2.ARM_COMMAND_HARVEST))
            )
            third = _final(results, 3, 60)
            assert third is not None and third.kind in (arm_pb2.RESULT_FAILED, arm_pb2.RESULT_REFUSED), third
            assert third.step in ("", "idle"), third
        finally:
            procs["localiser"].send_signal(signal.SIGCONT)
        resumed = time.monotonic()
        wait_until(lambda: is_alive(client_session, ROBOT, "localiser"), timeout=30, what="the localiser back")

        def processed() -> int:
            h = query_health(client_session, ROBOT, "localiser", timeout=2.0)
            st = [x for x in (h.streams if h else []) if x.key == ms.key(ROBOT)]
            return st[0].processed if st else 0

        n0 = processed()
        wait_until(lambda: processed() > n0 + 2, timeout=30, what="the localiser resolving masks again", poll=0.25)
        print(f"localiser frozen: token lapsed {lapsed_s:.1f} s after SIGSTOP, the pick meanwhile "
              f"{arm_pb2.FailureReason.Name(third.failure)}; masks resolved again {time.monotonic() - resumed:.1f} s "
              "after SIGCONT")  # fmt: skip
        print(f"pick in progress: {arm_pb2.ResultKind.Name(first.kind)} ({first.detail}); next pick "
              f"{arm_pb2.FailureReason.Name(second.failure)}; masks again {masks_back_s:.1f} s "
              "after perception was restarted")  # fmt: skip
    finally:
        stop_processes(procs.values())
        for f in logs.values():
            f.close()
