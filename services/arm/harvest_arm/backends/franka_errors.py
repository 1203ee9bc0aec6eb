"""libfranka's errors and reflexes as the arm's failure reasons (pure: works on any object with the
``pylibfranka.Errors`` flag attributes and on exception messages).

| libfranka                                                        | ArmError (FailureReason)              |
|------------------------------------------------------------------|---------------------------------------|
| robot mode UserStopped (the user stop / external activation device)| EStopped (FAILURE_ESTOP)            |
| NetworkException (libfranka 0.9 in panda-python: a RuntimeError | NoRobotState (FAILURE_NO_ROBOT_STATE) |
| with libfranka's network text), communication_constraints_violation |                                    |
| joint_reflex, cartesian_reflex, force_control_safety_violation,  | Aborted (FAILURE_ABORTED), "collision |
| instability_detected                                             | reflex" in the detail                 |
| position / velocity / power / torque limits, self-collision,     | LimitViolation (FAILURE_LIMITS)       |
| motion-generator limits and discontinuities, pose deviations     |                                       |
| anything else (CommandException, InvalidOperation, Realtime...)  | BackendError (FAILURE_ABORTED)        |
"""

from __future__ import annotations

import re

from harvest_arm.errors import Aborted, ArmError, BackendError, EStopped, LimitViolation, NoRobotState

COMMUNICATION = ("communication_constraints_violation",)
COLLISION = ("joint_reflex", "cartesian_reflex", "force_control_safety_violation", "instability_detected")
LIMITS = (
    "joint_position_limits_violation",
    "cartesian_position_limits_violation",
    "self_collision_avoidance_violation",
    "joint_velocity_violation",
    "cartesian_velocity_violation",
    "power_limit_violation",
    "tau_j_range_violation",
    "max_goal_pose_deviation_violation",
    "max_path_pose_deviation_violation",
    "cartesian_velocity_profile_safety_violation",
    "joint_position_motion_generator_start_pose_invalid",
    "joint_motion_generator_position_limits_violation",
    "joint_motion_generator_velocity_limits_violation",
    "joint_motion_generator_velocity_discontinuity",
    "joint_motion_generator_acceleration_discontinuity",
    "cartesian_position_motion_generator_start_pose_invalid",
    "cartesian_motion_generator_velocity_limits_violation",
    "cartesian_motion_generator_velocity_discontinuity",
    "cartesian_motion_generator_acceleration_discontinuity",
    "cartesian_motion_generator_elbow_sign_inconsistent",
    "cartesian_motion_generator_start_elbow_invalid",
    "cartesian_motion_generator_elbow_limit_violation",
    "cartesian_motion_generator_joint_position_limits_violation",
    "cartesian_motion_generator_joint_velocity_limits_violation",
    "cartesian_motion_generator_joint_velocity_discontinuity",
    "cartesian_motion_generator_joint_acceleration_discontinuity",
    "cartesian_spline_motion_generator_violation",
    "joint_via_motion_generator_planning_joint_limit_violation",
    "joint_move_in_wrong_direction",
    "controller_torque_discontinuity",
    "start_elbow_sign_inconsistent",
)
KNOWN = COMMUNICATION + COLLISION + LIMITS
# panda-python (libfranka 0.9.2) raises every libfranka exception as a RuntimeError; its network failures say so
# in libfranka's text ("libfranka: UDP receive: Timeout", "libfranka: server closed connection", ...).
NETWORK_TEXT = re.compile(r"UDP receive|TCP receive|Connection timeout|closed connection|connection closed", re.I)


def is_network_error(exc: BaseException | None) -> bool:
    """Whether libfranka lost the connection (pylibfranka's NetworkException, or its text)."""
    return exc is not None and (type(exc).__name__ == "NetworkException" or bool(NETWORK_TEXT.search(str(exc))))


def active_errors(errors) -> list[str]:
    """The flags set on a ``pylibfranka.Errors`` (or None)."""
    if errors is None:
        return []
    return [name for name in KNOWN if bool(getattr(errors, name, False))]


def franka_error(exc: BaseException | None, state=None) -> ArmError:
    """Our error for a libfranka exception, refined by the robot state read after it (mode, error flags)."""
    text = f"{type(exc).__name__}: {exc}" if exc is not None else "libfranka reported an error"
    names = set(
        re.findall(
            r"[a-z_]+_(?:violation|reflex|discontinuity|invalid|detected|inconsistent|direction)", str(exc or "")
        )
    )
    # pylibfranka names the modes UserStopped, ...; libfranka 0.9's binding (panda-python) kUserStopped, ...
    mode = str(getattr(getattr(state, "robot_mode", None), "name", "")).removeprefix("k")
    if state is not None:
        names |= set(active_errors(getattr(state, "last_motion_errors", None)))
        names |= set(active_errors(getattr(state, "current_errors", None)))
    flags = ", ".join(sorted(names))
    detail = f"{text}" + (f" [{flags}]" if flags and flags not in text else "")
    if mode == "UserStopped":
        return EStopped(f"Franka user stop pressed ({detail})")
    if is_network_error(exc) or names & set(COMMUNICATION):
        return NoRobotState(f"Franka connection lost ({detail})")
    if names & set(COLLISION):
        return Aborted(f"Franka collision reflex ({detail})")
    if names & set(LIMITS):
        return LimitViolation(f"Franka limit reflex ({detail})")
    return BackendError(f"Franka error ({detail})")
