"""``harvest demo`` (launch everything, run trials, stop) and ``harvest experiment`` (trials on a running stack)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import time
from importlib.resources import files
from pathlib import Path
from typing import Any, TypeVar

log = logging.getLogger("harvest.demo")
DEFAULT_MANIFEST = "manifests/demo.toml"
MANIFESTS = {"sim": DEFAULT_MANIFEST, "franka": "manifests/demo-franka.toml"}  # by --backend


C = TypeVar("C")


def _config_flags(p: argparse.ArgumentParser, cls: type[Any], tool: str) -> None:
    """--config / --set and one flag per typed field (harvest_core.config generates them, as for services)."""
    from harvest_core.config import FLAG_DEST, add_config_arguments

    from .trial_config import FLAG_ALIASES

    p.add_argument("-c", "--config", metavar="FILE.toml", help=f"a TOML file: its [{tool}] table or top level")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="override a config field")
    names = {f.name for f in dataclasses.fields(cls)}
    if "out" in names:
        p.add_argument("-o", dest=FLAG_DEST + "out", metavar="PATH", help="the same as --out")
    aliases = {k: v for k, v in FLAG_ALIASES.items() if v in names}
    layers = f"defaults < --config FILE.toml < HARVEST_{tool.upper().replace('-', '_')}__<FIELD> < --set < flags"
    add_config_arguments(p, cls, aliases, title=f"{cls.__name__} fields", description=layers)


def _config(cls: type[C], tool: str, args: argparse.Namespace) -> C:
    from harvest_core.config import load_config, overrides_from_flags

    cfg = load_config(cls, tool.replace("-", "_"), args.config, [*args.set, *overrides_from_flags(args)])
    from harvest_core.config import config_summary

    log.info("%s %s", tool, config_summary(cfg))  # one line; the whole config at DEBUG
    log.debug("%s config: %s", tool, cfg)
    return cfg


def register_demo(sub: argparse._SubParsersAction) -> None:
    from harvest_core.logs import set_default_manifest

    from .trial_config import DemoConfig

    set_default_manifest(str(files("harvest_bringup") / DEFAULT_MANIFEST))  # what `harvest logs` shows by default

    p = sub.add_parser(
        "demo",
        help="closed-loop harvest in simulation: all services as separate processes on loopback",
        description="Start sim, perception, localiser and arm as separate processes (the Zenoh router runs "
        "inside this command: nothing external needed), run harvesting trials at each occlusion level, print "
        "the Table III summary, write results under --out, and stop everything.",
    )
    _config_flags(p, DemoConfig, "demo")
    p.set_defaults(func=_demo)


def register_experiment(sub: argparse._SubParsersAction) -> None:
    from harvest_core.session import add_zenoh_arguments

    from .trial_config import ExperimentConfig

    p = sub.add_parser(
        "experiment",
        help="the paper's harvesting experiment (Table III) against a running simulated stack",
        description="Run harvesting trials against services already running (e.g. `harvest launch "
        "deploy/launch/sim-stack.toml`): 54 trials per occlusion level by default, as in the paper.",
    )
    _config_flags(p, ExperimentConfig, "experiment")
    add_zenoh_arguments(p)
    p.set_defaults(func=_experiment)


def _run_dir(cfg) -> Path:
    if cfg.run_dir:
        return Path(cfg.run_dir)
    return Path(cfg.out) / time.strftime("%Y%m%d-%H%M%S")


def _run_trials(session, robot: str, cfg, stop=None) -> int:
    from .experiment import ExperimentError, HarvestExperiment
    from .plots import plot_results
    from .records import TrialLog, classify, rerun_summary, results_json, summarise, timing_split, to_markdown

    levels = list(cfg.levels)
    out = _run_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    meta: dict = {
        "levels": levels,
        "trials_per_level": cfg.trials_per_level,
        "seed": cfg.seed,
        "perception": cfg.perception,
        "model": cfg.model,
    }
    if cfg.depth_strategy:  # only when set, so that runs recorded before the field existed still resume
        meta["depth_strategy"] = cfg.depth_strategy
    if cfg.input_size:  # likewise
        meta["input_size"] = cfg.input_size
    if cfg.views > 1:  # likewise: a single-view run's run.json is what it was before --views
        from dataclasses import asdict

        meta["views"] = cfg.views
        meta["nbv"] = json.loads(json.dumps(asdict(cfg.nbv)))  # tuples as lists: as run.json reads back
    run_file = out / "run.json"
    if run_file.is_file():
        before = json.loads(run_file.read_text())
        if {k: before.get(k) for k in meta} != meta:
            log.error("%s holds another run (%s); use a new --run-dir to start this one", out, before)
            return 2
    run_file.write_text(json.dumps(meta, indent=2))
    trials = TrialLog(out / "trials.jsonl")
    moved = trials.take_for_rerun(cfg.rerun_classes)
    if moved:
        log.info(
            "running %d recorded trials again (%s: %s); the records they replace are in %s",
            len(moved),
            ", ".join(cfg.rerun_classes),
            " ".join(str(r.trial) for r in moved),
            trials.rerun_path,
        )
    done = trials.load()
    if done:
        log.info("resuming %s: %d trials already recorded", out, len(done))
    exp = HarvestExperiment(session, robot, perception=cfg.perception)
    try:
        found = exp.check_stack(cfg.model or None, depth_strategy=cfg.depth_strategy or None)
        meta["perception_config"] = found["perception"]
        meta["harvester_config"] = found["harvester"]
        exp.views = cfg.views
        records = exp.run(
            levels,
            cfg.trials_per_level,
            cfg.seed,
            cfg.target_timeout_s,
            cfg.pick_timeout_s,
            done,
            trials.append,
            stop=stop,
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
    if replaced := trials.reruns():
        meta["reruns"] = rerun_summary(replaced)
    (out / "results.json").write_text(results_json(rows, records, meta, timing))
    md = to_markdown(rows, records, timing)
    (out / "results.md").write_text(md)
    plot_results(rows, out / "harvest_success.png")
    print(md)
    planned = len(levels) * cfg.trials_per_level
    if stop is not None and stop.is_set() and len(records) < planned:
        print(f"interrupted: {len(records)} of {planned} trials recorded; the same command resumes the run")
    print(f"results in {out}/")
    return 0


def _demo(args: argparse.Namespace) -> int:
    from .trial_config import DemoConfig

    return _with_stack(_config(DemoConfig, "demo", args), _run_trials)


def _fixed_input(model: str) -> bool:
    """Whether an ONNX file's input height and width are fixed (it cannot take another input size)."""
    import onnxruntime as ort

    shape = ort.InferenceSession(model, providers=["CPUExecutionProvider"]).get_inputs()[0].shape
    return all(isinstance(d, int) for d in shape[2:])


