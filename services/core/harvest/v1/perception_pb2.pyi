from harvest.v1 import header_pb2 as _header_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class MaskCodec(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    MASK_CODEC_UNSPECIFIED: _ClassVar[MaskCodec]
    MASK_CODEC_BITPACK: _ClassVar[MaskCodec]
    MASK_CODEC_RLE: _ClassVar[MaskCodec]
MASK_CODEC_UNSPECIFIED: MaskCodec
MASK_CODEC_BITPACK: MaskCodec
MASK_CODEC_RLE: MaskCodec

class Box2D(_message.Message):
    __slots__ = ("x_min", "y_min", "x_max", "y_max")
    X_MIN_FIELD_NUMBER: _ClassVar[int]
    Y_MIN_FIELD_NUMBER: _ClassVar[int]
    X_MAX_FIELD_NUMBER: _ClassVar[int]
    Y_MAX_FIELD_NUMBER: _ClassVar[int]
    x_min: float
    y_min: float
    x_max: float
    y_max: float
    def __init__(self, x_min: _Optional[float] = ..., y_min: _Optional[float] = ..., x_max: _Optional[float] = ..., y_max: _Optional[float] = ...) -> None: ...

class CompactMask(_message.Message):
    __slots__ = ("codec", "x", "y", "width", "height", "data")
    CODEC_FIELD_NUMBER: _ClassVar[int]
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    codec: MaskCodec
    x: int
    y: int
    width: int
    height: int
    data: bytes
    def __init__(self, codec: _Optional[_Union[MaskCodec, str]] = ..., x: _Optional[int] = ..., y: _Optional[int] = ..., width: _Optional[int] = ..., height: _Optional[int] = ..., data: _Optional[bytes] = ...) -> None: ...

class InstanceMask(_message.Message):
    __slots__ = ("instance_id", "score", "class_id", "class_name", "box", "amodal_mask", "visible_mask", "occlusion_ratio")
    INSTANCE_ID_FIELD_NUMBER: _ClassVar[int]
    SCORE_FIELD_NUMBER: _ClassVar[int]
    CLASS_ID_FIELD_NUMBER: _ClassVar[int]
    CLASS_NAME_FIELD_NUMBER: _ClassVar[int]
    BOX_FIELD_NUMBER: _ClassVar[int]
    AMODAL_MASK_FIELD_NUMBER: _ClassVar[int]
    VISIBLE_MASK_FIELD_NUMBER: _ClassVar[int]
    OCCLUSION_RATIO_FIELD_NUMBER: _ClassVar[int]
    instance_id: int
    score: float
    class_id: int
    class_name: str
    box: Box2D
    amodal_mask: CompactMask
    visible_mask: CompactMask
    occlusion_ratio: float
    def __init__(self, instance_id: _Optional[int] = ..., score: _Optional[float] = ..., class_id: _Optional[int] = ..., class_name: _Optional[str] = ..., box: _Optional[_Union[Box2D, _Mapping]] = ..., amodal_mask: _Optional[_Union[CompactMask, _Mapping]] = ..., visible_mask: _Optional[_Union[CompactMask, _Mapping]] = ..., occlusion_ratio: _Optional[float] = ...) -> None: ...

class Timings(_message.Message):
    __slots__ = ("preprocess_ms", "inference_ms", "postprocess_ms", "total_ms")
    PREPROCESS_MS_FIELD_NUMBER: _ClassVar[int]
    INFERENCE_MS_FIELD_NUMBER: _ClassVar[int]
    POSTPROCESS_MS_FIELD_NUMBER: _ClassVar[int]
    TOTAL_MS_FIELD_NUMBER: _ClassVar[int]
    preprocess_ms: float
    inference_ms: float
    postprocess_ms: float
    total_ms: float
    def __init__(self, preprocess_ms: _Optional[float] = ..., inference_ms: _Optional[float] = ..., postprocess_ms: _Optional[float] = ..., total_ms: _Optional[float] = ...) -> None: ...

class InstanceMasks(_message.Message):
    __slots__ = ("header", "camera_id", "image_width", "image_height", "model_id", "instances", "timings", "output_seq")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    CAMERA_ID_FIELD_NUMBER: _ClassVar[int]
    IMAGE_WIDTH_FIELD_NUMBER: _ClassVar[int]
    IMAGE_HEIGHT_FIELD_NUMBER: _ClassVar[int]
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    INSTANCES_FIELD_NUMBER: _ClassVar[int]
    TIMINGS_FIELD_NUMBER: _ClassVar[int]
    OUTPUT_SEQ_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    camera_id: str
    image_width: int
    image_height: int
    model_id: str
    instances: _containers.RepeatedCompositeFieldContainer[InstanceMask]
    timings: Timings
    output_seq: int
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., camera_id: _Optional[str] = ..., image_width: _Optional[int] = ..., image_height: _Optional[int] = ..., model_id: _Optional[str] = ..., instances: _Optional[_Iterable[_Union[InstanceMask, _Mapping]]] = ..., timings: _Optional[_Union[Timings, _Mapping]] = ..., output_seq: _Optional[int] = ...) -> None: ...
