"""A stand-in for ``pylibfranka`` 0.21.3 (the version pinned in requirements/constraints.txt): the same module
surface that ``harvest_arm.backends.franka`` uses, behind the same names and call shapes, with a simulated
Control unit behind it. Installed as ``sys.modules["pylibfranka"]`` by the tests, so the backend's real code
paths (1 kHz ``readOnce`` / ``writeOnce`` loop, reflex errors, recovery, the Franka Hand) run in CI.

``tests/arm/test_franka.py::test_stand_in_matches_the_pinned_pylibfranka`` checks every name and method used
here against the real package when it is installed.

The simulated Control unit: ``readOnce`` blocks until the next 1 ms tick of the wall clock and returns the
measured state (measured q = the last commanded q: an ideal position controller, one tick behind);
``writeOnce`` checks the command like the real motion generator does (position limits, velocity limits from
the step between two commands) and raises ``ControlException`` naming the reflex, after which the robot is in
``RobotMode.Reflex`` until ``automatic_error_recovery()``. Tests reach the unit through ``CONTROL_UNITS[ip]``
to inject a reflex (``inject``), freeze the state stream (``freeze``) or cut the network (``cut``).
"""

from __future__ import annotations

import threading
import time

__version__ = "0.21.3"

# The FR3's published limits (harvest_core.robot.FR3_LIMITS): pylibfranka 0.21 drives a Franka Research 3.
Q_MIN = [-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159]
Q_MAX = [2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159]
DQ_MAX = [2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26]
START_Q = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
ERROR_NAMES = (
    "joint_position_limits_violation",
    "cartesian_position_limits_violation",
    "self_collision_avoidance_violation",
    "joint_velocity_violation",
    "cartesian_velocity_violation",
    "force_control_safety_violation",
    "joint_reflex",
    "cartesian_reflex",
    "max_goal_pose_deviation_violation",
    "max_path_pose_deviation_violation",
    "cartesian_velocity_profile_safety_violation",
    "joint_position_motion_generator_start_pose_invalid",
    "joint_motion_generator_position_limits_violation",
    "joint_motion_generator_velocity_limits_violation",
    "joint_motion_generator_velocity_discontinuity",
    "joint_motion_generator_acceleration_discontinuity",
    "communication_constraints_violation",
    "power_limit_violation",
    "tau_j_range_violation",
    "instability_detected",
    "joint_move_in_wrong_direction",
)
CONTROL_UNITS: dict[str, ControlUnit] = {}


class FrankaException(Exception):
    pass


class CommandException(RuntimeError):
    pass


class ControlException(RuntimeError):
    pass


class NetworkException(RuntimeError):
    pass


class InvalidOperationException(RuntimeError):
    pass


class RealtimeException(RuntimeError):
    pass


class _Enum:
    def __init__(self, name: str, value: int) -> None:
        self.name, self.value = name, value

    def __eq__(self, other) -> bool:
        return isinstance(other, _Enum) and type(self) is type(other) and self.value == other.value

    def __hash__(self) -> int:
        return hash((type(self).__name__, self.value))

    def __repr__(self) -> str:
        return f"<{type(self).__name__}.{self.name}: {self.value}>"


class ControllerMode(_Enum):
    pass


ControllerMode.JointImpedance = ControllerMode("JointImpedance", 0)
ControllerMode.CartesianImpedance = ControllerMode("CartesianImpedance", 1)


class RealtimeConfig(_Enum):
    pass


RealtimeConfig.kEnforce = RealtimeConfig("kEnforce", 0)
RealtimeConfig.kIgnore = RealtimeConfig("kIgnore", 1)


class RobotMode(_Enum):
    pass


for _i, _n in enumerate(("Other", "Idle", "Move", "Guiding", "Reflex", "UserStopped", "AutomaticErrorRecovery")):
    setattr(RobotMode, _n, RobotMode(_n, _i))


class Duration:
    def __init__(self, seconds: float = 0.0) -> None:
        self._s = seconds

    def to_sec(self) -> float:
        return self._s


class Errors:
    def __init__(self, active: set[str] | None = None) -> None:
        for name in ERROR_NAMES:
            setattr(self, name, name in (active or set()))

    def __bool__(self) -> bool:
        return any(getattr(self, n) for n in ERROR_NAMES)

    def __str__(self) -> str:
        return "[" + ", ".join(f'"{n}"' for n in ERROR_NAMES if getattr(self, n)) + "]"


