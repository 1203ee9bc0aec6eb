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
