"""Beyond the paper: harvest a whole tree (``harvest run-tree``).

On a tree with many fruits, pick every reachable fruit in view one after the other: after each pick the arm is
home again and the next target comes from a frame captured after the pick (re-perceived, so a fruit that moved
or a leaf that swung is seen as it is now). The next fruit is chosen among the fresh targets by occlusion
(least occluded first, the localiser's ``occlusion_estimate``) and the localiser's quality; a target the arm
refused or missed is not tried again (a fruit within ``retry_radius_m`` of a failed aim point is skipped), so
the run always ends: it stops when no fresh, untried target remains (or after ``max_picks``).

With ``--driver harvester`` (the default) bringup no longer picks: it resets the scene, starts the harvester
(``harvest run harvester``, mode tree: the same policy, least occluded first, a failed fruit never retried; docs/
harvester.md), waits for it to report done and scores the tree against the simulator's ground truth
(:class:`HarvesterTree`). ``--driver direct`` is bringup's own loop (:class:`TreeHarvest`), kept to compare.

Reported per tree: fruits, fruits in view at the start (some of the fruit visible; all fruits hang inside the
reachable box, so "in view" is the reachable set), fruits in the basket, sim and wall seconds, and fruits per minute.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from harvest.v1 import arm_pb2, harvester_pb2, targets_pb2

from .driver import END_STATES, HarvesterClient, HarvesterUnavailable, start_run
from .experiment import HarvestExperiment, _aim_of, _vec

log = logging.getLogger(__name__)


@dataclass
class TreeResult:
    seed: int
    perception: str
    n_fruits: int
    n_in_view: int  # at the start, in the home view: the reachable fruits
    n_picked: int  # in the basket at the end
    attempts: int
    failures: list[str] = field(default_factory=list)  # FailureReason names (or outcome) of failed attempts
    start_ratios: list[float] = field(default_factory=list)  # per fruit at the start, -1 out of view
    n_knocked_off: int = 0  # off their fixture at the end but not in the basket (dropped or pushed off)
    sim_s: float = 0.0
    wall_s: float = 0.0
    # with the harvester: ground-truth fruits its map found (a map fruit within FOUND_RADIUS_M + the fruit's
    # radius of the fruit's starting centre), and the map's size (found fruits plus false ones); -1 not known
    n_found: int = -1
    n_map: int = -1
    picked_ids: list[int] = field(default_factory=list)  # the simulator's fruit ids in the basket (pairing runs)

    @property
    def share_picked(self) -> float | None:
        return self.n_picked / self.n_in_view if self.n_in_view else None

    @property
    def share_found(self) -> float | None:
        return self.n_found / self.n_fruits if self.n_found >= 0 and self.n_fruits else None

    @property
    def share_picked_all(self) -> float | None:
        """Picked over every ground-truth fruit of the tree (in view at the start or not)."""
        return self.n_picked / self.n_fruits if self.n_fruits else None

    @property
    def per_min_sim(self) -> float | None:
        return 60.0 * self.n_picked / self.sim_s if self.sim_s > 0 else None

    @property
    def per_min_wall(self) -> float | None:
        return 60.0 * self.n_picked / self.wall_s if self.wall_s > 0 else None

    def to_dict(self) -> dict:
        d = asdict(self)
        d.update(
            share_picked=self.share_picked,
            share_found=self.share_found,
            share_picked_all=self.share_picked_all,
            per_min_sim=self.per_min_sim,
            per_min_wall=self.per_min_wall,
        )
        return d


FOUND_RADIUS_M = 0.03  # a map fruit this far beyond a true fruit's surface from its centre found it


def found_fruits(gt, fruits) -> int:
    """How many of the ground truth's fruits (their starting centres) one of the map's ``fruits`` (FruitEntry)
    lies on: within the fruit's mean radius + FOUND_RADIUS_M."""
    found = 0
    pts = [_vec(f.position_base_m) for f in fruits]
    for f in gt.fruits:
        c = _vec(f.pose_base.position)
        r = (f.radii_m.x + f.radii_m.y + f.radii_m.z) / 3.0
        if any(np.linalg.norm(p - c) <= r + FOUND_RADIUS_M for p in pts):
            found += 1
    return found


def choose(targets: targets_pb2.PickingTargets, failed: list[np.ndarray], retry_radius_m: float):
    """The next target: untried, least occluded first (unknown occlusion last), then highest quality."""
    fresh = [t for t in targets.targets if all(np.linalg.norm(_aim_of(t) - f) > retry_radius_m for f in failed)]
    if not fresh:
        return None

    def key(t):
        occ = t.occlusion_estimate if t.occlusion_estimate >= 0 else 1.0
        return (round(occ, 1), -t.quality)

    return min(fresh, key=key)


