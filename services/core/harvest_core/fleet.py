"""``harvest status --fleet``: every robot on the network in one table (issue 36).

Per robot: its live services and their states, the arm's mode, the harvester's progress (state, picked /
failed / skipped / pending, fruits per minute, from ``harvester/progress``, else the harvester's health), and
which perception service serves its cameras (an edge box's shared service lists ``camera:<robot>/<camera>``
entries in its health: the robot it serves is shown with it, even though that service lives under the edge
box's own id).

Pure: rows from ``status_rows`` (commands.py) and the latest HarvesterProgress per robot; no Zenoh.
"""

from __future__ import annotations

from typing import Any

CAMERA_INFO_PREFIX = "camera:"


def progress_row(p: Any) -> dict[str, Any]:
    """The fields of a HarvesterProgress shown per robot."""
    from harvest.v1 import harvester_pb2

    return {
        "state": harvester_pb2.HarvesterState.Name(p.state).removeprefix("HARVESTER_STATE_").removeprefix("HARVESTER_"),
        "picked": p.picked,
        "failed": p.failed,
        "skipped": p.skipped,
        "pending": p.pending,
        "fruits_per_minute": round(p.fruits_per_minute, 2),
        "elapsed_s": round(p.elapsed_s, 1),
    }


def fleet_rows(rows: list[dict[str, Any]], progress: dict[str, dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """One row per robot: ``services`` (name -> state), ``arm_mode``, ``harvester`` (progress or its health
    state), ``perception`` (the services segmenting its cameras, ``robot/service``), ``hosts``."""
    progress = progress or {}
    robots: dict[str, dict[str, Any]] = {}

    def robot(rid: str) -> dict[str, Any]:
        return robots.setdefault(
            rid, {"robot": rid, "services": {}, "arm_mode": "", "harvester": None, "perception": [], "hosts": []}
        )

    for r in rows:
        me = robot(r["robot"])
        me["services"][r["service"]] = r["state"]
        if r.get("host") and r["host"] not in me["hosts"]:
            me["hosts"].append(r["host"])
        info = r.get("info", {})
        if r["service"] == "arm":
            me["arm_mode"] = r.get("mode") or info.get("mode", "")
        if r["service"] == "harvester" and me["harvester"] is None and info.get("state"):
            me["harvester"] = {"state": info["state"].upper()}
        served = {k.removeprefix(CAMERA_INFO_PREFIX).split("/")[0] for k in info if k.startswith(CAMERA_INFO_PREFIX)}
        if r["service"] == "perception" and not served:
            served = {r["robot"]}  # a one-camera service serves its own robot
        for rid in served:
            who = f"{r['robot']}/{r['service']}"
            if who not in robot(rid)["perception"]:
                robot(rid)["perception"].append(who)
    for rid, p in progress.items():
        robot(rid)["harvester"] = p
    out = sorted(robots.values(), key=lambda x: x["robot"])
    for x in out:
        x["services"] = dict(sorted(x["services"].items()))
        x["perception"].sort()
    return out


def _harvester_text(h: dict[str, Any] | None) -> str:
    if h is None:
        return "-"
    if "picked" in h:
        return (
            f"{h['state']} picked {h['picked']} failed {h['failed']} skipped {h['skipped']} "
            f"pending {h['pending']} ({h['fruits_per_minute']:g}/min)"
        )
    return str(h["state"])


def format_fleet(frows: list[dict[str, Any]]) -> str:
    if not frows:
        return "no live services"
    harvs = [_harvester_text(x["harvester"]) for x in frows]
    width = max(len("harvester"), *(len(h) for h in harvs))
    lines = [f"{'robot':<12} {'arm':<10} {'harvester':<{width}} services"]
    for x, harv in zip(frows, harvs, strict=True):
        svcs = ", ".join(f"{s} {st}" for s, st in x["services"].items()) or "-"
        lines.append(f"{x['robot']:<12} {x['arm_mode'] or '-':<10} {harv:<{width}} {svcs}")
        extra = []
        if x["perception"] and x["perception"] != [f"{x['robot']}/perception"]:
            extra.append("masks from " + ", ".join(x["perception"]))
        if x["hosts"]:
            extra.append("on " + ", ".join(x["hosts"]))
        if extra:
            lines.append(" " * 13 + "; ".join(extra))
    return "\n".join(lines)
