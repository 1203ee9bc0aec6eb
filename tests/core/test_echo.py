"""`harvest echo` decodes and prints; bytes fields are shortened, nested repeated messages included."""

from __future__ import annotations

import json
import time

from harvest_core.commands import message_to_printable
from harvest_core.keys import stream
from harvest_core.pubsub import TypedPublisher
from tests.conftest import HARVEST, spawn
from tests.helpers import wait_matching
from tests.integration.samples import samples


def test_printable_shortens_bytes_in_nested_messages():
    d = message_to_printable(samples()["masks"])
    assert (
        d["instances"][0]["amodal_mask"]["data"].startswith("<")
        and "bytes>" in d["instances"][0]["amodal_mask"]["data"]
    )
    assert d["header"]["robot_id"] == "spine"
    assert message_to_printable(samples()["rgbd"])["rgb"] == f"<{64 * 48 * 3} bytes>"


def test_echo_prints_the_mask_stream_from_another_process(router_endpoint, client_session):
    st = stream("masks")
    proc = spawn(HARVEST, "echo", "masks", "--robot", "spine", "-n", "1", "--json", "-e", router_endpoint)
    pub = TypedPublisher(client_session, st.key("spine"), st.message, st.delivery)
    msg = samples()["masks"]
    wait_matching(client_session, st.key("spine"))  # the echo process has subscribed: one message is enough
    pub.put(msg)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    line = json.loads(out.strip().splitlines()[0])
    assert line["key"] == "harvest/spine/perception/masks"
    assert line["message"]["model_id"] == "gda-yolo11n"


def test_echo_health_hears_every_service_and_survives_a_closed_pipe(router_endpoint, client_session):
    """`harvest echo health` subscribed to health/wrist and waited for ever; `echo | head` printed a
    BrokenPipe traceback."""
    import shlex
    import subprocess
    import threading

    from harvest.v1 import health_pb2
    from harvest_core.keys import health_stream_key

    st = stream("health")
    pub = TypedPublisher(client_session, health_stream_key("spine", "localiser"), st.message, st.delivery)
    done = threading.Event()

    def publish() -> None:
        while not done.is_set():
            pub.put(health_pb2.Health(service="localiser", state=health_pb2.HEALTH_OK))
            time.sleep(0.1)  # a 10 Hz publisher

    t = threading.Thread(target=publish, daemon=True)
    t.start()
    cmd = f"{shlex.quote(str(HARVEST))} echo health --robot spine --json -e {router_endpoint} | head -n 1"
    try:
        proc = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, timeout=60)
    finally:
        done.set()
        t.join(5)
    assert proc.returncode == 0
    assert json.loads(proc.stdout.strip())["key"] == "harvest/spine/health/localiser"
    assert "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr, proc.stderr[-2000:]
