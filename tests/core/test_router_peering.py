"""Routers that peer (issue 36): `harvest router --connect ENDPOINT` (repeatable) and `connect` in its JSON5 file.

Before: `harvest router` had no --connect (argparse refused it) and a router file's connect endpoints were
never checked. Now a malformed endpoint is refused at start naming it, and two routers joined on loopback carry
a publisher's samples on one to a subscriber on the other.
"""

from __future__ import annotations

import json
import subprocess

import pytest

from harvest_core.cli import build_parser
from harvest_core.errors import ConfigError
from harvest_core.router import check_endpoints, endpoint_problem, peered_router_settings
from harvest_core.session import ZenohSettings, build_config, open_session
from tests.conftest import HARVEST, spawn
from tests.helpers import free_port, stop_processes, wait_until

GOOD = [
    "tcp/127.0.0.1:7447",
    "tls/edge-box.local:7448",
    "tcp/[::1]:7447",
    "quic/10.0.0.2:7449",
    "tcp/robot-pc:7447#iface=eth0",
    "unixsock-stream//tmp/harvest.sock",
]
BAD = {
    "127.0.0.1:7447": "lacks a protocol",
    "tcp/127.0.0.1": "HOST:PORT",
    "tcp/127.0.0.1:74x7": "port '74x7'",
    "tcp/127.0.0.1:70000": "port '70000'",
    "tcp/127.0.0.1:0": "port 0",
    "tpc/127.0.0.1:7447": "unknown protocol 'tpc'",
    "tcp/::1:7447": "IPv6",
    "tcp/ 127.0.0.1:7447": "white space",
    "tcp/:7447": "HOST:PORT",
    "": "empty",
}


@pytest.mark.parametrize("endpoint", GOOD)
def test_well_formed_endpoints_pass(endpoint):
    assert endpoint_problem(endpoint) is None
    assert check_endpoints([endpoint], "router.connect") == [endpoint]


@pytest.mark.parametrize(("endpoint", "why"), sorted(BAD.items()))
def test_a_malformed_endpoint_is_refused_naming_it(endpoint, why):
    with pytest.raises(ConfigError, match="router.connect") as err:
        peered_router_settings(connect=["tcp/127.0.0.1:7447", endpoint])
    assert f"'{endpoint}'" in str(err.value) and why in str(err.value)


def test_a_listen_endpoint_may_ask_for_port_zero_but_not_a_connect_one():
    assert endpoint_problem("tcp/127.0.0.1:0", dialled=False) is None
    assert "port 0" in endpoint_problem("tcp/127.0.0.1:0")


def test_connect_is_repeatable_on_the_command_line_and_goes_into_the_router_config():
    args = build_parser().parse_args(["router", "-e", "tcp/127.0.0.1:7450", "--connect", "tcp/127.0.0.1:7451"])
    assert args.connect == ["tcp/127.0.0.1:7450", "tcp/127.0.0.1:7451"]
    settings = peered_router_settings(args.listen, args.connect)
    assert settings.mode == "router" and settings.connect == args.connect
    conf = build_config(settings)
    assert json.loads(conf.get_json("connect/endpoints")) == args.connect
    assert json.loads(conf.get_json("mode")) == "router"


def test_without_connect_a_router_dials_nobody():
    assert json.loads(build_config(peered_router_settings()).get_json("connect/endpoints")) == []


def test_the_json5_files_connect_endpoints_are_kept_and_checked(tmp_path):
    good = tmp_path / "edge.json5"
    good.write_text('{ mode: "router", connect: { endpoints: ["tcp/127.0.0.1:7460", "tcp/127.0.0.1:7461"] } }')
    settings = peered_router_settings(config_file=str(good))
    assert json.loads(build_config(settings).get_json("connect/endpoints")) == [
        "tcp/127.0.0.1:7460",
        "tcp/127.0.0.1:7461",
    ]
    # a --connect given wins over the file's
    over = peered_router_settings(connect=["tcp/127.0.0.1:7470"], config_file=str(good))
    assert json.loads(build_config(over).get_json("connect/endpoints")) == ["tcp/127.0.0.1:7470"]
    bad = tmp_path / "bad.json5"
    bad.write_text('{ mode: "router", connect: { endpoints: ["tcp/edge-box:port"] } }')
    with pytest.raises(ConfigError, match="connect.endpoints") as err:
        peered_router_settings(config_file=str(bad))
    assert "'tcp/edge-box:port'" in str(err.value) and str(bad) in str(err.value)


def test_harvest_router_with_a_bad_connect_exits_at_once_naming_it():
    proc = subprocess.run(
        [HARVEST, "router", "-l", f"tcp/127.0.0.1:{free_port()}", "--connect", "tcp/edge-box:77447"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "tcp/edge-box:77447" in proc.stderr and "router.connect" in proc.stderr


@pytest.mark.integration
def test_two_routers_joined_on_loopback_carry_a_publisher_on_one_to_a_subscriber_on_the_other():
    a, b = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    # B dials A: the edge box's router connecting to a robot PC's (either direction works)
    procs = [spawn(HARVEST, "router", "-l", a), spawn(HARVEST, "router", "-l", b, "--connect", a)]
    sessions = []
    try:
        pub_side = open_session(ZenohSettings(connect=[a]), wait_s=30)
        sub_side = open_session(ZenohSettings(connect=[b]), wait_s=30)
        sessions = [pub_side, sub_side]
        got: list[bytes] = []
        sub = sub_side.declare_subscriber("harvest/panda1/peering/probe", lambda s: got.append(s.payload.to_bytes()))
        pub = pub_side.declare_publisher("harvest/panda1/peering/probe")
        wait_until(lambda: pub.matching_status.matching, 30, "the subscriber on the other router", proc=procs[1])
        n = 0

        def sent_and_got() -> bool:
            nonlocal n
            n += 1
            pub.put(b"sample %d" % n)
            return bool(got)

        wait_until(sent_and_got, 30, "a sample across the two routers", poll=0.1)
        assert got[0].startswith(b"sample ")
        sub.undeclare()
        pub.undeclare()
    finally:
        for s in sessions:
            s.close()
        stop_processes(procs)
