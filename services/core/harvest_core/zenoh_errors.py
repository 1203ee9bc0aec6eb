"""Zenoh's errors in a user's words: no Rust source paths, an unresolvable host named as such, and a retry that
is logged as a warning only once it persists.

Zenoh's Python errors carry the Rust source location they were raised at (``... at
/root/.cargo/git/checkouts/zenoh-.../orchestrator.rs:447.``) and name endpoints as ``[Single(tcp/h:7447)]``;
neither tells a user anything. A host name that does not resolve reads as the same "Unable to connect" as a
router that is down. No Zenoh here: strings and the system resolver (``socket.getaddrinfo``).
"""

from __future__ import annotations

import ipaddress
import logging
import re
import socket
from collections.abc import Iterable

__all__ = [
    "PERSIST_ATTEMPTS",
    "PERSIST_S",
    "connect_failure",
    "endpoint_host",
    "retry_log_level",
    "strip_source_paths",
    "unresolvable_hosts",
]

# " at /root/.cargo/git/checkouts/zenoh-9c5.../zenoh/src/net/runtime/orchestrator.rs:447." (and Windows paths)
_SOURCE = re.compile(r"\s+at\s+(?:[A-Za-z]:)?[/\\]\S*?\.rs:\d+(?::\d+)?\.?")
_SINGLE = re.compile(r"\[?Single\(([^()]*)\)\]?")
# A retry of the first join is a boot-order race (the router starts a moment later) for this long; a warning after
PERSIST_S = 3.0
PERSIST_ATTEMPTS = 4  # attempt 4 comes after 0.5 + 1 + 2 = 3.5 s of waiting


def strip_source_paths(text: str) -> str:
    """``text`` without Zenoh's Rust source locations, its ``Single(...)`` endpoint wrappers and doubled dots."""
    text = _SOURCE.sub("", str(text))
    text = _SINGLE.sub(r"\1", text)
    text = re.sub(r"\.{2,}", ".", text)
    text = re.sub(r"!\s*\.", ".", text)
    return re.sub(r"\s{2,}", " ", text).strip().rstrip("!")  # "...any of tcp/h:7447!" ends a sentence of ours


def endpoint_host(endpoint: str) -> str | None:
    """The host of a ``proto/host:port[?...]`` endpoint (brackets off an IPv6 literal); None without one."""
    proto, sep, rest = endpoint.partition("/")
    if not sep or proto not in ("tcp", "tls", "udp", "quic", "ws"):
        return None
    host, colon, _port = rest.split("#")[0].split("?")[0].rpartition(":")
    if not colon or not host:
        return None
    return host.strip("[]")


def _is_literal(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


def unresolvable_hosts(endpoints: Iterable[str]) -> list[str]:
    """The host names among ``endpoints`` that the system resolver does not know (IP literals never are)."""
    bad: list[str] = []
    for e in endpoints:
        host = endpoint_host(e)
        if host is None or _is_literal(host) or host in bad:
            continue
        try:
            socket.getaddrinfo(host, None)
        except (socket.gaierror, UnicodeError):
            bad.append(host)
    return bad


def connect_failure(endpoints: Iterable[str], error: object) -> tuple[str, str | None]:
    """(what went wrong, a hint that replaces the generic one or None) for a failed join via ``endpoints``: an
    unresolvable host named as such, else Zenoh's message without its source paths."""
    endpoints = list(endpoints)
    bad = unresolvable_hosts(endpoints)
    if bad:
        names = ", ".join(bad)
        return (
            f"cannot resolve host {names}",
            "Check the name (a typo? is it in DNS or /etc/hosts on this machine?), or give the router's IP address",
        )
    return strip_source_paths(str(error)), None


def retry_log_level(attempt: int) -> int:
    """The level of the log line for failed join attempt ``attempt`` (1, 2, ...; open_session waits 0.5, 1, 2,
    4 s between them): INFO while it may be a boot-order race (a router that starts a moment after its clients,
    every `make demo`: a Python router process takes a second or two to listen), WARNING once it persists, from
    the attempt after :data:`PERSIST_S` of waiting."""
    return logging.WARNING if attempt >= PERSIST_ATTEMPTS else logging.INFO
