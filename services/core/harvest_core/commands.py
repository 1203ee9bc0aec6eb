"""Core subcommands: ``harvest router``, ``harvest status``, ``harvest streams``, ``harvest echo``, ``harvest launch``."""

from __future__ import annotations

import argparse
import base64
import json
import logging
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

import zenoh

from .channels import KeyedLatestChannel
from .errors import DecodeError, HarvestError
from .fleet import CAMERA_INFO_PREFIX  # perception's per-camera health entries: camera:<robot>/<camera>
from .keys import (
    DEFAULT_CAMERA,
    STREAMS,
    Stream,
    alive_pattern,
    health_key,
    robot_and_service_from_alive,
    stream_for_key,
    stream_pattern,
)
from .pubsub import decode
from .session import (
    DEFAULT_ENDPOINT,
    TLS_ACL_FILE,
    ZenohSettings,
    add_zenoh_arguments,
    open_session,
    settings_from_args,
)

log = logging.getLogger("harvest")
# Health info entries `harvest status` prints under a service (all of them are in --json): the safety counters.
SAFETY_INFO = (
    "estops",
    "stops_on_lost_commander",
    "last_stop_reason",
    "heartbeats_withheld",
    "commander_watchdog_s",
    "router_link",
)
# ... and the latencies (issue 19): capture to published targets on the robot clock (localiser), arrival to
# published masks and the inference alone (perception).
# A service's info "mode" (the arm's ArmMode) in which it is OK; any other (ESTOPPED, FAULT, ...) is not.
OK_MODES = ("IDLE", "BUSY")
LATENCY_INFO = ("frame_to_target_ms", "latency_ms_mean_last100", "inference_ms_mean_last100")


def discard_stdout() -> None:
    """After a BrokenPipeError on stdout (the reader of a pipe left): send the rest, and the interpreter's flush
    at exit, to /dev/null so no traceback follows."""
    os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())


def stop_on_signals(hangup: bool = False) -> threading.Event:
    """An event set on SIGTERM and SIGINT (and, with ``hangup``, SIGHUP: a launcher whose processes have their own
    process group must stop them when its terminal closes, or they would outlive it)."""
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT, *((signal.SIGHUP,) if hangup else ())):
        signal.signal(sig, lambda *_: stop.set())
    return stop


# ---- router ------------------------------------------------------------------------------------------
def register_router(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "router",
        help="run a Zenoh router on this machine",
        description="Run a Zenoh router that the services on this machine (or the network) connect to. "
        f"Listens on {DEFAULT_ENDPOINT} unless -l is given. To be reached from other machines, listen with TLS "
        f"and access control ({TLS_ACL_FILE}); a plain tcp/ endpoint off loopback (tcp/0.0.0.0:7447) is "
        "refused unless --insecure is given (a trusted network only).",
    )
    p.add_argument("-l", "--listen", action="append", metavar="ENDPOINT", help="endpoint to listen on, repeatable")
    p.add_argument(
        "-e",
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="another router to peer with (the edge box's, a neighbour robot's), repeatable; redialled while it "
        "is away. Default: the JSON5 file's connect endpoints, else none",
    )
    p.add_argument("--zenoh-config", metavar="FILE", help="JSON5 zenohd-format config (TLS, ACL, connect, ...)")
    p.add_argument(
        "--insecure",
        action="store_true",
        help="allow a plain TCP/UDP listen endpoint off loopback, e.g. -l tcp/0.0.0.0:7447 (a trusted network only)",
    )
    p.add_argument(
        "--command-rate-limit",
        type=float,
        metavar="HZ",
        help="cut each client's puts on harvest/*/arm/command and arm/reset to HZ per second (a flood never reaches "
        "the arm; arm/estop is never limited; a client's second command within 1/HZ is dropped; off by default)",
    )
    p.set_defaults(func=_router)


def _router(args: argparse.Namespace) -> int:
    from .router import peered_router_settings
    from .session import command_rate_limit_override

    settings = peered_router_settings(args.listen, args.connect, args.zenoh_config or "", insecure=args.insecure)
    if args.command_rate_limit is not None:
        settings.overrides.append(command_rate_limit_override(args.command_rate_limit))
        log.info("each client's commands limited to %g per second", args.command_rate_limit)
    stop = stop_on_signals()
    with open_session(settings) as session:
        where = ", ".join(settings.listen) or f"the endpoints of {settings.config_file}"
        log.info("zenoh router %s listening on %s", session.info.zid(), where)
        if settings.connect:
            log.info("peering with the routers at %s", ", ".join(settings.connect))
        while not stop.wait(0.5):
            pass
    return 0


