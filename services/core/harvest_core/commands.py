"""Core subcommands: ``harvest router``, ``harvest status``, ``harvest echo``."""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
import time
from typing import Any

import zenoh

from .keys import DEFAULT_CAMERA, STREAMS, alive_pattern, health_key, robot_and_service_from_alive
from .session import (
    DEFAULT_ENDPOINT,
    ZenohSettings,
    add_zenoh_arguments,
    open_session,
    router_settings,
    settings_from_args,
)

log = logging.getLogger("harvest")


def stop_on_signals() -> threading.Event:
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    return stop


# ---- router ------------------------------------------------------------------------------------------
def register_router(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "router",
        help="run a Zenoh router on this machine",
        description="Run a Zenoh router that the services on this machine (or the network) connect to. "
        f"Listens on {DEFAULT_ENDPOINT} unless -l is given. Use deploy/zenoh/*.json5 for TLS/ACL.",
    )
    p.add_argument("-l", "--listen", action="append", metavar="ENDPOINT", help="endpoint to listen on, repeatable")
    p.add_argument("--zenoh-config", metavar="FILE", help="JSON5 zenohd-format config (TLS, ACL, ...)")
    p.set_defaults(func=_router)


def _router(args: argparse.Namespace) -> int:
    settings = router_settings(args.listen, args.zenoh_config or "")
    stop = stop_on_signals()
    with open_session(settings) as session:
        where = ", ".join(settings.listen) or f"the endpoints of {settings.config_file}"
        log.info("zenoh router %s listening on %s", session.info.zid(), where)
        while not stop.wait(0.5):
            pass
    return 0


