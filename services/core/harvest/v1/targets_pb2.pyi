from harvest.v1 import header_pb2 as _header_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class PixelUV(_message.Message):
    __slots__ = ("u", "v")
    U_FIELD_NUMBER: _ClassVar[int]
    V_FIELD_NUMBER: _ClassVar[int]
    u: float
    v: float
    def __init__(self, u: _Optional[float] = ..., v: _Optional[float] = ...) -> None: ...

class PickingTarget(_message.Message):
    __slots__ = ("instance_id", "picking_pixel", "depth_m", "point_camera_m", "point_base_m", "quality", "occlusion_estimate", "score", "depth_strategy", "fruit_radius_m", "centre_base_m")
    INSTANCE_ID_FIELD_NUMBER: _ClassVar[int]
    PICKING_PIXEL_FIELD_NUMBER: _ClassVar[int]
    DEPTH_M_FIELD_NUMBER: _ClassVar[int]
    POINT_CAMERA_M_FIELD_NUMBER: _ClassVar[int]
    POINT_BASE_M_FIELD_NUMBER: _ClassVar[int]
    QUALITY_FIELD_NUMBER: _ClassVar[int]
    OCCLUSION_ESTIMATE_FIELD_NUMBER: _ClassVar[int]
    SCORE_FIELD_NUMBER: _ClassVar[int]
    DEPTH_STRATEGY_FIELD_NUMBER: _ClassVar[int]
    FRUIT_RADIUS_M_FIELD_NUMBER: _ClassVar[int]
    CENTRE_BASE_M_FIELD_NUMBER: _ClassVar[int]
    instance_id: int
    picking_pixel: PixelUV
    depth_m: float
    point_camera_m: _header_pb2.Vector3
    point_base_m: _header_pb2.Vector3
    quality: float
    occlusion_estimate: float
    score: float
    depth_strategy: str
    fruit_radius_m: float
    centre_base_m: _header_pb2.Vector3
    def __init__(self, instance_id: _Optional[int] = ..., picking_pixel: _Optional[_Union[PixelUV, _Mapping]] = ..., depth_m: _Optional[float] = ..., point_camera_m: _Optional[_Union[_header_pb2.Vector3, _Mapping]] = ..., point_base_m: _Optional[_Union[_header_pb2.Vector3, _Mapping]] = ..., quality: _Optional[float] = ..., occlusion_estimate: _Optional[float] = ..., score: _Optional[float] = ..., depth_strategy: _Optional[str] = ..., fruit_radius_m: _Optional[float] = ..., centre_base_m: _Optional[_Union[_header_pb2.Vector3, _Mapping]] = ...) -> None: ...

class PickingTargets(_message.Message):
    __slots__ = ("header", "ttl_ns", "targets", "output_seq", "camera_pose_base")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    TTL_NS_FIELD_NUMBER: _ClassVar[int]
    TARGETS_FIELD_NUMBER: _ClassVar[int]
    OUTPUT_SEQ_FIELD_NUMBER: _ClassVar[int]
    CAMERA_POSE_BASE_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    ttl_ns: int
    targets: _containers.RepeatedCompositeFieldContainer[PickingTarget]
    output_seq: int
    camera_pose_base: _header_pb2.Pose
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., ttl_ns: _Optional[int] = ..., targets: _Optional[_Iterable[_Union[PickingTarget, _Mapping]]] = ..., output_seq: _Optional[int] = ..., camera_pose_base: _Optional[_Union[_header_pb2.Pose, _Mapping]] = ...) -> None: ...
