"""Encode and decode RGB-D frames (harvest.v1.RgbdFrame) to and from numpy arrays.

Publishers write a frame's bytes with :func:`rgbd_payload` and subscribers read them as an :class:`RgbdFrameView`
(the pixel fields as memoryviews into the payload): the 1.5 MB of pixels are not copied by protobuf on either
side, and the bytes on the wire are an ordinary ``RgbdFrame`` for every other reader and in recordings.
"""

from __future__ import annotations

import numpy as np

from harvest.v1 import camera_pb2

from .camera import PinholeCamera
from .errors import DecodeError

RGB_CODECS = {
    "rgb8": camera_pb2.RGB_ENCODING_RGB8,
    "jpeg": camera_pb2.RGB_ENCODING_JPEG,
    "png": camera_pb2.RGB_ENCODING_PNG,
}
DEPTH_CODECS = {"u16": camera_pb2.DEPTH_ENCODING_U16LE_MM, "png16": camera_pb2.DEPTH_ENCODING_PNG16_MM}


def _cv2():
    try:
        import cv2
    except ImportError as exc:  # JPEG/PNG payloads need OpenCV; raw ones do not
        raise DecodeError(
            "JPEG/PNG frame payloads need opencv-python-headless (pip install harvest-core[codecs])"
        ) from exc
    return cv2


def intrinsics_msg(
    width: int, height: int, fx: float, fy: float, cx: float, cy: float, distortion: list[float] | None = None
) -> camera_pb2.CameraIntrinsics:
    """harvest.v1.CameraIntrinsics (:class:`harvest_core.camera.PinholeCamera` validates the numbers)."""
    return PinholeCamera(width, height, fx, fy, cx, cy, tuple(distortion or ())).to_msg()


def k_matrix(intr: camera_pb2.CameraIntrinsics) -> np.ndarray:
    return PinholeCamera.from_msg(intr).k


def _frame_meta(
    h: int, w: int, intrinsics: camera_pb2.CameraIntrinsics, stamp_ns: int, seq: int, robot_id: str, camera_id: str
) -> camera_pb2.RgbdFrame:
    frame = camera_pb2.RgbdFrame(camera_id=camera_id, width=w, height=h)
    frame.header.stamp_ns = stamp_ns
    frame.header.seq = seq
    frame.header.robot_id = robot_id
    frame.header.frame_id = f"{camera_id}_optical"
    frame.intrinsics.CopyFrom(intrinsics)
    return frame


def _pixel_payloads(
    rgb: np.ndarray, depth_mm: np.ndarray, rgb_codec: str, depth_codec: str, jpeg_quality: int
) -> tuple[np.ndarray, np.ndarray]:
    """The rgb and depth payloads as contiguous uint8 arrays: the pixels themselves (raw codecs: no copy) or
    the encoded image."""
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb must be HxWx3 uint8, got {rgb.shape} {rgb.dtype}")
    if depth_mm.dtype != np.uint16 or depth_mm.shape != rgb.shape[:2]:
        raise ValueError(f"depth_mm must be uint16 {rgb.shape[:2]}, got {depth_mm.shape} {depth_mm.dtype}")
    if rgb_codec not in RGB_CODECS:
        raise ValueError(f"rgb_codec must be one of {', '.join(RGB_CODECS)}, got {rgb_codec!r}")
    if depth_codec not in DEPTH_CODECS:
        raise ValueError(f"depth_codec must be one of {', '.join(DEPTH_CODECS)}, got {depth_codec!r}")
    if rgb_codec == "rgb8":
        rgb_out = np.ascontiguousarray(rgb).reshape(-1)
    else:
        cv2 = _cv2()
        bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if rgb_codec == "jpeg" else []
        ok, buf = cv2.imencode(".jpg" if rgb_codec == "jpeg" else ".png", bgr, params)
        if not ok:
            raise ValueError("image encoding failed")
        rgb_out = buf.reshape(-1)
    if depth_codec == "u16":
        depth_out = np.ascontiguousarray(depth_mm.astype("<u2", copy=False)).reshape(-1).view(np.uint8)
    else:
        ok, buf = _cv2().imencode(".png", depth_mm)
        if not ok:
            raise ValueError("depth encoding failed")
        depth_out = buf.reshape(-1)
    return rgb_out, depth_out


