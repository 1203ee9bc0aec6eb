"""Exception hierarchy of the arm service: one root, one class per failure reason of ``harvest.v1.ArmResult``."""

from __future__ import annotations

from harvest.v1 import arm_pb2
from harvest_core.errors import HarvestError


class ArmError(HarvestError):
    """Root of the arm service's errors. ``failure`` is the matching ``harvest.v1.FailureReason``."""

    failure: arm_pb2.FailureReason = arm_pb2.FAILURE_ABORTED


class IKError(ArmError):
    """Inverse kinematics did not converge to the tolerance (numerical failure near a reachable target)."""

    failure = arm_pb2.FAILURE_IK


class UnreachableError(IKError):
    """No joint configuration within the limits puts the TCP at the target with the required orientation."""

    failure = arm_pb2.FAILURE_UNREACHABLE


class LimitViolation(ArmError):
    """A command would leave the joint position/velocity limits (names the joint and the value)."""

    failure = arm_pb2.FAILURE_LIMITS


class WorkspaceViolation(ArmError):
    """A target or a commanded TCP position lies outside the configured workspace box."""

    failure = arm_pb2.FAILURE_OUT_OF_WORKSPACE


class PlanningError(ArmError):
    """A trajectory could not be generated within the limits."""

    failure = arm_pb2.FAILURE_LIMITS


class GripperError(ArmError):
    """The gripper refused, timed out, or closed on nothing."""

    failure = arm_pb2.FAILURE_GRIPPER


class MotionTimeout(ArmError):
    """The robot did not reach the end of a trajectory in time (robot clock)."""

    failure = arm_pb2.FAILURE_TIMEOUT


class NoRobotState(ArmError):
    """Deadman: no fresh robot state arrived in time; motion was stopped."""

    failure = arm_pb2.FAILURE_NO_ROBOT_STATE


class EStopped(ArmError):
    """The emergency stop is latched; motion halted and refused until RESET."""

    failure = arm_pb2.FAILURE_ESTOP


class Aborted(ArmError):
    """Motion was stopped by a STOP command (or the service shutting down)."""

    failure = arm_pb2.FAILURE_ABORTED


class StaleTarget(ArmError):
    """The target is older than its TTL on the robot clock."""

    failure = arm_pb2.FAILURE_STALE_TARGET


class NoTarget(ArmError):
    """No (fresh, in-workspace) target is available."""

    failure = arm_pb2.FAILURE_NO_TARGET


class BadCommand(ArmError):
    """The command itself is malformed (unknown type, MOVE_JOINTS without seven positions)."""

    failure = arm_pb2.FAILURE_BAD_COMMAND


class BackendError(ArmError):
    """The robot backend failed (connection, driver error)."""

    failure = arm_pb2.FAILURE_ABORTED
