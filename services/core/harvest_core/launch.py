"""Launch a set of harvest processes described as data (a TOML manifest), with an in-process router.

Manifest::

    [launch]
    name = "demo"
    robot_id = "panda0"
    router_listen = ["tcp/127.0.0.1:7447"]   # the launcher hosts the router: no external one needed
    insecure = false                          # true: router_listen may be plain tcp/ off loopback (trusted LAN)
    ready_timeout_s = 60

    [[process]]
    name = "sim"                                # also the service whose liveliness marks it ready
    cmd = ["harvest", "run", "sim"]
    env = { MUJOCO_GL = "egl" }
    restart = "never"                           # "on-failure" or "always" (bounded by max_restarts)
    host = "arm-pc"                             # optional: `harvest launch --host arm-pc` starts only these

Each process gets ``--connect <router>`` and ``--robot <robot_id>`` appended when ``connect = true`` (default;
``--robot`` only when its command names no robot), so ``harvest launch MANIFEST --robot panda1`` starts the same
stack for another robot, in its own key space, on the same network. The launcher hosts the
router on ``router_listen``, or, with ``router_connect`` (another machine's router, e.g. the arm computer's),
hosts none and connects its processes there: one manifest for the whole robot, each host launching its
subset. It waits for each service's liveliness token before starting the next one, writes each process's
output to ``<log_dir>/<name>.log`` rotated at ``log_max_bytes`` (``log_backups`` kept), and on SIGTERM /
Ctrl-C, or when a process it cannot restart fails, stops them all: SIGTERM first, SIGKILL after
``stop_grace_s``. A process that exits 0 with ``restart = "never"`` has finished; the others go on.
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

from .config import NON_NEGATIVE, Check, OneOf, Range, _build, check_fields
from .errors import ConfigError, HarvestError
from .keys import DEFAULT_ROBOT, alive_key
from .session import ZenohSettings, build_config, open_session, router_settings

log = logging.getLogger(__name__)
RESTART_POLICIES = ("never", "on-failure", "always")


class LaunchError(HarvestError):
    """A process failed to start, to become ready, or died."""


def _check_listen_free(endpoints: list[str]) -> None:
    """LaunchError when a TCP endpoint this launch's router would listen on is taken: a second launch on the
    default endpoint would otherwise join the first one's router, and its processes command the first's robot."""
    import socket

    for ep in endpoints:
        proto, _, addr = ep.partition("/")
        host, sep, port = addr.rpartition(":")
        if proto not in ("tcp", "tls") or not sep or not port.split("#")[0].isdigit():
            continue
        host = host.strip("[]")
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        with socket.socket(family, socket.SOCK_STREAM) as probe:
            # a listener refuses this bind; connections of an earlier run in TIME_WAIT do not
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                probe.bind((host, int(port.split("#")[0])))
            except OSError as exc:
                raise LaunchError(
                    f"{ep} is in use ({exc.strerror}): another launch or router listens there; give this launch "
                    "another endpoint (router_listen, or --router)"
                ) from None


@dataclass
class ProcessSpec:
    name: str
    cmd: Annotated[list[str], Check(bool, "a command (not empty)")]
    env: dict[str, str] = field(default_factory=dict)
    service: str = ""  # liveliness name; defaults to ``name``; "-" = do not wait for liveliness
    connect: bool = True
    restart: Annotated[str, OneOf(RESTART_POLICIES)] = "never"
    max_restarts: int = 3  # < 0: no bound (with "always": a supervised daemon)
    host: str = ""  # which machine runs it (`harvest launch --host`); "" = every host
    # Scheduling priority of the process (os.setpriority): the robot side (sim physics, arm) below 0 so that a
    # busy machine starves perception before it starves the joint stream the arm's 250 ms deadman watches.
    # Below 0 needs CAP_SYS_NICE (root); without it the process runs at 0 and a warning says so.
    nice: Annotated[int, Range(ge=-20, le=19)] = 0
    # 1-99: run it under the real-time round-robin policy at this priority (`chrt -r`), ahead of every normal
    # process, as robot control stacks do (libfranka's 1 kHz loop asks for the same). 0: the normal policy.
    # Needs CAP_SYS_NICE; without it the process starts normally and a warning says so.
    realtime_priority: Annotated[int, Range(ge=0, le=99)] = 0

    def __post_init__(self) -> None:
        check_fields(self, f"process.{self.name}.")
        self.service = self.service or self.name


def set_nice(pid: int, nice: int, name: str) -> bool:
    """Set a started process's priority (threads it starts later inherit it); False, logged, when not allowed."""
    nice = max(-20, min(19, nice))
    try:
        os.setpriority(os.PRIO_PROCESS, pid, nice)
        return True
    except PermissionError:
        log.warning("%s: no permission to set nice %d (needs CAP_SYS_NICE): it runs at the default", name, nice)
    except ProcessLookupError:
        pass
    return False


