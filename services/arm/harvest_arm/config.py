"""Typed configuration of the arm service (``[arm]`` table, ``HARVEST_ARM__<FIELD>``, ``field=value``)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from harvest_core.config import ServiceConfig
from harvest_core.errors import ConfigError
from harvest_core.robot import HOME_SEED_RAD, HOME_TCP_M, N_JOINTS, PAPER_RPY_RAD, ROBOT_MODELS

BACKENDS = ("sim", "franka", "panda")
ROBOT_OF_BACKEND = {"franka": "fr3", "panda": "panda"}  # the one robot model each libfranka backend drives
GRIPPERS = ("backend", "serial")
BUSY_POLICIES = ("queue", "refuse")


def _vec(name: str, value, n: int) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(name, f"expected {n} numbers, got {value!r}") from None
    if len(out) != n or not all(math.isfinite(v) for v in out):
        raise ConfigError(name, f"expected {n} finite numbers, got {value!r}")
    return out


def _xyz(name: str, value) -> tuple[float, float, float]:
    x, y, z = _vec(name, value, 3)
    return x, y, z


def _fraction(name: str, value: float) -> None:
    if not 0.0 < value <= 1.0:
        raise ConfigError(name, f"{value} must be in (0, 1]")


@dataclass
class ArmConfig(ServiceConfig):
    """Everything the harvest primitive and its safety layer need. Lengths in metres, angles in radians."""

    backend: str = "sim"  # "sim" (Zenoh, harvest_sim) | "franka" (pylibfranka, FR3) | "panda" (panda-python, FER)
    # Whose published limits the arm plans within and the robot side checks (harvest_core.robot.ROBOT_MODELS):
    # "panda" (the paper's FER) | "fr3" (Franka Research 3: the only robot the pinned pylibfranka drives);
    # empty: the backend's robot ("fr3" for backend = "franka", "panda" for "panda", else the simulator's "panda").
    robot_model: str = ""
    franka_ip: str = ""  # robot address for backend = "franka" | "panda"
    # libfranka's RealtimeConfig: kEnforce (true) refuses to start without real-time scheduling, as a robot PC
    # must run; false (kIgnore) only against a simulator serving libfranka's protocol (franky-sim).
    franka_realtime: bool = True
    control_period_s: float = 0.01  # trajectory sample period and safety-check period
    # Home: given joints, or (when empty) the IK solution of home_tcp_m from home_seed_rad.
    home_q_rad: tuple[float, ...] = ()
    home_tcp_m: tuple[float, float, float] = HOME_TCP_M
    home_seed_rad: tuple[float, ...] = HOME_SEED_RAD
    tcp_rpy_rad: tuple[float, float, float] = PAPER_RPY_RAD  # paper's fixed orientation
    pre_grasp_margin_m: float = 0.15  # pre-grasp waypoint: this far back along the approach axis
    approach_offset_m: float = 0.02  # paper: +2 cm past the target along the approach axis
    retreat_m: float = 0.15  # linear pull back along the approach axis after the grasp
    basket_drop_m: tuple[float, float, float] = (0.30, -0.50, 0.40)  # TCP position for the release
    workspace_min_m: tuple[float, float, float] = (0.05, -0.75, 0.15)  # box for targets and every TCP setpoint
    workspace_max_m: tuple[float, float, float] = (0.90, 0.60, 1.00)
    # Planning limits as fractions of Franka's published limits.
    velocity_fraction: float = 0.4
    acceleration_fraction: float = 0.25
    jerk_fraction: float = 0.05
    position_margin_rad: float = 0.01  # planned positions stay this far inside the joint limits
    cartesian_velocity_m_s: float = 0.10  # linear approach / retreat
    cartesian_acceleration_m_s2: float = 0.5
    cartesian_jerk_m_s3: float = 5.0
    # Execution monitoring (robot clock).
    goal_tolerance_rad: float = 0.01
    max_tracking_error_rad: float = 0.2  # |q - q_ref| beyond this stops the motion (collision, stall)
    settle_timeout_s: float = 2.0  # after the trajectory's end, to reach the goal tolerance
    deadman_ms: float = 250.0  # no fresh robot state for this long (wall clock): stop
    # Gripper.
    gripper: str = "backend"  # "backend" (sim / Franka hand) | "serial" (gripper_serial)
    serial_port: str = ""
    serial_baud: int = 115200
    gripper_open_m: float = 0.12
    gripper_close_m: float = 0.0
    gripper_speed_m_s: float = 0.1
    grasp_force_n: float = 40.0
    min_grasp_width_m: float = 0.02  # closing below this means the fingers missed the fruit
    gripper_timeout_s: float = 3.0
    release_dwell_s: float = 0.4  # wait after opening at the basket (robot clock)
    # Targets and commands.
    default_ttl_s: float = 2.0  # for a command's target given without a TTL
    # A target whose fruit radius is above this (or below 0), whose occlusion or score is outside [0, 1], is
    # refused: its whole set, or the command that carries it.
    max_fruit_radius_m: float = 0.15
    max_ttl_s: float = 10.0  # longer TTLs are clamped: no message stays valid for ever
    # An ArmCommand (but ESTOP and STOP) is refused when its header stamp is older than this on the robot clock
    # when it is handled (a replayed, delayed or queued-for-long command), or missing.
    command_ttl_s: float = 1.0
    # Stamps further ahead of the robot clock than this are refused (a forged or mis-synchronised source);
    # the localiser stamps targets with the source frame's capture stamp, which is never ahead of the robot.
    clock_tolerance_s: float = 0.2
    # A HARVEST without a target whose newest targets hold none usable waits this long (wall clock) for newer
    # ones: the command may overtake the targets it was sent for (they travel different routes).
    target_wait_s: float = 1.0
    busy_policy: str = "queue"  # a HARVEST/HOME while busy: "queue" | "refuse"
    queue_size: int = 4
    # The arm's threads run under SCHED_RR at this priority (1-99; 0: not real-time, then at `nice`). Linux;
    # needs CAP_SYS_NICE, else the arm runs at its default priority and says so: on a loaded machine the e-stop
    # thread and the control loop get a core first (the kernel's real-time throttling leaves others 5 %).
    realtime_priority: int = 10
    nice: int = -10
    # ArmCommands handled per second at most (bursts as large): a flood beyond it waits in its own link and slows
    # the flooder at the router instead of taking the arm's cores (a commander sends a few a second)
    command_intake_hz: float = 1000.0
    # Refusals published per second at most (bursts as large); the rest are kept for arm/result/final and
    # counted (health info refusals_withheld): a flood of refused commands is not echoed to every result reader.
    refusals_per_s: float = 50.0
    # E-stop acknowledgements: the first of a quiet period at once, those of a burst coalesced into one per period
    estop_ack_period_s: float = 0.002
    estop_key: str = "e"  # key on the service's terminal (a TTY) that latches the e-stop
    state_period_s: float = 0.05  # ArmState publication period
    # Heartbeat on harvest/<robot>/heartbeat/arm from the service loop, skipped while a motion's monitor has
    # stalled (no state handled for longer than the deadman): the robot side's watchdog (sim
    # commander_watchdog_s) stops the robot without it. The franka backend runs that watchdog itself, in its
    # 1 kHz loop, with watchdog_s.
    heartbeat_period_s: float = 0.05
    watchdog_s: float = 0.5

    @property
    def model(self) -> str:
        """The robot model the arm plans for: ``robot_model``, else the backend's ("fr3" for franka)."""
        return self.robot_model or ROBOT_OF_BACKEND.get(self.backend, "panda")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.backend not in BACKENDS:
            raise ConfigError("backend", f"'{self.backend}' is not one of {', '.join(BACKENDS)}")
        if self.backend in ROBOT_OF_BACKEND and not self.franka_ip:
            raise ConfigError("franka_ip", f"required when backend = '{self.backend}'")
        # left as given (empty: the backend's robot), so a written-out config still follows its backend
        if self.robot_model and self.robot_model not in ROBOT_MODELS:
            raise ConfigError("robot_model", f"'{self.robot_model}' is not one of {', '.join(ROBOT_MODELS)}")
        if self.backend == "franka" and self.model != "fr3":
            # pylibfranka 0.21 connects to an FR3 only (a FER needs libfranka < 0.10); the Panda's limits would
            # plan outside the FR3's joint ranges (its joint 1 ends at +-2.7437 rad, the Panda's at +-2.8973)
            raise ConfigError("robot_model", "backend = 'franka' drives a Franka Research 3: set robot_model = 'fr3'")
        if self.backend == "panda" and self.model != "panda":
            # panda-python's libfranka 0.9 connects to a FER only (an FR3 image needs libfranka >= 0.10)
            raise ConfigError(
                "robot_model", "backend = 'panda' drives the FER Panda (libfranka 0.9): set robot_model = 'panda'"
            )
        if not 1e-4 <= self.control_period_s <= 0.1:
            raise ConfigError("control_period_s", f"{self.control_period_s} must be in [1e-4, 0.1] s")
        if self.home_q_rad:
            self.home_q_rad = _vec("home_q_rad", self.home_q_rad, N_JOINTS)
        self.home_tcp_m = _xyz("home_tcp_m", self.home_tcp_m)
        self.home_seed_rad = _vec("home_seed_rad", self.home_seed_rad, N_JOINTS)
        self.tcp_rpy_rad = _xyz("tcp_rpy_rad", self.tcp_rpy_rad)
        self.basket_drop_m = _xyz("basket_drop_m", self.basket_drop_m)
        self.workspace_min_m = _xyz("workspace_min_m", self.workspace_min_m)
        self.workspace_max_m = _xyz("workspace_max_m", self.workspace_max_m)
        if any(lo >= hi for lo, hi in zip(self.workspace_min_m, self.workspace_max_m, strict=True)):
            raise ConfigError("workspace_max_m", "must be greater than workspace_min_m on every axis")
        for name in ("velocity_fraction", "acceleration_fraction", "jerk_fraction"):
            _fraction(name, getattr(self, name))
        positive = (
            "pre_grasp_margin_m",
            "retreat_m",
            "cartesian_velocity_m_s",
            "cartesian_acceleration_m_s2",
            "cartesian_jerk_m_s3",
            "goal_tolerance_rad",
            "max_tracking_error_rad",
            "settle_timeout_s",
            "deadman_ms",
            "gripper_open_m",
            "gripper_speed_m_s",
            "grasp_force_n",
            "gripper_timeout_s",
            "default_ttl_s",
            "max_ttl_s",
            "clock_tolerance_s",
            "state_period_s",
            "heartbeat_period_s",
            "watchdog_s",
            "serial_baud",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(name, f"{getattr(self, name)} must be > 0")
        for name in (
            "target_wait_s",
            "approach_offset_m",
            "gripper_close_m",
            "min_grasp_width_m",
            "release_dwell_s",
            "position_margin_rad",
        ):
            if getattr(self, name) < 0:
                raise ConfigError(name, f"{getattr(self, name)} must be >= 0")
        if self.gripper_close_m >= self.gripper_open_m:
            raise ConfigError("gripper_close_m", "must be smaller than gripper_open_m")
        if self.gripper not in GRIPPERS:
            raise ConfigError("gripper", f"'{self.gripper}' is not one of {', '.join(GRIPPERS)}")
        if self.gripper == "serial" and not self.serial_port:
            raise ConfigError("serial_port", "required when gripper = 'serial'")
        if self.busy_policy not in BUSY_POLICIES:
            raise ConfigError("busy_policy", f"'{self.busy_policy}' is not one of {', '.join(BUSY_POLICIES)}")
        if not 0 <= self.queue_size <= 1000:
            raise ConfigError("queue_size", f"{self.queue_size} must be in [0, 1000]")
        if self.watchdog_s < 2 * self.heartbeat_period_s:
            raise ConfigError("watchdog_s", f"{self.watchdog_s} must allow two beats ({self.heartbeat_period_s} s)")
        if not 0.0 < self.max_fruit_radius_m <= 0.5:
            raise ConfigError("max_fruit_radius_m", f"{self.max_fruit_radius_m} must be in (0, 0.5] m")
        if not 10.0 <= self.command_intake_hz <= 100_000.0:
            raise ConfigError("command_intake_hz", f"{self.command_intake_hz} must be in [10, 100000]")
        if not 1.0 <= self.refusals_per_s <= 10_000.0:
            raise ConfigError("refusals_per_s", f"{self.refusals_per_s} must be in [1, 10000]")
        if not 0 <= self.realtime_priority <= 99:
            raise ConfigError("realtime_priority", f"{self.realtime_priority} must be in [0, 99] (0: off)")
        if not -20 <= self.nice <= 19:
            raise ConfigError("nice", f"{self.nice} must be in [-20, 19]")
        if not 0.0005 <= self.estop_ack_period_s <= 0.05:
            raise ConfigError("estop_ack_period_s", f"{self.estop_ack_period_s} must be in [0.0005, 0.05] s")
        if not 0.05 <= self.command_ttl_s <= 10.0:
            raise ConfigError("command_ttl_s", f"{self.command_ttl_s} must be in [0.05, 10] s")
        if len(self.estop_key) > 1:
            raise ConfigError("estop_key", "must be one character (or empty to disable)")
