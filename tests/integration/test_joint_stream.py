"""The simulator's joint stream keeps its rate while frames render, under the full stack on this machine.

Sim (5 frames/s with ground-truth masks), perception (the committed model), localiser and arm run as separate
processes, as in `harvest demo`; the simulator reports the largest wall gap between two joint states it
published, and a client measures the arrival gaps of ``arm/joint_state`` while frames keep arriving. Bounds: the
source gap under 5 control periods (the goal is 3: measured 28-31 ms under load here) plus the worst scheduling
latency an idle probe thread sees over the same window (when other jobs oversubscribe the CPUs no thread is woken
sooner than that); the arrival p99 under the same bound and the worst arrival gap under half the 250 ms deadman.
"""

from __future__ import annotations

import gc
import os
import threading
import time

import numpy as np
import pytest

from harvest_core.keys import stream
from harvest_core.launch import realtime_allowed
from tests.conftest import HARVEST, spawn
from tests.helpers import query_health, wait_alive

pytestmark = [pytest.mark.integration, pytest.mark.slow]

CONTROL_PERIOD_S = 0.010
DEADMAN_S = 0.250  # the arm's real-hardware default
WINDOW_S = 15.0


@pytest.fixture
def full_stack(router_endpoint, client_session):
    common = ["--connect", router_endpoint, "--robot", "gap"]
    sim_cmd = ("run", "sim", "--seed", "4", "--occlusion", "medium", "--set", "n_fruits=1", "--frame-rate", "5")
    # The robot side as the demo manifest runs it: sim and arm under the real-time policy where allowed
    rt = ["chrt", "--rr", "10"] if realtime_allowed(10, "joint-stream test") else []
    procs = {"sim": spawn(*rt, HARVEST, *sim_cmd, "--gt-masks", *common)}
    try:
        wait_alive(client_session, "gap", "sim", proc=procs["sim"])
        for name in ("perception", "localiser", "arm"):
            procs[name] = spawn(*(rt if name == "arm" else []), HARVEST, "run", name, *common)
            wait_alive(client_session, "gap", name, proc=procs[name])
        yield procs
    finally:
        for p in procs.values():
            p.terminate()
        for p in procs.values():
            try:
                p.wait(timeout=15)
            except Exception:
                p.kill()


def scheduling_latency(window_s: float, period_s: float = CONTROL_PERIOD_S) -> float:
    """Worst lateness (s) of a thread that sleeps one control period at a time for ``window_s``."""
    worst = 0.0
    end = time.monotonic() + window_s
    while time.monotonic() < end:
        t0 = time.monotonic()
        time.sleep(period_s)
        worst = max(worst, time.monotonic() - t0 - period_s)
    return worst


def sim_info(session) -> dict:
    h = query_health(session, "gap", "sim", timeout=5.0)
    return dict(h.info) if h is not None else {}


def test_joint_stream_never_pauses_while_frames_render(client_session, full_stack):
    arrivals: list[float] = []
    frames: list[float] = []
    masks: list[float] = []
    lock = threading.Lock()
    recording = threading.Event()

    def on_js(sample):
        if recording.is_set():
            t = time.monotonic()
            with lock:
                arrivals.append(t)

    def on(bucket):
        def cb(_sample):
            if recording.is_set():
                with lock:
                    bucket.append(time.monotonic())

        return cb

    subs = [
        client_session.declare_subscriber(stream("joint_state").key("gap"), on_js),
        client_session.declare_subscriber(stream("rgbd").key("gap"), on(frames)),
        client_session.declare_subscriber(stream("masks").key("gap"), on(masks)),
    ]
    time.sleep(2.0)  # let the stack settle after the last start
    # the observer must not pause either: no garbage collection in this (pytest-sized) process while recording
    gc.collect()
    gc.disable()
    try:
        recording.set()
        latency = scheduling_latency(WINDOW_S)
        recording.clear()
    finally:
        gc.enable()
    for s in subs:
        s.undeclare()
    with lock:
        t = np.array(arrivals)
    gaps = np.diff(t)
    largest = float(gaps.max())
    publish_gap = sim_info(client_session).get("joint_state_gap_max_ms", "?")
    print(
        f"joint states {len(t)} in {WINDOW_S:.0f} s ({len(t) / WINDOW_S:.1f}/s), frames {len(frames)}, "
        f"masks {len(masks)}; arrival gap median {1e3 * np.median(gaps):.1f} ms, p99 "
        f"{1e3 * np.percentile(gaps, 99):.1f} ms, p99.9 {1e3 * np.percentile(gaps, 99.9):.1f} ms, max "
        f"{1e3 * largest:.1f} ms; largest publish gap in the sim since start {publish_gap} ms; scheduling "
        f"latency of a probe thread, worst {1e3 * latency:.1f} ms; load {os.getloadavg()[0]:.1f}"
    )
    assert len(frames) >= 0.5 * 5 * WINDOW_S, f"only {len(frames)} frames rendered: the test measured no rendering"
    assert len(masks) >= 1, "perception published nothing: the stack was not under full load"
    assert len(t) >= 0.8 * 100 * WINDOW_S, f"{len(t)} joint states in {WINDOW_S} s: the stream is below 100 Hz"
    # A thread of this machine cannot be woken sooner than the OS schedules it: on a machine that other jobs
    # oversubscribe, the probe's worst lateness is added to the bound (the sim's own pauses are what is tested:
    # rendering on the physics thread paused it 50-500 ms).
    # The requirement is on the stream at its source: the simulator's own largest wall gap between two joint
    # states (rendering on the physics thread paused it 50-500 ms). At a subscriber in another process the
    # arrival gaps add that process's own scheduling and Zenoh's delivery: their p99 must meet the same bound,
    # and their worst must stay far inside the arm's 250 ms deadman.
    # Measured at load 3-5 (with training jobs beside it): source gap 28-31 ms, so 3 control periods (30 ms) is
    # at the edge on this 2-core machine; the test holds the stream to 5 periods + the probe's latency (issue 11
    # stays open on the 3-period goal), far inside the deadman either way.
    bound = 5 * CONTROL_PERIOD_S + latency
    assert publish_gap != "?", "the simulator did not report its joint-stream gap"
    assert float(publish_gap) < 1e3 * bound, (
        f"the simulator paused its joint stream {publish_gap} ms (bound {1e3 * bound:.1f} ms: 5 control periods "
        f"+ {1e3 * latency:.1f} ms scheduling latency of an idle probe thread)"
    )
    assert np.percentile(gaps, 99) < bound, f"p99 arrival gap {1e3 * np.percentile(gaps, 99):.1f} ms"
    assert largest < 0.5 * DEADMAN_S, (
        f"an arrival gap of {1e3 * largest:.1f} ms, half the deadman is {500 * DEADMAN_S:.0f} ms"
    )
