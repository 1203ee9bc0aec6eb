"""The simulator's queries (``sim/ground_truth``, ``sim/reset``), taken on Zenoh's threads and answered on the sim
thread between physics steps (the scene is single-threaded).

Pure (no Zenoh): :meth:`RequestServer.ground_truth` and :meth:`RequestServer.reset` are the queryables'
handlers (they wait up to ``timeout_s`` for the answer); :meth:`RequestServer.serve_pending` answers what waits,
on the sim thread. The scene comes from a runtime (``scene``, ``stamp_ns()``, ``frame_seq``, ``reset(seed,
levels)``: :class:`~harvest_sim.service.SimRuntime`, or a test's stand-in). A reset is refused when it names no
``requested_by`` or while a trajectory is running; a reset that fails rebuilds the configured scene and says why.
"""

from __future__ import annotations

import logging
import queue
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

from harvest.v1 import sim_pb2
from harvest_core.errors import QueryRefused
from harvest_sim.messages import ground_truth_msg

__all__ = ["RequestServer"]

log = logging.getLogger(__name__)

GROUND_TRUTH, RESET = "gt", "reset"


class RequestServer:
    """``after_reset()`` runs on the sim thread after every reset that was not refused, before its reply (the
    caller restarts its frame clock, renderer and pacer there: a reply means the stream runs again)."""

    def __init__(
        self,
        rt: Any,
        robot_id: str,
        default_seed: int,
        timeout_s: float,
        after_reset: Callable[[], None] = lambda: None,
    ) -> None:
        self.rt, self.robot_id, self.default_seed = rt, robot_id, default_seed
        self.timeout_s = timeout_s
        self.after_reset = after_reset
        self._requests: queue.Queue[tuple[str, Any, Future]] = queue.Queue()

    # ---- on Zenoh's threads -------------------------------------------------------------------------------------
    def ground_truth(self, req: sim_pb2.GroundTruthRequest) -> sim_pb2.GroundTruth:
        return self._submit(GROUND_TRUTH, req)

    def reset(self, req: sim_pb2.SimResetRequest) -> sim_pb2.SimResetReply:
        if not req.requested_by:  # an empty query reset the scene
            log.warning("sim/reset refused: the request names no requested_by (an empty reset is refused)")
            raise QueryRefused("reset refused: the request must name requested_by", reason="empty_request")
        return self._submit(RESET, req)

    def _submit(self, kind: str, req: Any) -> Any:
        fut: Future = Future()
        self._requests.put((kind, req, fut))
        return fut.result(timeout=self.timeout_s)

    # ---- on the sim thread --------------------------------------------------------------------------------------
    def serve_pending(self) -> int:
        """Answer every waiting request; the number of pauses by design among them (resets, mask queries)."""
        served = 0
        while True:
            try:
                kind, req, fut = self._requests.get_nowait()
            except queue.Empty:
                return served
            served += kind == RESET or bool(getattr(req, "include_masks", False))
            if not fut.set_running_or_notify_cancel():  # the querier gave up
                continue
            try:
                reply = self._answer_ground_truth(req) if kind == GROUND_TRUTH else self._answer_reset(req)
                if kind == RESET:
                    self.after_reset()
                fut.set_result(reply)
            except Exception as exc:  # reported to the querier as an error reply
                fut.set_exception(exc)

    def _answer_ground_truth(self, req: sim_pb2.GroundTruthRequest) -> sim_pb2.GroundTruth:
        rt = self.rt
        gt = rt.scene.ground_truth(include_masks=req.include_masks)
        gt.stamp_ns = rt.stamp_ns()
        return ground_truth_msg(gt, max(rt.frame_seq - 1, 0), self.robot_id, req.include_masks)

    def _answer_reset(self, req: sim_pb2.SimResetRequest) -> sim_pb2.SimResetReply:
        rt = self.rt
        if rt.scene.trajectory_running():  # a reset teleported the arm 2.1 rad between two joint states
            log.warning("sim/reset by %r refused: a trajectory is running", req.requested_by)
            raise QueryRefused(
                "reset refused: a trajectory is running (reset when the robot stands still)",
                reason="trajectory_running",
            )
        log.info("sim/reset requested by %r", req.requested_by)
        levels = [
            sim_pb2.OcclusionLevel.Name(v).removeprefix("OCCLUSION_").lower() if v else 0 for v in req.fruit_occlusion
        ]
        try:
            ratios = rt.reset(int(req.seed), levels)
        except Exception as exc:  # a bad request must not kill the sim; the old scene may be gone
            log.exception("reset failed")
            rt.reset(self.default_seed, [])
            return sim_pb2.SimResetReply(ok=False, detail=f"{type(exc).__name__}: {exc}")
        gt = rt.scene.ground_truth(include_masks=True)  # ratios in the reply; masks only on request
        gt.stamp_ns = rt.stamp_ns()
        return sim_pb2.SimResetReply(
            ok=True, detail=f"ratios {ratios}", ground_truth=ground_truth_msg(gt, rt.frame_seq, self.robot_id, False)
        )