def new_tree(exp, seed: int, n_fruits: int):
    """Reset the scene to tree ``seed`` with ``n_fruits``: its ground truth and an empty result. In view = some of
    it visible (a fruit entirely behind leaves or another fruit is not a target yet)."""
    gt = exp.reset(seed, None, n_fruits)
    in_view = sum(1 for f in gt.fruits if 0 <= f.occlusion_ratio < 0.99)
    res = TreeResult(seed, exp.perception, len(gt.fruits), in_view, 0, 0)
    res.start_ratios = [round(f.occlusion_ratio, 3) for f in gt.fruits]
    return gt, res


class TreeHarvest:
    def __init__(self, exp: HarvestExperiment, retry_radius_m: float = 0.03, max_picks: int = 30) -> None:
        self.exp = exp
        self.retry_radius_m = retry_radius_m
        self.max_picks = max_picks

    def _fresh_targets(self, after_ns: int, timeout_s: float) -> targets_pb2.PickingTargets | None:
        """The first targets message from a frame after ``after_ns`` (it may hold no target)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            t = self.exp.latest_targets(after_ns)
            if t is not None and (t.targets or time.monotonic() > deadline - 0.5 * timeout_s):
                return t
            time.sleep(0.05)
        return self.exp.latest_targets(after_ns)

    def run(self, seed: int, n_fruits: int, target_timeout_s: float = 20.0, pick_timeout_s: float = 240.0):
        t0 = time.monotonic()
        gt, res = new_tree(self.exp, seed, n_fruits)
        start_ns = gt.header.stamp_ns
        failed: list[np.ndarray] = []
        after_ns = start_ns
        end_ns = start_ns
        while res.attempts < self.max_picks:
            targets = self._fresh_targets(after_ns, target_timeout_s)
            target = choose(targets, failed, self.retry_radius_m) if targets is not None else None
            if target is None:
                log.info("tree %d: no fresh untried target: done", seed)
                break
            res.attempts += 1
            cid = self.exp.harvest(target, targets, res.attempts)
            result = self.exp.wait_result(cid, pick_timeout_s)
            if result is None:
                res.failures.append("timeout")
                failed.append(_aim_of(target))
                break
            end_ns = max(end_ns, result.header.stamp_ns)
            after_ns = result.header.stamp_ns
            if result.kind != arm_pb2.RESULT_SUCCEEDED:
                res.failures.append(arm_pb2.FailureReason.Name(result.failure))
                failed.append(_aim_of(target))
                log.info("tree %d attempt %d: %s %s", seed, res.attempts, res.failures[-1], result.detail)
            else:
                log.info("tree %d attempt %d: picked (%s)", seed, res.attempts, result.detail)
        after = self.exp.ground_truth()
        res.n_picked = sum(1 for f in after.fruits if f.in_basket)
        res.picked_ids = [int(f.fruit_id) for f in after.fruits if f.in_basket]
        res.n_knocked_off = sum(1 for f in after.fruits if not f.attached and not f.in_basket)
        res.sim_s = (end_ns - start_ns) / 1e9
        res.wall_s = time.monotonic() - t0
        return res


H = harvester_pb2


class HarvesterTree:
    """``run-tree`` through the harvester: reset the scene, start a tree run, wait for done, score the tree."""

    def __init__(
        self,
        exp: HarvestExperiment,
        client,
        views: int = 1,
        max_picks: int = 30,
        start_timeout_s: float = 30.0,
        scan: tuple[str, ...] = (),
        mode: int = H.HARVEST_MODE_TREE,
    ) -> None:
        self.exp, self.client = exp, client
        self.views, self.max_picks, self.start_timeout_s = views, max_picks, start_timeout_s
        self.scan, self.mode = tuple(scan), mode

    def _start(self) -> H.HarvesterControlReply:
        from .experiment import ExperimentError

        try:
            return start_run(self.client, self.mode, self.views, self.max_picks, self.scan, self.start_timeout_s)
        except HarvesterUnavailable as exc:
            raise ExperimentError(f"{exc} (a tree run)") from exc

    def _wait_end(self, run_id: int, timeout_s: float) -> H.HarvesterProgress | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            p = self.client.newest()
            if p is not None and p.run_id == run_id and p.state in END_STATES:
                return p
            time.sleep(0.1)
        return None

    def run(self, seed: int, n_fruits: int, run_timeout_s: float = 1200.0) -> TreeResult:
        t0 = time.monotonic()
        gt, res = new_tree(self.exp, seed, n_fruits)
        start_ns = gt.header.stamp_ns
        reply = self._start()
        end = self._wait_end(reply.run_id, run_timeout_s)
        if end is None:
            self.client.control(H.HarvesterControlRequest(action=H.HARVESTER_ACTION_STOP))
            res.failures.append("timeout")
            end = self.client.newest()
        elif end.state != H.HARVESTER_STATE_DONE:
            state = H.HarvesterState.Name(end.state).removeprefix("HARVESTER_STATE_").lower()
            log.warning("tree %d: the harvester ended in %s: %s", seed, state, end.reason)
            res.failures.append(f"harvester_{state}")
        picks = [p for p in end.picks] if end is not None and end.run_id == reply.run_id else []
        res.attempts = len(picks)
        res.failures = [arm_pb2.FailureReason.Name(p.failure) for p in picks if not p.succeeded] + res.failures
        if end is not None and end.run_id == reply.run_id:
            res.n_map = len(end.fruits)
            res.n_found = found_fruits(gt, end.fruits)
        after = self.exp.ground_truth()
        res.n_picked = sum(1 for f in after.fruits if f.in_basket)
        res.picked_ids = [int(f.fruit_id) for f in after.fruits if f.in_basket]
        res.n_knocked_off = sum(1 for f in after.fruits if not f.attached and not f.in_basket)
        # sim time from the reset to the end of the last pick, as the direct loop counts it
        res.sim_s = max(self.client.pick_end_ns() - start_ns, 0) / 1e9
        res.wall_s = time.monotonic() - t0
        log.info(
            "tree %d: %s (%d picked of %d)", seed, end.reason if end else "no progress", res.n_picked, res.n_in_view
        )
        return res


def tree_totals(results: list[TreeResult]) -> dict:
    """The run's totals: fruits, found, picked (shares of the ground truth) and fruits per minute."""
    n = sum(r.n_fruits for r in results)
    picked = sum(r.n_picked for r in results)
    sim = sum(r.sim_s for r in results)
    wall = sum(r.wall_s for r in results)
    known = [r for r in results if r.n_found >= 0]
    found = sum(r.n_found for r in known)
    return {
        "n_trees": len(results),
        "n_fruits": n,
        "n_in_view": sum(r.n_in_view for r in results),
        "n_found": found if known else None,
        "n_picked": picked,
        "attempts": sum(r.attempts for r in results),
        "share_found": found / sum(r.n_fruits for r in known) if known and n else None,
        "share_picked": picked / n if n else None,
        "sim_s": sim,
        "wall_s": wall,
        "per_min_sim": 60 * picked / sim if sim else None,
        "per_min_wall": 60 * picked / wall if wall else None,
    }


