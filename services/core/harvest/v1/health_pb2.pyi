from harvest.v1 import header_pb2 as _header_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class HealthState(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    HEALTH_UNSPECIFIED: _ClassVar[HealthState]
    HEALTH_STARTING: _ClassVar[HealthState]
    HEALTH_OK: _ClassVar[HealthState]
    HEALTH_DEGRADED: _ClassVar[HealthState]
    HEALTH_ERROR: _ClassVar[HealthState]
    HEALTH_STOPPING: _ClassVar[HealthState]
HEALTH_UNSPECIFIED: HealthState
HEALTH_STARTING: HealthState
HEALTH_OK: HealthState
HEALTH_DEGRADED: HealthState
HEALTH_ERROR: HealthState
HEALTH_STOPPING: HealthState

class StreamStats(_message.Message):
    __slots__ = ("key", "received", "processed", "published", "malformed", "dropped", "drop_reasons", "rate_hz")
    class DropReasonsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: int
        def __init__(self, key: _Optional[str] = ..., value: _Optional[int] = ...) -> None: ...
    KEY_FIELD_NUMBER: _ClassVar[int]
    RECEIVED_FIELD_NUMBER: _ClassVar[int]
    PROCESSED_FIELD_NUMBER: _ClassVar[int]
    PUBLISHED_FIELD_NUMBER: _ClassVar[int]
    MALFORMED_FIELD_NUMBER: _ClassVar[int]
    DROPPED_FIELD_NUMBER: _ClassVar[int]
    DROP_REASONS_FIELD_NUMBER: _ClassVar[int]
    RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    key: str
    received: int
    processed: int
    published: int
    malformed: int
    dropped: int
    drop_reasons: _containers.ScalarMap[str, int]
    rate_hz: float
    def __init__(self, key: _Optional[str] = ..., received: _Optional[int] = ..., processed: _Optional[int] = ..., published: _Optional[int] = ..., malformed: _Optional[int] = ..., dropped: _Optional[int] = ..., drop_reasons: _Optional[_Mapping[str, int]] = ..., rate_hz: _Optional[float] = ...) -> None: ...

class Health(_message.Message):
    __slots__ = ("header", "service", "version", "state", "uptime_s", "pid", "hostname", "streams", "info", "config_json", "detail")
    class InfoEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: str
        def __init__(self, key: _Optional[str] = ..., value: _Optional[str] = ...) -> None: ...
    HEADER_FIELD_NUMBER: _ClassVar[int]
    SERVICE_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    UPTIME_S_FIELD_NUMBER: _ClassVar[int]
    PID_FIELD_NUMBER: _ClassVar[int]
    HOSTNAME_FIELD_NUMBER: _ClassVar[int]
    STREAMS_FIELD_NUMBER: _ClassVar[int]
    INFO_FIELD_NUMBER: _ClassVar[int]
    CONFIG_JSON_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    service: str
    version: str
    state: HealthState
    uptime_s: float
    pid: int
    hostname: str
    streams: _containers.RepeatedCompositeFieldContainer[StreamStats]
    info: _containers.ScalarMap[str, str]
    config_json: str
    detail: str
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., service: _Optional[str] = ..., version: _Optional[str] = ..., state: _Optional[_Union[HealthState, str]] = ..., uptime_s: _Optional[float] = ..., pid: _Optional[int] = ..., hostname: _Optional[str] = ..., streams: _Optional[_Iterable[_Union[StreamStats, _Mapping]]] = ..., info: _Optional[_Mapping[str, str]] = ..., config_json: _Optional[str] = ..., detail: _Optional[str] = ...) -> None: ...

class Heartbeat(_message.Message):
    __slots__ = ("header", "service", "period_s", "session_id")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    SERVICE_FIELD_NUMBER: _ClassVar[int]
    PERIOD_S_FIELD_NUMBER: _ClassVar[int]
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    service: str
    period_s: float
    session_id: str
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., service: _Optional[str] = ..., period_s: _Optional[float] = ..., session_id: _Optional[str] = ...) -> None: ...