# ---- status ------------------------------------------------------------------------------------------
def register_status(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "status",
        help="list live services (liveliness) with their health",
        description="List the services alive on the network (from their liveliness tokens) and their health: "
        "state, the reason of a DEGRADED or ERROR state, uptime, host and per-stream counters. "
        "With --watch, print a line each time a service appears (+) or disappears (-).",
    )
    p.add_argument("--robot", default="*", help="robot id filter (default: all)")
    p.add_argument("--watch", action="store_true", help="follow appearances and disappearances until Ctrl-C")
    p.add_argument("--timeout", type=float, default=1.0, help="seconds to wait for replies (default 1.0)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument(
        "--fleet",
        action="store_true",
        help="one line per robot on the network: its services, arm mode, harvester progress, and which perception "
        "service (its own or an edge box's) serves its cameras",
    )
    add_zenoh_arguments(p)
    p.set_defaults(func=_status)


def live_services(session, robot_pattern: str, timeout: float) -> list[tuple[str, str, Any]]:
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
        for r, s, h in live_services(session, "*", timeout)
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
        if getattr(args, "fleet", False):
            return _fleet(session, args)
        rows = status_rows(live_services(session, args.robot, args.timeout))
        if args.json:
            print(json.dumps(rows, indent=2))
        elif not rows:
            print("no live services")
        else:
            print(format_status(rows))
    return 0


def harvester_progress(session, robot_pattern: str, timeout: float) -> dict[str, dict[str, Any]]:
    """robot -> its harvester's latest progress, heard within ``timeout`` s (published each second and on each
    transition)."""
    from harvest.v1 import harvester_pb2

    from .fleet import progress_row
    from .keys import stream

    latest: dict[str, dict[str, Any]] = {}

    def on_sample(sample) -> None:
        try:
            msg = harvester_pb2.HarvesterProgress.FromString(sample.payload.to_bytes())
        except Exception:  # a malformed sample: not a robot's progress
            return
        latest[str(sample.key_expr).split("/")[1]] = progress_row(msg)

    sub = session.declare_subscriber(stream_pattern(stream("harvester_progress"), robot_pattern), on_sample)
    try:
        time.sleep(timeout)  # listening for the periodic progress, not synchronising with anything
    finally:
        sub.undeclare()
    return dict(latest)


def _fleet(session, args: argparse.Namespace) -> int:
    from .fleet import fleet_rows, format_fleet

    progress: dict[str, dict[str, Any]] = {}
    listener = threading.Thread(
        target=lambda: progress.update(harvester_progress(session, args.robot, max(args.timeout, 1.2)))
    )
    listener.start()
    rows = status_rows(live_services(session, args.robot, args.timeout))
    listener.join()
    frows = fleet_rows(rows, progress)
    print(json.dumps(frows, indent=2) if args.json else format_fleet(frows))
    return 0


def health_reason(h) -> str:
    """Why a service is not OK: its own words, or (a service that predates reasons) what its counters say."""
    from .stats import NEEDS_REASON, default_reason

    if h.detail:
        return h.detail
    return default_reason(h.streams) if h.state in NEEDS_REASON else ""


def status_rows(services: list[tuple[str, str, Any]]) -> list[dict[str, Any]]:
    """One row per (robot, service, Health or None), sorted; ``reason`` is never empty for DEGRADED/ERROR."""
    from harvest.v1 import health_pb2

    rows: list[dict[str, Any]] = []
    for robot, service, h in services:
        state = health_pb2.HealthState.Name(h.state).removeprefix("HEALTH_") if h else "?"
        reason = health_reason(h) if h else "no health reply"
        mode = h.info.get("mode", "") if h else ""
        if mode and mode not in OK_MODES and state == "OK":  # an arm that reports OK while e-stopped: not OK
            state, reason = "DEGRADED", f"mode {mode}"
        rows.append(
            {
                "robot": robot,
                "service": service,
                "state": state,
                "mode": mode,
                "reason": reason,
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
                        # why: what was refused, by reason (future_stamp, bad_trajectory, queue_full, ...)
                        "drop_reasons": {r: n for r, n in sorted(s.drop_reasons.items()) if n},
                    }
                    for s in h.streams
                }
                if h
                else {},
                "info": dict(sorted(h.info.items())) if h else {},
            }
        )
    rows.sort(key=lambda r: (r["robot"], r["service"]))
    return rows


