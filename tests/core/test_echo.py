"""`harvest echo` decodes and prints; bytes fields are shortened, nested repeated messages included."""

from __future__ import annotations

import json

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
