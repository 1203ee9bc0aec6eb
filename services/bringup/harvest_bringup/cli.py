"""``harvest demo`` (launch everything, run trials, stop) and ``harvest experiment`` (trials on a running stack)."""

from __future__ import annotations

import argparse
import json
import logging
import time
from importlib.resources import files
from pathlib import Path

log = logging.getLogger("harvest.demo")
DEFAULT_MANIFEST = "manifests/demo.toml"


def _add_trial_args(p: argparse.ArgumentParser, per_level: int) -> None:
    p.add_argument("--levels", default="zero,low,medium,high", help="occlusion levels to test (comma list)")
    p.add_argument("--trials-per-level", type=int, default=per_level, help=f"trials per level (default {per_level})")
    p.add_argument("--seed", type=int, default=0, help="base seed: the same seed gives the same scenes")
    p.add_argument("--target-timeout", type=float, default=90.0, help="seconds to wait for a fresh target")
    p.add_argument("--pick-timeout", type=float, default=240.0, help="seconds to wait for the arm's final result")
    p.add_argument(
        "--perception",
        choices=("model", "oracle"),
        default="model",
        help="model (default): the ONNX model; oracle: the simulator's ground-truth masks (simulation only)",
    )
    p.add_argument("--model", help="ONNX model for perception (default: the committed gda-yolo11n)")
    p.add_argument("-o", "--out", default="runs/demo", help="base folder: each run writes <out>/<time>/")
    p.add_argument(
        "--run-dir",
        help="write this run exactly here; if it holds a trials.jsonl of the same run, resume after its last trial",
    )


def register_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="closed-loop harvest in simulation: all services as separate processes on loopback",
        description="Start sim, perception, localiser and arm as separate processes (the Zenoh router runs "
        "inside this command: nothing external needed), run harvesting trials at each occlusion level, print "
        "the Table III summary, write results under --out, and stop everything.",
    )
    _add_trial_args(p, per_level=1)
    p.add_argument("--manifest", help="launch manifest (default: the packaged demo manifest)")
    p.add_argument("--time-scale", type=float, help="simulator speed relative to real time")
    p.add_argument("--router", default="tcp/127.0.0.1:7447", help="endpoint of the in-process router")
    p.set_defaults(func=_demo)


def register_experiment(sub: argparse._SubParsersAction) -> None:
    from harvest_core.session import add_zenoh_arguments

    p = sub.add_parser(
        "experiment",
        help="the paper's harvesting experiment (Table III) against a running simulated stack",
        description="Run harvesting trials against services already running (e.g. `harvest launch "
        "deploy/launch/sim-stack.toml`): 54 trials per occlusion level by default, as in the paper.",
    )
    _add_trial_args(p, per_level=54)
    p.add_argument("--robot", default="panda0")
    add_zenoh_arguments(p)
    p.set_defaults(func=_experiment)


def _run_dir(args: argparse.Namespace) -> Path:
    if args.run_dir:
        return Path(args.run_dir)
    return Path(args.out) / time.strftime("%Y%m%d-%H%M%S")


def _run_trials(session, robot: str, args: argparse.Namespace) -> int:
    from .experiment import ExperimentError, HarvestExperiment
    from .plots import plot_results
    from .records import TrialLog, classify, results_json, summarise, timing_split, to_markdown

    levels = [lv.strip() for lv in args.levels.split(",") if lv.strip()]
    out = _run_dir(args)
    out.mkdir(parents=True, exist_ok=True)
    meta = {
        "levels": levels,
        "trials_per_level": args.trials_per_level,
        "seed": args.seed,
        "perception": args.perception,
        "model": args.model or "",
    }
    run_file = out / "run.json"
    if run_file.is_file():
        before = json.loads(run_file.read_text())
        if {k: before.get(k) for k in meta} != meta:
            log.error("%s holds another run (%s); use a new --run-dir to start this one", out, before)
            return 2
    run_file.write_text(json.dumps(meta, indent=2))
    trials = TrialLog(out / "trials.jsonl")
    done = trials.load()
    if done:
        log.info("resuming %s: %d trials already recorded", out, len(done))
    exp = HarvestExperiment(session, robot, perception=args.perception)
    try:
        found = exp.check_stack(args.model)
        meta["perception_config"] = found["perception"]
        records = exp.run(
            levels, args.trials_per_level, args.seed, args.target_timeout, args.pick_timeout, done, trials.append
        )
    except ExperimentError as exc:
        log.error("%s", exc)
        return 2
    finally:
        exp.close()
    for r in records:  # resumed records are classified by this version too
        r.failure_class = classify(r)
    rows = summarise(records)
    timing = timing_split(records)
    (out / "results.json").write_text(results_json(rows, records, meta, timing))
    md = to_markdown(rows, records, timing)
    (out / "results.md").write_text(md)
    plot_results(rows, out / "harvest_success.png")
    print(md)
    print(f"results in {out}/")
    return 0


