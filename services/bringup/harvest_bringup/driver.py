"""The harvester as the experiments drive it: its control queryable, its progress stream, and what it sent.

``harvest experiment`` / ``harvest demo`` (one fruit per trial, mode one) and ``harvest run-tree`` (mode tree) no
longer pick: they reset the simulated scene, start the harvester (``harvest run harvester``, docs/harvester.md)
through :class:`HarvesterClient`, wait until it reports an end state, and score what it did against the
simulator's ground truth. What it did is read off the contract like any viewer would: the HARVEST commands it
sent on ``arm/command`` (the target and the frame it came from), the arm's results of them on ``arm/result``
(steps, timings, failure), and its ``ViewDecision`` messages on ``experiment/views`` (the views of a look).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from typing import cast

from harvest.v1 import arm_pb2, harvester_pb2, views_pb2
from harvest_core.errors import HarvestError

log = logging.getLogger(__name__)

H = harvester_pb2
END_STATES = (H.HARVESTER_STATE_DONE, H.HARVESTER_STATE_FAULT, H.HARVESTER_STATE_IDLE)
FINAL_RESULTS = (arm_pb2.RESULT_SUCCEEDED, arm_pb2.RESULT_FAILED, arm_pb2.RESULT_REFUSED)
# a start refused for these is tried again: the arm's joint-state deadman trips while the simulator resets
TRANSIENT_REFUSALS = (H.CONTROL_REFUSAL_ARM_FAULT, H.CONTROL_REFUSAL_ARM_UNAVAILABLE)


class HarvesterUnavailable(HarvestError):
    """The harvester did not answer, or refused a start for good (the message says why)."""


class HarvesterClient:
    """The harvester's control queryable and progress stream, as an operator's client uses them, and the HARVEST
    commands, their results and the view decisions it published since :meth:`begin`."""

    def __init__(self, session, robot: str) -> None:
        from harvest_core.keys import HARVESTER_CONTROL, queryable_key, stream
        from harvest_core.pubsub import TypedSubscriber

        self.session, self.robot = session, robot
        self._key = queryable_key(robot, HARVESTER_CONTROL)
        self._lock = threading.Lock()
        self._newest: H.HarvesterProgress | None = None
        self._picks: set[int] = set()  # HARVEST command ids seen on arm/command
        self._pick_end_ns = 0  # the robot-clock stamp of the newest final result of one of them
        self.harvests: list[tuple[float, arm_pb2.ArmCommand]] = []  # since begin(): (arrival, command)
        self.finals: dict[int, tuple[float, arm_pb2.ArmResult]] = {}  # HARVEST id -> (arrival, final result)
        self.decisions: list[views_pb2.ViewDecision] = []  # since begin()
        self.steps: queue.SimpleQueue[tuple[int, str]] = queue.SimpleQueue()  # (HARVEST id, step done)
        st, cmd, res, vs = stream("harvester_progress"), stream("arm_command"), stream("arm_result"), stream("views")
        self._subs = [
            TypedSubscriber(session, st.key(robot), st.message, st.delivery, on_message=self._on_progress),
            TypedSubscriber(session, cmd.key(robot), cmd.message, cmd.delivery, on_message=self._on_command),
            TypedSubscriber(session, res.key(robot), res.message, res.delivery, on_message=self._on_result),
            TypedSubscriber(session, vs.key(robot), vs.message, vs.delivery, on_message=self._on_decision),
        ]

    def begin(self) -> None:
        """Forget the commands, results and decisions so far (a new trial)."""
        with self._lock:
            self.harvests, self.finals, self.decisions = [], {}, []
            self.steps = queue.SimpleQueue()

    def _on_progress(self, item) -> None:
        self._newest = item.message

    def _on_command(self, item) -> None:
        m = item.message
        if m.type == arm_pb2.ARM_COMMAND_HARVEST:
            with self._lock:
                self._picks.add(int(m.command_id))
                self.harvests.append((time.monotonic(), m))

    def _on_result(self, item) -> None:
        r = item.message
        with self._lock:
            if r.command_id not in self._picks:
                return
            if r.kind == arm_pb2.RESULT_STEP_DONE:
                self.steps.put((int(r.command_id), r.step))
            if r.kind in FINAL_RESULTS:
                self._pick_end_ns = max(self._pick_end_ns, int(r.header.stamp_ns))
                self.finals.setdefault(int(r.command_id), (time.monotonic(), r))

    def _on_decision(self, item) -> None:
        with self._lock:
            self.decisions.append(item.message)

    def pick_end_ns(self) -> int:
        """The robot clock at the end of the newest pick (0: none): the tree's sim time ends there, as the direct
        loop's does."""
        return self._pick_end_ns

    def control(self, req: H.HarvesterControlRequest, timeout_s: float = 10.0) -> H.HarvesterControlReply | None:
        from harvest_core.pubsub import decode, encoding_for

        req.requested_by = req.requested_by or "harvest bringup"
        enc = encoding_for(H.HarvesterControlRequest)
        for reply in self.session.get(self._key, payload=req.SerializeToString(), encoding=enc, timeout=timeout_s):
            if reply.ok is not None:
                return decode(reply.ok.payload.to_bytes(), H.HarvesterControlReply)
        return None

    def start(
        self,
        mode: int,
        views: int,
        max_picks: int = 0,
        scan: tuple[str, ...] = (),
        timeout_s: float = 30.0,
        stop: threading.Event | None = None,
    ) -> H.HarvesterControlReply:
        return start_run(self, mode, views, max_picks, scan, timeout_s, stop)

    def stop_run(self) -> None:
        self.control(H.HarvesterControlRequest(action=H.HARVESTER_ACTION_STOP))

    def newest(self) -> H.HarvesterProgress | None:
        return self._newest

    def ended(self, run_id: int) -> H.HarvesterProgress | None:
        """The newest progress if run ``run_id`` is in an end state (done, fault, idle after a stop), else None."""
        p = self._newest
        return p if p is not None and p.run_id == run_id and p.state in END_STATES else None

    def close(self) -> None:
        for sub in self._subs:
            sub.close()


def start_run(
    client,
    mode: int,
    views: int,
    max_picks: int = 0,
    scan: tuple[str, ...] = (),
    timeout_s: float = 30.0,
    stop: threading.Event | None = None,
) -> H.HarvesterControlReply:
    """A start through ``client.control``, accepted; repeated while the arm reports a passing fault (its
    joint-state deadman trips while the simulator resets the scene), as an operator would.
    :class:`HarvesterUnavailable` when it is refused for good or nobody answers."""
    deadline = time.monotonic() + timeout_s
    while True:
        req = H.HarvesterControlRequest(
            action=H.HARVESTER_ACTION_START, mode=cast(H.HarvestMode, mode), max_picks=max_picks, views=views
        )
        req.scan_poses.extend(scan)
        r = client.control(req)
        if r is not None and r.accepted:
            return r
        if (r is not None and r.refusal not in TRANSIENT_REFUSALS) or time.monotonic() > deadline:
            why = "no reply (is `harvest run harvester` running?)" if r is None else f"{r.reason}"
            raise HarvesterUnavailable(f"the harvester did not start: {why}")
        if stop is not None and stop.is_set():
            raise HarvesterUnavailable("stopped before the harvester started")
        time.sleep(0.5)


__all__ = ["END_STATES", "HarvesterClient", "HarvesterUnavailable", "start_run"]
