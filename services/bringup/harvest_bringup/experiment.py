"""The harvesting experiment of the paper (Section IV, Table III) against the simulator, over Zenoh only.

Each trial resets the simulated tree with one target fruit at a requested occlusion level, waits for the
localiser's first fresh targets, asks the arm to harvest the best one (``ARM_COMMAND_HARVEST`` without a
target: the arm chooses among fresh targets itself), waits for the final result and asks the simulator whether
the fruit ended in the basket. H = N_picked / N_total per occlusion level (paper eq. 11).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Iterable
from dataclasses import asdict, dataclass

import zenoh

from harvest.v1 import arm_pb2, sim_pb2, targets_pb2
from harvest_core.errors import HarvestError
from harvest_core.keys import SIM_GROUND_TRUTH, SIM_RESET, sim_key, stream
from harvest_core.occlusion import OcclusionLevel
from harvest_core.pubsub import TypedPublisher, TypedSubscriber, decode, encoding_for

log = logging.getLogger(__name__)

LEVELS = {lv.label: int(lv) for lv in OcclusionLevel}  # name -> harvest.v1 OcclusionLevel
FINAL = {arm_pb2.RESULT_SUCCEEDED, arm_pb2.RESULT_FAILED, arm_pb2.RESULT_REFUSED}


class ExperimentError(HarvestError):
    """The stack did not answer as the experiment needs (simulator query failed, ...)."""


@dataclass
class TrialResult:
    trial: int
    seed: int
    level: str
    occlusion_ratio: float  # measured by the simulator in the home view
    picked: bool
    outcome: str  # picked | arm_failed | no_target | timeout
    failure: str  # the arm's FailureReason name, or ""
    detail: str
    target_error_m: float  # |target - true front-surface point| of the target the arm took, nan if unknown
    cycle_s: float  # robot-clock seconds from command to final result
    wall_s: float


class HarvestExperiment:
    """Drives trials through the public streams and queryables; knows nothing of the services' insides."""

    def __init__(self, session: zenoh.Session, robot: str, query_timeout_s: float = 30.0) -> None:
        self.session = session
        self.robot = robot
        self.query_timeout_s = query_timeout_s
        cmd = stream("arm_command")
        self._command = TypedPublisher(session, cmd.key(robot), cmd.message, cmd.delivery)
        res = stream("arm_result")
        self._results = TypedSubscriber(session, res.key(robot), res.message, res.delivery, capacity=1024)
        self._targets_lock = threading.Lock()
        self._latest_targets: targets_pb2.PickingTargets | None = None
        tg = stream("targets")
        self._targets = TypedSubscriber(session, tg.key(robot), tg.message, tg.delivery, on_message=self._on_targets)

    def _on_targets(self, item) -> None:
        with self._targets_lock:
            self._latest_targets = item.message

    def close(self) -> None:
        for s in (self._command, self._results, self._targets):
            s.close()

    # ---- simulator queries ---------------------------------------------------------------------------
    def _query(self, which: str, request, reply_type):
        replies = self.session.get(
            sim_key(self.robot, which),
            payload=request.SerializeToString(),
            encoding=encoding_for(type(request)),
            timeout=self.query_timeout_s,
        )
        for reply in replies:
            if reply.ok is not None:
                return decode(reply.ok.payload.to_bytes(), reply_type)
            raise ExperimentError(f"{which}: {reply.err.payload.to_string()}")
        raise ExperimentError(f"no reply from {sim_key(self.robot, which)} within {self.query_timeout_s} s")

    def reset(self, seed: int, level: str) -> sim_pb2.GroundTruth:
        req = sim_pb2.SimResetRequest(seed=seed)
        req.fruit_occlusion.append(LEVELS[level])
        reply = self._query(SIM_RESET, req, sim_pb2.SimResetReply)
        if not reply.ok:
            raise ExperimentError(f"sim reset refused: {reply.detail}")
        return reply.ground_truth

    def ground_truth(self) -> sim_pb2.GroundTruth:
        return self._query(SIM_GROUND_TRUTH, sim_pb2.GroundTruthRequest(), sim_pb2.GroundTruth)

    # ---- one trial -----------------------------------------------------------------------------------
    def _wait_targets(self, after_stamp_ns: int, timeout_s: float) -> targets_pb2.PickingTargets | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._targets_lock:
                t = self._latest_targets
            if t is not None and t.header.stamp_ns > after_stamp_ns and len(t.targets) > 0:
                return t
            time.sleep(0.05)
        return None

    def _wait_result(self, command_id: int, timeout_s: float) -> arm_pb2.ArmResult | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            item = self._results.recv(timeout=0.2)
            if item is None or item.message.command_id != command_id:
                continue
            r = item.message
            if r.kind == arm_pb2.RESULT_STEP_DONE:
                log.info("  step %-12s done", r.step)
            if r.kind in FINAL:
                return r
        return None

    def run_trial(
        self, trial: int, seed: int, level: str, target_timeout_s: float, pick_timeout_s: float
    ) -> TrialResult:
        t0 = time.monotonic()
        gt = self.reset(seed, level)
        if not gt.fruits:
            raise ExperimentError("the simulator reset to a scene without fruit")
        fruit = gt.fruits[0]
        targets = self._wait_targets(gt.header.stamp_ns, target_timeout_s)
        if targets is None:
            return TrialResult(
                trial,
                seed,
                level,
                fruit.occlusion_ratio,
                False,
                "no_target",
                "",
                "no fresh target",
                math.nan,
                0.0,
                time.monotonic() - t0,
            )
        command_id = trial + 1
        cmd = arm_pb2.ArmCommand(command_id=command_id, type=arm_pb2.ARM_COMMAND_HARVEST)
        cmd.header.robot_id = self.robot
        cmd.header.seq = trial
        self._command.put(cmd)
        result = self._wait_result(command_id, pick_timeout_s)
        after = self.ground_truth()
        done = {f.fruit_id: f for f in after.fruits}
        picked = fruit.fruit_id in done and done[fruit.fruit_id].in_basket
        if result is None:
            outcome, failure, detail, cycle = "timeout", "", f"no final arm result in {pick_timeout_s} s", 0.0
            err = math.nan
        else:
            outcome = "picked" if picked else "arm_failed"
            failure = arm_pb2.FailureReason.Name(result.failure) if result.failure else ""
            detail = result.detail
            cycle = sum(t.duration_s for t in result.timings)
            # targets are front-surface picking points (docs/conventions.md): compare with the true one, the
            # centre moved one radius back along the approach axis (base -x)
            p, c = result.target_base_m, fruit.pose_base.position
            r = (fruit.radii_m.x + fruit.radii_m.y + fruit.radii_m.z) / 3.0
            err = math.dist((p.x, p.y, p.z), (c.x - r, c.y, c.z)) if result.HasField("target_base_m") else math.nan
        return TrialResult(
            trial,
            seed,
            level,
            fruit.occlusion_ratio,
            picked,
            outcome,
            failure,
            detail,
            err,
            cycle,
            time.monotonic() - t0,
        )

    def run(
        self,
        levels: Iterable[str],
        trials_per_level: int,
        seed: int,
        target_timeout_s: float = 60.0,
        pick_timeout_s: float = 180.0,
    ) -> list[TrialResult]:
        results = []
        k = 0
        for level in levels:
            for i in range(trials_per_level):
                r = self.run_trial(k, seed + 1000 * i + k, level, target_timeout_s, pick_timeout_s)
                log.info(
                    "trial %d (%s, occlusion %.0f%%): %s %s %s",
                    k,
                    level,
                    100 * r.occlusion_ratio,
                    r.outcome,
                    r.failure,
                    r.detail,
                )
                results.append(r)
                k += 1
        return results


