"""Costs that must not grow with the load, each as a ratio to a baseline measured in the same run.

    python benchmarks/bench_bounds.py [--runs 5] [--json]

The unit tests check what these paths do (the window keeps its arrivals, a bomb is refused before any mask
decodes); how fast they do it is a performance goal, measured here on a machine as quiet as can be found:

- counters: ``StreamCounters.on_received`` with a full 5 s window at 1 kHz (every arrival expires the oldest)
  against a window that holds one arrival. A rebuilt list would copy ~5000 entries each time (ratio ~100);
  the goal is a ratio <= 3 (O(1) per message).
- localiser refusal: ``LocaliserPipeline.submit`` of an InstanceMasks of 200 000 masks over ``max_instances``
  against one of 301 masks (also over the bound). The goal is a ratio <= 5: the refusal does not look at the
  masks (before the fix, 200 000 masks blocked the loop for about 8 minutes).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # tests.localiser: the synthetic scene and messages the unit tests use

COUNTER_GOAL = 3.0
REFUSAL_GOAL = 5.0


def _per_arrival_us(window_s: float, n: int) -> float:
    from harvest_core import stats
    from harvest_core.stats import StreamCounters

    t = [0.0]
    real = stats.time.monotonic
    stats.time.monotonic = lambda: t[0]  # a virtual 1 kHz clock: the window fills without waiting
    try:
        c = StreamCounters("k", rate_window_s=window_s)
        for _ in range(int(window_s * 1000)):
            c.on_received()
            t[0] += 1e-3
        start = time.perf_counter()
        for _ in range(n):
            c.on_received()
            t[0] += 1e-3
        return (time.perf_counter() - start) / n * 1e6
    finally:
        stats.time.monotonic = real


def counters(runs: int) -> dict[str, float]:
    full = statistics.median(_per_arrival_us(5.0, 20_000) for _ in range(runs))
    small = statistics.median(_per_arrival_us(1e-3, 20_000) for _ in range(runs))
    return {"full_window_us": full, "one_arrival_window_us": small, "ratio": full / small, "goal": COUNTER_GOAL}


def refusal(runs: int) -> dict[str, float]:
    from harvest_localiser.config import LocaliserConfig
    from harvest_localiser.kinematics import HandKinematics
    from harvest_localiser.pipeline import LocaliserPipeline
    from tests.localiser.synthetic import sphere_scene
    from tests.localiser.test_bounds import bomb
    from tests.localiser.test_pipeline import feed_joints, frame_msg

    kin = HandKinematics()
    big, small = bomb(200_000), bomb(301)

    def once(msg) -> float:
        p = LocaliserPipeline(LocaliserConfig(max_instances=300), kin)
        p.add_frame(frame_msg(sphere_scene().depth_mm))
        feed_joints(p)
        t0 = time.perf_counter()
        [out] = p.submit(msg, now=0.0)
        took = time.perf_counter() - t0
        assert out.message is None and out.dropped is not None  # refused whole, both
        return took * 1e3

    once(small)  # warm-up
    big_ms = statistics.median(once(big) for _ in range(runs))
    small_ms = statistics.median(once(small) for _ in range(runs))
    return {"refuse_200000_ms": big_ms, "refuse_301_ms": small_ms, "ratio": big_ms / small_ms, "goal": REFUSAL_GOAL}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--json", action="store_true", help="print JSON instead of lines")
    args = ap.parse_args()
    out = {"counters": counters(args.runs), "localiser_refusal": refusal(args.runs)}
    ok = all(r["ratio"] <= r["goal"] for r in out.values())
    if args.json:
        print(json.dumps({"results": out, "within_goals": ok}, indent=2))
    else:
        for name, r in out.items():
            figures = ", ".join(f"{k} {v:.3g}" for k, v in r.items())
            print(f"{name}: {figures} ({'ok' if r['ratio'] <= r['goal'] else 'OVER THE GOAL'})")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
