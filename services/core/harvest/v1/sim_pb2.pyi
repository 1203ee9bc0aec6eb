from harvest.v1 import header_pb2 as _header_pb2
from harvest.v1 import perception_pb2 as _perception_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class OcclusionLevel(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    OCCLUSION_UNSPECIFIED: _ClassVar[OcclusionLevel]
    OCCLUSION_ZERO: _ClassVar[OcclusionLevel]
    OCCLUSION_LOW: _ClassVar[OcclusionLevel]
    OCCLUSION_MEDIUM: _ClassVar[OcclusionLevel]
    OCCLUSION_HIGH: _ClassVar[OcclusionLevel]
OCCLUSION_UNSPECIFIED: OcclusionLevel
OCCLUSION_ZERO: OcclusionLevel
OCCLUSION_LOW: OcclusionLevel
OCCLUSION_MEDIUM: OcclusionLevel
OCCLUSION_HIGH: OcclusionLevel

class FruitState(_message.Message):
    __slots__ = ("fruit_id", "pose_base", "radii_m", "attached", "in_basket", "occlusion_ratio", "occlusion_level", "amodal_mask", "visible_mask", "fixture_peak_force_n", "released_at_s")
    FRUIT_ID_FIELD_NUMBER: _ClassVar[int]
    POSE_BASE_FIELD_NUMBER: _ClassVar[int]
    RADII_M_FIELD_NUMBER: _ClassVar[int]
    ATTACHED_FIELD_NUMBER: _ClassVar[int]
    IN_BASKET_FIELD_NUMBER: _ClassVar[int]
    OCCLUSION_RATIO_FIELD_NUMBER: _ClassVar[int]
    OCCLUSION_LEVEL_FIELD_NUMBER: _ClassVar[int]
    AMODAL_MASK_FIELD_NUMBER: _ClassVar[int]
    VISIBLE_MASK_FIELD_NUMBER: _ClassVar[int]
    FIXTURE_PEAK_FORCE_N_FIELD_NUMBER: _ClassVar[int]
    RELEASED_AT_S_FIELD_NUMBER: _ClassVar[int]
    fruit_id: int
    pose_base: _header_pb2.Pose
    radii_m: _header_pb2.Vector3
    attached: bool
    in_basket: bool
    occlusion_ratio: float
    occlusion_level: OcclusionLevel
    amodal_mask: _perception_pb2.CompactMask
    visible_mask: _perception_pb2.CompactMask
    fixture_peak_force_n: float
    released_at_s: float
    def __init__(self, fruit_id: _Optional[int] = ..., pose_base: _Optional[_Union[_header_pb2.Pose, _Mapping]] = ..., radii_m: _Optional[_Union[_header_pb2.Vector3, _Mapping]] = ..., attached: _Optional[bool] = ..., in_basket: _Optional[bool] = ..., occlusion_ratio: _Optional[float] = ..., occlusion_level: _Optional[_Union[OcclusionLevel, str]] = ..., amodal_mask: _Optional[_Union[_perception_pb2.CompactMask, _Mapping]] = ..., visible_mask: _Optional[_Union[_perception_pb2.CompactMask, _Mapping]] = ..., fixture_peak_force_n: _Optional[float] = ..., released_at_s: _Optional[float] = ...) -> None: ...

class GroundTruthRequest(_message.Message):
    __slots__ = ("include_masks",)
    INCLUDE_MASKS_FIELD_NUMBER: _ClassVar[int]
    include_masks: bool
    def __init__(self, include_masks: _Optional[bool] = ...) -> None: ...

class GroundTruth(_message.Message):
    __slots__ = ("header", "fruits", "camera_pose_base", "frame_seq", "tcp_pose_base", "gripper_width_m")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    FRUITS_FIELD_NUMBER: _ClassVar[int]
    CAMERA_POSE_BASE_FIELD_NUMBER: _ClassVar[int]
    FRAME_SEQ_FIELD_NUMBER: _ClassVar[int]
    TCP_POSE_BASE_FIELD_NUMBER: _ClassVar[int]
    GRIPPER_WIDTH_M_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    fruits: _containers.RepeatedCompositeFieldContainer[FruitState]
    camera_pose_base: _header_pb2.Pose
    frame_seq: int
    tcp_pose_base: _header_pb2.Pose
    gripper_width_m: float
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., fruits: _Optional[_Iterable[_Union[FruitState, _Mapping]]] = ..., camera_pose_base: _Optional[_Union[_header_pb2.Pose, _Mapping]] = ..., frame_seq: _Optional[int] = ..., tcp_pose_base: _Optional[_Union[_header_pb2.Pose, _Mapping]] = ..., gripper_width_m: _Optional[float] = ...) -> None: ...

class SimResetRequest(_message.Message):
    __slots__ = ("seed", "fruit_occlusion", "requested_by")
    SEED_FIELD_NUMBER: _ClassVar[int]
    FRUIT_OCCLUSION_FIELD_NUMBER: _ClassVar[int]
    REQUESTED_BY_FIELD_NUMBER: _ClassVar[int]
    seed: int
    fruit_occlusion: _containers.RepeatedScalarFieldContainer[OcclusionLevel]
    requested_by: str
    def __init__(self, seed: _Optional[int] = ..., fruit_occlusion: _Optional[_Iterable[_Union[OcclusionLevel, str]]] = ..., requested_by: _Optional[str] = ...) -> None: ...

class SimResetReply(_message.Message):
    __slots__ = ("ok", "detail", "ground_truth")
    OK_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    GROUND_TRUTH_FIELD_NUMBER: _ClassVar[int]
    ok: bool
    detail: str
    ground_truth: GroundTruth
    def __init__(self, ok: _Optional[bool] = ..., detail: _Optional[str] = ..., ground_truth: _Optional[_Union[GroundTruth, _Mapping]] = ...) -> None: ...
