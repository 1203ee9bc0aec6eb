"""Control requests checked before anything changes: a request is either a :class:`StartPlan` (or a bare action)
or a :class:`Refusal` with its code and the reason in words. Pure; never raises on any request."""

from __future__ import annotations

from dataclasses import dataclass

from harvest.v1 import harvester_pb2

from .config import HarvesterConfig

MODES = {
    harvester_pb2.HARVEST_MODE_ONE: "one",
    harvester_pb2.HARVEST_MODE_TREE: "tree",
    harvester_pb2.HARVEST_MODE_CONTINUOUS: "continuous",
}
MODE_PROTO = {v: k for k, v in MODES.items()}
ACTIONS = {
    harvester_pb2.HARVESTER_ACTION_START: "start",
    harvester_pb2.HARVESTER_ACTION_PAUSE: "pause",
    harvester_pb2.HARVESTER_ACTION_RESUME: "resume",
    harvester_pb2.HARVESTER_ACTION_STOP: "stop",
    harvester_pb2.HARVESTER_ACTION_STATUS: "status",
}


@dataclass(frozen=True)
class Refusal:
    code: harvester_pb2.ControlRefusal
    reason: str

    @property
    def name(self) -> str:
        return harvester_pb2.ControlRefusal.Name(self.code).removeprefix("CONTROL_REFUSAL_").lower()


@dataclass(frozen=True)
class StartPlan:
    mode: str  # one | tree | continuous
    max_picks: int  # 0: no limit
    views: int
    scan: tuple[str, ...]
    requested_by: str = ""


def action_of(req: harvester_pb2.HarvesterControlRequest) -> str | Refusal:
    name = ACTIONS.get(req.action)
    if name is None:
        return Refusal(
            harvester_pb2.CONTROL_REFUSAL_UNKNOWN_ACTION,
            f"unknown action {int(req.action)}; one of start, pause, resume, stop, status",
        )
    return name


def check_start(req: harvester_pb2.HarvesterControlRequest, cfg: HarvesterConfig) -> StartPlan | Refusal:
    """The start a request asks for, every field checked, or why it is refused."""
    mode = MODES.get(req.mode)
    if mode is None:
        return Refusal(
            harvester_pb2.CONTROL_REFUSAL_UNKNOWN_MODE,
            f"unknown mode {int(req.mode)}: one of one, tree, continuous",
        )
    if req.max_picks < 0:
        return Refusal(harvester_pb2.CONTROL_REFUSAL_BAD_COUNT, f"max_picks {req.max_picks} is negative")
    if req.views < 0:
        return Refusal(harvester_pb2.CONTROL_REFUSAL_BAD_COUNT, f"views {req.views} is negative")
    views = req.views or cfg.views
    if views > cfg.max_views:
        return Refusal(
            harvester_pb2.CONTROL_REFUSAL_BAD_COUNT, f"views {views} is above the config's max_views {cfg.max_views}"
        )
    scan = tuple(req.scan_poses) or tuple(cfg.scan)
    known = {p.name for p in cfg.poses}
    unknown = [n for n in scan if n not in known]
    if unknown:
        shown = ", ".join(repr(n[:40]) for n in unknown[:3])
        return Refusal(
            harvester_pb2.CONTROL_REFUSAL_UNKNOWN_POSE,
            f"unknown scan pose {shown}; the config has {', '.join(sorted(known))}",
        )
    if len(scan) > 64:
        return Refusal(harvester_pb2.CONTROL_REFUSAL_BAD_COUNT, f"{len(scan)} scan poses: 64 at most")
    return StartPlan(mode, int(req.max_picks), int(views), scan, req.requested_by[:64])
