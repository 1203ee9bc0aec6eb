from harvest.v1 import header_pb2 as _header_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class JointState(_message.Message):
    __slots__ = ("header", "names", "position_rad", "velocity_rad_s", "effort_nm", "gripper_width_m", "gripper_grasped")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    NAMES_FIELD_NUMBER: _ClassVar[int]
    POSITION_RAD_FIELD_NUMBER: _ClassVar[int]
    VELOCITY_RAD_S_FIELD_NUMBER: _ClassVar[int]
    EFFORT_NM_FIELD_NUMBER: _ClassVar[int]
    GRIPPER_WIDTH_M_FIELD_NUMBER: _ClassVar[int]
    GRIPPER_GRASPED_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    names: _containers.RepeatedScalarFieldContainer[str]
    position_rad: _containers.RepeatedScalarFieldContainer[float]
    velocity_rad_s: _containers.RepeatedScalarFieldContainer[float]
    effort_nm: _containers.RepeatedScalarFieldContainer[float]
    gripper_width_m: float
    gripper_grasped: bool
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., names: _Optional[_Iterable[str]] = ..., position_rad: _Optional[_Iterable[float]] = ..., velocity_rad_s: _Optional[_Iterable[float]] = ..., effort_nm: _Optional[_Iterable[float]] = ..., gripper_width_m: _Optional[float] = ..., gripper_grasped: _Optional[bool] = ...) -> None: ...

class JointTrajectoryPoint(_message.Message):
    __slots__ = ("time_from_start_s", "position_rad", "velocity_rad_s", "acceleration_rad_s2")
    TIME_FROM_START_S_FIELD_NUMBER: _ClassVar[int]
    POSITION_RAD_FIELD_NUMBER: _ClassVar[int]
    VELOCITY_RAD_S_FIELD_NUMBER: _ClassVar[int]
    ACCELERATION_RAD_S2_FIELD_NUMBER: _ClassVar[int]
    time_from_start_s: float
    position_rad: _containers.RepeatedScalarFieldContainer[float]
    velocity_rad_s: _containers.RepeatedScalarFieldContainer[float]
    acceleration_rad_s2: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, time_from_start_s: _Optional[float] = ..., position_rad: _Optional[_Iterable[float]] = ..., velocity_rad_s: _Optional[_Iterable[float]] = ..., acceleration_rad_s2: _Optional[_Iterable[float]] = ...) -> None: ...

class JointTrajectory(_message.Message):
    __slots__ = ("header", "names", "points", "trajectory_id")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    NAMES_FIELD_NUMBER: _ClassVar[int]
    POINTS_FIELD_NUMBER: _ClassVar[int]
    TRAJECTORY_ID_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    names: _containers.RepeatedScalarFieldContainer[str]
    points: _containers.RepeatedCompositeFieldContainer[JointTrajectoryPoint]
    trajectory_id: int
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., names: _Optional[_Iterable[str]] = ..., points: _Optional[_Iterable[_Union[JointTrajectoryPoint, _Mapping]]] = ..., trajectory_id: _Optional[int] = ...) -> None: ...

class GripperCommand(_message.Message):
    __slots__ = ("header", "width_m", "speed_m_s", "force_n", "command_id")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    WIDTH_M_FIELD_NUMBER: _ClassVar[int]
    SPEED_M_S_FIELD_NUMBER: _ClassVar[int]
    FORCE_N_FIELD_NUMBER: _ClassVar[int]
    COMMAND_ID_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    width_m: float
    speed_m_s: float
    force_n: float
    command_id: int
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., width_m: _Optional[float] = ..., speed_m_s: _Optional[float] = ..., force_n: _Optional[float] = ..., command_id: _Optional[int] = ...) -> None: ...
