"""``harvest harvester start|pause|resume|stop|status --robot R``: the operator's control of the harvester.

Each action is one query on ``harvest/<robot>/harvester/control``; the reply (accepted, or refused with its code
and reason) is printed and sets the exit status: 0 accepted, 1 refused, 2 no harvester answered. ``start`` takes the mode as
its argument (``harvest harvester start tree --max-picks 10``). ``status`` also prints the newest progress (state, reason, counts, current fruit); ``--watch`` follows it until the run
ends (done, idle, fault).
"""

from __future__ import annotations

import argparse
import sys
import threading
import time

ACTIONS = ("start", "pause", "resume", "stop", "status")


def register_harvester(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "harvester",
        help="control the harvester: start | pause | resume | stop | status",
        description="Control the harvester service (`harvest run harvester`) of a robot over "
        "harvest/<robot>/harvester/control; exit 0 accepted, 1 refused, 2 no answer.",
    )
    add_control_commands(p.add_subparsers(dest="action", metavar="ACTION", required=True))


def add_control_commands(sub: argparse._SubParsersAction) -> None:
    from harvest_core.session import add_zenoh_arguments

    for name in ACTIONS:
        sp = sub.add_parser(name, help=f"{name} the harvest run")
        sp.add_argument("--robot", default="panda0", help="robot id (default panda0)")
        sp.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the reply (default 5)")
        sp.add_argument("--by", default="operator", help="who asks (logged with the transition)")
        if name == "start":
            # positional: --mode is the Zenoh session's
            sp.add_argument(
                "harvest_mode", nargs="?", default="tree", metavar="MODE", help="one | tree | continuous (default tree)"
            )
            sp.add_argument("--max-picks", type=int, default=0, help="pick attempts at most (0: no limit)")
            sp.add_argument("--views", type=int, default=0, help="views per fruit (0: the harvester's config)")
            sp.add_argument("--scan", default="", help="scan pose names, comma separated (default: the config's)")
        if name in ("start", "status"):
            sp.add_argument("--watch", action="store_true", help="follow the progress until the run ends")
        add_zenoh_arguments(sp)
        sp.set_defaults(func=_control, action=name)


def _request(args: argparse.Namespace):
    from harvest.v1 import harvester_pb2 as H

    from .control import MODE_PROTO

    action = {
        "start": H.HARVESTER_ACTION_START,
        "pause": H.HARVESTER_ACTION_PAUSE,
        "resume": H.HARVESTER_ACTION_RESUME,
        "stop": H.HARVESTER_ACTION_STOP,
        "status": H.HARVESTER_ACTION_STATUS,
    }[args.action]
    req = H.HarvesterControlRequest(action=action, requested_by=args.by)
    req.header.robot_id = args.robot
    req.header.stamp_ns = time.time_ns()
    if args.action == "start":
        # an unknown mode goes out unspecified: the harvester refuses it with its reason
        req.mode = MODE_PROTO.get(args.harvest_mode, H.HARVEST_MODE_UNSPECIFIED)
        req.max_picks, req.views = args.max_picks, args.views
        req.scan_poses.extend(n.strip() for n in args.scan.split(",") if n.strip())
    return req


def progress_line(p) -> str:
    from harvest.v1 import harvester_pb2 as H

    state = H.HarvesterState.Name(p.state).removeprefix("HARVESTER_STATE_").lower()
    line = (
        f"{state}: {p.reason} | picked {p.picked}, failed {p.failed}, skipped {p.skipped}, pending {p.pending}"
        f" | {p.fruits_per_minute:.2f} fruit/min over {p.elapsed_s:.0f} s"
    )
    if p.HasField("current"):
        c = p.current
        line += (
            f" | fruit {c.fruit_id} at ({c.position_base_m.x:.3f}, {c.position_base_m.y:.3f}, "
            f"{c.position_base_m.z:.3f}) occlusion {c.occlusion_estimate:.2f}, {c.views} views"
        )
    if p.waiting_for:
        line += f" | waiting for {p.waiting_for}"
    return line


def _control(args: argparse.Namespace) -> int:
    from harvest.v1 import harvester_pb2 as H
    from harvest_core.keys import HARVESTER_CONTROL, queryable_key, stream
    from harvest_core.pubsub import TypedSubscriber, decode, encoding_for
    from harvest_core.session import ZenohSettings, open_session, settings_from_args

    req = _request(args)
    key = queryable_key(args.robot, HARVESTER_CONTROL)
    with open_session(settings_from_args(args, ZenohSettings())) as session:
        newest: dict = {}
        got = threading.Event()

        def on_progress(item) -> None:
            newest["p"] = item.message
            got.set()

        st = stream("harvester_progress")
        sub = TypedSubscriber(session, st.key(args.robot), st.message, st.delivery, on_message=on_progress)
        reply = None
        error = ""
        for r in session.get(
            key, payload=req.SerializeToString(), encoding=encoding_for(type(req)), timeout=args.timeout
        ):
            if r.ok is not None:
                reply = decode(r.ok.payload.to_bytes(), H.HarvesterControlReply)
            elif r.err is not None:
                error = r.err.payload.to_string()
            break
        if reply is None:
            sub.close()
            print(
                f"no reply from {key}{': ' + error if error else ''} within {args.timeout:g} s: is the harvester "
                f"running? (`harvest status --robot {args.robot}`)",
                file=sys.stderr,
            )
            return 2
        state = H.HarvesterState.Name(reply.state).removeprefix("HARVESTER_STATE_").lower()
        if reply.accepted:
            print(f"{args.robot}/harvester: {args.action} accepted (run {reply.run_id}, {state})")
        else:
            code = H.ControlRefusal.Name(reply.refusal).removeprefix("CONTROL_REFUSAL_").lower()
            print(f"{args.robot}/harvester: {args.action} refused ({code}): {reply.reason}", file=sys.stderr)
        if args.action == "status" or getattr(args, "watch", False):
            got.wait(min(args.timeout, 3.0))
            if "p" in newest:
                print(progress_line(newest["p"]))
        if getattr(args, "watch", False) and reply.accepted:
            ended = {H.HARVESTER_STATE_DONE, H.HARVESTER_STATE_IDLE, H.HARVESTER_STATE_FAULT}
            last: tuple = ()
            while True:
                got.wait(1.0)
                got.clear()
                p = newest.get("p")
                if p is None:
                    continue
                line = progress_line(p)
                change = (p.state, p.reason, p.picked, p.failed, p.skipped, p.pending, p.waiting_for)
                if change != last:  # a line per change, not per second
                    print(line, flush=True)
                    last = change
                if p.state in ended and p.run_id == reply.run_id:
                    break
        sub.close()
    return 0 if reply.accepted else 1
