"""Arm planning time per pick and pick cycle time (sim seconds), on the in-process MuJoCo simulator.

    python benchmarks/bench_arm.py [--seeds 10] [--json out.json]

For each seed: a fresh harvest scene with fruit 0 fully visible, its picking point from simulator ground
truth (no perception), the full primitive. Reported per pick: planning time (wall ms: the up-front pick plan
plus each step's plan) and the cycle time (robot-clock s, home to home). Ratios to baselines measured in the
same run: planning time / one ruckig joint move (home -> pre-grasp) planned on the same machine, and wall time /
sim time (below 1 means faster than real time).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import statistics
import time

LOG = logging.getLogger("bench_arm")


def run(seeds: int) -> dict:
    from tqdm import tqdm

    from harvest_arm.backends.inprocess import InProcessSimBackend
    from harvest_arm.config import ArmConfig
    from harvest_arm.kinematics import PandaKinematics
    from harvest_arm.limits import FRANKA
    from harvest_arm.planning import plan_joint_move
    from harvest_arm.primitive import HarvestPrimitive
    from harvest_sim.scene import HarvestScene

    cfg = ArmConfig()
    kin = PandaKinematics(FRANKA, position_margin_rad=cfg.position_margin_rad)
    rows, baseline_ms = [], []
    for seed in tqdm(range(seeds), desc="picks"):
        scene = HarvestScene.from_seed(100 + seed, occlusion_levels=["zero"])
        backend = InProcessSimBackend(scene, cfg.control_period_s)
        backend.connect()
        prim = HarvestPrimitive(cfg, backend, kinematics=kin)
        fruit = scene.ground_truth(include_masks=False).fruits[0]
        target = fruit.position_base - fruit.radii_m[0] * prim.approach_axis
        t_sim0, t_wall0 = scene.time_s, time.perf_counter()
        try:
            report = prim.pick(target)
            ok_motion = True
        except Exception as exc:  # noqa: BLE001 - a failed pick is a data point
            LOG.warning("seed %d failed: %s", seed, exc)
            report, ok_motion = None, False
        wall_s, sim_s = time.perf_counter() - t_wall0, scene.time_s - t_sim0
        scene.step(250)
        gt = scene.ground_truth(include_masks=False).fruits[0]
        if report is not None and report.plan is not None:
            t = time.perf_counter()
            plan_joint_move(prim.home_q, report.plan.q_pre_grasp, prim.limits, cfg.control_period_s)
            baseline_ms.append((time.perf_counter() - t) * 1e3)
        rows.append(
            {
                "seed": seed,
                "success": bool(ok_motion and not gt.attached and gt.in_basket),
                "planning_ms": report.planning_ms if report else float("nan"),
                "up_front_plan_ms": report.plan.planning_ms if report and report.plan else float("nan"),
                "cycle_s": report.cycle_time_s if report else float("nan"),
                "sim_s": sim_s,
                "wall_s": wall_s,
                "steps": {s.step: round(s.duration_s, 3) for s in report.steps} if report else {},
            }
        )
        scene.close()
    ok = [r for r in rows if r["success"]]
    base = statistics.median(baseline_ms) if baseline_ms else float("nan")
    plan = statistics.median(r["planning_ms"] for r in ok) if ok else float("nan")
    return {
        "picks": len(rows),
        "successes": len(ok),
        "planning_ms_median": plan,
        "planning_ms_max": max((r["planning_ms"] for r in ok), default=float("nan")),
        "baseline_joint_move_ms_median": base,
        "planning_ratio_to_joint_move": plan / base if base else float("nan"),
        "cycle_s_median": statistics.median(r["cycle_s"] for r in ok) if ok else float("nan"),
        "cycle_s_min": min((r["cycle_s"] for r in ok), default=float("nan")),
        "cycle_s_max": max((r["cycle_s"] for r in ok), default=float("nan")),
        "wall_per_sim_s": sum(r["wall_s"] for r in rows) / sum(r["sim_s"] for r in rows),
        "step_s_median": {k: statistics.median(r["steps"][k] for r in ok) for k in (ok[0]["steps"] if ok else {})},
        "rows": rows,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=10, help="number of scenes (one pick each)")
    parser.add_argument("--json", help="also write the full results here")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    os.environ.setdefault("MUJOCO_GL", "egl")
    res = run(args.seeds)
    from harvest_core.cpu import bench_header

    print(bench_header())  # the CPU (model, AMX / AVX-512 BF16 / VNNI) beside every ratio below
    print(f"picks: {res['successes']}/{res['picks']} succeeded")
    print(
        f"planning per pick: median {res['planning_ms_median']:.1f} ms (max {res['planning_ms_max']:.1f}), "
        f"{res['planning_ratio_to_joint_move']:.1f}x one ruckig joint move "
        f"({res['baseline_joint_move_ms_median']:.2f} ms)"
    )
    print(
        f"pick cycle: median {res['cycle_s_median']:.2f} sim s (min {res['cycle_s_min']:.2f}, "
        f"max {res['cycle_s_max']:.2f}); wall/sim {res['wall_per_sim_s']:.3f}"
    )
    print("median step durations (sim s): " + ", ".join(f"{k} {v:.2f}" for k, v in res["step_s_median"].items()))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=2, default=float)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