def summarise(results: list[TrialResult]) -> list[dict]:
    """Table III rows: per occlusion level, N_total, N_picked, H."""
    rows = []
    for level in LEVELS:
        rs = [r for r in results if r.level == level]
        if not rs:
            continue
        picked = sum(r.picked for r in rs)
        errs = sorted(r.target_error_m for r in rs if not math.isnan(r.target_error_m))
        rows.append(
            {
                "level": level,
                "n_total": len(rs),
                "n_picked": picked,
                "H": picked / len(rs),
                "median_target_error_mm": 1000 * errs[len(errs) // 2] if errs else math.nan,
                "mean_cycle_s": sum(r.cycle_s for r in rs) / len(rs),
            }
        )
    if results:
        picked = sum(r.picked for r in results)
        rows.append(
            {
                "level": "all",
                "n_total": len(results),
                "n_picked": picked,
                "H": picked / len(results),
                "median_target_error_mm": math.nan,
                "mean_cycle_s": sum(r.cycle_s for r in results) / len(results),
            }
        )
    return rows


def to_markdown(rows: list[dict], results: list[TrialResult]) -> str:
    lines = [
        "| occlusion | N_total | N_picked | H | median target error (mm) | mean cycle (s) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['level']} | {r['n_total']} | {r['n_picked']} | {r['H']:.2f} | "
            f"{r['median_target_error_mm']:.1f} | {r['mean_cycle_s']:.1f} |"
        )
    lines += ["", "| trial | level | seed | occlusion | outcome | failure | detail |", "|---|---|---|---|---|---|---|"]
    for t in results:
        lines.append(
            f"| {t.trial} | {t.level} | {t.seed} | {100 * t.occlusion_ratio:.0f}% | {t.outcome} | "
            f"{t.failure} | {t.detail} |"
        )
    return "\n".join(lines) + "\n"


def as_dicts(results: list[TrialResult]) -> list[dict]:
    return [asdict(r) for r in results]