def realtime_allowed(priority: int, name: str) -> bool:
    """Whether this process may start a child under SCHED_RR at ``priority``; False, logged, when not."""
    if shutil.which("chrt") is None:
        log.warning("%s: realtime_priority %d asked, but chrt (util-linux) is missing: normal policy", name, priority)
        return False
    try:
        os.sched_param(priority)
        old = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(priority))  # probe on this thread, then undo
        os.sched_setscheduler(0, old[0], old[1])
        return True
    except PermissionError:
        log.warning("%s: no permission for realtime_priority %d (needs CAP_SYS_NICE): normal policy", name, priority)
    except OSError as exc:
        log.warning("%s: realtime_priority %d refused (%s): normal policy", name, priority, exc)
    return False


@dataclass
class LaunchSpec:
    name: str = "harvest"
    robot_id: str = DEFAULT_ROBOT
    router_listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    router_connect: list[str] = field(default_factory=list)  # use this router instead of hosting one
    # let the hosted router listen with plain TCP off loopback (harvest_core.session: refused otherwise)
    insecure: bool = False
    ready_timeout_s: float = 60.0
    stop_grace_s: float = 5.0
    log_dir: str = "runs/launch"
    log_max_bytes: Annotated[int, Range(ge=1000)] = 10_000_000  # per process log file, then rotated
    log_backups: Annotated[int, NON_NEGATIVE] = 3
    restart_backoff_s: float = 1.0  # doubled per consecutive restart, at most 30 s
    # Host the router as its own process (`harvest router`) instead of inside the launcher: the launcher's own
    # Python work (e.g. `harvest demo` scoring masks) then never sits in the path of the robot's streams.
    router_process: bool = False
    router_nice: int = 0  # the router process's nice, relative to the launcher (see ProcessSpec.nice)
    router_realtime_priority: int = 0  # see ProcessSpec.realtime_priority


@dataclass
class Manifest:
    launch: LaunchSpec
    processes: list[ProcessSpec]


def load_manifest(path: str | Path, overrides: dict[str, Any] | None = None, host: str = "") -> Manifest:
    path = Path(path)
    try:
        tree = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(str(path), str(exc)) from exc
    return manifest_from_dict(tree, overrides, host)


def manifest_from_dict(tree: dict[str, Any], overrides: dict[str, Any] | None = None, host: str = "") -> Manifest:
    launch_tree = dict(tree.get("launch", {}))
    launch_tree.update(overrides or {})
    launch = _build(LaunchSpec, launch_tree, "launch.")
    procs = []
    for i, p in enumerate(tree.get("process", [])):
        if "name" not in p:
            raise ConfigError(f"process[{i}].name", "missing")
        procs.append(_build(ProcessSpec, p, f"process.{p['name']}."))
    names = [p.name for p in procs]
    if len(set(names)) != len(names):
        raise ConfigError("process.name", f"duplicate names in {names}")
    if host:
        hosts = {p.host for p in procs if p.host}
        if host not in hosts:
            raise ConfigError("--host", f"'{host}' runs no process of this manifest; hosts: {sorted(hosts) or 'none'}")
        procs = [p for p in procs if p.host in ("", host)]
    check_fields(launch, "launch.")  # here, with the processes: a LaunchSpec built in code is not checked
    return Manifest(launch, procs)


