"""``harvest topics`` and ``harvest hz``: what is on the network, measured by listening to it.

`harvest streams` reports what the services say about their streams (their health counters); these two
subscribe themselves, so they also see keys no service reports (a replay, a test publisher, another tool).
"""

from __future__ import annotations

import argparse
import json
import logging
import threading
import time
from typing import Any

import zenoh

from .commands import (
    add_stream_arguments,
    contract_streams_in,
    discard_stdout,
    key_expression_for,
    live_services,
    stop_on_signals,
    stream_table,
)
from .keys import ROOT, stream_for_key
from .rates import HzMeter, RateStats, TopicStats, format_bandwidth
from .session import ZenohSettings, add_zenoh_arguments, open_session, settings_from_args

log = logging.getLogger("harvest")

UNKNOWN_TYPE = "unknown"


# ---- topics ------------------------------------------------------------------------------------------
def register_topics(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "topics",
        help="list the live keys with message type, rate, bandwidth and publishers, measured by listening",
        description="Subscribe to every key under harvest/<robot>/ (or KEYEXPR) for --window seconds and list "
        "each key heard: its message type from the stream registry ('unknown' for a key outside the contract), "
        "the rate (Hz, from the inter-arrival times), the bandwidth (bytes per second over the window) and the "
        "services that report publishing it in their health. Camera frames count: listening to them costs "
        "their bandwidth.",
    )
    p.add_argument("keyexpr", nargs="?", default=None, help=f"key expression to listen to (default {ROOT}/ROBOT/**)")
    p.add_argument("--robot", default="*", help="robot id filter (default: all)")
    p.add_argument(
        "--window",
        dest="window_s",
        metavar="SECONDS",
        type=float,
        default=2.0,
        help="seconds to listen for (default 2.0)",
    )
    p.add_argument("--timeout", type=float, default=1.0, help="seconds to wait for health replies (default 1.0)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    add_zenoh_arguments(p)
    p.set_defaults(func=_topics)


def topic_rows(measured: list[TopicStats], publishers: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per key heard: the measurement, the registry's type and stream name, and the publishers the
    services' health lists for the key (``stream_table`` shape: key -> {"publishers": {service: Hz}})."""
    rows = []
    for t in measured:
        st = stream_for_key(t.key)
        rows.append(
            {
                "key": t.key,
                "stream": st.name if st else None,
                "type": st.message.DESCRIPTOR.full_name if st else UNKNOWN_TYPE,
                "encoding": t.encoding,
                "messages": t.messages,
                "bytes": t.bytes_total,
                "rate_hz": round(t.rate_hz, 2),
                "bandwidth_Bps": round(t.bandwidth_bps, 1),
                "publishers": sorted(publishers.get(t.key, {}).get("publishers", {})),
            }
        )
    return rows


def format_topics(rows: list[dict[str, Any]]) -> str:
    """A plain aligned table, one key a line."""
    header = ("KEY", "TYPE", "RATE", "BANDWIDTH", "PUBLISHERS")
    cells = [
        (
            r["key"],
            r["type"],
            f"{r['rate_hz']:.1f} Hz",
            format_bandwidth(r["bandwidth_Bps"]),
            ", ".join(r["publishers"]) or "-",
        )
        for r in rows
    ]
    widths = [max(len(c[i]) for c in [header, *cells]) for i in range(len(header))]
    right = {2, 3}  # numbers align right

    def line(c: tuple[str, ...]) -> str:
        return "  ".join(
            v.rjust(w) if i in right else v.ljust(w) for i, (v, w) in enumerate(zip(c, widths, strict=True))
        ).rstrip()

    return "\n".join(line(c) for c in [header, *cells])


def measure_topics(session: zenoh.Session, key_expr: str, window_s: float, stop=None) -> list[TopicStats]:
    """Listen to ``key_expr`` for ``window_s`` seconds (less if ``stop`` is set) and return what was heard."""
    from .rates import TopicMeter

    meter = TopicMeter()

    def on_sample(sample: zenoh.Sample) -> None:
        meter.arrive(str(sample.key_expr), len(sample.payload), time.monotonic(), str(sample.encoding))

    stop = stop or threading.Event()
    sub = session.declare_subscriber(key_expr, on_sample)
    t0 = time.monotonic()
    try:
        stop.wait(window_s)  # the measurement window itself, not a synchronisation
    finally:
        sub.undeclare()
    return meter.summary(max(time.monotonic() - t0, 1e-3))


def _topics(args: argparse.Namespace) -> int:
    if args.window_s <= 0:
        log.error("--window must be > 0 seconds")
        return 2
    key_expr = args.keyexpr or f"{ROOT}/{args.robot}/**"
    settings = settings_from_args(args, ZenohSettings())
    stop = stop_on_signals()
    with open_session(settings) as session:
        log.info("listening to %s for %.1f s", key_expr, args.window_s)
        measured = measure_topics(session, key_expr, args.window_s, stop)
        healths = [(f"{r}/{s}", h) for r, s, h in live_services(session, args.robot, args.timeout) if h is not None]
    rows = topic_rows(measured, stream_table(healths))
    if args.json:
        print(json.dumps(rows, indent=2))
    elif not rows:
        print(f"nothing published on {key_expr} in {args.window_s:g} s")
    else:
        print(format_topics(rows))
    return 0


# ---- hz ----------------------------------------------------------------------------------------------
def register_hz(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "hz",
        help="print the rate of a stream every second (like ros2 topic hz)",
        description="Subscribe to a stream (a registry name, or any key expression: every key it matches counts "
        "as one stream) and print, every second, the average rate and the min / max / standard deviation of the "
        "inter-arrival times over the last --window messages, until Ctrl-C or --duration. Exit status 1 when "
        "--duration passes with fewer than two messages.",
    )
    add_stream_arguments(p)
    p.add_argument(
        "-w", "--window", metavar="N", type=int, default=10_000, help="messages the statistics are over (default 10000)"
    )
    p.add_argument(
        "--duration",
        dest="duration_s",
        metavar="SECONDS",
        type=float,
        default=0.0,
        help="stop after this many seconds (default: run until Ctrl-C)",
    )
    p.add_argument("--json", action="store_true", help="one JSON object per report")
    add_zenoh_arguments(p)
    p.set_defaults(func=_hz)


def hz_report(key_expr: str, stats: RateStats | None, new_messages: int) -> dict[str, Any]:
    """One report: the statistics, or ``None`` for them when fewer than two messages arrived so far."""
    out: dict[str, Any] = {"key": key_expr, "new_messages": new_messages}
    if stats is not None:
        out.update(
            rate_hz=round(stats.rate_hz, 3),
            min_s=round(stats.min_s, 6),
            max_s=round(stats.max_s, 6),
            std_s=round(stats.std_s, 6),
            window=stats.window,
        )
    return out


def format_hz(rep: dict[str, Any]) -> str:
    if "rate_hz" not in rep:
        return f"{rep['key']}: {rep['new_messages']} message(s), too few for a rate"
    if rep["new_messages"] == 0:
        return f"{rep['key']}: no new messages"
    return (
        f"{rep['key']}: average rate {rep['rate_hz']:.3f} Hz\n"
        f"    min {rep['min_s']:.4f} s  max {rep['max_s']:.4f} s  std dev {rep['std_s']:.5f} s  "
        f"window {rep['window']}"
    )


def _hz(args: argparse.Namespace) -> int:
    if args.window < 2:
        log.error("--window must be >= 2 messages")
        return 2
    key_expr = key_expression_for(args.stream, args.robot, args.camera)
    if not contract_streams_in(key_expr):
        log.warning("%s matches no stream of the contract", key_expr)
    meter = HzMeter(args.window)
    settings = settings_from_args(args, ZenohSettings())
    stop = stop_on_signals()
    deadline = time.monotonic() + args.duration_s if args.duration_s > 0 else None
    with open_session(settings) as session:
        sub = session.declare_subscriber(key_expr, lambda _sample: meter.arrive(time.monotonic()))
        log.info("subscribed to %s; a report every second once messages arrive", key_expr)
        reported = 0
        try:
            while not stop.wait(_next_wait_s(deadline)):
                total = meter.total
                if total:  # silent until the first message, as ros2 topic hz
                    rep = hz_report(key_expr, meter.stats(), total - reported)
                    try:
                        print(json.dumps(rep) if args.json else format_hz(rep), flush=True)
                    except BrokenPipeError:  # `harvest hz ... | head`: the reader has what it wanted
                        discard_stdout()
                        break
                reported = total
                if deadline is not None and time.monotonic() >= deadline:
                    break
        finally:
            sub.undeclare()
    if deadline is not None and meter.total < 2:
        log.error("fewer than two messages on %s in %.1f s", key_expr, args.duration_s)
        return 1
    return 0


def _next_wait_s(deadline: float | None, period_s: float = 1.0) -> float:
    """A report period, shortened so the last report falls on the deadline."""
    if deadline is None:
        return period_s
    return max(0.0, min(period_s, deadline - time.monotonic()))
