"""A client rejoins a restarted router within about a second (Zenoh's own retry backs off to 4 s)."""

from __future__ import annotations

import threading
import time

import pytest

from harvest_core.session import ZenohSettings, open_session
from tests.helpers import free_port, wait_until

pytestmark = pytest.mark.integration
OUTAGE_S = 3.5  # Zenoh's default retries 1, 3, 7 s after the loss: the worst case for its backoff
REJOIN_WITHIN_S = 2.0  # after the router listens again; measured 0.3-1.3 s, 3.5 s with Zenoh's defaults


def test_a_client_rejoins_a_restarted_router_within_two_seconds():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(ZenohSettings(mode="router", connect=[], listen=[endpoint]))
    pub = open_session(ZenohSettings(connect=[endpoint]))
    sub = open_session(ZenohSettings(connect=[endpoint]))
    got: list[float] = []
    subscriber = sub.declare_subscriber("t/reconnect", lambda s: got.append(time.monotonic()))
    stop = threading.Event()

    def pump() -> None:
        while not stop.wait(0.01):
            pub.put("t/reconnect", b"x")

    pumper = threading.Thread(target=pump, daemon=True)
    pumper.start()
    try:
        wait_until(lambda: got, what="samples through the first router")
        router.close()
        time.sleep(OUTAGE_S)  # the outage itself is the drill, not a wait for a condition
        router = open_session(ZenohSettings(mode="router", connect=[], listen=[endpoint]))
        t_back = time.monotonic()
        wait_until(lambda: got and got[-1] > t_back, timeout=15, what="samples through the restarted router")
        rejoined_s = next(t for t in list(got) if t > t_back) - t_back
        assert rejoined_s < REJOIN_WITHIN_S, f"rejoined {rejoined_s:.2f} s after the router came back"
    finally:
        stop.set()
        pumper.join(5)
        subscriber.undeclare()
        for s in (pub, sub, router):
            s.close()