def _demo(args: argparse.Namespace) -> int:
    return _with_stack(args, _run_trials)


def _with_stack(args: argparse.Namespace, body) -> int:
    """Launch the demo stack (``--manifest``), run ``body(session, robot, args)``, stop everything."""
    from harvest_core.commands import stop_on_signals
    from harvest_core.launch import Launcher, LaunchError, load_manifest

    manifest_path = args.manifest or str(files("harvest_bringup") / DEFAULT_MANIFEST)
    manifest = load_manifest(manifest_path, {"router_listen": [args.router], "log_dir": str(Path(args.out) / "logs")})
    if args.perception == "oracle" and not any(p.service == "sim" for p in manifest.processes):
        log.error(
            "--perception oracle republishes the simulator's ground-truth masks, and %s starts no simulator: "
            "the oracle exists only in simulation",
            manifest_path,
        )
        return 2
    for proc in manifest.processes:
        if proc.service == "sim" and args.perception == "oracle" and "--gt-masks" not in proc.cmd:
            proc.cmd += ["--gt-masks"]
        if proc.name == "perception" and args.perception == "oracle":
            proc.cmd += ["--oracle"]
        elif proc.name == "perception" and args.model:
            proc.cmd += ["--model", args.model]
        if proc.name == "sim" and args.time_scale:
            proc.cmd += ["--set", f"time_scale={args.time_scale}"]
    stop = stop_on_signals()
    launcher = Launcher(manifest, stop)
    try:
        launcher.start()
        return body(launcher.session, manifest.launch.robot_id, args)
    except LaunchError as exc:
        log.error("%s", exc)
        return 1
    finally:
        launcher.stop()


def _experiment(args: argparse.Namespace) -> int:
    from harvest_core.session import ZenohSettings, open_session, settings_from_args

    with open_session(settings_from_args(args, ZenohSettings())) as session:
        return _run_trials(session, args.robot, args)


def register_run_tree(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run-tree",
        help="harvest whole trees in simulation: every reachable fruit, one after the other",
        description="Launch the demo stack, then on each of --trees seeded trees with --fruits fruits pick every "
        "reachable fruit in view one after the other (re-perceiving after each pick, least occluded first), until "
        "no fresh untried target remains. Prints fruits picked per minute (sim and wall) and the share picked.",
    )
    p.add_argument("--trees", type=int, default=5, help="number of trees (seeds --seed, --seed+1, ...)")
    p.add_argument("--fruits", type=int, default=6, help="fruits per tree")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--perception", choices=("model", "oracle"), default="model")
    p.add_argument("--model", help="ONNX model for perception (default: the committed gda-yolo11n)")
    p.add_argument("--target-timeout", type=float, default=20.0, help="seconds to wait for fresh targets")
    p.add_argument("--pick-timeout", type=float, default=240.0)
    p.add_argument("--manifest", help="launch manifest (default: the packaged demo manifest)")
    p.add_argument("--time-scale", type=float, help="simulator speed relative to real time")
    p.add_argument("--router", default="tcp/127.0.0.1:7447", help="endpoint of the in-process router")
    p.add_argument("-o", "--out", default="runs/tree", help="base folder: each run writes <out>/<time>/")
    p.set_defaults(func=lambda args: _with_stack(args, _run_trees))


def _run_trees(session, robot: str, args: argparse.Namespace) -> int:
    from .experiment import ExperimentError, HarvestExperiment
    from .tree import TreeHarvest, summary_markdown

    out = Path(args.out) / time.strftime("%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    exp = HarvestExperiment(session, robot, perception=args.perception)
    results = []
    try:
        found = exp.service_config("perception") or {}
        if found.get("mode", "model") != args.perception:
            log.error("the running perception is in mode %r, not %r", found.get("mode"), args.perception)
            return 2
        runner = TreeHarvest(exp)
        for k in range(args.trees):
            r = runner.run(args.seed + k, args.fruits, args.target_timeout, args.pick_timeout)
            results.append(r)
            with (out / "trees.jsonl").open("a") as f:
                f.write(json.dumps(r.to_dict()) + "\n")
    except ExperimentError as exc:
        log.error("%s", exc)
        return 2
    finally:
        exp.close()
    md = summary_markdown(results)
    (out / "results.md").write_text(md)
    print(md)
    print(f"results in {out}/")
    return 0


def report(run_dir: Path) -> str:
    """Re-make results.md / results.json of a run from its trials.jsonl (classes by this version)."""
    from .records import TrialLog, classify, results_json, summarise, timing_split, to_markdown

    records = TrialLog(run_dir / "trials.jsonl").load()
    for r in records:
        r.failure_class = classify(r)
    meta = json.loads((run_dir / "run.json").read_text()) if (run_dir / "run.json").is_file() else {}
    rows, timing = summarise(records), timing_split(records)
    md = to_markdown(rows, records, timing)
    (run_dir / "results.md").write_text(md)
    (run_dir / "results.json").write_text(results_json(rows, records, meta, timing))
    return md
