"""Introspection: `harvest topics`, `harvest hz`, `echo` of any contract key, and health states with reasons.

The statistics are pure functions fed made-up timestamps; one test runs the commands as processes against a
service and a raw publisher over a router on a free port."""

from __future__ import annotations

import ast
import json
import math
import sys
import threading
from dataclasses import dataclass

import pytest

from harvest.v1 import health_pb2, joint_pb2
from harvest_core.commands import (
    RawSample,
    echo_record,
    format_status,
    key_expression_for,
    live_services,
    status_rows,
    stream_table,
)
from harvest_core.config import ServiceConfig
from harvest_core.errors import HarvestError
from harvest_core.introspect import format_hz, format_topics, hz_report, topic_rows
from harvest_core.keys import STREAMS, stream, stream_for_key
from harvest_core.pubsub import encoding_for
from harvest_core.rates import HzMeter, TopicMeter, format_bandwidth, rate_stats
from harvest_core.service import ServiceNode, ServiceSpec, run_service
from harvest_core.session import ZenohSettings
from harvest_core.stats import default_reason
from tests.conftest import REPO, spawn
from tests.helpers import wait_until

# ---- rates -------------------------------------------------------------------------------------------


def test_rate_stats_of_irregular_arrivals():
    s = rate_stats([10.0, 10.1, 10.2, 10.35])
    assert s is not None
    assert s.mean_s == pytest.approx(0.35 / 3)
    assert s.rate_hz == pytest.approx(3 / 0.35)
    assert (s.min_s, s.max_s) == (pytest.approx(0.1), pytest.approx(0.15))
    gaps = [0.1, 0.1, 0.15]
    assert s.std_s == pytest.approx(math.sqrt(sum((g - 0.35 / 3) ** 2 for g in gaps) / 3))
    assert s.window == 4
    assert rate_stats([1.0]) is None and rate_stats([]) is None


def test_hz_meter_keeps_only_the_last_window():
    m = HzMeter(window=3)
    for t in (0.0, 1.0, 1.1, 1.2):  # the 1 s gap falls out of a three-arrival window
        m.arrive(t)
    s = m.stats()
    assert s is not None and s.rate_hz == pytest.approx(10.0) and s.window == 3
    assert m.total == 4


def test_topic_meter_rate_from_span_bandwidth_over_window():
    m = TopicMeter()
    for i in range(11):  # 10 Hz for 1 s, 100 bytes each, inside a 2 s window
        m.arrive("harvest/r/arm/joint_state", 100, 5.0 + 0.1 * i, "application/protobuf;harvest.v1.JointState")
    m.arrive("harvest/r/once", 40, 6.0)
    fast, once = m.summary(window_s=2.0)  # sorted by key
    assert fast.key == "harvest/r/arm/joint_state" and fast.messages == 11 and fast.bytes_total == 1100
    assert fast.rate_hz == pytest.approx(10.0)
    assert fast.bandwidth_bps == pytest.approx(550.0)
    assert once.rate_hz == pytest.approx(0.5) and once.bandwidth_bps == pytest.approx(20.0)
    with pytest.raises(ValueError):
        m.summary(0.0)


def test_format_bandwidth():
    assert format_bandwidth(512) == "512 B/s"
    assert format_bandwidth(27_600) == "27.6 kB/s"
    assert format_bandwidth(1_200_000) == "1.20 MB/s"
    assert format_bandwidth(2.5e9) == "2.50 GB/s"


def test_hz_report_lines():
    rep = hz_report("harvest/r/arm/joint_state", rate_stats([0.0, 0.01, 0.02]), 3)
    assert rep["rate_hz"] == pytest.approx(100.0)
    assert "average rate 100.000 Hz" in format_hz(rep) and "window 3" in format_hz(rep)
    assert "no new messages" in format_hz(hz_report("k", rate_stats([0.0, 0.01]), 0))
    assert "too few" in format_hz(hz_report("k", None, 1))


# ---- the registry, by key ----------------------------------------------------------------------------


def test_every_registry_key_maps_back_to_its_stream():
    for st in STREAMS.values():
        assert stream_for_key(st.key("somerobot", "cam2")) is st, st.name
    assert stream_for_key("harvest/r/perception/health") is None  # the health queryable, not a stream
    assert stream_for_key("harvest/r/camera/wrist/rgbd/extra") is None
    assert stream_for_key("other/r/arm/joint_state") is None


def test_stream_argument_is_a_name_or_a_key_expression():
    assert key_expression_for("rgbd", "r") == "harvest/r/camera/wrist/rgbd"
    assert key_expression_for("health") == "harvest/*/health/*"
    assert key_expression_for("harvest/*/arm/**") == "harvest/*/arm/**"
    with pytest.raises(HarvestError, match="neither a stream"):
        key_expression_for("jointstate")
    with pytest.raises(HarvestError, match="not a valid key expression"):
        key_expression_for("harvest//arm")