# ---- status ------------------------------------------------------------------------------------------
def register_status(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "status",
        help="list live services (liveliness) with their health",
        description="List the services alive on the network (from their liveliness tokens) and their health. "
        "With --watch, print a line each time a service appears (+) or disappears (-).",
    )
    p.add_argument("--robot", default="*", help="robot id filter (default: all)")
    p.add_argument("--watch", action="store_true", help="follow appearances and disappearances until Ctrl-C")
    p.add_argument("--timeout", type=float, default=1.0, help="seconds to wait for replies (default 1.0)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    add_zenoh_arguments(p)
    p.set_defaults(func=_status)


def _live_services(session, robot_pattern: str, timeout: float) -> list[tuple[str, str, Any]]:
    """(robot, service, Health or None) of every service whose liveliness token is up."""
    out = []
    for reply in session.liveliness().get(alive_pattern(robot_pattern), timeout=timeout):
        if reply.ok is None:
            continue
        robot, service = robot_and_service_from_alive(str(reply.ok.key_expr))
        out.append((robot, service, _health_of(session, robot, service, timeout)))
    return out


def live_publishers(session, timeout: float = 1.0, exclude_pid: int | None = None) -> dict[str, list[str]]:
    """key -> the live services ("robot/service") whose health says they publish it (``exclude_pid``: not us)."""
    healths = [
        (f"{r}/{s}", h)
        for r, s, h in _live_services(session, "*", timeout)
        if h is not None and (exclude_pid is None or h.pid != exclude_pid)
    ]
    return {key: sorted(row["publishers"]) for key, row in stream_table(healths).items() if row["publishers"]}


def _health_of(session, robot: str, service: str, timeout: float):
    from harvest.v1 import health_pb2

    for reply in session.get(health_key(robot, service), timeout=timeout):
        if reply.ok is not None:
            try:
                return health_pb2.Health.FromString(reply.ok.payload.to_bytes())
            except Exception:
                return None
    return None


def _status(args: argparse.Namespace) -> int:
    from harvest.v1 import health_pb2

    settings = settings_from_args(args, ZenohSettings())
    with open_session(settings) as session:
        if args.watch:
            stop = stop_on_signals()

            def on_change(sample) -> None:
                robot, service = robot_and_service_from_alive(sample.key_expr)
                sign = "+" if sample.kind == zenoh.SampleKind.PUT else "-"
                line = {"event": sign, "robot": robot, "service": service, "t": time.time()}
                print(json.dumps(line) if args.json else f"{sign} {robot}/{service}", flush=True)

            sub = session.liveliness().declare_subscriber(alive_pattern(args.robot), on_change, history=True)
            while not stop.wait(0.2):
                pass
            sub.undeclare()
            return 0
        rows: list[dict[str, Any]] = []
        for robot, service, h in _live_services(session, args.robot, args.timeout):
            rows.append(
                {
                    "robot": robot,
                    "service": service,
                    "state": health_pb2.HealthState.Name(h.state).removeprefix("HEALTH_") if h else "?",
                    "uptime_s": round(h.uptime_s, 1) if h else None,
                    "host": h.hostname if h else "",
                    "pid": h.pid if h else None,
                    "streams": {
                        s.key: {
                            "received": s.received,
                            "published": s.published,
                            "malformed": s.malformed,
                            "dropped": s.dropped,
                            "rate_hz": round(s.rate_hz, 1),
                        }
                        for s in h.streams
                    }
                    if h
                    else {},
                }
            )
        rows.sort(key=lambda r: (r["robot"], r["service"]))
        if args.json:
            print(json.dumps(rows, indent=2))
        elif not rows:
            print("no live services")
        else:
            for r in rows:
                print(
                    f"{r['robot']}/{r['service']:<12} {r['state']:<9} up {r['uptime_s']}s  {r['host']} pid {r['pid']}"
                )
                for key, s in r["streams"].items():
                    print(
                        f"    {key:<40} rx {s['received']:>7} tx {s['published']:>7} bad {s['malformed']:>4} "
                        f"drop {s['dropped']:>5} {s['rate_hz']:>6} Hz"
                    )
    return 0


# ---- streams -----------------------------------------------------------------------------------------
def register_streams(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "streams",
        help="list the live streams: who publishes and who subscribes each key, and at what rate",
        description="Ask every live service for its health and list each Zenoh key it publishes or subscribes, "
        "with the publishers, the subscribers, the message rate each reports, and what was dropped.",
    )
    p.add_argument("--robot", default="*", help="robot id filter (default: all)")
    p.add_argument("--timeout", type=float, default=1.0, help="seconds to wait for replies (default 1.0)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    add_zenoh_arguments(p)
    p.set_defaults(func=_streams)


def stream_table(healths: list[tuple[str, Any]]) -> dict[str, dict[str, Any]]:
    """key -> publishers / subscribers (service: rate Hz), received / published / dropped / malformed totals."""
    table: dict[str, dict[str, Any]] = {}
    for service, h in healths:
        for st in h.streams:
            row = table.setdefault(
                st.key,
                {"publishers": {}, "subscribers": {}, "published": 0, "received": 0, "dropped": 0, "malformed": 0},
            )
            side = "publishers" if st.published else "subscribers"
            row[side][service] = round(st.rate_hz, 1)
            for k in ("published", "received", "dropped", "malformed"):
                row[k] += getattr(st, k)
    return dict(sorted(table.items()))


def _streams(args: argparse.Namespace) -> int:
    settings = settings_from_args(args, ZenohSettings())
    with open_session(settings) as session:
        healths = [(f"{r}/{s}", h) for r, s, h in _live_services(session, args.robot, args.timeout) if h is not None]
    table = stream_table(healths)
    if args.json:
        print(json.dumps(table, indent=2))
    elif not table:
        print("no live streams")
    else:
        for key, r in table.items():
            pubs = ", ".join(f"{s} {hz} Hz" for s, hz in r["publishers"].items()) or "-"
            subs = ", ".join(f"{s} {hz} Hz" for s, hz in r["subscribers"].items()) or "-"
            print(f"{key}\n    pub: {pubs}\n    sub: {subs}\n    dropped {r['dropped']}, malformed {r['malformed']}")
    return 0


# ---- echo --------------------------------------------------------------------------------------------
def register_echo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "echo",
        help="print decoded messages of a stream as they arrive",
        description="Subscribe to a harvest stream and print each decoded message (bytes fields shown as their "
        "length unless --full). Streams: "
        + ", ".join(f"{s.name} ({s.message.DESCRIPTOR.name})" for s in STREAMS.values()),
    )
    p.add_argument("stream", choices=sorted(STREAMS), help="stream name")
    p.add_argument("--robot", default="*", help="robot id (default: any)")
    p.add_argument(
        "--camera",
        default=None,
        help=f"camera id for camera streams (default {DEFAULT_CAMERA}); service name for health (default: every service)",
    )
    p.add_argument("-n", "--count", type=int, default=0, help="exit after N messages (default: run until Ctrl-C)")
    p.add_argument(
        "--timeout", type=float, default=0.0, help="exit with status 1 if nothing arrives for this many seconds"
    )
    p.add_argument("--full", action="store_true", help="print bytes fields in full (base64)")
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    add_zenoh_arguments(p)
    p.set_defaults(func=_echo)


def message_to_printable(msg, full: bool = False) -> dict:
    from google.protobuf.json_format import MessageToDict

    d = MessageToDict(msg, preserving_proto_field_name=True)
    if not full:
        _shorten_bytes(msg, d)
    return d


def _shorten_bytes(msg, d: dict) -> None:
    for fd, value in msg.ListFields():
        if fd.type == fd.TYPE_BYTES and fd.name in d:
            d[fd.name] = f"<{len(value)} bytes>"
        elif fd.type == fd.TYPE_MESSAGE and fd.name in d:
            if fd.is_repeated and not fd.message_type.GetOptions().map_entry:
                for sub_msg, sub_d in zip(value, d[fd.name], strict=False):
                    _shorten_bytes(sub_msg, sub_d)
            elif not fd.is_repeated:
                _shorten_bytes(value, d[fd.name])


def _echo(args: argparse.Namespace) -> int:
    from .pubsub import TypedSubscriber

    st = STREAMS[args.stream]
    settings = settings_from_args(args, ZenohSettings())
    stop = stop_on_signals()
    camera = args.camera or ("*" if args.stream == "health" else DEFAULT_CAMERA)
    with open_session(settings) as session:
        sub = TypedSubscriber(session, st.key(args.robot, camera), st.message, st.delivery, capacity=64)
        try:
            timed_out = not _echo_loop(args, sub, stop)
        except BrokenPipeError:
            # `harvest echo ... | head`: the reader left; that is the end of the output, not an error.
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            timed_out = False
        sub.close()
        if sub.counters.malformed:
            log.warning("%d malformed payloads dropped", sub.counters.malformed)
    return 1 if timed_out else 0


def _echo_loop(args: argparse.Namespace, sub, stop) -> bool:
    """Print messages until the count or the stop signal (True), or until ``--timeout`` passes silent (False)."""
    n = 0
    last = time.monotonic()
    while not stop.is_set():
        item = sub.recv(timeout=0.2)
        if item is None:
            if args.timeout and time.monotonic() - last > args.timeout:
                log.error("no message on %s for %.1f s", sub.key, args.timeout)
                return False
            continue
        last = time.monotonic()
        d = message_to_printable(item.message, args.full)
        if args.json:
            print(json.dumps({"key": item.key, "message": d}), flush=True)
        else:
            print(f"--- {item.key} ({item.size_bytes} bytes)\n{json.dumps(d, indent=2)}", flush=True)
        n += 1
        if args.count and n >= args.count:
            break
    return True


# ---- launch ------------------------------------------------------------------------------------------
def register_launch(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "launch",
        help="start the processes of a launch manifest (TOML) with an in-process router",
        description="Start the processes a TOML launch manifest describes (see deploy/launch/*.toml), hosting "
        "the Zenoh router in this process, waiting for each service's liveliness before the next, and stopping "
        "them all on Ctrl-C / SIGTERM.",
    )
    p.add_argument("manifest", help="launch manifest (TOML)")
    p.add_argument("--check", action="store_true", help="validate the manifest and print it, start nothing")
    p.add_argument("--host", default="", help="start only this host's processes (and those without a host)")
    p.add_argument(
        "--router-connect",
        action="append",
        metavar="ENDPOINT",
        help="use the router at ENDPOINT (another machine's) instead of hosting one",
    )
    p.add_argument(
        "--router-listen",
        action="append",
        metavar="ENDPOINT",
        help="host the router on ENDPOINT instead of the manifest's router_listen (e.g. tcp/0.0.0.0:7447, so "
        "that another host's launch can connect)",
    )
    p.add_argument(
        "--robot",
        default="",
        metavar="ID",
        help="launch the manifest for this robot: its robot_id, and --robot ID given to every process it connects",
    )
    p.set_defaults(func=_launch)


def _launch(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from .launch import load_manifest, run_manifest

    overrides: dict = {}
    if args.router_connect:
        overrides["router_connect"] = args.router_connect
    if args.router_listen:
        overrides["router_listen"] = args.router_listen
    if args.robot:
        overrides["robot_id"] = args.robot
    manifest = load_manifest(args.manifest, overrides, host=args.host)
    if args.check:
        print(json.dumps(asdict(manifest), indent=2))
        return 0
    return run_manifest(manifest, stop_on_signals())