def summary_markdown(results: list[TreeResult]) -> str:
    def f(v, spec=".1f"):
        return "-" if v is None else format(v, spec)

    def n(v: int) -> str:
        return "-" if v < 0 else str(v)

    lines = [
        "| tree (seed) | perception | fruits | in home view | found | map | picked | share picked (in view) | "
        "share picked (all) | attempts | failures | sim s | wall s | picked/min (sim) | picked/min (wall) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r.seed} | {r.perception} | {r.n_fruits} | {r.n_in_view} | {n(r.n_found)} | {n(r.n_map)} | "
            f"{r.n_picked} | {f(r.share_picked, '.2f')} | {f(r.share_picked_all, '.2f')} | {r.attempts} | "
            f"{', '.join(x.removeprefix('FAILURE_').lower() for x in r.failures) or '-'} | "
            f"{r.sim_s:.1f} | {r.wall_s:.1f} | {f(r.per_min_sim)} | {f(r.per_min_wall)} |"
        )
    if results:
        t = tree_totals(results)
        view = t["n_in_view"]
        lines.append(
            f"| all | {results[0].perception} | {t['n_fruits']} | {view} | "
            f"{'-' if t['n_found'] is None else t['n_found']} | {n(sum(r.n_map for r in results if r.n_map >= 0))} | "
            f"{t['n_picked']} | {f(t['n_picked'] / view if view else None, '.2f')} | {f(t['share_picked'], '.2f')} | "
            f"{t['attempts']} | | {t['sim_s']:.1f} | {t['wall_s']:.1f} | {f(t['per_min_sim'])} | {f(t['per_min_wall'])} |"
        )
    return "\n".join(lines) + "\n"


__all__ = [
    "HarvesterClient",
    "HarvesterTree",
    "TreeHarvest",
    "TreeResult",
    "choose",
    "found_fruits",
    "summary_markdown",
    "tree_totals",
]