def encode_rgbd(
    rgb: np.ndarray,
    depth_mm: np.ndarray,
    intrinsics: camera_pb2.CameraIntrinsics,
    stamp_ns: int,
    seq: int,
    robot_id: str,
    camera_id: str = "wrist",
    rgb_codec: str = "rgb8",
    depth_codec: str = "u16",
    jpeg_quality: int = 90,
) -> camera_pb2.RgbdFrame:
    """Build a frame from an HxWx3 uint8 RGB image and an HxW uint16 depth image in millimetres.

    To publish, :func:`rgbd_payload` gives the same message's bytes without protobuf copies of the pixels."""
    rgb_out, depth_out = _pixel_payloads(rgb, depth_mm, rgb_codec, depth_codec, jpeg_quality)
    h, w = depth_mm.shape
    frame = _frame_meta(h, w, intrinsics, stamp_ns, seq, robot_id, camera_id)
    frame.rgb_encoding = RGB_CODECS[rgb_codec]
    frame.rgb = rgb_out.tobytes()
    frame.depth_encoding = DEPTH_CODECS[depth_codec]
    frame.depth = depth_out.tobytes()
    return frame


# ---- the wire form without protobuf copies --------------------------------------------------------------------
_RGB_FIELD = camera_pb2.RgbdFrame.DESCRIPTOR.fields_by_name["rgb"].number
_DEPTH_FIELD = camera_pb2.RgbdFrame.DESCRIPTOR.fields_by_name["depth"].number
_LEN = 2  # protobuf wire type of bytes / string / sub-messages


