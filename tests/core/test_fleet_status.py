"""`harvest status --fleet` (issue 36): every robot on the network, its services, arm mode, harvester progress
and the perception service that serves its cameras; and a multi-camera perception's per-camera lines in
`harvest status`.

Before: `harvest status` listed services one by one, with no per-robot view, no harvester progress, and no
way to see which robots an edge box's shared perception serves (argparse refused --fleet).
"""

from __future__ import annotations

import json
import subprocess
import threading
from dataclasses import dataclass

from harvest.v1 import harvester_pb2, health_pb2
from harvest_core.commands import format_status
from harvest_core.config import ServiceConfig
from harvest_core.fleet import fleet_rows, format_fleet
from harvest_core.keys import stream
from harvest_core.service import ServiceSpec, run_service
from harvest_core.session import ZenohSettings
from tests.conftest import HARVEST
from tests.helpers import is_alive, wait_until


def _row(robot, service, state="OK", mode="", info=None, host="robot-a"):
    return {
        "robot": robot,
        "service": service,
        "state": state,
        "mode": mode,
        "reason": "",
        "uptime_s": 1.0,
        "host": host,
        "pid": 1,
        "streams": {},
        "info": info or {},
    }


ROWS = [
    _row("panda0", "arm", mode="BUSY"),
    _row("panda0", "localiser"),
    _row("panda1", "arm", state="DEGRADED", mode="ESTOPPED", host="robot-b"),
    _row("panda1", "harvester", info={"state": "fault"}, host="robot-b"),
    _row(
        "edge",
        "perception",
        host="edge-box",
        info={"camera:panda0/wrist": "frames 10, masks 9", "camera:panda1/wrist": "frames 8, masks 8"},
    ),
]


def test_one_row_per_robot_with_its_services_arm_mode_harvester_and_perception():
    progress = {"panda0": {"state": "PICKING", "picked": 3, "failed": 1, "skipped": 0, "pending": 2,
                           "fruits_per_minute": 1.5, "elapsed_s": 120.0}}  # fmt: skip
    rows = {r["robot"]: r for r in fleet_rows(ROWS, progress)}
    assert sorted(rows) == ["edge", "panda0", "panda1"]
    p0, p1 = rows["panda0"], rows["panda1"]
    assert p0["services"] == {"arm": "OK", "localiser": "OK"} and p0["arm_mode"] == "BUSY"
    assert p0["harvester"]["picked"] == 3 and p0["perception"] == ["edge/perception"]
    assert p1["arm_mode"] == "ESTOPPED" and p1["harvester"] == {"state": "FAULT"}
    assert p1["perception"] == ["edge/perception"] and p1["hosts"] == ["robot-b"]
    text = format_fleet(fleet_rows(ROWS, progress))
    assert "PICKING picked 3 failed 1 skipped 0 pending 2 (1.5/min)" in text
    assert "masks from edge/perception" in text and "ESTOPPED" in text
    assert format_fleet([]) == "no live services"


def test_status_prints_each_camera_of_a_shared_perception():
    text = format_status([ROWS[-1]])
    assert "camera panda0/wrist: frames 10, masks 9" in text and "camera panda1/wrist: frames 8" in text


@dataclass
class _Cfg(ServiceConfig):
    pass


def test_harvest_status_fleet_lists_every_robot_on_the_network(router_endpoint, client_session):
    def run(node, cfg):
        node.info["mode"] = "IDLE"
        progress = node.publisher("harvester_progress")
        node.set_state(health_pb2.HEALTH_OK)
        while not node.stop_event.wait(0.1):  # as the harvester does, each period
            progress.put(harvester_pb2.HarvesterProgress(state=harvester_pb2.HARVESTER_STATE_SCANNING, picked=2))

    stop = threading.Event()
    threads = []
    for robot, service in (("fl0", "arm"), ("fl1", "arm")):
        cfg = _Cfg(robot_id=robot, health_period_s=0.2, zenoh=ZenohSettings(connect=[router_endpoint]))
        th = threading.Thread(target=run_service, args=(ServiceSpec(service, "t", _Cfg, run), cfg, stop))
        th.start()
        threads.append(th)
    try:
        for robot in ("fl0", "fl1"):
            wait_until(lambda r=robot: is_alive(client_session, r, "arm"), 20, f"{robot} alive")
        out = subprocess.run(
            [HARVEST, "status", "--fleet", "--json", "-e", router_endpoint, "--timeout", "1.5"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        text = subprocess.run(
            [HARVEST, "status", "--fleet", "-e", router_endpoint], capture_output=True, text=True, timeout=60
        )
    finally:
        stop.set()
        for th in threads:
            th.join(10)
    assert out.returncode == 0, out.stderr
    rows = {r["robot"]: r for r in json.loads(out.stdout)}
    for robot in ("fl0", "fl1"):
        assert rows[robot]["services"] == {"arm": "OK"} and rows[robot]["arm_mode"] == "IDLE"
        assert rows[robot]["harvester"]["state"] == "SCANNING" and rows[robot]["harvester"]["picked"] == 2
    assert text.returncode == 0 and "fl0" in text.stdout and "fl1" in text.stdout
    assert stream("harvester_progress").key("fl0") == "harvest/fl0/harvester/progress"
