"""The simulator's joint stream keeps its rate while frames render, under the full stack on this machine.

Sim (5 frames/s with ground-truth masks), perception (the committed model), localiser and arm run as separate
processes, as in `harvest demo`; the simulator reports the largest wall gap between two joint states it
published, and a client measures the arrival gaps of ``arm/joint_state`` while frames keep arriving. Bounds: the
source gap under 3 control periods plus the worst scheduling
latency an idle probe thread sees over the same window (when other jobs oversubscribe the CPUs no thread is woken
sooner than that); the arrival p99 under the same bound; the worst gap the arm itself saw under half the 250 ms
deadman, and the worst arrival gap here under that plus this process's scheduling latency.
"""

from __future__ import annotations

import gc
import os
import subprocess
import threading
import time

import numpy as np
import pytest

from harvest_core.keys import stream
from harvest_core.launch import realtime_allowed
from tests.conftest import HARVEST, spawn
from tests.helpers import query_health, stop_processes, wait_alive

pytestmark = [pytest.mark.integration, pytest.mark.slow]

CONTROL_PERIOD_S = 0.010
DEADMAN_S = 0.250  # the arm's real-hardware default
WINDOW_S = 15.0
RT = realtime_allowed(10, "joint-stream test")


@pytest.fixture
def full_stack(router_endpoint, client_session, tmp_path):
    common = ["--connect", router_endpoint, "--robot", "gap"]
    sim_cmd = ("run", "sim", "--seed", "4", "--occlusion", "medium", "--set", "n_fruits=1", "--frame-rate", "5")
    # The robot side as the demo manifest runs it: sim and arm under the real-time policy where allowed
    rt = ["chrt", "--rr", "10"] if RT else []
    rt_sim = ["chrt", "--rr", "20"] if RT else []  # the robot's loop above its commander, as in the manifest
    logs = {n: open(tmp_path / f"{n}.log", "w+") for n in ("sim", "perception", "localiser", "arm")}
    out = {n: {"stdout": f, "stderr": subprocess.STDOUT} for n, f in logs.items()}  # files: a pipe could fill
    procs = {"sim": spawn(*rt_sim, HARVEST, *sim_cmd, "--gt-masks", *common, **out["sim"])}
    try:
        wait_alive(client_session, "gap", "sim", proc=procs["sim"])
        for name in ("perception", "localiser", "arm"):
            procs[name] = spawn(*(rt if name == "arm" else []), HARVEST, "run", name, *common, **out[name])
            wait_alive(client_session, "gap", name, proc=procs[name])
        yield procs, logs
    finally:
        stop_processes(procs.values())
        for f in logs.values():
            f.close()


def scheduling_latency(window_s: float, period_s: float = CONTROL_PERIOD_S) -> float:
    """Worst lateness (s) of a thread that sleeps one control period at a time for ``window_s``."""
    worst = 0.0
    end = time.monotonic() + window_s
    while time.monotonic() < end:
        t0 = time.monotonic()
        time.sleep(period_s)  # the sleep's overrun is what is measured
        worst = max(worst, time.monotonic() - t0 - period_s)
    return worst


def service_info(session, name: str) -> dict:
    h = query_health(session, "gap", name, timeout=5.0)
    return dict(h.info) if h is not None else {}


def pause_log(logs) -> str:
    """The simulator's own account of its pauses (it logs each over 100 ms with where the time went)."""
    logs["sim"].flush()
    logs["sim"].seek(0)
    return "\n".join(line for line in logs["sim"].read().splitlines() if "paused" in line or "garbage" in line)


def test_joint_stream_never_pauses_while_frames_render(client_session, full_stack):
    _procs, logs = full_stack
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
    publish_gap = service_info(client_session, "sim").get("joint_state_gap_max_ms", "?")
    arm_gap = service_info(client_session, "arm").get("joint_state_arrival_gap_max_ms", "?")
    print(
        f"joint states {len(t)} in {WINDOW_S:.0f} s ({len(t) / WINDOW_S:.1f}/s), frames {len(frames)}, "
        f"masks {len(masks)}; arrival gap median {1e3 * np.median(gaps):.1f} ms, p99 "
        f"{1e3 * np.percentile(gaps, 99):.1f} ms, p99.9 {1e3 * np.percentile(gaps, 99.9):.1f} ms, max "
        f"{1e3 * largest:.1f} ms; largest arrival gap at the arm since start {arm_gap} ms; largest publish gap in the sim since start {publish_gap} ms; scheduling "
        f"latency of a probe thread, worst {1e3 * latency:.1f} ms; load {os.getloadavg()[0]:.1f}"
    )
    # rendering is best effort (its process competes with every other job): under 3 busy loops beside the test it
    # ran at half the 5 frames/s; a quarter still means the stream was measured while frames rendered
    assert len(frames) >= 0.25 * 5 * WINDOW_S, f"only {len(frames)} frames rendered: the test measured no rendering"
    assert len(masks) >= 1, "perception published nothing: the stack was not under full load"
    assert len(t) >= 0.8 * 100 * WINDOW_S, f"{len(t)} joint states in {WINDOW_S} s: the stream is below 100 Hz"
    # A thread of this machine cannot be woken sooner than the OS schedules it: on a machine that other jobs
    # oversubscribe, the probe's worst lateness is added to the bound (the sim's own pauses are what is tested:
    # rendering on the physics thread paused it 50-500 ms).
    # The requirement is on the stream at its source: the simulator's own largest wall gap between two joint
    # states (rendering on the physics thread paused it 50-500 ms). At a subscriber in another process the
    # arrival gaps add that process's own scheduling and Zenoh's delivery: their p99 must meet the same bound,
    # and their worst must stay far inside the arm's 250 ms deadman.
    # Measured at load 3-5 with the render in a thread: source gap 28-31 ms, and 100-260 ms at the start of the
    # other services (the GIL shared with a descheduled render thread). With the render in its own process
    # (harvest_sim.frame_worker): 13-14 ms at load 1-3, so the bound is the goal of 3 control periods.
    bound = 3 * CONTROL_PERIOD_S + latency
    assert publish_gap != "?", "the simulator did not report its joint-stream gap"
    assert float(publish_gap) < 1e3 * bound, (
        f"the simulator paused its joint stream {publish_gap} ms (bound {1e3 * bound:.1f} ms: 3 control periods "
        f"+ {1e3 * latency:.1f} ms scheduling latency of an idle probe thread); the sim's log:\n{pause_log(logs)}"
    )
    assert np.percentile(gaps, 99) < bound, f"p99 arrival gap {1e3 * np.percentile(gaps, 99):.1f} ms"
    # The deadman is the arm's: its own worst arrival gap (the arm runs at the robot side's real-time priority
    # where allowed) must stay inside half of it. This test process is an ordinary one: its worst arrival gap
    # carries its own scheduling latency (measured 89 ms in CI at load 5), so the probe's latency is added.
    assert arm_gap != "?", "the arm did not report its joint-state arrival gap"
    arm_bound_ms = 500 * DEADMAN_S + (0.0 if RT else 1e3 * latency)
    assert float(arm_gap) < arm_bound_ms, f"the arm saw a joint-state gap of {arm_gap} ms (bound {arm_bound_ms:.0f} ms)"
    assert largest < 0.5 * DEADMAN_S + latency, (
        f"an arrival gap of {1e3 * largest:.1f} ms here, half the deadman + this process's scheduling latency is "
        f"{1e3 * (0.5 * DEADMAN_S + latency):.0f} ms"
    )