def _with_stack(args, body) -> int:
    """Launch the demo stack (``manifest``), run ``body(session, robot, cfg)``, stop everything."""
    from harvest_core.commands import stop_on_signals
    from harvest_core.launch import Launcher, LaunchError, load_manifest

    backend = getattr(args, "backend", "sim")
    manifest_path = args.manifest or str(files("harvest_bringup") / MANIFESTS[backend])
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
        elif proc.name == "perception":
            if args.model:
                proc.cmd += ["--model", args.model]
            overrides = args.perception_overrides()
            if args.model and not overrides and "--input-size-from-depth" in proc.cmd and _fixed_input(args.model):
                log.info("%s has a fixed input size: perception runs every frame at it", args.model)
                overrides = ["input_size_from_depth=false"]
            for override in overrides:
                proc.cmd += ["--set", override]
        fruit_box: str = getattr(args, "fruit_box", None) or ""
        if proc.name == "sim" and fruit_box:
            proc.cmd += ["--set", f"fruit_box={fruit_box}"]
        if proc.name == "sim" and args.time_scale:
            proc.cmd += ["--set", f"time_scale={args.time_scale}"]
        if proc.service == "harvester":  # a manifest's own harvester gets the trial config's look settings too
            proc.cmd += _harvester_overrides(getattr(args, "nbv", None))
        if proc.service == "localiser" and args.depth_strategy:
            proc.cmd += ["--set", f"localisation.depth_strategy={args.depth_strategy}"]
    if getattr(args, "driver", "harvester") == "harvester" and not any(
        p.service == "harvester" for p in manifest.processes
    ):
        from harvest_core.launch import ProcessSpec

        # the robot's task service picks (it starts idle: each trial or tree starts a run)
        cmd = ["harvest", "run", "harvester", *_harvester_overrides(getattr(args, "nbv", None))]
        manifest.processes.append(ProcessSpec("harvester", cmd, service="harvester"))
    stop = stop_on_signals(hangup=True)
    launcher = Launcher(manifest, stop)
    try:
        launcher.start()
        if backend != "sim":
            from .external_robot import before_trials

            before_trials(launcher.session, manifest.launch.robot_id)
        code = body(launcher.session, manifest.launch.robot_id, args, stop)
        if backend != "sim":
            from .external_robot import record_loop_timing

            record_loop_timing(launcher.session, manifest.launch.robot_id, getattr(args, "run_dir", None))
        return code
    except LaunchError as exc:
        log.error("%s", exc)
        return 1
    finally:
        launcher.stop()


def _harvester_overrides(nbv) -> list[str]:
    """``--set`` flags that give the harvester the trial config's next-best-view settings (``--nbv.*``): the
    harvester decides when and how to look, and `harvest demo`'s flags reach it here."""
    if nbv is None:
        return []
    pairs = {
        "max_occlusion": nbv.max_occlusion,
        "empty_view_s": nbv.missing_wait_s,
        "move_timeout_s": nbv.move_timeout_s,
        "nbv.min_score": nbv.min_score,
        "nbv.min_quality": nbv.min_quality,
        "nbv.angles_deg": ",".join(f"{a:g}" for a in nbv.angles_deg),
        "nbv.standoff_m": nbv.standoff_m,
        "nbv.min_standoff_m": nbv.min_standoff_m,
        "nbv.max_standoff_m": nbv.max_standoff_m,
        "nbv.min_separation_deg": nbv.min_separation_deg,
        "nbv.prior_radius_m": nbv.prior_radius_m,
        "nbv.match_radius_m": nbv.match_radius_m,
        "nbv.agree_m": nbv.agree_m,
    }
    out: list[str] = []
    for k, v in pairs.items():
        out += ["--set", f"{k}={v}"]
    return out


