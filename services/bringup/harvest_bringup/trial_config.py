"""Typed configs of ``harvest demo``, ``harvest experiment`` and ``harvest run-tree``: their flags are generated
from these fields (``harvest_core.config.add_config_arguments``), as the services' are, and each value is
validated here, naming its field."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

from harvest_core.config import NON_NEGATIVE, POSITIVE, UNIT, Check, OneOf, Range, check_fields
from harvest_core.errors import ConfigError
from harvest_core.occlusion import LEVEL_NAMES

__all__ = ["DemoConfig", "ExperimentConfig", "NbvConfig", "StackConfig", "TreeConfig", "TrialConfig", "FLAG_ALIASES"]

PERCEPTION_MODES = ("model", "oracle")
DEPTH_STRATEGIES = ("robust", "paper")  # or "": the localiser's own
# Short flag names the docs and earlier versions use, beside the generated --target-timeout-s etc.
FLAG_ALIASES = {"target-timeout": "target_timeout_s", "pick-timeout": "pick_timeout_s"}


def _input_size(value: str) -> bool:
    return value in ("", "depth") or (value.isdigit() and int(value) > 0 and not int(value) % 32)


# A run's ``input_size``: '' (perception's own), 'depth' (per frame) or a positive multiple of 32.
INPUT_SIZE = Check(_input_size, "'depth' or a multiple of 32 (or empty: perception's own)")
Positive = Annotated[float, POSITIVE]
AtLeastOne = Annotated[int, Range(ge=1)]


def _h(default: Any, text: str) -> Any:
    return field(default=default, metadata={"help": text})


@dataclass
class StackConfig:
    """How `harvest demo` / `run-tree` launch the stack (every service its own process, router in-process)."""

    manifest: str = _h("", "launch manifest (default: the packaged demo manifest)")
    time_scale: Annotated[float | None, POSITIVE] = _h(
        None, "simulator speed relative to real time (none: the manifest's)"
    )
    router: str = _h("tcp/127.0.0.1:7447", "endpoint of the in-process router")
    backend: Annotated[str, OneOf(("sim", "franka"))] = _h(
        "sim",
        "the arm's backend: sim (the simulator's arm), or franka (franky-sim over libfranka's protocol, the arm on "
        "pylibfranka, the simulator mirroring it: the packaged demo-franka manifest)",
    )


@dataclass
class _PerceptionChoice:
    perception: Annotated[str, OneOf(PERCEPTION_MODES)] = _h(
        "model", "model: the ONNX model; oracle: the simulator's ground-truth masks (sim only)"
    )
    model: str = _h("", "ONNX model for perception: a path or a packaged id (default: the committed gda-yolo11n)")
    depth_strategy: Annotated[str, OneOf(DEPTH_STRATEGIES, empty=True)] = _h(
        "",
        "the localiser's depth strategy for this run: robust or paper (default: the localiser's own config, "
        "robust); recorded in run.json",
    )
    input_size: Annotated[str, INPUT_SIZE] = _h(
        "",
        "perception's input size for this run: N (a multiple of 32, a dynamic-input model) or 'depth' (per frame "
        "from the depth image, docs/perception.md); default: perception's own config; recorded in run.json",
    )

    def perception_overrides(self) -> list[str]:
        """``--set`` overrides for the perception process that ``input_size`` asks for."""
        if self.input_size == "depth":
            return ["input_size_from_depth=true"]
        if self.input_size:
            return [f"input_size={int(self.input_size)}", "input_size_from_depth=false"]
        return []

    def _check_perception(self) -> None:
        """The rules between the perception fields (their own ranges are declared)."""
        if self.perception == "oracle" and self.model:
            raise ConfigError("model", "--model and --perception oracle exclude each other")
        if self.model and not Path(self.model).is_file():
            try:  # a packaged model's id (gda-yolo11n), as `harvest run perception --model` takes it
                from harvest_perception.config import model_not_found, resolve_model_path
            except ImportError:
                raise ConfigError("model", f"no such file: {self.model}") from None
            path = resolve_model_path(self.model)
            if not path.is_file():
                raise ConfigError("model", model_not_found(self.model))
            self.model = str(path)
        if self.input_size and self.perception == "oracle":
            raise ConfigError("input_size", "the oracle runs no model")


@dataclass
class NbvConfig:
    """When and how a trial looks again (``--views`` > 1): docs/next-best-view.md."""

    min_score: Annotated[float, UNIT] = _h(0.5, "look again when the best target's detection score is below this")
    min_quality: Annotated[float, UNIT] = _h(
        0.4, "... or its quality (score x depth support x sqrt(1 - occlusion)) is below this"
    )
    max_occlusion: Annotated[float, UNIT] = _h(0.5, "... or its occlusion estimate is above this")
    missing_wait_s: Positive = _h(4.0, "with no target this long after the first targets message: look again")
    angles_deg: Annotated[tuple[float, ...], Check(bool, "non-empty"), Range(gt=0, lt=90)] = _h(
        (25.0, 40.0), "turns of the viewing direction around the fruit (comma list)"
    )
    standoff_m: Annotated[float, NON_NEGATIVE] = _h(
        0.0, "camera-to-fruit-centre distance of the views (0: the first view's, clamped)"
    )
    min_standoff_m: float = _h(0.25, "nearest standoff (the fingers stay clear of the fruit)")
    max_standoff_m: float = _h(0.55, "farthest standoff")
    min_separation_deg: Annotated[float, NON_NEGATIVE] = _h(
        15.0, "views at least this far apart in direction (and from the first view)"
    )
    prior_radius_m: Positive = _h(0.04, "fruit radius assumed where no target gives one (a missing target)")
    match_radius_m: Positive = _h(0.06, "a view's target is the fruit when its centre is this close to the expected")
    agree_m: Positive = _h(0.025, "views whose centres agree this closely are fused; the others are left out")
    view_timeout_s: Positive = _h(4.0, "seconds to wait for a target from a view the camera reached")
    move_timeout_s: Positive = _h(60.0, "seconds to wait for the arm to reach a view")
    stop_when_clear: bool = _h(True, "stop looking once a view's target passes the thresholds above")

    def __post_init__(self) -> None:
        check_fields(self, "nbv.")  # the table's path in the trial configs
        if not 0 < self.min_standoff_m <= self.max_standoff_m:
            raise ConfigError("nbv.max_standoff_m", "must be >= nbv.min_standoff_m > 0")
        for name in (
            "missing_wait_s",
            "prior_radius_m",
            "match_radius_m",
            "agree_m",
            "view_timeout_s",
            "move_timeout_s",
        ):
            if not getattr(self, name) > 0:
                raise ConfigError(f"nbv.{name}", f"must be > 0, got {getattr(self, name)}")
        if self.min_separation_deg < 0:
            raise ConfigError("nbv.min_separation_deg", f"must be >= 0, got {self.min_separation_deg}")


@dataclass
class TrialConfig(_PerceptionChoice):
    """Seeded harvesting trials per occlusion level (the paper's Table III protocol)."""

    levels: Annotated[tuple[str, ...], Check(bool, "non-empty"), OneOf(LEVEL_NAMES)] = _h(
        LEVEL_NAMES, "occlusion levels to test (comma list)"
    )
    trials_per_level: AtLeastOne = _h(1, "trials per level")
    seed: Annotated[int, NON_NEGATIVE] = _h(0, "base seed: the same seed gives the same scenes")
    target_timeout_s: Positive = _h(90.0, "seconds to wait for a fresh target")
    pick_timeout_s: Positive = _h(240.0, "seconds to wait for the arm's final result")
    out: Path = _h(Path("runs/demo"), "base folder: each run writes <out>/<time>/")
    run_dir: Path | None = _h(
        None, "write this run exactly here; if it holds a trials.jsonl of the same run, resume after its last trial"
    )
    views: Annotated[int, Range(ge=1, le=9)] = _h(
        1, "views per fruit at most: 1 picks from the first view (the paper); N > 1 may look again"
    )
    nbv: NbvConfig = field(default_factory=NbvConfig)
    rerun_classes: tuple[str, ...] = _h(
        (),
        "on resume, run again the recorded trials that failed with these classes (comma list, e.g. timeout: the "
        "machine could not keep up); the records they replace move to trials.rerun.jsonl and are counted",
    )

    def __post_init__(self) -> None:
        check_fields(self)  # every field's declared range or choices (a DemoConfig's stack fields too)
        self._check_perception()
        from harvest_bringup.records import FAILURE_CLASSES  # lazily: the choices of a light config

        bad_classes = [c for c in self.rerun_classes if c not in FAILURE_CLASSES]
        if bad_classes:
            raise ConfigError("rerun_classes", f"{bad_classes} not among {', '.join(FAILURE_CLASSES)}")


@dataclass
class DemoConfig(StackConfig, TrialConfig):
    """`harvest demo`: launch the stack, run trials, stop."""

    def __post_init__(self) -> None:
        TrialConfig.__post_init__(self)


@dataclass
class ExperimentConfig(TrialConfig):
    """`harvest experiment`: trials against a stack that is already running."""

    trials_per_level: AtLeastOne = _h(54, "trials per level (the paper: 54)")
    robot: str = _h("panda0", "robot id of the running stack")


@dataclass
class TreeConfig(StackConfig, _PerceptionChoice):
    """`harvest run-tree`: pick every reachable fruit of seeded trees."""

    trees: AtLeastOne = _h(5, "number of trees (seeds --seed, --seed+1, ...)")
    fruits: AtLeastOne = _h(6, "fruits per tree")
    seed: int = 0
    target_timeout_s: float = _h(20.0, "seconds to wait for fresh targets")
    pick_timeout_s: float = _h(240.0, "seconds to wait for the arm's final result")
    out: Path = _h(Path("runs/tree"), "base folder: each run writes <out>/<time>/")
    run_dir: Path | None = _h(
        None,
        "write this run exactly here (run.json, trees.jsonl, results.json, results.md); a trees.jsonl of "
        "the same run there is resumed after its last tree",
    )
    driver: Annotated[str, OneOf(("harvester", "direct"))] = _h(
        "harvester",
        "who picks: harvester (the robot's task service, started with the stack; bringup resets, starts, scores) "
        "or direct (bringup sends each HARVEST itself)",
    )
    views: Annotated[int, Range(ge=1, le=5)] = _h(
        1, "views per fruit with the harvester (N > 1: next-best views of an occluded fruit)"
    )
    fruit_box: Annotated[str, OneOf(("home_view", "wide"), empty=True)] = _h(
        "",
        "where the simulator hangs the fruit: home_view (all in the home view) or wide (left and right of it: the "
        "scan is needed); default: the simulator's (home_view); recorded in run.json",
    )
    scan: tuple[str, ...] = _h(
        (), "the harvester's scan poses for each tree, in order (comma list, e.g. home,left,right); default: its own"
    )
    run_timeout_s: Positive = _h(1200.0, "seconds a tree may take with the harvester before it is stopped")

    def __post_init__(self) -> None:
        check_fields(self)  # every field's declared range or choices
        self._check_perception()
        if self.driver == "direct" and self.views != 1:
            raise ConfigError("views", "views > 1 needs --driver harvester")
        if self.scan and self.driver != "harvester":
            raise ConfigError("scan", "a scan needs --driver harvester")
