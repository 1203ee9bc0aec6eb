"""Closed-loop benchmark: trials per minute of the harvesting experiment on this machine, with the wall time per
trial split by step (reset, first target, motion, settle), for model perception against a same-run baseline:
the same trials with oracle perception (the simulator's masks, no network), so the ratio says what the model
costs in throughput, comparable across machines.

Each run is `harvest demo` (every service its own process, the packaged manifest), on the same seeds.

    MUJOCO_GL=egl python benchmarks/bench_experiment.py [--trials 4] [--levels zero,high] [--model PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
ROOT = Path(__file__).resolve().parents[1]
PHASES = ("reset_s", "first_target_s", "motion_s", "settle_s", "wall_s")


def run_demo(perception: str, trials: int, levels: str, seed: int, model: str, out: Path) -> dict:
    harvest = Path(sys.executable).with_name("harvest")
    cmd = [str(harvest), "demo", "--perception", perception, "--levels", levels, "--trials-per-level", str(trials)]
    cmd += ["--seed", str(seed), "--run-dir", str(out / perception), "-o", str(out)]
    if model and perception == "model":
        cmd += ["--model", model]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=3600)
    doc = json.loads((out / perception / "results.json").read_text())
    return doc["timing"]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--trials", type=int, default=4, help="trials per level and perception mode")
    p.add_argument("--levels", default="zero,high")
    p.add_argument("--seed", type=int, default=100)
    p.add_argument("--model", default="", help="ONNX model (default: the packaged GDA-YOLO11n)")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        oracle = run_demo("oracle", args.trials, args.levels, args.seed, args.model, Path(tmp))
        model = run_demo("model", args.trials, args.levels, args.seed, args.model, Path(tmp))
    n = args.trials * len(args.levels.split(","))
    from harvest_core.cpu import bench_header

    print(bench_header())  # the CPU (model, AMX / AVX-512 BF16 / VNNI) beside every ratio below
    print(f"closed loop, {n} trials per mode ({args.levels}), load {os.getloadavg()[0]:.1f}, wall s per trial:")
    print(f"{'perception':<10}" + "".join(f"{ph[:-2]:>14}" for ph in PHASES) + f"{'trials/min':>12}")
    for name, t in (("oracle", oracle), ("model", model)):
        cells = "".join(f"{(t.get(ph) or 0.0):>14.2f}" for ph in PHASES)
        print(f"{name:<10}{cells}{(t.get('trials_per_minute') or 0.0):>12.2f}")
    ratio = (model.get("trials_per_minute") or 0.0) / (oracle.get("trials_per_minute") or float("inf"))
    print(f"model / oracle trials per minute: {ratio:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