def format_status(rows: list[dict[str, Any]]) -> str:
    lines = []
    for r in rows:
        mode = f"mode {r['mode']}  " if r.get("mode") else ""
        lines.append(
            f"{r['robot']}/{r['service']:<12} {r['state']:<9} {mode}up {r['uptime_s']}s  {r['host']} pid {r['pid']}"
        )
        if r["reason"]:
            lines.append(f"    reason: {r['reason']}")
        for key, s in r["streams"].items():
            why = ", ".join(f"{k} {n}" for k, n in s.get("drop_reasons", {}).items())
            lines.append(
                f"    {key:<40} rx {s['received']:>7} tx {s['published']:>7} bad {s['malformed']:>4} "
                f"drop {s['dropped']:>5} {s['rate_hz']:>6} Hz" + (f"  ({why})" if why else "")
            )
        safety = {k: v for k, v in r.get("info", {}).items() if k in SAFETY_INFO}
        if safety:
            lines.append("    " + "  ".join(f"{k} {v}" for k, v in safety.items()))
        latency = {k: v for k, v in r.get("info", {}).items() if k in LATENCY_INFO}
        if latency:
            lines.append("    latency: " + "  ".join(f"{k} {v}" for k, v in latency.items()))
        # a perception service serving several cameras: each camera's counters and latency (issue 36)
        for k, v in r.get("info", {}).items():
            if k.startswith(CAMERA_INFO_PREFIX):
                lines.append(f"    camera {k.removeprefix(CAMERA_INFO_PREFIX)}: {v}")
        if "cameras_fairness" in r.get("info", {}):
            lines.append(f"    cameras fairness (fewest / most masks) {r['info']['cameras_fairness']}")
        if "backend_auto" in r.get("info", {}):
            lines.append(f"    backend {r['info'].get('backend', '?')} on {r['info'].get('cpu', '?')}")
    return "\n".join(lines)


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
        healths = [(f"{r}/{s}", h) for r, s, h in live_services(session, args.robot, args.timeout) if h is not None]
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
_STREAM_HELP = "a stream name ({names}) or a key expression, wildcards allowed (harvest/*/arm/**)"


def add_stream_arguments(p: argparse.ArgumentParser) -> None:
    """STREAM, --robot and --camera: how `harvest echo` and `harvest hz` name what they subscribe to."""
    p.add_argument("stream", metavar="STREAM", help=_STREAM_HELP.format(names=", ".join(sorted(STREAMS))))
    p.add_argument("--robot", default="*", help="robot id for a stream name (default: any)")
    p.add_argument(
        "--camera",
        default=None,
        help=f"camera id for camera streams (default {DEFAULT_CAMERA}); service name for health (default: every service)",
    )


def key_expression_for(stream_arg: str, robot: str = "*", camera: str | None = None) -> str:
    """The key expression a STREAM argument means: a registry name with robot and camera filled in, or the
    argument itself when it is a key expression. Raises :class:`HarvestError` for neither."""
    if stream_arg in STREAMS:
        camera = camera or ("*" if stream_arg == "health" else DEFAULT_CAMERA)
        return STREAMS[stream_arg].key(robot, camera)
    if "/" not in stream_arg and "*" not in stream_arg:
        raise HarvestError(f"'{stream_arg}' is neither a stream ({', '.join(sorted(STREAMS))}) nor a key expression")
    try:
        return str(zenoh.KeyExpr(stream_arg))
    except zenoh.ZError as exc:
        raise HarvestError(f"'{stream_arg}' is not a valid key expression: {exc}") from None


def contract_streams_in(key_expr: str) -> list[Stream]:
    """The registry streams that ``key_expr`` can match (empty: it names nothing of the contract)."""
    ke = zenoh.KeyExpr(key_expr)
    return [st for st in STREAMS.values() if ke.intersects(zenoh.KeyExpr(stream_pattern(st)))]