class RobotState:
    def __init__(self, q, dq, q_d, mode, current: set[str], last_motion: set[str], t: float) -> None:
        self.q, self.dq, self.q_d = list(q), list(dq), list(q_d)
        self.robot_mode = mode
        self.current_errors = Errors(current)
        self.last_motion_errors = Errors(last_motion)
        self.time = Duration(t)
        self.control_command_success_rate = 1.0


class JointPositions:
    def __init__(self, q) -> None:
        if len(q) != 7:
            raise TypeError("JointPositions needs 7 values")
        self.q = [float(v) for v in q]
        self.motion_finished = False


class ControlUnit:
    """The simulated Franka Control unit behind one IP address."""

    def __init__(self, ip: str) -> None:
        self.ip = ip
        self.q = list(START_Q)
        self.dq = [0.0] * 7
        self.mode = RobotMode.Idle
        self.current: set[str] = set()
        self.last_motion: set[str] = set()
        self.t0 = time.monotonic()
        self.ticks = 0
        self.controlling = False
        self.pending: str | None = None  # a reflex to raise at the next writeOnce
        self.frozen = threading.Event()  # readOnce blocks (a hung Control unit)
        self.cut_network = False
        self.max_late_s = 0.5  # a reply later than this after the last state: communication violation
        self.recoveries = 0
        self.user_stop_held = False  # while True, recovery fails (the button is still pressed)
        self.q_min, self.q_max, self.dq_max = Q_MIN, Q_MAX, DQ_MAX  # the robot model's (fake_panda_py: a FER's)
        self.gripper_width = 0.08
        self.object_width: float | None = 0.07  # what the fingers close on (None: nothing between them)
        self._lock = threading.Lock()

    def inject(self, error: str) -> None:
        """Raise this reflex (an ERROR_NAMES flag, or "user_stop") at the next writeOnce."""
        self.pending = error

    def freeze(self, on: bool = True) -> None:
        if on:
            self.frozen.set()
        else:
            self.frozen.clear()

    def cut(self) -> None:
        self.cut_network = True

    def state(self) -> RobotState:
        with self._lock:
            return RobotState(
                self.q, self.dq, self.q, self.mode, self.current, self.last_motion, time.monotonic() - self.t0
            )

    def reflex(self, error: str) -> None:
        if error == "user_stop":  # the external activation device released: no error flag, its own mode
            with self._lock:
                self.mode, self.dq, self.controlling = RobotMode.UserStopped, [0.0] * 7, False
            raise ControlException("libfranka: Move command aborted: User Stop pressed!")
        with self._lock:
            self.mode = RobotMode.Reflex
            self.current = {error}
            self.last_motion = {error}
            self.dq = [0.0] * 7
            self.controlling = False
        raise ControlException(f'libfranka: Move command aborted: motion aborted by reflex! ["{error}"]')


class ActiveControlBase:
    def __init__(self, unit: ControlUnit) -> None:
        self._u = unit
        self._next = time.monotonic()
        self._last_read = time.monotonic()
        self._period = 0.001
        self._stopped = False

    def readOnce(self) -> tuple[RobotState, Duration]:
        u = self._u
        if u.cut_network:
            raise NetworkException("libfranka: UDP receive: Timeout")
        while u.frozen.is_set():
            time.sleep(0.005)  # frozen robot: no state until it thaws
            if u.cut_network:
                raise NetworkException("libfranka: UDP receive: Timeout")
        self._next += 0.001
        delay = self._next - time.monotonic()
        if delay > 0:
            time.sleep(delay)  # the 1 kHz control cycle of the simulated robot
        else:
            self._next = time.monotonic()  # late: the real unit does not queue missed ticks
        now = time.monotonic()
        period, self._last_read = now - self._last_read, now
        u.ticks += 1
        self._period = max(period, 0.001)
        return u.state(), Duration(self._period)

    def writeOnce(self, command) -> None:
        u = self._u
        if not isinstance(command, JointPositions):
            raise InvalidOperationException("libfranka: joint position controller: wrong command type")
        if u.mode in (RobotMode.Reflex, RobotMode.UserStopped) or not u.controlling:
            raise ControlException("libfranka: cannot send a command: the robot is in reflex mode")
        if time.monotonic() - self._last_read > u.max_late_s:
            u.reflex("communication_constraints_violation")
        if u.pending:
            error, u.pending = u.pending, None
            u.reflex(error)
        q = command.q
        dt = self._period  # the command is for the state just read: a late tick covers more time
        for j in range(7):
            if not u.q_min[j] <= q[j] <= u.q_max[j]:
                u.reflex("joint_motion_generator_position_limits_violation")
            if abs(q[j] - u.q[j]) > u.dq_max[j] * dt * 1.05:
                u.reflex("joint_motion_generator_velocity_limits_violation")
        with u._lock:
            u.dq = [(a - b) / dt for a, b in zip(q, u.q, strict=True)]
            u.q = list(q)


