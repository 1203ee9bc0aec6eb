"""The README's Python subscriber snippet ("Subscribing to the mask stream from another machine"), extracted from
README.md and run as written (the router's endpoint put in) against a router and a mask publisher: it prints a
line per frame and per instance; with nothing published it says so and exits 1 (it printed nothing, then failed
on ``None.message``)."""

from __future__ import annotations

import re
import subprocess
import sys
import threading

import numpy as np
import pytest

from harvest.v1 import perception_pb2
from harvest_core.keys import stream
from harvest_core.masks import encode_mask
from harvest_core.pubsub import TypedPublisher
from harvest_core.session import ZenohSettings, open_session
from tests.conftest import subprocess_env
from tests.helpers import REPO, free_port

SECTION = "## Subscribing to the mask stream from another machine"
PLACEHOLDER = "tcp/<robot-host>:7447"


def readme_snippet() -> str:
    text = (REPO / "README.md").read_text()
    section = text[text.index(SECTION) :]
    m = re.search(r"```python\n(.*?)```", section, re.S)
    assert m, "no python block in the README's subscriber section"
    assert PLACEHOLDER in m[1], "the snippet names the robot's router"
    return m[1]


def _masks(seq: int) -> perception_pb2.InstanceMasks:
    h, w = 48, 64
    msg = perception_pb2.InstanceMasks(image_width=w, image_height=h, model_id="gda-yolo11n", camera_id="wrist")
    msg.header.seq, msg.header.robot_id = seq, "panda0"
    for k, (x, y) in enumerate(((10, 10), (40, 20))):
        mask = np.zeros((h, w), bool)
        mask[y : y + 8, x : x + 6] = True
        inst = msg.instances.add(instance_id=k + 1, score=0.9 - 0.1 * k)
        inst.amodal_mask.CopyFrom(encode_mask(mask))
    return msg


@pytest.fixture
def router():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(ZenohSettings(mode="router", connect=[], listen=[endpoint])):
        yield endpoint


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], env=subprocess_env(), capture_output=True, text=True,
                          timeout=120)  # fmt: skip


def test_the_snippet_prints_each_frame_and_instance(router):
    st = stream("masks")
    stop = threading.Event()
    with open_session(ZenohSettings(connect=[router])) as s:
        pub = TypedPublisher(s, st.key("panda0"), st.message, st.delivery)

        def publish() -> None:
            seq = 0
            while not stop.wait(0.05):
                pub.put(_masks(seq))
                seq += 1

        t = threading.Thread(target=publish, daemon=True)
        t.start()
        try:
            r = _run(readme_snippet().replace(PLACEHOLDER, router))
        finally:
            stop.set()
            t.join()
            pub.close()
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    frames = [ln for ln in lines if ln.startswith("frame ")]
    assert len(frames) == 3 and all("(64x48, gda-yolo11n): 2 instances" in ln for ln in frames), r.stdout
    assert lines.count("  fruit 1: score 0.90, amodal mask 48 px") == 3, r.stdout
    assert lines.count("  fruit 2: score 0.80, amodal mask 48 px") == 3, r.stdout


@pytest.mark.slow  # waits out the snippet's timeout (about 5 s)
def test_with_nothing_published_the_snippet_says_so(router):
    r = _run(readme_snippet().replace(PLACEHOLDER, router))
    assert r.returncode == 1
    assert "no masks on harvest/panda0/perception/masks within 5 s: is perception running?" in r.stderr
    assert "Traceback" not in r.stderr and "AttributeError" not in r.stderr
