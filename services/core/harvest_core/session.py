"""Build a ``zenoh.Config`` from typed settings, the way every harvest process does it.

Order: an optional JSON5 file in zenohd's format (the overlay), then mode / endpoints / scouting from the
typed settings, then ``KEY=JSON5`` overrides. Multicast scouting is off by default: on a farm network the
endpoints are explicit, and on loopback tests it keeps peers from meeting strangers.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import logging
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import zenoh

from .errors import ConfigError, HarvestError
from .rules import Check, OneOf, check_fields
from .zenoh_errors import connect_failure, retry_log_level

log = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
# How often a session retries a lost router (or a peered router). Zenoh's own default backs off 1 s doubling to
# 4 s: a router back after a 3.5 s outage was rejoined 3.5 s after it listened again; with this, 1.3 s
# (docs/fault-table.md). The cost is one TCP connect a second while the router is down.
RECONNECT_RETRY = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}
MODES = ("peer", "client", "router")
ENDPOINTS = Check(lambda eps: all("/" in ep for ep in eps), "endpoints with a protocol (e.g. tcp/HOST:PORT)")

# Secure by default off loopback: a listen endpoint that anyone on the network can reach without TLS lets anyone
# there command the robot (arm/command, arm/estop, sim/reset), so it is refused unless asked for by name
# (``--insecure``, ``zenoh.insecure = true``). tls/ and quic/ (TLS 1.3) are encrypted; unix sockets, pipes and
# vsock are not network-reachable. A router that listens with nothing given listens on loopback (zenoh's own
# default is every interface: tcp/[::]:7447, and tcp/[::]:0 for a peer).
PLAIN_PROTOCOLS = ("tcp", "udp", "ws")
TLS_ACL_FILE = "deploy/zenoh/router-tls-acl.json5"
LOOPBACK_LISTEN = {"router": [DEFAULT_ENDPOINT], "peer": ["tcp/127.0.0.1:0"]}

# Payload limit: zenoh reassembles a fragmented message up to transport/link/rx/max_message_size bytes and drops
# a larger one (its default is 1 GiB: a 50 MiB put left +94 to +163 MB resident in the router and both
# perceptions). The largest harvest message is an RgbdFrame: 1920x1080 rgb8 + 16-bit depth is 10.4 MB raw; every
# other stream is small (deploy/README.md, "Payload limits"). Set per deploy in the router's JSON5 file and by
# every harvest session; raise it here (or with --zcfg) for a larger camera.
MAX_MESSAGE_BYTES = 16 << 20
MAX_MESSAGE_KEY = "transport/link/rx/max_message_size"

# A router may cut each client's (each face's) puts on the commanders' keys to this many per second
# (`harvest router --command-rate-limit HZ`, or `downsampling` in a router file: command_rate_limits() gives the
# entry). A commander sends a few commands per second; a flood (junk or real) from one client is then cut at the
# router before the arm's Python has to look at it, so an e-stop beside the flood is handled at once
# (docs/fault-table.md: acknowledgement medians 3-6 ms under a 188 000-message flood, 68-86 ms without). Per
# face: another client's commands pass untouched. The price, why it is not on by default: Zenoh's downsampling
# drops, it does not queue, so a second command from the same client within 1/HZ of the first (a STOP right
# after a HARVEST from one script) is dropped without a word.
COMMAND_RATE_LIMIT_HZ = 200.0
COMMAND_RATE_LIMITED_KEYS = ("command", "reset")
# arm/estop is limited too, far above any operator (a dropped ESTOP comes from a client whose earlier one, within
# the same millisecond, latched already): a flood on the e-stop key itself reaches the arm at this rate per client.
ESTOP_RATE_LIMIT_HZ = 1000.0


def command_rate_limits(hz: float = COMMAND_RATE_LIMIT_HZ) -> list[dict]:
    """The router config's ``downsampling`` entry that limits each client's commands to ``hz`` per second."""
    if not hz > 0:
        raise ConfigError("command_rate_limit", f"must be > 0 per second, got {hz}")
    rules = [{"key_expr": f"harvest/*/arm/{key}", "freq": float(hz)} for key in COMMAND_RATE_LIMITED_KEYS]
    rules.append({"key_expr": "harvest/*/arm/estop", "freq": max(ESTOP_RATE_LIMIT_HZ, float(hz))})
    return [{"id": "harvest-command-rate", "flows": ["ingress"], "messages": ["put"], "rules": rules}]


def command_rate_limit_override(hz: float = COMMAND_RATE_LIMIT_HZ) -> str:
    """The same as a ``KEY=JSON5`` override for :class:`ZenohSettings` (a router's session)."""
    return f"downsampling={json.dumps(command_rate_limits(hz))}"


@dataclass
class ZenohSettings:
    """Where and how a process joins the Zenoh network."""

    mode: Annotated[str, OneOf(MODES)] = "client"
    connect: Annotated[list[str], ENDPOINTS] = field(default_factory=lambda: [DEFAULT_ENDPOINT])
    listen: Annotated[list[str], ENDPOINTS] = field(default_factory=list)
    multicast_scouting: bool = False
    config_file: str = ""  # JSON5 overlay in zenohd's format
    # "KEY=JSON5", e.g. "transport/shared_memory/enabled=false"
    overrides: Annotated[list[str], Check(lambda ovs: all("=" in ov for ov in ovs), "KEY=JSON5 items")] = field(
        default_factory=list
    )
    # How long a client waits for its router at start (boot order: the router may come up later): 0 fails at
    # once (tools), < 0 waits for ever (services, see ServiceConfig), logging every attempt.
    connect_wait_s: float = 0.0
    # listen with plain TCP/UDP on a non-loopback address (a trusted network only; see PLAIN_PROTOCOLS)
    insecure: bool = False

    def __post_init__(self) -> None:
        check_fields(self, "zenoh.")  # the table's path in every service config
        if self.config_file and not Path(self.config_file).is_file():
            raise ConfigError("zenoh.config_file", f"no such file: {self.config_file}")


def build_config(settings: ZenohSettings) -> zenoh.Config:
    """The session config: the JSON5 file (if any), then our settings, then the KEY=JSON5 overrides.

    A value the file sets wins over our *built-in default* for it (mode, connect, listen, multicast scouting):
    a TLS router file's ``listen: tls/...`` must not be replaced by the default ``tcp/127.0.0.1:7447``. A value
    given explicitly (one that differs from the default: a flag, a TOML entry, an environment variable) wins
    over the file.
    """
    defaults = ZenohSettings()
    blank = zenoh.Config()
    if settings.config_file:
        try:
            conf = zenoh.Config.from_file(settings.config_file)
        except Exception as exc:  # zenoh raises ZError with the parser's message
            raise ConfigError("zenoh.config_file", f"{settings.config_file}: {exc}") from exc
    else:
        conf = zenoh.Config()

    def file_sets(key: str) -> bool:
        return bool(settings.config_file) and conf.get_json(key) != blank.get_json(key)

    def put(key: str, value, default) -> None:
        if value != default or not file_sets(key):
            conf.insert_json5(key, json.dumps(value))

    put("mode", settings.mode, defaults.mode)
    if settings.connect or not file_sets("connect/endpoints"):
        put("connect/endpoints", settings.connect, defaults.connect)
    if settings.listen:
        conf.insert_json5("listen/endpoints", json.dumps(settings.listen))
    elif not file_sets("listen/endpoints") and (mode := json.loads(conf.get_json("mode")) or "peer") in LOOPBACK_LISTEN:
        conf.insert_json5("listen/endpoints", json.dumps(LOOPBACK_LISTEN[mode]))
    put("scouting/multicast/enabled", settings.multicast_scouting, defaults.multicast_scouting)
    if not file_sets("connect/retry"):
        conf.insert_json5("connect/retry", json.dumps(RECONNECT_RETRY))
    if not file_sets(MAX_MESSAGE_KEY):  # (a file that sets Zenoh's own 1 GiB reads as unset: ours applies)
        conf.insert_json5(MAX_MESSAGE_KEY, str(MAX_MESSAGE_BYTES))
    for ov in settings.overrides:
        key, value = ov.split("=", 1)
        try:
            conf.insert_json5(key.strip(), value.strip())
        except Exception as exc:
            raise ConfigError("zenoh.overrides", f"'{ov}': {exc}") from exc
    if not settings.insecure:
        open_listens = [ep for ep in listen_endpoints(conf) if not private_endpoint(ep)]
        if open_listens:
            raise ConfigError("zenoh.listen", insecure_message(open_listens))
    return conf


def listen_endpoints(conf: zenoh.Config) -> list[str]:
    """The endpoints a session built from ``conf`` listens on (zenoh allows a list, or one list per mode)."""
    eps = json.loads(conf.get_json("listen/endpoints"))
    if isinstance(eps, dict):
        mode = json.loads(conf.get_json("mode")) or "peer"
        eps = eps.get(mode) or []
    return [str(e) for e in eps]


def loopback_host(host: str) -> bool:
    """Whether ``host`` (an address, ``[v6]``, or a name) reaches only this machine."""
    host = host.strip("[]").split("%")[0]
    if host.lower() == "localhost":
        return True
    try:
        addrs = [ipaddress.ip_address(host)]
    except ValueError:  # a name: loopback only if every address it resolves to is
        try:
            addrs = [ipaddress.ip_address(str(i[4][0]).split("%")[0]) for i in socket.getaddrinfo(host, None)]
        except (OSError, ValueError):
            return False
    mapped = [a.ipv4_mapped if isinstance(a, ipaddress.IPv6Address) and a.ipv4_mapped else a for a in addrs]
    return bool(mapped) and all(a.is_loopback for a in mapped)


def private_endpoint(endpoint: str) -> bool:
    """Whether listening on ``endpoint`` exposes nothing in clear to the network: TLS/QUIC, a loopback address, or
    no IP at all (unix socket, pipe, vsock)."""
    proto, _, rest = endpoint.partition("/")
    if proto.lower() not in PLAIN_PROTOCOLS:
        return True
    host = rest.split("#")[0].split("?")[0].rpartition(":")[0]
    return loopback_host(host)


def insecure_message(endpoints: list[str]) -> str:
    return (
        f"refusing to listen on {', '.join(endpoints)}: plain {endpoints[0].split('/')[0].upper()} off loopback "
        "lets anyone on the network command the robot. Listen with TLS and access control (the router file "
        f"{TLS_ACL_FILE}, certificates from deploy/certs/make-certs.sh; deploy/README.md), or on 127.0.0.1, or "
        "pass --insecure (zenoh.insecure = true) on a trusted network"
    )


def router_settings(listen: list[str] | None = None, config_file: str = "", insecure: bool = False) -> ZenohSettings:
    """A router that peers and clients on this machine connect to (``harvest router``, the demo).

    It listens on ``listen``, else on the config file's endpoints, else on ``DEFAULT_ENDPOINT``; plain TCP off
    loopback only with ``insecure``.
    """
    if not listen and config_file:
        blank = zenoh.Config().get_json("listen/endpoints")
        try:
            from_file = zenoh.Config.from_file(config_file).get_json("listen/endpoints")
        except Exception as exc:
            raise ConfigError("zenoh.config_file", f"{config_file}: {exc}") from exc
        if from_file != blank:
            return ZenohSettings(mode="router", connect=[], listen=[], config_file=config_file, insecure=insecure)
    return ZenohSettings(
        mode="router", connect=[], listen=listen or [DEFAULT_ENDPOINT], config_file=config_file, insecure=insecure
    )


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("zenoh")
    g.add_argument("--mode", choices=MODES, help="zenoh session mode (default: client)")
    g.add_argument(
        "-e",
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"endpoint to connect to (default {DEFAULT_ENDPOINT})",
    )
    g.add_argument("-l", "--listen", action="append", metavar="ENDPOINT", help="endpoint to listen on")
    g.add_argument("--multicast-scouting", action="store_true", default=None, help="enable multicast scouting")
    g.add_argument("--zenoh-config", metavar="FILE", help="JSON5 zenoh config overlay (zenohd format)")
    g.add_argument("--zcfg", action="append", metavar="KEY=JSON5", help="zenoh config override, repeatable")
    g.add_argument(
        "--insecure",
        action="store_true",
        default=None,
        help=f"allow a plain TCP/UDP listen endpoint off loopback (a trusted network only; else TLS: {TLS_ACL_FILE})",
    )


def settings_from_args(args: argparse.Namespace, base: ZenohSettings | None = None) -> ZenohSettings:
    s = base or ZenohSettings()
    return ZenohSettings(
        mode=args.mode or s.mode,
        connect=args.connect if args.connect is not None else list(s.connect),
        listen=args.listen if args.listen is not None else list(s.listen),
        multicast_scouting=bool(args.multicast_scouting)
        if args.multicast_scouting is not None
        else s.multicast_scouting,
        config_file=args.zenoh_config or s.config_file,
        overrides=list(s.overrides) + list(args.zcfg or []),
        insecure=bool(getattr(args, "insecure", None)) or s.insecure,
    )


class SessionError(HarvestError):
    """The Zenoh session could not be opened (no router reachable in client mode, bad TLS, ...)."""


def listening(endpoint: str, timeout_s: float = 0.3) -> bool | None:
    """Whether something accepts a TCP connection at a ``tcp/`` or ``tls/`` endpoint (None: cannot tell)."""
    proto, _, rest = endpoint.partition("/")
    host, sep, port = rest.split("#")[0].split("?")[0].rpartition(":")
    if proto not in ("tcp", "tls") or not sep or not port.isdigit():
        return None
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            return True
    except OSError:
        return False


def refusal(settings: ZenohSettings) -> str | None:
    """Why a client could not join when something listens at its endpoints (None: nothing does, the router is
    not up). Zenoh says only "Unable to connect" in both cases; a TLS misconfiguration waits in vain."""
    answering = [e for e in settings.connect if listening(e)]
    if not answering:
        return None
    hint = (
        "check the TLS certificates (root_ca_certificate, connect_certificate / connect_private_key, "
        "enable_mtls) against the router's CA, and the router's log"
        if any(e.startswith("tls/") for e in answering)
        else "is it a zenoh router, and does it expect tls/ instead of tcp/? see the router's log"
    )
    return f"{', '.join(answering)} accepts connections but refuses the zenoh session: {hint}"


def open_session(
    settings: ZenohSettings, stop: threading.Event | None = None, wait_s: float | None = None
) -> zenoh.Session:
    """Open the session; while no router answers, retry for ``wait_s`` (default ``settings.connect_wait_s``;
    for ever when < 0), logging each attempt, so that a service may start before its router (boot order)."""
    conf = build_config(settings)
    where = ", ".join(settings.connect) or "(no connect endpoints)"
    wait_s = settings.connect_wait_s if wait_s is None else wait_s
    deadline = None if wait_s < 0 else time.monotonic() + wait_s
    delay, attempt = 0.5, 0
    while True:
        attempt += 1
        try:
            session = zenoh.open(conf)
            if attempt > 1:
                log.info("joined the zenoh network via %s after %d attempts", where, attempt)
            return session
        except zenoh.ZError as exc:
            left = None if deadline is None else deadline - time.monotonic()
            why = refusal(settings) if settings.mode == "client" else None
            if (left is not None and left <= 0) or (stop is not None and stop.is_set()):
                what, name_hint = connect_failure(settings.connect, exc)
                hint = why or name_hint or "Is a router running there (`harvest router`)?"
                raise SessionError(
                    f"cannot join the zenoh network as {settings.mode} via {where}: {what}. {hint}"
                ) from exc
            if why:
                log.warning("cannot join via %s (attempt %d): %s; retrying in %.1f s", where, attempt, why, delay)
            else:
                log.log(
                    retry_log_level(attempt),
                    "no zenoh router at %s yet (attempt %d): retrying in %.1f s",
                    where,
                    attempt,
                    delay,
                )
            wait = delay if left is None else min(delay, max(left, 0.0))
            if stop is not None:
                stop.wait(wait)
            else:
                time.sleep(wait)
            delay = min(delay * 2, 5.0)
