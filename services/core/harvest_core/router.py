"""Routers that peer: endpoint validation and the settings of a router that joins other routers.

An orchard runs one router per robot PC and one on the edge box, joined over the field network
(docs/fleet.md). A router given ``--connect ENDPOINT`` (repeatable), or ``connect: { endpoints: [...] }`` in its
JSON5 file, dials those routers and keeps redialling them (``connect/retry``, harvest_core.session): what a
client publishes on one router reaches a subscriber on the other. Every endpoint is checked at start, so that
a typo is refused naming it instead of a router that waits for ever on an address that cannot exist.
"""

from __future__ import annotations

import json

import zenoh

from .errors import ConfigError
from .session import ZenohSettings, router_settings

# Protocols whose address is HOST:PORT; the others name a path or a device (unixsock-stream//tmp/x.sock).
HOST_PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
PATH_PROTOCOLS = ("unixsock-stream", "unixpipe", "vsock", "serial")


def endpoint_problem(endpoint: str, dialled: bool = True) -> str | None:
    """Why ``endpoint`` is not a usable Zenoh endpoint (None when it is). ``dialled``: one to connect to, whose
    port may not be 0 (a listen endpoint may ask the OS for a port)."""
    if not isinstance(endpoint, str) or not endpoint.strip():
        return "an empty endpoint"
    if endpoint != endpoint.strip() or any(c.isspace() for c in endpoint):
        return "contains white space"
    proto, sep, rest = endpoint.partition("/")
    if not sep:
        return "lacks a protocol (e.g. tcp/HOST:PORT)"
    proto = proto.lower()
    if proto not in HOST_PORT_PROTOCOLS + PATH_PROTOCOLS:
        return f"unknown protocol '{proto}' (one of {', '.join(HOST_PORT_PROTOCOLS + PATH_PROTOCOLS)})"
    address = rest.split("#")[0].split("?")[0]
    if not address:
        return "has no address after the protocol"
    if proto in PATH_PROTOCOLS:
        return None
    host, colon, port = address.rpartition(":")
    if not colon or not host:
        return "is not PROTOCOL/HOST:PORT"
    if host.startswith("[") != host.endswith("]"):
        return f"unbalanced brackets in host '{host}'"
    if ":" in host and not host.startswith("["):
        return f"an IPv6 host must be in brackets, e.g. {proto}/[{host}]:{port}"
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        return f"port '{port}' is not a number from 0 to 65535"
    if dialled and int(port) == 0:
        return "port 0 cannot be connected to"
    return None


def check_endpoints(endpoints: list[str], field: str, dialled: bool = True) -> list[str]:
    """``endpoints`` unchanged, or ConfigError naming ``field`` and the first bad endpoint."""
    for ep in endpoints:
        why = endpoint_problem(ep, dialled)
        if why:
            raise ConfigError(field, f"endpoint '{ep}' {why}")
    return list(endpoints)


def file_connect_endpoints(config_file: str) -> list[str]:
    """The ``connect/endpoints`` of a zenohd-format JSON5 file (a list, or one list per mode: the router's)."""
    try:
        eps = json.loads(zenoh.Config.from_file(config_file).get_json("connect/endpoints"))
    except Exception as exc:
        raise ConfigError("zenoh.config_file", f"{config_file}: {exc}") from exc
    if isinstance(eps, dict):
        eps = eps.get("router") or []
    return [str(e) for e in eps or []]


def peered_router_settings(
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    config_file: str = "",
    insecure: bool = False,
) -> ZenohSettings:
    """A router (``router_settings``) that also dials the routers at ``connect``; with none given, those of
    ``config_file``'s ``connect: { endpoints: [...] }``. Every endpoint (given, or in the file) is checked."""
    check_endpoints(list(listen or []), "router.listen", dialled=False)
    connect = check_endpoints(list(connect or []), "router.connect")
    if config_file:
        check_endpoints(file_connect_endpoints(config_file), f"{config_file}: connect.endpoints")
    settings = router_settings(listen, config_file, insecure=insecure)
    settings.connect = connect  # empty: the file's connect endpoints, if any, stay (build_config)
    return settings
