"""The franka backend's 1 kHz loop against franky-sim, through the real pinned pylibfranka (libfranka's protocol).

    python benchmarks/bench_franka_loop.py [--picks 2] [--json out.json]

Starts ``python -m franky_sim.run_server -s mujoco`` on a loopback address (its own process, stopped by PID),
connects :class:`~harvest_arm.backends.franka.FrankaBackend` (RealtimeConfig.kIgnore: no PREEMPT_RT here), homes
and runs whole picks of a fixed target with the harvest primitive in this process, as the arm service does.
Reports the loop: period (wall clock between cycles) p50 / p99 / max, late cycles (the robot's clock advanced by
more than one period: cycles missed), the lowest ``control_command_success_rate``, communication-constraint
reflexes (franky-sim raises none: it models no reflex), the trajectory time added to follow the wall clock (how
much slower than real time franky-sim ran), and the load average of the machine. Needs franky-sim
(requirements/dev.txt).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

LOG = logging.getLogger("bench_franka_loop")
TARGET = np.array([0.60, 0.05, 0.55])


def start_franky_sim(log: Path) -> tuple[subprocess.Popen, str]:
    host = f"127.{random.randint(64, 250)}.{random.randint(1, 250)}.{random.randint(1, 250)}"
    with open(log, "w") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "franky_sim.run_server", "-s", "mujoco", "--hostname", host],
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    deadline = time.monotonic() + 90
    while "Connect to the server" not in log.read_text():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"franky-sim did not start: {log.read_text()[-2000:]}")
        time.sleep(0.1)
    return proc, host


def stop_pid(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()


def run(picks: int) -> dict:
    from harvest_arm.backends.franka import FrankaBackend
    from harvest_arm.config import ArmConfig
    from harvest_arm.primitive import HarvestPrimitive

    with tempfile.TemporaryDirectory() as tmp:
        proc, host = start_franky_sim(Path(tmp) / "franky-sim.log")
        # the deadman (and the loop's stall bound) of the tests on this 2-core CI box; 250 ms on the robot PC
        backend = FrankaBackend(host, realtime=False, stall_s=1.0)
        try:
            backend.connect()
            cfg = ArmConfig(
                backend="franka",
                franka_ip=host,
                franka_realtime=False,
                min_grasp_width_m=0.0,
                deadman_ms=1000.0,
                max_tracking_error_rad=0.5,  # franky-sim's servo lags 0.1 s x velocity (tests/arm/franky/conftest.py)
            )
            prim = HarvestPrimitive(cfg, backend)
            prim.move_joints(prim.home_q)
            walls = []
            for _ in range(picks):
                t0 = time.monotonic()
                prim.pick(TARGET)
                walls.append(time.monotonic() - t0)
            stats = backend.loop_stats()
        finally:
            backend.disconnect()
            stop_pid(proc)
    return {"picks": picks, "pick_wall_s": walls, "loop": stats, "load_average": os.getloadavg()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--picks", type=int, default=2)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    out = run(args.picks)
    for k, v in out["loop"].items():
        print(f"{k:>22}: {v:.3f}")
    from harvest_core.cpu import bench_header

    print(bench_header())  # the CPU (model, AMX / AVX-512 BF16 / VNNI) beside every ratio below
    print(f"{'pick wall s':>22}: {', '.join(f'{w:.1f}' for w in out['pick_wall_s'])}")
    print(f"{'load average':>22}: {', '.join(f'{x:.1f}' for x in out['load_average'])}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
