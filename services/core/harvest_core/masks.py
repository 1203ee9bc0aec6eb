"""Compact binary masks (harvest.v1.CompactMask): a crop of the frame, bit-packed or run-length encoded."""

from __future__ import annotations

import numpy as np

from harvest.v1 import perception_pb2

from .errors import DecodeError


def bounding_box(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """(x, y, width, height) of the nonzero pixels, or None for an empty mask."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return int(cols[0]), int(rows[0]), int(cols[-1] - cols[0] + 1), int(rows[-1] - rows[0] + 1)


def iou_matrix(a: list[np.ndarray], b: list[np.ndarray]) -> np.ndarray:
    """IoU of every pair of full-frame boolean masks (len(a) x len(b))."""
    if not a or not b:
        return np.zeros((len(a), len(b)))
    fa = np.stack([m.ravel() for m in a]).astype(np.float32)
    fb = np.stack([m.ravel() for m in b]).astype(np.float32)
    inter = fa @ fb.T
    union = fa.sum(1)[:, None] + fb.sum(1)[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def greedy_pairs(iou: np.ndarray, min_iou: float = 0.0) -> list[tuple[int, int, float]]:
    """One-to-one (i, j, iou) pairs by descending IoU; only IoU > 0 and >= ``min_iou``."""
    pairs: list[tuple[int, int, float]] = []
    if iou.size == 0:
        return pairs
    used_i: set[int] = set()
    used_j: set[int] = set()
    for flat in np.argsort(-iou, axis=None, kind="stable"):
        i, j = (int(k) for k in np.unravel_index(flat, iou.shape))
        v = float(iou[i, j])
        if v <= 0 or v < min_iou:
            break
        if i in used_i or j in used_j:
            continue
        used_i.add(i)
        used_j.add(j)
        pairs.append((i, j, v))
    return pairs


def _rle(flat: np.ndarray) -> np.ndarray:
    """Run lengths of a flat bool array, starting with a run of zeros (possibly empty)."""
    changes = np.flatnonzero(np.diff(flat.astype(np.int8))) + 1
    bounds = np.concatenate(([0], changes, [flat.size]))
    runs = np.diff(bounds)
    if flat.size and flat[0]:
        runs = np.concatenate(([0], runs))
    return runs.astype("<u4")


def encode_mask(
    mask: np.ndarray,
    codec: perception_pb2.MaskCodec = perception_pb2.MASK_CODEC_BITPACK,
    crop: tuple[int, int, int, int] | None = None,
) -> perception_pb2.CompactMask:
    """Encode an HxW boolean mask, cropped to ``crop`` (x, y, w, h) or to its own bounding box."""
    mask = np.asarray(mask).astype(bool, copy=False)
    if crop is None:
        crop = bounding_box(mask) or (0, 0, 0, 0)
    x, y, w, h = crop
    sub = mask[y : y + h, x : x + w]
    msg = perception_pb2.CompactMask(codec=codec, x=x, y=y, width=sub.shape[1], height=sub.shape[0])
    if codec == perception_pb2.MASK_CODEC_BITPACK:
        msg.data = np.packbits(sub, axis=None).tobytes()
    elif codec == perception_pb2.MASK_CODEC_RLE:
        msg.data = _rle(sub.ravel()).tobytes()
    else:
        raise ValueError(f"unknown mask codec {codec}")
    return msg


# No mask crop or frame larger than this is ever decoded (a 4096 x 4096 frame); checked before allocating.
MAX_MASK_PIXELS = 4096 * 4096


def decode_crop(msg: perception_pb2.CompactMask, max_pixels: int = MAX_MASK_PIXELS) -> np.ndarray:
    """The h x w boolean crop. Declared sizes are checked against the payload and ``max_pixels`` first."""
    n = msg.width * msg.height
    if n > max_pixels:
        raise DecodeError(f"mask crop declares {msg.width}x{msg.height}, over the {max_pixels}-pixel limit")
    if msg.codec == perception_pb2.MASK_CODEC_BITPACK:
        if len(msg.data) != (n + 7) // 8:
            raise DecodeError(
                f"bitpacked mask has {len(msg.data)} bytes, {msg.width}x{msg.height} needs {(n + 7) // 8}"
            )
        bits = np.unpackbits(np.frombuffer(msg.data, np.uint8), count=n)
        return bits.reshape(msg.height, msg.width).astype(bool)
    if msg.codec == perception_pb2.MASK_CODEC_RLE:
        if len(msg.data) % 4:
            raise DecodeError("RLE mask data is not a whole number of uint32 runs")
        if len(msg.data) // 4 > n + 1:  # more runs than pixels (+ the leading zero run) cannot be valid
            raise DecodeError(f"RLE mask has {len(msg.data) // 4} runs for {n} pixels")
        runs = np.frombuffer(msg.data, "<u4").astype(np.int64)
        if runs.sum() != n:
            raise DecodeError(f"RLE runs cover {runs.sum()} pixels, crop has {n}")
        values = np.arange(runs.size) % 2 == 1
        return np.repeat(values, runs).reshape(msg.height, msg.width)
    raise DecodeError(f"unknown mask codec {msg.codec}")


def decode_mask(
    msg: perception_pb2.CompactMask, height: int, width: int, max_pixels: int = MAX_MASK_PIXELS
) -> np.ndarray:
    """The full-frame HxW boolean mask; the frame and crop sizes are checked before anything is allocated."""
    if height <= 0 or width <= 0 or height * width > max_pixels:
        raise DecodeError(f"mask frame {width}x{height} is empty or over the {max_pixels}-pixel limit")
    if msg.x + msg.width > width or msg.y + msg.height > height:
        raise DecodeError(f"mask crop {msg.x},{msg.y} {msg.width}x{msg.height} exceeds the {width}x{height} frame")
    crop = decode_crop(msg, max_pixels)
    out = np.zeros((height, width), bool)
    out[msg.y : msg.y + msg.height, msg.x : msg.x + msg.width] = crop
    return out
