"""Oracle perception (simulation only): the simulator's ground-truth masks on the perception stream.

``harvest run perception --oracle`` subscribes ``harvest/<robot>/sim/masks`` (the simulator's amodal and
visible masks of each frame, published with ``gt_masks`` on) and republishes every message on
``harvest/<robot>/perception/masks``: the same ``InstanceMasks`` message, the frame's stamp and seq, score 1.0,
``model_id`` ``oracle``, its own ``output_seq`` and timings. Every downstream service runs unchanged, so a
closed-loop run with the oracle measures the robot without the model's errors.

A message of more instances than ``max_det`` (what the model could output) is refused whole and counted
(``too_many_instances``). It is a simulator-only tool: at start it looks for the simulator's liveliness token and its config, and refuses
(:class:`OracleUnavailable`, the process exits with a message) when no simulator is alive or the simulator does
not publish ground-truth masks. It never touches camera frames.
"""

from __future__ import annotations

import json
import logging
import time

from harvest.v1 import health_pb2, perception_pb2
from harvest_core.keys import alive_key, config_key

from .errors import PerceptionError

__all__ = ["ORACLE_MODEL_ID", "OracleUnavailable", "check_simulator", "refusal", "relay", "run_oracle"]

log = logging.getLogger(__name__)

ORACLE_MODEL_ID = "oracle"


class OracleUnavailable(PerceptionError):
    """Oracle perception asked for where there is no simulator publishing ground-truth masks."""


def check_simulator(session, robot: str, timeout_s: float) -> dict:
    """The running simulator's config; raises :class:`OracleUnavailable` with the reason when there is none or
    it does not publish ground-truth masks."""
    deadline = time.monotonic() + timeout_s
    alive = False
    while time.monotonic() < deadline and not alive:
        alive = any(r.ok is not None for r in session.liveliness().get(alive_key(robot, "sim"), timeout=1.0))
        if not alive:
            time.sleep(0.2)
    if not alive:
        raise OracleUnavailable(
            f"perception mode 'oracle' republishes the simulator's ground-truth masks, and no simulator is alive "
            f"({alive_key(robot, 'sim')} not seen within {timeout_s:g} s). The oracle exists only in simulation; "
            "on a real robot run perception without --oracle."
        )
    cfg = None
    for reply in session.get(config_key(robot, "sim"), timeout=max(1.0, deadline - time.monotonic())):
        if reply.ok is not None:
            cfg = json.loads(reply.ok.payload.to_string())
            break
    if cfg is None:
        raise OracleUnavailable(f"the simulator is alive but {config_key(robot, 'sim')} did not answer")
    if not cfg.get("gt_masks", False):
        raise OracleUnavailable(
            "the simulator does not publish ground-truth masks: start it with `harvest run sim --gt-masks` "
            "(or --set gt_masks=true) for oracle perception"
        )
    return cfg


def refusal(truth: perception_pb2.InstanceMasks, max_instances: int) -> str | None:
    """Why a ground-truth message is not relayed (``too_many_instances``: over the model's ``max_det``), or None.
    A count only: nothing of the instances is read."""
    return "too_many_instances" if len(truth.instances) > max_instances else None


def relay(truth: perception_pb2.InstanceMasks, output_seq: int, elapsed_ms: float = 0.0):
    """The perception message for one ground-truth message: same frame, masks and ratios; score 1.0."""
    out = perception_pb2.InstanceMasks()
    out.CopyFrom(truth)
    out.model_id = ORACLE_MODEL_ID
    out.output_seq = output_seq
    for inst in out.instances:
        inst.score = 1.0
    out.timings.preprocess_ms = out.timings.inference_ms = out.timings.postprocess_ms = 0.0
    out.timings.total_ms = elapsed_ms
    return out


def run_oracle(node, cfg) -> None:
    check_simulator(node.session, cfg.robot_id, cfg.oracle_wait_s)
    node.info.update(model_id=ORACLE_MODEL_ID, model="simulator ground truth (oracle)")
    truth = node.subscriber("sim_masks", capacity=4)
    masks = node.publisher("masks")
    output_seq = 0
    node.set_state(health_pb2.HEALTH_OK)
    log.info("oracle: republishing %s -> %s", truth.key, masks.key)
    while not node.stopping:
        item = truth.recv(timeout=0.1)
        if item is None:
            continue
        refused = refusal(item.message, cfg.max_det)
        if refused is not None:
            truth.counters.on_dropped(refused)
            log.debug("ground-truth masks seq %d refused: %s", item.message.header.seq, refused)
            continue
        t0 = time.perf_counter()
        masks.put(relay(item.message, output_seq, 0.0))
        output_seq += 1
        truth.counters.on_processed()
        node.info["latency_ms_last"] = f"{(time.perf_counter() - t0) * 1e3:.2f}"
