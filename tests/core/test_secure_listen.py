"""Secure by default off loopback, and a payload limit in every session (issue 31, deliverables 6 and 7).

Before: `harvest router -l tcp/0.0.0.0:7447` (and `harvest launch --router-listen`, a service's `--listen`)
listened in clear for the whole network, and a router or peer given no endpoint listened on zenoh's default
tcp/[::]; zenoh reassembled messages up to 1 GiB.
"""

from __future__ import annotations

import json

import pytest

from harvest_core.cli import build_parser
from harvest_core.errors import ConfigError
from harvest_core.launch import Launcher, manifest_from_dict
from harvest_core.session import (
    MAX_MESSAGE_BYTES,
    MAX_MESSAGE_KEY,
    TLS_ACL_FILE,
    ZenohSettings,
    build_config,
    listen_endpoints,
    router_settings,
    settings_from_args,
)

REFUSED = ["tcp/0.0.0.0:7447", "tcp/192.168.1.20:7447", "tcp/[::]:7447", "udp/0.0.0.0:7447", "ws/10.0.0.2:8000"]
ACCEPTED = [
    "tcp/127.0.0.1:7447",
    "tcp/127.0.0.2:7447",
    "tcp/[::1]:7447",
    "tcp/localhost:7447",
    "tcp/127.0.0.1:7447#iface=lo",
    "unixsock-stream//tmp/harvest.sock",
]


@pytest.mark.parametrize("endpoint", REFUSED)
def test_a_plain_listen_off_loopback_is_refused_and_points_to_the_tls_file(endpoint):
    for settings in (
        ZenohSettings(mode="router", connect=[], listen=[endpoint]),
        ZenohSettings(mode="peer", connect=[], listen=[endpoint]),
        router_settings([endpoint]),
    ):
        with pytest.raises(ConfigError, match="zenoh.listen") as err:
            build_config(settings)
        assert endpoint in str(err.value) and TLS_ACL_FILE in str(err.value) and "--insecure" in str(err.value)


@pytest.mark.parametrize("endpoint", REFUSED)
def test_insecure_allows_it(endpoint):
    assert listen_endpoints(build_config(router_settings([endpoint], insecure=True))) == [endpoint]


@pytest.mark.parametrize("endpoint", ACCEPTED)
def test_loopback_and_local_endpoints_are_accepted(endpoint):
    assert listen_endpoints(build_config(router_settings([endpoint]))) == [endpoint]


@pytest.mark.parametrize("endpoint", ["tls/0.0.0.0:7448", "tls/[::]:7448", "quic/192.168.1.20:7448"])
def test_tls_off_loopback_is_accepted(endpoint):
    assert listen_endpoints(build_config(router_settings([endpoint]))) == [endpoint]


def test_the_deploy_files_plain_one_needs_insecure_the_tls_one_does_not():
    with pytest.raises(ConfigError, match="tcp/0.0.0.0:7447"):
        build_config(router_settings(config_file="deploy/zenoh/router.json5"))
    build_config(router_settings(config_file="deploy/zenoh/router.json5", insecure=True))
    assert listen_endpoints(build_config(router_settings(config_file=TLS_ACL_FILE))) == ["tls/0.0.0.0:7448"]


def test_a_listen_set_by_a_file_or_an_override_is_checked_too(tmp_path):
    f = tmp_path / "open.json5"
    f.write_text('{ mode: "peer", listen: { endpoints: { peer: ["tcp/0.0.0.0:7450"] } } }')
    with pytest.raises(ConfigError, match="tcp/0.0.0.0:7450"):
        build_config(ZenohSettings(config_file=str(f), connect=[]))
    with pytest.raises(ConfigError, match="tcp/0.0.0.0:7451"):
        build_config(ZenohSettings(overrides=['listen/endpoints=["tcp/0.0.0.0:7451"]']))


def test_routers_and_peers_given_no_endpoint_listen_on_loopback_not_on_every_interface():
    assert listen_endpoints(build_config(ZenohSettings(mode="router", connect=[]))) == ["tcp/127.0.0.1:7447"]
    assert listen_endpoints(build_config(ZenohSettings(mode="peer", connect=[]))) == ["tcp/127.0.0.1:0"]
    assert listen_endpoints(build_config(ZenohSettings())) == []  # a client listens on nothing


def test_the_flag_reaches_services_tools_router_and_launch():
    parser = build_parser()
    run = parser.parse_args(["run", "arm", "--mode", "peer", "--listen", "tcp/0.0.0.0:7447"])
    with pytest.raises(ConfigError, match="refusing to listen"):
        build_config(settings_from_args(run, ZenohSettings()))
    run = parser.parse_args(["run", "arm", "--mode", "peer", "--listen", "tcp/0.0.0.0:7447", "--insecure"])
    assert settings_from_args(run, ZenohSettings()).insecure
    router = parser.parse_args(["router", "-l", "tcp/0.0.0.0:7447", "--insecure"])
    assert router.insecure
    launch = parser.parse_args(["launch", "m.toml", "--router-listen", "tcp/0.0.0.0:7447", "--insecure"])
    assert launch.insecure
    for router_process in (False, True):
        tree = {"launch": {"router_listen": ["tcp/0.0.0.0:7447"], "router_process": router_process}, "process": []}
        with pytest.raises(ConfigError, match="refusing to listen"):
            Launcher(manifest_from_dict(tree)).start()


def test_every_session_limits_the_message_size_unless_the_file_says_otherwise(tmp_path):
    assert json.loads(build_config(ZenohSettings()).get_json(MAX_MESSAGE_KEY)) == MAX_MESSAGE_BYTES
    assert json.loads(build_config(router_settings()).get_json(MAX_MESSAGE_KEY)) == MAX_MESSAGE_BYTES
    f = tmp_path / "big.json5"
    f.write_text("{ transport: { link: { rx: { max_message_size: 67108864 } } } }")
    assert json.loads(build_config(ZenohSettings(config_file=str(f))).get_json(MAX_MESSAGE_KEY)) == 64 << 20
    flag = ZenohSettings(overrides=[f"{MAX_MESSAGE_KEY}=33554432"])
    assert json.loads(build_config(flag).get_json(MAX_MESSAGE_KEY)) == 32 << 20


@pytest.mark.parametrize("name", ["router.json5", "router-tls-acl.json5"])
def test_the_deploy_router_files_set_the_same_limit(name):
    from harvest_core.session import ZenohSettings as Z

    conf = build_config(Z(mode="router", connect=[], config_file=f"deploy/zenoh/{name}", insecure=True))
    assert json.loads(conf.get_json(MAX_MESSAGE_KEY)) == MAX_MESSAGE_BYTES
