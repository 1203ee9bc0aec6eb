"""The harvester's typed configuration (``harvest run harvester``), validated at start; an error names the field."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated

from harvest_core.config import NON_NEGATIVE, POSITIVE, UNIT, Check, Range, ServiceConfig, check_fields
from harvest_core.errors import ConfigError
from harvest_core.robot import N_JOINTS

HOME = "home"
Positive = Annotated[float, POSITIVE]
# A pose's joints: none, or one finite number per joint (left as given: the owner's list)
JOINTS_OR_NONE = Check(
    lambda v: not v or (len(v) == N_JOINTS and all(math.isfinite(x) for x in v)), f"empty or {N_JOINTS} finite numbers"
)


@dataclass
class ScanPose:
    """A named camera pose of the scan, as an arm configuration. ``joints_rad``: absolute joint positions (7);
    ``home_offset_rad``: offsets (7) added to the home configuration measured after the arm's HOME (a pose that
    follows the robot's home); neither: the home itself (``ARM_COMMAND_HOME``). The arm plans and checks every
    move (limits, workspace, its own IK for the home): an unreachable pose is refused there and skipped here."""

    name: Annotated[
        str, Check(lambda n: bool(n) and not any(c in n for c in " /*,"), "a non-empty word (no spaces, '/', '*', ',')")
    ] = HOME
    joints_rad: Annotated[list[float], JOINTS_OR_NONE] = field(default_factory=list)
    home_offset_rad: Annotated[list[float], JOINTS_OR_NONE] = field(default_factory=list)

    def validate(self, where: str) -> None:
        """Checked by the config that holds it (``where``: its path there), not on construction."""
        check_fields(self, where + ".")
        if self.joints_rad and self.home_offset_rad:
            raise ConfigError(f"{where}.joints_rad", "give joints_rad or home_offset_rad, not both")

    @property
    def is_home(self) -> bool:
        return not self.joints_rad and not self.home_offset_rad


def _default_poses() -> list[ScanPose]:
    # the home view, and the base turned either way: the camera sweeps the canopy across
    return [
        ScanPose(HOME),
        ScanPose("left", home_offset_rad=[0.30, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        ScanPose("right", home_offset_rad=[-0.30, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
    ]


def _default_look_offsets() -> list[ScanPose]:
    # extra views of an occluded fruit: small turns of the base and the wrist from the pose it was seen from
    return [
        ScanPose("look-left", home_offset_rad=[0.12, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        ScanPose("look-right", home_offset_rad=[-0.12, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        ScanPose("look-up", home_offset_rad=[0.0, 0.0, 0.0, 0.0, 0.0, -0.15, 0.0]),
        ScanPose("look-down", home_offset_rad=[0.0, 0.0, 0.0, 0.0, 0.0, 0.15, 0.0]),
    ]


@dataclass
class NbvLookConfig:
    """The looking state's next-best-view planner (docs/next-best-view.md), used when the ``nbv`` extra
    (harvest-arm: the arm's IK for the views' reachability) is installed and ``planner`` is true; else the
    looking state takes the fixed ``look_offsets``."""

    planner: bool = True  # plan the views around the fruit (False: the fixed look_offsets)
    # turns of the viewing direction
    angles_deg: Annotated[list[float], Check(bool, "non-empty"), Range(gt=0, lt=90)] = field(
        default_factory=lambda: [25.0, 40.0]
    )
    # camera-to-fruit-centre distance of the views (0: the first view's, clamped)
    standoff_m: Annotated[float, NON_NEGATIVE] = 0.0
    min_standoff_m: float = 0.25
    max_standoff_m: float = 0.55
    min_separation_deg: Positive = 15.0  # views at least this far apart in direction (and from the first view)
    agree_m: Positive = 0.025  # views whose centres agree this closely are fused; the others are left out
    prior_radius_m: Positive = 0.04  # the fruit's radius where no view fitted one
    # besides an occlusion above max_occlusion, a fruit whose target scores below these gets extra views too
    min_score: Annotated[float, UNIT] = 0.5  # the detection score
    # the localiser's quality (score x depth support x sqrt(1 - occlusion))
    min_quality: Annotated[float, UNIT] = 0.4
    # an empty view (no target at all) with views > 1: views around the canopy on the optical axis, and a fruit
    # seen there is picked from there (the experiment's scenes keep their fruit in the home view)
    look_missing: bool = True
    match_radius_m: Positive = 0.06  # a view's target is the looked-at fruit when its centre is this close
    # the camera whose depth image predicts the views' exposure
    camera_id: Annotated[str, Check(lambda c: bool(c) and "/" not in c, "a non-empty word")] = "wrist"

    def validate(self) -> None:
        """Checked by the harvester's config (as ``nbv``), not on construction."""
        check_fields(self, "nbv.")
        if not 0 < self.min_standoff_m <= self.max_standoff_m:
            raise ConfigError("nbv.max_standoff_m", "must be >= nbv.min_standoff_m > 0")


