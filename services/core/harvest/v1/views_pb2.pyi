from harvest.v1 import header_pb2 as _header_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class ViewPhase(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    VIEW_PHASE_UNSPECIFIED: _ClassVar[ViewPhase]
    VIEW_PHASE_PLANNED: _ClassVar[ViewPhase]
    VIEW_PHASE_DONE: _ClassVar[ViewPhase]
VIEW_PHASE_UNSPECIFIED: ViewPhase
VIEW_PHASE_PLANNED: ViewPhase
VIEW_PHASE_DONE: ViewPhase

class ViewCandidate(_message.Message):
    __slots__ = ("camera_pose_base", "yaw_deg", "pitch_deg", "predicted_exposure", "refused", "chosen")
    CAMERA_POSE_BASE_FIELD_NUMBER: _ClassVar[int]
    YAW_DEG_FIELD_NUMBER: _ClassVar[int]
    PITCH_DEG_FIELD_NUMBER: _ClassVar[int]
    PREDICTED_EXPOSURE_FIELD_NUMBER: _ClassVar[int]
    REFUSED_FIELD_NUMBER: _ClassVar[int]
    CHOSEN_FIELD_NUMBER: _ClassVar[int]
    camera_pose_base: _header_pb2.Pose
    yaw_deg: float
    pitch_deg: float
    predicted_exposure: float
    refused: str
    chosen: bool
    def __init__(self, camera_pose_base: _Optional[_Union[_header_pb2.Pose, _Mapping]] = ..., yaw_deg: _Optional[float] = ..., pitch_deg: _Optional[float] = ..., predicted_exposure: _Optional[float] = ..., refused: _Optional[str] = ..., chosen: _Optional[bool] = ...) -> None: ...

class ViewTaken(_message.Message):
    __slots__ = ("view", "camera_pose_base", "outcome", "detail", "predicted_exposure", "occlusion_estimate", "score", "centre_base_m", "radius_m", "true_occlusion", "move_s")
    VIEW_FIELD_NUMBER: _ClassVar[int]
    CAMERA_POSE_BASE_FIELD_NUMBER: _ClassVar[int]
    OUTCOME_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    PREDICTED_EXPOSURE_FIELD_NUMBER: _ClassVar[int]
    OCCLUSION_ESTIMATE_FIELD_NUMBER: _ClassVar[int]
    SCORE_FIELD_NUMBER: _ClassVar[int]
    CENTRE_BASE_M_FIELD_NUMBER: _ClassVar[int]
    RADIUS_M_FIELD_NUMBER: _ClassVar[int]
    TRUE_OCCLUSION_FIELD_NUMBER: _ClassVar[int]
    MOVE_S_FIELD_NUMBER: _ClassVar[int]
    view: int
    camera_pose_base: _header_pb2.Pose
    outcome: str
    detail: str
    predicted_exposure: float
    occlusion_estimate: float
    score: float
    centre_base_m: _header_pb2.Vector3
    radius_m: float
    true_occlusion: float
    move_s: float
    def __init__(self, view: _Optional[int] = ..., camera_pose_base: _Optional[_Union[_header_pb2.Pose, _Mapping]] = ..., outcome: _Optional[str] = ..., detail: _Optional[str] = ..., predicted_exposure: _Optional[float] = ..., occlusion_estimate: _Optional[float] = ..., score: _Optional[float] = ..., centre_base_m: _Optional[_Union[_header_pb2.Vector3, _Mapping]] = ..., radius_m: _Optional[float] = ..., true_occlusion: _Optional[float] = ..., move_s: _Optional[float] = ...) -> None: ...

class ViewDecision(_message.Message):
    __slots__ = ("header", "phase", "trial", "reason", "expected_centre_base_m", "expected_radius_m", "expectation_is_prior", "candidates", "views", "fused", "fused_centre_base_m", "fused_radius_m", "source_view", "fused_views", "fusion_spread_mm", "target_refreshed", "look_s")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    PHASE_FIELD_NUMBER: _ClassVar[int]
    TRIAL_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    EXPECTED_CENTRE_BASE_M_FIELD_NUMBER: _ClassVar[int]
    EXPECTED_RADIUS_M_FIELD_NUMBER: _ClassVar[int]
    EXPECTATION_IS_PRIOR_FIELD_NUMBER: _ClassVar[int]
    CANDIDATES_FIELD_NUMBER: _ClassVar[int]
    VIEWS_FIELD_NUMBER: _ClassVar[int]
    FUSED_FIELD_NUMBER: _ClassVar[int]
    FUSED_CENTRE_BASE_M_FIELD_NUMBER: _ClassVar[int]
    FUSED_RADIUS_M_FIELD_NUMBER: _ClassVar[int]
    SOURCE_VIEW_FIELD_NUMBER: _ClassVar[int]
    FUSED_VIEWS_FIELD_NUMBER: _ClassVar[int]
    FUSION_SPREAD_MM_FIELD_NUMBER: _ClassVar[int]
    TARGET_REFRESHED_FIELD_NUMBER: _ClassVar[int]
    LOOK_S_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    phase: ViewPhase
    trial: int
    reason: str
    expected_centre_base_m: _header_pb2.Vector3
    expected_radius_m: float
    expectation_is_prior: bool
    candidates: _containers.RepeatedCompositeFieldContainer[ViewCandidate]
    views: _containers.RepeatedCompositeFieldContainer[ViewTaken]
    fused: bool
    fused_centre_base_m: _header_pb2.Vector3
    fused_radius_m: float
    source_view: int
    fused_views: _containers.RepeatedScalarFieldContainer[int]
    fusion_spread_mm: float
    target_refreshed: bool
    look_s: float
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., phase: _Optional[_Union[ViewPhase, str]] = ..., trial: _Optional[int] = ..., reason: _Optional[str] = ..., expected_centre_base_m: _Optional[_Union[_header_pb2.Vector3, _Mapping]] = ..., expected_radius_m: _Optional[float] = ..., expectation_is_prior: _Optional[bool] = ..., candidates: _Optional[_Iterable[_Union[ViewCandidate, _Mapping]]] = ..., views: _Optional[_Iterable[_Union[ViewTaken, _Mapping]]] = ..., fused: _Optional[bool] = ..., fused_centre_base_m: _Optional[_Union[_header_pb2.Vector3, _Mapping]] = ..., fused_radius_m: _Optional[float] = ..., source_view: _Optional[int] = ..., fused_views: _Optional[_Iterable[int]] = ..., fusion_spread_mm: _Optional[float] = ..., target_refreshed: _Optional[bool] = ..., look_s: _Optional[float] = ...) -> None: ...
