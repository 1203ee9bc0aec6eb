"""The harvester's overhead, measured on one stack in one run: control-request latency, and the arm's idle time
between two picks with the harvester driving against today's run-tree driver (bringup ``TreeHarvest``), on the
same stack and the same seeds, as a ratio (goal <= 1.0x).

A router in this process and, as OS processes, the simulator (``--fruits`` per tree, ground-truth masks),
oracle perception, the localiser, the arm and the harvester. Control latency: ``--queries`` status requests and
as many refused starts (an unknown mode) through the router, p50 / p95 of the round trip. Arm idle time: from
the final result of one HARVEST to the next HARVEST command, both seen on the contract (``arm/result``,
``arm/command``) by an observer session; whatever a driver does between two picks (waiting for a fresh frame,
choosing, moving to a scan pose) is in it. Per seed, both drivers harvest the same scene (reset through the
simulator's queryable, as an evaluation harness does), in alternating order so that drift in the machine's load
falls on both.

    MUJOCO_GL=egl python benchmarks/bench_harvester.py [--seeds 3,5] [--fruits 4] [--queries 200]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
ROOT = Path(__file__).resolve().parents[1]
ROBOT = "bench"
FINAL_KINDS = (5, 6, 3)  # RESULT_SUCCEEDED, RESULT_FAILED, RESULT_REFUSED


def cpu_line() -> str:
    model, flags = "unknown CPU", set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name") and model == "unknown CPU":
                model = line.split(":", 1)[1].strip()
            elif line.startswith("flags") and not flags:
                flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    shown = [f for f in ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512_vnni", "amx_tile") if f in flags]
    return f"{model}, {os.cpu_count()} cores, flags {' '.join(shown) or '-'}, load {os.getloadavg()[0]:.1f}"


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(predicate, timeout: float, what: str, poll: float = 0.05):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = predicate()
        if v:
            return v
        time.sleep(poll)
    raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, max(0, round(q * (len(s) - 1))))]


class Observer:
    """Every arm command and result on the contract, with the monotonic time it was seen; the harvester's
    progress."""

    def __init__(self, session) -> None:
        from harvest_core.keys import stream
        from harvest_core.pubsub import TypedSubscriber

        self.lock = threading.Lock()
        self.commands: list = []
        self.results: list = []
        self.progress: list = []
        cmd, res, pr = stream("arm_command"), stream("arm_result"), stream("harvester_progress")
        self._subs = [
            TypedSubscriber(session, cmd.key(ROBOT), cmd.message, cmd.delivery, on_message=self._on(self.commands)),
            TypedSubscriber(session, res.key(ROBOT), res.message, res.delivery, on_message=self._on(self.results)),
            TypedSubscriber(session, pr.key(ROBOT), pr.message, pr.delivery, on_message=self._on(self.progress)),
        ]

    def _on(self, into: list):
        def cb(item) -> None:
            with self.lock:
                into.append((time.monotonic(), item.message))

        return cb

    def idle_gaps(self, t0: float, t1: float) -> list[float]:
        """Seconds from each HARVEST's final result to the next HARVEST command, within [t0, t1]."""
        from harvest.v1 import arm_pb2

        with self.lock:
            harvests = [(t, c) for t, c in self.commands if t0 <= t <= t1 and c.type == arm_pb2.ARM_COMMAND_HARVEST]
            finals = {}
            for t, r in self.results:
                if t0 <= t <= t1 and r.kind in FINAL_KINDS:
                    finals.setdefault(r.command_id, t)
        gaps = []
        for (_, a), (t_next, _) in zip(harvests, harvests[1:], strict=False):
            t_final = finals.get(a.command_id)
            if t_final is not None and t_final <= t_next:
                gaps.append(t_next - t_final)
        return gaps

    def latest_progress(self):
        with self.lock:
            return self.progress[-1][1] if self.progress else None

    def close(self) -> None:
        for s in self._subs:
            s.close()


class Stack:
    def __init__(self, fruits: int, logs: Path) -> None:
        from harvest_core.session import ZenohSettings, open_session

        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.router = open_session(ZenohSettings(mode="router", connect=[], listen=[self.endpoint]))
        self.session = open_session(ZenohSettings(connect=[self.endpoint]))
        harvest = str(Path(sys.executable).with_name("harvest"))
        common = ["--robot", ROBOT, "--connect", self.endpoint]
        commands = {
            "sim": ["sim", "--seed", "3", "--set", f"n_fruits={fruits}", "--frame-rate", "2", "--gt-masks"],
            "perception": ["perception", "--oracle"],
            "localiser": ["localiser"],
            "arm": ["arm"],
            "harvester": ["harvester", "--set", "target_timeout_s=3", "--set", "empty_view_s=1.5"],
        }
        self.procs: dict[str, subprocess.Popen] = {}
        for name, args in commands.items():
            with open(logs / f"{name}.log", "w") as out:
                self.procs[name] = subprocess.Popen([harvest, "run", *args, *common], stdout=out, stderr=out)
            self.wait_alive(name, 120.0)

    def wait_alive(self, service: str, timeout: float) -> None:
        from harvest_core.keys import alive_key

        def alive():
            if self.procs[service].poll() is not None:
                raise RuntimeError(f"{service} exited ({self.procs[service].returncode}); see its log")
            return any(r.ok is not None for r in self.session.liveliness().get(alive_key(ROBOT, service), timeout=1.0))

        wait_until(alive, timeout, f"{service} alive", poll=0.2)

    def control(self, payload: bytes):
        from harvest.v1 import harvester_pb2
        from harvest_core.keys import HARVESTER_CONTROL, queryable_key
        from harvest_core.pubsub import decode, encoding_for

        key = queryable_key(ROBOT, HARVESTER_CONTROL)
        for reply in self.session.get(
            key, payload=payload, encoding=encoding_for(harvester_pb2.HarvesterControlRequest), timeout=10.0
        ):
            if reply.ok is not None:
                return decode(reply.ok.payload.to_bytes(), harvester_pb2.HarvesterControlReply)
        raise RuntimeError(f"no reply from {key}")

    def close(self) -> None:
        for p in self.procs.values():
            p.terminate()
        for p in self.procs.values():
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
        self.session.close()
        self.router.close()