@dataclass
class HarvesterConfig(ServiceConfig):
    poses: list[ScanPose] = field(default_factory=_default_poses)
    # the poses a start without scan_poses visits
    scan: Annotated[list[str], Check(bool, "at least one pose name")] = field(default_factory=lambda: [HOME])
    # extra views of a fruit (``views`` > 1): offsets from the scan pose it was seen from (home_offset_rad)
    look_offsets: list[ScanPose] = field(default_factory=_default_look_offsets)
    views: int = 1  # views per fruit when a start gives none (1: the first only)
    max_views: int = 5
    max_occlusion: Annotated[float, UNIT] = 0.5  # a fruit more occluded than this gets extra views (when views > 1)
    merge_radius_m: Annotated[float, Range(gt=0, le=0.2)] = (
        0.03  # observations whose fruit centres are this close are one fruit
    )
    max_attempts: Annotated[int, Range(ge=1)] = (
        1  # pick attempts per fruit (run-tree: a failed fruit is not tried again)
    )
    rescans: Annotated[int, NON_NEGATIVE] = 1  # passes over the scan after the first
    target_timeout_s: Positive = 5.0  # no targets from a frame after a move this long: waiting, with the reason
    empty_view_s: Positive = 1.5  # targets keep coming without a target this long: the view is empty, move on
    move_timeout_s: Positive = 60.0
    pick_timeout_s: Positive = 180.0
    arm_state_timeout_s: Positive = 2.0  # no arm state this long: a start is refused (the arm is not there)
    progress_period_s: Positive = 1.0
    clock_tolerance_s: Annotated[float, Range(ge=0, le=5)] = (
        0.5  # targets stamped further ahead of the robot clock are ignored
    )
    max_targets_per_view: Annotated[int, Range(ge=1)] = (
        64  # targets of one message merged at most (a flood cannot grow the map)
    )
    continuous_rest_s: Positive = 5.0  # continuous mode: wait this long after a pass that found nothing
    nbv: NbvLookConfig = field(default_factory=NbvLookConfig)  # the looking state's planner

    def __post_init__(self) -> None:
        super().__post_init__()
        names = set()
        for i, p in enumerate(self.poses):
            p.validate(f"poses[{i}]")
            if p.name in names:
                raise ConfigError(f"poses[{i}].name", f"'{p.name}' is defined twice")
            names.add(p.name)
        for i, name in enumerate(self.scan):
            if name not in names:
                raise ConfigError(f"scan[{i}]", f"'{name}' is not one of poses: {', '.join(sorted(names))}")
        for i, p in enumerate(self.look_offsets):
            p.validate(f"look_offsets[{i}]")
            if not p.home_offset_rad:
                raise ConfigError(f"look_offsets[{i}].home_offset_rad", "a look is an offset (7 numbers)")
        if not 1 <= self.max_views <= 1 + len(self.look_offsets):
            raise ConfigError("max_views", f"must be 1..{1 + len(self.look_offsets)} (1 + the look offsets)")
        if not 1 <= self.views <= self.max_views:
            raise ConfigError("views", f"must be 1..max_views ({self.max_views})")
        self.nbv.validate()

    def pose(self, name: str) -> ScanPose | None:
        return next((p for p in self.poses if p.name == name), None)
