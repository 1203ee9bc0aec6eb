"""The Zenoh spine across real OS processes on loopback."""

from __future__ import annotations

import json
import queue
import sys
import threading
import time

import pytest

from harvest_core.keys import STREAMS
from harvest_core.pubsub import TypedPublisher, TypedSubscriber
from tests.conftest import HARVEST, spawn, subprocess_env
from tests.helpers import wait_alive
from tests.integration.samples import samples

pytestmark = pytest.mark.integration


@pytest.fixture
def echo_peer(router_endpoint, client_session):
    proc = spawn(sys.executable, "-m", "tests.integration.spine_echo", router_endpoint)
    try:
        wait_alive(client_session, "spine", "spine-echo", timeout=10.0)
        yield proc
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_every_message_type_crosses_two_processes(client_session, echo_peer):
    sent = samples()
    assert set(sent) == set(STREAMS), "samples() must cover every stream"
    subs = {
        name: TypedSubscriber(client_session, st.key("spine-echo"), st.message, st.delivery, capacity=8)
        for name, st in STREAMS.items()
    }
    pubs = {
        name: TypedPublisher(client_session, st.key("spine"), st.message, st.delivery) for name, st in STREAMS.items()
    }
    for name, msg in sent.items():
        # LATEST streams may drop under congestion by design: resend until one arrives (bounded).
        for _ in range(50):
            pubs[name].put(msg)
            got = subs[name].recv(timeout=0.2)
            if got is not None:
                break
        assert got is not None, f"{name} never came back"
        assert got.message == msg, f"{name} changed on the way"
        assert type(got.message) is STREAMS[name].message
    for s in subs.values():
        assert s.counters.malformed == 0


def test_malformed_payload_is_counted_and_next_valid_message_handled(client_session, echo_peer):
    from harvest.v1 import health_pb2

    st = STREAMS["joint_state"]
    key = st.key("spine")
    sub = TypedSubscriber(client_session, st.key("spine-echo"), st.message, st.delivery, capacity=8)
    # Garbage with the right encoding (does not parse) and valid bytes with a foreign encoding.
    from harvest_core.pubsub import encoding_for

    client_session.put(key, b"\xff\xff\xff\xff\x0f garbage", encoding=encoding_for(st.message))
    client_session.put(key, b"not even protobuf")
    msg = samples()["joint_state"]
    pub = TypedPublisher(client_session, key, st.message, st.delivery)
    got = None
    for _ in range(50):
        pub.put(msg)
        got = sub.recv(timeout=0.2)
        if got is not None:
            break
    assert got is not None and got.message == msg
    assert echo_peer.poll() is None, "the peer died on a malformed payload"
    replies = list(client_session.get("harvest/spine/spine-echo/health", timeout=2.0))
    health = health_pb2.Health.FromString(replies[0].ok.payload.to_bytes())
    stats = {s.key: s for s in health.streams}
    assert stats[key].malformed == 2
    assert stats[key].received >= 3


def test_status_sees_start_and_sigkill_within_one_second(router_endpoint, client_session):
    events: queue.Queue = queue.Queue()
    watcher = spawn(HARVEST, "status", "--watch", "--json", "--robot", "spine", "-e", router_endpoint)

    def pump() -> None:
        for line in watcher.stdout:
            line = line.strip()
            if line.startswith("{"):
                events.put((time.time(), json.loads(line)))

    threading.Thread(target=pump, daemon=True).start()
    try:
        _status_events(client_session, events, router_endpoint)
    finally:
        watcher.terminate()
        watcher.wait(timeout=5)


def _status_events(client_session, events, router_endpoint) -> None:
    # The watcher is ready once its own session exists: probe with a short-lived token.
    probe = client_session.liveliness().declare_token("harvest/spine/alive/probe")
    t, ev = events.get(timeout=15)
    assert ev["service"] == "probe" and ev["event"] == "+"
    probe.undeclare()
    events.get(timeout=5)

    service = spawn(sys.executable, "-m", "tests.integration.spine_echo", router_endpoint)
    try:
        started = None
        for line in service.stderr:  # run_service logs "starting" just before it opens its session
            if "starting spine-echo" in line:
                started = time.time()
                break
        assert started is not None
        t_up, ev = events.get(timeout=10)
        assert (ev["event"], ev["service"]) == ("+", "spine-echo")
        assert t_up - started < 1.0, f"listed {t_up - started:.2f} s after start"
        killed = time.time()
        service.kill()
        t_down, ev = events.get(timeout=10)
        assert (ev["event"], ev["service"]) == ("-", "spine-echo")
        assert t_down - killed < 1.0, f"dropped {t_down - killed:.2f} s after SIGKILL"
    finally:
        service.kill()
        service.wait(timeout=5)


def test_status_lists_live_service_with_health(router_endpoint, echo_peer):
    import subprocess

    out = subprocess.run(
        [HARVEST, "status", "--json", "--robot", "spine", "-e", router_endpoint],
        capture_output=True,
        text=True,
        timeout=30,
        env=subprocess_env(),
    )
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)
    assert [r["service"] for r in rows] == ["spine-echo"]
    assert rows[0]["state"] == "OK"