def control_latency(stack: Stack, n: int) -> dict[str, list[float]]:
    from harvest.v1 import harvester_pb2 as H

    requests = {
        "status": H.HarvesterControlRequest(action=H.HARVESTER_ACTION_STATUS, requested_by="bench"),
        "refused start": H.HarvesterControlRequest(action=H.HARVESTER_ACTION_START, mode=42, requested_by="bench"),
    }
    out: dict[str, list[float]] = {k: [] for k in requests}
    for _ in range(5):  # the first queries set up the route
        stack.control(requests["status"].SerializeToString())
    for _ in range(n):
        for name, req in requests.items():
            payload = req.SerializeToString()
            t = time.perf_counter()
            reply = stack.control(payload)
            out[name].append((time.perf_counter() - t) * 1e3)
            if name == "refused start":
                assert not reply.accepted and reply.refusal == H.CONTROL_REFUSAL_UNKNOWN_MODE, reply
    return out


def run_harvester(stack: Stack, exp, obs: Observer, seed: int, fruits: int) -> tuple[list[float], int, float]:
    from harvest.v1 import harvester_pb2 as H

    exp.reset(seed, None, fruits)
    t0 = time.monotonic()
    start = H.HarvesterControlRequest(action=H.HARVESTER_ACTION_START, mode=H.HARVEST_MODE_TREE, requested_by="bench")
    transient = (H.CONTROL_REFUSAL_ARM_FAULT, H.CONTROL_REFUSAL_ARM_UNAVAILABLE)

    def accepted():
        r = stack.control(start.SerializeToString())
        if not r.accepted and r.refusal not in transient:
            raise RuntimeError(f"start refused: {r.reason}")
        return r if r.accepted else None

    run_id = wait_until(accepted, 30.0, "a start accepted", poll=0.5).run_id

    def done():
        p = obs.latest_progress()
        if p is not None and p.run_id == run_id and p.state == H.HARVESTER_STATE_FAULT:
            raise RuntimeError(f"harvester fault: {p.reason}")
        return p if p is not None and p.run_id == run_id and p.state == H.HARVESTER_STATE_DONE else None

    p = wait_until(done, 900.0, "the harvester done", poll=0.2)
    t1 = time.monotonic()
    return obs.idle_gaps(t0, t1), p.picked, t1 - t0


def run_tree(exp, obs: Observer, seed: int, fruits: int) -> tuple[list[float], int, float]:
    from harvest_bringup.tree import TreeHarvest

    t0 = time.monotonic()
    res = TreeHarvest(exp).run(seed, fruits)
    t1 = time.monotonic()
    return obs.idle_gaps(t0, t1), res.n_picked, t1 - t0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", default="3,5", help="trees (simulator seeds), each harvested by both drivers")
    p.add_argument("--fruits", type=int, default=4, help="fruits per tree")
    p.add_argument("--queries", type=int, default=200, help="control requests of each kind")
    args = p.parse_args()
    seeds = [int(s) for s in args.seeds.split(",") if s]
    from harvest_bringup.experiment import HarvestExperiment
    from harvest_core.cpu import bench_header

    print(bench_header())  # the CPU (model, AMX / AVX-512 BF16 / VNNI) beside every ratio below
    print(f"machine: {cpu_line()}")
    with tempfile.TemporaryDirectory(prefix="bench-harvester-") as tmp:
        stack = Stack(args.fruits, Path(tmp))
        obs = Observer(stack.session)
        exp = HarvestExperiment(stack.session, ROBOT, perception="oracle")
        try:
            lat = control_latency(stack, args.queries)
            print(f"control round trip through the router, {args.queries} queries each (ms):")
            for name, ms in lat.items():
                print(f"  {name:<14} p50 {statistics.median(ms):6.2f}  p95 {pct(ms, 0.95):6.2f}  max {max(ms):6.2f}")
            gaps: dict[str, list[float]] = {"harvester": [], "run-tree": []}
            for i, seed in enumerate(seeds):
                order = ("run-tree", "harvester") if i % 2 == 0 else ("harvester", "run-tree")
                for driver in order:
                    if driver == "harvester":
                        g, picked, wall = run_harvester(stack, exp, obs, seed, args.fruits)
                    else:
                        g, picked, wall = run_tree(exp, obs, seed, args.fruits)
                    gaps[driver] += g
                    shown = ", ".join(f"{x:.2f}" for x in g)
                    print(f"  seed {seed} {driver:<9}: {picked} picked in {wall:.0f} s wall, idle gaps s [{shown}]")
            print(f"arm idle between two picks (final result -> next HARVEST), seeds {args.seeds}, load "
                  f"{os.getloadavg()[0]:.1f}:")  # fmt: skip
            for driver, g in gaps.items():
                if g:
                    print(f"  {driver:<9}: {len(g)} gaps, median {statistics.median(g):.2f} s, mean "
                          f"{statistics.mean(g):.2f} s, total {sum(g):.2f} s")  # fmt: skip
            if gaps["harvester"] and gaps["run-tree"]:
                ratio = statistics.mean(gaps["harvester"]) / statistics.mean(gaps["run-tree"])
                print(f"harvester / run-tree mean idle time: {ratio:.2f}x (goal <= 1.0x)")
        finally:
            exp.close()
            obs.close()
            stack.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
