"""Zenoh's connection errors in a user's words (harvest_core.zenoh_errors): no Rust source path, an unresolvable
host named as such, a first-join retry logged as a warning only once it persists."""

from __future__ import annotations

import logging

import pytest
import zenoh

from harvest_core.zenoh_errors import (
    PERSIST_ATTEMPTS,
    connect_failure,
    endpoint_host,
    retry_log_level,
    strip_source_paths,
    unresolvable_hosts,
)

SEEN = (  # as zenoh 1.x says it (harvest status --connect tcp/127.0.0.1:1)
    "Unable to connect to any of [Single(tcp/127.0.0.1:1)]!  at "
    "/root/.cargo/git/checkouts/zenoh-9c599d5ef3e0480e/cc83980/zenoh/src/net/runtime/orchestrator.rs:447."
)


def test_the_rust_source_path_is_stripped():
    assert strip_source_paths(SEEN) == "Unable to connect to any of tcp/127.0.0.1:1"
    assert strip_source_paths("bad key at C:\\cargo\\zenoh\\src\\key.rs:12:5.") == "bad key"
    assert strip_source_paths("plain words.") == "plain words."


def test_endpoint_hosts():
    assert endpoint_host("tcp/robot-host:7447") == "robot-host"
    assert endpoint_host("tls/[::1]:7447?iface=eth0") == "::1"
    assert endpoint_host("unixsock-stream/tmp/z") is None


def test_an_unresolvable_host_is_named():
    eps = ["tcp/no-such-host.invalid:7447", "tcp/127.0.0.1:7447", "tcp/localhost:7447"]
    assert unresolvable_hosts(eps) == ["no-such-host.invalid"]
    what, hint = connect_failure(eps, SEEN)
    assert what == "cannot resolve host no-such-host.invalid" and "IP address" in hint
    what, hint = connect_failure(["tcp/127.0.0.1:1"], SEEN)
    assert what == "Unable to connect to any of tcp/127.0.0.1:1" and hint is None


def test_real_zenoh_errors_lose_their_source_paths():
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", '["tcp/127.0.0.1:1"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/timeout_ms", "500")
    with pytest.raises(zenoh.ZError) as err:
        zenoh.open(conf)
    cleaned = strip_source_paths(str(err.value))
    assert ".rs:" not in cleaned and "/root/" not in cleaned and ".cargo" not in cleaned
    assert "tcp/127.0.0.1:1" in cleaned


def test_a_retry_is_a_warning_only_once_it_persists():
    assert retry_log_level(1) == logging.INFO  # the router a moment late: every `make demo`
    assert retry_log_level(3) == logging.INFO
    assert retry_log_level(PERSIST_ATTEMPTS) == logging.WARNING


def test_the_cli_prints_a_connection_error_without_the_rust_path(caplog):
    from harvest_core.cli import main

    assert main(["status", "--connect", "tcp/127.0.0.1:1"]) == 2
    err = caplog.text
    assert "cannot join the zenoh network" in err and ".rs:" not in err and ".cargo" not in err, err
    assert "Unable to connect to any of tcp/127.0.0.1:1. " in err


def test_open_session_names_an_unresolvable_host():
    """Before: "Unable to connect to any of [Single(tcp/no-such-host.invalid:7447)]! at /root/.cargo/..."."""
    from harvest_core.session import SessionError, ZenohSettings, open_session

    with pytest.raises(SessionError, match="cannot resolve host no-such-host.invalid") as info:
        open_session(ZenohSettings(connect=["tcp/no-such-host.invalid:7447"]), wait_s=0)
    assert ".rs:" not in str(info.value)