def _varint_bytes(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _read_varint(buf: memoryview, i: int) -> tuple[int, int]:
    result, shift, n = 0, 0, len(buf)
    while True:
        if i >= n:
            raise DecodeError("truncated varint")
        b = buf[i]
        i += 1
        result |= (b & 0x7F) << shift
        if b < 0x80:
            return result, i
        shift += 7
        if shift > 63:
            raise DecodeError("varint longer than 10 bytes")


def rgbd_payload(
    rgb: np.ndarray,
    depth_mm: np.ndarray,
    intrinsics: camera_pb2.CameraIntrinsics,
    stamp_ns: int,
    seq: int,
    robot_id: str,
    camera_id: str = "wrist",
    rgb_codec: str = "rgb8",
    depth_codec: str = "u16",
    jpeg_quality: int = 90,
) -> bytearray:
    """The serialized ``RgbdFrame`` of :func:`encode_rgbd`'s arguments, written once into one buffer.

    The metadata (header, sizes, encodings, intrinsics) is serialized by protobuf; the two pixel fields are
    written after it, tag and length by hand, the pixels copied once from the arrays. Protobuf parsers accept
    fields in any order, so every subscriber and every recording reads it as the same ``RgbdFrame``. Where
    ``encode_rgbd(...).SerializeToString()`` copies the pixels three times (array to bytes, into the message,
    into the serialization), this copies them once."""
    rgb_out, depth_out = _pixel_payloads(rgb, depth_mm, rgb_codec, depth_codec, jpeg_quality)
    h, w = depth_mm.shape
    meta = _frame_meta(h, w, intrinsics, stamp_ns, seq, robot_id, camera_id)
    meta.rgb_encoding = RGB_CODECS[rgb_codec]
    meta.depth_encoding = DEPTH_CODECS[depth_codec]
    head = meta.SerializeToString()
    rgb_head = _varint_bytes(_RGB_FIELD << 3 | _LEN) + _varint_bytes(rgb_out.size)
    depth_head = _varint_bytes(_DEPTH_FIELD << 3 | _LEN) + _varint_bytes(depth_out.size)
    out = bytearray(len(head) + len(rgb_head) + rgb_out.size + len(depth_head) + depth_out.size)
    view = memoryview(out)
    i = 0
    for part in (head, rgb_head, rgb_out, depth_head, depth_out):
        n = len(part) if isinstance(part, bytes) else part.size
        view[i : i + n] = part if isinstance(part, bytes) else part.data
        i += n
    return out


class RgbdFrameView:
    """A received ``RgbdFrame`` whose ``rgb`` and ``depth`` are read-only memoryviews into the payload.

    Every other field is the parsed metadata's (attribute access falls through to it), so the decoders here,
    :class:`~harvest_core.camera.PinholeCamera` and the services read a view as they read the message; the
    pixels are never copied by protobuf. :meth:`message` builds the full message where one is needed."""

    __slots__ = ("_meta", "depth", "nbytes", "rgb")

    def __init__(self, meta: camera_pb2.RgbdFrame, rgb: memoryview | bytes, depth: memoryview | bytes) -> None:
        self._meta, self.rgb, self.depth = meta, rgb, depth
        self.nbytes = len(rgb) + len(depth)

    def __getattr__(self, name: str):
        return getattr(self._meta, name)

    @property
    def meta(self) -> camera_pb2.RgbdFrame:
        """The frame without its pixels."""
        return self._meta

    def message(self) -> camera_pb2.RgbdFrame:
        frame = camera_pb2.RgbdFrame()
        frame.CopyFrom(self._meta)
        frame.rgb, frame.depth = bytes(self.rgb), bytes(self.depth)
        return frame

    def without_rgb(self) -> RgbdFrameView:
        """The same frame keeping only a copy of its depth (what a cache of depth images should hold: not the
        whole payload that the views would keep alive)."""
        return RgbdFrameView(self._meta, b"", bytes(self.depth))

    @classmethod
    def parse(cls, payload: bytes | bytearray | memoryview) -> RgbdFrameView:
        """Walk the top-level fields: the pixel fields become views, the rest is parsed by protobuf.

        Every length is checked against the payload before it is used (a forged length cannot make a slice past
        the end or an allocation); a malformed payload raises :class:`DecodeError`."""
        buf = memoryview(payload).cast("B") if not isinstance(payload, memoryview) else payload.cast("B")
        n, i = len(buf), 0
        meta_parts: list[memoryview] = []
        rgb: memoryview | bytes = b""
        depth: memoryview | bytes = b""
        while i < n:
            start = i
            key, i = _read_varint(buf, i)
            field, wire = key >> 3, key & 7
            if field == 0:
                raise DecodeError(f"field number 0 at byte {start}")
            if wire == 0:
                _, i = _read_varint(buf, i)
            elif wire == 1:
                i += 8
            elif wire == 5:
                i += 4
            elif wire == _LEN:
                length, i = _read_varint(buf, i)
                if length > n - i:
                    raise DecodeError(f"field {field} declares {length} bytes, {n - i} left in the payload")
                if field in (_RGB_FIELD, _DEPTH_FIELD):
                    if field == _RGB_FIELD:
                        rgb = buf[i : i + length]
                    else:
                        depth = buf[i : i + length]
                    i += length
                    continue
                i += length
            else:
                raise DecodeError(f"wire type {wire} of field {field} at byte {start}")
            if i > n:
                raise DecodeError(f"field {field} at byte {start} runs past the payload's {n} bytes")
            meta_parts.append(buf[start:i])
        try:
            meta = camera_pb2.RgbdFrame.FromString(b"".join(meta_parts))
        except Exception as exc:  # protobuf's DecodeError / ValueError: ours, saying why
            raise DecodeError(f"the frame's metadata does not parse as harvest.v1.RgbdFrame: {exc}") from exc
        return cls(meta, rgb, depth)


AnyRgbdFrame = camera_pb2.RgbdFrame | RgbdFrameView


# Largest frame any decoder here allocates for (a 4K sensor is 8.3 Mpx); larger declarations are refused
# before any work, so a forged header cannot make a service allocate gigabytes.
MAX_FRAME_PIXELS = 4096 * 4096

_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def image_header_size(data: bytes | memoryview) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR or a JPEG's SOF header, without decoding any pixels."""
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        if len(data) < 24 or data[12:16] != b"IHDR":
            raise DecodeError("PNG without an IHDR header")
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if data[:2] == b"\xff\xd8":
        i, n = 2, len(data)
        while i + 4 <= n:
            if data[i] != 0xFF:
                raise DecodeError(f"JPEG marker expected at byte {i}")
            marker = data[i + 1]
            if marker == 0xFF:  # fill byte
                i += 1
                continue
            if marker in (0x01, *range(0xD0, 0xD8)):  # standalone markers carry no length
                i += 2
                continue
            length = int.from_bytes(data[i + 2 : i + 4], "big")
            if marker in _JPEG_SOF:
                if i + 9 > n:
                    break
                return int.from_bytes(data[i + 7 : i + 9], "big"), int.from_bytes(data[i + 5 : i + 7], "big")
            if marker == 0xDA or length < 2:  # start of scan before any frame header: malformed
                break
            i += 2 + length
        raise DecodeError("JPEG without a frame (SOF) header")
    raise DecodeError("payload is neither PNG nor JPEG")


def _check_declared(h: int, w: int) -> None:
    if h == 0 or w == 0:
        raise DecodeError("frame has zero width or height")
    if h * w > MAX_FRAME_PIXELS:
        raise DecodeError(f"frame declares {w}x{h}, over the {MAX_FRAME_PIXELS}-pixel limit")


def _check_header(data: bytes | memoryview, h: int, w: int, what: str) -> None:
    hw, hh = image_header_size(data)
    if (hw, hh) != (w, h):
        raise DecodeError(f"{what} image header says {hw}x{hh}, the frame declares {w}x{h}")


def decode_rgb(frame: AnyRgbdFrame) -> np.ndarray:
    """HxWx3 uint8 RGB. Raises DecodeError when the payload does not fit the declared size or codec.

    Sizes are checked before any allocation: the declared size against ``MAX_FRAME_PIXELS``, and for JPEG/PNG
    the size in the image header against the declared one, before the image is decoded.
    """
    h, w = frame.height, frame.width
    _check_declared(h, w)
    if frame.rgb_encoding == camera_pb2.RGB_ENCODING_RGB8:
        if len(frame.rgb) != h * w * 3:
            raise DecodeError(f"rgb8 payload is {len(frame.rgb)} bytes, {w}x{h}x3 needs {h * w * 3}")
        return np.frombuffer(frame.rgb, np.uint8).reshape(h, w, 3)
    if frame.rgb_encoding in (camera_pb2.RGB_ENCODING_JPEG, camera_pb2.RGB_ENCODING_PNG):
        _check_header(frame.rgb, h, w, "rgb")
        cv2 = _cv2()
        bgr = cv2.imdecode(np.frombuffer(frame.rgb, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise DecodeError("rgb payload does not decode as JPEG/PNG")
        if bgr.shape[:2] != (h, w):
            raise DecodeError(f"decoded rgb is {bgr.shape[1]}x{bgr.shape[0]}, header says {w}x{h}")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    raise DecodeError(f"unsupported rgb encoding {frame.rgb_encoding}")


def decode_depth(frame: AnyRgbdFrame) -> np.ndarray:
    """HxW uint16 millimetres (0 = no data). Sizes checked before allocation, as in :func:`decode_rgb`."""
    h, w = frame.height, frame.width
    _check_declared(h, w)
    if frame.depth_encoding == camera_pb2.DEPTH_ENCODING_U16LE_MM:
        if len(frame.depth) != h * w * 2:
            raise DecodeError(f"depth payload is {len(frame.depth)} bytes, {w}x{h} uint16 needs {h * w * 2}")
        return np.frombuffer(frame.depth, "<u2").reshape(h, w).astype(np.uint16, copy=False)
    if frame.depth_encoding == camera_pb2.DEPTH_ENCODING_PNG16_MM:
        _check_header(frame.depth, h, w, "depth")
        cv2 = _cv2()
        d = cv2.imdecode(np.frombuffer(frame.depth, np.uint8), cv2.IMREAD_UNCHANGED)
        if d is None or d.dtype != np.uint16 or d.shape != (h, w):
            raise DecodeError("depth payload does not decode as a 16-bit PNG of the declared size")
        return d
    raise DecodeError(f"unsupported depth encoding {frame.depth_encoding}")
