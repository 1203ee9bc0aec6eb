"""Typed configuration of the arm service (``[arm]`` table, ``HARVEST_ARM__<FIELD>``, ``field=value``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from harvest_core.config import FRACTION, NON_NEGATIVE, POSITIVE, Check, OneOf, Range, ServiceConfig, Vec
from harvest_core.errors import ConfigError
from harvest_core.robot import HOME_SEED_RAD, HOME_TCP_M, N_JOINTS, PAPER_RPY_RAD, ROBOT_MODELS

BACKENDS = ("sim", "franka", "panda")
ROBOT_OF_BACKEND = {"franka": "fr3", "panda": "panda"}  # the one robot model each libfranka backend drives
GRIPPERS = ("backend", "serial")
BUSY_POLICIES = ("queue", "refuse")
XYZ = Annotated[tuple[float, float, float], Vec(3)]
Positive = Annotated[float, POSITIVE]
NonNegative = Annotated[float, NON_NEGATIVE]
Fraction = Annotated[float, FRACTION]


@dataclass
class ArmConfig(ServiceConfig):
    """Everything the harvest primitive and its safety layer need. Lengths in metres, angles in radians."""

    # "sim" (Zenoh, harvest_sim) | "franka" (pylibfranka, FR3) | "panda" (panda-python, FER)
    backend: Annotated[str, OneOf(BACKENDS)] = "sim"
    # Whose published limits the arm plans within and the robot side checks (harvest_core.robot.ROBOT_MODELS):
    # "panda" (the paper's FER) | "fr3" (Franka Research 3: the only robot the pinned pylibfranka drives);
    # empty: the backend's robot ("fr3" for backend = "franka", "panda" for "panda", else the simulator's "panda").
    robot_model: Annotated[str, OneOf(tuple(ROBOT_MODELS), empty=True)] = ""
    franka_ip: str = ""  # robot address for backend = "franka" | "panda"
    # libfranka's RealtimeConfig: kEnforce (true) refuses to start without real-time scheduling, as a robot PC
    # must run; false (kIgnore) only against a simulator serving libfranka's protocol (franky-sim).
    franka_realtime: bool = True
    # trajectory sample period and safety-check period
    control_period_s: Annotated[float, Range(ge=1e-4, le=0.1)] = 0.01
    # Home: given joints, or (when empty) the IK solution of home_tcp_m from home_seed_rad.
    home_q_rad: Annotated[tuple[float, ...], Vec(N_JOINTS, empty=True)] = ()
    home_tcp_m: XYZ = HOME_TCP_M
    home_seed_rad: Annotated[tuple[float, ...], Vec(N_JOINTS)] = HOME_SEED_RAD
    tcp_rpy_rad: XYZ = PAPER_RPY_RAD  # paper's fixed orientation
    pre_grasp_margin_m: Positive = 0.15  # pre-grasp waypoint: this far back along the approach axis
    approach_offset_m: NonNegative = 0.02  # paper: +2 cm past the target along the approach axis
    retreat_m: Positive = 0.15  # linear pull back along the approach axis after the grasp
    basket_drop_m: XYZ = (0.30, -0.50, 0.40)  # TCP position for the release
    workspace_min_m: XYZ = (0.05, -0.75, 0.15)  # box for targets and every TCP setpoint
    workspace_max_m: XYZ = (0.90, 0.60, 1.00)
    # Planning limits as fractions of Franka's published limits.
    velocity_fraction: Fraction = 0.4
    acceleration_fraction: Fraction = 0.25
    jerk_fraction: Fraction = 0.05
    position_margin_rad: NonNegative = 0.01  # planned positions stay this far inside the joint limits
    cartesian_velocity_m_s: Positive = 0.10  # linear approach / retreat
    cartesian_acceleration_m_s2: Positive = 0.5
    cartesian_jerk_m_s3: Positive = 5.0
    # Execution monitoring (robot clock).
    goal_tolerance_rad: Positive = 0.01
    max_tracking_error_rad: Positive = 0.2  # |q - q_ref| beyond this stops the motion (collision, stall)
    settle_timeout_s: Positive = 2.0  # after the trajectory's end, to reach the goal tolerance
    deadman_ms: Positive = 250.0  # no fresh robot state for this long (wall clock): stop
    # Gripper.
    gripper: Annotated[str, OneOf(GRIPPERS)] = "backend"  # "backend" (sim / Franka hand) | "serial" (gripper_serial)
    serial_port: str = ""
    serial_baud: Annotated[int, POSITIVE] = 115200
    gripper_open_m: Positive = 0.12
    gripper_close_m: NonNegative = 0.0
    gripper_speed_m_s: Positive = 0.1
    grasp_force_n: Positive = 40.0
    min_grasp_width_m: NonNegative = 0.02  # closing below this means the fingers missed the fruit
    gripper_timeout_s: Positive = 3.0
    release_dwell_s: NonNegative = 0.4  # wait after opening at the basket (robot clock)
    # Targets and commands.
    default_ttl_s: Positive = 2.0  # for a command's target given without a TTL
    # A target whose fruit radius is above this (or below 0), whose occlusion or score is outside [0, 1], is
    # refused: its whole set, or the command that carries it.
    max_fruit_radius_m: Annotated[float, Range(gt=0, le=0.5)] = 0.15
    max_ttl_s: Positive = 10.0  # longer TTLs are clamped: no message stays valid for ever
    # An ArmCommand (but ESTOP and STOP) is refused when its header stamp is older than this on the robot clock
    # when it is handled (a replayed, delayed or queued-for-long command), or missing.
    command_ttl_s: Annotated[float, Range(ge=0.05, le=10)] = 1.0
    # Stamps further ahead of the robot clock than this are refused (a forged or mis-synchronised source);
    # the localiser stamps targets with the source frame's capture stamp, which is never ahead of the robot.
    clock_tolerance_s: Positive = 0.2
    # A HARVEST without a target whose newest targets hold none usable waits this long (wall clock) for newer
    # ones: the command may overtake the targets it was sent for (they travel different routes).
    target_wait_s: NonNegative = 1.0
    busy_policy: Annotated[str, OneOf(BUSY_POLICIES)] = "queue"  # a HARVEST/HOME while busy: "queue" | "refuse"
    queue_size: Annotated[int, Range(ge=0, le=1000)] = 4
    # The arm's threads run under SCHED_RR at this priority (1-99; 0: not real-time, then at `nice`). Linux;
    # needs CAP_SYS_NICE, else the arm runs at its default priority and says so: on a loaded machine the e-stop
    # thread and the control loop get a core first (the kernel's real-time throttling leaves others 5 %).
    realtime_priority: Annotated[int, Range(ge=0, le=99)] = 10
    nice: Annotated[int, Range(ge=-20, le=19)] = -10
    # ArmCommands handled per second at most (bursts as large): a flood beyond it waits in its own link and slows
    # the flooder at the router instead of taking the arm's cores (a commander sends a few a second)
    command_intake_hz: Annotated[float, Range(ge=10, le=100_000)] = 1000.0
    # Refusals published per second at most (bursts as large); the rest are kept for arm/result/final and
    # counted (health info refusals_withheld): a flood of refused commands is not echoed to every result reader.
    refusals_per_s: Annotated[float, Range(ge=1, le=10_000)] = 50.0
    # E-stop acknowledgements: the first of a quiet period at once, those of a burst coalesced into one per period
    estop_ack_period_s: Annotated[float, Range(ge=0.0005, le=0.05)] = 0.002
    # key on the service's terminal (a TTY) that latches the e-stop
    estop_key: Annotated[str, Check(lambda k: len(k) <= 1, "one character (or empty to disable)")] = "e"
    state_period_s: Positive = 0.05  # ArmState publication period
    # Heartbeat on harvest/<robot>/heartbeat/arm from the service loop, skipped while a motion's monitor has
    # stalled (no state handled for longer than the deadman): the robot side's watchdog (sim
    # commander_watchdog_s) stops the robot without it. The franka backend runs that watchdog itself, in its
    # 1 kHz loop, with watchdog_s.
    heartbeat_period_s: Positive = 0.05
    watchdog_s: Positive = 0.5

    @property
    def model(self) -> str:
        """The robot model the arm plans for: ``robot_model``, else the backend's ("fr3" for franka)."""
        return self.robot_model or ROBOT_OF_BACKEND.get(self.backend, "panda")

    def __post_init__(self) -> None:
        super().__post_init__()  # every field's declared range or choices
        if self.backend in ROBOT_OF_BACKEND and not self.franka_ip:
            raise ConfigError("franka_ip", f"required when backend = '{self.backend}'")
        # robot_model is left as given (empty: the backend's robot), so a written-out config follows its backend
        if self.backend == "franka" and self.model != "fr3":
            # pylibfranka 0.21 connects to an FR3 only (a FER needs libfranka < 0.10); the Panda's limits would
            # plan outside the FR3's joint ranges (its joint 1 ends at +-2.7437 rad, the Panda's at +-2.8973)
            raise ConfigError("robot_model", "backend = 'franka' drives a Franka Research 3: set robot_model = 'fr3'")
        if self.backend == "panda" and self.model != "panda":
            # panda-python's libfranka 0.9 connects to a FER only (an FR3 image needs libfranka >= 0.10)
            raise ConfigError(
                "robot_model", "backend = 'panda' drives the FER Panda (libfranka 0.9): set robot_model = 'panda'"
            )
        if any(lo >= hi for lo, hi in zip(self.workspace_min_m, self.workspace_max_m, strict=True)):
            raise ConfigError("workspace_max_m", "must be greater than workspace_min_m on every axis")
        if self.gripper_close_m >= self.gripper_open_m:
            raise ConfigError("gripper_close_m", "must be smaller than gripper_open_m")
        if self.gripper == "serial" and not self.serial_port:
            raise ConfigError("serial_port", "required when gripper = 'serial'")
        if self.watchdog_s < 2 * self.heartbeat_period_s:
            raise ConfigError("watchdog_s", f"{self.watchdog_s} must allow two beats ({self.heartbeat_period_s} s)")