def test_echo_decodes_any_contract_key_by_the_registry_type():
    js = joint_pb2.JointState(position_rad=[0.1] * 7)
    enc = str(encoding_for(joint_pb2.JointState))
    rec = echo_record(RawSample("harvest/r/arm/joint_state", js.SerializeToString(), enc))
    assert rec["type"] == "harvest.v1.JointState" and rec["message"]["position_rad"] == [0.1] * 7
    unknown = echo_record(RawSample("harvest/r/extra/thing", b"\x01\x02", "zenoh/bytes"))
    assert unknown["type"] == "unknown" and "message" not in unknown and unknown["size_bytes"] == 2
    raw = echo_record(RawSample("harvest/r/arm/joint_state", b"\xff\x00", enc), raw=True)
    assert raw["payload_b64"] == "/wA=" and "message" not in raw
    # a JointState payload on the masks key: said, not crashed on
    bad = echo_record(RawSample("harvest/r/perception/masks", b"\xff\xff\xff", enc))
    assert "error" in bad and "message" not in bad


def test_topic_rows_take_type_from_the_registry_and_publishers_from_health():
    m = TopicMeter()
    m.arrive("harvest/r/arm/joint_state", 10, 0.0)
    m.arrive("harvest/r/arm/joint_state", 10, 0.1)
    m.arrive("harvest/r/extra/thing", 3, 0.0)
    h = health_pb2.Health(service="arm")
    h.streams.add(key="harvest/r/arm/joint_state", published=5, rate_hz=10.0)
    rows = topic_rows(m.summary(1.0), stream_table([("r/arm", h)]))
    js, extra = rows
    assert js["type"] == "harvest.v1.JointState" and js["stream"] == "joint_state"
    assert js["publishers"] == ["r/arm"] and js["rate_hz"] == pytest.approx(10.0)
    assert extra["type"] == "unknown" and extra["stream"] is None and extra["publishers"] == []
    table = format_topics(rows)
    assert "harvest.v1.JointState" in table and "unknown" in table and "r/arm" in table


# ---- health states carry their reason ----------------------------------------------------------------


def test_default_reason_names_the_streams_that_dropped():
    s = health_pb2.StreamStats(key="harvest/r/perception/masks", dropped=7, malformed=2)
    s.drop_reasons.update({"queue_full": 7, "malformed": 2})
    ok = health_pb2.StreamStats(key="harvest/r/arm/joint_state", received=100)
    reason = default_reason([ok, s])
    assert "harvest/r/perception/masks: 7 dropped, 2 malformed (queue_full 7, malformed 2)" in reason
    assert "joint_state" not in reason
    assert "no stream counted" in default_reason([ok])


def test_a_degraded_state_without_a_reason_reports_the_counters():
    node = ServiceNode("t", ServiceConfig(robot_id="r"), session=None)  # type: ignore[arg-type]
    node.counters_for("harvest/r/arm/command").on_dropped("queue_full")
    node.set_state(health_pb2.HEALTH_DEGRADED)
    assert "harvest/r/arm/command: 1 dropped" in node.health().detail
    node.set_state(health_pb2.HEALTH_ERROR, "  camera unplugged ")
    assert node.health().detail == "camera unplugged"
    node.set_state(health_pb2.HEALTH_OK)
    assert node.health().detail == ""


def test_status_shows_the_reason_even_from_a_service_that_sent_none():
    h = health_pb2.Health(service="old", state=health_pb2.HEALTH_DEGRADED)  # a service predating reasons
    h.streams.add(key="harvest/r/x", dropped=3).drop_reasons.update({"stale": 3})
    rows = status_rows([("r", "old", h), ("r", "fine", health_pb2.Health(state=health_pb2.HEALTH_OK))])
    by = {r["service"]: r for r in rows}
    assert by["old"]["state"] == "DEGRADED" and "harvest/r/x: 3 dropped" in by["old"]["reason"]
    assert by["fine"]["reason"] == ""
    assert "reason: no reason given; harvest/r/x" in format_status(rows)


def test_status_prints_the_latencies_of_perception_and_localiser():
    loc = health_pb2.Health(service="localiser", state=health_pb2.HEALTH_OK)
    loc.info.update({"frame_to_target_ms": "median 310, p95 420, max 515 (last 100)", "pending": "0"})
    per = health_pb2.Health(service="perception", state=health_pb2.HEALTH_OK)
    per.info.update({"latency_ms_mean_last100": "95.1", "inference_ms_mean_last100": "61.2", "model": "gda"})
    text = format_status(status_rows([("r", "localiser", loc), ("r", "perception", per)]))
    assert "latency: frame_to_target_ms median 310, p95 420, max 515 (last 100)" in text
    assert "latency: inference_ms_mean_last100 61.2  latency_ms_mean_last100 95.1" in text
    assert "pending" not in text and "model" not in text


_QUIET_STATES = {"HEALTH_OK", "HEALTH_STARTING", "HEALTH_STOPPING"}


