from harvest.v1 import arm_pb2 as _arm_pb2
from harvest.v1 import header_pb2 as _header_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class HarvestMode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    HARVEST_MODE_UNSPECIFIED: _ClassVar[HarvestMode]
    HARVEST_MODE_ONE: _ClassVar[HarvestMode]
    HARVEST_MODE_TREE: _ClassVar[HarvestMode]
    HARVEST_MODE_CONTINUOUS: _ClassVar[HarvestMode]

class HarvesterState(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    HARVESTER_STATE_UNSPECIFIED: _ClassVar[HarvesterState]
    HARVESTER_STATE_IDLE: _ClassVar[HarvesterState]
    HARVESTER_STATE_SCANNING: _ClassVar[HarvesterState]
    HARVESTER_STATE_LOOKING: _ClassVar[HarvesterState]
    HARVESTER_STATE_PICKING: _ClassVar[HarvesterState]
    HARVESTER_STATE_PAUSED: _ClassVar[HarvesterState]
    HARVESTER_STATE_DONE: _ClassVar[HarvesterState]
    HARVESTER_STATE_FAULT: _ClassVar[HarvesterState]

class HarvesterAction(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    HARVESTER_ACTION_UNSPECIFIED: _ClassVar[HarvesterAction]
    HARVESTER_ACTION_START: _ClassVar[HarvesterAction]
    HARVESTER_ACTION_PAUSE: _ClassVar[HarvesterAction]
    HARVESTER_ACTION_RESUME: _ClassVar[HarvesterAction]
    HARVESTER_ACTION_STOP: _ClassVar[HarvesterAction]
    HARVESTER_ACTION_STATUS: _ClassVar[HarvesterAction]

class ControlRefusal(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    CONTROL_REFUSAL_NONE: _ClassVar[ControlRefusal]
    CONTROL_REFUSAL_UNKNOWN_ACTION: _ClassVar[ControlRefusal]
    CONTROL_REFUSAL_UNKNOWN_MODE: _ClassVar[ControlRefusal]
    CONTROL_REFUSAL_BAD_COUNT: _ClassVar[ControlRefusal]
    CONTROL_REFUSAL_UNKNOWN_POSE: _ClassVar[ControlRefusal]
    CONTROL_REFUSAL_ALREADY_RUNNING: _ClassVar[ControlRefusal]
    CONTROL_REFUSAL_NOT_RUNNING: _ClassVar[ControlRefusal]
    CONTROL_REFUSAL_NOT_PAUSED: _ClassVar[ControlRefusal]
    CONTROL_REFUSAL_ARM_ESTOPPED: _ClassVar[ControlRefusal]
    CONTROL_REFUSAL_ARM_UNAVAILABLE: _ClassVar[ControlRefusal]
    CONTROL_REFUSAL_ARM_FAULT: _ClassVar[ControlRefusal]

class FruitStatus(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    FRUIT_STATUS_UNSPECIFIED: _ClassVar[FruitStatus]
    FRUIT_STATUS_PENDING: _ClassVar[FruitStatus]
    FRUIT_STATUS_PICKED: _ClassVar[FruitStatus]
    FRUIT_STATUS_FAILED: _ClassVar[FruitStatus]
    FRUIT_STATUS_SKIPPED: _ClassVar[FruitStatus]
HARVEST_MODE_UNSPECIFIED: HarvestMode
HARVEST_MODE_ONE: HarvestMode
HARVEST_MODE_TREE: HarvestMode
HARVEST_MODE_CONTINUOUS: HarvestMode
HARVESTER_STATE_UNSPECIFIED: HarvesterState
HARVESTER_STATE_IDLE: HarvesterState
HARVESTER_STATE_SCANNING: HarvesterState
HARVESTER_STATE_LOOKING: HarvesterState
HARVESTER_STATE_PICKING: HarvesterState
HARVESTER_STATE_PAUSED: HarvesterState
HARVESTER_STATE_DONE: HarvesterState
HARVESTER_STATE_FAULT: HarvesterState
HARVESTER_ACTION_UNSPECIFIED: HarvesterAction
HARVESTER_ACTION_START: HarvesterAction
HARVESTER_ACTION_PAUSE: HarvesterAction
HARVESTER_ACTION_RESUME: HarvesterAction
HARVESTER_ACTION_STOP: HarvesterAction
HARVESTER_ACTION_STATUS: HarvesterAction
CONTROL_REFUSAL_NONE: ControlRefusal
CONTROL_REFUSAL_UNKNOWN_ACTION: ControlRefusal
CONTROL_REFUSAL_UNKNOWN_MODE: ControlRefusal
CONTROL_REFUSAL_BAD_COUNT: ControlRefusal
CONTROL_REFUSAL_UNKNOWN_POSE: ControlRefusal
CONTROL_REFUSAL_ALREADY_RUNNING: ControlRefusal
CONTROL_REFUSAL_NOT_RUNNING: ControlRefusal
CONTROL_REFUSAL_NOT_PAUSED: ControlRefusal
CONTROL_REFUSAL_ARM_ESTOPPED: ControlRefusal
CONTROL_REFUSAL_ARM_UNAVAILABLE: ControlRefusal
CONTROL_REFUSAL_ARM_FAULT: ControlRefusal
FRUIT_STATUS_UNSPECIFIED: FruitStatus
FRUIT_STATUS_PENDING: FruitStatus
FRUIT_STATUS_PICKED: FruitStatus
FRUIT_STATUS_FAILED: FruitStatus
FRUIT_STATUS_SKIPPED: FruitStatus

class HarvesterControlRequest(_message.Message):
    __slots__ = ("header", "action", "mode", "max_picks", "views", "scan_poses", "requested_by")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    ACTION_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    MAX_PICKS_FIELD_NUMBER: _ClassVar[int]
    VIEWS_FIELD_NUMBER: _ClassVar[int]
    SCAN_POSES_FIELD_NUMBER: _ClassVar[int]
    REQUESTED_BY_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    action: HarvesterAction
    mode: HarvestMode
    max_picks: int
    views: int
    scan_poses: _containers.RepeatedScalarFieldContainer[str]
    requested_by: str
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., action: _Optional[_Union[HarvesterAction, str]] = ..., mode: _Optional[_Union[HarvestMode, str]] = ..., max_picks: _Optional[int] = ..., views: _Optional[int] = ..., scan_poses: _Optional[_Iterable[str]] = ..., requested_by: _Optional[str] = ...) -> None: ...

class HarvesterControlReply(_message.Message):
    __slots__ = ("header", "accepted", "refusal", "reason", "state", "run_id")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    ACCEPTED_FIELD_NUMBER: _ClassVar[int]
    REFUSAL_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    RUN_ID_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    accepted: bool
    refusal: ControlRefusal
    reason: str
    state: HarvesterState
    run_id: int
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., accepted: _Optional[bool] = ..., refusal: _Optional[_Union[ControlRefusal, str]] = ..., reason: _Optional[str] = ..., state: _Optional[_Union[HarvesterState, str]] = ..., run_id: _Optional[int] = ...) -> None: ...

class FruitEntry(_message.Message):
    __slots__ = ("fruit_id", "position_base_m", "radius_m", "occlusion_estimate", "views", "status", "attempts", "failure", "detail")
    FRUIT_ID_FIELD_NUMBER: _ClassVar[int]
    POSITION_BASE_M_FIELD_NUMBER: _ClassVar[int]
    RADIUS_M_FIELD_NUMBER: _ClassVar[int]
    OCCLUSION_ESTIMATE_FIELD_NUMBER: _ClassVar[int]
    VIEWS_FIELD_NUMBER: _ClassVar[int]
    STATUS_FIELD_NUMBER: _ClassVar[int]
    ATTEMPTS_FIELD_NUMBER: _ClassVar[int]
    FAILURE_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    fruit_id: int
    position_base_m: _header_pb2.Vector3
    radius_m: float
    occlusion_estimate: float
    views: int
    status: FruitStatus
    attempts: int
    failure: _arm_pb2.FailureReason
    detail: str
    def __init__(self, fruit_id: _Optional[int] = ..., position_base_m: _Optional[_Union[_header_pb2.Vector3, _Mapping]] = ..., radius_m: _Optional[float] = ..., occlusion_estimate: _Optional[float] = ..., views: _Optional[int] = ..., status: _Optional[_Union[FruitStatus, str]] = ..., attempts: _Optional[int] = ..., failure: _Optional[_Union[_arm_pb2.FailureReason, str]] = ..., detail: _Optional[str] = ...) -> None: ...

class PickRecord(_message.Message):
    __slots__ = ("fruit_id", "command_id", "succeeded", "failure", "detail", "pick_s", "look_s", "timings")
    FRUIT_ID_FIELD_NUMBER: _ClassVar[int]
    COMMAND_ID_FIELD_NUMBER: _ClassVar[int]
    SUCCEEDED_FIELD_NUMBER: _ClassVar[int]
    FAILURE_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    PICK_S_FIELD_NUMBER: _ClassVar[int]
    LOOK_S_FIELD_NUMBER: _ClassVar[int]
    TIMINGS_FIELD_NUMBER: _ClassVar[int]
    fruit_id: int
    command_id: int
    succeeded: bool
    failure: _arm_pb2.FailureReason
    detail: str
    pick_s: float
    look_s: float
    timings: _containers.RepeatedCompositeFieldContainer[_arm_pb2.StepTiming]
    def __init__(self, fruit_id: _Optional[int] = ..., command_id: _Optional[int] = ..., succeeded: _Optional[bool] = ..., failure: _Optional[_Union[_arm_pb2.FailureReason, str]] = ..., detail: _Optional[str] = ..., pick_s: _Optional[float] = ..., look_s: _Optional[float] = ..., timings: _Optional[_Iterable[_Union[_arm_pb2.StepTiming, _Mapping]]] = ...) -> None: ...

class HarvesterTransition(_message.Message):
    __slots__ = ("from_state", "to_state", "reason", "stamp_ns")
    FROM_STATE_FIELD_NUMBER: _ClassVar[int]
    TO_STATE_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    from_state: HarvesterState
    to_state: HarvesterState
    reason: str
    stamp_ns: int
    def __init__(self, from_state: _Optional[_Union[HarvesterState, str]] = ..., to_state: _Optional[_Union[HarvesterState, str]] = ..., reason: _Optional[str] = ..., stamp_ns: _Optional[int] = ...) -> None: ...

class HarvesterProgress(_message.Message):
    __slots__ = ("header", "state", "reason", "mode", "run_id", "current", "picked", "failed", "skipped", "pending", "picks", "fruits_per_minute", "elapsed_s", "fruits", "scan_pose", "scan_pass", "last_transition", "waiting_for")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    RUN_ID_FIELD_NUMBER: _ClassVar[int]
    CURRENT_FIELD_NUMBER: _ClassVar[int]
    PICKED_FIELD_NUMBER: _ClassVar[int]
    FAILED_FIELD_NUMBER: _ClassVar[int]
    SKIPPED_FIELD_NUMBER: _ClassVar[int]
    PENDING_FIELD_NUMBER: _ClassVar[int]
    PICKS_FIELD_NUMBER: _ClassVar[int]
    FRUITS_PER_MINUTE_FIELD_NUMBER: _ClassVar[int]
    ELAPSED_S_FIELD_NUMBER: _ClassVar[int]
    FRUITS_FIELD_NUMBER: _ClassVar[int]
    SCAN_POSE_FIELD_NUMBER: _ClassVar[int]
    SCAN_PASS_FIELD_NUMBER: _ClassVar[int]
    LAST_TRANSITION_FIELD_NUMBER: _ClassVar[int]
    WAITING_FOR_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    state: HarvesterState
    reason: str
    mode: HarvestMode
    run_id: int
    current: FruitEntry
    picked: int
    failed: int
    skipped: int
    pending: int
    picks: _containers.RepeatedCompositeFieldContainer[PickRecord]
    fruits_per_minute: float
    elapsed_s: float
    fruits: _containers.RepeatedCompositeFieldContainer[FruitEntry]
    scan_pose: str
    scan_pass: int
    last_transition: HarvesterTransition
    waiting_for: str
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., state: _Optional[_Union[HarvesterState, str]] = ..., reason: _Optional[str] = ..., mode: _Optional[_Union[HarvestMode, str]] = ..., run_id: _Optional[int] = ..., current: _Optional[_Union[FruitEntry, _Mapping]] = ..., picked: _Optional[int] = ..., failed: _Optional[int] = ..., skipped: _Optional[int] = ..., pending: _Optional[int] = ..., picks: _Optional[_Iterable[_Union[PickRecord, _Mapping]]] = ..., fruits_per_minute: _Optional[float] = ..., elapsed_s: _Optional[float] = ..., fruits: _Optional[_Iterable[_Union[FruitEntry, _Mapping]]] = ..., scan_pose: _Optional[str] = ..., scan_pass: _Optional[int] = ..., last_transition: _Optional[_Union[HarvesterTransition, _Mapping]] = ..., waiting_for: _Optional[str] = ...) -> None: ...
