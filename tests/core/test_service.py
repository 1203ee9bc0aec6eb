from __future__ import annotations

import threading
from dataclasses import dataclass

from harvest.v1 import health_pb2
from harvest_core.config import ServiceConfig
from harvest_core.keys import alive_key
from harvest_core.service import ServiceSpec, run_service
from harvest_core.session import ZenohSettings
from tests.helpers import wait_until


@dataclass
class SlowConfig(ServiceConfig):
    pass


def _alive(session, key: str) -> bool:
    return any(r.ok is not None for r in session.liveliness().get(key, timeout=0.5))


def test_liveliness_means_ready(router_endpoint, client_session):
    """A service is listed alive only once it reports OK (its queryables exist), and not after it stops."""
    loading = threading.Event()
    go = threading.Event()

    def run(node, cfg):
        loading.set()
        go.wait(10)  # e.g. a simulator building its scene
        node.set_state(health_pb2.HEALTH_OK)
        node.stop_event.wait(10)

    cfg = SlowConfig(robot_id="svc", zenoh=ZenohSettings(connect=[router_endpoint]))
    stop = threading.Event()
    th = threading.Thread(target=run_service, args=(ServiceSpec("slow", "t", SlowConfig, run), cfg, stop))
    th.start()
    key = alive_key("svc", "slow")
    try:
        assert loading.wait(10)
        assert not _alive(client_session, key), "alive before it is ready"  # the query itself waits 0.5 s
        go.set()
        wait_until(lambda: _alive(client_session, key), 5.0, "the service alive once ready")
    finally:
        stop.set()
        go.set()
        th.join(10)
    assert not _alive(client_session, key)


def test_a_service_waits_for_a_late_router_and_logs_losing_and_regaining_it(caplog):
    """Boot order: the service started before its router exited at once; a lost link logged nothing."""
    import logging

    from harvest_core.session import open_session, router_settings
    from tests.helpers import free_port

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    ran = threading.Event()
    nodes = []

    def run(node, cfg):
        node.set_state(health_pb2.HEALTH_OK)
        nodes.append(node)
        ran.set()
        node.stop_event.wait(60)

    cfg = SlowConfig(robot_id="boot", health_period_s=0.2, zenoh=ZenohSettings(connect=[endpoint]))
    stop = threading.Event()
    caplog.set_level(logging.INFO, logger="harvest_core")
    th = threading.Thread(target=run_service, args=(ServiceSpec("late", "t", SlowConfig, run), cfg, stop))
    th.start()
    router = None
    try:
        wait_until(lambda: "no zenoh router" in caplog.text, 10.0, "the service to report it is waiting")
        assert th.is_alive() and not ran.is_set()
        router = open_session(router_settings([endpoint]))
        assert ran.wait(30), "the service did not start once its router came up"
        wait_until(lambda: nodes[0].info.get("router_link") == "up", 10.0, "the health loop to see the router")
        router.close()
        wait_until(lambda: "router link lost" in caplog.text, 20.0, "the lost link to be logged")
        router = open_session(router_settings([endpoint]))
        wait_until(lambda: "router link regained" in caplog.text, 30.0, "the regained link to be logged")
    finally:
        stop.set()
        th.join(15)
        if router is not None:
            router.close()
    assert not th.is_alive()


def test_harvest_streams_lists_publishers_subscribers_and_rates(router_endpoint, client_session):
    """There was no way to list the live streams or their rates (issue 17)."""
    import json
    import subprocess

    from harvest.v1 import camera_pb2
    from harvest_core.keys import stream
    from tests.conftest import HARVEST

    def run(node, cfg):
        pub = node.publisher("rgbd")
        node.subscriber("masks")
        node.set_state(health_pb2.HEALTH_OK)
        while not node.stop_event.wait(0.02):
            pub.put(camera_pb2.RgbdFrame(width=1, height=1))

    cfg = SlowConfig(robot_id="str", health_period_s=0.2, zenoh=ZenohSettings(connect=[router_endpoint]))
    stop = threading.Event()
    th = threading.Thread(target=run_service, args=(ServiceSpec("cam", "t", SlowConfig, run), cfg, stop))
    th.start()
    try:
        wait_until(lambda: _alive(client_session, alive_key("str", "cam")), 10.0, "the service alive")
        out = subprocess.run(
            [HARVEST, "streams", "--robot", "str", "--json", "-e", router_endpoint],
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        stop.set()
        th.join(10)
    assert out.returncode == 0, out.stderr
    table = json.loads(out.stdout)
    rgbd, masks = stream("rgbd").key("str"), stream("masks").key("str")
    assert "str/cam" in table[rgbd]["publishers"] and table[rgbd]["published"] > 0
    assert "str/cam" in table[masks]["subscribers"]
