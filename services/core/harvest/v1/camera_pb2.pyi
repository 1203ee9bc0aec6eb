from harvest.v1 import header_pb2 as _header_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class DistortionModel(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    DISTORTION_NONE: _ClassVar[DistortionModel]
    DISTORTION_PLUMB_BOB: _ClassVar[DistortionModel]
    DISTORTION_BROWN_CONRADY: _ClassVar[DistortionModel]
    DISTORTION_INVERSE_BROWN_CONRADY: _ClassVar[DistortionModel]

class RgbEncoding(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    RGB_ENCODING_UNSPECIFIED: _ClassVar[RgbEncoding]
    RGB_ENCODING_RGB8: _ClassVar[RgbEncoding]
    RGB_ENCODING_JPEG: _ClassVar[RgbEncoding]
    RGB_ENCODING_PNG: _ClassVar[RgbEncoding]

class DepthEncoding(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    DEPTH_ENCODING_UNSPECIFIED: _ClassVar[DepthEncoding]
    DEPTH_ENCODING_U16LE_MM: _ClassVar[DepthEncoding]
    DEPTH_ENCODING_PNG16_MM: _ClassVar[DepthEncoding]
DISTORTION_NONE: DistortionModel
DISTORTION_PLUMB_BOB: DistortionModel
DISTORTION_BROWN_CONRADY: DistortionModel
DISTORTION_INVERSE_BROWN_CONRADY: DistortionModel
RGB_ENCODING_UNSPECIFIED: RgbEncoding
RGB_ENCODING_RGB8: RgbEncoding
RGB_ENCODING_JPEG: RgbEncoding
RGB_ENCODING_PNG: RgbEncoding
DEPTH_ENCODING_UNSPECIFIED: DepthEncoding
DEPTH_ENCODING_U16LE_MM: DepthEncoding
DEPTH_ENCODING_PNG16_MM: DepthEncoding

class CameraIntrinsics(_message.Message):
    __slots__ = ("width", "height", "fx", "fy", "cx", "cy", "distortion_model", "distortion")
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    FX_FIELD_NUMBER: _ClassVar[int]
    FY_FIELD_NUMBER: _ClassVar[int]
    CX_FIELD_NUMBER: _ClassVar[int]
    CY_FIELD_NUMBER: _ClassVar[int]
    DISTORTION_MODEL_FIELD_NUMBER: _ClassVar[int]
    DISTORTION_FIELD_NUMBER: _ClassVar[int]
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion_model: DistortionModel
    distortion: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, width: _Optional[int] = ..., height: _Optional[int] = ..., fx: _Optional[float] = ..., fy: _Optional[float] = ..., cx: _Optional[float] = ..., cy: _Optional[float] = ..., distortion_model: _Optional[_Union[DistortionModel, str]] = ..., distortion: _Optional[_Iterable[float]] = ...) -> None: ...

class RgbdFrame(_message.Message):
    __slots__ = ("header", "camera_id", "width", "height", "rgb_encoding", "rgb", "depth_encoding", "depth", "intrinsics")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    CAMERA_ID_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    RGB_ENCODING_FIELD_NUMBER: _ClassVar[int]
    RGB_FIELD_NUMBER: _ClassVar[int]
    DEPTH_ENCODING_FIELD_NUMBER: _ClassVar[int]
    DEPTH_FIELD_NUMBER: _ClassVar[int]
    INTRINSICS_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    camera_id: str
    width: int
    height: int
    rgb_encoding: RgbEncoding
    rgb: bytes
    depth_encoding: DepthEncoding
    depth: bytes
    intrinsics: CameraIntrinsics
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., camera_id: _Optional[str] = ..., width: _Optional[int] = ..., height: _Optional[int] = ..., rgb_encoding: _Optional[_Union[RgbEncoding, str]] = ..., rgb: _Optional[bytes] = ..., depth_encoding: _Optional[_Union[DepthEncoding, str]] = ..., depth: _Optional[bytes] = ..., intrinsics: _Optional[_Union[CameraIntrinsics, _Mapping]] = ...) -> None: ...
