"""50 MiB payloads at a router and a perception process (issue 31, attack 8c): the deploy's message size limit
(``transport/link/rx/max_message_size``, harvest_core.session.MAX_MESSAGE_BYTES) drops them at the router, and
the resident memory of both returns within 25 % of its start.

Before (Zenoh's 1 GiB default): +94 to +163 MB stayed resident in the router and the perceptions. Set
``HARVEST_PAYLOAD_LIMIT=1073741823`` (1 GiB less a byte: a file value equal to Zenoh's default reads as unset) to run
the same test with that limit and see the numbers it logs.
"""

from __future__ import annotations

import logging
import os
import subprocess
import time

import pytest
import zenoh

from harvest.v1 import camera_pb2
from harvest_core.frames import encode_rgbd, intrinsics_msg
from harvest_core.keys import stream
from harvest_core.pubsub import encoding_for
from harvest_core.session import MAX_MESSAGE_BYTES, MAX_MESSAGE_KEY, ZenohSettings, open_session
from tests.conftest import HARVEST, subprocess_env
from tests.helpers import free_port, query_health, wait_alive, wait_until

pytestmark = [pytest.mark.integration, pytest.mark.slow]
log = logging.getLogger(__name__)

ROBOT = "payload"
PAYLOAD_BYTES = 50 << 20
PAYLOADS = 4
RSS_BOUND = 1.25  # of the start, after the payloads


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0


def steady_rss(pid: int, what: str) -> float:
    """RSS once three reads a second apart agree within 2 % (a service settles after its start)."""
    reads = [rss_mb(pid)]

    def settled() -> bool:
        reads.append(rss_mb(pid))
        last = reads[-3:]
        return len(last) == 3 and max(last) - min(last) <= 0.02 * min(last)

    wait_until(settled, timeout=60, poll=1.0, what=f"{what}'s memory settled")
    return reads[-1]


def _frame(seq: int, rgb_bytes: int | None = None) -> bytes:
    """A real 64x48 frame, or one whose rgb field is ``rgb_bytes`` long (the attack: 50 MiB)."""
    import numpy as np

    rgb = np.zeros((48, 64, 3), np.uint8)
    depth = np.full((48, 64), 800, np.uint16)
    msg = encode_rgbd(rgb, depth, intrinsics_msg(64, 48, 60.0, 60.0, 32.0, 24.0), time.time_ns(), seq, ROBOT)
    if rgb_bytes is not None:
        msg.rgb = bytes(rgb_bytes)
    return msg.SerializeToString()


def test_50_mib_payloads_are_dropped_and_memory_returns(tmp_path):
    limit = int(os.environ.get("HARVEST_PAYLOAD_LIMIT", MAX_MESSAGE_BYTES))
    zcfg = []
    if limit != MAX_MESSAGE_BYTES:  # the same key a deploy's JSON5 file sets
        (tmp_path / "limit.json5").write_text(f"{{ transport: {{ link: {{ rx: {{ max_message_size: {limit} }} }} }} }}")
        zcfg = ["--zenoh-config", str(tmp_path / "limit.json5")]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    logs = {n: open(tmp_path / f"{n}.log", "w") for n in ("router", "perception")}
    procs = {
        "router": subprocess.Popen([HARVEST, "router", "-l", endpoint, *zcfg], env=subprocess_env(),
                                   stdout=logs["router"], stderr=subprocess.STDOUT),
    }  # fmt: skip
    session = None
    try:
        # the attacker's session: not a harvest one, so Zenoh's own 1 GiB limit (its tx side does not cut)
        session = open_session(
            ZenohSettings(connect=[endpoint], overrides=[f"{MAX_MESSAGE_KEY}={1 << 30}"]), wait_s=30.0
        )
        procs["perception"] = subprocess.Popen(
            [HARVEST, "run", "perception", "--threads", "1", "--robot", ROBOT, "--connect", endpoint, *zcfg],
            env=subprocess_env(), stdout=logs["perception"], stderr=subprocess.STDOUT,
        )  # fmt: skip
        wait_alive(session, ROBOT, "perception", timeout=120.0, proc=procs["perception"])
        key = stream("rgbd").key(ROBOT, "wrist")
        # the attacker's publisher: the frame's encoding, and blocking (a dropping one sheds a 50 MiB put itself)
        pub = session.declare_publisher(
            key, encoding=encoding_for(camera_pb2.RgbdFrame), congestion_control=zenoh.CongestionControl.BLOCK
        )

        def counts() -> tuple[int, int]:
            h = query_health(session, ROBOT, "perception", timeout=5.0)
            st = next((s for s in (h.streams if h else []) if s.key == key), None)
            return (st.received, st.processed) if st is not None else (-1, -1)

        def received() -> int:
            return counts()[0]

        # real frames first, each segmented: the path works, and perception's model and buffers are warm
        for seq in range(1, 4):
            pub.put(_frame(seq))
            wait_until(lambda seq=seq: counts()[1] >= seq, timeout=120, what=f"real frame {seq} segmented")
        start = {n: steady_rss(p.pid, n) for n, p in procs.items()}
        peak = dict(start)
        before = received()
        big = _frame(10, PAYLOAD_BYTES)
        for _ in range(PAYLOADS):
            pub.put(big)
            peak = {n: max(peak[n], rss_mb(p.pid)) for n, p in procs.items()}
        del big
        pub.put(_frame(11))  # after the bombs, a real frame still passes: the link survives
        wait_until(lambda: received() >= before + 1, timeout=120, what="the real frame after the payloads")
        got_big = received() - before - 1
        end = {n: steady_rss(p.pid, n) for n, p in procs.items()}
        for n in procs:
            log.info(
                "%s RSS after %d x %d MiB (limit %d MiB): start %.0f MB, peak %.0f MB, end %.0f MB (%+.0f MB, %.0f %%)",
                n, PAYLOADS, PAYLOAD_BYTES >> 20, limit >> 20, start[n], peak[n], end[n], end[n] - start[n],
                100 * (end[n] / start[n] - 1),
            )  # fmt: skip
            print(
                f"{n}: start {start[n]:.0f} MB, peak {peak[n]:.0f} MB, end {end[n]:.0f} MB ({end[n] - start[n]:+.0f})"
            )
        print(f"oversized frames that reached perception: {got_big} of {PAYLOADS}")
        for n, p in procs.items():
            assert p.poll() is None, f"{n} exited {p.returncode}"
        if limit == MAX_MESSAGE_BYTES:
            assert got_big == 0, "a 50 MiB payload crossed the router"
            for n in procs:
                assert end[n] <= RSS_BOUND * start[n], f"{n}: {start[n]:.0f} -> {end[n]:.0f} MB"
    finally:
        if session is not None:
            session.close()
        for p in procs.values():
            p.terminate()
        for p in procs.values():
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
        for f in logs.values():
            f.close()
        for n in logs:
            text = (tmp_path / f"{n}.log").read_text(errors="replace")
            assert "Traceback" not in text, f"{n}: {text[-3000:]}"