class _RotatingSink:
    """Copies a child's output (a pipe) into a size-rotated log file, on its own thread."""

    def __init__(self, path: Path, max_bytes: int, backups: int) -> None:
        import logging.handlers

        self.handler = logging.handlers.RotatingFileHandler(path, maxBytes=max_bytes, backupCount=backups)
        self.handler.setFormatter(logging.Formatter("%(message)s"))
        self.handler.terminator = ""
        self._thread: threading.Thread | None = None

    def follow(self, pipe) -> None:
        def pump() -> None:
            for line in iter(pipe.readline, b""):
                rec = logging.LogRecord("child", logging.INFO, "", 0, line.decode(errors="replace"), None, None)
                self.handler.emit(rec)
            pipe.close()

        self._thread = threading.Thread(target=pump, name=f"log-{self.handler.baseFilename}", daemon=True)
        self._thread.start()

    def close(self) -> None:
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.handler.close()


def _resolve(cmd: list[str]) -> list[str]:
    """``harvest`` resolves to the one beside this interpreter, so the launcher works from any venv."""
    if cmd[0] == "harvest":
        beside = Path(sys.executable).with_name("harvest")
        return [str(beside) if beside.exists() else (shutil.which("harvest") or "harvest"), *cmd[1:]]
    if cmd[0] in ("python", "python3"):
        return [sys.executable, *cmd[1:]]
    return cmd