def _experiment(args: argparse.Namespace) -> int:
    from harvest_core.commands import stop_on_signals
    from harvest_core.session import ZenohSettings, open_session, settings_from_args

    from .trial_config import ExperimentConfig

    cfg = _config(ExperimentConfig, "experiment", args)
    stop = stop_on_signals()
    with open_session(settings_from_args(args, ZenohSettings())) as session:
        return _run_trials(session, cfg.robot, cfg, stop)


def register_run_tree(sub: argparse._SubParsersAction) -> None:
    from .trial_config import TreeConfig

    p = sub.add_parser(
        "run-tree",
        help="harvest whole trees in simulation: every reachable fruit, one after the other",
        description="Launch the demo stack, then on each of --trees seeded trees with --fruits fruits pick every "
        "reachable fruit in view one after the other (re-perceiving after each pick, least occluded first), until "
        "no fresh untried target remains. Prints fruits picked per minute (sim and wall) and the share picked.",
    )
    _config_flags(p, TreeConfig, "run-tree")
    p.set_defaults(func=lambda args: _with_stack(_config(TreeConfig, "run-tree", args), _run_trees))


def _run_trees(session, robot: str, args: argparse.Namespace, stop=None) -> int:
    from .experiment import ExperimentError, HarvestExperiment
    from .tree import HarvesterClient, HarvesterTree, TreeHarvest, summary_markdown, tree_totals

    out = Path(args.run_dir) if args.run_dir else Path(args.out) / time.strftime("%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    meta = {
        "trees": args.trees,
        "fruits": args.fruits,
        "seed": args.seed,
        "perception": args.perception,
        "model": args.model,
        "driver": args.driver,
        "views": args.views,
    }
    if args.fruit_box:  # only when set, so that runs recorded before the field existed still resume
        meta["fruit_box"] = args.fruit_box
    if args.scan:
        meta["scan"] = list(args.scan)
    run_file = out / "run.json"
    if run_file.is_file() and json.loads(run_file.read_text()) != meta:
        log.error("%s holds another run (%s); use a new --run-dir to start this one", out, run_file.read_text())
        return 2
    run_file.write_text(json.dumps(meta, indent=2))
    done = _load_trees(out / "trees.jsonl")
    if done:
        log.info("resuming %s: %d trees already recorded", out, len(done))
    exp = HarvestExperiment(session, robot, perception=args.perception)
    results = list(done.values())
    closers: list = []
    try:
        found = exp.service_config("perception") or {}
        if found.get("mode", "model") != args.perception:
            log.error("the running perception is in mode %r, not %r", found.get("mode"), args.perception)
            return 2
        client = HarvesterClient(session, robot) if args.driver == "harvester" else None
        if client is not None:
            closers.append(client.close)
        for k in range(args.trees):
            if args.seed + k in done:
                continue
            if stop is not None and stop.is_set():
                log.info("stopped before tree %d: rerun the same command to resume from there", args.seed + k)
                break
            if client is not None:
                r = HarvesterTree(exp, client, views=args.views, scan=args.scan).run(
                    args.seed + k, args.fruits, args.run_timeout_s
                )
            else:
                r = TreeHarvest(exp).run(args.seed + k, args.fruits, args.target_timeout_s, args.pick_timeout_s)
            results.append(r)
            with (out / "trees.jsonl").open("a") as f:
                f.write(json.dumps(r.to_dict()) + "\n")
    except ExperimentError as exc:
        log.error("%s", exc)
        return 2
    finally:
        for close in closers:
            close()
        exp.close()
    md = summary_markdown(results)
    (out / "results.md").write_text(md)
    (out / "results.json").write_text(
        json.dumps({"run": meta, **tree_totals(results), "trees": [r.to_dict() for r in results]}, indent=2)
    )
    print(md)
    print(f"results in {out}/")
    return 0


def _load_trees(path: Path) -> dict:
    """The trees of a run recorded so far (by seed): an interrupted run resumes after them."""
    from .tree import TreeResult

    if not path.is_file():
        return {}
    fields = set(TreeResult.__dataclass_fields__)
    out = {}
    for line in path.read_text().splitlines():
        if line.strip():
            d = json.loads(line)
            out[d["seed"]] = TreeResult(**{k: v for k, v in d.items() if k in fields})
    return out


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


def register_results(sub: argparse._SubParsersAction) -> None:
    """``harvest results``: docs/results.md and the README's Measured table from the committed results in lab/."""
    from .results_page import register

    register(sub)
