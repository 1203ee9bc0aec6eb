"""Two hosts for real: Linux network namespaces joined by a veth link with added latency and loss (tc netem),
mutual TLS and the ACL of deploy/zenoh/router-tls-acl.json5 as written, and the closed loop picking a fruit.

The robot PC namespace runs the router (the deploy file, its certificate paths relative to the working directory
as deploy/README.md says), the simulator, the localiser, the arm and the harvester; the edge box namespace runs
perception. Every process has its own certificate (deploy/certs/make-certs.sh, the router's for the robot PC's
address) and connects over TLS across or inside the robot PC. `harvest experiment` runs one trial as the
"operator" subject: it starts the harvester (its own subject and role), frames cross the link to the edge box,
masks cross back, the harvester sends the HARVEST and the arm picks. A "viewer" reads the harvester's progress but
gets no reply from its control. Skipped, with the reason, where
namespaces cannot be made (no root, no iproute2).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import HARVEST, REPO, spawn
from tests.helpers import wait_until

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROBOT_IP, EDGE_IP = "10.231.0.1", "10.231.0.2"
NETEM = ["delay", "5ms", "1ms", "loss", "0.5%"]  # each direction: a field link, not a loopback
# Where the kernel has no netem (this CI's VM kernel: "Specified qdisc kind is unknown"), the edge box reaches the
# router through a user-space relay in its namespace that delays every chunk this much each way (no loss then).
RELAY_DELAY_MS = 5.0


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check)


def _netns_problem() -> str | None:
    if shutil.which("ip") is None or shutil.which("tc") is None:
        return "iproute2 (ip, tc) is not installed"
    if shutil.which("openssl") is None:
        return "openssl is needed to make certificates"
    name = f"harvest-probe-{os.getpid()}"
    r = _ip("netns", "add", name, check=False)
    if r.returncode != 0:
        return f"cannot make a network namespace here: {r.stderr.strip()}"
    _ip("netns", "del", name, check=False)
    return None


@pytest.fixture
def hosts():
    why = _netns_problem()
    if why:
        pytest.skip(why)
    tag = os.getpid() % 100000
    robot, edge = f"hv-robot-{tag}", f"hv-edge-{tag}"
    try:
        for ns in (robot, edge):
            _ip("netns", "add", ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        _ip("link", "add", f"hvr{tag}", "netns", robot, "type", "veth", "peer", "name", f"hve{tag}", "netns", edge)
        netem = True
        for ns, dev, addr in ((robot, f"hvr{tag}", ROBOT_IP), (edge, f"hve{tag}", EDGE_IP)):
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            tc = subprocess.run(["ip", "netns", "exec", ns, "tc", "qdisc", "add", "dev", dev, "root", "netem", *NETEM],
                                capture_output=True, text=True)  # fmt: skip
            netem = netem and tc.returncode == 0
        yield robot, edge, netem
    finally:
        for ns in (robot, edge):
            _ip("netns", "del", ns, check=False)  # takes the veth pair with it


def _client_config(tmp: Path, cn: str, router: str = f"tls/{ROBOT_IP}:7448") -> str:
    """The JSON5 overlay a service of subject ``cn`` is given (--zenoh-config): where the router is, its cert."""
    certs = tmp / "certs"
    cfg = {
        "mode": "client",
        "connect": {"endpoints": [router]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {
                "tls": {
                    "root_ca_certificate": str(certs / "ca.pem"),
                    "connect_certificate": str(certs / f"{cn}.pem"),
                    "connect_private_key": str(certs / f"{cn}-key.pem"),
                    "enable_mtls": True,
                }
            }
        },
    }
    path = tmp / f"{cn}.json5"
    path.write_text(json.dumps(cfg, indent=2))
    return str(path)


def test_a_fruit_is_picked_across_two_namespaces_over_tls_with_the_acl(hosts, tmp_path):
    robot, edge, netem = hosts
    subprocess.run(
        ["bash", str(REPO / "deploy/certs/make-certs.sh"), str(tmp_path / "certs"), ROBOT_IP,
         "sim", "perception", "localiser", "arm", "harvester", "operator", "viewer"],
        check=True, capture_output=True,
    )  # fmt: skip
    names = ("router", "sim", "perception", "localiser", "arm", "harvester")
    logs = {n: open(tmp_path / f"{n}.log", "w+") for n in names}
    out = {n: {"stdout": f, "stderr": subprocess.STDOUT} for n, f in logs.items()}
    procs: dict[str, subprocess.Popen] = {}

    def in_ns(ns: str, name: str, *cmd: str, **kw) -> subprocess.Popen:
        procs[name] = spawn("ip", "netns", "exec", ns, HARVEST, *cmd, **out[name], **kw)
        return procs[name]

    def tail() -> str:
        text = []
        for n, f in logs.items():
            f.flush()
            f.seek(0)
            text.append(f"--- {n}\n" + f.read()[-1500:])
        return "\n".join(text)

    try:
        # the deploy file exactly as written (tls/0.0.0.0:7448, certs/ relative to the working directory)
        in_ns(robot, "router", "router", "--zenoh-config", str(REPO / "deploy/zenoh/router-tls-acl.json5"),
              cwd=tmp_path)  # fmt: skip
        common = ["--robot", "panda0"]
        in_ns(robot, "sim", "run", "sim", "--frame-rate", "5", "--set", "n_fruits=1", "--gt-masks", *common,
              "--zenoh-config", _client_config(tmp_path, "sim"))  # fmt: skip
        edge_router = f"tls/{ROBOT_IP}:7448"
        if not netem:  # latency from a relay in the edge namespace; the router's certificate names 127.0.0.1 too
            relay = spawn("ip", "netns", "exec", edge, sys.executable, str(Path(__file__).with_name("delay_proxy.py")),
                          "127.0.0.1", "7448", ROBOT_IP, "7448", str(RELAY_DELAY_MS))  # fmt: skip
            procs["relay"] = relay
            assert relay.stdout.readline().strip() == "listening", relay.stderr.read()
            edge_router = "tls/127.0.0.1:7448"
        in_ns(edge, "perception", "run", "perception", *common, "--zenoh-config",
              _client_config(tmp_path, "perception", edge_router))  # fmt: skip
        in_ns(robot, "localiser", "run", "localiser", *common, "--zenoh-config",
              _client_config(tmp_path, "localiser"))  # fmt: skip
        in_ns(robot, "arm", "run", "arm", *common, "--zenoh-config", _client_config(tmp_path, "arm"))
        in_ns(robot, "harvester", "run", "harvester", *common, "--zenoh-config", _client_config(tmp_path, "harvester"))
        operator = _client_config(tmp_path, "operator")
        viewer = _client_config(tmp_path, "viewer")

        def alive() -> set[str]:
            for name, p in procs.items():
                assert p.poll() is None, f"{name} exited {p.returncode}:\n{tail()}"
            r = subprocess.run(["ip", "netns", "exec", robot, HARVEST, "status", "--json", "--robot", "panda0",
                                "--zenoh-config", operator], capture_output=True, text=True, timeout=60)  # fmt: skip
            try:
                return {s["service"] for s in json.loads(r.stdout or "[]")}
            except (json.JSONDecodeError, TypeError, KeyError):
                return set()

        wait_until(lambda: {"sim", "perception", "localiser", "arm", "harvester"} <= alive(), timeout=180, poll=1.0,
                   what="the five services alive across the namespaces")  # fmt: skip
        run_dir = tmp_path / "run"
        trial = subprocess.run(
            ["ip", "netns", "exec", robot, HARVEST, "experiment", "--trials-per-level", "1", "--levels", "zero",
             "--seed", "100", "--run-dir", str(run_dir), "--robot", "panda0", "--target-timeout-s", "120",
             "--zenoh-config", operator],
            capture_output=True, text=True, timeout=400,
        )  # fmt: skip
        for name, p in procs.items():
            assert p.poll() is None, f"{name} exited {p.returncode}:\n{tail()}"
        assert trial.returncode == 0, f"{trial.stdout[-2000:]}\n{trial.stderr[-3000:]}\n{tail()}"
        [rec] = [json.loads(line) for line in (run_dir / "trials.jsonl").read_text().splitlines()]
        assert rec["picked"], (rec, tail())
        assert rec["perception"] == "model" and rec["mask_iou"] > 0.5  # the edge box's masks, not the oracle's
        # the frames crossed the link: perception in the edge namespace received them over TLS
        perception_log = tail().split("--- perception")[1]
        assert "perception ready" in perception_log
        # the harvester (its own certificate and role) sent the HARVEST, not the operator's experiment
        assert "sent ARM_COMMAND_HARVEST" in tail().split("--- harvester")[1]

        # The viewer reads the harvester's progress, and its control requests get no reply (the ACL drops them).
        echo = subprocess.run(["ip", "netns", "exec", robot, HARVEST, "echo", "harvest/panda0/harvester/progress",
                               "-n", "1", "--json", "--zenoh-config", viewer], capture_output=True, text=True,
                              timeout=90)  # fmt: skip
        assert echo.returncode == 0 and "HARVESTER_STATE_" in echo.stdout, (echo.stdout[-1000:], echo.stderr[-1000:])
        for action in ("status", "start"):
            r = subprocess.run(["ip", "netns", "exec", robot, HARVEST, "harvester", action, "--robot", "panda0",
                                "--timeout", "3", "--zenoh-config", viewer], capture_output=True, text=True,
                               timeout=90)  # fmt: skip
            assert r.returncode == 2 and "no reply" in r.stdout + r.stderr, (action, r.stdout, r.stderr)
        r = subprocess.run(["ip", "netns", "exec", robot, HARVEST, "harvester", "status", "--robot", "panda0",
                            "--zenoh-config", operator], capture_output=True, text=True, timeout=90)  # fmt: skip
        assert r.returncode == 0, (r.stdout, r.stderr)  # the operator's is answered

        # Link cut between the hosts for 10 s, then restored: the edge box's masks resume by themselves.
        def masks_resolved() -> int:
            r = subprocess.run(["ip", "netns", "exec", robot, HARVEST, "status", "--json", "--robot", "panda0",
                                "--zenoh-config", operator], capture_output=True, text=True, timeout=60)  # fmt: skip
            for svc in json.loads(r.stdout or "[]"):
                if svc["service"] == "localiser":
                    return int(svc["streams"].get("harvest/panda0/perception/masks", {}).get("received", 0))
            return 0

        dev = next(line.split(":")[1].strip().split("@")[0] for line in _ip("-n", edge, "-o", "link").stdout.splitlines()
                   if "hve" in line)  # fmt: skip
        _ip("-n", edge, "link", "set", dev, "down")
        cut_s = time.monotonic()
        time.sleep(10.0)  # the outage itself is the drill, not a wait for a condition
        before = masks_resolved()
        _ip("-n", edge, "link", "set", dev, "up")
        up_s = time.monotonic()
        wait_until(lambda: masks_resolved() > before + 2, timeout=120, poll=0.5,
                   what="masks from the edge box again after the link came back")  # fmt: skip
        recovery_s = time.monotonic() - up_s
        for name, p in procs.items():
            assert p.poll() is None, f"{name} exited {p.returncode} after the link cut:\n{tail()}"
        print(f"link cut {up_s - cut_s:.1f} s: masks flowing again {recovery_s:.1f} s after it came back")
        print(
            f"picked across the namespaces ({'tc netem ' + ' '.join(NETEM) if netem else f'relay {RELAY_DELAY_MS} ms each way, no netem in this kernel'}): {rec['detail']}"
        )
    finally:
        for name in ("harvester", "arm", "localiser", "perception", "relay", "sim", "router"):  # the router last
            p = procs.get(name)
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs.values():
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(10)
        for f in logs.values():
            f.close()


# ---- the plain recipes of README.md and deploy/README.md, as written -------------------------------------------
# Each command is checked to be in the docs verbatim, then run with the robot PC's address in place of the
# placeholders. Before: the docs never said how a router listens on the network (issue 32, item 1).
ROBOT_PC = "harvest launch deploy/launch/sim-two-host.toml --host robot-pc --router-listen tcp/0.0.0.0:7447 --insecure"
EDGE_RUN = "harvest run perception --connect tcp/<robot-host>:7447"
EDGE_LAUNCH = "harvest launch deploy/launch/sim-two-host.toml --host edge --router-connect tcp/robot-pc.local:7447"
STATUS = "harvest status --connect tcp/<robot-host>:7447"
STATUS_DEPLOY = "harvest status --connect tcp/robot-pc.local:7447"
ECHO = "harvest echo masks --connect tcp/<robot-host>:7447 -n 1"
ROUTER_ALONE = "harvest router --listen tcp/0.0.0.0:7447 --insecure"
DOCS = ("README.md", "deploy/README.md")
SERVICES = ("sim", "localiser", "arm", "perception")


def _documented(cmd: str) -> list[str]:
    """``cmd`` split as a shell would, after checking that a doc writes it so; placeholders -> the robot PC."""
    import shlex

    assert any(cmd in (REPO / d).read_text() for d in DOCS), (
        f"{cmd!r} is in none of {DOCS}: keep them and this test equal"
    )
    for placeholder in ("<robot-host>", "<router>", "robot-pc.local"):
        cmd = cmd.replace(placeholder, ROBOT_IP)
    args = shlex.split(cmd)
    return [HARVEST if a == "harvest" else str(REPO / a) if a.startswith("deploy/") else a for a in args]


def _readme_snippet() -> str:
    text = (REPO / "README.md").read_text()
    section = text[text.index("## Subscribing to the mask stream from another machine") :]
    code = section[section.index("```python\n") + len("```python\n") :]
    return code[: code.index("```")].replace("<robot-host>", ROBOT_IP)


def test_the_documented_network_recipes_work_between_two_hosts(hosts, tmp_path):
    """The robot PC listens on the network as the docs say (a plain router off loopback refused without
    --insecure); from the edge box, `harvest status` sees the four services, the edge device's perception joins
    both ways the docs give (`harvest run perception --connect`, `harvest launch --host edge`), and
    `harvest echo masks` and the README's Python snippet receive its masks."""
    robot, edge, _ = hosts
    procs: dict[str, subprocess.Popen] = {}
    logs = {n: open(tmp_path / f"{n}.log", "w+") for n in ("robot-pc", "edge-run", "edge-launch")}

    def in_ns(ns: str, name: str, args: list[str]) -> subprocess.Popen:
        cwd = tmp_path / name  # a launcher's log_dir is relative to its working directory
        cwd.mkdir(exist_ok=True)
        procs[name] = spawn("ip", "netns", "exec", ns, *args, cwd=cwd, stdout=logs[name], stderr=subprocess.STDOUT)
        return procs[name]

    def run(ns: str, args: list[str], timeout: float = 60) -> subprocess.CompletedProcess:
        return subprocess.run(["ip", "netns", "exec", ns, *args], capture_output=True, text=True, timeout=timeout)

    def tail() -> str:
        out = []
        for n, f in logs.items():
            f.flush()
            f.seek(0)
            out.append(f"--- {n}\n" + f.read()[-2500:])
        return "\n".join(out)

    def status_sees(want: set[str], cmd: str = STATUS) -> bool:
        for name, p in procs.items():
            assert p.poll() is None, f"{name} exited {p.returncode}:\n{tail()}"
        r = run(edge, _documented(cmd))
        listed = {line.split()[0] for line in r.stdout.splitlines() if line.startswith("panda0/")}
        return r.returncode == 0 and {f"panda0/{s}" for s in want} <= listed

    def masks_reach_the_edge_box() -> None:
        r = run(edge, [*_documented(ECHO), "--timeout", "60"], timeout=120)
        assert r.returncode == 0 and "instances" in r.stdout, f"{r.stdout[-1500:]}\n{r.stderr[-1500:]}\n{tail()}"

    try:
        refused = run(robot, _documented(ROUTER_ALONE)[:-1])  # the same router without --insecure
        assert refused.returncode == 2, refused.stderr
        assert "refusing to listen on tcp/0.0.0.0:7447" in refused.stderr, refused.stderr
        assert "deploy/zenoh/router-tls-acl.json5" in refused.stderr and "Traceback" not in refused.stderr

        in_ns(robot, "robot-pc", _documented(ROBOT_PC))
        in_ns(edge, "edge-run", _documented(EDGE_RUN))
        wait_until(lambda: status_sees(set(SERVICES)), timeout=240, poll=2.0,
                   what="the four services in `harvest status` from the edge box")  # fmt: skip
        masks_reach_the_edge_box()
        snippet = run(edge, [sys.executable, "-c", _readme_snippet()], timeout=120)
        assert snippet.returncode == 0 and " instances" in snippet.stdout, (snippet.stdout, snippet.stderr)

        # the edge box as deploy/README.md's two-host recipe runs it: its part of the manifest, against the router
        first = procs.pop("edge-run")
        first.send_signal(signal.SIGTERM)
        assert first.wait(30) == 0, tail()
        wait_until(lambda: not status_sees({"perception"}), timeout=60, poll=1.0, what="perception gone")
        in_ns(edge, "edge-launch", _documented(EDGE_LAUNCH))
        wait_until(lambda: status_sees(set(SERVICES), STATUS_DEPLOY), timeout=240, poll=2.0,
                   what="the edge box's launched perception in `harvest status`")  # fmt: skip
        masks_reach_the_edge_box()
    finally:
        for name in ("edge-launch", "edge-run", "robot-pc"):
            p = procs.get(name)
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs.values():
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(10)
        for f in logs.values():
            f.close()
