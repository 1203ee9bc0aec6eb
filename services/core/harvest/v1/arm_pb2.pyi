from harvest.v1 import header_pb2 as _header_pb2
from harvest.v1 import targets_pb2 as _targets_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class ArmCommandType(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    ARM_COMMAND_UNSPECIFIED: _ClassVar[ArmCommandType]
    ARM_COMMAND_HARVEST: _ClassVar[ArmCommandType]
    ARM_COMMAND_HOME: _ClassVar[ArmCommandType]
    ARM_COMMAND_STOP: _ClassVar[ArmCommandType]
    ARM_COMMAND_ESTOP: _ClassVar[ArmCommandType]
    ARM_COMMAND_RESET: _ClassVar[ArmCommandType]
    ARM_COMMAND_MOVE_JOINTS: _ClassVar[ArmCommandType]

class FailureReason(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    FAILURE_NONE: _ClassVar[FailureReason]
    FAILURE_UNREACHABLE: _ClassVar[FailureReason]
    FAILURE_IK: _ClassVar[FailureReason]
    FAILURE_TIMEOUT: _ClassVar[FailureReason]
    FAILURE_GRIPPER: _ClassVar[FailureReason]
    FAILURE_ABORTED: _ClassVar[FailureReason]
    FAILURE_STALE_TARGET: _ClassVar[FailureReason]
    FAILURE_OUT_OF_WORKSPACE: _ClassVar[FailureReason]
    FAILURE_BUSY: _ClassVar[FailureReason]
    FAILURE_ESTOP: _ClassVar[FailureReason]
    FAILURE_NO_TARGET: _ClassVar[FailureReason]
    FAILURE_LIMITS: _ClassVar[FailureReason]
    FAILURE_NO_ROBOT_STATE: _ClassVar[FailureReason]
    FAILURE_BAD_COMMAND: _ClassVar[FailureReason]

class ResultKind(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    RESULT_UNSPECIFIED: _ClassVar[ResultKind]
    RESULT_ACCEPTED: _ClassVar[ResultKind]
    RESULT_QUEUED: _ClassVar[ResultKind]
    RESULT_REFUSED: _ClassVar[ResultKind]
    RESULT_STEP_DONE: _ClassVar[ResultKind]
    RESULT_SUCCEEDED: _ClassVar[ResultKind]
    RESULT_FAILED: _ClassVar[ResultKind]

class ArmMode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    ARM_MODE_UNSPECIFIED: _ClassVar[ArmMode]
    ARM_MODE_IDLE: _ClassVar[ArmMode]
    ARM_MODE_BUSY: _ClassVar[ArmMode]
    ARM_MODE_STOPPED: _ClassVar[ArmMode]
    ARM_MODE_ESTOPPED: _ClassVar[ArmMode]
    ARM_MODE_FAULT: _ClassVar[ArmMode]
ARM_COMMAND_UNSPECIFIED: ArmCommandType
ARM_COMMAND_HARVEST: ArmCommandType
ARM_COMMAND_HOME: ArmCommandType
ARM_COMMAND_STOP: ArmCommandType
ARM_COMMAND_ESTOP: ArmCommandType
ARM_COMMAND_RESET: ArmCommandType
ARM_COMMAND_MOVE_JOINTS: ArmCommandType
FAILURE_NONE: FailureReason
FAILURE_UNREACHABLE: FailureReason
FAILURE_IK: FailureReason
FAILURE_TIMEOUT: FailureReason
FAILURE_GRIPPER: FailureReason
FAILURE_ABORTED: FailureReason
FAILURE_STALE_TARGET: FailureReason
FAILURE_OUT_OF_WORKSPACE: FailureReason
FAILURE_BUSY: FailureReason
FAILURE_ESTOP: FailureReason
FAILURE_NO_TARGET: FailureReason
FAILURE_LIMITS: FailureReason
FAILURE_NO_ROBOT_STATE: FailureReason
FAILURE_BAD_COMMAND: FailureReason
RESULT_UNSPECIFIED: ResultKind
RESULT_ACCEPTED: ResultKind
RESULT_QUEUED: ResultKind
RESULT_REFUSED: ResultKind
RESULT_STEP_DONE: ResultKind
RESULT_SUCCEEDED: ResultKind
RESULT_FAILED: ResultKind
ARM_MODE_UNSPECIFIED: ArmMode
ARM_MODE_IDLE: ArmMode
ARM_MODE_BUSY: ArmMode
ARM_MODE_STOPPED: ArmMode
ARM_MODE_ESTOPPED: ArmMode
ARM_MODE_FAULT: ArmMode

class ArmCommand(_message.Message):
    __slots__ = ("header", "command_id", "type", "target", "target_stamp_ns", "target_ttl_ns", "joint_position_rad")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    COMMAND_ID_FIELD_NUMBER: _ClassVar[int]
    TYPE_FIELD_NUMBER: _ClassVar[int]
    TARGET_FIELD_NUMBER: _ClassVar[int]
    TARGET_STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    TARGET_TTL_NS_FIELD_NUMBER: _ClassVar[int]
    JOINT_POSITION_RAD_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    command_id: int
    type: ArmCommandType
    target: _targets_pb2.PickingTarget
    target_stamp_ns: int
    target_ttl_ns: int
    joint_position_rad: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., command_id: _Optional[int] = ..., type: _Optional[_Union[ArmCommandType, str]] = ..., target: _Optional[_Union[_targets_pb2.PickingTarget, _Mapping]] = ..., target_stamp_ns: _Optional[int] = ..., target_ttl_ns: _Optional[int] = ..., joint_position_rad: _Optional[_Iterable[float]] = ...) -> None: ...

class StepTiming(_message.Message):
    __slots__ = ("step", "duration_s", "planning_ms")
    STEP_FIELD_NUMBER: _ClassVar[int]
    DURATION_S_FIELD_NUMBER: _ClassVar[int]
    PLANNING_MS_FIELD_NUMBER: _ClassVar[int]
    step: str
    duration_s: float
    planning_ms: float
    def __init__(self, step: _Optional[str] = ..., duration_s: _Optional[float] = ..., planning_ms: _Optional[float] = ...) -> None: ...

class ArmResult(_message.Message):
    __slots__ = ("header", "command_id", "kind", "step", "failure", "detail", "timings", "target_base_m", "acknowledged_command_ids")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    COMMAND_ID_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    STEP_FIELD_NUMBER: _ClassVar[int]
    FAILURE_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    TIMINGS_FIELD_NUMBER: _ClassVar[int]
    TARGET_BASE_M_FIELD_NUMBER: _ClassVar[int]
    ACKNOWLEDGED_COMMAND_IDS_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    command_id: int
    kind: ResultKind
    step: str
    failure: FailureReason
    detail: str
    timings: _containers.RepeatedCompositeFieldContainer[StepTiming]
    target_base_m: _header_pb2.Vector3
    acknowledged_command_ids: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., command_id: _Optional[int] = ..., kind: _Optional[_Union[ResultKind, str]] = ..., step: _Optional[str] = ..., failure: _Optional[_Union[FailureReason, str]] = ..., detail: _Optional[str] = ..., timings: _Optional[_Iterable[_Union[StepTiming, _Mapping]]] = ..., target_base_m: _Optional[_Union[_header_pb2.Vector3, _Mapping]] = ..., acknowledged_command_ids: _Optional[_Iterable[int]] = ...) -> None: ...

class ArmState(_message.Message):
    __slots__ = ("header", "mode", "step", "command_id", "queued", "tcp_base_m", "detail")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    STEP_FIELD_NUMBER: _ClassVar[int]
    COMMAND_ID_FIELD_NUMBER: _ClassVar[int]
    QUEUED_FIELD_NUMBER: _ClassVar[int]
    TCP_BASE_M_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    mode: ArmMode
    step: str
    command_id: int
    queued: int
    tcp_base_m: _header_pb2.Vector3
    detail: str
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., mode: _Optional[_Union[ArmMode, str]] = ..., step: _Optional[str] = ..., command_id: _Optional[int] = ..., queued: _Optional[int] = ..., tcp_base_m: _Optional[_Union[_header_pb2.Vector3, _Mapping]] = ..., detail: _Optional[str] = ...) -> None: ...

class ArmResultQuery(_message.Message):
    __slots__ = ("command_id",)
    COMMAND_ID_FIELD_NUMBER: _ClassVar[int]
    command_id: int
    def __init__(self, command_id: _Optional[int] = ...) -> None: ...
