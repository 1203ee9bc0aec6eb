"""Key expressions of the Amodal Harvest network, written once.

Every stream is ``harvest/<robot>/...``. :data:`STREAMS` names each stream with its message type and the
Zenoh QoS it needs, so publishers, subscribers, ``harvest echo`` and the recorder agree.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from google.protobuf.message import Message

from harvest.v1 import (
    arm_pb2,
    camera_pb2,
    harvester_pb2,
    health_pb2,
    joint_pb2,
    perception_pb2,
    sim_pb2,
    targets_pb2,
    views_pb2,
)

ROOT = "harvest"
DEFAULT_ROBOT = "panda0"
DEFAULT_CAMERA = "wrist"


class Delivery(Enum):
    """How a stream behaves under congestion."""

    LATEST = "latest"  # camera frames: drop on congestion, newest wins at the receiver
    RELIABLE = "reliable"  # commands, results, states: block the publisher, queue FIFO at the receiver


@dataclass(frozen=True)
class Stream:
    """A named stream: key template relative to ``harvest/<robot>/``, message type and delivery."""

    name: str
    suffix: str
    message: type[Message]
    delivery: Delivery
    description: str
    # Control-loop streams go out at Zenoh's real-time priority, ahead of camera frames in every queue.
    realtime: bool = False
    # Express: sent at once, never held back to be batched with later messages (the e-stop).
    express: bool = False

    def key(self, robot: str = DEFAULT_ROBOT, camera: str = DEFAULT_CAMERA) -> str:
        return f"{ROOT}/{robot}/" + self.suffix.format(camera=camera)


_STREAMS = [
    Stream("rgbd", "camera/{camera}/rgbd", camera_pb2.RgbdFrame, Delivery.LATEST, "aligned RGB-D frames"),
    Stream("joint_state", "arm/joint_state", joint_pb2.JointState, Delivery.LATEST, "robot joint state", realtime=True),
    Stream(
        "joint_trajectory",
        "arm/joint_trajectory",
        joint_pb2.JointTrajectory,
        Delivery.RELIABLE,
        "joint setpoints for the robot (sim or driver)",
    ),
    Stream("gripper_command", "arm/gripper_command", joint_pb2.GripperCommand, Delivery.RELIABLE, "gripper width"),
    Stream("masks", "perception/masks", perception_pb2.InstanceMasks, Delivery.RELIABLE, "amodal instance masks"),
    Stream(
        "sim_masks",
        "sim/masks",
        perception_pb2.InstanceMasks,
        Delivery.RELIABLE,
        "simulator ground-truth amodal + visible masks per frame (instance_id = fruit id)",
    ),
    Stream(
        "sim_truth",
        "sim/truth",
        sim_pb2.GroundTruth,
        Delivery.LATEST,
        "simulator ground truth at each frame capture: fruit poses and radii, camera and TCP poses (no masks)",
    ),
    Stream("targets", "localiser/targets", targets_pb2.PickingTargets, Delivery.RELIABLE, "picking targets"),
    Stream(
        "views",
        "experiment/views",
        views_pb2.ViewDecision,
        Delivery.RELIABLE,
        "a second look before the pick: the candidate views, the views taken and the fused fruit (per trial)",
    ),
    Stream("arm_command", "arm/command", arm_pb2.ArmCommand, Delivery.RELIABLE, "harvest / home / stop commands"),
    # RESET of a latched e-stop has its own key so that the access-control config can grant it apart from
    # ordinary commands (deploy/zenoh/router-tls-acl.json5); the arm refuses RESET on arm/command.
    # At the e-stop's priority, express: from one sender, RESET and ESTOP keep their order (a RESET never
    # overtakes the ESTOP sent after it; the arm receives both on one link).
    Stream(
        "arm_reset",
        "arm/reset",
        arm_pb2.ArmCommand,
        Delivery.RELIABLE,
        "RESET of a latched e-stop",
        realtime=True,
        express=True,
    ),
    # ESTOP also has its own key, at real-time priority and express: routers forward it ahead of anything queued
    # at a lower priority, unbatched, so a flood on arm/command (or of camera frames) cannot delay it. Any message
    # on it latches the e-stop, even one that does not decode (docs/arm.md). ESTOP on arm/command works too.
    Stream(
        "arm_estop",
        "arm/estop",
        arm_pb2.ArmCommand,
        Delivery.RELIABLE,
        "emergency stop, ahead of every other command",
        realtime=True,
        express=True,
    ),
    Stream("arm_result", "arm/result", arm_pb2.ArmResult, Delivery.RELIABLE, "step and pick results"),
    Stream("arm_state", "arm/state", arm_pb2.ArmState, Delivery.LATEST, "arm state machine"),
    Stream(
        "harvester_progress",
        "harvester/progress",
        harvester_pb2.HarvesterProgress,
        Delivery.RELIABLE,
        "the harvester's state, current fruit, counts, pick timings and fruit map (on each transition and periodically)",
    ),
    Stream("health", "health/{camera}", health_pb2.Health, Delivery.LATEST, "periodic health of a service"),
    # A lost beat is only a missed beat (the watchdog allows several), so DROP under congestion; real-time
    # priority keeps the beats ahead of camera frames in every queue.
    Stream(
        "heartbeat",
        "heartbeat/{camera}",
        health_pb2.Heartbeat,
        Delivery.LATEST,
        "a commander's control loop runs (robot-side watchdogs)",
        realtime=True,
    ),
]

STREAMS: dict[str, Stream] = {s.name: s for s in _STREAMS}


def stream(name: str) -> Stream:
    try:
        return STREAMS[name]
    except KeyError:
        raise KeyError(f"unknown stream '{name}'; known: {', '.join(sorted(STREAMS))}") from None


def stream_for_key(key: str) -> Stream | None:
    """The registry's stream whose template a concrete key (``harvest/panda0/camera/wrist/rgbd``) fills, or None
    for a key outside the contract. ``{camera}`` fills one chunk, as the robot id does."""
    chunks = str(key).split("/")
    if len(chunks) < 3 or chunks[0] != ROOT:
        return None
    rest = chunks[2:]
    for st in _STREAMS:
        template = st.suffix.split("/")
        if len(template) == len(rest) and all(t == "{camera}" or t == c for t, c in zip(template, rest, strict=True)):
            return st
    return None


def stream_pattern(st: Stream, robot: str = "*") -> str:
    """The key expression of every instance of ``st`` (any camera / service) on ``robot``."""
    return f"{ROOT}/{robot}/" + st.suffix.format(camera="*")


def alive_key(robot: str, service: str) -> str:
    """Liveliness token of a running service."""
    return f"{ROOT}/{robot}/alive/{service}"


def alive_pattern(robot: str = "*") -> str:
    return f"{ROOT}/{robot}/alive/*"


def health_key(robot: str, service: str) -> str:
    """Queryable answering a :class:`harvest.v1.health_pb2.Health`."""
    return f"{ROOT}/{robot}/{service}/health"


def config_key(robot: str, service: str) -> str:
    """Queryable answering the service's validated config as JSON."""
    return f"{ROOT}/{robot}/{service}/config"