class Launcher:
    def __init__(self, manifest: Manifest, stop_event: threading.Event | None = None) -> None:
        self.manifest = manifest
        self.stop_event = stop_event or threading.Event()
        self.procs: dict[str, subprocess.Popen] = {}
        self.restarts: dict[str, int] = {}
        self._logs: dict[str, Any] = {}
        self.router: Any = None  # zenoh sessions, opened by start()
        self.session: Any = None
        self.finished: set[str] = set()  # exited 0 with restart = "never"
        self._restart_at: dict[str, float] = {}
        self._registered: Path | None = None  # this launch's entry in the registry `harvest logs` reads
        L = manifest.launch
        self.endpoint = L.router_connect[0] if L.router_connect else L.router_listen[0]

    def __enter__(self) -> Launcher:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> None:
        L = self.manifest.launch
        if L.router_connect:
            self.session = open_session(ZenohSettings(connect=list(L.router_connect)), self.stop_event, wait_s=-1)
            where = f"the router at {', '.join(L.router_connect)}"
        elif L.router_process:
            _check_listen_free(L.router_listen)
            Path(L.log_dir).mkdir(parents=True, exist_ok=True)
            listen = [arg for ep in L.router_listen for arg in ("-l", ep)]
            if L.insecure:
                listen.append("--insecure")
            build_config(router_settings(list(L.router_listen), insecure=L.insecure))  # refused here, not in the child
            spec = ProcessSpec(name="router", cmd=["harvest", "router", *listen], service="-", connect=False)
            spec.nice, spec.realtime_priority = L.router_nice, L.router_realtime_priority
            self._spawn(spec)
            try:
                self.session = open_session(ZenohSettings(connect=[self.endpoint]), self.stop_event, wait_s=30.0)
                if self.procs["router"].poll() is not None:  # it could not listen: the session found another router
                    raise LaunchError(
                        f"the router process exited (status {self.procs['router'].returncode}) on "
                        f"{', '.join(L.router_listen)}: another router listens there; give this launch another "
                        "endpoint (router_listen, or --router)"
                    )
            except BaseException:
                self.stop()
                raise
            where = f"a router process on {', '.join(L.router_listen)}"
        else:
            _check_listen_free(L.router_listen)
            self.router = open_session(router_settings(list(L.router_listen), insecure=L.insecure))
            self.session = open_session(ZenohSettings(connect=[self.endpoint]))
            where = f"its own router on {', '.join(L.router_listen)}"
        Path(L.log_dir).mkdir(parents=True, exist_ok=True)
        from .logs import register_launch

        self._registered = register_launch(L.name, L.log_dir)  # `harvest logs` shows the launch that runs
        log.info("launch '%s': %d processes, %s, logs in %s", L.name, len(self.manifest.processes), where, L.log_dir)
        try:
            for spec in self.manifest.processes:
                self._spawn(spec)
                self._wait_ready(spec)
        except BaseException:
            self.stop()
            raise

    def _spawn(self, spec: ProcessSpec) -> None:
        cmd = _resolve(list(spec.cmd))
        if spec.realtime_priority and realtime_allowed(spec.realtime_priority, spec.name):
            cmd = ["chrt", "--rr", str(spec.realtime_priority), *cmd]  # threads it starts inherit the policy
        if spec.connect:
            cmd += ["--connect", self.endpoint]
            if "--robot" not in cmd:
                cmd += ["--robot", self.manifest.launch.robot_id]
        env = dict(os.environ)
        env.update(spec.env)
        env.setdefault("PYTHONUNBUFFERED", "1")
        L = self.manifest.launch
        old = self._logs.pop(spec.name, None)
        if old is not None:
            old.close()
        sink = _RotatingSink(Path(L.log_dir) / f"{spec.name}.log", L.log_max_bytes, L.log_backups)
        self._logs[spec.name] = sink
        log.info("starting %s: %s", spec.name, " ".join(cmd))
        # Its own process group: a terminal's Ctrl-C (SIGINT to the foreground group) reaches the launcher only,
        # which stops the processes in order as for SIGTERM; they do not die under a run that is still using them.
        # No terminal input: a read from it outside the foreground group would stop the process (SIGTTIN).
        proc = subprocess.Popen(
            cmd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, process_group=0
        )
        sink.follow(proc.stdout)
        self.procs[spec.name] = proc
        if spec.nice:
            set_nice(proc.pid, os.getpriority(os.PRIO_PROCESS, 0) + spec.nice, spec.name)

    def is_alive(self, robot: str, service: str, timeout: float = 0.5) -> bool:
        return any(r.ok is not None for r in self.session.liveliness().get(alive_key(robot, service), timeout=timeout))

    def _wait_ready(self, spec: ProcessSpec) -> None:
        if spec.service == "-":
            return
        deadline = time.monotonic() + self.manifest.launch.ready_timeout_s
        while time.monotonic() < deadline and not self.stop_event.is_set():
            code = self.procs[spec.name].poll()
            if code is not None:
                raise LaunchError(
                    f"{spec.name} exited with status {code} before it was ready; see its log "
                    f"{self.manifest.launch.log_dir}/{spec.name}.log"
                )
            if self.is_alive(self.manifest.launch.robot_id, spec.service):
                log.info("%s is alive", spec.name)
                return
            self.stop_event.wait(0.1)
        if not self.stop_event.is_set():
            raise LaunchError(f"{spec.name} not alive after {self.manifest.launch.ready_timeout_s} s")

    def check(self) -> None:
        """Restart, retire or fail on exited processes (call periodically)."""
        for spec in self.manifest.processes:
            if spec.name in self.finished:
                continue
            code = self.procs[spec.name].poll()
            if code is None:
                continue
            n = self.restarts.get(spec.name, 0)
            wants = spec.restart == "always" or (spec.restart == "on-failure" and code != 0)
            if wants and (spec.max_restarts < 0 or n < spec.max_restarts):
                now = time.monotonic()
                due = self._restart_at.setdefault(
                    spec.name, now + min(30.0, self.manifest.launch.restart_backoff_s * 2**n)
                )
                if now < due:
                    continue
                del self._restart_at[spec.name]
                self.restarts[spec.name] = n + 1
                bound = "unbounded" if spec.max_restarts < 0 else str(spec.max_restarts)
                log.warning("%s exited with %d; restart %d/%s", spec.name, code, n + 1, bound)
                self._spawn(spec)
                self._wait_ready(spec)
            elif code == 0 and spec.restart == "never":
                log.info("%s finished (exit 0); the others go on", spec.name)
                self.finished.add(spec.name)
            else:
                raise LaunchError(f"{spec.name} exited with status {code}")

    def stop(self) -> None:
        """Stop every process (SIGTERM, then SIGKILL after the grace period); idempotent."""
        grace = self.manifest.launch.stop_grace_s
        for proc in reversed(list(self.procs.values())):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace
        for name, proc in self.procs.items():
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s ignored SIGTERM; killing", name)
                proc.kill()
                proc.wait(timeout=5)
        for f in self._logs.values():
            f.close()
        self._logs.clear()
        if self.session is not None:
            self.session.close()
        if self.router is not None:
            self.router.close()
        self.session = self.router = None
        from .logs import mark_stopped

        mark_stopped(self._registered)
        self._registered = None


def run_manifest(manifest: Manifest, stop_event: threading.Event | None = None) -> int:
    launcher = Launcher(manifest, stop_event)
    try:
        launcher.start()
        while not launcher.stop_event.wait(0.5):
            launcher.check()
    except LaunchError as exc:
        log.error("%s", exc)
        return 1
    finally:
        launcher.stop()
    return 0
