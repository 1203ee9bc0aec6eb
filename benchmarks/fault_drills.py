"""Deployment fault drills on loopback, with what each costs: the figures of docs/fault-table.md.

    python benchmarks/fault_drills.py [--json out.json] [--keep DIR]

The simulated robot as two hosts (deploy/launch/sim-two-host.toml: `--host robot-pc` runs sim, localiser and arm;
`--host edge` runs perception with restart = "always"), both launchers against a standalone `harvest router` so
that the router can be killed on its own. An observer session subscribes to joint states, masks and targets and
timestamps every arrival. Drills, in order:

1. boot order: both launchers start, the router 3 s later; time from the router's start to the first joint
   state / mask / target at the observer.
2. perception SIGKILLed (launcher restarts it): masks gap, time until perception is alive again.
3. sim SIGKILLed (restart = "on-failure"): the robot clock starts again at 0; time until joint states and
   resolved masks flow again, and what the localiser and the arm counted (clock restarts).
4. router SIGKILLed, restarted 2 s later: time from the restart to joint states / masks again; link changes
   the services counted.
5. localiser SIGSTOPped for 15 s: when its liveliness token disappears (Zenoh lease), and how soon after
   SIGCONT masks are resolved again.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
MANIFEST = str(REPO / "deploy/launch/sim-two-host.toml")
HARVEST = str(Path(sys.executable).with_name("harvest"))
ROBOT = "panda0"
LOG = logging.getLogger("fault_drills")


class Observer:
    """Arrival times (monotonic) of joint states, masks and targets; liveliness changes of the services."""

    def __init__(self, session) -> None:
        from harvest_core.keys import STREAMS, alive_key

        self.t: dict[str, list[float]] = {"joint_state": [], "masks": [], "targets": []}
        self.alive: list[tuple[float, str, str]] = []  # (time, service, "put" | "delete")
        self._lock = threading.Lock()
        self._subs = [
            session.declare_subscriber(STREAMS[n].key(ROBOT, "wrist"), lambda s, n=n: self._on(n)) for n in self.t
        ]
        self._subs.append(session.liveliness().declare_subscriber(alive_key(ROBOT, "*"), self._on_alive, history=True))

    def _on(self, name: str) -> None:
        with self._lock:
            self.t[name].append(time.monotonic())

    def _on_alive(self, sample) -> None:
        with self._lock:
            self.alive.append((time.monotonic(), str(sample.key_expr).rsplit("/", 1)[-1], str(sample.kind)))

    def first_after(self, name: str, t0: float) -> float | None:
        with self._lock:
            return next((t - t0 for t in self.t[name] if t > t0), None)

    def last_before(self, name: str, t0: float) -> float | None:
        with self._lock:
            before = [t for t in self.t[name] if t <= t0]
        return t0 - before[-1] if before else None

    def wait_for(self, name: str, t0: float, timeout_s: float) -> float | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            dt = self.first_after(name, t0)
            if dt is not None:
                return dt
            time.sleep(0.02)
        return None


def _health(session, service: str):
    from tests.helpers import query_health

    return query_health(session, ROBOT, service, timeout=1.0)


def _resolved(session) -> int:
    h = _health(session, "localiser")
    key = f"harvest/{ROBOT}/perception/masks"
    return next((s.processed for s in (h.streams if h else []) if s.key == key), -1)


def _wait_resolved_beyond(session, n: int, timeout_s: float, t0: float) -> float | None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if _resolved(session) > n:
            return time.monotonic() - t0
        time.sleep(0.1)
    return None


def _r(x: float | None) -> float | None:
    return None if x is None else round(x, 3)


def run(work: Path) -> dict:
    from harvest_core.session import ZenohSettings, listening, open_session
    from tests.helpers import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    procs: dict[str, subprocess.Popen] = {}

    def start(name: str, args: list[str]) -> None:
        cwd = work / name
        cwd.mkdir(exist_ok=True)
        out = open(cwd / "out.log", "ab")  # noqa: SIM115 (closed with the process)
        procs[name] = subprocess.Popen([HARVEST, *args], cwd=cwd, env=env, stdout=out, stderr=out)

    res: dict = {"endpoint": endpoint}
    start("robot-pc", ["launch", MANIFEST, "--host", "robot-pc", "--router-connect", endpoint])
    start("edge", ["launch", MANIFEST, "--host", "edge", "--router-connect", endpoint])
    time.sleep(3.0)  # the drill: nothing listens yet
    t_router = time.monotonic()
    start("router", ["router", "-l", endpoint])
    session = open_session(ZenohSettings(connect=[endpoint]), wait_s=30.0)
    obs = Observer(session)
    try:
        # 1. boot order
        res["boot"] = {
            "first_joint_state_s": _r(obs.wait_for("joint_state", t_router, 120)),
            "first_mask_s": _r(obs.wait_for("masks", t_router, 120)),
            "first_targets_s": _r(obs.wait_for("targets", t_router, 120)),
        }
        LOG.info("boot: %s", res["boot"])
        time.sleep(3.0)

        # 2. perception SIGKILL
        pid = _health(session, "perception").pid
        t_kill = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        gap_to = obs.wait_for("masks", t_kill + 0.05, 60)
        back = next(
            (t - t_kill for t, s, k in list(obs.alive) if s == "perception" and t > t_kill and "PUT" in k), None
        )
        res["perception_sigkill"] = {
            "masks_again_after_kill_s": _r(gap_to),
            "alive_again_after_kill_s": _r(back),
            "token_gone_after_kill_s": _r(
                next(
                    (t - t_kill for t, s, k in list(obs.alive) if s == "perception" and t > t_kill and "DELETE" in k),
                    None,
                )
            ),
        }
        LOG.info("perception SIGKILL: %s", res["perception_sigkill"])
        time.sleep(3.0)

        # 3. sim SIGKILL: the robot clock restarts at 0
        arm_before = _health(session, "arm")
        pid = _health(session, "sim").pid
        n = _resolved(session)
        t_kill = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        js = obs.wait_for("joint_state", t_kill + 0.05, 90)
        resolved = _wait_resolved_beyond(session, n + 2, 90, t_kill)
        loc = _health(session, "localiser")
        arm = _health(session, "arm")

        def drops(h, key_end: str) -> dict:
            return next((dict(s.drop_reasons) for s in h.streams if s.key.endswith(key_end)), {})

        res["sim_sigkill"] = {
            "joint_states_again_s": _r(js),
            "masks_resolved_again_s": _r(resolved),
            "localiser_clock_restarts": loc.info.get("clock_restarts"),
            "arm_joint_state_drops": drops(arm, "arm/joint_state"),
            "arm_joint_state_drops_before": drops(arm_before, "arm/joint_state"),
        }
        LOG.info("sim SIGKILL: %s", res["sim_sigkill"])
        time.sleep(3.0)

        # 4. router SIGKILL, restarted 2 s later
        procs["router"].kill()
        procs["router"].wait()
        t_kill = time.monotonic()
        time.sleep(2.0)
        t_restart = time.monotonic()
        start("router", ["router", "-l", endpoint])
        listening_s = None
        while listening_s is None and time.monotonic() - t_restart < 60:
            if listening(endpoint):
                listening_s = time.monotonic() - t_restart
            time.sleep(0.02)
        js = obs.wait_for("joint_state", t_restart, 90)
        masks = obs.wait_for("masks", t_restart, 90)
        time.sleep(1.0)
        res["router_sigkill"] = {
            "down_s": round(t_restart - t_kill, 3),
            "router_listening_after_restart_s": _r(listening_s),  # `harvest router`'s own start-up
            "joint_states_again_after_restart_s": _r(js),
            "masks_again_after_restart_s": _r(masks),
            "router_link_changes": {
                s: (h.info.get("router_link_changes") if (h := _health(session, s)) else None)
                for s in ("sim", "localiser", "arm", "perception")
            },
        }
        LOG.info("router SIGKILL: %s", res["router_sigkill"])
        time.sleep(2.0)

        # 5. localiser SIGSTOP
        pid = _health(session, "localiser").pid
        n = _resolved(session)
        t_stop = time.monotonic()
        os.kill(pid, signal.SIGSTOP)
        time.sleep(15.0)
        t_cont = time.monotonic()
        os.kill(pid, signal.SIGCONT)
        resolved = _wait_resolved_beyond(session, n + 1, 60, t_cont)
        # looked up after SIGCONT: on a loaded machine the lease expiry may be reported late
        gone = next(
            (t - t_stop for t, s, k in list(obs.alive) if s == "localiser" and t > t_stop and "DELETE" in k), None
        )
        back = next((t - t_cont for t, s, k in list(obs.alive) if s == "localiser" and t > t_cont and "PUT" in k), None)
        res["localiser_sigstop"] = {
            "stopped_s": round(t_cont - t_stop, 3),
            "token_gone_after_stop_s": _r(gone),
            "token_back_after_cont_s": _r(back),
            "masks_resolved_after_cont_s": _r(resolved),
        }
        LOG.info("localiser SIGSTOP: %s", res["localiser_sigstop"])
        res["launcher_restarts"] = {
            n: [ln for ln in (work / n / "out.log").read_text().splitlines() if "restart" in ln]
            for n in ("robot-pc", "edge")
        }
    finally:
        session.close()
        for name in ("edge", "robot-pc", "router"):
            p = procs[name]
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(30)
                except subprocess.TimeoutExpired:
                    p.kill()
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", help="write the figures here")
    ap.add_argument("--keep", help="run in this folder and keep the logs (default: a temporary folder)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    if args.keep:
        work = Path(args.keep)
        work.mkdir(parents=True, exist_ok=True)
        res = run(work)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            res = run(Path(tmp))
    print(json.dumps(res, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