def health_stream_key(robot: str, service: str) -> str:
    return STREAMS["health"].key(robot, camera=service)


def heartbeat_key(robot: str, service: str) -> str:
    """Heartbeats of ``service`` (:class:`harvest.v1.health_pb2.Heartbeat`)."""
    return STREAMS["heartbeat"].key(robot, camera=service)


# Queryables (request message -> reply message), relative to harvest/<robot>/.
SIM_GROUND_TRUTH = "sim/ground_truth"
SIM_RESET = "sim/reset"
# The final result of a command, for a client that was away when it was published.
ARM_FINAL_RESULT = "arm/result/final"
# Start / pause / resume / stop of the harvester (services/harvester), each answered accepted or refused.
HARVESTER_CONTROL = "harvester/control"
QUERYABLES: dict[str, tuple[type[Message], type[Message]]] = {
    SIM_GROUND_TRUTH: (sim_pb2.GroundTruthRequest, sim_pb2.GroundTruth),
    SIM_RESET: (sim_pb2.SimResetRequest, sim_pb2.SimResetReply),
    ARM_FINAL_RESULT: (arm_pb2.ArmResultQuery, arm_pb2.ArmResult),
    HARVESTER_CONTROL: (harvester_pb2.HarvesterControlRequest, harvester_pb2.HarvesterControlReply),
}


def queryable_key(robot: str, which: str) -> str:
    """Key of one of :data:`QUERYABLES` for ``robot``."""
    return f"{ROOT}/{robot}/{which}"


sim_key = queryable_key  # the simulator's queryables (the older name)


def robot_and_service_from_alive(key: str) -> tuple[str, str]:
    parts = str(key).split("/")
    if len(parts) != 4 or parts[0] != ROOT or parts[2] != "alive":
        raise ValueError(f"not a liveliness key: {key}")
    return parts[1], parts[3]