def register_echo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "echo",
        help="print decoded messages of a stream, or of every key a key expression matches, as they arrive",
        description="Subscribe to a harvest stream, or to a key expression (wildcards allowed: harvest/*/arm/**), "
        "and print each message decoded as the type the stream registry gives its key (bytes fields shown as "
        "their length unless --full); a key outside the contract prints its size and encoding. --raw prints the "
        "payload bytes (base64) undecoded. Streams: "
        + ", ".join(f"{s.name} ({s.message.DESCRIPTOR.name})" for s in STREAMS.values()),
    )
    add_stream_arguments(p)
    p.add_argument("-n", "--count", type=int, default=0, help="exit after N messages (default: run until Ctrl-C)")
    p.add_argument(
        "--timeout", type=float, default=0.0, help="exit with status 1 if nothing arrives for this many seconds"
    )
    p.add_argument("--full", action="store_true", help="print bytes fields in full (base64)")
    p.add_argument("--raw", action="store_true", help="print each payload's bytes (base64), not decoded")
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    add_zenoh_arguments(p)
    p.set_defaults(func=_echo)


@dataclass(frozen=True)
class RawSample:
    key: str
    payload: bytes
    encoding: str


def echo_record(sample: RawSample, raw: bool = False, full: bool = False) -> dict[str, Any]:
    """What `harvest echo` prints for one sample: key, size, and the message decoded as the registry's type
    for its key (``message``), or ``error`` (malformed), or ``unknown`` (a key outside the contract), or with
    ``raw`` the payload's bytes as ``payload_b64``."""
    out: dict[str, Any] = {"key": sample.key, "size_bytes": len(sample.payload)}
    st = stream_for_key(sample.key)
    out["type"] = st.message.DESCRIPTOR.full_name if st else "unknown"
    if raw:
        out["encoding"] = sample.encoding
        out["payload_b64"] = base64.b64encode(sample.payload).decode()
        return out
    if st is None:
        out["encoding"] = sample.encoding
        out["unknown"] = "not a key of the harvest contract; --raw prints its bytes"
        return out
    try:
        out["message"] = message_to_printable(decode(sample.payload, st.message, sample.encoding), full)
    except DecodeError as exc:
        out["error"] = str(exc)
    return out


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
    key_expr = key_expression_for(args.stream, args.robot, args.camera)
    if not contract_streams_in(key_expr):
        log.warning("%s matches no stream of the contract: its messages print undecoded", key_expr)
    settings = settings_from_args(args, ZenohSettings())
    stop = stop_on_signals()
    superseded = [0]

    def on_drop(_key: str) -> None:
        superseded[0] += 1

    # newest 64 per key: a slow terminal on a camera stream loses frames, never the slow streams beside it
    channel: KeyedLatestChannel[RawSample] = KeyedLatestChannel(64, on_drop)

    def on_sample(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        channel.put(key, RawSample(key, sample.payload.to_bytes(), str(sample.encoding)))

    with open_session(settings) as session:
        sub = session.declare_subscriber(key_expr, on_sample)
        log.debug("echo subscribed to %s", key_expr)
        try:
            timed_out, malformed = _echo_loop(args, key_expr, channel, stop)
        except BrokenPipeError:
            # `harvest echo ... | head`: the reader left; that is the end of the output, not an error.
            discard_stdout()
            timed_out, malformed = False, 0
        sub.undeclare()
        channel.close()
    if malformed:
        log.warning("%d malformed payloads (not the registry's type for their key)", malformed)
    if superseded[0]:
        log.warning("%d messages superseded before they were printed", superseded[0])
    return 1 if timed_out else 0


def _echo_loop(args: argparse.Namespace, key_expr: str, channel, stop) -> tuple[bool, int]:
    """Print messages until the count or the stop signal, or until ``--timeout`` passes silent: (timed out,
    malformed payloads)."""
    n = malformed = 0
    last = time.monotonic()
    while not stop.is_set():
        sample = channel.get(timeout=0.2)
        if sample is None:
            if args.timeout and time.monotonic() - last > args.timeout:
                log.error("no message on %s for %.1f s", key_expr, args.timeout)
                return True, malformed
            continue
        last = time.monotonic()
        rec = echo_record(sample, args.raw, args.full)
        if "error" in rec:
            malformed += 1
        if args.json:
            print(json.dumps(rec), flush=True)
        else:
            print(_echo_text(rec), flush=True)
        n += 1
        if args.count and n >= args.count:
            break
    return False, malformed


def _echo_text(rec: dict[str, Any]) -> str:
    head = f"--- {rec['key']} ({rec['type']}, {rec['size_bytes']} bytes)"
    if "payload_b64" in rec:
        return f"{head} {rec['encoding']}\n{rec['payload_b64']}"
    if "unknown" in rec:
        return f"{head} {rec['encoding']}: {rec['unknown']}"
    if "error" in rec:
        return f"{head} malformed: {rec['error']}"
    return f"{head}\n{json.dumps(rec['message'], indent=2)}"


# ---- estop -------------------------------------------------------------------------------------------
def register_estop(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "estop",
        help="e-stop a robot's arm (or, with --reset, clear a latched e-stop) and wait for its acknowledgement",
        description="Send ESTOP on harvest/<robot>/arm/estop (its own key, at real-time priority and express, never "
        "rate-limited by the router) and wait for the arm's acknowledgement ('e-stop latched'), printing the round "
        "trip. The hardware e-stop (the serial line, the robot's own button) stays the primary path. "
        "--reset sends RESET on harvest/<robot>/arm/reset instead (the access-control config grants it only to the "
        "supervisor). Exit status 0 when acknowledged, 1 when no acknowledgement came within --timeout.",
    )
    p.add_argument("--robot", default="panda0", help="robot id (default panda0)")
    p.add_argument("--reset", action="store_true", help="clear a latched e-stop instead")
    p.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for the acknowledgement (default 2)")
    add_zenoh_arguments(p)
    p.set_defaults(func=_estop)


def _estop(args: argparse.Namespace) -> int:
    from harvest.v1 import arm_pb2

    from .keys import stream
    from .pubsub import TypedPublisher, TypedSubscriber
    from .robot_clock import RobotClock

    kind = arm_pb2.ARM_COMMAND_RESET if args.reset else arm_pb2.ARM_COMMAND_ESTOP
    expect = "e-stop reset" if args.reset else "e-stop latched"
    st = stream("arm_reset" if args.reset else "arm_estop")
    res = stream("arm_result")
    command_id = int(time.time() * 1000) % 1_000_000_000 + 1_000_000_000  # apart from the experiment's ids
    acked = threading.Event()
    reply: dict = {}

    def on_result(item) -> None:
        # an e-stop acknowledgement may coalesce a burst of ESTOPs: it lists every id it acknowledges
        if item.message.command_id == command_id or command_id in item.message.acknowledged_command_ids:
            reply["msg"] = item.message
            acked.set()

    settings = settings_from_args(args, ZenohSettings())
    with open_session(settings) as session:
        results = TypedSubscriber(session, res.key(args.robot), res.message, res.delivery, on_message=on_result)
        pub = TypedPublisher(
            session, st.key(args.robot), arm_pb2.ArmCommand, st.delivery, realtime=st.realtime, express=st.express
        )
        clock = RobotClock(session, args.robot)
        deadline = time.monotonic() + args.timeout
        while not pub.matching() and time.monotonic() < deadline:  # the arm's subscription must be known first
            time.sleep(0.005)
        cmd = arm_pb2.ArmCommand(command_id=command_id, type=kind)
        cmd.header.robot_id = args.robot
        # RESET is stamped on the robot clock (the arm refuses a stale one); ESTOP never waits for the clock
        # (the arm obeys it whatever its stamp)
        cmd.header.stamp_ns = clock.now_ns(max(0.0, deadline - time.monotonic()) if args.reset else 0.0)
        t0 = time.perf_counter()
        pub.put(cmd)
        ok = acked.wait(max(0.0, deadline - time.monotonic()))
        rtt_ms = (time.perf_counter() - t0) * 1e3
        clock.close()
        results.close()
        pub.close()
    if not ok:
        print(f"no acknowledgement from {args.robot}/arm within {args.timeout:g} s: is the arm running? "
              f"(`harvest status --robot {args.robot}`)", file=sys.stderr)  # fmt: skip
        return 1
    msg = reply["msg"]
    print(f"{args.robot}/arm: {msg.detail or arm_pb2.ResultKind.Name(msg.kind)} ({rtt_ms:.1f} ms)")
    return 0 if msg.detail == expect else 1


# ---- logs --------------------------------------------------------------------------------------------
def register_logs(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "logs",
        help="show (and follow) the output of a launch's processes (default: the launch that is running)",
        description="Print the last lines of each process's log that `harvest launch` (and `harvest demo`) wrote "
        "to the manifest's log_dir, across rotated backups, each line prefixed by the process name; -f follows "
        "them as they grow (and across rotation) until Ctrl-C. Which launch: -m MANIFEST (its log_dir) or --log-dir "
        "DIR; without them, the newest launch still running, else the newest launch (as ros2's log/latest); it "
        "says which on stderr. --list lists the launches it knows (each launcher registers itself in "
        "$HARVEST_STATE_DIR, default ~/.local/state/harvest).",
    )
    p.add_argument("names", nargs="*", metavar="PROCESS", help="only these processes (default: all)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("-m", "--manifest", help="the launch manifest whose log_dir to read (default: the running launch)")
    src.add_argument("--log-dir", help="read this folder instead of a manifest's log_dir")
    src.add_argument("--list", action="store_true", help="list the known launches, newest first, and exit")
    p.add_argument("-n", "--lines", type=int, default=20, help="lines per process (default 20; 0: none, with -f)")
    p.add_argument("-f", "--follow", action="store_true", help="keep printing new lines")
    p.set_defaults(func=_logs)


def _logs_source(args: argparse.Namespace):
    """The log folder to read and, when chosen for the user, the line that says which launch it is."""
    from pathlib import Path

    from .logs import choose_launch, known_launches, log_dir_of

    if args.log_dir:
        return Path(args.log_dir), None
    if args.manifest:
        return log_dir_of(args.manifest), None
    launches = known_launches()
    chosen = choose_launch(launches)
    if chosen is None:  # nothing registered: the demo's folder, as before the registry
        log_dir = log_dir_of(None)
        return log_dir, f"no launch registered: showing the demo's logs in {log_dir}; choose with -m or --log-dir"
    running = sum(e.running for e in launches if e.log_dir.is_dir())
    others = f"{running - 1} other launch(es) running; " if chosen.running and running > 1 else ""
    return chosen.log_dir, (
        f"{chosen.describe()}, logs in {chosen.log_dir} ({others}another: harvest logs --list, -m MANIFEST or "
        "--log-dir DIR)"
    )


def _logs(args: argparse.Namespace) -> int:
    from .logs import Follower, follow, known_launches, process_logs, tail

    if args.list:
        launches = known_launches()
        for e in launches:
            print(f"{e.describe()}  {e.log_dir}")
        if not launches:
            print("no launch registered", file=sys.stderr)
        return 0
    log_dir, which = _logs_source(args)
    if which:
        print(f"harvest logs: {which}", file=sys.stderr, flush=True)
    logs = process_logs(log_dir)
    if args.names:
        unknown = sorted(set(args.names) - set(logs))
        if unknown:
            print(f"no log of {', '.join(unknown)} in {log_dir} (there: {', '.join(logs) or 'none'})", file=sys.stderr)
            return 2
        logs = {n: logs[n] for n in args.names}
    if not logs:
        print(f"no process logs in {log_dir}", file=sys.stderr)
        return 1
    width = max(map(len, logs))
    try:
        for name, files in logs.items():
            for line in tail(files, args.lines):
                print(f"{name:<{width}} | {line}")
        if args.follow:
            followers = {name: Follower(files[-1]) for name, files in logs.items()}
            for name, line in follow(followers, stop_on_signals()):
                print(f"{name:<{width}} | {line}", flush=True)
    except BrokenPipeError:  # `harvest logs | head`: the reader left, not an error
        discard_stdout()
    return 0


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
        help="host the router on ENDPOINT instead of the manifest's router_listen (e.g. tcp/0.0.0.0:7447 with "
        "--insecure, so that another host's launch can connect)",
    )
    p.add_argument(
        "--insecure",
        action="store_true",
        help="let the hosted router listen with plain TCP off loopback (a trusted network only; with TLS, run "
        f"`harvest router --zenoh-config {TLS_ACL_FILE}` and launch with --router-connect)",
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
    if args.insecure:
        overrides["insecure"] = True
    if args.robot:
        overrides["robot_id"] = args.robot
    manifest = load_manifest(args.manifest, overrides, host=args.host)
    if args.check:
        print(json.dumps(asdict(manifest), indent=2))
        return 0
    return run_manifest(manifest, stop_on_signals(hangup=True))