class Robot:
    def __init__(self, robot_ip_address: str, realtime_config: RealtimeConfig = RealtimeConfig.kEnforce) -> None:
        if robot_ip_address not in CONTROL_UNITS:
            raise NetworkException(f"libfranka: Connection to FCI failed: no route to {robot_ip_address}")
        self._u = CONTROL_UNITS[robot_ip_address]
        self.realtime_config = realtime_config

    def read_once(self) -> RobotState:
        if self._u.cut_network:
            raise NetworkException("libfranka: UDP receive: Timeout")
        if self._u.controlling:
            raise InvalidOperationException("libfranka: cannot read while a controller is running")
        return self._u.state()

    def start_joint_position_control(self, mode: ControllerMode) -> ActiveControlBase:
        u = self._u
        if u.mode in (RobotMode.Reflex, RobotMode.UserStopped):
            raise ControlException("libfranka: the robot is in reflex mode: call automatic_error_recovery()")
        if u.controlling:
            raise InvalidOperationException("libfranka: a controller is already running")
        u.controlling = True
        u.mode = RobotMode.Move
        return ActiveControlBase(u)

    def automatic_error_recovery(self) -> None:
        u = self._u
        if u.user_stop_held:
            raise CommandException("libfranka: automatic error recovery failed: User stop pressed")
        with u._lock:
            u.mode = RobotMode.Idle
            u.current = set()
            u.controlling = False
            u.recoveries += 1

    def set_collision_behavior(
        self, lower_torque_thresholds, upper_torque_thresholds, lower_force_thresholds, upper_force_thresholds
    ) -> None:
        self._u.collision = (list(lower_torque_thresholds), list(upper_torque_thresholds))

    def stop(self) -> None:
        u = self._u
        with u._lock:
            u.controlling = False
            if u.mode == RobotMode.Move:
                u.mode = RobotMode.Idle


class GripperState:
    def __init__(self, width: float, max_width: float, is_grasped: bool) -> None:
        self.width, self.max_width, self.is_grasped = width, max_width, is_grasped
        self.temperature = 30
        self.time = Duration(0.0)


class Gripper:
    MAX_WIDTH = 0.08
    SPEED = 0.1  # m/s the fingers move at most (the call blocks like the real one)

    def __init__(self, arg0: str) -> None:
        if arg0 not in CONTROL_UNITS:
            raise NetworkException(f"libfranka gripper: Connection to {arg0} failed")
        self._u = CONTROL_UNITS[arg0]
        self._grasped = False

    def _travel(self, to: float, speed: float) -> None:
        u = self._u
        dist = abs(to - u.gripper_width)
        steps = max(1, int(dist / max(min(speed, self.SPEED), 1e-3) / 0.01))
        start = u.gripper_width
        for k in range(1, steps + 1):
            time.sleep(0.01)  # the simulated gripper moves in 10 ms steps
            u.gripper_width = start + (to - start) * k / steps

    def move(self, arg0: float, arg1: float) -> bool:
        if not 0.0 <= arg0 <= self.MAX_WIDTH:
            raise CommandException("libfranka gripper: Move command failed: width out of range")
        self._travel(arg0, arg1)
        self._grasped = False
        return True

    def grasp(
        self, width: float, speed: float, force: float, epsilon_inner: float = 0.005, epsilon_outer: float = 0.005
    ) -> bool:
        """libfranka's semantics: close until the fingers stop (on the object, or at ``width``); success when
        the final width lies within (width - epsilon_inner, width + epsilon_outer)."""
        obj = self._u.object_width
        final = obj if obj is not None and obj > width else width
        self._travel(final, speed)
        self._grasped = width - epsilon_inner < final < width + epsilon_outer
        return self._grasped

    def homing(self) -> bool:
        self._travel(self.MAX_WIDTH, self.SPEED)
        return True

    def read_once(self) -> GripperState:
        return GripperState(self._u.gripper_width, self.MAX_WIDTH, self._grasped)

    def stop(self) -> bool:
        return True

    def server_version(self) -> int:
        return 3