def test_every_set_state_call_that_can_be_degraded_passes_a_reason():
    """Each `set_state(...)` in the services whose state is not plainly OK/STARTING/STOPPING names a reason."""
    calls = 0
    for path in sorted((REPO / "services").glob("*/harvest_*/**/*.py")):
        tree = ast.parse(path.read_text(), str(path))
        for node in ast.walk(tree):
            if not (isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "set_state"):
                continue
            calls += 1
            state = node.args[0] if node.args else next(k.value for k in node.keywords if k.arg == "state")
            if isinstance(state, ast.Attribute) and state.attr in _QUIET_STATES:
                continue
            has_reason = len(node.args) >= 2 or any(k.arg == "reason" for k in node.keywords)
            assert has_reason, f"{path.relative_to(REPO)}:{node.lineno} sets {ast.unparse(state)} without a reason"
    assert calls >= 5  # the walk found the services' call sites


# ---- the commands against a live service -------------------------------------------------------------


@dataclass
class _SrcConfig(ServiceConfig):
    pass


ROBOT = "intro"
EXTRA_KEY = f"harvest/{ROBOT}/extra/thing"  # outside the contract
EXTRA_BYTES = 100


def _source(node, _cfg) -> None:
    """Joint states and an unknown key at about 25 Hz each; DEGRADED with no reason once it drops one."""
    pub = node.publisher("joint_state")
    node.set_state(health_pb2.HEALTH_OK)
    node.counters_for(pub.key).on_dropped("test_drop")
    node.set_state(health_pb2.HEALTH_DEGRADED)
    msg = joint_pb2.JointState(position_rad=[0.5] * 7)
    while not node.stop_event.wait(0.04):
        pub.put(msg)
        node.session.put(EXTRA_KEY, b"x" * EXTRA_BYTES)


def _cli(*args: str):
    return spawn(sys.executable, "-m", "harvest_core", *args)


@pytest.mark.slow  # a live service in a subprocess (about 3.5 s)
def test_topics_hz_echo_and_status_against_a_live_service(router_endpoint, client_session):
    cfg = _SrcConfig(robot_id=ROBOT, health_period_s=0.5, zenoh=ZenohSettings(connect=[router_endpoint]))
    stop = threading.Event()
    th = threading.Thread(target=run_service, args=(ServiceSpec("jsrc", "t", _SrcConfig, _source), cfg, stop))
    th.start()
    js_key = stream("joint_state").key(ROBOT)
    try:
        # the commands' own start-up (imports, session) is slower than the service's on a loaded machine
        procs = {
            "topics": _cli("topics", "--robot", ROBOT, "--window", "2", "--json", "-e", router_endpoint),
            "hz": _cli("hz", "joint_state", "--robot", ROBOT, "--duration", "3", "--json", "-e", router_endpoint),
            "echo": _cli("echo", f"harvest/{ROBOT}/**", "-n", "40", "--json", "--timeout", "20", "-e", router_endpoint),
        }
        rows = wait_until(
            lambda: [r for r in status_rows(live_services(client_session, ROBOT, 1.0)) if r["state"] == "DEGRADED"],
            what="jsrc DEGRADED in harvest status",
        )
        assert rows[0]["service"] == "jsrc" and "test_drop 1" in rows[0]["reason"], rows
        out = {}
        for name, p in procs.items():
            stdout, stderr = p.communicate(timeout=60)
            assert p.returncode == 0, f"{name}: {stderr[-2000:]}"
            assert "Traceback" not in stderr, stderr[-2000:]
            out[name] = stdout
    finally:
        stop.set()
        th.join(10)

    topics = {r["key"]: r for r in json.loads(out["topics"])}
    js, extra = topics[js_key], topics[EXTRA_KEY]
    assert js["type"] == "harvest.v1.JointState" and js["publishers"] == [f"{ROBOT}/jsrc"]
    assert 5 < js["rate_hz"] < 40, js
    assert extra["type"] == "unknown" and extra["publishers"] == []
    assert extra["bytes"] == extra["messages"] * EXTRA_BYTES
    assert extra["bandwidth_Bps"] == pytest.approx(extra["bytes"] / 2.0, rel=0.3)
    assert topics[f"harvest/{ROBOT}/health/jsrc"]["type"] == "harvest.v1.Health"

    reports = [json.loads(line) for line in out["hz"].splitlines()]
    assert len(reports) >= 2 and all(r["key"] == js_key for r in reports)
    last = reports[-1]
    assert 5 < last["rate_hz"] < 40 and last["min_s"] <= 1 / last["rate_hz"] <= last["max_s"], last

    echoed = [json.loads(line) for line in out["echo"].splitlines()]
    assert len(echoed) == 40
    by_key = {e["key"]: e for e in echoed}
    assert by_key[js_key]["type"] == "harvest.v1.JointState" and by_key[js_key]["message"]["position_rad"] == [0.5] * 7
    assert by_key[EXTRA_KEY]["type"] == "unknown" and by_key[EXTRA_KEY]["size_bytes"] == EXTRA_BYTES


def test_the_core_commands_exist_without_entry_points():
    """`python -m harvest_core topics` works in a checkout whose installed entry points predate the command."""
    from harvest_core.cli import build_parser
    from harvest_core.introspect import _hz, _topics

    parser = build_parser()
    assert parser.parse_args(["topics"]).func is _topics
    assert parser.parse_args(["hz", "rgbd"]).func is _hz
