"""``harvest record``, ``replay``, ``reinfer``, ``mcap-info``, ``mcap-recover`` and ``foxglove``.

Parsers only; the handlers import the heavy modules when they run, so ``harvest --help`` stays fast.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys

log = logging.getLogger("harvest.record")

_MB = 1 << 20


def _common(p: argparse.ArgumentParser, config_type: type, exclude: tuple[str, ...] = ()) -> None:
    """The service flags, --json, and one flag per field of ``config_type`` that no flag above names already
    (generated from the typed config, as ``harvest run`` does: its help is the field's)."""
    from harvest_core.cli import add_common_service_args
    from harvest_core.config import add_config_arguments

    add_common_service_args(p)
    p.add_argument("--json", action="store_true", help="print the final summary as JSON")
    # fields a hand-written flag above already sets (a positional, a unit-converting or repeatable flag)
    add_config_arguments(p, config_type, exclude=("robot_id", "log_level", "keys", *exclude))


def _load(config_type, name: str, args: argparse.Namespace, overrides: list[str]):
    from harvest_core.config import load_config, overrides_from_flags
    from harvest_core.session import settings_from_args

    overrides = list(args.set or []) + overrides + overrides_from_flags(args)
    if args.robot:
        overrides.append(f"robot_id={args.robot}")
    if args.log_level:
        overrides.append(f"log_level={args.log_level}")
    cfg = load_config(config_type, name, args.config, overrides)
    cfg.zenoh = settings_from_args(args, cfg.zenoh)
    logging.getLogger().setLevel(cfg.log_level)
    return cfg


def _run(spec_name: str, description: str, config_type, fn, cfg):
    """Run ``fn(node, cfg)`` as a harvest service and return what it returned."""
    from harvest_core.service import ServiceSpec, run_service

    out: dict = {}
    run_service(ServiceSpec(spec_name, description, config_type, lambda node, c: out.update(r=fn(node, c))), cfg)
    return out.get("r")


# ---- foxglove (live bridge) --------------------------------------------------------------------------------------
def register_foxglove(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "foxglove",
        help="live Foxglove WebSocket server of the harvest streams (the channels of a recording)",
        description="Serve the live Zenoh streams to Foxglove over WebSocket (foxglove-sdk): each harvest stream "
        "as a protobuf channel with its embedded schema, plus the Foxglove channels a recording has (images, depth, "
        "mask and picking-point annotations, link transforms, the arm, fruit markers). Open Foxglove, connect to "
        "ws://HOST:PORT and load deploy/foxglove/harvest-layout.json. Clients may ask for the WebSocket subprotocol "
        "foxglove.sdk.v1 or the older foxglove.websocket.v1 (the same protocol); any other request gets an HTTP 400 "
        "saying so (docs/record.md). Stops on Ctrl-C/SIGTERM.",
    )
    p.add_argument(
        "keys", nargs="*", metavar="KEY",
        help="stream names (rgbd, masks, targets, ...) or key expressions (default: harvest/**)",
    )  # fmt: skip
    p.add_argument("--no-raw", action="store_true", help="only the Foxglove channels, not the harvest messages")
    from .config import BridgeConfig

    _common(p, BridgeConfig)
    p.set_defaults(func=_foxglove)


def _foxglove(args: argparse.Namespace) -> int:
    from .bridge import run_bridge
    from .config import BridgeConfig

    ov = []
    if args.keys:
        ov.append("keys=" + json.dumps(args.keys))
    if args.no_raw:
        ov.append("raw=false")
    cfg = _load(BridgeConfig, "foxglove", args, ov)
    from .bridge import check_host

    check_host(cfg)  # before joining the network
    _run("foxglove", "live Foxglove WebSocket bridge", BridgeConfig, run_bridge, cfg)
    return 0


# ---- record ------------------------------------------------------------------------------------------------------
def register_record(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "record",
        help="record harvest streams to an MCAP file (embedded schemas, Foxglove channels)",
        description="Subscribe to harvest streams and write them to MCAP: one channel per Zenoh key with the raw "
        "payload bytes and the protobuf FileDescriptorSet as schema, zstd-compressed chunks, the deploy config and "
        "software versions as metadata, and (unless --no-foxglove) Foxglove images, mask/picking-point annotations "
        "and target transforms. Stops on Ctrl-C/SIGTERM and reports, per topic, messages received, written and "
        "lost (recorded data dropped: a full queue), and apart from them the derived Foxglove views skipped (the "
        "Foxglove thread behind: no recorded data lost). A killed "
        "recorder leaves every completed chunk readable (harvest mcap-recover).",
    )
    p.add_argument(
        "keys", nargs="*", metavar="KEY",
        help="stream names (rgbd, masks, targets, ...) or key expressions (default: harvest/**)",
    )  # fmt: skip
    p.add_argument("-o", "--output", required=True, metavar="FILE.mcap", help="output file")
    p.add_argument("-f", "--force", action="store_true", help="overwrite the output if it exists")
    p.add_argument("--chunk-size", type=float, metavar="MB", help="chunk size in MiB (default 1)")
    p.add_argument("--flush-interval", type=float, metavar="S", help="close a chunk at least this often (default 1 s)")
    p.add_argument("--split-size", type=float, metavar="MB", help="start a new file after this many MiB")
    p.add_argument("--split-duration", type=float, metavar="S", help="start a new file after this many seconds")
    p.add_argument("--no-foxglove", action="store_true", help="record only the raw streams")
    p.add_argument("--deploy-config", action="append", metavar="FILE", help="store this deploy config file as metadata")
    from .config import RecordConfig

    _common(p, RecordConfig, exclude=("output", "deploy_config"))
    p.set_defaults(func=_record)


def _record(args: argparse.Namespace) -> int:
    from .config import RecordConfig
    from .service import run_record

    ov = [f"output={args.output}"]
    if args.keys:
        ov.append("keys=" + json.dumps(args.keys))
    if args.force:
        ov.append("overwrite=true")
    if args.chunk_size:
        ov.append(f"chunk_bytes={int(args.chunk_size * _MB)}")
    if args.flush_interval:
        ov.append(f"flush_interval_s={args.flush_interval}")
    if args.split_size:
        ov.append(f"split_bytes={int(args.split_size * _MB)}")
    if args.split_duration:
        ov.append(f"split_duration_s={args.split_duration}")
    if args.no_foxglove:
        ov.append("foxglove=false")
    if args.deploy_config:
        ov.append("deploy_config=" + json.dumps(args.deploy_config))
    cfg = _load(RecordConfig, "record", args, ov)
    report = _run("record", "record harvest streams to MCAP", RecordConfig, run_record, cfg)
    if report is None:
        return 1
    d = report.to_dict()
    print(json.dumps(d) if args.json else format_record_report(d), flush=True)
    return 0


def format_record_report(d: dict) -> str:
    """`harvest record`'s summary: per topic received / written / lost, then the totals; derived Foxglove views
    skipped are reported apart (no recorded data was lost for them)."""
    lines = [f"{'topic':<60} {'received':>9} {'written':>9} {'lost':>8} {'MB':>9}"]
    for topic, t in d["topics"].items():
        lines.append(f"{topic:<60} {t['received']:>9} {t['written']:>9} {sum(t['dropped'].values()):>8} "
                     f"{t['bytes'] / _MB:>9.2f}")  # fmt: skip
    lines.append(f"wrote {d['messages_written']} messages ({d['bytes_written'] / _MB:.1f} MiB), lost "
                 f"{d['messages_dropped']}, in {d['duration_s']:.1f} s -> {', '.join(d['files'])}")  # fmt: skip
    if d.get("views_skipped"):
        why = ", ".join(f"{r} {n}" for r, n in sorted(d["views_skipped_by_reason"].items()))
        lines.append(f"skipped {d['views_skipped']} derived Foxglove views ({why}): the Foxglove thread fell "
                     "behind; the raw messages they derive from are all recorded, no data was lost")  # fmt: skip
    return "\n".join(lines)


# ---- replay ------------------------------------------------------------------------------------------------------
def register_replay(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replay",
        help="republish a recording on Zenoh with its original timing",
        description="Republish the harvest streams of an MCAP recording on their original keys, with harvest's "
        "typed publishers (same encoding and QoS as live), byte-equal payloads and the recorded spacing (log "
        "time) divided by --rate. Foxglove channels are not replayed. A truncated or corrupt file is refused with "
        "the reason; --allow-truncated plays the complete chunks of a killed recording. Streams that move a robot "
        "(arm/command, arm/joint_trajectory, arm/gripper_command) are skipped unless --actuation is given. Stamps "
        "are moved onto the current clock (one offset per pass, later passes of --loop after earlier ones) so that "
        "running services accept the replay; --keep-stamps publishes the recorded bytes unchanged. A key that a live "
        "service already publishes is refused unless --force-live.",
    )
    p.add_argument("input", metavar="FILE.mcap")
    p.add_argument("-r", "--rate", type=float, help="speed factor (default 1.0; 2 = twice as fast)")
    p.add_argument("--loop", nargs="?", type=int, const=0, metavar="N", help="play N times (no N: until stopped)")
    p.add_argument("-t", "--topics", action="append", metavar="KEYEXPR", help="replay only these keys (repeatable)")
    p.add_argument("-s", "--start", type=float, metavar="S", help="start this many seconds into the recording")
    p.add_argument(
        "--wait-for-subscribers", type=float, metavar="S",
        help="before playing, wait up to S seconds until every replayed key has a subscriber",
    )  # fmt: skip
    from .config import ReplayConfig

    _common(p, ReplayConfig, exclude=("input", "start_s", "wait_for_subscribers_s"))
    p.set_defaults(func=_replay)


def _replay(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from .config import ReplayConfig
    from .service import run_replay

    ov = [f"input={args.input}"]
    if args.rate is not None:
        ov.append(f"rate={args.rate}")
    if args.loop is not None:
        ov.append(f"loop={args.loop}")
    if args.topics:
        ov.append("topics=" + json.dumps(args.topics))
    if args.start:
        ov.append(f"start_s={args.start}")
    if args.wait_for_subscribers:
        ov.append(f"wait_for_subscribers_s={args.wait_for_subscribers}")
    cfg = _load(ReplayConfig, "replay", args, ov)
    from .replay import plan

    # the whole file is read here: a damaged file or unreplayable topic fails before joining the network
    checked = plan(cfg)
    with tqdm(unit="msg", desc="replay", disable=not sys.stderr.isatty(), file=sys.stderr) as bar:
        report = _run("replay", "replay an MCAP recording", ReplayConfig,
                      lambda node, c: run_replay(node, c, bar.update, checked), cfg)  # fmt: skip
    if report is None:
        return 1
    d = report.to_dict()
    if args.json:
        print(json.dumps(d), flush=True)
    else:
        for topic, n in sorted(d["published"].items()):
            print(f"{topic:<60} {n:>9}")
        late = d["lateness_ms"]
        print(f"published {d['messages']} messages in {d['duration_s']:.2f} s ({d['loops']} loops); lateness "
              f"median {late['median']:.2f} ms, p99 {late['p99']:.2f} ms, max {late['max']:.2f} ms")  # fmt: skip
        if d["restamp_offsets_s"]:
            print(f"stamps moved by {', '.join(f'{o:+.3f}' for o in d['restamp_offsets_s'])} s (one per pass)")
        for topic, why in sorted(d["skipped"].items()):
            print(f"  not replayed: {topic} ({why})")
        for topic, n in sorted(d["unparseable"].items()):
            print(f"  not replayed: {n} messages on {topic} that do not parse")
    return 0


# ---- reinfer -----------------------------------------------------------------------------------------------------
def register_reinfer(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "reinfer",
        help="run perception offline over a recording and compare the masks",
        description="Run the perception Segmenter (harvest-record[reinfer]) over every recorded RGB-D frame, write "
        "a copy of the recording whose mask stream holds the new masks (and their Foxglove outlines), and print how "
        "well they agree with the recorded masks (IoU of instances matched per frame).",
    )
    p.add_argument("input", metavar="FILE.mcap")
    p.add_argument(
        "--model",
        default="",
        metavar="PATH|ID",
        help="ONNX file, or the id of a packaged model (gda-yolo11n, yolo11n, ...), as `harvest run perception` and "
        "`harvest segment` take it (default: the packaged GDA-YOLO11n, the model the live stack runs)",
    )
    p.add_argument("-o", "--output", required=True, metavar="OUT.mcap")
    p.add_argument("-f", "--force", action="store_true", help="overwrite the output if it exists")
    p.add_argument("--no-foxglove", action="store_true", help="do not write Foxglove outlines of the new masks")
    p.add_argument(
        "--set",
        action="append",
        metavar="FIELD=VALUE",
        help="Segmenter option (harvest_perception.segment.SegmentOptions), e.g. --set conf=0.3",
    )
    p.add_argument("--json", action="store_true", help="print the statistics as JSON")
    from harvest_core.config import add_config_arguments

    from .config import ReinferOptions

    # --camera, --iou-threshold, --allow-truncated, --foxglove: generated from the typed options
    add_config_arguments(p, ReinferOptions, exclude=("model", "output", "overwrite", "overrides"))
    p.set_defaults(func=_reinfer)


def reinfer_options(args: argparse.Namespace):
    """The typed options of `harvest reinfer` from its parsed flags (the generated ones included)."""
    from harvest_core.config import load_config, overrides_from_flags

    from .config import ReinferOptions

    base = {"model": args.model, "output": args.output, "overwrite": args.force, "overrides": list(args.set or [])}
    if args.no_foxglove:
        base["foxglove"] = False
    return load_config(ReinferOptions, "reinfer", None, overrides_from_flags(args), environ={}, base=base)


def _reinfer(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from .reinfer import reinfer

    opts = reinfer_options(args)
    with tqdm(unit="frame", desc="reinfer", disable=not sys.stderr.isatty(), file=sys.stderr) as bar:
        result = reinfer(args.input, opts, progress=bar.update)
    d = result.to_dict()
    if args.json:
        print(json.dumps(d), flush=True)
    else:
        a = d["agreement"]
        print(f"frames {d['frames']} (with recorded masks {a['frames_compared']}), new instances "
              f"{d['instances_new']}, recorded {a['instances_recorded']}")  # fmt: skip
        print(f"matched {a['matched']} at IoU >= {a['iou_threshold']}: precision {a['precision']:.3f} recall "
              f"{a['recall']:.3f}; IoU of matches mean {a['iou_mean']:.3f} median {a['iou_median']:.3f} "
              f"p10 {a['iou_p10']:.3f}; frame mean IoU {a['frame_iou_mean']:.3f}")  # fmt: skip
        print(f"wrote {d['output']}")
    return 0


# ---- mcap-info / mcap-recover --------------------------------------------------------------------------------------
def register_mcap_info(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "mcap-info",
        help="describe and validate an MCAP recording",
        description="Walk a recording record by record (CRC-checking every chunk): channels, schemas, message "
        "counts, time span, metadata; says whether the file is complete or where it was cut. With --decode, also "
        "decode every protobuf message with its embedded schema (mcap-protobuf-support).",
    )
    p.add_argument("input", metavar="FILE.mcap")
    p.add_argument("--decode", action="store_true", help="decode every message with its embedded schema")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=_mcap_info)


def _mcap_info(args: argparse.Namespace) -> int:
    from .inspect import decode_all
    from .reader import scan

    info = scan(args.input)
    d = info.to_dict()
    if args.decode:
        d["decoded"] = decode_all(args.input, allow_truncated=not info.complete)
    if args.json:
        print(json.dumps(d, indent=2))
    else:
        state = "complete" if info.complete else f"TRUNCATED ({info.problem}; readable to byte {info.readable_bytes})"
        print(f"{info.path}: {info.size_bytes / _MB:.2f} MiB, {state}")
        print(f"profile {info.profile!r}, library {info.library!r}; {info.messages} messages in {info.chunks} "
              f"chunks over {info.duration_s:.3f} s")  # fmt: skip
        for topic, c in d["channels"].items():
            print(f"  {topic:<64} {c['messages']:>8}  {c['schema'] or c['encoding']}")
        for name, m in info.metadata.items():
            print(f"  metadata {name}: {', '.join(sorted(m))}")
        if args.decode:
            print(f"decoded {d['decoded']['messages']} messages, {d['decoded']['failed']} failed")
    if args.decode and d["decoded"]["failed"]:
        return 1
    return 0 if info.complete else 3


def register_mcap_recover(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "mcap-recover",
        help="rewrite the readable part of a truncated recording as a complete MCAP file",
        description="Copy every message of the complete chunks of a truncated recording (a killed recorder) into "
        "a new, indexed MCAP file with the same schemas, channels and metadata.",
    )
    p.add_argument("input", metavar="BROKEN.mcap")
    p.add_argument("-o", "--output", required=True, metavar="FIXED.mcap")
    p.add_argument("-f", "--force", action="store_true", help="overwrite the output if it exists")
    p.set_defaults(func=_mcap_recover)


def _mcap_recover(args: argparse.Namespace) -> int:
    from .inspect import recover

    n = recover(args.input, args.output, overwrite=args.force)
    print(f"recovered {n} messages -> {args.output}")
    return 0
